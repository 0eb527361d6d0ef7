//! Policy snapshots and their plain-Rust forward pass.
//!
//! A [`PolicySnapshot`] is the contract between the learner and the actors: a version, an
//! [`Architecture`] and named `f32` tensors. Actors run it with [`Policy`], a forward pass written here in
//! plain Rust, so they need no libtorch (and skip its per-call overhead). The learner's tch network
//! (`learner::nets::Actor`) computes exactly the same function; a parity test holds them to 1e-5.
//!
//! The network, step by step, with `x` the observation and `p` the previous action:
//! 1. pixel tasks: the frame part of `x` goes through the conv layers (ReLU after each), is flattened
//!    (channel-major, as libtorch) and concatenated with the rest of `x`;
//! 2. `e = relu(obs_embed(x'))`;
//! 3. recurrent cores read `[e, relu(act_embed(p))]`; feed-forward (`core = none`) passes `e` on and
//!    ignores `p`;
//! 4. `z = relu(head_i(...))` for each head layer, then `out(z)`;
//! 5. deterministic policies act `tanh(out)`; Gaussian ones output `[mean, log_std]` and act
//!    `tanh(mean + exp(clamp(log_std)) * nu)`, `nu ~ N(0, I)` (deterministically `tanh(mean)`).
//!
//! Tensor names follow the learner's variable store: `conv{i}.weight` `[out, in, k, k]`, `conv{i}.bias`,
//! `obs_embed.weight` `[out, in]`, `act_embed.*`, `core.weight_ih_l0` `[gates * hidden, in]`,
//! `core.weight_hh_l0`, `core.bias_ih_l0`, `core.bias_hh_l0` (PyTorch gate order: LSTM `i, f, g, o`,
//! GRU `r, z, n`), `head.{i}.*`, `out.*`.

use std::collections::HashMap;

use serde::{Deserialize, Serialize};

use crate::tasks::FrameShape;

/// Bounds on a Gaussian policy's log standard deviation.
pub const LOG_STD_MIN: f32 = -5.0;
pub const LOG_STD_MAX: f32 = 1.0;

/// The recurrent (or not) core of a network.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CoreKind {
    Lstm,
    Gru,
    /// Elman RNN with tanh.
    Rnn,
    /// Feed-forward: no memory, the previous action is not read (DDPG).
    None,
}

impl CoreKind {
    /// Gate blocks stacked in `weight_ih`.
    pub fn gates(self) -> usize {
        match self {
            CoreKind::Lstm => 4,
            CoreKind::Gru => 3,
            CoreKind::Rnn => 1,
            CoreKind::None => 0,
        }
    }
}

/// What the output layer means.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum OutputKind {
    /// `act_dim` outputs; the action is their tanh (RDPG, DDPG).
    Deterministic,
    /// `2 * act_dim` outputs, mean and log-std of a tanh-squashed Gaussian (RSVG(0)).
    Gaussian,
}

/// One conv layer of the pixel encoder (no padding).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ConvLayer {
    pub channels: usize,
    pub kernel: usize,
    pub stride: usize,
}

/// Everything needed to rebuild the actor network around its tensors.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Architecture {
    pub obs_dim: usize,
    pub act_dim: usize,
    /// Pixel tasks: the first `height * width` observation entries are a one-channel frame.
    pub frame: Option<FrameShape>,
    /// Conv layers applied to the frame (empty without one).
    pub conv: Vec<ConvLayer>,
    pub obs_embed: usize,
    /// Width of the previous action's embedding (recurrent cores only).
    pub act_embed: usize,
    pub core: CoreKind,
    pub hidden: usize,
    pub head: Vec<usize>,
    pub output: OutputKind,
}

impl Architecture {
    /// Side lengths of the frame after each conv layer.
    pub fn conv_sides(&self) -> Vec<(usize, usize)> {
        let Some(f) = self.frame else { return Vec::new() };
        let (mut h, mut w) = (f.height, f.width);
        self.conv
            .iter()
            .map(|c| {
                h = (h.saturating_sub(c.kernel)) / c.stride + 1;
                w = (w.saturating_sub(c.kernel)) / c.stride + 1;
                (h, w)
            })
            .collect()
    }

