//! The memory probes: how precisely does each network hold what the task showed and then hid?
//!
//! [`memory_probe`], the water maze's: the hidden platform. [`first_observation_probe`], the reacher's and
//! the gripper's: the target, or the home, that only the first observation shows.
//!
//! After a relocation the agent stands at a random place, so the observation says nothing about where
//! the platform is; only what the recurrent state kept from the earlier attempts can. The probe takes the
//! greedy policy's evaluation episodes and reads each network's trunk features (what its head reads:
//! the core's state, and with `skip` the observation embedding beside it) at the first observation after
//! every relocation, and 5 and 10 steps on while the agent has not found the platform again. At each
//! offset it fits a linear map from them to the platform's centre by ridge regression on the first half
//! of the episodes. Right after a relocation the agent stood on the platform a step before, so that
//! reading is one-step recall; the later ones show whether the memory holds on the way back. The second
//! half tells how well it generalises: R² over both coordinates, and the mean distance in metres between
//! the read-out and the platform's centre.
//!
//! Two lines frame the networks' figures: the observation itself (no memory; R² near 0) and where the
//! agent first stood on the platform (a perfect memory of the first find, read out with no fit at all;
//! off the centre by at most the platform's radius).

use std::sync::Arc;

use anyhow::{Result, bail};
use contract::Episode;
use policy::rollout::EpisodeInfo;
use tasks::{self, TaskConfig};
use tch::{Device, Kind, Tensor};

use crate::agent::Agent;
use crate::batch::Batch;

/// Ridge penalty of the probe's least squares, per fitted sample.
const RIDGE: f64 = 1e-3;

/// How many steps after a relocation the probe reads: right after it, and twice further on while the
/// agent has not found the platform again, to tell one-step recall (the agent stood on the platform a
/// step before) from a memory held on the way back.
pub const OFFSETS: [usize; 3] = [0, 5, 10];

/// Fewest distinct episodes each half must have points from for an offset to be scored.
const MIN_EPISODES: usize = 10;

/// How well one set of features holds the platform at one offset, on the held-out episodes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Score {
    /// Coefficient of determination over both coordinates (`None`: no fit, or no spread to explain).
    pub r2: Option<f64>,
    /// Mean distance between the read-out and the platform's centre, metres.
    pub error_m: f64,
}

/// One line of the probe's table: a set of features, scored at each of [`OFFSETS`] (`None`: too few
/// points there).
#[derive(Debug, Clone, PartialEq)]
pub struct ProbeLine {
    pub name: String,
    /// Width of the features read (0: no fit).
    pub dims: usize,
    pub scores: Vec<Option<Score>>,
}

/// The probe's result: per offset the points it fitted and tested on, and its lines.
#[derive(Debug, Clone, PartialEq)]
pub struct Probe {
    /// What is read, from which features, and where (the table's first line).
    pub what: String,
    /// The steps the table's columns read at.
    pub offsets: Vec<usize>,
    pub fit: Vec<usize>,
    pub test: Vec<usize>,
    pub lines: Vec<ProbeLine>,
}

impl Probe {
    pub fn print(&self) {
        println!("{}", self.what);
        let head: String =
            self.offsets.iter().map(|k| format!(" {:>8} {:>7}", format!("k={k}: R²"), "error")).collect();
        println!("  {:<52} {:>5}{head}", "features", "dims");
        let counts: String =
            self.fit.iter().zip(&self.test).map(|(f, t)| format!(" {:>16}", format!("{f} / {t}"))).collect();
        println!("  {:<52} {:>5}{counts}", "points (fit / test)", "");
        for l in &self.lines {
            let dims = if l.dims == 0 { "-".to_string() } else { l.dims.to_string() };
            let cells: String = l
                .scores
                .iter()
                .map(|s| match s {
                    Some(s) => {
                        format!(" {:>8} {:>7.3}", s.r2.map_or("-".to_string(), |r| format!("{r:.3}")), s.error_m)
                    }
                    None => format!(" {:>8} {:>7}", "-", "-"),
                })
                .collect();
            println!("  {:<52} {:>5}{cells}", l.name, dims);
        }
    }
}

