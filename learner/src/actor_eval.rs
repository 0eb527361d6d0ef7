//! Evaluation by the actors, for a learner whose config names an episode shape (`[episode]`) instead of a
//! task it can step: the environment lives only in the actors (a Gymnasium environment behind
//! `hippo.Actor`), so they run the greedy episodes and the learner collects them.
//!
//! When an evaluation is due, the learner opens one on the [`Board`]: the newest snapshot and the
//! evaluation seeds `EVAL_SEED_BASE + i`, `i < run.eval_episodes` (the seeds a built-in task's evaluation
//! uses, disjoint from every training seed). Actors take a few seeds at a time (`TakeEvaluation`), run
//! them greedily with that snapshot and report each episode's return (`ReportEvaluation`). A seed handed
//! out and not reported within [`LEASE`] is handed out again (its actor may have stopped); a second
//! report of a seed is ignored. Once every seed is reported the evaluation is complete: its
//! [`EvalResult`] is recorded as a built-in task's is (eval.csv, TensorBoard, the curve, `EvalResults`,
//! `/metrics`). While one is open, later due evaluations are skipped, as the learner's own evaluator
//! skips them while it is busy.

use std::sync::Arc;
use std::time::{Duration, Instant};

use contract::PolicySnapshot;
use proto::v1;

use crate::eval::{EVAL_SEED_BASE, EvalResult, return_stats};

/// How long a seed handed to an actor stays its own before it is handed to another.
pub const LEASE: Duration = Duration::from_secs(60);

/// Seeds handed out per `TakeEvaluation` when the actor does not say.
pub const DEFAULT_CHUNK: usize = 10;

/// One reported episode.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Reported {
    ret: f64,
    success: Option<bool>,
}

/// The evaluation waiting for the actors' episodes.
#[derive(Debug)]
struct Open {
    /// The evaluation's id: the environment steps it was opened at.
    id: u64,
    snapshot: Arc<v1::PolicySnapshot>,
    version: u64,
    learner_step: u64,
    seeds: Vec<u64>,
    handed: Vec<Option<Instant>>,
    results: Vec<Option<Reported>>,
}

impl Open {
    fn outstanding(&self) -> usize {
        self.results.iter().filter(|r| r.is_none()).count()
    }
}

/// What a report did.
#[derive(Debug, Clone, PartialEq)]
pub struct Reply {
    /// Episodes this report added.
    pub accepted: usize,
    /// Episodes the evaluation still waits for.
    pub outstanding: usize,
    /// The evaluation, when this report completed it.
    pub complete: Option<EvalResult>,
}

/// Why a report was refused (nothing of it is kept).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ReportError {
    /// Not the open evaluation: a late report of a completed one, or of one a restart forgot.
    #[error("evaluation {given} is not open ({open})")]
    NotOpen { given: u64, open: String },
    #[error("{0}")]
    Invalid(String),
}

/// The open evaluation, if any, shared by the update thread and the gRPC handlers.
#[derive(Debug)]
pub struct Board {
    open: Option<Open>,
    episodes: usize,
    horizon: usize,
}

impl Board {
    /// A board whose evaluations run `episodes` episodes of at most `horizon` steps.
    pub fn new(episodes: usize, horizon: usize) -> Self {
        Board { open: None, episodes, horizon }
    }

    /// Opens an evaluation of `snapshot` at `env_steps`; false (and nothing changes) while one is open.
    pub fn open(&mut self, snapshot: &PolicySnapshot, env_steps: u64) -> bool {
        if self.open.is_some() {
            return false;
        }
        let n = self.episodes;
        self.open = Some(Open {
            id: env_steps,
            snapshot: Arc::new(v1::PolicySnapshot::from(snapshot)),
            version: snapshot.version,
            learner_step: snapshot.learner_step,
            seeds: (0..n as u64).map(|i| EVAL_SEED_BASE + i).collect(),
            handed: vec![None; n],
            results: vec![None; n],
        });
        true
    }

    /// The open evaluation's id and the episodes it still waits for.
    pub fn waiting(&self) -> Option<(u64, usize)> {
        self.open.as_ref().map(|o| (o.id, o.outstanding()))
    }

    /// Up to `max` seeds nobody holds (never handed out, or handed out longer than [`LEASE`] ago and not
    /// reported), with the evaluation's id and snapshot; `None` when no evaluation is open or every
    /// outstanding seed is held.
    pub fn take(&mut self, max: usize, now: Instant) -> Option<(u64, Arc<v1::PolicySnapshot>, Vec<u64>)> {
        let open = self.open.as_mut()?;
        let max = if max == 0 { DEFAULT_CHUNK } else { max };
        let mut seeds = Vec::new();
        for i in 0..open.seeds.len() {
            let free = open.handed[i].is_none_or(|t| now.duration_since(t) >= LEASE);
            if seeds.len() < max && open.results[i].is_none() && free {
                open.handed[i] = Some(now);
                seeds.push(open.seeds[i]);
            }
        }
        (!seeds.is_empty()).then(|| (open.id, Arc::clone(&open.snapshot), seeds))
    }

