//! Evaluation: the deterministic policy (no noise), on episodes whose seeds are disjoint from every
//! training seed, reporting mean ± std return, the success rate where the task defines success, and for
//! the water maze the steps to the platform on attempts 1, 2 and 3 (the paper's figure 3b).
//!
//! Two seed sets: the evaluations during training use [`EVAL_SEED_BASE`]` + i`; a held-out test set,
//! [`TEST_SEED_BASE`]` + i`, is read only by `hippo eval --test`, so figures held to a bar come from
//! episodes no recipe was chosen on.

use contract::Episode;
use contract::PolicySnapshot;
use policy::rollout::{EpisodeInfo, Mode, NoiseConfig, RolloutError, Runner};
use serde::{Deserialize, Serialize};
use std::sync::Arc;
use tasks::{self, TaskConfig};

pub use policy::rollout::{EVAL_SEED_BASE, TEST_SEED_BASE};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalResult {
    pub env_steps: u64,
    pub updates: u64,
    pub policy_version: u64,
    pub episodes: usize,
    pub return_mean: f64,
    pub return_std: f64,
    /// Fraction of episodes meeting the task's success criterion, where it has one.
    pub success_rate: Option<f64>,
    /// Water maze: mean steps to the platform on attempts 1, 2, 3 (over the episodes that got that far;
    /// NaN where none did).
    #[serde(default, deserialize_with = "null_is_nan")]
    pub attempt_steps: Option<[f64; 3]>,
    /// Water maze: mean over episodes of attempt-2 and attempt-3 steps divided by attempt-1 steps.
    #[serde(default, deserialize_with = "null_is_nan")]
    pub attempt_ratio: Option<[f64; 2]>,
    /// Water maze: how many episodes reached the platform on attempts 1, 2, 3, the counts behind the
    /// means above. Attempt 2 only counts if it ends within the horizon, so a ratio over few episodes
    /// favours the ones whose attempts were short. Absent in results written before it existed.
    #[serde(default)]
    pub attempt_reached: Option<[usize; 3]>,
    /// Water maze: mean attempt-k steps divided by mean attempt-1 steps, both over the episodes that
    /// completed attempt k (k = 2, 3). Above and below the line are the same episodes, so neither a
    /// selection of short attempts nor a slow first search in other episodes moves it: a searcher with
    /// no memory scores about 1 (`tasks::scripted`'s yardstick). Absent in older results.
    #[serde(default, deserialize_with = "null_is_nan")]
    pub attempt_paired_ratio: Option<[f64; 2]>,
}

/// JSON has no NaN: serde_json writes an attempt statistic that no episode reached as `null`, and this
/// reads it back as NaN (checkpoints and the learner's evaluation history hold these results).
fn null_is_nan<'de, D, const N: usize>(d: D) -> Result<Option<[f64; N]>, D::Error>
where
    D: serde::Deserializer<'de>,
    [Option<f64>; N]: Deserialize<'de>,
{
    let values: Option<[Option<f64>; N]> = Option::deserialize(d)?;
    Ok(values.map(|a| a.map(|v| v.unwrap_or(f64::NAN))))
}

/// Runs `episodes` greedy episodes of `snapshot` on `task`, seeds `EVAL_SEED_BASE + i`.
pub fn evaluate(
    task: &TaskConfig,
    snapshot: &Arc<PolicySnapshot>,
    episodes: usize,
    env_steps: u64,
) -> Result<EvalResult, RolloutError> {
    let runs = greedy_episodes(tasks::make(task)?, snapshot, episodes, EVAL_SEED_BASE)?;
    Ok(summarise(task, &runs, snapshot, env_steps))
}

