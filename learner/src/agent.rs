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
//! With `twin_critics` (TD3's clipped double Q, Fujimoto et al., 2018; a refinement, not the paper's) a
//! second critic with its own target and optimiser learns beside the first: both regress on the same
//! targets, which take the smaller of the two target critics' values, `y_t = r_t + gamma *
//! min_i Q'_i(h_{t+1}, a'_{t+1})`, and the actor still follows the first critic alone.
//!
//! Because both gradients are taken under the same parameters and land on disjoint networks, the update
//! splits into a critic half (steps 1-2) and an actor half (step 3) that run side by side on two threads
//! when the process has two or more (`Agent::set_threads`). The target policy of step 1 reads only the
//! target actor, and it is split between the halves to balance them: its trunk runs first on the actor's
//! half and hands its features over, its head runs on the critic's half. Each half then carries about
//! the same work, and neither waits for the other (`hippo bench-learner` prints each half's time and
//! its waits). PyTorch can overlap the same halves on two Python threads
//! (`scripts/bench_learner_torch.py --overlap`); `scripts/bench_learner.sh` times all four schedules.
//!
//! DDPG is this update with feed-forward networks (`core = none`): `h_t` is just `o_t`.

use std::sync::Arc;
use std::time::Instant;

use contract::{OutputKind, PolicySnapshot};
use serde::Serialize;
use tasks::TaskSpec;
use tasks::rng::SplitMix64;
use tch::{Device, Kind, Tensor, nn};

use crate::adam::{Adam, soft_update};
pub use crate::agent_config::{AgentConfig, Algorithm, LrDecay};
use crate::batch::Batch;
use crate::nets::{self, Actor, ActorHead, Critic, FrozenQ};

/// What one update measured.
#[derive(Debug, Clone, Default, Serialize)]
pub struct UpdateStats {
    pub critic_loss: f64,
    pub actor_loss: f64,
    pub q_mean: f64,
    pub critic_grad_norm: f64,
    pub actor_grad_norm: f64,
    /// The second critic's gradient norm (before clipping) with `twin_critics`, else `None`.
    pub critic2_grad_norm: Option<f64>,
    /// The learning rates' multiplier this update ran at (`lr_decay`; 1 without one).
    pub lr_factor: f64,
    /// Time in forward passes and losses, in BPTT, and in clipping + Adam + soft updates, each summed over
    /// both halves of the update (with the halves side by side, their sum exceeds the wall time).
    pub forward_s: f64,
    pub backward_s: f64,
    pub optimizer_s: f64,
    /// Each half's time from its start to its end (with the halves side by side, the update's wall time
    /// is the larger of the two plus what runs before and after them).
    pub critic_half_s: f64,
    pub actor_half_s: f64,
    /// Time the halves spent waiting for each other: the critic's for the target policy's features, the
    /// actor's for the critic's history features (summed).
    pub wait_s: f64,
}

/// What each half of an update hands back.
struct Half {
    loss: Tensor,
    q_mean: Option<Tensor>,
    grad_norm: f64,
    /// The second critic's, in the critic's half with `twin_critics`.
    grad_norm2: Option<f64>,
    /// Seconds in forward + loss (waits included), backward, and optimizer.
    times: [f64; 3],
    /// Seconds waiting for the other half, and from the half's start to its end.
    waited: f64,
    span: f64,
}

/// Seconds since `start`.
fn secs(start: Instant) -> f64 {
    start.elapsed().as_secs_f64()
}

/// Seconds since `*mark`, moving the mark to now.
fn lap(mark: &mut Instant) -> f64 {
    let now = Instant::now();
    let s = (now - *mark).as_secs_f64();
    *mark = now;
    s
}

/// The second critic of `twin_critics`, with its target and optimiser (the first critic's are the
/// `critic*` fields of [`Agent`]).
#[derive(Debug)]
pub(crate) struct TwinCritic {
    /// The second critic's weights (checkpointed as `critic2.*`).
    pub(crate) vs: nn::VarStore,
    net: Critic,
    /// Its target network's weights, soft-updated towards `vs` (`target_critic2.*`).
    pub(crate) target_vs: nn::VarStore,
    target: Critic,
    /// Its own Adam (`opt_critic2.*`).
    pub(crate) opt: Adam,
}

