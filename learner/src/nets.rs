//! The networks, in tch. Actor and critic are separate networks that share nothing (as in the paper).
//!
//! Both start with a *trunk* that reads the history step by step — `o_t` (through a conv encoder for
//! pixel tasks) and `a_{t-1}` — and produces features `h_t`: the hidden state of an LSTM, GRU or tanh RNN
//! (with `skip`, the embedding of `o_t` beside it), or for feed-forward nets (DDPG) just that embedding.
//! The actor maps `h_t` to an action, the critic maps `[h_t, a_t]` to `Q(h_t, a_t)`. Whole sequences run
//! through libtorch's fused recurrent ops from a zero initial state.
//!
//! The actor computes exactly the function of `policy::Policy` (the plain-Rust forward pass the
//! actors run), with the same tensor names; the parity test in `tests/` holds them together.

use contract::{Architecture, ConvLayer, CoreKind, NamedTensor, OutputKind, PolicySnapshot};
use serde::{Deserialize, Serialize};
use tasks::TaskSpec;
use tch::{Kind, Tensor, nn};

/// Sizes of one network. Defaults are the recipe that works for recurrent off-policy agents on these tasks
/// (pomdp-baselines, Ni et al. 2022): embeddings 32 (observation) and 8 (action), a 64-unit LSTM, heads of 128×128.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NetConfig {
    /// Recurrent core: `lstm`, `gru`, `rnn` (tanh) or `none` (feed-forward, DDPG). Default `lstm`.
    pub core: CoreKind,
    /// Units of the recurrent core. Default 64.
    pub hidden: usize,
    /// Added at initialisation to an LSTM core's forget-gate biases (LSTM only). PyTorch's default init
    /// leaves the forget gate near 0.5, so a cell's memory — and the gradient that would teach it to
    /// keep something — halves every step; 1 (Jozefowicz et al., 2015) lets tasks that must hold a value
    /// for tens of steps, like the water maze's platform, learn to. Default 0 (PyTorch's init).
    pub forget_bias: f64,
    /// Chrono initialisation (Tallec & Ollivier, 2018) of an LSTM core for memories up to this many
    /// steps (LSTM only): each unit's forget-gate bias gets `+ln(U(1, T-1))` and its input-gate bias the
    /// same amount subtracted, so the units start with time constants spread over `1..T` steps and a
    /// cell that averages instead of summing. 0 turns it off. Default 0; it cannot be combined with
    /// `forget_bias`.
    pub chrono: usize,
    /// Recurrent cores: the head reads the observation embedding beside the hidden state (`[h_t, e_t]`),
    /// so the core's state can hold what must be remembered instead of also carrying the present
    /// observation through (the "current feature" branch of LSTM-TD3, Meng et al., 2021). Default false.
    pub skip: bool,
    /// Width of the observation embedding. Default 32.
    pub obs_embed: usize,
    /// Width of the previous-action embedding (recurrent cores). Default 8.
    pub act_embed: usize,
    /// Hidden layers of the head MLP. Default `[128, 128]`.
    pub head: Vec<usize>,
    /// Conv encoder for pixel tasks (ignored otherwise). Default: 16 channels 5×5 stride 2, then 32
    /// channels 5×5 stride 2.
    pub conv: Vec<ConvLayer>,
}

impl Default for NetConfig {
    fn default() -> Self {
        NetConfig {
            core: CoreKind::Lstm,
            hidden: 64,
            forget_bias: 0.0,
            chrono: 0,
            skip: false,
            obs_embed: 32,
            act_embed: 8,
            head: vec![128, 128],
            conv: vec![
                ConvLayer { channels: 16, kernel: 5, stride: 2 },
                ConvLayer { channels: 32, kernel: 5, stride: 2 },
            ],
        }
    }
}

impl NetConfig {
    /// The architecture description of an actor with this config on `task`.
    pub fn actor_arch(&self, task: &TaskSpec, output: OutputKind) -> Architecture {
        Architecture {
            obs_dim: task.obs_dim,
            act_dim: task.act_dim,
            frame: task.frame,
            conv: if task.frame.is_some() { self.conv.clone() } else { Vec::new() },
            obs_embed: self.obs_embed,
            act_embed: if self.core == CoreKind::None { 0 } else { self.act_embed },
            core: self.core,
            hidden: self.hidden,
            head: self.head.clone(),
            output,
            skip: self.skip && self.core != CoreKind::None,
        }
    }
}