/// The evaluation figures of greedy episodes of `snapshot` on `task` (those of [`greedy_episodes`]), so
/// one set of episodes can serve the evaluation and the water-maze readings that need them whole.
pub fn summarise(
    task: &TaskConfig,
    runs: &[(Episode, EpisodeInfo)],
    snapshot: &PolicySnapshot,
    env_steps: u64,
) -> EvalResult {
    let returns: Vec<f64> = runs.iter().map(|(episode, _)| episode.total_reward()).collect();
    let successes: Vec<bool> = runs.iter().filter_map(|(_, info)| info.success).collect();
    let attempts: Vec<Vec<usize>> = runs.iter().map(|(_, info)| info.attempt_steps.clone()).collect();
    let (mean, std) = return_stats(&returns);
    let maze = is_maze(task).then(|| AttemptStats::of(&attempts));
    EvalResult {
        env_steps,
        updates: snapshot.learner_step,
        policy_version: snapshot.version,
        episodes: runs.len(),
        return_mean: mean,
        return_std: std,
        success_rate: (!successes.is_empty())
            .then(|| successes.iter().filter(|&&s| s).count() as f64 / successes.len() as f64),
        attempt_steps: maze.map(|m| m.steps),
        attempt_ratio: maze.map(|m| m.ratio),
        attempt_reached: maze.map(|m| m.reached),
        attempt_paired_ratio: maze.map(|m| m.paired_ratio),
    }
}

/// The mean of an evaluation's returns and their spread over its episodes (the population standard
/// deviation: the episodes are the whole evaluation, not a sample of evaluations).
pub fn return_stats(returns: &[f64]) -> (f64, f64) {
    let n = returns.len().max(1) as f64;
    let mean = returns.iter().sum::<f64>() / n;
    (mean, (returns.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / n).sqrt())
}

/// Whether `task` names the water maze.
pub(crate) fn is_maze(task: &TaskConfig) -> bool {
    task.name.parse::<tasks::TaskName>().is_ok_and(|n| n == tasks::TaskName::Watermaze)
}

/// The water-maze statistics of [`EvalResult`] (NaN where no episode got that far).
#[derive(Debug, Clone, Copy)]
struct AttemptStats {
    steps: [f64; 3],
    ratio: [f64; 2],
    reached: [usize; 3],
    paired_ratio: [f64; 2],
}

impl AttemptStats {
    /// From each episode's steps per completed attempt.
    fn of(episodes: &[Vec<usize>]) -> Self {
        let avg = |v: &[f64]| if v.is_empty() { f64::NAN } else { v.iter().sum::<f64>() / v.len() as f64 };
        let mut steps: [Vec<f64>; 3] = Default::default();
        let mut ratios: [Vec<f64>; 2] = Default::default();
        // Attempt 1's steps in the episodes that completed attempt 2 (3).
        let mut paired_first: [Vec<f64>; 2] = Default::default();
        for a in episodes {
            for (k, &s) in a.iter().take(3).enumerate() {
                steps[k].push(s as f64);
                if k > 0 {
                    ratios[k - 1].push(s as f64 / a[0] as f64);
                    paired_first[k - 1].push(a[0] as f64);
                }
            }
        }
        AttemptStats {
            steps: steps.each_ref().map(|v| avg(v)),
            ratio: ratios.each_ref().map(|v| avg(v)),
            reached: steps.each_ref().map(Vec::len),
            paired_ratio: [avg(&steps[1]) / avg(&paired_first[0]), avg(&steps[2]) / avg(&paired_first[1])],
        }
    }
}

/// `episodes` greedy episodes of `snapshot` on `task`, seeds `seed_base + i` ([`EVAL_SEED_BASE`], as
/// [`evaluate`], or [`TEST_SEED_BASE`]), kept whole with what each reported.
pub fn greedy_episodes(
    task: Box<dyn tasks::Task>,
    snapshot: &Arc<PolicySnapshot>,
    episodes: usize,
    seed_base: u64,
) -> Result<Vec<(Episode, EpisodeInfo)>, RolloutError> {
    let mut runner = Runner::new(task, NoiseConfig::None, u64::MAX, 0);
    runner.update_policy(snapshot)?;
    (0..episodes).map(|i| runner.run_episode(seed_base + i as u64, Mode::Greedy)).collect()
}