/// Actor, critic, their targets and optimisers. Each network is its weights (a `VarStore`, what
/// checkpoints save under the field's name without `_vs`) and the module that reads them.
#[derive(Debug)]
pub struct Agent {
    pub config: AgentConfig,
    pub device: Device,
    /// The policy `mu` (RSVG(0): `pi`)'s weights, checkpointed as `actor.*`; the snapshots the actors run
    /// are made from them.
    pub(crate) actor_vs: nn::VarStore,
    /// The policy network over `actor_vs`.
    actor: Actor,
    /// The critic `Q`'s weights (`critic.*`).
    pub(crate) critic_vs: nn::VarStore,
    /// The critic network over `critic_vs`.
    critic: Critic,
    /// The target policy `mu'`'s weights (`target_actor.*`), soft-updated towards `actor_vs` after each
    /// update; step 1 reads them.
    pub(crate) target_actor_vs: nn::VarStore,
    /// The target policy network over `target_actor_vs`.
    target_actor: Actor,
    /// The target critic `Q'`'s weights (`target_critic.*`), soft-updated towards `critic_vs`.
    pub(crate) target_critic_vs: nn::VarStore,
    /// The target critic network over `target_critic_vs`.
    target_critic: Critic,
    /// The actor's Adam (its moments checkpointed as `opt_actor.*`).
    pub(crate) actor_opt: Adam,
    /// The critic's Adam (`opt_critic.*`).
    pub(crate) critic_opt: Adam,
    /// The second critic, with `twin_critics`.
    pub(crate) twin: Option<TwinCritic>,
    /// Draws the Gaussian `nu` of RSVG(0) and the target smoothing noise; saved in checkpoints.
    pub(crate) noise_rng: SplitMix64,
    /// Updates done.
    pub updates: u64,
    /// Two threads for the update's halves (each with its share of libtorch threads); `None` runs the
    /// halves in turn.
    halves: Option<Arc<rayon::ThreadPool>>,
}

/// libtorch's default generator is one per process, and every weight init and `uniform_` draws from it.
/// [`Agent::new`] seeds it and initialises under this lock, so two agents built at once on different
/// threads (the tests do) each get their seed's weights; other code that draws from it while agents may
/// be built holds the lock too ([`torch_rng`]).
static TORCH_RNG: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Holds libtorch's default generator for the caller (see [`TORCH_RNG`]).
pub fn torch_rng() -> std::sync::MutexGuard<'static, ()> {
    TORCH_RNG.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