    /// Inputs of `obs_embed`: the flattened conv output plus the non-frame observation entries.
    pub fn obs_embed_input(&self) -> usize {
        match self.frame {
            None => self.obs_dim,
            Some(f) => {
                let (h, w) = self.conv_sides().last().copied().unwrap_or((f.height, f.width));
                let c = self.conv.last().map_or(1, |c| c.channels);
                c * h * w + self.obs_dim - f.height * f.width
            }
        }
    }

    /// Inputs of the recurrent core.
    pub fn core_input(&self) -> usize {
        self.obs_embed + self.act_embed
    }

    /// Outputs of the last layer.
    pub fn out_dim(&self) -> usize {
        match self.output {
            OutputKind::Deterministic => self.act_dim,
            OutputKind::Gaussian => 2 * self.act_dim,
        }
    }

    /// Every tensor the network needs, with its shape, in a fixed order.
    pub fn tensor_shapes(&self) -> Vec<(String, Vec<usize>)> {
        let mut v = Vec::new();
        let mut in_ch = 1;
        for (i, c) in self.conv.iter().enumerate() {
            v.push((format!("conv{i}.weight"), vec![c.channels, in_ch, c.kernel, c.kernel]));
            v.push((format!("conv{i}.bias"), vec![c.channels]));
            in_ch = c.channels;
        }
        v.push(("obs_embed.weight".into(), vec![self.obs_embed, self.obs_embed_input()]));
        v.push(("obs_embed.bias".into(), vec![self.obs_embed]));
        let mut features = self.obs_embed;
        if self.core != CoreKind::None {
            v.push(("act_embed.weight".into(), vec![self.act_embed, self.act_dim]));
            v.push(("act_embed.bias".into(), vec![self.act_embed]));
            let g = self.core.gates() * self.hidden;
            v.push(("core.weight_ih_l0".into(), vec![g, self.core_input()]));
            v.push(("core.weight_hh_l0".into(), vec![g, self.hidden]));
            v.push(("core.bias_ih_l0".into(), vec![g]));
            v.push(("core.bias_hh_l0".into(), vec![g]));
            features = self.hidden;
        }
        for (i, &width) in self.head.iter().enumerate() {
            v.push((format!("head.{i}.weight"), vec![width, features]));
            v.push((format!("head.{i}.bias"), vec![width]));
            features = width;
        }
        v.push(("out.weight".into(), vec![self.out_dim(), features]));
        v.push(("out.bias".into(), vec![self.out_dim()]));
        v
    }

    fn validate(&self) -> Result<(), PolicyError> {
        let bad = |m: String| Err(PolicyError::Architecture(m));
        if self.obs_dim == 0 || self.act_dim == 0 || self.obs_embed == 0 {
            return bad("obs_dim, act_dim and obs_embed must be positive".into());
        }
        if self.core != CoreKind::None && (self.hidden == 0 || self.act_embed == 0) {
            return bad("a recurrent core needs hidden > 0 and act_embed > 0".into());
        }
        match self.frame {
            Some(f) if f.height * f.width > self.obs_dim => {
                return bad(format!("frame {}x{} is larger than obs_dim {}", f.height, f.width, self.obs_dim));
            }
            Some(_) if self.conv.is_empty() => return bad("a frame needs at least one conv layer".into()),
            None if !self.conv.is_empty() => return bad("conv layers without a frame".into()),
            _ => {}
        }
        if self.conv.iter().any(|c| c.channels == 0 || c.kernel == 0 || c.stride == 0) {
            return bad("conv layers need positive channels, kernel and stride".into());
        }
        if let Some(f) = self.frame {
            let (mut h, mut w) = (f.height, f.width);
            for c in &self.conv {
                if c.kernel > h || c.kernel > w {
                    return bad(format!("conv kernel {} does not fit a {h}x{w} input", c.kernel));
                }
                h = (h - c.kernel) / c.stride + 1;
                w = (w - c.kernel) / c.stride + 1;
            }
        }
        if self.head.contains(&0) {
            return bad("head layers must be positive".into());
        }
        Ok(())
    }
}

/// A named `f32` tensor, row-major.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NamedTensor {
    pub name: String,
    pub shape: Vec<usize>,
    pub data: Vec<f32>,
}