/// Runs the probe on greedy evaluation episodes of the agent's actor ([`crate::eval::greedy_episodes`];
/// each episode's platform is the one its seed places). It reads `agent`'s actor and critic (and second critic). The partially observed
/// water maze only: the `full` variant shows the platform in the observation.
pub fn memory_probe(task: &TaskConfig, agent: &Agent, runs: &[(Episode, EpisodeInfo)]) -> Result<Probe> {
    if !crate::eval::is_maze(task) {
        bail!("the memory probe reads the water maze's platform; this task is {}", task.name);
    }
    if task.full {
        bail!("the memory probe needs the partially observed water maze; the full variant shows the platform");
    }
    let episodes = runs.len();
    enough_episodes(episodes)?;
    let eps: Vec<Arc<Episode>> = runs.iter().map(|(episode, _)| Arc::new(episode.clone())).collect();
    let relocations: Vec<&[usize]> = runs.iter().map(|(_, info)| info.relocations.as_slice()).collect();
    let platforms: Vec<[f64; 2]> =
        runs.iter().map(|(_, info)| tasks::watermaze::platform_for_seed(info.seed)).collect();
    let od = eps[0].obs_dim;
    let on_platform = |i: usize, j: usize| eps[i].observations[j * od + 4] > 0.5;
    // (episode, observation index) `k` steps after each relocation, where the episode lasts that long and
    // the agent has not stood on the platform again since; split by episode into the fit and test halves.
    let half = episodes / 2;
    let points = |range: std::ops::Range<usize>, k: usize| -> Vec<(usize, usize)> {
        range
            .flat_map(|i| relocations[i].iter().map(move |&r| (i, r)))
            .filter(|&(i, r)| r + k <= eps[i].len() && (r..=r + k).all(|j| !on_platform(i, j)))
            .map(|(i, r)| (i, r + k))
            .collect()
    };
    let sets: Vec<_> = OFFSETS.iter().map(|&k| (points(0..half, k), points(half..episodes, k))).collect();
    let distinct = |set: &[(usize, usize)]| set.iter().map(|p| p.0).collect::<std::collections::BTreeSet<_>>().len();
    let usable: Vec<bool> =
        sets.iter().map(|(f, t)| distinct(f) >= MIN_EPISODES && distinct(t) >= MIN_EPISODES).collect();
    if !usable[0] {
        bail!(
            "the memory probe needs relocations to read at from {MIN_EPISODES} episodes in each half; {} and {} of \
             {episodes} episodes have any (a policy that rarely finds the platform has too few; evaluate more \
             episodes)",
            distinct(&sets[0].0),
            distinct(&sets[0].1)
        );
    }
    let batch = Batch::new(&eps, Device::Cpu);
    let steps = batch.obs.size()[1];
    let target = |set: &[(usize, usize)]| -> Vec<f64> { set.iter().flat_map(|&(i, _)| platforms[i]).collect() };

    let features = trunk_features(agent, &batch);
    let mut lines = Vec::new();
    for (name, f) in features {
        let dims = f.size()[2] as usize;
        let flat = f.reshape([-1, dims as i64]);
        // The rows at `set`'s points, as f64.
        let rows =
            |set: &[(usize, usize)]| rows_at(&flat, set.iter().map(|&(i, j)| i as i64 * steps + j as i64).collect());
        let mut scores = Vec::new();
        for ((fit, test), &ok) in sets.iter().zip(&usable) {
            scores.push(if ok {
                let (r2, error_m) = ridge_fit_test(&rows(fit)?, &target(fit), &rows(test)?, &target(test), dims)?;
                Some(Score { r2, error_m })
            } else {
                None
            });
        }
        lines.push(ProbeLine { name, dims, scores });
    }
    // A perfect memory of the first find: the position at the first observation on the platform.
    let first_on = |i: usize| -> Option<[f64; 2]> {
        let j = (0..=eps[i].len()).find(|&j| on_platform(i, j))?;
        Some([f64::from(eps[i].observations[j * od]), f64::from(eps[i].observations[j * od + 1])])
    };
    let perfect = sets
        .iter()
        .zip(&usable)
        .map(|((_, test), &ok)| {
            let errs: Vec<f64> = test
                .iter()
                .filter_map(|&(i, _)| first_on(i).map(|p| (p[0] - platforms[i][0]).hypot(p[1] - platforms[i][1])))
                .collect();
            ok.then(|| Score { r2: None, error_m: errs.iter().sum::<f64>() / errs.len().max(1) as f64 })
        })
        .collect();
    lines.push(ProbeLine {
        name: "where it first stood on the platform (perfect memory)".to_string(),
        dims: 0,
        scores: perfect,
    });
    Ok(Probe {
        what: "memory probe: the platform's centre read linearly from each network's trunk features k steps after \
               each relocation, before it finds the platform again (ridge regression fitted on the first half of \
               the episodes, R² and error in metres on the other half)"
            .to_string(),
        offsets: OFFSETS.to_vec(),
        fit: sets.iter().map(|s| s.0.len()).collect(),
        test: sets.iter().map(|s| s.1.len()).collect(),
        lines,
    })
}