/// Applies `net`'s `forget_bias` and `chrono` to the gate biases of the network in `vs` with architecture
/// `arch`, if its core is an LSTM (libtorch's gate order is input, forget, cell, output). Chrono's draw
/// comes from libtorch's seeded generator, after every weight is initialised.
pub fn init_lstm_gates(vs: &nn::VarStore, arch: &Architecture, net: &NetConfig) {
    if arch.core != CoreKind::Lstm || (net.forget_bias == 0.0 && net.chrono == 0) {
        return;
    }
    if let Some(b) = vs.variables().get("core.bias_ih_l0") {
        let h = arch.hidden as i64;
        tch::no_grad(|| {
            let _ = b.narrow(0, h, h).g_add_scalar_(net.forget_bias);
            if net.chrono > 0 {
                let t = (net.chrono - 1) as f64;
                let shift = Tensor::empty([h], (b.kind(), b.device())).uniform_(1.0, t).log_();
                let _ = b.narrow(0, h, h).g_add_(&shift);
                let _ = b.narrow(0, 0, h).g_sub_(&shift);
            }
        });
    }
}

/// The history reader shared in shape (never in weights) by actor and critic.
#[derive(Debug)]
struct Trunk {
    arch: Architecture,
    conv: Vec<nn::Conv2D>,
    obs_embed: nn::Linear,
    act_embed: Option<nn::Linear>,
    /// `[w_ih, w_hh, b_ih, b_hh]` in libtorch's flat-weights order.
    core: Vec<Tensor>,
    /// Per input feature, the factor it is multiplied by before the embedding reads it (low-dimensional
    /// observations only; [`crate::agent::AgentConfig::obs_scale`]), with the same values as a tensor.
    scale: Option<(Vec<f32>, Tensor)>,
}

impl Trunk {
    /// A trunk of `arch` whose observation features are multiplied by `scale` (empty: by 1) before they
    /// are embedded; `scale` has one factor per feature of `arch.obs_dim` (the caller checks).
    fn new(p: &nn::Path, arch: &Architecture, scale: &[f64]) -> Self {
        let mut conv = Vec::new();
        let mut in_ch = 1;
        for (i, c) in arch.conv.iter().enumerate() {
            let cfg = nn::ConvConfig { stride: c.stride as i64, ..Default::default() };
            conv.push(nn::conv2d(p / format!("conv{i}"), in_ch, c.channels as i64, c.kernel as i64, cfg));
            in_ch = c.channels as i64;
        }
        let obs_embed =
            nn::linear(p / "obs_embed", arch.obs_embed_input() as i64, arch.obs_embed as i64, Default::default());
        let (act_embed, core) = if arch.core == CoreKind::None {
            (None, Vec::new())
        } else {
            let act = nn::linear(p / "act_embed", arch.act_dim as i64, arch.act_embed as i64, Default::default());
            let (g, h) = ((arch.core.gates() * arch.hidden) as i64, arch.hidden as i64);
            // PyTorch's default recurrent init: U(-1/sqrt(H), 1/sqrt(H)) for every weight and bias.
            let k = 1.0 / (arch.hidden as f64).sqrt();
            let init = nn::Init::Uniform { lo: -k, up: k };
            let core = p / "core";
            let weights = vec![
                core.var("weight_ih_l0", &[g, arch.core_input() as i64], init),
                core.var("weight_hh_l0", &[g, h], init),
                core.var("bias_ih_l0", &[g], init),
                core.var("bias_hh_l0", &[g], init),
            ];
            (Some(act), weights)
        };
        let scale = (!scale.is_empty()).then(|| {
            let v: Vec<f32> = scale.iter().map(|&x| x as f32).collect();
            let t = Tensor::from_slice(&v).to_device(p.device());
            (v, t)
        });
        Trunk { arch: arch.clone(), conv, obs_embed, act_embed, core, scale }
    }

    /// Width of the features this trunk outputs.
    fn features(&self) -> usize {
        self.arch.features()
    }