/// The learner publishes these; actors run them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PolicySnapshot {
    /// Increases with every publication; actors switch only between episodes.
    pub version: u64,
    /// Learner updates done when this snapshot was taken.
    pub learner_step: u64,
    pub arch: Architecture,
    pub tensors: Vec<NamedTensor>,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PolicyError {
    #[error("invalid architecture: {0}")]
    Architecture(String),
    #[error("snapshot lacks tensor {0}")]
    Missing(String),
    #[error("tensor {name} has shape {got:?}, the architecture needs {want:?}")]
    Shape { name: String, got: Vec<usize>, want: Vec<usize> },
    #[error("tensor {name} has {got} values for shape {shape:?}")]
    Data { name: String, got: usize, shape: Vec<usize> },
    #[error("tensor {0} is not part of this architecture")]
    Unexpected(String),
    #[error("tensor {name} holds a non-finite value at {index}")]
    NonFinite { name: String, index: usize },
    #[error("{what} has {got} values, expected {expected}")]
    Input { what: &'static str, got: usize, expected: usize },
}

/// A dense layer `y = W x + b`, `W` row-major `[out, in]`.
#[derive(Debug, Clone)]
struct Dense {
    w: Vec<f32>,
    b: Vec<f32>,
    inputs: usize,
}

impl Dense {
    fn outputs(&self) -> usize {
        self.b.len()
    }

    #[inline(always)]
    fn forward<const F: bool>(&self, x: &[f32], y: &mut [f32]) {
        for ((yo, row), b) in y.iter_mut().zip(self.w.chunks_exact(self.inputs)).zip(&self.b) {
            *yo = b + dot::<F>(row, x);
        }
    }
}

/// Whether this CPU runs the AVX2 + FMA build of the forward pass (detected once; one binary runs
/// everywhere).
fn has_avx2_fma() -> bool {
    static DETECTED: std::sync::LazyLock<bool> = std::sync::LazyLock::new(|| {
        #[cfg(target_arch = "x86_64")]
        {
            std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            false
        }
    });
    *DETECTED
}

/// Sixteen independent accumulators (two AVX registers) so the loop vectorises and pipelines.
#[inline(always)]
fn dot<const FUSED: bool>(a: &[f32], b: &[f32]) -> f32 {
    #[cfg(target_arch = "x86_64")]
    if FUSED {
        // SAFETY: `FUSED` is only true on the path `Policy::step` takes after detecting AVX2 and FMA.
        return unsafe { dot_fma(a, b) };
    }
    let mut acc = [0.0f32; 16];
    let (ca, cb) = (a.chunks_exact(16), b.chunks_exact(16));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for k in 0..16 {
            acc[k] = if FUSED { x[k].mul_add(y[k], acc[k]) } else { acc[k] + x[k] * y[k] };
        }
    }
    for k in 0..8 {
        acc[k] += acc[k + 8];
    }
    let mut s = ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7]));
    for (x, y) in ra.iter().zip(rb) {
        s += x * y;
    }
    s
}

fn relu(v: &mut [f32]) {
    for x in v {
        *x = x.max(0.0);
    }
}

/// `exp(x)` to about 1e-7 relative error, branch-free so loops over it vectorise: `2^n * e^r` with
/// `n = round(x / ln 2)`, `|r| <= ln 2 / 2` and a degree-7 Taylor polynomial for `e^r`.
#[inline(always)]
fn exp_fast(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_145_75;
    const LN2_LO: f32 = 1.428_606_8e-6;
    let x = x.clamp(-87.0, 88.0);
    // Round to nearest by the 1.5 * 2^23 trick (|x / ln 2| < 2^22 here).
    let n = (x * LOG2E + 12_582_912.0) - 12_582_912.0;
    let r = (x - n * LN2_HI) - n * LN2_LO;
    let p = 1.0
        + r * (1.0
            + r * (0.5
                + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0 + r * (1.0 / 5040.0)))))));
    p * f32::from_bits(((n as i32 + 127) << 23) as u32)
}