/// The reacher's target, or the gripper's home (the grip point at the start): what the first observation
/// shows and the later ones hide, as where its `x, y` start in the observation, and its name.
fn shown_first(task: &TaskConfig) -> Result<(tasks::TaskName, usize, &'static str)> {
    let task_name = task.name.parse::<tasks::TaskName>().ok();
    let (task_name, index, name) = match task_name {
        Some(n @ tasks::TaskName::Reacher) => (n, tasks::reacher::TARGET_OBS, "the target"),
        Some(n @ tasks::TaskName::Gripper) => (n, tasks::gripper::GRIP_OBS, "the home"),
        _ => {
            bail!(
                "the first-observation probe reads the reacher's target or the gripper's home; this task is {}",
                task.name
            )
        }
    };
    if task.full {
        bail!(
            "the first-observation probe needs the partially observed {}; the full variant shows {name} at every step",
            task.name
        );
    }
    Ok((task_name, index, name))
}

/// The reacher's and the gripper's memory probe. On greedy evaluation episodes of the agent's actor it
/// reads the target (the home), which the first observation shows, linearly from each network's trunk
/// features at steps 1, `T/4`, `T/2` and `T-1` of every episode: a ridge regression fitted on the first
/// half of the episodes, scored on the other half (R² over both coordinates and the mean error in
/// metres), beside the observation alone (no memory). A critic that reads the first observation
/// (`agent.critic_first_obs`) sees it at every step, so its line is the probe's ceiling. For the reacher a
/// last line gives where the fingertip ends, the error of the policy as a whole, to set beside the
/// actor's memory: a state that holds the target more precisely than the reach ends leaves the rest to
/// the head.
pub fn first_observation_probe(task: &TaskConfig, agent: &Agent, runs: &[(Episode, EpisodeInfo)]) -> Result<Probe> {
    let (task_name, index, name) = shown_first(task)?;
    let episodes = runs.len();
    enough_episodes(episodes)?;
    let eps: Vec<Arc<Episode>> = runs.iter().map(|(episode, _)| Arc::new(episode.clone())).collect();
    let od = eps[0].obs_dim;
    let shown: Vec<[f64; 2]> =
        eps.iter().map(|e| [f64::from(e.observations[index]), f64::from(e.observations[index + 1])]).collect();
    let horizon = eps.iter().map(|e| e.len()).min().unwrap_or(0);
    if horizon < 4 {
        bail!("the first-observation probe needs episodes of at least 4 steps, not {horizon}");
    }
    let offsets = vec![1, horizon / 4, horizon / 2, horizon - 1];
    let half = episodes / 2;
    let batch = Batch::new(&eps, Device::Cpu);
    let steps = batch.obs.size()[1];
    let features = trunk_features(agent, &batch);
    let mut lines = Vec::new();
    for (line, f) in features {
        let dims = f.size()[2] as usize;
        let flat = f.reshape([-1, dims as i64]);
        let rows = |range: std::ops::Range<usize>, k: usize| {
            rows_at(&flat, range.map(|i| i as i64 * steps + k as i64).collect())
        };
        let target = |range: std::ops::Range<usize>| -> Vec<f64> { range.flat_map(|i| shown[i]).collect() };
        let mut scores = Vec::new();
        for &k in &offsets {
            let (r2, error_m) = ridge_fit_test(
                &rows(0..half, k)?,
                &target(0..half),
                &rows(half..episodes, k)?,
                &target(half..episodes),
                dims,
            )?;
            scores.push(Some(Score { r2, error_m }));
        }
        lines.push(ProbeLine { name: line, dims, scores });
    }
    if task_name == tasks::TaskName::Reacher {
        // The fingertip against the target, at the same steps of the test episodes.
        let tip = tasks::reacher::FINGERTIP_OBS;
        let scores = offsets
            .iter()
            .map(|&k| {
                let errs: Vec<f64> = (half..episodes)
                    .map(|i| {
                        let o = &eps[i].observations[k * od..];
                        (f64::from(o[tip]) - shown[i][0]).hypot(f64::from(o[tip + 1]) - shown[i][1])
                    })
                    .collect();
                Some(Score { r2: None, error_m: errs.iter().sum::<f64>() / errs.len() as f64 })
            })
            .collect();
        lines.push(ProbeLine { name: "where the fingertip is (the reach itself)".to_string(), dims: 0, scores });
    }
    Ok(Probe {
        what: format!(
            "memory probe: {name}, shown in the first observation only, read linearly from each network's trunk \
             features at step k of every episode (ridge regression fitted on the first half of the episodes, R² \
             and error in metres on the other half)"
        ),
        fit: vec![half; offsets.len()],
        test: vec![episodes - half; offsets.len()],
        offsets,
        lines,
    })
}

