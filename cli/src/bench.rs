//! Learner throughput on synthetic episodes of the pendulum's shape (2 observations, 1 action) or of a
//! training config's task, timed per phase. `hippo bench-learner` prints it; `scripts/bench_learner_torch.py` is the same update in
//! PyTorch for a side-by-side comparison.

use std::sync::Arc;
use std::time::Instant;

use anyhow::Result;
use contract::EpisodeBuffer;
use contract::{Episode, Sampling};
use tasks::rng::SplitMix64;
use tasks::{TaskName, TaskSpec};
use tch::Device;

use learner::agent::{Agent, AgentConfig};
use learner::batch::Batch;

#[derive(Debug, Clone)]
pub struct LearnerBench {
    pub batch: usize,
    pub steps: usize,
    pub updates: usize,
    pub threads: i32,
    /// The update's critic and actor halves ran side by side, each on half the threads.
    pub split: bool,
    pub device: Device,
    pub total_s: f64,
    pub sample_s: f64,
    pub forward_s: f64,
    pub backward_s: f64,
    pub optimizer_s: f64,
    pub critic_half_s: f64,
    pub actor_half_s: f64,
    pub wait_s: f64,
}

impl LearnerBench {
    pub fn print(&self) {
        println!("machine: {}", policy::bench::machine());
        let how = if self.split { "critic and actor halves side by side" } else { "one half after the other" };
        println!(
            "learner update, batch {} episodes x {} steps, device {:?}, {} libtorch threads, {how}",
            self.batch, self.steps, self.device, self.threads
        );
        let n = self.updates as f64;
        println!("updates/s: {:.1}", n / self.total_s);
        println!(
            "per update (ms): sample+batch {:.2}, forward {:.2}, backward {:.2}, optimizer {:.2} (the three summed \
             over both halves' threads), wall total {:.2}",
            1e3 * self.sample_s / n,
            1e3 * self.forward_s / n,
            1e3 * self.backward_s / n,
            1e3 * self.optimizer_s / n,
            1e3 * self.total_s / n
        );
        println!(
            "per update (ms): critic's half {:.2}, actor's half {:.2}, of which waiting for the other {:.2} \
             (both halves' waits summed)",
            1e3 * self.critic_half_s / n,
            1e3 * self.actor_half_s / n,
            1e3 * self.wait_s / n
        );
    }
}

/// The pendulum's shape (2 observations, 1 action) with episodes of `steps` steps.
pub fn pendulum_shaped(steps: usize) -> TaskSpec {
    TaskSpec {
        name: TaskName::Pendulum,
        full: false,
        obs_dim: 2,
        act_dim: 1,
        horizon: steps,
        control_dt: 0.05,
        frame: None,
    }
}

/// `updates` timed updates of `config`'s agent on batches of `batch` synthetic full-length episodes of
/// `spec`'s shape (uniform values in [-1, 1]; pixel observations in [0, 1]).
pub fn learner(
    config: AgentConfig,
    spec: &TaskSpec,
    batch: usize,
    updates: usize,
    split: bool,
    device: Device,
) -> Result<LearnerBench> {
    let (steps, obs_dim, act_dim) = (spec.horizon, spec.obs_dim, spec.act_dim);
    let mut agent = Agent::new(config, spec, 0, device).map_err(anyhow::Error::msg)?;
    let threads = tch::get_num_threads();
    agent.set_threads(if split { threads.max(1) as usize } else { 0 }).map_err(anyhow::Error::msg)?;
    let mut rng = SplitMix64::new(1);
    let mut buffer = EpisodeBuffer::new(64 * steps);
    for seq in 0..64 {
        let mut v = |n: usize| (0..n).map(|_| rng.uniform(-1.0, 1.0) as f32).collect::<Vec<_>>();
        let mut observations = v((steps + 1) * obs_dim);
        if spec.frame.is_some() {
            observations.iter_mut().for_each(|x| *x = 0.5 + 0.5 * *x);
        }
        let (actions, rewards) = (v(steps * act_dim), v(steps));
        let e = Episode {
            actor_id: 0,
            seq,
            policy_version: 0,
            obs_dim,
            act_dim,
            observations,
            actions,
            rewards,
            terminated: false,
            truncated: true,
        };
        buffer.insert(e)?;
    }
    let mut draw = SplitMix64::new(2);
    let mut sample = |buffer: &EpisodeBuffer| -> Vec<Arc<Episode>> {
        buffer.sample(batch, Sampling::Uniform, |k| draw.next_u64() % k)
    };
    for _ in 0..5 {
        let b = Batch::new(&sample(&buffer), device);
        agent.update(&b);
    }
    let mut r = LearnerBench {
        batch,
        steps,
        updates,
        threads,
        split: split && threads >= 2 && device == Device::Cpu,
        device,
        total_s: 0.0,
        sample_s: 0.0,
        forward_s: 0.0,
        backward_s: 0.0,
        optimizer_s: 0.0,
        critic_half_s: 0.0,
        actor_half_s: 0.0,
        wait_s: 0.0,
    };
    let start = Instant::now();
    for _ in 0..updates {
        let t = Instant::now();
        let b = Batch::new(&sample(&buffer), device);
        r.sample_s += t.elapsed().as_secs_f64();
        let s = agent.update(&b);
        r.forward_s += s.forward_s;
        r.backward_s += s.backward_s;
        r.optimizer_s += s.optimizer_s;
        r.critic_half_s += s.critic_half_s;
        r.actor_half_s += s.actor_half_s;
        r.wait_s += s.wait_s;
    }
    r.total_s = start.elapsed().as_secs_f64();
    Ok(r)
}
