//! The agent's config: the algorithm (RDPG, RSVG(0), DDPG), the networks' sizes, the learning rates and
//! their decay, the update's options (twin critics, target smoothing, observation scales), with their
//! defaults and their validation. `[agent]` of a training config; checkpoints save it, and a checkpoint
//! is only loaded into an agent of the same config.

use contract::{CoreKind, OutputKind};
use serde::{Deserialize, Serialize};
use tasks::TaskSpec;

use crate::nets::NetConfig;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Algorithm {
    /// Recurrent deterministic policy gradient (Algorithm 1).
    Rdpg,
    /// Recurrent stochastic value gradient, SVG(0) (Algorithm 2).
    Rsvg0,
    /// Feed-forward DDPG: both networks' cores are forced to `none`.
    Ddpg,
}

/// The algorithm's hyperparameters. Every field has a default; presets live in `configs/`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AgentConfig {
    /// `rdpg`, `rsvg0` or `ddpg`. Default `rdpg`.
    pub algorithm: Algorithm,
    /// Discount. Default 0.99.
    pub gamma: f64,
    /// Soft target update rate. Default 0.005.
    pub tau: f64,
    /// Adam learning rate of the actor. Default 3e-4.
    pub actor_lr: f64,
    /// Adam learning rate of the critic. Default 3e-4.
    pub critic_lr: f64,
    /// Multiplies the learning rate of the recurrent cores' weights (RESeL uses < 1). Default 1.
    pub rnn_lr_scale: f64,
    /// Global gradient-norm clip per network; 0 turns it off. Default 10.
    pub grad_clip: f64,
    /// Target policy smoothing (TD3): std of the Gaussian noise added to target actions of deterministic
    /// policies; 0 turns it off. Default 0.
    pub target_noise: f64,
    /// Clip of the target policy noise. Default 0.5.
    pub target_noise_clip: f64,
    /// TD3's clipped double Q: a second critic (own weights, target and optimiser, initialised after
    /// everything else so the rest of a seed's networks are unchanged); the critic targets take the
    /// smaller of the two target critics' values, both critics regress on them, the actor follows the
    /// first. It counters the over-estimation an actor would otherwise exploit where one critic is wrong.
    /// The logged critic loss is the two critics' mean; `q_mean` and `critic_grad_norm` are the first
    /// critic's, `critic2_grad_norm` the second's. Default false.
    pub twin_critics: bool,
    /// Weight of a penalty on the squared pre-`tanh` actions in the actor's loss,
    /// `-Q(h_t, a_t) + action_reg * |u_t|^2` with `a_t = tanh(u_t)`; 0 turns it off. It keeps a policy
    /// from saturating its `tanh` where the critic's action gradient is still noise (a saturated `tanh`
    /// passes no gradient back, and a sparse-reward task can leave the policy pinned there). Default 0.
    pub action_reg: f64,
    /// A linear learning-rate decay over the run's updates (`[agent.lr_decay]`); absent, both learning
    /// rates stay where they are set. Default absent.
    pub lr_decay: Option<LrDecay>,
    /// Observation features (indices into the observation) of each episode's first observation `o_1`
    /// that the critics read beside every `o_t`, e.g. `[11, 12, 13]` on the reacher (the target and its
    /// visibility flag, shown in `o_1` only). `o_1` is part of every history, so the critic keeps the paper's
    /// form, a function of the history `Q(h_t, a_t)`; it is only spared carrying those values through its
    /// own core, and its action gradient then points at what `o_1` showed from the first update on. The
    /// actor is unchanged: it must still remember them itself. A deviation from the paper's setup, whose
    /// critic reads the history through its core alone. Low-dimensional features only (not a pixel
    /// task's frame). Default `[]`.
    pub critic_first_obs: Vec<usize>,
    /// One factor per observation feature, by which every network (actor, critics and their targets)
    /// multiplies the feature before reading it, e.g. to bring the reacher's positions, within 0.3 m of
    /// the base, to the scale of its cosines. Empty: every factor 1. Snapshots fold the factors into
    /// the actor's observation embedding, so actors and recorded episodes keep the task's raw
    /// observations. Low-dimensional tasks only (not a pixel task's frame). Default `[]`.
    pub obs_scale: Vec<f64>,
    /// Actor network.
    pub actor: NetConfig,
    /// Critic network.
    pub critic: NetConfig,
}

impl Default for AgentConfig {
    fn default() -> Self {
        AgentConfig {
            algorithm: Algorithm::Rdpg,
            gamma: 0.99,
            tau: 0.005,
            actor_lr: 3e-4,
            critic_lr: 3e-4,
            rnn_lr_scale: 1.0,
            grad_clip: 10.0,
            target_noise: 0.0,
            target_noise_clip: 0.5,
            twin_critics: false,
            action_reg: 0.0,
            lr_decay: None,
            critic_first_obs: Vec::new(),
            obs_scale: Vec::new(),
            actor: NetConfig::default(),
            critic: NetConfig::default(),
        }
    }
}

/// Both learning rates (actor, critic, twin critic) run at their set values up to update `from`, fall
/// linearly to `final_factor` times those values by update `to`, and stay there.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LrDecay {
    /// The update the decay starts at.
    pub from: u64,
    /// The update it ends at (> `from`).
    pub to: u64,
    /// The learning rates' multiplier from update `to` on, in (0, 1].
    pub final_factor: f64,
}

impl LrDecay {
    /// The learning rates' multiplier for an update taken after `updates` updates.
    pub fn factor(&self, updates: u64) -> f64 {
        if updates <= self.from {
            1.0
        } else if updates >= self.to {
            self.final_factor
        } else {
            let done = (updates - self.from) as f64 / (self.to - self.from) as f64;
            1.0 + done * (self.final_factor - 1.0)
        }
    }
}

