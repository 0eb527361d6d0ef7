//! Evaluation as BRIEF.md §3 defines it: the deterministic policy (no noise), on episodes whose seeds
//! are disjoint from every training seed, reporting mean ± std return, the success rate where the task
//! defines success, and for the water maze the steps to the platform on attempts 1, 2 and 3.

use actor::policy::PolicySnapshot;
use actor::rollout::{Mode, NoiseConfig, RolloutError, Runner};
use actor::tasks::{self, TaskConfig};
use serde::{Deserialize, Serialize};
use std::sync::Arc;

pub use actor::rollout::EVAL_SEED_BASE;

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

/// Runs `episodes` greedy episodes of `snapshot` on `task`.
pub fn evaluate(
    task: &TaskConfig,
    snapshot: &Arc<PolicySnapshot>,
    episodes: usize,
    env_steps: u64,
) -> Result<EvalResult, RolloutError> {
    let mut runner = Runner::new(tasks::make(task)?, NoiseConfig::None, u64::MAX, 0);
    runner.update_policy(snapshot)?;
    let mut returns = Vec::with_capacity(episodes);
    let mut successes = Vec::new();
    let mut attempts: [Vec<f64>; 3] = Default::default();
    let mut ratios: [Vec<f64>; 2] = Default::default();
    for i in 0..episodes {
        let (episode, info) = runner.run_episode(EVAL_SEED_BASE + i as u64, Mode::Greedy)?;
        returns.push(episode.total_reward());
        successes.extend(info.success);
        for (k, &s) in info.attempt_steps.iter().take(3).enumerate() {
            attempts[k].push(s as f64);
            if k > 0 {
                ratios[k - 1].push(s as f64 / info.attempt_steps[0] as f64);
            }
        }
    }
    let n = returns.len().max(1) as f64;
    let mean = returns.iter().sum::<f64>() / n;
    let std = (returns.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / n).sqrt();
    let avg = |v: &[f64]| if v.is_empty() { f64::NAN } else { v.iter().sum::<f64>() / v.len() as f64 };
    let is_maze = runner.task().spec().name == tasks::TaskName::Watermaze;
    Ok(EvalResult {
        env_steps,
        updates: snapshot.learner_step,
        policy_version: snapshot.version,
        episodes,
        return_mean: mean,
        return_std: std,
        success_rate: (!successes.is_empty())
            .then(|| successes.iter().filter(|&&s| s).count() as f64 / successes.len() as f64),
        attempt_steps: is_maze.then(|| [avg(&attempts[0]), avg(&attempts[1]), avg(&attempts[2])]),
        attempt_ratio: is_maze.then(|| [avg(&ratios[0]), avg(&ratios[1])]),
        attempt_reached: is_maze.then(|| attempts.each_ref().map(Vec::len)),
    })
}

/// One greedy water-maze episode as the paper's figure 3 draws it.
#[derive(Debug, Clone, PartialEq)]
pub struct MazeTrajectory {
    /// The hidden platform's centre.
    pub platform: [f64; 2],
    /// Positions, one list per attempt (a relocation starts the next one).
    pub attempts: Vec<Vec<[f64; 2]>>,
}

/// The first `episodes` evaluation episodes of `snapshot` on the water maze (the same seeds as
/// [`evaluate`]), cut into attempts at each relocation.
pub fn watermaze_trajectories(
    task: &TaskConfig,
    snapshot: &Arc<PolicySnapshot>,
    episodes: usize,
) -> Result<Vec<MazeTrajectory>, RolloutError> {
    let maze = tasks::make(task)?;
    if maze.spec().name != tasks::TaskName::Watermaze {
        let msg = format!("trajectories are drawn for the water maze only, not {}", task.name);
        return Err(tasks::TaskError::Config(msg).into());
    }
    let mut runner = Runner::new(maze, NoiseConfig::None, u64::MAX, 0);
    runner.update_policy(snapshot)?;
    let mut out = Vec::with_capacity(episodes);
    for i in 0..episodes {
        let seed = EVAL_SEED_BASE + i as u64;
        let (episode, info) = runner.run_episode(seed, Mode::Greedy)?;
        let attempts = split_attempts(&episode.observations, episode.obs_dim, &info.relocations);
        out.push(MazeTrajectory { platform: tasks::watermaze::platform_for_seed(seed), attempts });
    }
    Ok(out)
}

/// The positions (the first two entries of each observation) of an episode, cut before each observation
/// index in `relocations` (that observation already shows the new place).
fn split_attempts(observations: &[f32], obs_dim: usize, relocations: &[usize]) -> Vec<Vec<[f64; 2]>> {
    let points: Vec<[f64; 2]> =
        observations.chunks_exact(obs_dim).map(|o| [f64::from(o[0]), f64::from(o[1])]).collect();
    let mut attempts = Vec::with_capacity(relocations.len() + 1);
    let mut start = 0;
    for &cut in relocations.iter().chain(std::iter::once(&points.len())) {
        let cut = cut.clamp(start, points.len());
        attempts.push(points[start..cut].to_vec());
        start = cut;
    }
    attempts
}

