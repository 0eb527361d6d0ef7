//! Task throughput: environment steps per second on one core with random actions, next to the bare MuJoCo
//! step rate of the pendulum model measured in the same run. `hippo-actor bench` prints it.

use std::time::{Duration, Instant};

use mujoco_rs::prelude::{MjData, MjModel};

use contract::{Architecture, PolicyError};
use policy::Policy;
use policy::bench::random_snapshot;
use tasks::rng::SplitMix64;
use tasks::scripted::random_action;
use tasks::{self, TaskConfig, TaskError, TaskName};

/// One row of the benchmark table.
#[derive(Debug, Clone)]
pub struct Row {
    pub label: String,
    pub steps: u64,
    pub seconds: f64,
}

impl Row {
    pub fn steps_per_second(&self) -> f64 {
        self.steps as f64 / self.seconds
    }
}

/// Steps the bare pendulum MJCF with `mj_step` alone (no task code) for about `budget`.
pub fn bare_mujoco_pendulum(budget: Duration) -> Result<Row, TaskError> {
    let model = MjModel::from_xml_string(tasks::pendulum::MJCF)
        .map_err(|e| TaskError::Model { task: TaskName::Pendulum, message: e.to_string() })?;
    let mut data = MjData::new(&model);
    let mut rng = SplitMix64::new(0);
    let (steps, seconds) = timed(budget, |n| {
        for _ in 0..n {
            data.ctrl_mut()[0] = rng.uniform(-1.0, 1.0);
            data.step();
            if data.qvel()[0].abs() > 8.0 {
                data.reset();
            }
        }
    });
    Ok(Row { label: "bare mj_step (pendulum model)".into(), steps, seconds })
}

/// Steps `config`'s task with uniform random actions, resetting at episode ends, for about `budget`.
pub fn task(config: &TaskConfig, budget: Duration) -> Result<Row, TaskError> {
    let mut task = tasks::make(config)?;
    let spec = task.spec().clone();
    let mut obs = vec![0.0f32; spec.obs_dim];
    let mut action = vec![0.0f32; spec.act_dim];
    let mut rng = SplitMix64::new(1);
    let mut seed = 0;
    task.reset(seed, &mut obs)?;
    let mut failure = None;
    let (steps, seconds) = timed(budget, |n| {
        for _ in 0..n {
            random_action(&mut rng, &mut action);
            match task.step(&action, &mut obs) {
                Ok(out) if out.truncated || out.terminated => {
                    seed += 1;
                    if let Err(e) = task.reset(seed, &mut obs) {
                        failure = Some(e);
                    }
                }
                Ok(_) => {}
                Err(e) => failure = Some(e),
            }
        }
    });
    if let Some(e) = failure {
        return Err(e);
    }
    let mut label = spec.name.to_string();
    if let Some(f) = spec.frame {
        label.push_str(&format!(" ({}x{} frames)", f.height, f.width));
    }
    Ok(Row { label, steps, seconds })
}

/// Runs `work(n)` in growing batches until `budget` has passed; returns (iterations, seconds).
fn timed(budget: Duration, mut work: impl FnMut(u64)) -> (u64, f64) {
    work(1000); // warm caches and branch predictors
    let start = Instant::now();
    let mut total = 0;
    let mut batch = 1000;
    while start.elapsed() < budget {
        work(batch);
        total += batch;
        batch = (batch * 2).min(1 << 20);
    }
    (total, start.elapsed().as_secs_f64())
}

/// Microseconds per plain-Rust policy step for `arch` (one observation at a time, as an actor steps).
pub fn policy_step(arch: Architecture, budget: Duration) -> Result<f64, PolicyError> {
    let snapshot = random_snapshot(arch, 3);
    let mut policy = Policy::from_snapshot(&snapshot)?;
    let a = policy.arch().clone();
    let mut state = policy.initial_state();
    let mut rng = SplitMix64::new(4);
    let obs: Vec<f32> = (0..a.obs_dim * 64).map(|_| rng.uniform(-1.0, 1.0) as f32).collect();
    let mut out = vec![0.0f32; a.out_dim()];
    let mut prev = vec![0.0f32; a.act_dim];
    let mut failure = None;
    let mut t = 0usize;
    let (steps, seconds) = timed(budget, |n| {
        for _ in 0..n {
            let o = &obs[(t % 64) * a.obs_dim..][..a.obs_dim];
            if let Err(e) = policy.step(&mut state, o, &prev, &mut out) {
                failure = Some(e);
            }
            prev[0] = out[0].tanh();
            t += 1;
            if t % 200 == 0 {
                state = policy.initial_state();
            }
        }
    });
    match failure {
        Some(e) => Err(e),
        None => Ok(seconds * 1e6 / steps as f64),
    }
}

/// The pendulum-shaped actor of the policy benchmarks for `spec`: LSTM-64, embeddings 32/8, head
/// 128x128, deterministic output.
pub fn lstm64_actor(obs_dim: usize, act_dim: usize) -> Architecture {
    Architecture {
        obs_dim,
        act_dim,
        frame: None,
        conv: vec![],
        obs_embed: 32,
        act_embed: 8,
        core: contract::CoreKind::Lstm,
        hidden: 64,
        head: vec![128, 128],
        output: contract::OutputKind::Deterministic,
        skip: false,
    }
}

/// Steps per second of an actor's stepping loop — `envs` instances of `config`'s task, the LSTM-64
/// policy batched over them, Gaussian exploration noise, whole episodes — for about `budget`.
pub fn actor(config: &TaskConfig, envs: usize, budget: Duration) -> Result<Row, policy::rollout::RolloutError> {
    use policy::rollout::{Mode, NoiseConfig, Runner};
    let tasks = (0..envs).map(|_| tasks::make(config)).collect::<Result<Vec<_>, _>>()?;
    let spec = tasks[0].spec().clone();
    if spec.frame.is_some() {
        return Err(TaskError::Config("the actor benchmark takes tasks without frames".into()).into());
    }
    let mut runner = Runner::batched(tasks, NoiseConfig::Gaussian { sigma: 0.1 }, 0, 5)?;
    runner.update_policy(&std::sync::Arc::new(random_snapshot(lstm64_actor(spec.obs_dim, spec.act_dim), 3)))?;
    let mut steps = 0u64;
    let mut run = |steps: &mut u64| -> Result<(), policy::rollout::RolloutError> {
        let seeds: Vec<u64> = (0..envs as u64).map(|k| runner.seq() + k).collect();
        for (e, _) in runner.run_episodes(&seeds, Mode::Explore)? {
            *steps += e.len() as u64;
        }
        Ok(())
    };
    run(&mut steps)?; // warm-up
    let start = Instant::now();
    steps = 0;
    while start.elapsed() < budget {
        run(&mut steps)?;
    }
    let label = format!("actor, {envs} {} instance{}", spec.name, if envs == 1 { "" } else { "s" });
    Ok(Row { label, steps, seconds: start.elapsed().as_secs_f64() })
}