impl Agent {
    pub fn new(config: AgentConfig, task: &TaskSpec, seed: u64, device: Device) -> Result<Self, String> {
        config.validate()?;
        let _rng = torch_rng();
        tch::manual_seed(seed as i64);
        let actor_arch = config.net(&config.actor).actor_arch(task, config.output());
        let critic_arch = config.net(&config.critic).actor_arch(task, OutputKind::Deterministic);
        config.validate_first_obs(task)?;
        config.validate_obs_scale(task)?;
        let (first_obs, scale) = (config.critic_first_obs.clone(), config.obs_scale.clone());
        let build_actor = |vs: &nn::VarStore| Actor::scaled(&vs.root(), &actor_arch, &scale);
        let build_critic = |vs: &nn::VarStore| Critic::reading_first(&vs.root(), &critic_arch, &first_obs, &scale);
        let actor_vs = nn::VarStore::new(device);
        let actor = build_actor(&actor_vs);
        let critic_vs = nn::VarStore::new(device);
        let critic = build_critic(&critic_vs);
        let mut target_actor_vs = nn::VarStore::new(device);
        let target_actor = build_actor(&target_actor_vs);
        let mut target_critic_vs = nn::VarStore::new(device);
        let target_critic = build_critic(&target_critic_vs);
        nets::init_lstm_gates(&actor_vs, &actor_arch, &config.net(&config.actor));
        nets::init_lstm_gates(&critic_vs, &critic_arch, &config.net(&config.critic));
        target_actor_vs.copy(&actor_vs).map_err(|e| e.to_string())?;
        target_critic_vs.copy(&critic_vs).map_err(|e| e.to_string())?;
        target_actor_vs.freeze();
        target_critic_vs.freeze();
        let scaled = Some(("core.", config.rnn_lr_scale));
        let actor_opt = Adam::new(&actor_vs, config.actor_lr, scaled);
        let critic_opt = Adam::new(&critic_vs, config.critic_lr, scaled);
        // Built last, so that everything above draws the same weights with or without it.
        let twin = if config.twin_critics {
            let vs = nn::VarStore::new(device);
            let net = build_critic(&vs);
            let mut target_vs = nn::VarStore::new(device);
            let target = build_critic(&target_vs);
            nets::init_lstm_gates(&vs, &critic_arch, &config.net(&config.critic));
            target_vs.copy(&vs).map_err(|e| e.to_string())?;
            target_vs.freeze();
            let opt = Adam::new(&vs, config.critic_lr, scaled);
            Some(TwinCritic { vs, net, target_vs, target, opt })
        } else {
            None
        };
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
            twin,
            noise_rng: SplitMix64::new(seed ^ 0x5eed_0f_a11_0153),
            updates: 0,
            halves: None,
        })
    }

    /// Standard normal noise of the given shape from the agent's own stream (so checkpoints restore it).
    fn normal(&mut self, shape: &[i64]) -> Tensor {
        let n: i64 = shape.iter().product();
        let v: Vec<f32> = (0..n).map(|_| self.noise_rng.normal() as f32).collect();
        Tensor::from_slice(&v).reshape(shape).to_device(self.device)
    }

    /// The noise the target policy needs (RSVG(0)'s `nu'`, or TD3 smoothing noise already scaled and
    /// clipped), drawn now so that the stream's order never depends on which thread uses it.
    fn target_noise(&mut self, shape: &[i64]) -> Option<Tensor> {
        match self.config.output() {
            OutputKind::Gaussian => Some(self.normal(shape)),
            OutputKind::Deterministic if self.config.target_noise > 0.0 => {
                let c = self.config.target_noise_clip;
                Some((self.normal(shape) * self.config.target_noise).clamp(-c, c))
            }
            OutputKind::Deterministic => None,
        }
    }

    /// With a budget of `total` libtorch threads (2 or more, on the CPU), the update runs its two halves —
    /// the critic's and the actor's, which read the same parameters and write disjoint gradients — side
    /// by side on two threads of `total / 2` each; otherwise one after the other. The processes set it
    /// from their thread budget; the results are the same either way up to float rounding.
    pub fn set_threads(&mut self, total: usize) -> Result<(), String> {
        self.halves = None;
        if self.device == Device::Cpu && total >= 2 {
            let each = (total / 2) as i32;
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(2)
                .thread_name(|i| format!("learner-half-{i}"))
                .start_handler(move |_| tch::set_num_threads(each))
                .build()
                .map_err(|e| format!("starting the learner's update threads: {e}"))?;
            self.halves = Some(Arc::new(pool));
        }
        Ok(())
    }

    /// One update on `batch`: the module docs' steps 1-4, in that order within each half. The critic's
    /// half (targets, critic loss, its Adam step and soft update) and the actor's half (actor loss, its
    /// Adam step) read the same parameters and write disjoint ones, so [`both`] may run them side by
    /// side; what crosses over is the target policy's trunk features (to the critic's half) and the
    /// critic's history features `h_t` (to the actor's half).
    pub fn update(&mut self, batch: &Batch) -> UpdateStats {
        // Every noise draw first, so the stream's order never depends on which thread uses it.
        let target_nu = self.target_noise(&batch.prev_action.size());
        let nu = match self.config.output() {
            OutputKind::Gaussian => Some(self.normal(&batch.action.size())),
            OutputKind::Deterministic => None,
        };
        let (gamma, tau, clip, action_reg) =
            (self.config.gamma, self.config.tau, self.config.grad_clip, self.config.action_reg);
        let pool = self.halves.clone();
        // Each half owns its handles on the batch (a tensor handle may not be shared between threads).
        let (c_batch, a_batch) = (Histories::of(batch), Histories::of(batch));
        let (features_tx, features_rx) = std::sync::mpsc::channel::<Tensor>();
        // Step 1's target policy: its trunk's features on the actor's half when the halves run side by
        // side, before both otherwise (the critic's half, run first, waits for them); its head on the
        // critic's half, which balances the two halves' work.
        let (next_tx, next_rx) = std::sync::mpsc::channel::<Tensor>();
        let target_trunk_on_actor_half = pool.is_some();
        if !target_trunk_on_actor_half {
            let _ = next_tx.send(target_features(&self.target_actor, &a_batch));
        }
        let target_head = self.target_actor.head().shared();
        // The actor's half reads a copy of the critic's head, so the critic may take its Adam step meanwhile.
        let frozen = self.critic.frozen_head();
        let lr_factor = self.config.lr_factor(self.updates);
        self.actor_opt.lr = self.config.actor_lr * lr_factor;
        self.critic_opt.lr = self.config.critic_lr * lr_factor;
        if let Some(twin) = &mut self.twin {
            twin.opt.lr = self.config.critic_lr * lr_factor;
        }
        self.actor_opt.zero_grad();
        self.critic_opt.zero_grad();
        if let Some(twin) = &mut self.twin {
            twin.opt.zero_grad();
        }
        let (critic, target_critic, critic_opt) = (&mut self.critic, &mut self.target_critic, &mut self.critic_opt);
        let twin = self.twin.as_mut();
        // (A unique borrow: a tensor may be sent to another thread but not shared with one.)
        let (actor, target_actor, actor_opt) = (&mut self.actor, &mut self.target_actor, &mut self.actor_opt);
        let (critic_vs, target_critic_vs) = (&self.critic_vs, &self.target_critic_vs);

        let (critic_half, actor_half) = both(
            pool.as_deref(),
            move || {
                let b = c_batch;
                let mut mark = Instant::now();
                let start = mark;
                let h = critic.features(&b.obs, &b.prev);
                let _ = features_tx.send(h.detach());
                // 1. y_t = r_t + gamma * not_done_t * Q'(h_{t+1}, a'_{t+1}), from the target networks.
                let second_target = twin.as_ref().map(|tw| &tw.target);
                let wait = Instant::now();
                let next = next_rx.recv().expect("the target policy's features are sent before either half waits");
                let waited = secs(wait);
                let a_next = tch::no_grad(|| target_policy(&target_head, &next, target_nu.as_ref()));
                let y = critic_targets(target_critic, second_target, &b, gamma, &a_next);
                // 2. The masked mean of (Q(h_t, a_t) - y_t)^2 (both critics' sum with twin critics).
                let second = twin.as_ref().map(|tw| &tw.net);
                let (loss, q) = critic_loss(critic, &h, second, &b, &y);
                let q_mean = tch::no_grad(|| (&q * &b.mask).sum(Kind::Float) / b.mask.sum(Kind::Float));
                let forward = lap(&mut mark);
                loss.backward();
                let backward = lap(&mut mark);
                // 4. Adam on the critic(s), then their soft target updates.
                let grad_norm = critic_opt.clip_grad_norm(clip);
                critic_opt.step();
                soft_update(target_critic_vs, critic_vs, tau);
                let grad_norm2 = twin.map(|tw| {
                    let norm = tw.opt.clip_grad_norm(clip);
                    tw.opt.step();
                    soft_update(&tw.target_vs, &tw.vs, tau);
                    norm
                });
                let loss = if grad_norm2.is_some() { loss / 2.0 } else { loss };
                let times = [forward, backward, lap(&mut mark)];
                Half { loss, q_mean: Some(q_mean), grad_norm, grad_norm2, times, waited, span: secs(start) }
            },
            move || {
                let b = a_batch;
                let mut mark = Instant::now();
                let start = mark;
                // 1. (part) the target policy's features of h_1 .. h_{T+1}, for the critic's half.
                if target_trunk_on_actor_half {
                    let _ = next_tx.send(target_features(target_actor, &b));
                }
                // 3. -Q(h_t, mu(h_t)) through the critic's fixed features and head, BPTT through the actor.
                let (a_pi, pre) = actor.act_and_preactivation(&b.obs, &b.prev, nu.as_ref());
                let wait = Instant::now();
                let h = features_rx.recv().expect("the critic's half sends its features before anything else");
                let waited = secs(wait);
                let loss = actor_loss(&frozen, &h, &a_pi, &pre, &b.mask, action_reg);
                let forward = lap(&mut mark);
                loss.backward();
                let backward = lap(&mut mark);
                // 4. Adam on the actor (its target moves after both halves: the critic's half reads it).
                let grad_norm = actor_opt.clip_grad_norm(clip);
                actor_opt.step();
                let times = [forward, backward, lap(&mut mark)];
                Half { loss, q_mean: None, grad_norm, grad_norm2: None, times, waited, span: secs(start) }
            },
        );
        let mut mark = Instant::now();
        soft_update(&self.target_actor_vs, &self.actor_vs, tau);
        self.updates += 1;
        let [cf, cb, co] = critic_half.times;
        let [af, ab, ao] = actor_half.times;
        UpdateStats {
            critic_loss: critic_half.loss.double_value(&[]),
            actor_loss: actor_half.loss.double_value(&[]),
            q_mean: critic_half.q_mean.map_or(f64::NAN, |q| q.double_value(&[])),
            critic_grad_norm: critic_half.grad_norm,
            actor_grad_norm: actor_half.grad_norm,
            critic2_grad_norm: critic_half.grad_norm2,
            lr_factor,
            forward_s: cf + af,
            backward_s: cb + ab,
            optimizer_s: co + ao + lap(&mut mark),
            critic_half_s: critic_half.span,
            actor_half_s: actor_half.span,
            wait_s: critic_half.waited + actor_half.waited,
        }
    }

    /// The critic targets of step 1 on `batch`, `[N, T]`, without gradient, as [`Agent::update`] forms
    /// them ([`critic_targets`]), with a fresh draw of the target policy's noise. Padding steps get
    /// values too; the mask removes them from every loss.
    pub fn targets(&mut self, batch: &Batch) -> Tensor {
        let noise = self.target_noise(&batch.prev_action.size());
        let second = self.twin.as_ref().map(|tw| &tw.target);
        let b = Histories::of(batch);
        let a_next = next_actions(&self.target_actor, &b, noise.as_ref());
        critic_targets(&self.target_critic, second, &b, self.config.gamma, &a_next)
    }

    /// The critic loss on `batch` without updating anything (the mean of both critics' with
    /// `twin_critics`, as [`UpdateStats::critic_loss`]; for tests and diagnostics).
    pub fn critic_loss(&mut self, batch: &Batch) -> f64 {
        let losses = self.critic_losses(batch);
        losses.iter().sum::<f64>() / losses.len() as f64
    }

    /// Each critic's loss of step 2 on `batch` (one, or two with `twin_critics`) without updating
    /// anything, from [`Agent::targets`] and [`critic_loss`], the function the update uses.
    pub fn critic_losses(&mut self, batch: &Batch) -> Vec<f64> {
        let y = self.targets(batch);
        let b = Histories::of(batch);
        let critics = std::iter::once(&self.critic).chain(self.twin.as_ref().map(|tw| &tw.net));
        tch::no_grad(|| {
            critics.map(|c| critic_loss(c, &c.features(&b.obs, &b.prev), None, &b, &y).0.double_value(&[])).collect()
        })
    }

    /// The actor loss of step 3 on `batch` without updating anything, from [`actor_loss`], the function
    /// the update uses (with a fresh `nu` for RSVG(0)).
    pub fn actor_loss(&mut self, batch: &Batch) -> f64 {
        let nu = match self.config.output() {
            OutputKind::Gaussian => Some(self.normal(&batch.action.size())),
            OutputKind::Deterministic => None,
        };
        let b = Histories::of(batch);
        let frozen = self.critic.frozen_head();
        tch::no_grad(|| {
            let (a_pi, pre) = self.actor.act_and_preactivation(&b.obs, &b.prev, nu.as_ref());
            let h = self.critic.features(&b.obs, &b.prev);
            actor_loss(&frozen, &h, &a_pi, &pre, &b.mask, self.config.action_reg).double_value(&[])
        })
    }

    /// The current policy as a snapshot for the actors.
    pub fn snapshot(&self, version: u64) -> PolicySnapshot {
        self.actor.snapshot(&self.actor_vs, version, self.updates)
    }

    /// Changes both learning rates from the next update on (the optimiser state is kept; a `lr_decay`
    /// scales them as before).
    pub fn set_learning_rates(&mut self, actor_lr: f64, critic_lr: f64) {
        self.config.actor_lr = actor_lr;
        self.config.critic_lr = critic_lr;
    }

    pub fn actor(&self) -> &Actor {
        &self.actor
    }

    pub fn critic(&self) -> &Critic {
        &self.critic
    }

    /// The second critic, with `twin_critics`.
    pub fn twin_critic(&self) -> Option<&Critic> {
        self.twin.as_ref().map(|t| &t.net)
    }

    pub fn actor_vs(&self) -> &nn::VarStore {
        &self.actor_vs
    }

    pub fn critic_vs(&self) -> &nn::VarStore {
        &self.critic_vs
    }
}