    /// `obs` `[N, T, obs_dim]`, `prev_action` `[N, T, act_dim]` → features `[N, T, F]`.
    fn forward(&self, obs: &Tensor, prev_action: &Tensor) -> Tensor {
        let (n, t) = (obs.size()[0], obs.size()[1]);
        let x = match (self.arch.frame, &self.scale) {
            (None, None) => obs.shallow_clone(),
            (None, Some((_, scale))) => obs * scale,
            (Some(f), _) => {
                let pixels = (f.height * f.width) as i64;
                let mut z = obs.narrow(2, 0, pixels).reshape([n * t, 1, f.height as i64, f.width as i64]);
                for c in &self.conv {
                    z = z.apply(c).relu();
                }
                let z = z.reshape([n, t, -1]);
                let extra = obs.size()[2] - pixels;
                if extra > 0 { Tensor::cat(&[z, obs.narrow(2, pixels, extra)], 2) } else { z }
            }
        };
        let e = x.apply(&self.obs_embed).relu();
        let Some(act_embed) = &self.act_embed else { return e };
        let input = Tensor::cat(&[&e, &prev_action.apply(act_embed).relu()], 2);
        let h0 = Tensor::zeros([1, n, self.arch.hidden as i64], (input.kind(), input.device()));
        let w: Vec<&Tensor> = self.core.iter().collect();
        let h = match self.arch.core {
            CoreKind::Lstm => {
                let c0 = h0.zeros_like();
                input.lstm(&[&h0, &c0], &w, true, 1, 0.0, true, false, true).0
            }
            CoreKind::Gru => input.gru(&h0, &w, true, 1, 0.0, true, false, true).0,
            CoreKind::Rnn => input.rnn_tanh(&h0, &w, true, 1, 0.0, true, false, true).0,
            CoreKind::None => unreachable!("feed-forward trunks returned above"),
        };
        if self.arch.skip { Tensor::cat(&[h, e], 2) } else { h }
    }
}

fn mlp(p: &nn::Path, input: usize, widths: &[usize]) -> Vec<nn::Linear> {
    let mut layers = Vec::new();
    let mut prev = input as i64;
    for (i, &w) in widths.iter().enumerate() {
        layers.push(nn::linear(p / "head" / i, prev, w as i64, Default::default()));
        prev = w as i64;
    }
    layers
}

/// A final layer initialised small (U(-3e-3, 3e-3), as in DDPG) so early outputs are near zero.
fn small_linear(p: nn::Path, input: usize, output: usize) -> nn::Linear {
    let init = nn::Init::Uniform { lo: -3e-3, up: 3e-3 };
    nn::linear(p, input as i64, output as i64, nn::LinearConfig { ws_init: init, bs_init: Some(init), bias: true })
}

/// The policy network `mu(h_t)` (or the Gaussian `[mean, log_std](h_t)` of RSVG(0)): a trunk and an
/// [`ActorHead`].
#[derive(Debug)]
pub struct Actor {
    trunk: Trunk,
    head: ActorHead,
}

/// The actor's head: an MLP over the history features and the output layer, with the output's form.
#[derive(Debug)]
pub struct ActorHead {
    layers: Vec<nn::Linear>,
    out: nn::Linear,
    act_dim: i64,
    output: OutputKind,
}

impl Actor {
    pub fn new(p: &nn::Path, arch: &Architecture) -> Self {
        Self::scaled(p, arch, &[])
    }

    /// An actor that multiplies each observation feature by `obs_scale` (one factor per feature of
    /// `arch.obs_dim`, or empty for none) before reading it; its [`Actor::snapshot`] folds the factors
    /// into the embedding's weight, so the actors' `policy::Policy` reads the raw observation.
    pub fn scaled(p: &nn::Path, arch: &Architecture, obs_scale: &[f64]) -> Self {
        let trunk = Trunk::new(p, arch, obs_scale);
        let layers = mlp(p, trunk.features(), &arch.head);
        let last = arch.head.last().copied().unwrap_or(trunk.features());
        let out = small_linear(p / "out", last, arch.out_dim());
        let head = ActorHead { layers, out, act_dim: arch.act_dim as i64, output: arch.output };
        Actor { trunk, head }
    }

    pub fn arch(&self) -> &Architecture {
        &self.trunk.arch
    }

    pub fn head(&self) -> &ActorHead {
        &self.head
    }

    /// This actor's variables in `vs` as a snapshot for the actors ([`snapshot`]), with the observation
    /// scale, if any, folded into the embedding's weight: `W (s * o) = (W diag(s)) o`.
    pub fn snapshot(&self, vs: &nn::VarStore, version: u64, learner_step: u64) -> PolicySnapshot {
        let mut snap = snapshot(vs, self.arch(), version, learner_step);
        if let Some((scale, _)) = &self.trunk.scale {
            for t in snap.tensors.iter_mut().filter(|t| t.name == "obs_embed.weight") {
                for row in t.data.chunks_mut(scale.len()) {
                    row.iter_mut().zip(scale).for_each(|(w, s)| *w *= s);
                }
            }
        }
        snap
    }

