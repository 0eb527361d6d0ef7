//! The water maze's memory probe: how precisely does each network hold the hidden platform?
//!
//! After a relocation the agent stands at a random place, so the observation says nothing about where
//! the platform is; only what the recurrent state kept from the earlier attempts can. The probe runs the
//! greedy policy on evaluation episodes, reads each network's trunk features (what its head reads: the
//! core's state, and with `skip` the observation embedding beside it) at the first observation after
//! every relocation, and fits a linear map from them to the platform's centre by ridge regression on the
//! first half of the episodes. The second half tells how well it generalises: R² over both coordinates,
//! and the mean distance in metres between the read-out and the platform's centre.
//!
//! Two lines frame the networks' figures: the observation itself (no memory; R² near 0) and where the
//! agent first stood on the platform (a perfect memory of the first find, read out with no fit at all;
//! off the centre by at most the platform's radius).

use std::sync::Arc;

use actor::policy::PolicySnapshot;
use actor::rollout::{Mode, NoiseConfig, Runner};
use actor::tasks::{self, TaskConfig};
use anyhow::{Result, bail};
use tch::{Device, Kind, Tensor};

use crate::agent::Agent;
use crate::batch::Batch;
use crate::eval::EVAL_SEED_BASE;

/// Ridge penalty of the probe's least squares, per fitted sample.
const RIDGE: f64 = 1e-3;

/// One line of the probe's table.
#[derive(Debug, Clone, PartialEq)]
pub struct ProbeLine {
    pub name: String,
    /// Width of the features read (0: no fit).
    pub dims: usize,
    /// Coefficient of determination on the held-out episodes' relocations (`None`: no fit).
    pub r2: Option<f64>,
    /// Mean distance between the read-out and the platform's centre on the held-out relocations, metres.
    pub error_m: f64,
}

/// The probe's result: how many relocations it fitted and tested on, and its lines.
#[derive(Debug, Clone, PartialEq)]
pub struct Probe {
    pub fit: usize,
    pub test: usize,
    pub lines: Vec<ProbeLine>,
}

impl Probe {
    pub fn print(&self) {
        println!(
            "memory probe: the platform's centre read linearly from each network's trunk features at the first \
             step after each relocation (fitted on {} relocations, tested on {} others)",
            self.fit, self.test
        );
        println!("  {:<52} {:>5} {:>6} {:>10}", "features", "dims", "R²", "error (m)");
        for l in &self.lines {
            let dims = if l.dims == 0 { "-".to_string() } else { l.dims.to_string() };
            let r2 = l.r2.map_or("-".to_string(), |r| format!("{r:.3}"));
            println!("  {:<52} {:>5} {:>6} {:>10.3}", l.name, dims, r2, l.error_m);
        }
    }
}

/// Runs the probe on `episodes` greedy evaluation episodes of `snapshot` (the agent's actor), reading
/// `agent`'s actor and critic (and second critic). Water maze only.
pub fn memory_probe(
    task: &TaskConfig,
    agent: &Agent,
    snapshot: &Arc<PolicySnapshot>,
    episodes: usize,
) -> Result<Probe> {
    let maze = tasks::make(task)?;
    if maze.spec().name != tasks::TaskName::Watermaze {
        bail!("the memory probe reads the water maze's platform; this task is {}", task.name);
    }
    if episodes < 4 {
        bail!("the memory probe needs at least 4 episodes (half to fit, half to test), not {episodes}");
    }
    let mut runner = Runner::new(maze, NoiseConfig::None, u64::MAX, 0);
    runner.update_policy(snapshot)?;
    let (mut eps, mut relocations, mut platforms) = (Vec::new(), Vec::new(), Vec::new());
    for i in 0..episodes {
        let seed = EVAL_SEED_BASE + i as u64;
        let (episode, info) = runner.run_episode(seed, Mode::Greedy)?;
        eps.push(Arc::new(episode));
        relocations.push(info.relocations);
        platforms.push(tasks::watermaze::platform_for_seed(seed));
    }
    // (episode, observation index) of every relocation, split by episode into the fit and test halves.
    let half = episodes / 2;
    let points = |range: std::ops::Range<usize>| -> Vec<(usize, usize)> {
        range.flat_map(|i| relocations[i].iter().map(move |&r| (i, r))).collect()
    };
    let (fit, test) = (points(0..half), points(half..episodes));
    if fit.len() < 10 || test.is_empty() {
        bail!(
            "the memory probe needs relocations to read at: {} in the fit half, {} in the test half of {episodes} \
             episodes (a policy that rarely finds the platform has too few; evaluate more episodes)",
            fit.len(),
            test.len()
        );
    }
    let batch = Batch::new(&eps, Device::Cpu);
    let od = eps[0].obs_dim;
    let target = |set: &[(usize, usize)]| -> Vec<f64> { set.iter().flat_map(|&(i, _)| platforms[i]).collect() };
    let (y_fit, y_test) = (target(&fit), target(&test));

    let mut lines = Vec::new();
    let features = tch::no_grad(|| {
        let mut f = vec![("actor trunk".to_string(), agent.actor().features(&batch.obs, &batch.prev_action))];
        f.push(("critic trunk".to_string(), agent.critic().features(&batch.obs, &batch.prev_action)));
        if let Some(c2) = agent.twin_critic() {
            f.push(("second critic trunk".to_string(), c2.features(&batch.obs, &batch.prev_action)));
        }
        f.push(("the observation alone (no memory)".to_string(), batch.obs.shallow_clone()));
        f
    });
    for (name, f) in features {
        let f = f.to_kind(Kind::Double);
        let dims = f.size()[2] as usize;
        let rows = |set: &[(usize, usize)]| -> Result<Vec<f64>> {
            let mut out = Vec::with_capacity(set.len() * dims);
            for &(i, r) in set {
                out.extend(Vec::<f64>::try_from(f.get(i as i64).get(r as i64))?);
            }
            Ok(out)
        };
        let (r2, error_m) = ridge_fit_test(&rows(&fit)?, &y_fit, &rows(&test)?, &y_test, dims)?;
        lines.push(ProbeLine { name, dims, r2: Some(r2), error_m });
    }
    // A perfect memory of the first find: the position at the first observation on the platform.
    let first_on = |i: usize| -> Option<[f64; 2]> {
        eps[i].observations.chunks_exact(od).find(|o| o[4] > 0.5).map(|o| [f64::from(o[0]), f64::from(o[1])])
    };
    let errs: Vec<f64> = test
        .iter()
        .filter_map(|&(i, _)| first_on(i).map(|p| (p[0] - platforms[i][0]).hypot(p[1] - platforms[i][1])))
        .collect();
    lines.push(ProbeLine {
        name: "where it first stood on the platform (perfect memory)".to_string(),
        dims: 0,
        r2: None,
        error_m: errs.iter().sum::<f64>() / errs.len().max(1) as f64,
    });
    Ok(Probe { fit: fit.len(), test: test.len(), lines })
}