/// One handle per tensor of a [`Batch`] that the update's formulas read (a half owns its own, since a
/// tensor handle may not be shared between threads): `obs` and `prev` are the histories `h_1 .. h_T`,
/// `full_obs` and `full_prev` run on to `h_{T+1}`.
struct Histories {
    obs: Tensor,
    prev: Tensor,
    full_obs: Tensor,
    full_prev: Tensor,
    action: Tensor,
    reward: Tensor,
    not_done: Tensor,
    mask: Tensor,
}

impl Histories {
    fn of(batch: &Batch) -> Self {
        let t = batch.action.size()[1];
        Histories {
            obs: batch.obs.narrow(1, 0, t),
            prev: batch.prev_action.narrow(1, 0, t),
            full_obs: batch.obs.shallow_clone(),
            full_prev: batch.prev_action.shallow_clone(),
            action: batch.action.shallow_clone(),
            reward: batch.reward.shallow_clone(),
            not_done: batch.not_done.shallow_clone(),
            mask: batch.mask.shallow_clone(),
        }
    }
}

/// Step 1, first part: the target policy's actions `a'` over the whole histories `h_1 .. h_{T+1}`, without
/// gradient (with `noise`, see [`target_policy`]).
fn next_actions(target_actor: &Actor, b: &Histories, noise: Option<&Tensor>) -> Tensor {
    tch::no_grad(|| target_policy(target_actor.head(), &target_features(target_actor, b), noise))
}