/// AVX2 + FMA dot product: two 8-lane accumulators, then the scalar tail.
///
/// # Safety
/// The CPU must support AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn dot_fma(a: &[f32], b: &[f32]) -> f32 {
    use std::arch::x86_64::*;
    let n = a.len().min(b.len());
    let (pa, pb) = (a.as_ptr(), b.as_ptr());
    let mut i = 0;
    // SAFETY: every load reads 8 floats at an index `i` with `i + 8 <= n`, inside both slices; the
    // caller guarantees the instructions exist.
    unsafe {
        let mut acc0 = _mm256_setzero_ps();
        let mut acc1 = _mm256_setzero_ps();
        while i + 16 <= n {
            acc0 = _mm256_fmadd_ps(_mm256_loadu_ps(pa.add(i)), _mm256_loadu_ps(pb.add(i)), acc0);
            acc1 = _mm256_fmadd_ps(_mm256_loadu_ps(pa.add(i + 8)), _mm256_loadu_ps(pb.add(i + 8)), acc1);
            i += 16;
        }
        if i + 8 <= n {
            acc0 = _mm256_fmadd_ps(_mm256_loadu_ps(pa.add(i)), _mm256_loadu_ps(pb.add(i)), acc0);
            i += 8;
        }
        let acc = _mm256_add_ps(acc0, acc1);
        let hi = _mm256_extractf128_ps(acc, 1);
        let lo = _mm256_castps256_ps128(acc);
        let s4 = _mm_add_ps(hi, lo);
        let s2 = _mm_add_ps(s4, _mm_movehl_ps(s4, s4));
        let s1 = _mm_add_ss(s2, _mm_shuffle_ps(s2, s2, 1));
        let mut s = _mm_cvtss_f32(s1);
        while i < n {
            s += *pa.add(i) * *pb.add(i);
            i += 1;
        }
        s
    }
}

/// Logistic sigmoid on every element, via [`exp_fast`] (absolute error about 1e-7).
#[inline(always)]
fn sigmoid_in_place(v: &mut [f32]) {
    for x in v {
        *x = 1.0 / (1.0 + exp_fast(-*x));
    }
}

/// `tanh` on every element as `2 sigmoid(2x) - 1` (absolute error about 2e-7).
#[inline(always)]
fn tanh_in_place(v: &mut [f32]) {
    for x in v {
        *x = 2.0 / (1.0 + exp_fast(-2.0 * *x)) - 1.0;
    }
}

#[derive(Debug, Clone)]
struct Conv {
    w: Vec<f32>,
    b: Vec<f32>,
    layer: ConvLayer,
    in_ch: usize,
    in_side: (usize, usize),
    out_side: (usize, usize),
}

impl Conv {
    /// `x` is `[in_ch, h, w]`, `y` is `[out_ch, h', w']`.
    #[inline(always)]
    fn forward<const F: bool>(&self, x: &[f32], y: &mut [f32]) {
        let (k, s) = (self.layer.kernel, self.layer.stride);
        let (ih, iw) = self.in_side;
        let (oh, ow) = self.out_side;
        for oc in 0..self.layer.channels {
            let wk = &self.w[oc * self.in_ch * k * k..(oc + 1) * self.in_ch * k * k];
            for oy in 0..oh {
                for ox in 0..ow {
                    let mut acc = self.b[oc];
                    for ic in 0..self.in_ch {
                        let plane = &x[ic * ih * iw..(ic + 1) * ih * iw];
                        let wc = &wk[ic * k * k..(ic + 1) * k * k];
                        for ky in 0..k {
                            let row = &plane[(oy * s + ky) * iw + ox * s..][..k];
                            acc += dot::<F>(&wc[ky * k..(ky + 1) * k], row);
                        }
                    }
                    y[(oc * oh + oy) * ow + ox] = acc.max(0.0);
                }
            }
        }
    }
}

/// The recurrent state carried between steps of one episode (zeros at its start).
#[derive(Debug, Clone, PartialEq)]
pub struct PolicyState {
    pub h: Vec<f32>,
    /// LSTM cell state (empty for the other cores).
    pub c: Vec<f32>,
}

/// The snapshot's tensors, checked one by one against the architecture as they are taken.
struct Source<'a> {
    by_name: HashMap<&'a str, &'a NamedTensor>,
    shapes: Vec<(String, Vec<usize>)>,
}

