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
use std::sync::mpsc::{Receiver, Sender, channel};
use std::time::Instant;

use contract::{OutputKind, PolicySnapshot};
use serde::Serialize;
use tasks::TaskSpec;
use tasks::rng::SplitMix64;
use tch::{Device, Kind, Tensor, nn};

pub use crate::agent_config::{AgentConfig, Algorithm, LrDecay};
use crate::batch::Batch;
use crate::nets::{self, Actor, ActorHead, Critic, FrozenQ};
use crate::trained::Trained;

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

/// The actor, the critic (two with `twin_critics`), their targets and optimisers, and the noise stream
/// of the update.
#[derive(Debug)]
pub struct Agent {
    pub config: AgentConfig,
    pub device: Device,
    /// The policy `mu` (RSVG(0): `pi`) with its target `mu'` and Adam (checkpointed as `actor.*`,
    /// `target_actor.*`, `opt_actor.*`). The snapshots the actors run are made from its weights.
    pub(crate) actor: Trained<Actor>,
    /// The critic `Q` with its target `Q'` and Adam (`critic.*`, ...), and with `twin_critics` a second
    /// one (`critic2.*`, ...). Every critic regresses on the same targets, which read the smallest of
    /// the target critics' values; the actor follows the first critic.
    pub(crate) critics: Vec<Trained<Critic>>,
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

/// The update's constants, from the agent config.
#[derive(Clone, Copy)]
struct Constants {
    gamma: f64,
    tau: f64,
    clip: f64,
    action_reg: f64,
}

/// The noise one update uses, drawn before it starts so that the stream's order never depends on which
/// thread uses it.
struct UpdateNoise {
    /// The target policy's (RSVG(0)'s `nu'`, or TD3's smoothing noise, scaled and clipped).
    target: Option<Tensor>,
    /// RSVG(0)'s `nu` for the actor's half.
    nu: Option<Tensor>,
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
        let actor_over = |vs: nn::VarStore| {
            let net = Actor::scaled(&vs.root(), &actor_arch, &scale);
            (vs, net)
        };
        let critic_over = |vs: nn::VarStore| {
            let net = Critic::reading_first(&vs.root(), &critic_arch, &first_obs, &scale);
            (vs, net)
        };
        // The order of these draws from libtorch's generator fixes a seed's weights: kept as checkpoints
        // and earlier runs have them.
        let actor = actor_over(nn::VarStore::new(device));
        let critic = critic_over(nn::VarStore::new(device));
        let target_actor = actor_over(nn::VarStore::new(device));
        let target_critic = critic_over(nn::VarStore::new(device));
        nets::init_lstm_gates(&actor.0, &actor_arch, &config.net(&config.actor));
        nets::init_lstm_gates(&critic.0, &critic_arch, &config.net(&config.critic));
        let scaled = Some(("core.", config.rnn_lr_scale));
        let actor = Trained::new("actor", actor, target_actor, config.actor_lr, scaled)?;
        let mut critics = vec![Trained::new("critic", critic, target_critic, config.critic_lr, scaled)?];
        // Built last, so that everything above draws the same weights with or without it.
        if config.twin_critics {
            let second = critic_over(nn::VarStore::new(device));
            let target = critic_over(nn::VarStore::new(device));
            nets::init_lstm_gates(&second.0, &critic_arch, &config.net(&config.critic));
            critics.push(Trained::new("critic2", second, target, config.critic_lr, scaled)?);
        }
        Ok(Agent {
            config,
            device,
            actor,
            critics,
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
    /// clipped).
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

    /// RSVG(0)'s `nu` for the actor's actions on `batch`; none for a deterministic policy.
    fn policy_noise(&mut self, batch: &Batch) -> Option<Tensor> {
        match self.config.output() {
            OutputKind::Gaussian => Some(self.normal(&batch.action.size())),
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

    /// One update on `batch`: Algorithm 1's inner loop, the module docs' steps 1-4. The critic's half
    /// ([`critic_half`]: steps 1, 2 and the critics' step 4) and the actor's half ([`actor_half`]: step 3
    /// and its step 4) read the same parameters and write disjoint ones, so they may run side by side
    /// ([`both`]); the actor's target moves after both, since the critic's half reads it.
    pub fn update(&mut self, batch: &Batch) -> UpdateStats {
        let noise = UpdateNoise { target: self.target_noise(&batch.prev_action.size()), nu: self.policy_noise(batch) };
        let lr_factor = self.config.lr_factor(self.updates);
        self.actor.begin(self.config.actor_lr * lr_factor);
        for critic in &mut self.critics {
            critic.begin(self.config.critic_lr * lr_factor);
        }
        let c = &self.config;
        let k = Constants { gamma: c.gamma, tau: c.tau, clip: c.grad_clip, action_reg: c.action_reg };
        let pool = self.halves.clone();
        let (critic_end, actor_end) = crossing(pool.is_some());
        // Side by side, the target policy's trunk runs on the actor's half; in turn, here, first.
        if pool.is_none() {
            let _ = actor_end.next_tx.send(target_features(&self.actor.target, &Histories::of(batch)));
        }
        let target_head = self.actor.target.head().shared();
        let frozen = self.critics[0].net.frozen_head();
        let (critics, actor) = (&mut self.critics, &mut self.actor);
        // Each half owns its handles on the batch (a tensor handle may not be shared between threads).
        let (c_batch, a_batch) = (Histories::of(batch), Histories::of(batch));
        let (critic_half, actor_half) = both(
            pool.as_deref(),
            move || critic_half(critics, &target_head, c_batch, noise.target, critic_end, k),
            move || actor_half(actor, &frozen, a_batch, noise.nu, actor_end, k),
        );
        let mut clock = Clock::start();
        self.actor.move_target(k.tau);
        self.updates += 1;
        let after = clock.lap();
        critic_half.stats(actor_half, lr_factor, after)
    }

    /// The critic targets of step 1 on `batch`, `[N, T]`, without gradient, as [`Agent::update`] forms
    /// them ([`critic_targets`]), with a fresh draw of the target policy's noise. Padding steps get
    /// values too; the mask removes them from every loss.
    pub fn targets(&mut self, batch: &Batch) -> Tensor {
        let noise = self.target_noise(&batch.prev_action.size());
        let b = Histories::of(batch);
        let a_next = next_actions(&self.actor.target, &b, noise.as_ref());
        critic_targets(&self.critics, &b, self.config.gamma, &a_next)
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
        tch::no_grad(|| {
            let loss = |c: &Critic| critic_loss(c, &c.features(&b.obs, &b.prev), &b, &y).0.double_value(&[]);
            self.critics.iter().map(|c| loss(&c.net)).collect()
        })
    }

    /// The actor loss of step 3 on `batch` without updating anything, from [`actor_loss`], the function
    /// the update uses (with a fresh `nu` for RSVG(0)).
    pub fn actor_loss(&mut self, batch: &Batch) -> f64 {
        let nu = self.policy_noise(batch);
        let b = Histories::of(batch);
        let critic = &self.critics[0].net;
        tch::no_grad(|| {
            let (a_pi, pre) = self.actor.net.act_and_preactivation(&b.obs, &b.prev, nu.as_ref());
            let h = critic.features(&b.obs, &b.prev);
            actor_loss(&critic.frozen_head(), &h, &a_pi, &pre, &b.mask, self.config.action_reg).double_value(&[])
        })
    }

    /// The current policy as a snapshot for the actors.
    pub fn snapshot(&self, version: u64) -> PolicySnapshot {
        self.actor.net.snapshot(&self.actor.vs, version, self.updates)
    }

    /// Changes both learning rates from the next update on (the optimiser state is kept; a `lr_decay`
    /// scales them as before).
    pub fn set_learning_rates(&mut self, actor_lr: f64, critic_lr: f64) {
        self.config.actor_lr = actor_lr;
        self.config.critic_lr = critic_lr;
    }

    pub fn actor(&self) -> &Actor {
        &self.actor.net
    }

    pub fn critic(&self) -> &Critic {
        &self.critics[0].net
    }

    /// The second critic, with `twin_critics`.
    pub fn twin_critic(&self) -> Option<&Critic> {
        self.critics.get(1).map(|c| &c.net)
    }

    pub fn actor_vs(&self) -> &nn::VarStore {
        &self.actor.vs
    }

    pub fn critic_vs(&self) -> &nn::VarStore {
        &self.critics[0].vs
    }
}

/// The critic's half of an update: steps 1, 2 and the critics' part of 4. It sends the first critic's
/// history features `h_t` to the actor's half, and takes the target policy's trunk features from it.
fn critic_half(
    critics: &mut [Trained<Critic>],
    target_head: &ActorHead,
    b: Histories,
    target_noise: Option<Tensor>,
    cross: CriticEnd,
    k: Constants,
) -> Half {
    let mut clock = Clock::start();
    let features: Vec<Tensor> = critics.iter().map(|c| c.net.features(&b.obs, &b.prev)).collect();
    let _ = cross.features_tx.send(features[0].detach());
    // 1. y_t = r_t + gamma * not_done_t * min_i Q'_i(h_{t+1}, a'_{t+1}), from the target networks.
    let next =
        clock.wait(|| cross.next_rx.recv().expect("the target policy's features are sent before either half waits"));
    let a_next = tch::no_grad(|| target_policy(target_head, &next, target_noise.as_ref()));
    let y = critic_targets(critics, &b, k.gamma, &a_next);
    // 2. The masked mean of (Q_i(h_t, a_t) - y_t)^2, summed over the critics.
    let (mut loss, q) = critic_loss(&critics[0].net, &features[0], &b, &y);
    for (critic, h) in critics.iter().zip(&features).skip(1) {
        loss = loss + critic_loss(&critic.net, h, &b, &y).0;
    }
    let q_mean = tch::no_grad(|| (&q * &b.mask).sum(Kind::Float) / b.mask.sum(Kind::Float));
    clock.forward_done();
    loss.backward();
    clock.backward_done();
    // 4. Adam on every critic, then its soft target update.
    let grad_norms = critics
        .iter_mut()
        .map(|critic| {
            let norm = critic.step(k.clip);
            critic.move_target(k.tau);
            norm
        })
        .collect();
    clock.optimizer_done();
    Half { loss: loss / critics.len() as f64, q_mean: Some(q_mean), grad_norms, clock: clock.stop() }
}

/// The actor's half of an update: step 3 and the actor's part of 4 (its target moves after both halves),
/// and, with the halves side by side, the target policy's trunk of step 1 for the critic's half.
fn actor_half(
    actor: &mut Trained<Actor>,
    critic: &FrozenQ,
    b: Histories,
    nu: Option<Tensor>,
    cross: ActorEnd,
    k: Constants,
) -> Half {
    let mut clock = Clock::start();
    if cross.sends_target_features {
        let _ = cross.next_tx.send(target_features(&actor.target, &b));
    }
    // 3. -Q(h_t, mu(h_t)) through the critic's fixed features and head, BPTT through the actor.
    let (a_pi, pre) = actor.net.act_and_preactivation(&b.obs, &b.prev, nu.as_ref());
    let h = clock.wait(|| cross.features_rx.recv().expect("the critic's half sends its features before anything else"));
    let loss = actor_loss(critic, &h, &a_pi, &pre, &b.mask, k.action_reg);
    clock.forward_done();
    loss.backward();
    clock.backward_done();
    // 4. Adam on the actor.
    let grad_norms = vec![actor.step(k.clip)];
    clock.optimizer_done();
    Half { loss, q_mean: None, grad_norms, clock: clock.stop() }
}

/// The critic's ends of the two channels between the halves.
struct CriticEnd {
    features_tx: Sender<Tensor>,
    next_rx: Receiver<Tensor>,
}

/// The actor's ends: it takes the critic's features, and sends the target policy's trunk features when
/// the halves run side by side (otherwise [`Agent::update`] sends them before both).
struct ActorEnd {
    features_rx: Receiver<Tensor>,
    next_tx: Sender<Tensor>,
    sends_target_features: bool,
}

/// The two channels between the halves: the critic's history features `h_t` (critic to actor) and the
/// target policy's trunk features over `h_1 .. h_{T+1}` (actor, or the caller, to critic).
fn crossing(side_by_side: bool) -> (CriticEnd, ActorEnd) {
    let (features_tx, features_rx) = channel();
    let (next_tx, next_rx) = channel();
    (CriticEnd { features_tx, next_rx }, ActorEnd { features_rx, next_tx, sends_target_features: side_by_side })
}

/// What each half of an update hands back.
struct Half {
    loss: Tensor,
    /// The first critic's mean `Q(h_t, a_t)`, from the critic's half.
    q_mean: Option<Tensor>,
    /// Each network's gradient norm before clipping (the critics', or the actor's).
    grad_norms: Vec<f64>,
    clock: HalfTimes,
}

impl Half {
    /// The update's stats from the critic's half (`self`) and the actor's, with `after` seconds spent
    /// after both.
    fn stats(self, actor: Half, lr_factor: f64, after: f64) -> UpdateStats {
        let (c, a) = (self.clock, actor.clock);
        UpdateStats {
            critic_loss: self.loss.double_value(&[]),
            actor_loss: actor.loss.double_value(&[]),
            q_mean: self.q_mean.map_or(f64::NAN, |q| q.double_value(&[])),
            critic_grad_norm: self.grad_norms[0],
            actor_grad_norm: actor.grad_norms[0],
            critic2_grad_norm: self.grad_norms.get(1).copied(),
            lr_factor,
            forward_s: c.forward + a.forward,
            backward_s: c.backward + a.backward,
            optimizer_s: c.optimizer + a.optimizer + after,
            critic_half_s: c.span,
            actor_half_s: a.span,
            wait_s: c.waited + a.waited,
        }
    }
}

/// A half's seconds in forward passes and losses (waits included), backward, the optimiser, waiting for
/// the other half, and from its start to its end.
#[derive(Clone, Copy)]
struct HalfTimes {
    forward: f64,
    backward: f64,
    optimizer: f64,
    waited: f64,
    span: f64,
}

/// Times a half's phases, so that the formulas carry only a mark at each phase's end.
struct Clock {
    start: Instant,
    mark: Instant,
    times: HalfTimes,
}

impl Clock {
    fn start() -> Self {
        let now = Instant::now();
        Clock {
            start: now,
            mark: now,
            times: HalfTimes { forward: 0.0, backward: 0.0, optimizer: 0.0, waited: 0.0, span: 0.0 },
        }
    }

    /// Seconds since the last mark, moving the mark to now.
    fn lap(&mut self) -> f64 {
        let now = Instant::now();
        let s = (now - self.mark).as_secs_f64();
        self.mark = now;
        s
    }

    /// Runs `f`, counting its time as waiting for the other half.
    fn wait<T>(&mut self, f: impl FnOnce() -> T) -> T {
        let start = Instant::now();
        let value = f();
        self.times.waited += start.elapsed().as_secs_f64();
        value
    }

    fn forward_done(&mut self) {
        self.times.forward = self.lap();
    }

    fn backward_done(&mut self) {
        self.times.backward = self.lap();
    }

    fn optimizer_done(&mut self) {
        self.times.optimizer = self.lap();
    }

    fn stop(mut self) -> HalfTimes {
        self.times.span = self.start.elapsed().as_secs_f64();
        self.times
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
/// or, with twin critics, the smaller of the two target critics' values. `not_done` is 0 after a
/// terminated step only: a truncated one bootstraps.
fn critic_targets(critics: &[Trained<Critic>], b: &Histories, gamma: f64, a_next: &Tensor) -> Tensor {
    let t = b.full_obs.size()[1] - 1;
    let q_next = tch::no_grad(|| {
        let value = |c: &Critic| c.q(&c.features(&b.full_obs, &b.full_prev), a_next).narrow(1, 1, t);
        let first = value(&critics[0].target);
        critics[1..].iter().fold(first, |q, c| q.minimum(&value(&c.target)))
    });
    &b.reward + gamma * &b.not_done * q_next
}

/// Step 2, one critic's loss: the mean over the real steps (the mask) of `(Q(h_t, a_t) - y_t)^2` with the
/// critic's history features `h`. Returns the loss and `Q(h_t, a_t)`.
fn critic_loss(critic: &Critic, h: &Tensor, b: &Histories, y: &Tensor) -> (Tensor, Tensor) {
    let q = critic.q(h, &b.action);
    let loss = (&q - y).square().multiply(&b.mask).sum(Kind::Float) / b.mask.sum(Kind::Float);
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