/// The target policy's trunk features over the whole histories `h_1 .. h_{T+1}`, without gradient.
fn target_features(target_actor: &Actor, b: &Histories) -> Tensor {
    tch::no_grad(|| target_actor.features(&b.full_obs, &b.full_prev))
}

/// Step 1, the critic targets `y_t = r_t + gamma * not_done_t * Q'(h_{t+1}, a'_{t+1})`, `[N, T]`, without
/// gradient: `a_next` are the target policy's actions ([`next_actions`]), `Q'` the target critic's value
/// or, with a `second` target critic, the smaller of the two. `not_done` is 0 after a terminated step
/// only: a truncated one bootstraps.
fn critic_targets(
    target_critic: &Critic,
    second: Option<&Critic>,
    b: &Histories,
    gamma: f64,
    a_next: &Tensor,
) -> Tensor {
    let t = b.full_obs.size()[1] - 1;
    let q_next = tch::no_grad(|| {
        let value = |c: &Critic| c.q(&c.features(&b.full_obs, &b.full_prev), a_next).narrow(1, 1, t);
        let q = value(target_critic);
        match second {
            Some(c) => q.minimum(&value(c)),
            None => q,
        }
    });
    &b.reward + gamma * &b.not_done * q_next
}

/// Step 2, the critic loss: the mean over the real steps (the mask) of `(Q(h_t, a_t) - y_t)^2` with the
/// critic's history features `h`, plus the same for a `second` critic (twin critics). Returns the loss
/// and the first critic's `Q(h_t, a_t)`.
fn critic_loss(critic: &Critic, h: &Tensor, second: Option<&Critic>, b: &Histories, y: &Tensor) -> (Tensor, Tensor) {
    let n_real = b.mask.sum(Kind::Float);
    let squared_error = |q: &Tensor| (q - y).square().multiply(&b.mask).sum(Kind::Float) / &n_real;
    let q = critic.q(h, &b.action);
    let mut loss = squared_error(&q);
    if let Some(c) = second {
        loss = loss + squared_error(&c.q(&c.features(&b.obs, &b.prev), &b.action));
    }
    (loss, q)
}