impl AgentConfig {
    /// The learning rates' multiplier for an update taken after `updates` updates (1 without a decay).
    pub fn lr_factor(&self, updates: u64) -> f64 {
        self.lr_decay.map_or(1.0, |d| d.factor(updates))
    }

    pub fn validate(&self) -> Result<(), String> {
        let positive =
            [("actor_lr", self.actor_lr), ("critic_lr", self.critic_lr), ("rnn_lr_scale", self.rnn_lr_scale)];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("{name} must be positive, got {v}"));
            }
        }
        if !(0.0..=1.0).contains(&self.gamma) {
            return Err(format!("gamma must be in [0, 1], got {}", self.gamma));
        }
        if !(self.tau > 0.0 && self.tau <= 1.0) {
            return Err(format!("tau must be in (0, 1], got {}", self.tau));
        }
        if !(self.grad_clip >= 0.0
            && self.target_noise >= 0.0
            && self.target_noise_clip >= 0.0
            && self.action_reg >= 0.0
            && self.action_reg.is_finite())
        {
            return Err("grad_clip, target_noise, target_noise_clip and action_reg must be >= 0".into());
        }
        if let Some(d) = self.lr_decay {
            if d.to <= d.from {
                return Err(format!("lr_decay: to ({}) must be after from ({})", d.to, d.from));
            }
            if !(d.final_factor > 0.0 && d.final_factor <= 1.0) {
                return Err(format!("lr_decay: final_factor must be in (0, 1], got {}", d.final_factor));
            }
        }
        for (name, net) in [("actor", &self.actor), ("critic", &self.critic)] {
            if net.obs_embed == 0 || net.head.contains(&0) {
                return Err(format!("{name}: obs_embed and head widths must be positive"));
            }
            if self.algorithm != Algorithm::Ddpg
                && net.core != CoreKind::None
                && (net.hidden == 0 || net.act_embed == 0)
            {
                return Err(format!("{name}: a recurrent core needs hidden > 0 and act_embed > 0"));
            }
            if self.algorithm != Algorithm::Ddpg && net.core == CoreKind::None && net.skip {
                return Err(format!(
                    "{name}: skip applies to a recurrent core; a feed-forward head reads the embedding anyway"
                ));
            }
            if !net.forget_bias.is_finite() {
                return Err(format!("{name}: forget_bias must be finite, got {}", net.forget_bias));
            }
            // Feed-forward DDPG ignores every core setting; a GRU or tanh RNN has no forget gate.
            if self.algorithm != Algorithm::Ddpg
                && !matches!(net.core, CoreKind::Lstm | CoreKind::None)
                && (net.forget_bias != 0.0 || net.chrono != 0)
            {
                return Err(format!("{name}: forget_bias and chrono apply to an LSTM core, not {:?}", net.core));
            }
            if net.chrono != 0 && net.chrono < 3 {
                return Err(format!("{name}: chrono is a memory length in steps, 0 (off) or >= 3, got {}", net.chrono));
            }
            if net.chrono != 0 && net.forget_bias != 0.0 {
                return Err(format!("{name}: chrono sets the forget-gate biases itself; leave forget_bias at 0"));
            }
        }
        Ok(())
    }

    /// Checks [`AgentConfig::critic_first_obs`] against the task's observation.
    pub(crate) fn validate_first_obs(&self, task: &TaskSpec) -> Result<(), String> {
        let pixels = task.frame.map_or(0, |f| f.height * f.width);
        for (k, &i) in self.critic_first_obs.iter().enumerate() {
            if i >= task.obs_dim {
                return Err(format!(
                    "critic_first_obs: index {i} is outside {}'s observation of {} features",
                    task.name, task.obs_dim
                ));
            }
            if i < pixels {
                return Err(format!(
                    "critic_first_obs: index {i} is a pixel of {}'s frame (indices 0..{pixels}); only the \
                     low-dimensional features after it may be read",
                    task.name
                ));
            }
            if self.critic_first_obs[..k].contains(&i) {
                return Err(format!("critic_first_obs: index {i} is listed twice"));
            }
        }
        Ok(())
    }

    /// Checks [`AgentConfig::obs_scale`] against the task's observation.
    pub(crate) fn validate_obs_scale(&self, task: &TaskSpec) -> Result<(), String> {
        if self.obs_scale.is_empty() {
            return Ok(());
        }
        if task.frame.is_some() {
            return Err(format!(
                "obs_scale: {} observes pixels; obs_scale is for low-dimensional observations",
                task.name
            ));
        }
        if self.obs_scale.len() != task.obs_dim {
            return Err(format!(
                "obs_scale: {} factors for {}'s observation of {} features (one factor per feature)",
                self.obs_scale.len(),
                task.name,
                task.obs_dim
            ));
        }
        if let Some((i, s)) = self.obs_scale.iter().enumerate().find(|(_, s)| !(s.is_finite() && **s > 0.0)) {
            return Err(format!("obs_scale: factor {i} must be positive and finite, got {s}"));
        }
        Ok(())
    }

    /// The network config actually used: DDPG forces feed-forward cores.
    pub(crate) fn net(&self, net: &NetConfig) -> NetConfig {
        let mut net = net.clone();
        if self.algorithm == Algorithm::Ddpg {
            net.core = CoreKind::None;
        }
        net
    }

    pub fn output(&self) -> OutputKind {
        if self.algorithm == Algorithm::Rsvg0 { OutputKind::Gaussian } else { OutputKind::Deterministic }
    }
}
