//! The actor's side of learning: step a task to the end of an episode with a frozen policy and exploration
//! noise, and hand back the whole episode. Policies change only between episodes (a recurrent state is
//! meaningless under other weights).

use std::sync::Arc;

use contract::Episode;
use serde::{Deserialize, Serialize};

use crate::{OutputKind, Policy, PolicyError, PolicySnapshot};
use tasks::rng::SplitMix64;
use tasks::{Task, TaskError};

/// Training episode seeds stay below this; evaluation seeds are this plus the episode index, so the
/// two never overlap.
pub const EVAL_SEED_BASE: u64 = 1 << 63;

/// The held-out test seeds: this plus the episode index, `2^62` above [`EVAL_SEED_BASE`], so they are
/// neither training seeds nor the seeds of any evaluation during training (which is what recipes are
/// chosen on). `hippo eval --test` reads a checkpoint on these.
pub const TEST_SEED_BASE: u64 = EVAL_SEED_BASE | (1 << 62);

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

/// The task instances, the current policy and the noise processes of one actor. With several instances
/// their episodes run side by side, and each step of the policy is one batched forward pass over them.
#[derive(Debug)]
pub struct Runner {
    tasks: Vec<Box<dyn Task>>,
    policy: Option<Policy>,
    noise: Vec<Noise>,
    rng: SplitMix64,
    actor_id: u64,
    seq: u64,
    obs: Vec<f32>,
    out: Vec<f32>,
    nu: Vec<f32>,
    action: Vec<f32>,
    prev: Vec<f32>,
}

/// What a finished episode also reports, beyond the [`Episode`] itself.
#[derive(Debug, Clone, Default)]
pub struct EpisodeInfo {
    /// The seed the task was reset with.
    pub seed: u64,
    pub success: Option<bool>,
    /// Per attempt (water maze): steps from the attempt's start to reaching the goal.
    pub attempt_steps: Vec<usize>,
    /// Per relocation (water maze): the step after which the task moved the agent, counted from 1 as
    /// `Episode::observations` index the observation that shows the new place.
    pub relocations: Vec<usize>,
}

impl Runner {
    pub fn new(task: Box<dyn Task>, noise: NoiseConfig, actor_id: u64, rng_seed: u64) -> Self {
        Self::batched(vec![task], noise, actor_id, rng_seed).expect("one task is always a valid batch")
    }

    /// Several instances of one task, stepped together by [`Runner::run_episodes`].
    pub fn batched(
        tasks: Vec<Box<dyn Task>>,
        noise: NoiseConfig,
        actor_id: u64,
        rng_seed: u64,
    ) -> Result<Self, TaskError> {
        let Some(first) = tasks.first() else {
            return Err(TaskError::Config("an actor needs at least one task instance".into()));
        };
        let spec = first.spec().clone();
        if let Some(other) = tasks.iter().find(|t| t.spec() != &spec) {
            return Err(TaskError::Config(format!(
                "task instances of one actor must be alike: {} and {}",
                spec.name,
                other.spec().name
            )));
        }
        let n = tasks.len();
        Ok(Runner {
            tasks,
            policy: None,
            noise: (0..n).map(|_| Noise { config: noise.clone(), state: vec![0.0; spec.act_dim] }).collect(),
            rng: SplitMix64::new(rng_seed),
            actor_id,
            seq: 0,
            obs: vec![0.0; n * spec.obs_dim],
            out: vec![0.0; n * 2 * spec.act_dim],
            nu: vec![0.0; n * spec.act_dim],
            action: vec![0.0; n * spec.act_dim],
            prev: vec![0.0; n * spec.act_dim],
        })
    }

    pub fn task(&self) -> &dyn Task {
        self.tasks[0].as_ref()
    }

    /// How many episodes [`Runner::run_episodes`] runs at once.
    /// The actor id its episodes are keyed with.
    pub fn actor_id(&self) -> u64 {
        self.actor_id
    }

    pub fn instances(&self) -> usize {
        self.tasks.len()
    }