/// Step 3, the actor loss: the mean over the real steps (`mask`) of `-Q(h_t, a^pi_t)`, with the actor's
/// actions `a_pi` (`mu(h_t)`, or RSVG(0)'s `pi(h_t, nu)`) and their pre-`tanh` values `pre`, and the
/// critic's features `h` and head held fixed (`frozen`), so its gradient reaches the actor alone; plus
/// `action_reg` times the squared pre-`tanh` actions.
fn actor_loss(frozen: &FrozenQ, h: &Tensor, a_pi: &Tensor, pre: &Tensor, mask: &Tensor, action_reg: f64) -> Tensor {
    let mut per_step = -frozen.q(h, a_pi);
    if action_reg > 0.0 {
        per_step = per_step + action_reg * pre.square().sum_dim_intlist(-1, false, Kind::Float);
    }
    (per_step * mask).sum(Kind::Float) / mask.sum(Kind::Float)
}

/// The target policy's actions over whole sequences from its trunk's `features`: `pi'(h, nu')` for
/// RSVG(0) (`noise` is `nu'`), `mu'(h)` otherwise, plus the clipped smoothing noise when there is some.
fn target_policy(head: &ActorHead, features: &Tensor, noise: Option<&Tensor>) -> Tensor {
    match head.output() {
        OutputKind::Gaussian => head.act_and_preactivation(features, noise).0,
        OutputKind::Deterministic => {
            let a = head.act_and_preactivation(features, None).0;
            match noise {
                Some(eps) => (a + eps).clamp(-1.0, 1.0),
                None => a,
            }
        }
    }
}