impl Source<'_> {
    fn take(&mut self, name: &str) -> Result<Vec<f32>, PolicyError> {
        let missing = || PolicyError::Missing(name.into());
        let want = &self.shapes.iter().find(|(n, _)| n == name).ok_or_else(missing)?.1;
        let t = self.by_name.remove(name).ok_or_else(missing)?;
        if &t.shape != want {
            return Err(PolicyError::Shape { name: name.into(), got: t.shape.clone(), want: want.clone() });
        }
        if t.data.len() != want.iter().product::<usize>() {
            return Err(PolicyError::Data { name: name.into(), got: t.data.len(), shape: t.shape.clone() });
        }
        if let Some(index) = t.data.iter().position(|v| !v.is_finite()) {
            return Err(PolicyError::NonFinite { name: name.into(), index });
        }
        Ok(t.data.clone())
    }

    fn dense(&mut self, name: &str, inputs: usize) -> Result<Dense, PolicyError> {
        Ok(Dense { w: self.take(&format!("{name}.weight"))?, b: self.take(&format!("{name}.bias"))?, inputs })
    }
}

/// A snapshot made runnable: validated weights and scratch buffers.
#[derive(Debug, Clone)]
pub struct Policy {
    arch: Architecture,
    version: u64,
    conv: Vec<Conv>,
    obs_embed: Dense,
    act_embed: Option<Dense>,
    w_ih: Option<Dense>,
    w_hh: Option<Dense>,
    head: Vec<Dense>,
    out: Dense,
    scratch: Scratch,
}

#[derive(Debug, Clone, Default)]
struct Scratch {
    conv: Vec<Vec<f32>>,
    embed_in: Vec<f32>,
    core_in: Vec<f32>,
    gates_i: Vec<f32>,
    gates_h: Vec<f32>,
    /// One hidden-state-sized temporary (tanh of the LSTM cell, the GRU candidate).
    tmp: Vec<f32>,
    layers: Vec<Vec<f32>>,
}

impl Policy {
    /// Checks every tensor against the architecture and builds the forward pass.
    pub fn from_snapshot(snapshot: &PolicySnapshot) -> Result<Self, PolicyError> {
        let arch = snapshot.arch.clone();
        arch.validate()?;
        let mut src = Source { by_name: HashMap::new(), shapes: arch.tensor_shapes() };
        for t in &snapshot.tensors {
            if !src.shapes.iter().any(|(n, _)| n == &t.name) {
                return Err(PolicyError::Unexpected(t.name.clone()));
            }
            src.by_name.insert(t.name.as_str(), t);
        }
        let mut conv = Vec::new();
        if let Some(f) = arch.frame {
            let sides = arch.conv_sides();
            let (mut in_ch, mut in_side) = (1, (f.height, f.width));
            for (i, (&layer, &out_side)) in arch.conv.iter().zip(&sides).enumerate() {
                let d = src.dense(&format!("conv{i}"), in_ch * layer.kernel * layer.kernel)?;
                conv.push(Conv { w: d.w, b: d.b, layer, in_ch, in_side, out_side });
                in_ch = layer.channels;
                in_side = out_side;
            }
        }
        let obs_embed = src.dense("obs_embed", arch.obs_embed_input())?;
        let (act_embed, w_ih, w_hh) = if arch.core == CoreKind::None {
            (None, None, None)
        } else {
            let act = src.dense("act_embed", arch.act_dim)?;
            let w_ih =
                Dense { w: src.take("core.weight_ih_l0")?, b: src.take("core.bias_ih_l0")?, inputs: arch.core_input() };
            let w_hh =
                Dense { w: src.take("core.weight_hh_l0")?, b: src.take("core.bias_hh_l0")?, inputs: arch.hidden };
            (Some(act), Some(w_ih), Some(w_hh))
        };
        let mut features = if arch.core == CoreKind::None { arch.obs_embed } else { arch.hidden };
        let mut head = Vec::new();
        for (i, &width) in arch.head.iter().enumerate() {
            head.push(src.dense(&format!("head.{i}"), features)?);
            features = width;
        }
        let out = src.dense("out", features)?;
        let scratch = Scratch {
            conv: conv.iter().map(|c| vec![0.0; c.layer.channels * c.out_side.0 * c.out_side.1]).collect(),
            embed_in: vec![0.0; arch.obs_embed_input()],
            core_in: vec![0.0; arch.core_input().max(arch.obs_embed)],
            gates_i: vec![0.0; arch.core.gates() * arch.hidden],
            gates_h: vec![0.0; arch.core.gates() * arch.hidden],
            tmp: vec![0.0; arch.hidden],
            layers: head.iter().map(|d| vec![0.0; d.outputs()]).collect(),
        };
        Ok(Policy { arch, version: snapshot.version, conv, obs_embed, act_embed, w_ih, w_hh, head, out, scratch })
    }