    /// History features `h_t`, what the head reads: `[N, T, F]`.
    pub fn features(&self, obs: &Tensor, prev_action: &Tensor) -> Tensor {
        self.trunk.forward(obs, prev_action)
    }

    /// The raw output layer over a whole sequence: `[N, T, out_dim]`.
    pub fn forward(&self, obs: &Tensor, prev_action: &Tensor) -> Tensor {
        self.head.forward(&self.features(obs, prev_action))
    }

    /// Actions over a whole sequence. Deterministic policies: `tanh(out)`. Gaussian: `tanh(mean + std * nu)`
    /// with the given `nu` (`[N, T, act_dim]`), re-parameterised so gradients flow through mean and std.
    pub fn act(&self, obs: &Tensor, prev_action: &Tensor, nu: Option<&Tensor>) -> Tensor {
        self.act_and_preactivation(obs, prev_action, nu).0
    }

    /// [`Actor::act`] and the value that went into its `tanh` (`[N, T, act_dim]`): the output of a
    /// deterministic policy, the (noisy) pre-squash sample of a Gaussian one.
    pub fn act_and_preactivation(&self, obs: &Tensor, prev_action: &Tensor, nu: Option<&Tensor>) -> (Tensor, Tensor) {
        self.head.act_and_preactivation(&self.features(obs, prev_action), nu)
    }
}

impl ActorHead {
    pub fn output(&self) -> OutputKind {
        self.output
    }

    /// The raw output layer for features `[N, T, F]`: `[N, T, out_dim]`.
    pub fn forward(&self, features: &Tensor) -> Tensor {
        let mut z = features.shallow_clone();
        for layer in &self.layers {
            z = z.apply(layer).relu();
        }
        z.apply(&self.out)
    }

    /// [`Actor::act_and_preactivation`] from the trunk's features.
    pub fn act_and_preactivation(&self, features: &Tensor, nu: Option<&Tensor>) -> (Tensor, Tensor) {
        let out = self.forward(features);
        let a = self.act_dim;
        let pre = match (self.output, nu) {
            (OutputKind::Deterministic, _) => out,
            (OutputKind::Gaussian, None) => out.narrow(2, 0, a),
            (OutputKind::Gaussian, Some(nu)) => {
                let mean = out.narrow(2, 0, a);
                let log_std =
                    out.narrow(2, a, a).clamp(f64::from(contract::LOG_STD_MIN), f64::from(contract::LOG_STD_MAX));
                mean + log_std.exp() * nu
            }
        };
        (pre.tanh(), pre)
    }

    /// The same head through handles of its own on the same weights, for another thread (a tensor
    /// handle may not be shared between threads). It reads the weights as they are when it runs.
    pub fn shared(&self) -> ActorHead {
        let share =
            |l: &nn::Linear| nn::Linear { ws: l.ws.shallow_clone(), bs: l.bs.as_ref().map(Tensor::shallow_clone) };
        ActorHead {
            layers: self.layers.iter().map(share).collect(),
            out: share(&self.out),
            act_dim: self.act_dim,
            output: self.output,
        }
    }
}

/// The critic `Q(h_t, a_t)`: its own trunk over the history, and a head over `[h_t, a_t]`.
#[derive(Debug)]
pub struct Critic {
    trunk: Trunk,
    head: Vec<nn::Linear>,
    out: nn::Linear,
    /// The features of the first observation `o_1` that the trunk reads beside every `o_t` (an `i64`
    /// index tensor), if any.
    first_obs: Option<Tensor>,
}

impl Critic {
    pub fn new(p: &nn::Path, arch: &Architecture) -> Self {
        Self::reading_first(p, arch, &[], &[])
    }