/// Runs `a` and `b` side by side on the two threads of `pool`, or in order on this thread without one;
/// returns both results. (A panic in either is a bug in the update and reaches the caller as one.)
fn both<A: Send, B: Send>(
    pool: Option<&rayon::ThreadPool>,
    a: impl FnOnce() -> A + Send,
    b: impl FnOnce() -> B + Send,
) -> (A, B) {
    match pool {
        Some(pool) => pool.join(a, b),
        None => {
            let ra = a();
            (ra, b())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::mpsc::channel;
    use std::time::Duration;

    #[test]
    fn both_runs_the_halves_side_by_side_with_a_pool_and_in_order_without() {
        // With a pool, `a` can wait on something only `b` sends: they run at the same time.
        let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
        let (tx, rx) = channel::<u32>();
        let (got, sent) =
            both(Some(&pool), move || rx.recv_timeout(Duration::from_secs(10)).ok(), move || tx.send(7).is_ok());
        assert_eq!((got, sent), (Some(7), true), "the halves did not overlap");
        // Without one, `a` runs first and `b` after it, on this thread: what the update relies on when
        // the actor's half reads the features the critic's half sends.
        let (tx, rx) = channel::<u32>();
        let here = std::thread::current().id();
        let (a_thread, (b_thread, seen)) = both(
            None,
            move || {
                tx.send(1).unwrap();
                std::thread::current().id()
            },
            move || (std::thread::current().id(), rx.try_recv().ok()),
        );
        assert_eq!((a_thread, b_thread, seen), (here, here, Some(1)));
    }

    #[test]
    fn lr_decay_falls_linearly_between_its_updates_and_is_validated() {
        let d = LrDecay { from: 100, to: 300, final_factor: 0.1 };
        let f: Vec<f64> = [0, 100, 200, 300, 1000].iter().map(|&u| d.factor(u)).collect();
        assert_eq!(f[..2], [1.0, 1.0]);
        assert!((f[2] - 0.55).abs() < 1e-12, "{f:?}");
        assert_eq!(f[3..], [0.1, 0.1]);
        let mut c = AgentConfig::default();
        assert_eq!(c.lr_factor(10_000), 1.0);
        c.lr_decay = Some(LrDecay { from: 300, to: 300, final_factor: 0.1 });
        assert!(c.validate().unwrap_err().contains("lr_decay: to (300) must be after from (300)"));
        c.lr_decay = Some(LrDecay { from: 0, to: 300, final_factor: 0.0 });
        assert!(c.validate().unwrap_err().contains("final_factor"));
    }
}
