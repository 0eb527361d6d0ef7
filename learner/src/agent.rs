//! The learning algorithms, written to be read next to the paper (Heess et al. 2015):
//! RDPG (Algorithm 1), RSVG(0) (Algorithm 2, Supplementary) and DDPG, the feed-forward baseline.
//!
//! All three share one update over a minibatch of `N` whole episodes, from a zero initial state:
//!
//! 1. Run the target networks over every history `h_1 .. h_{T+1}` and form the critic targets
//!    `y_t = r_t + gamma * Q'(h_{t+1}, a'_{t+1})` — no bootstrap past a *terminated* step, bootstrap past a
//!    *truncated* one — with `a' = mu'(h)` (RDPG, DDPG) or `a' = pi'(h, nu')`, `nu' ~ N(0, I)` freshly drawn
//!    (RSVG(0)).
//! 2. Critic loss: the mean over the `N x T` real steps (padding masked) of `(Q(h_t, a_t) - y_t)^2`.
//! 3. Actor loss: `-Q(h_t, a_t^pi)` averaged the same way, with `a^pi = mu(h_t)` (RDPG, DDPG) or the
//!    re-parameterised `pi(h_t, nu)` (RSVG(0)); its gradient `dQ/da * da/dtheta` flows back through the
//!    actor's unrolled network (BPTT). The critic's history features and weights are held constant
//!    (`Critic::q_frozen`): no gradient of this loss reaches the critic.
//! 4. Adam on both (the same batch, both gradients taken before either net moves), gradient clipping, and
//!    soft target updates `w' <- tau w + (1 - tau) w'`.
//!
//! DDPG is this update with feed-forward networks (`core = none`): `h_t` is just `o_t`.

use std::time::Instant;

use actor::policy::{CoreKind, OutputKind, PolicySnapshot};
use actor::tasks::TaskSpec;
use actor::tasks::rng::SplitMix64;
use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor, nn};

use crate::adam::{Adam, soft_update};
use crate::batch::Batch;
use crate::nets::{self, Actor, Critic, NetConfig};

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
            actor: NetConfig::default(),
            critic: NetConfig::default(),
        }
    }
}