    pub fn arch(&self) -> &Architecture {
        &self.arch
    }

    pub fn version(&self) -> u64 {
        self.version
    }

    /// The state at the start of an episode.
    pub fn initial_state(&self) -> PolicyState {
        let h = if self.arch.core == CoreKind::None { 0 } else { self.arch.hidden };
        let c = if self.arch.core == CoreKind::Lstm { h } else { 0 };
        PolicyState { h: vec![0.0; h], c: vec![0.0; c] }
    }

    /// One step: reads `obs` and the previous action, updates `state`, writes the raw output layer
    /// (`act_dim` values, or mean and log-std for Gaussian policies) into `out`.
    pub fn step(
        &mut self,
        state: &mut PolicyState,
        obs: &[f32],
        prev_action: &[f32],
        out: &mut [f32],
    ) -> Result<(), PolicyError> {
        let a = &self.arch;
        let check = |what, got: usize, expected| {
            if got == expected { Ok(()) } else { Err(PolicyError::Input { what, got, expected }) }
        };
        check("observation", obs.len(), a.obs_dim)?;
        check("previous action", prev_action.len(), a.act_dim)?;
        check("output", out.len(), a.out_dim())?;
        #[cfg(target_arch = "x86_64")]
        if has_avx2_fma() {
            // SAFETY: the CPU supports AVX2 and FMA (detected at run time).
            unsafe { self.step_avx2(state, obs, prev_action, out) };
            return Ok(());
        }
        self.step_impl::<false>(state, obs, prev_action, out);
        Ok(())
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn step_avx2(&mut self, state: &mut PolicyState, obs: &[f32], prev_action: &[f32], out: &mut [f32]) {
        self.step_impl::<true>(state, obs, prev_action, out);
    }

    /// The forward pass proper; sizes were checked by [`Policy::step`]. `F`: fused multiply-add.
    #[inline(always)]
    fn step_impl<const F: bool>(&mut self, state: &mut PolicyState, obs: &[f32], prev_action: &[f32], out: &mut [f32]) {
        let a = &self.arch;
        let s = &mut self.scratch;
        // 1. Encoder.
        match a.frame {
            None => s.embed_in.copy_from_slice(obs),
            Some(f) => {
                let pixels = f.height * f.width;
                let mut input: &[f32] = &obs[..pixels];
                for (conv, buf) in self.conv.iter().zip(s.conv.iter_mut()) {
                    conv.forward::<F>(input, buf);
                    input = buf;
                }
                let n = input.len();
                s.embed_in[..n].copy_from_slice(input);
                s.embed_in[n..].copy_from_slice(&obs[pixels..]);
            }
        }
        // 2. Observation embedding.
        let e = a.obs_embed;
        self.obs_embed.forward::<F>(&s.embed_in, &mut s.core_in[..e]);
        relu(&mut s.core_in[..e]);
        // 3. Core.
        let features: &[f32] = match (&self.act_embed, &self.w_ih, &self.w_hh) {
            (Some(act), Some(w_ih), Some(w_hh)) => {
                act.forward::<F>(prev_action, &mut s.core_in[e..]);
                relu(&mut s.core_in[e..]);
                let h = a.hidden;
                w_ih.forward::<F>(&s.core_in, &mut s.gates_i);
                w_hh.forward::<F>(&state.h, &mut s.gates_h);
                match a.core {
                    CoreKind::Lstm => {
                        let g = &mut s.gates_i;
                        for (x, gh) in g.iter_mut().zip(&s.gates_h) {
                            *x += gh;
                        }
                        // Gate order i, f, g, o (PyTorch): squash each block in one vectorisable pass.
                        sigmoid_in_place(&mut g[..2 * h]);
                        tanh_in_place(&mut g[2 * h..3 * h]);
                        sigmoid_in_place(&mut g[3 * h..]);
                        for j in 0..h {
                            state.c[j] = g[h + j] * state.c[j] + g[j] * g[2 * h + j];
                        }
                        s.tmp.copy_from_slice(&state.c);
                        tanh_in_place(&mut s.tmp);
                        for j in 0..h {
                            state.h[j] = g[3 * h + j] * s.tmp[j];
                        }
                    }
                    CoreKind::Gru => {
                        let (gi, gh) = (&mut s.gates_i, &s.gates_h);
                        for j in 0..2 * h {
                            gi[j] += gh[j];
                        }
                        sigmoid_in_place(&mut gi[..2 * h]);
                        for j in 0..h {
                            s.tmp[j] = gi[2 * h + j] + gi[j] * gh[2 * h + j];
                        }
                        tanh_in_place(&mut s.tmp);
                        for j in 0..h {
                            let z = gi[h + j];
                            state.h[j] = (1.0 - z) * s.tmp[j] + z * state.h[j];
                        }
                    }
                    CoreKind::Rnn => {
                        for j in 0..h {
                            state.h[j] = s.gates_i[j] + s.gates_h[j];
                        }
                        tanh_in_place(&mut state.h);
                    }
                    CoreKind::None => {}
                }
                &state.h
            }
            _ => &s.core_in[..e],
        };
        // 4. Head.
        let mut input = features;
        for (layer, buf) in self.head.iter().zip(s.layers.iter_mut()) {
            layer.forward::<F>(input, buf);
            relu(buf);
            input = buf;
        }
        self.out.forward::<F>(input, out);
    }

    /// The action from a raw output: `tanh(out)`, or for Gaussian policies `tanh(mean + std * nu)` with
    /// `nu` given (pass zeros for the deterministic action).
    pub fn action(&self, out: &[f32], nu: &[f32], action: &mut [f32]) {
        let n = self.arch.act_dim;
        match self.arch.output {
            OutputKind::Deterministic => {
                for (a, o) in action.iter_mut().zip(out) {
                    *a = o.tanh();
                }
            }
            OutputKind::Gaussian => {
                for j in 0..n {
                    let std = out[n + j].clamp(LOG_STD_MIN, LOG_STD_MAX).exp();
                    action[j] = (out[j] + std * nu[j]).tanh();
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn arch(core: CoreKind) -> Architecture {
        Architecture {
            obs_dim: 3,
            act_dim: 2,
            frame: None,
            conv: vec![],
            obs_embed: 4,
            act_embed: if core == CoreKind::None { 0 } else { 2 },
            core,
            hidden: 5,
            head: vec![6],
            output: OutputKind::Deterministic,
        }
    }

    fn snapshot(arch: Architecture) -> PolicySnapshot {
        let tensors = arch
            .tensor_shapes()
            .into_iter()
            .enumerate()
            .map(|(k, (name, shape))| {
                let n: usize = shape.iter().product();
                let data = (0..n).map(|i| ((i * 7 + k * 3) % 11) as f32 / 11.0 - 0.5).collect();
                NamedTensor { name, shape, data }
            })
            .collect();
        PolicySnapshot { version: 3, learner_step: 0, arch, tensors }
    }

    #[test]
    fn lstm_cell_matches_a_hand_written_step() {
        let snap = snapshot(arch(CoreKind::Lstm));
        let mut p = Policy::from_snapshot(&snap).unwrap();
        let mut st = p.initial_state();
        let mut out = [0.0; 2];
        p.step(&mut st, &[0.1, -0.2, 0.3], &[0.5, -0.5], &mut out).unwrap();
        // Recompute by hand from the same tensors.
        let get = |n: &str| snap.tensors.iter().find(|t| t.name == n).unwrap().data.clone();
        let lin = |w: &[f32], b: &[f32], x: &[f32]| -> Vec<f32> {
            b.iter()
                .enumerate()
                .map(|(i, bi)| bi + (0..x.len()).map(|j| w[i * x.len() + j] * x[j]).sum::<f32>())
                .collect()
        };
        let relu = |v: Vec<f32>| v.into_iter().map(|x| x.max(0.0)).collect::<Vec<_>>();
        let e = relu(lin(&get("obs_embed.weight"), &get("obs_embed.bias"), &[0.1, -0.2, 0.3]));
        let ae = relu(lin(&get("act_embed.weight"), &get("act_embed.bias"), &[0.5, -0.5]));
        let x: Vec<f32> = e.into_iter().chain(ae).collect();
        let gi = lin(&get("core.weight_ih_l0"), &get("core.bias_ih_l0"), &x);
        let gh = lin(&get("core.weight_hh_l0"), &get("core.bias_hh_l0"), &[0.0; 5]);
        let g: Vec<f32> = gi.iter().zip(&gh).map(|(a, b)| a + b).collect();
        let sig = |v: f32| 1.0 / (1.0 + (-v).exp());
        let c: Vec<f32> = (0..5).map(|j| sig(g[j]) * g[10 + j].tanh()).collect();
        let h: Vec<f32> = (0..5).map(|j| sig(g[15 + j]) * c[j].tanh()).collect();
        for j in 0..5 {
            assert!((st.h[j] - h[j]).abs() < 1e-6 && (st.c[j] - c[j]).abs() < 1e-6);
        }
        let z = relu(lin(&get("head.0.weight"), &get("head.0.bias"), &h));
        let o = lin(&get("out.weight"), &get("out.bias"), &z);
        assert!((out[0] - o[0]).abs() < 1e-6 && (out[1] - o[1]).abs() < 1e-6);
    }

    #[test]
    fn fast_exp_sigmoid_and_tanh_are_accurate() {
        let mut worst = [0.0f64; 3];
        for i in -20_000..=20_000 {
            let x = i as f32 * 1e-3;
            let e = f64::from(exp_fast(x));
            worst[0] = worst[0].max((e - f64::from(x).exp()).abs() / f64::from(x).exp());
            let mut v = [x];
            sigmoid_in_place(&mut v);
            worst[1] = worst[1].max((f64::from(v[0]) - 1.0 / (1.0 + (-f64::from(x)).exp())).abs());
            let mut t = [x];
            tanh_in_place(&mut t);
            worst[2] = worst[2].max((f64::from(t[0]) - f64::from(x).tanh()).abs());
        }
        assert!(worst[0] < 5e-7 && worst[1] < 5e-7 && worst[2] < 5e-7, "{worst:?}");
        let mut extreme = [-1e30f32, 1e30, -100.0, 100.0];
        tanh_in_place(&mut extreme);
        assert_eq!(extreme, [-1.0, 1.0, -1.0, 1.0]);
    }

    #[test]
    fn bad_snapshots_are_refused_with_the_tensor_named() {
        let mut snap = snapshot(arch(CoreKind::Gru));
        snap.tensors.retain(|t| t.name != "core.bias_hh_l0");
        assert_eq!(Policy::from_snapshot(&snap).unwrap_err(), PolicyError::Missing("core.bias_hh_l0".into()));
        let mut snap = snapshot(arch(CoreKind::Rnn));
        snap.tensors[0].shape = vec![1, 1];
        assert!(matches!(Policy::from_snapshot(&snap), Err(PolicyError::Shape { .. })));
        let mut snap = snapshot(arch(CoreKind::None));
        snap.tensors[1].data[0] = f32::NAN;
        assert!(matches!(Policy::from_snapshot(&snap), Err(PolicyError::NonFinite { .. })));
        let mut snap = snapshot(arch(CoreKind::None));
        snap.tensors.push(NamedTensor { name: "extra".into(), shape: vec![1], data: vec![0.0] });
        assert_eq!(Policy::from_snapshot(&snap).unwrap_err(), PolicyError::Unexpected("extra".into()));
        let mut p = Policy::from_snapshot(&snapshot(arch(CoreKind::Lstm))).unwrap();
        let mut st = p.initial_state();
        let err = p.step(&mut st, &[0.0; 2], &[0.0; 2], &mut [0.0; 2]).unwrap_err();
        assert_eq!(err.to_string(), "observation has 2 values, expected 3");
    }
}
