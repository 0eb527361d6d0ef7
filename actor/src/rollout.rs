//! The actor's side of learning: step a task to the end of an episode with a frozen policy and exploration
//! noise, and hand back the whole episode. Policies change only between episodes (a recurrent state is
//! meaningless under other weights).

use std::sync::Arc;

use replay::Episode;
use serde::{Deserialize, Serialize};

use crate::policy::{OutputKind, Policy, PolicyError, PolicySnapshot};
use crate::tasks::rng::SplitMix64;
use crate::tasks::{Task, TaskError};

/// Training episode seeds stay below this; evaluation seeds are this plus the episode index, so the
/// two never overlap.
pub const EVAL_SEED_BASE: u64 = 1 << 63;

/// The seed of episode `seq` of actor `actor_id` in a run seeded `run_seed` (embedded and distributed
/// actors alike): below [`EVAL_SEED_BASE`], so never an evaluation seed.
pub fn training_seed(run_seed: u64, actor_id: u64, seq: u64) -> u64 {
    let mut r = SplitMix64::new(run_seed ^ actor_id.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ seq.rotate_left(32));
    r.next_u64() % EVAL_SEED_BASE
}

/// Exploration noise added to a deterministic policy's actions (Gaussian policies sample their own).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, tag = "kind", rename_all = "lowercase")]
pub enum NoiseConfig {
    /// No noise.
    None,
    /// Independent `N(0, sigma^2)` per step and dimension.
    Gaussian { sigma: f64 },
    /// Ornstein–Uhlenbeck: `x <- x + theta (0 - x) dt + sigma sqrt(dt) N(0, 1)` with `dt = 1`, reset to 0
    /// at every episode start.
    Ou { theta: f64, sigma: f64 },
}

impl Default for NoiseConfig {
    fn default() -> Self {
        NoiseConfig::Gaussian { sigma: 0.1 }
    }
}

impl NoiseConfig {
    pub fn validate(&self) -> Result<(), String> {
        match *self {
            NoiseConfig::None => Ok(()),
            NoiseConfig::Gaussian { sigma } if sigma >= 0.0 && sigma.is_finite() => Ok(()),
            NoiseConfig::Ou { theta, sigma } if (0.0..=1.0).contains(&theta) && sigma >= 0.0 && sigma.is_finite() => {
                Ok(())
            }
            _ => Err(format!("invalid noise {self:?}: sigma must be >= 0 and OU theta in [0, 1]")),
        }
    }
}

#[derive(Debug)]
struct Noise {
    config: NoiseConfig,
    state: Vec<f64>,
}

impl Noise {
    fn reset(&mut self) {
        self.state.iter_mut().for_each(|x| *x = 0.0);
    }

    fn sample(&mut self, rng: &mut SplitMix64, j: usize) -> f64 {
        match self.config {
            NoiseConfig::None => 0.0,
            NoiseConfig::Gaussian { sigma } => sigma * rng.normal(),
            NoiseConfig::Ou { theta, sigma } => {
                let x = &mut self.state[j];
                *x += -theta * *x + sigma * rng.normal();
                *x
            }
        }
    }
}

/// How the next episode chooses its actions.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// Uniform random actions (warm-up episodes).
    Random,
    /// The policy plus exploration noise (Gaussian policies: a sample).
    Explore,
    /// The deterministic policy, no noise (evaluation).
    Greedy,
}