    /// Takes an actor's episodes of evaluation `id`: all of them, or (for a seed that is not the
    /// evaluation's, a return that is not finite, a length outside 1..=horizon) none. A seed reported
    /// before is passed over. The report that brings the last seed completes the evaluation and closes it.
    pub fn report(&mut self, id: u64, episodes: &[v1::EvaluatedEpisode], env_steps: u64) -> Result<Reply, ReportError> {
        let open = match self.open.as_mut() {
            Some(o) if o.id == id => o,
            other => {
                let open = other.map_or("none is".to_owned(), |o| format!("the open one is {}", o.id));
                return Err(ReportError::NotOpen { given: id, open });
            }
        };
        let mut at = Vec::with_capacity(episodes.len());
        for e in episodes {
            let Some(i) = open.seeds.iter().position(|&s| s == e.seed) else {
                return Err(ReportError::Invalid(format!("seed {} is not one of evaluation {id}'s", e.seed)));
            };
            if !e.r#return.is_finite() {
                return Err(ReportError::Invalid(format!("seed {}: the return {} is not finite", e.seed, e.r#return)));
            }
            if e.steps == 0 || e.steps as usize > self.horizon {
                return Err(ReportError::Invalid(format!(
                    "seed {}: {} steps, outside 1..={} (the config's [episode] horizon)",
                    e.seed, e.steps, self.horizon
                )));
            }
            at.push(i);
        }
        let mut accepted = 0;
        for (e, i) in episodes.iter().zip(at) {
            if open.results[i].is_none() {
                open.results[i] = Some(Reported { ret: e.r#return, success: e.success });
                accepted += 1;
            }
        }
        let outstanding = open.outstanding();
        let complete = (outstanding == 0).then(|| {
            let open = self.open.take().expect("the open evaluation was just matched");
            let reported: Vec<Reported> = open.results.into_iter().flatten().collect();
            let returns: Vec<f64> = reported.iter().map(|r| r.ret).collect();
            let successes: Vec<bool> = reported.iter().filter_map(|r| r.success).collect();
            let (return_mean, return_std) = return_stats(&returns);
            EvalResult {
                env_steps: env_steps.max(open.id),
                updates: open.learner_step,
                policy_version: open.version,
                episodes: returns.len(),
                return_mean,
                return_std,
                success_rate: (!successes.is_empty())
                    .then(|| successes.iter().filter(|&&s| s).count() as f64 / successes.len() as f64),
                attempt_steps: None,
                attempt_ratio: None,
                attempt_reached: None,
                attempt_paired_ratio: None,
            }
        });
        Ok(Reply { accepted, outstanding, complete })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use contract::{Architecture, CoreKind, OutputKind};

    fn snapshot() -> PolicySnapshot {
        let arch = Architecture {
            obs_dim: 2,
            act_dim: 1,
            frame: None,
            conv: vec![],
            obs_embed: 0,
            act_embed: 0,
            core: CoreKind::None,
            hidden: 0,
            head: vec![],
            output: OutputKind::Deterministic,
            skip: false,
        };
        PolicySnapshot { version: 3, learner_step: 150, arch, tensors: vec![] }
    }

    fn episode(seed: u64, ret: f64) -> v1::EvaluatedEpisode {
        v1::EvaluatedEpisode { seed, r#return: ret, steps: 200, success: None, terminated: false }
    }

    #[test]
    fn seeds_go_out_in_chunks_come_back_once_and_complete_the_evaluation() {
        let mut board = Board::new(5, 200);
        assert!(board.take(2, Instant::now()).is_none(), "nothing open");
        assert!(board.open(&snapshot(), 1000));
        assert!(!board.open(&snapshot(), 2000), "one at a time");
        let now = Instant::now();
        let (id, snap, first) = board.take(2, now).unwrap();
        assert_eq!((id, snap.version, first.clone()), (1000, 3, vec![EVAL_SEED_BASE, EVAL_SEED_BASE + 1]));
        let (_, _, rest) = board.take(0, now).unwrap();
        assert_eq!(rest.len(), 3);
        assert!(board.take(1, now).is_none(), "every seed is held");
        // A lease that ran out is handed out again.
        assert_eq!(board.take(1, now + LEASE).unwrap().2, vec![EVAL_SEED_BASE]);

        let r = board.report(1000, &[episode(first[0], -100.0), episode(first[0], -999.0)], 1100).unwrap();
        assert_eq!((r.accepted, r.outstanding, r.complete.is_none()), (1, 4, true));
        let late = board.report(900, &[episode(first[1], -100.0)], 1100).unwrap_err();
        assert!(matches!(late, ReportError::NotOpen { given: 900, .. }), "{late}");
        let bad = [episode(first[1], -100.0), episode(EVAL_SEED_BASE + 9, -1.0)];
        assert!(board.report(1000, &bad, 1100).unwrap_err().to_string().contains("not one of"));
        let nan = [episode(first[1], f64::NAN)];
        assert!(board.report(1000, &nan, 1100).unwrap_err().to_string().contains("not finite"));
        let long = [v1::EvaluatedEpisode { steps: 201, ..episode(first[1], -1.0) }];
        assert!(board.report(1000, &long, 1100).unwrap_err().to_string().contains("horizon"));
        assert_eq!(board.waiting(), Some((1000, 4)), "refused reports kept nothing");

        let all: Vec<_> = (0..5).map(|i| episode(EVAL_SEED_BASE + i, -100.0 - 10.0 * i as f64)).collect();
        let done = board.report(1000, &all, 1200).unwrap();
        assert_eq!((done.accepted, done.outstanding), (4, 0));
        let result = done.complete.unwrap();
        // The first report of seed 0 (-100) stands; the returns are -100, -110, ..., -140.
        assert_eq!((result.env_steps, result.updates, result.policy_version, result.episodes), (1200, 150, 3, 5));
        assert!((result.return_mean + 120.0).abs() < 1e-9 && (result.return_std - 200f64.sqrt()).abs() < 1e-9);
        assert_eq!(result.success_rate, None);
        assert_eq!(board.waiting(), None);
        assert!(board.open(&snapshot(), 2000), "the next one opens once this one is complete");
    }
}