/// Both halves need at least [`MIN_EPISODES`] episodes.
fn enough_episodes(episodes: usize) -> Result<()> {
    if episodes < 2 * MIN_EPISODES {
        bail!(
            "the memory probe needs at least {} episodes (half to fit, half to test), not {episodes}",
            2 * MIN_EPISODES
        );
    }
    Ok(())
}

/// The features each probe reads, by name: the actor's and the critics' trunks over `batch`, and the
/// observation itself.
fn trunk_features(agent: &Agent, batch: &Batch) -> Vec<(String, Tensor)> {
    tch::no_grad(|| {
        let mut f = vec![("actor trunk".to_string(), agent.actor().features(&batch.obs, &batch.prev_action))];
        f.push(("critic trunk".to_string(), agent.critic().features(&batch.obs, &batch.prev_action)));
        if let Some(c2) = agent.twin_critic() {
            f.push(("second critic trunk".to_string(), c2.features(&batch.obs, &batch.prev_action)));
        }
        f.push(("the observation alone (no memory)".to_string(), batch.obs.shallow_clone()));
        f
    })
}

/// The rows `index` of the features `flat` (`[N * T, F]`), as f64.
fn rows_at(flat: &Tensor, index: Vec<i64>) -> Result<Vec<f64>> {
    Ok(Vec::<f64>::try_from(flat.index_select(0, &Tensor::from_slice(&index)).to_kind(Kind::Double).flatten(0, -1))?)
}