/// `eval.csv`'s header. Runs written before the `reached` columns existed have the first 12 only, runs
/// from before the `paired` columns the first 15, and a resumed run keeps writing its file's layout.
pub const CSV_HEADER: &str = "env_steps,updates,policy_version,episodes,return_mean,return_std,success_rate,\
attempt1,attempt2,attempt3,ratio2,ratio3,reached1,reached2,reached3,paired2,paired3";
/// The column counts `eval.csv` has had: before `reached`, before `paired`, now.
pub const CSV_LAYOUTS: [usize; 3] = [12, 15, CSV_COLUMNS];
/// The columns of [`CSV_HEADER`], the layout new files get.
pub const CSV_COLUMNS: usize = 17;

/// One row of `eval.csv` (no newline) with the first `columns` of [`CSV_HEADER`]'s columns, one of
/// [`CSV_LAYOUTS`].
pub fn csv_row(r: &EvalResult, columns: usize) -> String {
    debug_assert!(CSV_LAYOUTS.contains(&columns), "{columns} columns is no eval.csv layout");
    let opt = |v: Option<f64>| v.map(|v| v.to_string()).unwrap_or_default();
    let a = r.attempt_steps.map(|a| a.map(Some)).unwrap_or([None; 3]);
    let q = r.attempt_ratio.map(|a| a.map(Some)).unwrap_or([None; 2]);
    let mut row = format!(
        "{},{},{},{},{},{},{},{},{},{},{},{}",
        r.env_steps,
        r.updates,
        r.policy_version,
        r.episodes,
        r.return_mean,
        r.return_std,
        opt(r.success_rate),
        opt(a[0]),
        opt(a[1]),
        opt(a[2]),
        opt(q[0]),
        opt(q[1])
    );
    if columns >= CSV_LAYOUTS[1] {
        let n = r.attempt_reached.map(|a| a.map(|n| n.to_string())).unwrap_or_default();
        row += &format!(",{},{},{}", n[0], n[1], n[2]);
    }
    if columns >= CSV_LAYOUTS[2] {
        let p = r.attempt_paired_ratio.map(|a| a.map(Some)).unwrap_or([None; 2]);
        row += &format!(",{},{}", opt(p[0]), opt(p[1]));
    }
    row
}