impl AgentConfig {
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
        if !(self.grad_clip >= 0.0 && self.target_noise >= 0.0 && self.target_noise_clip >= 0.0) {
            return Err("grad_clip, target_noise and target_noise_clip must be >= 0".into());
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
        }
        Ok(())
    }

    /// The network config actually used: DDPG forces feed-forward cores.
    fn net(&self, net: &NetConfig) -> NetConfig {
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

/// What one update measured.
#[derive(Debug, Clone, Default, Serialize)]
pub struct UpdateStats {
    pub critic_loss: f64,
    pub actor_loss: f64,
    pub q_mean: f64,
    pub critic_grad_norm: f64,
    pub actor_grad_norm: f64,
    pub forward_s: f64,
    pub backward_s: f64,
    pub optimizer_s: f64,
}

/// Actor, critic, their targets and optimisers.
#[derive(Debug)]
pub struct Agent {
    pub config: AgentConfig,
    pub device: Device,
    pub(crate) actor_vs: nn::VarStore,
    actor: Actor,
    pub(crate) critic_vs: nn::VarStore,
    critic: Critic,
    pub(crate) target_actor_vs: nn::VarStore,
    target_actor: Actor,
    pub(crate) target_critic_vs: nn::VarStore,
    target_critic: Critic,
    pub(crate) actor_opt: Adam,
    pub(crate) critic_opt: Adam,
    /// Draws the Gaussian `nu` of RSVG(0) and the target smoothing noise; saved in checkpoints.
    pub(crate) noise_rng: SplitMix64,
    /// Updates done.
    pub updates: u64,
}

impl Agent {
    pub fn new(config: AgentConfig, task: &TaskSpec, seed: u64, device: Device) -> Result<Self, String> {
        config.validate()?;
        tch::manual_seed(seed as i64);
        let actor_arch = config.net(&config.actor).actor_arch(task, config.output());
        let critic_arch = config.net(&config.critic).actor_arch(task, OutputKind::Deterministic);
        let build_actor = |vs: &nn::VarStore| Actor::new(&vs.root(), &actor_arch);
        let build_critic = |vs: &nn::VarStore| Critic::new(&vs.root(), &critic_arch);
        let actor_vs = nn::VarStore::new(device);
        let actor = build_actor(&actor_vs);
        let critic_vs = nn::VarStore::new(device);
        let critic = build_critic(&critic_vs);
        let mut target_actor_vs = nn::VarStore::new(device);
        let target_actor = build_actor(&target_actor_vs);
        let mut target_critic_vs = nn::VarStore::new(device);
        let target_critic = build_critic(&target_critic_vs);
        target_actor_vs.copy(&actor_vs).map_err(|e| e.to_string())?;
        target_critic_vs.copy(&critic_vs).map_err(|e| e.to_string())?;
        target_actor_vs.freeze();
        target_critic_vs.freeze();
        let scaled = Some(("core.", config.rnn_lr_scale));
        let actor_opt = Adam::new(&actor_vs, config.actor_lr, scaled);
        let critic_opt = Adam::new(&critic_vs, config.critic_lr, scaled);
        Ok(Agent {
            config,
            device,
            actor_vs,
            actor,
            critic_vs,
            critic,
            target_actor_vs,
            target_actor,
            target_critic_vs,
            target_critic,
            actor_opt,
            critic_opt,
            noise_rng: SplitMix64::new(seed ^ 0x5eed_0f_a11_0153),
            updates: 0,
        })
    }

    /// Standard normal noise of the given shape from the agent's own stream (so checkpoints restore it).
    fn normal(&mut self, shape: &[i64]) -> Tensor {
        let n: i64 = shape.iter().product();
        let v: Vec<f32> = (0..n).map(|_| self.noise_rng.normal() as f32).collect();
        Tensor::from_slice(&v).reshape(shape).to_device(self.device)
    }

    /// Actions of the target policy over whole sequences (step 1 of the update).
    fn target_actions(&mut self, batch: &Batch) -> Tensor {
        let shape = batch.prev_action.size();
        match self.config.output() {
            OutputKind::Gaussian => {
                let nu = self.normal(&shape);
                self.target_actor.act(&batch.obs, &batch.prev_action, Some(&nu))
            }
            OutputKind::Deterministic => {
                let a = self.target_actor.act(&batch.obs, &batch.prev_action, None);
                if self.config.target_noise > 0.0 {
                    let c = self.config.target_noise_clip;
                    let eps = (self.normal(&shape) * self.config.target_noise).clamp(-c, c);
                    (a + eps).clamp(-1.0, 1.0)
                } else {
                    a
                }
            }
        }
    }

    /// One update on `batch` (see the module docs for the steps).
    pub fn update(&mut self, batch: &Batch) -> UpdateStats {
        let t0 = Instant::now();
        let t = batch.action.size()[1];
        let n_real = batch.mask.sum(Kind::Float);
        let masked_mean = |x: &Tensor| (x * &batch.mask).sum(Kind::Float) / &n_real;

        // 1. Targets y_t = r_t + gamma * not_done_t * Q'(h_{t+1}, a'_{t+1}), from the target networks.
        let y = self.targets(batch);

        // 2. Critic: Q(h_t, a_t) for the actions taken, regressed on y_t.
        let obs = batch.obs.narrow(1, 0, t);
        let prev = batch.prev_action.narrow(1, 0, t);
        let h = self.critic.features(&obs, &prev);
        let q = self.critic.q(&h, &batch.action);
        let critic_loss = masked_mean(&(&q - &y).square());

        // 3. Actor: -Q(h_t, a^pi_t); the critic's history features are held fixed.
        let nu = match self.config.output() {
            OutputKind::Gaussian => Some(self.normal(&batch.action.size())),
            OutputKind::Deterministic => None,
        };
        let a_pi = self.actor.act(&obs, &prev, nu.as_ref());
        let q_pi = self.critic.q_frozen(&h.detach(), &a_pi);
        let actor_loss = -masked_mean(&q_pi);
        let t1 = Instant::now();

        // 4. Gradients of both losses under the same parameters, then Adam.
        self.actor_opt.zero_grad();
        self.critic_opt.zero_grad();
        actor_loss.backward();
        critic_loss.backward();
        let t2 = Instant::now();
        let actor_grad_norm = self.actor_opt.clip_grad_norm(self.config.grad_clip);
        let critic_grad_norm = self.critic_opt.clip_grad_norm(self.config.grad_clip);
        self.critic_opt.step();
        self.actor_opt.step();
        soft_update(&self.target_critic_vs, &self.critic_vs, self.config.tau);
        soft_update(&self.target_actor_vs, &self.actor_vs, self.config.tau);
        self.updates += 1;
        let t3 = Instant::now();

        UpdateStats {
            critic_loss: critic_loss.double_value(&[]),
            actor_loss: actor_loss.double_value(&[]),
            q_mean: tch::no_grad(|| masked_mean(&q).double_value(&[])),
            critic_grad_norm,
            actor_grad_norm,
            forward_s: (t1 - t0).as_secs_f64(),
            backward_s: (t2 - t1).as_secs_f64(),
            optimizer_s: (t3 - t2).as_secs_f64(),
        }
    }

    /// The critic targets `y_t = r_t + gamma * not_done_t * Q'(h_{t+1}, a'_{t+1})`, `[N, T]`, without
    /// gradient. Padding steps get values too; the mask removes them from every loss.
    pub fn targets(&mut self, batch: &Batch) -> Tensor {
        let t = batch.action.size()[1];
        tch::no_grad(|| {
            let a_next = self.target_actions(batch);
            let h_target = self.target_critic.features(&batch.obs, &batch.prev_action);
            let q_next = self.target_critic.q(&h_target, &a_next).narrow(1, 1, t);
            &batch.reward + self.config.gamma * &batch.not_done * q_next
        })
    }

    /// The critic loss on `batch` without updating anything (for tests and diagnostics).
    pub fn critic_loss(&mut self, batch: &Batch) -> f64 {
        let t = batch.action.size()[1];
        let y = self.targets(batch);
        tch::no_grad(|| {
            let h = self.critic.features(&batch.obs.narrow(1, 0, t), &batch.prev_action.narrow(1, 0, t));
            let q = self.critic.q(&h, &batch.action);
            ((&q - y).square() * &batch.mask).sum(Kind::Float).double_value(&[])
                / batch.mask.sum(Kind::Float).double_value(&[])
        })
    }

    /// The current policy as a snapshot for the actors.
    pub fn snapshot(&self, version: u64) -> PolicySnapshot {
        nets::snapshot(&self.actor_vs, self.actor.arch(), version, self.updates)
    }

    /// Changes both learning rates (the optimiser state is kept).
    pub fn set_learning_rates(&mut self, actor_lr: f64, critic_lr: f64) {
        self.config.actor_lr = actor_lr;
        self.config.critic_lr = critic_lr;
        self.actor_opt.lr = actor_lr;
        self.critic_opt.lr = critic_lr;
    }

    pub fn actor(&self) -> &Actor {
        &self.actor
    }

    pub fn critic(&self) -> &Critic {
        &self.critic
    }

    pub fn actor_vs(&self) -> &nn::VarStore {
        &self.actor_vs
    }

    pub fn critic_vs(&self) -> &nn::VarStore {
        &self.critic_vs
    }
}