    /// Swaps in a new snapshot if it is newer than the current one (call between episodes only).
    pub fn update_policy(&mut self, snapshot: &Arc<PolicySnapshot>) -> Result<bool, PolicyError> {
        if self.policy.as_ref().is_some_and(|p| p.version() >= snapshot.version) {
            return Ok(false);
        }
        self.set_policy(snapshot)?;
        Ok(true)
    }

    /// Acts with `snapshot` from the next episode on, whatever its version (an evaluation of an older
    /// snapshot than the one in use); refused when its sizes are not the task's.
    pub fn set_policy(&mut self, snapshot: &Arc<PolicySnapshot>) -> Result<(), PolicyError> {
        let policy = Policy::from_snapshot(snapshot)?;
        let (a, s) = (policy.arch(), self.tasks[0].spec());
        if a.obs_dim != s.obs_dim || a.act_dim != s.act_dim {
            return Err(PolicyError::Architecture(format!(
                "snapshot for obs_dim {} act_dim {} cannot drive {} (obs_dim {}, act_dim {})",
                a.obs_dim, a.act_dim, s.name, s.obs_dim, s.act_dim
            )));
        }
        self.policy = Some(policy);
        Ok(())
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

    /// Runs one whole episode from `seed` (a runner of one instance). Without a policy, every mode acts
    /// randomly.
    pub fn run_episode(&mut self, seed: u64, mode: Mode) -> Result<(Episode, EpisodeInfo), RolloutError> {
        let mut done = self.run_episodes(&[seed], mode)?;
        Ok(done.remove(0))
    }

    /// Runs one whole episode on every instance, instance `k` from `seeds[k]` with sequence number
    /// `seq() + k`; returns them in that order once all have ended.
    pub fn run_episodes(&mut self, seeds: &[u64], mode: Mode) -> Result<Vec<(Episode, EpisodeInfo)>, RolloutError> {
        let n = self.tasks.len();
        if seeds.len() != n {
            return Err(TaskError::Config(format!("{} seeds for {n} task instances", seeds.len())).into());
        }
        let spec = self.tasks[0].spec().clone();
        let (od, ad) = (spec.obs_dim, spec.act_dim);
        let mut episodes: Vec<Episode> = (0..n)
            .map(|k| Episode {
                actor_id: self.actor_id,
                seq: self.seq + k as u64,
                policy_version: self.policy_version(),
                obs_dim: od,
                act_dim: ad,
                observations: Vec::with_capacity((spec.horizon + 1) * od),
                actions: Vec::with_capacity(spec.horizon * ad),
                rewards: Vec::with_capacity(spec.horizon),
                terminated: false,
                truncated: false,
            })
            .collect();
        let mut infos: Vec<EpisodeInfo> =
            seeds.iter().map(|&seed| EpisodeInfo { seed, ..Default::default() }).collect();
        let mut attempt_start = vec![0; n];
        let mut running = vec![true; n];
        for (k, task) in self.tasks.iter_mut().enumerate() {
            task.reset(seeds[k], &mut self.obs[k * od..][..od])?;
            episodes[k].observations.extend_from_slice(&self.obs[k * od..][..od]);
            self.noise[k].reset();
        }
        let mut state = self.policy.as_ref().map(|p| p.initial_states(n));
        self.prev.fill(0.0);
        while running.iter().any(|&r| r) {
            match (&mut self.policy, &mut state, mode) {
                (Some(policy), Some(state), Mode::Explore | Mode::Greedy) => {
                    let o = policy.arch().out_dim();
                    policy.step_batch(state, &self.obs, &self.prev, &mut self.out[..n * o])?;
                    let gaussian = policy.arch().output == OutputKind::Gaussian;
                    for k in (0..n).filter(|&k| running[k]) {
                        let nu = &mut self.nu[k * ad..][..ad];
                        for v in nu.iter_mut() {
                            *v = if gaussian && mode == Mode::Explore { self.rng.normal() as f32 } else { 0.0 };
                        }
                        let action = &mut self.action[k * ad..][..ad];
                        policy.action(&self.out[k * o..][..o], nu, action);
                        if !gaussian && mode == Mode::Explore {
                            for (j, a) in action.iter_mut().enumerate() {
                                let noise = self.noise[k].sample(&mut self.rng, j);
                                *a = (f64::from(*a) + noise).clamp(-1.0, 1.0) as f32;
                            }
                        }
                    }
                }
                _ => {
                    for k in (0..n).filter(|&k| running[k]) {
                        for a in &mut self.action[k * ad..][..ad] {
                            *a = self.rng.uniform(-1.0, 1.0) as f32;
                        }
                    }
                }
            }
            for k in 0..n {
                if !running[k] {
                    continue;
                }
                let (action, obs) = (&self.action[k * ad..][..ad], &mut self.obs[k * od..][..od]);
                let out = self.tasks[k].step(action, obs)?;
                let e = &mut episodes[k];
                e.actions.extend_from_slice(action);
                e.rewards.push(out.reward);
                e.observations.extend_from_slice(obs);
                let t = e.rewards.len();
                match out.event {
                    Some(tasks::TaskEvent::GoalReached) => infos[k].attempt_steps.push(t - attempt_start[k]),
                    Some(tasks::TaskEvent::Relocated) => {
                        attempt_start[k] = t;
                        infos[k].relocations.push(t);
                    }
                    None => {}
                }
                if out.terminated || out.truncated {
                    e.terminated = out.terminated;
                    e.truncated = out.truncated && !out.terminated;
                    infos[k].success = self.tasks[k].success();
                    running[k] = false;
                }
            }
            self.prev.copy_from_slice(&self.action);
        }
        self.seq += n as u64;
        Ok(episodes.into_iter().zip(infos).collect())
    }
}

/// What an acting loop is wired to: where its policy comes from and where its episodes go. The embedded
/// mode wires it to a shared "newest snapshot" slot and a channel to the learner's thread; the actor
/// process to the learner's snapshot stream and the uploader to replay. [`act`] is the loop itself.
pub trait Wiring {
    /// Whether to run another round of episodes.
    fn running(&mut self, runner: &Runner) -> bool;
    /// The newest snapshot, read between episodes only (`None`: keep acting with the current one).
    fn newest(&mut self) -> Option<Arc<PolicySnapshot>>;
    /// A snapshot [`Runner::update_policy`] refused; the runner keeps its current policy unless this
    /// returns the error, which ends the loop.
    fn refused(&mut self, error: PolicyError) -> Result<(), PolicyError>;
    /// Whether the next round is warm-up: random actions instead of the policy.
    fn warming_up(&mut self, runner: &Runner) -> bool;
    /// Takes a finished episode; `false` ends the loop (the other side has gone).
    fn send(&mut self, episode: Episode, info: EpisodeInfo) -> bool;
}

/// The acting loop of both modes: while `wiring` is running, take its newest snapshot (only here, between
/// episodes), run one episode on every instance of `runner` from the training seeds of `run_seed` —
/// random actions while warming up, else the policy with its exploration noise — and send each on.
pub fn act(runner: &mut Runner, run_seed: u64, wiring: &mut impl Wiring) -> Result<(), RolloutError> {
    while wiring.running(runner) {
        if let Some(snapshot) = wiring.newest()
            && let Err(e) = runner.update_policy(&snapshot)
        {
            wiring.refused(e)?;
        }
        let mode = if wiring.warming_up(runner) { Mode::Random } else { Mode::Explore };
        let first = runner.seq();
        let seeds: Vec<u64> = (first..first + runner.instances() as u64)
            .map(|seq| training_seed(run_seed, runner.actor_id(), seq))
            .collect();
        for (episode, info) in runner.run_episodes(&seeds, mode)? {
            if !wiring.send(episode, info) {
                return Ok(());
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use tasks::{TaskConfig, TaskName, make};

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