/// Fits `y ≈ x β + c` (2 outputs) by ridge regression on the fit rows and scores it on the test rows: R²
/// over both outputs (against the test rows' own mean; `None` where they have no spread) and the mean
/// Euclidean error. The columns are standardised on the fit rows first, so the penalty weighs every
/// feature alike whatever its scale, and the intercept (the fit rows' mean) is not penalised. `x` rows
/// are `dims` wide, `y` rows 2.
pub fn ridge_fit_test(
    x_fit: &[f64],
    y_fit: &[f64],
    x_test: &[f64],
    y_test: &[f64],
    dims: usize,
) -> Result<(Option<f64>, f64)> {
    let matrix = |v: &[f64], w: usize| Tensor::from_slice(v).reshape([-1, w as i64]);
    let (xf, xt, yf, yt) = (matrix(x_fit, dims), matrix(x_test, dims), matrix(y_fit, 2), matrix(y_test, 2));
    let n = xf.size()[0];
    if n == 0 || n != yf.size()[0] || xt.size()[0] != yt.size()[0] || xt.size()[0] == 0 {
        bail!("the probe's features and targets disagree in length, or a half is empty");
    }
    let (mean, std) = (xf.mean_dim(0, true, Kind::Double), xf.std_dim(0, false, true));
    // A constant column carries nothing: dividing its zero deviations by 1 keeps it at zero.
    let std = std.where_self(&std.gt(1e-8), &std.ones_like());
    let (zf, zt) = ((&xf - &mean) / &std, (&xt - &mean) / &std);
    let y_mean = yf.mean_dim(0, true, Kind::Double);
    let gram = zf.tr().matmul(&zf) + Tensor::eye(dims as i64, (Kind::Double, Device::Cpu)) * (RIDGE * n as f64);
    let beta = Tensor::f_linalg_solve(&gram, &zf.tr().matmul(&(&yf - &y_mean)), true)?;
    let pred = zt.matmul(&beta) + y_mean;
    let sse = f64::try_from((&pred - &yt).square().sum(Kind::Double))?;
    let sst = f64::try_from((&yt - yt.mean_dim(0, true, Kind::Double)).square().sum(Kind::Double))?;
    let err = f64::try_from((&pred - &yt).square().sum_dim_intlist(1, false, Kind::Double).sqrt().mean(Kind::Double))?;
    let r2 = (sst > 1e-9 * yt.size()[0] as f64).then(|| 1.0 - sse / sst);
    Ok((r2, err))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::greedy_episodes;

    #[test]
    fn the_ridge_probe_recovers_a_linear_map_and_scores_noise_near_zero() {
        // y = A x + b exactly: R² 1 and no error on held-out rows.
        let mut rng = tasks::rng::SplitMix64::new(7);
        let mut draw = |n: usize| (0..n).map(|_| rng.next_f64() * 2.0 - 1.0).collect::<Vec<f64>>();
        let (x_fit, x_test) = (draw(300 * 3), draw(100 * 3));
        let map = |x: &[f64]| -> Vec<f64> {
            x.chunks(3).flat_map(|r| [0.5 * r[0] - 0.2 * r[2] + 0.1, 0.3 * r[1] + 0.4 * r[2] - 0.2]).collect()
        };
        let (r2, err) = ridge_fit_test(&x_fit, &map(&x_fit), &x_test, &map(&x_test), 3).unwrap();
        let r2 = r2.unwrap();
        assert!(r2 > 0.99, "R² {r2}");
        assert!(err < 0.01, "error {err}");
        // Targets unrelated to the features: R² at most a little above 0 on the test rows.
        let (y_fit, y_test) = (draw(300 * 2), draw(100 * 2));
        let (r2, err) = ridge_fit_test(&x_fit, &y_fit, &x_test, &y_test, 3).unwrap();
        let r2 = r2.unwrap();
        assert!(r2 < 0.05, "R² {r2}");
        assert!(err > 0.5, "error {err}");
        // A column of constants and a test half with one target (no spread): no R², and no failure.
        let x_const: Vec<f64> = x_fit.chunks(3).flat_map(|r| [r[0], 1.0, r[2]]).collect();
        let (r2, _) = ridge_fit_test(&x_const, &map(&x_fit), &x_test[..30], &[0.1, 0.2].repeat(10), 3).unwrap();
        assert_eq!(r2, None);
    }

    #[test]
    fn the_first_observation_probe_reads_the_target_where_the_critic_sees_it_and_refuses_other_tasks() {
        // A critic that reads the first observation holds the target at every step: a linear read-out of
        // its (untrained) trunk explains much of it, which it can only if the probe lines up the features
        // with the right episodes' targets. The observation alone shows the target at step 0 only, and an
        // untrained policy's fingertip does not follow it, so from step 1 on it explains next to nothing.
        let reacher = TaskConfig::new(tasks::TaskName::Reacher);
        let spec = tasks::make(&reacher).unwrap().spec().clone();
        let config = crate::agent::AgentConfig { critic_first_obs: vec![11, 12, 13], ..Default::default() };
        let agent = Agent::new(config, &spec, 1, Device::Cpu).unwrap();
        let snap = Arc::new(agent.snapshot(1));
        let runs = greedy_episodes(tasks::make(&reacher).unwrap(), &snap, 200, crate::eval::EVAL_SEED_BASE).unwrap();
        let probe = first_observation_probe(&reacher, &agent, &runs).unwrap();
        assert_eq!(probe.offsets, vec![1, 20, 40, 79]);
        assert_eq!((probe.fit[0], probe.test[0]), (100, 100));
        let line = |name: &str| probe.lines.iter().find(|l| l.name.starts_with(name)).unwrap();
        for score in line("critic trunk").scores.iter().map(|s| s.unwrap()) {
            assert!(score.r2.unwrap() > 0.4, "{score:?}");
        }
        for score in line("the observation alone").scores.iter().map(|s| s.unwrap()) {
            assert!(score.r2.unwrap() < 0.1, "{score:?}");
        }
        assert!(line("where the fingertip").scores.iter().all(|s| s.unwrap().error_m > 0.0));
        let err = first_observation_probe(&TaskConfig::new(tasks::TaskName::Pendulum), &agent, &runs).unwrap_err();
        assert!(err.to_string().contains("pendulum"), "{err}");
        let err = first_observation_probe(&reacher.clone().full(true), &agent, &runs).unwrap_err();
        assert!(err.to_string().contains("full variant"), "{err}");
        let err = first_observation_probe(&reacher, &agent, &runs[..19]).unwrap_err();
        assert!(err.to_string().contains("at least 20 episodes"), "{err}");
    }

    #[test]
    fn the_probe_refuses_other_tasks_the_full_maze_and_a_policy_that_never_reaches_the_platform() {
        let maze = TaskConfig::new(tasks::TaskName::Watermaze);
        let spec = tasks::make(&maze).unwrap().spec().clone();
        let agent = Agent::new(crate::agent::AgentConfig::default(), &spec, 1, Device::Cpu).unwrap();
        // A policy whose output layer is zero never accelerates: it stays where each episode puts it, at
        // least 0.4 m from the platform's centre, so there is no relocation to read at.
        let mut snap = agent.snapshot(1);
        for t in snap.tensors.iter_mut().filter(|t| t.name.starts_with("out.")) {
            t.data.iter_mut().for_each(|v| *v = 0.0);
        }
        let snap = Arc::new(snap);
        let pendulum = TaskConfig::new(tasks::TaskName::Pendulum);
        let runs = greedy_episodes(tasks::make(&maze).unwrap(), &snap, 20, crate::eval::EVAL_SEED_BASE).unwrap();
        let err = memory_probe(&pendulum, &agent, &runs).unwrap_err().to_string();
        assert!(err.contains("water maze") && err.contains("pendulum"), "{err}");
        let err = memory_probe(&maze.clone().full(true), &agent, &runs).unwrap_err().to_string();
        assert!(err.contains("full variant"), "{err}");
        let err = memory_probe(&maze, &agent, &runs[..19]).unwrap_err().to_string();
        assert!(err.contains("at least 20 episodes"), "{err}");
        let err = memory_probe(&maze, &agent, &runs[..20]).unwrap_err().to_string();
        assert!(err.contains("0 and 0 of 20 episodes"), "{err}");
    }
}