#[derive(Debug, thiserror::Error)]
pub enum RolloutError {
    #[error(transparent)]
    Task(#[from] TaskError),
    #[error(transparent)]
    Policy(#[from] PolicyError),
}

/// One task instance, the current policy and the noise process of one actor.
#[derive(Debug)]
pub struct Runner {
    task: Box<dyn Task>,
    policy: Option<Policy>,
    noise: Noise,
    rng: SplitMix64,
    actor_id: u64,
    seq: u64,
    obs: Vec<f32>,
    out: Vec<f32>,
    nu: Vec<f32>,
    action: Vec<f32>,
}

/// What a finished episode also reports, beyond the [`Episode`] itself.
#[derive(Debug, Clone, Default)]
pub struct EpisodeInfo {
    pub success: Option<bool>,
    /// Per attempt (water maze): steps from the attempt's start to reaching the goal.
    pub attempt_steps: Vec<usize>,
}

impl Runner {
    pub fn new(task: Box<dyn Task>, noise: NoiseConfig, actor_id: u64, rng_seed: u64) -> Self {
        let spec = task.spec().clone();
        Runner {
            task,
            policy: None,
            noise: Noise { config: noise, state: vec![0.0; spec.act_dim] },
            rng: SplitMix64::new(rng_seed),
            actor_id,
            seq: 0,
            obs: vec![0.0; spec.obs_dim],
            out: vec![0.0; 2 * spec.act_dim],
            nu: vec![0.0; spec.act_dim],
            action: vec![0.0; spec.act_dim],
        }
    }

    pub fn task(&self) -> &dyn Task {
        self.task.as_ref()
    }

    /// Swaps in a new snapshot if it is newer than the current one (call between episodes only).
    pub fn update_policy(&mut self, snapshot: &Arc<PolicySnapshot>) -> Result<bool, PolicyError> {
        if self.policy.as_ref().is_some_and(|p| p.version() >= snapshot.version) {
            return Ok(false);
        }
        let policy = Policy::from_snapshot(snapshot)?;
        let (a, s) = (policy.arch(), self.task.spec());
        if a.obs_dim != s.obs_dim || a.act_dim != s.act_dim {
            return Err(PolicyError::Architecture(format!(
                "snapshot for obs_dim {} act_dim {} cannot drive {} (obs_dim {}, act_dim {})",
                a.obs_dim, a.act_dim, s.name, s.obs_dim, s.act_dim
            )));
        }
        self.policy = Some(policy);
        Ok(true)
    }

    /// The sequence number the next episode gets.
    pub fn seq(&self) -> u64 {
        self.seq
    }

    /// Continues numbering at `seq` (a resumed actor must not reuse its keys).
    pub fn set_seq(&mut self, seq: u64) {
        self.seq = seq;
    }

    pub fn policy_version(&self) -> u64 {
        self.policy.as_ref().map_or(0, Policy::version)
    }

    /// Runs one whole episode from `seed`. Without a policy, every mode acts randomly.
    pub fn run_episode(&mut self, seed: u64, mode: Mode) -> Result<(Episode, EpisodeInfo), RolloutError> {
        let spec = self.task.spec().clone();
        let (od, ad) = (spec.obs_dim, spec.act_dim);
        let mut episode = Episode {
            actor_id: self.actor_id,
            seq: self.seq,
            policy_version: self.policy_version(),
            obs_dim: od,
            act_dim: ad,
            observations: Vec::with_capacity((spec.horizon + 1) * od),
            actions: Vec::with_capacity(spec.horizon * ad),
            rewards: Vec::with_capacity(spec.horizon),
            terminated: false,
            truncated: false,
        };
        let mut info = EpisodeInfo::default();
        let mut attempt_start = 0;
        self.task.reset(seed, &mut self.obs)?;
        episode.observations.extend_from_slice(&self.obs);
        self.noise.reset();
        let mut state = self.policy.as_ref().map(Policy::initial_state);
        let mut prev = vec![0.0f32; ad];
        loop {
            match (&mut self.policy, &mut state, mode) {
                (Some(policy), Some(state), Mode::Explore | Mode::Greedy) => {
                    let out = &mut self.out[..policy.arch().out_dim()];
                    policy.step(state, &self.obs, &prev, out)?;
                    let gaussian = policy.arch().output == OutputKind::Gaussian;
                    for nu in &mut self.nu {
                        *nu = if gaussian && mode == Mode::Explore { self.rng.normal() as f32 } else { 0.0 };
                    }
                    policy.action(out, &self.nu, &mut self.action);
                    if !gaussian && mode == Mode::Explore {
                        for j in 0..ad {
                            let n = self.noise.sample(&mut self.rng, j);
                            self.action[j] = (f64::from(self.action[j]) + n).clamp(-1.0, 1.0) as f32;
                        }
                    }
                }
                _ => {
                    for a in &mut self.action {
                        *a = self.rng.uniform(-1.0, 1.0) as f32;
                    }
                }
            }
            let out = self.task.step(&self.action, &mut self.obs)?;
            episode.actions.extend_from_slice(&self.action);
            episode.rewards.push(out.reward);
            episode.observations.extend_from_slice(&self.obs);
            prev.copy_from_slice(&self.action);
            let t = episode.rewards.len();
            match out.event {
                Some(crate::tasks::TaskEvent::GoalReached) => info.attempt_steps.push(t - attempt_start),
                Some(crate::tasks::TaskEvent::Relocated) => attempt_start = t,
                None => {}
            }
            if out.terminated || out.truncated {
                episode.terminated = out.terminated;
                episode.truncated = out.truncated && !out.terminated;
                break;
            }
        }
        info.success = self.task.success();
        self.seq += 1;
        Ok((episode, info))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tasks::{TaskConfig, TaskName, make};

    #[test]
    fn random_episodes_are_whole_and_valid() {
        let task = make(&TaskConfig::new(TaskName::Pendulum)).unwrap();
        let mut r = Runner::new(task, NoiseConfig::default(), 3, 1);
        let (e, info) = r.run_episode(7, Mode::Random).unwrap();
        assert_eq!((e.len(), e.actor_id, e.seq), (200, 3, 0));
        e.validate().unwrap();
        assert!(e.truncated && !e.terminated);
        assert!(info.success.is_some());
        let (e2, _) = r.run_episode(7, Mode::Random).unwrap();
        assert_eq!(e2.seq, 1);
        assert_eq!(e.observations[..2], e2.observations[..2], "same seed, same start");
    }

    #[test]
    fn ou_noise_is_correlated_and_gaussian_is_not() {
        let mut rng = SplitMix64::new(0);
        let mut ou = Noise { config: NoiseConfig::Ou { theta: 0.15, sigma: 0.2 }, state: vec![0.0] };
        let mut g = Noise { config: NoiseConfig::Gaussian { sigma: 0.2 }, state: vec![0.0] };
        let corr = |n: &mut Noise, rng: &mut SplitMix64| {
            let xs: Vec<f64> = (0..5000).map(|_| n.sample(rng, 0)).collect();
            let m = xs.iter().sum::<f64>() / xs.len() as f64;
            let var = xs.iter().map(|x| (x - m).powi(2)).sum::<f64>();
            xs.windows(2).map(|w| (w[0] - m) * (w[1] - m)).sum::<f64>() / var
        };
        // Lag-1 autocorrelation of OU is 1 - theta = 0.85.
        assert!((corr(&mut ou, &mut rng) - 0.85).abs() < 0.05);
        assert!(corr(&mut g, &mut rng).abs() < 0.05);
    }
}