    /// A critic whose trunk reads, beside each observation `o_t`, the features `first_obs` (indices into
    /// the observation) of the episode's first observation `o_1`. `o_1` is part of every history, so this
    /// is still a critic of the history `Q(h_t, a_t)`; it is handed, at every step, what the history's
    /// first step showed, instead of having to carry it through its core. Indices must lie below
    /// `arch.obs_dim` (the caller checks; [`crate::agent::AgentConfig::critic_first_obs`]). Each
    /// observation feature, and each of `o_1`'s beside it, is multiplied by its factor of `obs_scale`
    /// (one per feature of `arch.obs_dim`, or empty for none) before the trunk reads it.
    pub fn reading_first(p: &nn::Path, arch: &Architecture, first_obs: &[usize], obs_scale: &[f64]) -> Self {
        let mut trunk_arch = arch.clone();
        trunk_arch.obs_dim += first_obs.len();
        let mut scale = obs_scale.to_vec();
        if !scale.is_empty() {
            scale.extend(first_obs.iter().map(|&i| obs_scale[i]));
        }
        let trunk = Trunk::new(p, &trunk_arch, &scale);
        let head = mlp(p, trunk.features() + arch.act_dim, &arch.head);
        let last = arch.head.last().copied().unwrap_or(trunk.features() + arch.act_dim);
        let out = small_linear(p / "out", last, 1);
        let first_obs = (!first_obs.is_empty()).then(|| {
            let idx: Vec<i64> = first_obs.iter().map(|&i| i as i64).collect();
            Tensor::from_slice(&idx).to_device(p.device())
        });
        Critic { trunk, head, out, first_obs }
    }

    /// History features `h_t`, `[N, T, F]`, from whole histories `obs` `[N, T, obs_dim]` (index 0 is the
    /// episode's first observation) and `prev_action` `[N, T, act_dim]`.
    pub fn features(&self, obs: &Tensor, prev_action: &Tensor) -> Tensor {
        match &self.first_obs {
            None => self.trunk.forward(obs, prev_action),
            Some(idx) => {
                let (n, t) = (obs.size()[0], obs.size()[1]);
                let held = obs.narrow(1, 0, 1).index_select(2, idx).expand([n, t, idx.size()[0]], false);
                self.trunk.forward(&Tensor::cat(&[obs, &held], 2), prev_action)
            }
        }
    }

    /// `Q` for features `[N, T, F]` and actions `[N, T, A]`: `[N, T]`.
    pub fn q(&self, features: &Tensor, action: &Tensor) -> Tensor {
        let mut z = Tensor::cat(&[features, action], 2);
        for layer in &self.head {
            z = z.apply(layer).relu();
        }
        z.apply(&self.out).squeeze_dim(2)
    }

    /// `Q` with the critic's weights held constant: gradients flow to `action` only. This is the actor
    /// loss's view of the critic — no gradient ever reaches the critic from it, and autograd skips the
    /// weight-gradient products it would otherwise compute and throw away.
    pub fn q_frozen(&self, features: &Tensor, action: &Tensor) -> Tensor {
        self.frozen_head().q(features, action)
    }

    /// A copy of the head's weights: `Q` as a constant function of its inputs, in a value of its own that
    /// another thread can use while this critic is differentiated and stepped.
    pub fn frozen_head(&self) -> FrozenQ {
        let detach = |l: &nn::Linear| (l.ws.detach().copy(), l.bs.as_ref().map(|b| b.detach().copy()));
        FrozenQ { layers: self.head.iter().map(detach).collect(), out: detach(&self.out) }
    }
}

/// A critic head with constant weights (see [`Critic::frozen_head`]).
#[derive(Debug)]
pub struct FrozenQ {
    /// Per hidden layer: the weight and the bias.
    layers: Vec<(Tensor, Option<Tensor>)>,
    out: (Tensor, Option<Tensor>),
}

impl FrozenQ {
    pub fn q(&self, features: &Tensor, action: &Tensor) -> Tensor {
        let linear = |z: &Tensor, (w, b): &(Tensor, Option<Tensor>)| z.linear(w, b.as_ref());
        let mut z = Tensor::cat(&[features, action], 2);
        for layer in &self.layers {
            z = linear(&z, layer).relu();
        }
        linear(&z, &self.out).squeeze_dim(2)
    }
}

/// Copies an actor's variables into a snapshot (on the CPU, in the architecture's tensor order).
pub fn snapshot(vs: &nn::VarStore, arch: &Architecture, version: u64, learner_step: u64) -> PolicySnapshot {
    let vars = vs.variables();
    let tensors = arch
        .tensor_shapes()
        .into_iter()
        .map(|(name, shape)| {
            // Every name in `tensor_shapes` is created by `Actor::new` with the same architecture.
            let t = vars.get(&name).map(|t| t.detach().to_device(tch::Device::Cpu).to_kind(Kind::Float));
            let data = t.map(|t| Vec::<f32>::try_from(t.flatten(0, -1)).unwrap_or_default()).unwrap_or_default();
            NamedTensor { name, shape, data }
        })
        .collect();
    PolicySnapshot { version, learner_step, arch: arch.clone(), tensors }
}