/// `eval.csv`'s header. Runs written before the `reached` columns existed have the first 12 only, and a
/// resumed run keeps writing its file's layout.
pub const CSV_HEADER: &str = "env_steps,updates,policy_version,episodes,return_mean,return_std,success_rate,\
attempt1,attempt2,attempt3,ratio2,ratio3,reached1,reached2,reached3";
pub const CSV_COLUMNS_BEFORE_REACHED: usize = 12;

/// Reads a run folder's `eval.csv` (as the run folder's metric writer wrote it) back into results.
pub fn read_csv(path: &std::path::Path) -> anyhow::Result<Vec<EvalResult>> {
    use anyhow::Context;
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut results = Vec::new();
    for (i, line) in text.lines().enumerate().skip(1).filter(|(_, l)| !l.trim().is_empty()) {
        let cols: Vec<&str> = line.split(',').collect();
        if cols.len() != 15 && cols.len() != CSV_COLUMNS_BEFORE_REACHED {
            anyhow::bail!("{}:{}: expected 15 (or 12) columns, found {}", path.display(), i + 1, cols.len());
        }
        let num = |k: usize| -> anyhow::Result<f64> {
            cols[k].parse().with_context(|| format!("{}:{}: column {} is not a number", path.display(), i + 1, k + 1))
        };
        let opt =
            |k: usize| -> anyhow::Result<Option<f64>> { if cols[k].is_empty() { Ok(None) } else { num(k).map(Some) } };
        let (a, q) = ([opt(7)?, opt(8)?, opt(9)?], [opt(10)?, opt(11)?]);
        let reached = if cols.len() == 15 { [opt(12)?, opt(13)?, opt(14)?] } else { [None; 3] };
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
        });
    }
    Ok(results)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn water_maze_paths_are_cut_at_each_relocation() {
        // Five observations of [x, y, flag]; relocated after steps 2 and 4.
        let obs: Vec<f32> = (0..5).flat_map(|t| [t as f32, -(t as f32), 0.0]).collect();
        let attempts = split_attempts(&obs, 3, &[2, 4]);
        assert_eq!(attempts, vec![vec![[0.0, 0.0], [1.0, -1.0]], vec![[2.0, -2.0], [3.0, -3.0]], vec![[4.0, -4.0]]]);
        assert_eq!(split_attempts(&obs, 3, &[]).len(), 1);
        // A real greedy episode: every observation lands in exactly one attempt, and the drawing is written.
        let task = TaskConfig::new(tasks::TaskName::Watermaze);
        let arch = crate::nets::NetConfig::default()
            .actor_arch(tasks::make(&task).unwrap().spec(), actor::policy::OutputKind::Deterministic);
        let snap = Arc::new(actor::bench::random_snapshot(arch, 3));
        let paths = watermaze_trajectories(&task, &snap, 2).unwrap();
        assert_eq!(paths.len(), 2);
        for p in &paths {
            assert_eq!(p.attempts.iter().map(Vec::len).sum::<usize>(), actor::tasks::watermaze::HORIZON + 1);
            assert!(p.platform[0].hypot(p.platform[1]) <= 0.8);
        }
        let png = std::env::temp_dir().join(format!("hippo-maze-{}.png", std::process::id()));
        crate::plot::maze_trajectories(&png, "test", &paths).unwrap();
        assert!(std::fs::read(&png).unwrap().starts_with(b"\x89PNG"));
        std::fs::remove_file(&png).unwrap();
        let pendulum = TaskConfig::new(tasks::TaskName::Pendulum);
        let err = watermaze_trajectories(&pendulum, &snap, 1).unwrap_err().to_string();
        assert!(err.contains("water maze only"), "{err}");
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
        };
        let text = serde_json::to_string(&r).unwrap();
        assert!(text.contains("null"), "{text}");
        let back: EvalResult = serde_json::from_str(&text).unwrap();
        assert_eq!(back.attempt_steps.unwrap()[0], 12.0);
        assert_eq!(back.attempt_reached, Some([3, 0, 0]));
        assert!(back.attempt_steps.unwrap()[1].is_nan() && back.attempt_ratio.unwrap().iter().all(|v| v.is_nan()));
        // Tasks without attempts leave the fields out or null.
        let plain = EvalResult { attempt_steps: None, attempt_ratio: None, attempt_reached: None, ..r };
        let back: EvalResult = serde_json::from_str(&serde_json::to_string(&plain).unwrap()).unwrap();
        assert_eq!((back.attempt_steps, back.attempt_ratio, back.attempt_reached), (None, None, None));
        // A result saved before attempt_reached existed still loads.
        let old = r#"{"env_steps":1,"updates":1,"policy_version":1,"episodes":1,"return_mean":0.0,
            "return_std":0.0,"success_rate":null,"attempt_steps":[3.0,null,null],"attempt_ratio":[null,null]}"#;
        assert_eq!(serde_json::from_str::<EvalResult>(old).unwrap().attempt_reached, None);
    }
}