/// Reads an `eval.csv` (a run folder's, or one `hippo eval --csv` wrote; any of [`CSV_LAYOUTS`]) back
/// into results.
pub fn read_csv(path: &std::path::Path) -> anyhow::Result<Vec<EvalResult>> {
    use anyhow::Context;
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut results = Vec::new();
    for (i, line) in text.lines().enumerate().skip(1).filter(|(_, l)| !l.trim().is_empty()) {
        let cols: Vec<&str> = line.split(',').collect();
        if !CSV_LAYOUTS.contains(&cols.len()) {
            anyhow::bail!("{}:{}: expected {CSV_LAYOUTS:?} columns, found {}", path.display(), i + 1, cols.len());
        }
        let num = |k: usize| -> anyhow::Result<f64> {
            cols[k].parse().with_context(|| format!("{}:{}: column {} is not a number", path.display(), i + 1, k + 1))
        };
        let opt =
            |k: usize| -> anyhow::Result<Option<f64>> { if cols[k].is_empty() { Ok(None) } else { num(k).map(Some) } };
        let (a, q) = ([opt(7)?, opt(8)?, opt(9)?], [opt(10)?, opt(11)?]);
        let reached = if cols.len() >= CSV_LAYOUTS[1] { [opt(12)?, opt(13)?, opt(14)?] } else { [None; 3] };
        let paired = if cols.len() >= CSV_LAYOUTS[2] { [opt(15)?, opt(16)?] } else { [None; 2] };
        results.push(EvalResult {
            env_steps: num(0)? as u64,
            updates: num(1)? as u64,
            policy_version: num(2)? as u64,
            episodes: num(3)? as usize,
            return_mean: num(4)?,
            return_std: num(5)?,
            success_rate: opt(6)?,
            attempt_steps: a[0].map(|_| a.map(|v| v.unwrap_or(f64::NAN))),
            attempt_ratio: q[0].map(|_| q.map(|v| v.unwrap_or(f64::NAN))),
            attempt_reached: reached[0].map(|_| reached.map(|v| v.unwrap_or(0.0) as usize)),
            attempt_paired_ratio: paired[0].map(|_| paired.map(|v| v.unwrap_or(f64::NAN))),
        });
    }
    Ok(results)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_csv_header_and_rows_have_the_newest_layout() {
        assert_eq!(CSV_HEADER.split(',').count(), CSV_COLUMNS);
        let r = EvalResult {
            env_steps: 1,
            updates: 1,
            policy_version: 1,
            episodes: 1,
            return_mean: 0.0,
            return_std: 0.0,
            success_rate: None,
            attempt_steps: None,
            attempt_ratio: None,
            attempt_reached: None,
            attempt_paired_ratio: None,
        };
        for columns in CSV_LAYOUTS {
            assert_eq!(csv_row(&r, columns).split(',').count(), columns);
        }
    }

    #[test]
    fn the_attempt_statistics_count_each_reading_over_its_episodes() {
        // Three episodes: four attempts, two, and one.
        let s = AttemptStats::of(&[vec![10, 5, 2, 9], vec![40, 20], vec![30]]);
        assert_eq!(s.reached, [3, 2, 1]);
        assert_eq!(s.steps[..2], [80.0 / 3.0, 12.5]);
        assert_eq!(s.steps[2], 2.0);
        assert_eq!(s.ratio, [0.5, 0.2]);
        // Attempt 2 over the two episodes that completed it: 12.5 / 25; attempt 3 over the one: 2 / 10.
        assert_eq!(s.paired_ratio, [0.5, 0.2]);
        let s = AttemptStats::of(&[vec![10, 20], vec![50, 10]]);
        // The mean of ratios is pulled up by the short first attempt; over the same episodes it is 15 / 30.
        assert!((s.ratio[0] - 1.1).abs() < 1e-12 && s.paired_ratio[0] == 0.5, "{s:?}");
        // Nobody reached the platform.
        let s = AttemptStats::of(&[vec![], vec![]]);
        assert_eq!(s.reached, [0, 0, 0]);
        assert!(s.steps.iter().chain(&s.ratio).chain(&s.paired_ratio).all(|v| v.is_nan()));
    }

    #[test]
    fn a_result_with_unreached_attempts_survives_json() {
        // A water-maze evaluation where no episode got to attempt 2 or 3: NaN there, null in JSON.
        let r = EvalResult {
            env_steps: 10,
            updates: 2,
            policy_version: 1,
            episodes: 4,
            return_mean: 0.5,
            return_std: 0.1,
            success_rate: Some(0.25),
            attempt_steps: Some([12.0, f64::NAN, f64::NAN]),
            attempt_ratio: Some([f64::NAN, f64::NAN]),
            attempt_reached: Some([3, 0, 0]),
            attempt_paired_ratio: Some([f64::NAN, f64::NAN]),
        };
        let text = serde_json::to_string(&r).unwrap();
        assert!(text.contains("null"), "{text}");
        let back: EvalResult = serde_json::from_str(&text).unwrap();
        assert_eq!(back.attempt_steps.unwrap()[0], 12.0);
        assert_eq!(back.attempt_reached, Some([3, 0, 0]));
        assert!(back.attempt_steps.unwrap()[1].is_nan() && back.attempt_ratio.unwrap().iter().all(|v| v.is_nan()));
        // Tasks without attempts leave the fields out or null.
        let plain = EvalResult {
            attempt_steps: None,
            attempt_ratio: None,
            attempt_reached: None,
            attempt_paired_ratio: None,
            ..r
        };
        let back: EvalResult = serde_json::from_str(&serde_json::to_string(&plain).unwrap()).unwrap();
        assert_eq!((back.attempt_steps, back.attempt_ratio, back.attempt_reached), (None, None, None));
        // A result saved before attempt_reached existed still loads.
        let old = r#"{"env_steps":1,"updates":1,"policy_version":1,"episodes":1,"return_mean":0.0,
            "return_std":0.0,"success_rate":null,"attempt_steps":[3.0,null,null],"attempt_ratio":[null,null]}"#;
        let old = serde_json::from_str::<EvalResult>(old).unwrap();
        assert_eq!((old.attempt_reached, old.attempt_paired_ratio), (None, None));
    }
}