/// Fits `y ≈ [x, 1] β` (2 outputs) by ridge regression on the fit rows and scores it on the test rows:
/// R² over both outputs (against the test rows' own mean) and the mean Euclidean error. `x` rows are
/// `dims` wide, `y` rows 2.
pub fn ridge_fit_test(x_fit: &[f64], y_fit: &[f64], x_test: &[f64], y_test: &[f64], dims: usize) -> Result<(f64, f64)> {
    let design = |x: &[f64]| -> Tensor {
        let n = (x.len() / dims) as i64;
        let x = Tensor::from_slice(x).reshape([n, dims as i64]);
        Tensor::cat(&[x, Tensor::ones([n, 1], (Kind::Double, Device::Cpu))], 1)
    };
    let (xf, xt) = (design(x_fit), design(x_test));
    let yf = Tensor::from_slice(y_fit).reshape([-1, 2]);
    let yt = Tensor::from_slice(y_test).reshape([-1, 2]);
    if xf.size()[0] != yf.size()[0] || xt.size()[0] != yt.size()[0] {
        bail!("the probe's features and targets disagree in length");
    }
    let k = dims as i64 + 1;
    let n = xf.size()[0] as f64;
    let gram = xf.tr().matmul(&xf) + Tensor::eye(k, (Kind::Double, Device::Cpu)) * (RIDGE * n);
    let beta = Tensor::f_linalg_solve(&gram, &xf.tr().matmul(&yf), true)?;
    let pred = xt.matmul(&beta);
    let sse = f64::try_from((&pred - &yt).square().sum(Kind::Double))?;
    let sst = f64::try_from((&yt - yt.mean_dim(0, true, Kind::Double)).square().sum(Kind::Double))?;
    let err = f64::try_from((&pred - &yt).square().sum_dim_intlist(1, false, Kind::Double).sqrt().mean(Kind::Double))?;
    Ok((1.0 - sse / sst.max(f64::MIN_POSITIVE), err))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_ridge_probe_recovers_a_linear_map_and_scores_noise_near_zero() {
        // y = A x + b exactly: R² 1 and no error on held-out rows.
        let mut rng = actor::tasks::rng::SplitMix64::new(7);
        let mut draw = |n: usize| (0..n).map(|_| rng.next_f64() * 2.0 - 1.0).collect::<Vec<f64>>();
        let (x_fit, x_test) = (draw(300 * 3), draw(100 * 3));
        let map = |x: &[f64]| -> Vec<f64> {
            x.chunks(3).flat_map(|r| [0.5 * r[0] - 0.2 * r[2] + 0.1, 0.3 * r[1] + 0.4 * r[2] - 0.2]).collect()
        };
        let (r2, err) = ridge_fit_test(&x_fit, &map(&x_fit), &x_test, &map(&x_test), 3).unwrap();
        assert!(r2 > 0.99, "R² {r2}");
        assert!(err < 0.01, "error {err}");
        // Targets unrelated to the features: R² at most a little above 0 on the test rows.
        let (y_fit, y_test) = (draw(300 * 2), draw(100 * 2));
        let (r2, err) = ridge_fit_test(&x_fit, &y_fit, &x_test, &y_test, 3).unwrap();
        assert!(r2 < 0.05, "R² {r2}");
        assert!(err > 0.5, "error {err}");
    }

    #[test]
    fn the_probe_refuses_other_tasks_and_a_policy_that_never_reaches_the_platform() {
        let maze = TaskConfig::new(tasks::TaskName::Watermaze);
        let spec = tasks::make(&maze).unwrap().spec().clone();
        let agent = Agent::new(crate::agent::AgentConfig::default(), &spec, 1, Device::Cpu).unwrap();
        let snap = Arc::new(agent.snapshot(1));
        let pendulum = TaskConfig::new(tasks::TaskName::Pendulum);
        let err = memory_probe(&pendulum, &agent, &snap, 8).unwrap_err().to_string();
        assert!(err.contains("water maze") && err.contains("pendulum"), "{err}");
        let err = memory_probe(&maze, &agent, &snap, 2).unwrap_err().to_string();
        assert!(err.contains("at least 4 episodes"), "{err}");
        // An untrained policy's actions are near zero (the output layer starts small): it never moves
        // far enough to find the platform, so there is no relocation to read at.
        let err = memory_probe(&maze, &agent, &snap, 8).unwrap_err().to_string();
        assert!(err.contains("0 in the fit half, 0 in the test half of 8"), "{err}");
    }
}
