//! hippo's policy: a [`PolicySnapshot`] run in plain Rust, and the rollouts that drive tasks with it.
//!
//! - [`Policy`] (here): the forward pass of a snapshot, batched over episodes stepped together, with
//!   AVX2 + FMA kernels where the CPU has them and a scalar path elsewhere. Actors and the learner's
//!   evaluation run it, so neither needs libtorch to act (and neither pays its per-call overhead). The
//!   learner's tch network (`learner::nets::Actor`) computes exactly the same function; a parity test
//!   holds them to 1e-5.
//! - [`rollout`]: [`rollout::Runner`] steps whole episodes of a task with a policy and exploration
//!   noise, and records them as [`contract::Episode`]s; [`rollout::act`], the acting loop that the
//!   embedded actor threads and the actor process both run, wired by [`rollout::Wiring`]; the seeds of
//!   training, evaluation and test episodes.
//! - [`bench`]: random snapshots and the machine description the benchmarks print.
//!
//! The network, step by step, with `x` the observation and `p` the previous action:
//! 1. pixel tasks: the frame part of `x` goes through the conv layers (ReLU after each), is flattened
//!    (channel-major, as libtorch) and concatenated with the rest of `x`;
//! 2. `e = relu(obs_embed(x'))`;
//! 3. recurrent cores read `[e, relu(act_embed(p))]`; feed-forward (`core = none`) passes `e` on and
//!    ignores `p`;
//! 4. the head reads the core's hidden state `h` (feed-forward: `e`), or with `skip` the concatenation
//!    `[h, e]`, so the current observation reaches it without passing through the core; then
//!    `z = relu(head_i(...))` for each head layer, and `out(z)`;
//! 5. deterministic policies act `tanh(out)`; Gaussian ones output `[mean, log_std]` and act
//!    `tanh(mean + exp(clamp(log_std)) * nu)`, `nu ~ N(0, I)` (deterministically `tanh(mean)`).
//!
//! Tensor names follow the learner's variable store: `conv{i}.weight` `[out, in, k, k]`, `conv{i}.bias`,
//! `obs_embed.weight` `[out, in]`, `act_embed.*`, `core.weight_ih_l0` `[gates * hidden, in]`,
//! `core.weight_hh_l0`, `core.bias_ih_l0`, `core.bias_hh_l0` (PyTorch gate order: LSTM `i, f, g, o`,
//! GRU `r, z, n`), `head.{i}.*`, `out.*`.

use std::collections::HashMap;

use contract::{
    Architecture, ConvLayer, CoreKind, LOG_STD_MAX, LOG_STD_MIN, NamedTensor, OutputKind, PolicyError, PolicySnapshot,
};

pub mod bench;
pub mod rollout;

/// A dense layer `y = W x + b`: `w` row-major `[out, in]` as the snapshot holds it, and `wt`, the same
/// weights transposed to `[in, out]` with the outputs padded to a multiple of 16, for the kernel that
/// vectorises over outputs.
#[derive(Debug, Clone)]
struct Dense {
    w: Vec<f32>,
    b: Vec<f32>,
    wt: Vec<f32>,
    inputs: usize,
}

/// Outputs per vector group of the batched kernel (two AVX registers).
const LANES: usize = 16;

impl Dense {
    fn new(w: Vec<f32>, b: Vec<f32>, inputs: usize) -> Dense {
        let outputs = b.len();
        let padded = outputs.div_ceil(LANES) * LANES;
        let mut wt = vec![0.0; inputs * padded];
        for o in 0..outputs {
            for i in 0..inputs {
                wt[i * padded + o] = w[o * inputs + i];
            }
        }
        Dense { w, b, wt, inputs }
    }

    fn outputs(&self) -> usize {
        self.b.len()
    }

    /// `n` rows at once: row `r` reads `x[r * ldx..][..inputs]` and writes `y[r * ldy..][..outputs]`.
    /// Narrow layers take one dot product per output; wide ones the register-blocked kernel, which
    /// loads each weight once for up to 4 rows (or, for a single row, keeps 2 output groups in flight).
    #[inline(always)]
    fn forward<const F: bool>(&self, x: &[f32], ldx: usize, y: &mut [f32], ldy: usize, n: usize) {
        let (ni, no) = (self.inputs, self.outputs());
        assert!(n == 0 || (x.len() >= (n - 1) * ldx + ni && y.len() >= (n - 1) * ldy + no));
        if no < LANES {
            for r in 0..n {
                let xr = &x[r * ldx..][..ni];
                for ((yo, row), b) in y[r * ldy..][..no].iter_mut().zip(self.w.chunks_exact(ni)).zip(&self.b) {
                    *yo = b + dot::<F>(row, xr);
                }
            }
            return;
        }
        let groups = no.div_ceil(LANES);
        let mut r = 0;
        while r + 4 <= n {
            for g in 0..groups {
                self.block::<F, 4, 1>(x, ldx, y, ldy, r, g);
            }
            r += 4;
        }
        while r < n {
            let mut g = 0;
            while g + 2 <= groups {
                self.block::<F, 1, 2>(x, ldx, y, ldy, r, g);
                g += 2;
            }
            while g < groups {
                self.block::<F, 1, 1>(x, ldx, y, ldy, r, g);
                g += 1;
            }
            r += 1;
        }
    }

    /// Rows `r0..r0 + R` times output groups `g0..g0 + G`: `R * G * 2` vector accumulators.
    #[inline(always)]
    fn block<const F: bool, const R: usize, const G: usize>(
        &self,
        x: &[f32],
        ldx: usize,
        y: &mut [f32],
        ldy: usize,
        r0: usize,
        g0: usize,
    ) {
        let (ni, no) = (self.inputs, self.outputs());
        let padded = self.wt.len() / ni.max(1);
        let xs: [&[f32]; R] = std::array::from_fn(|k| &x[(r0 + k) * ldx..][..ni]);
        let mut acc = [[[0.0f32; LANES]; G]; R];
        assert!((g0 + G) * LANES <= padded && self.wt.len() >= ni * padded);
        #[cfg(target_arch = "x86_64")]
        if F {
            // SAFETY: `F` is only true on the path `Policy::step_batch` takes after detecting AVX2 and
            // FMA; the bounds the kernel relies on are asserted above.
            unsafe { block_fma::<R, G>(&self.wt, padded, g0, &xs, &mut acc) };
        }
        if !F || cfg!(not(target_arch = "x86_64")) {
            for i in 0..ni {
                let (wrow, _) = self.wt[i * padded + g0 * LANES..][..G * LANES].as_chunks::<LANES>();
                for r in 0..R {
                    let xv = xs[r][i];
                    for g in 0..G {
                        let (w, a) = (&wrow[g], &mut acc[r][g]);
                        for k in 0..LANES {
                            a[k] += xv * w[k];
                        }
                    }
                }
            }
        }
        for (k, acc_r) in acc.iter().enumerate() {
            let row = &mut y[(r0 + k) * ldy..][..no];
            for (g, a) in acc_r.iter().enumerate() {
                let o0 = (g0 + g) * LANES;
                for (j, v) in a.iter().enumerate().take(no.saturating_sub(o0)) {
                    row[o0 + j] = v + self.b[o0 + j];
                }
            }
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

/// One recurrent cell update of one row from its gate pre-activations (`gi` input part, `gh` hidden
/// part; PyTorch's layouts), in place on `h` (and `c` for the LSTM).
#[inline(always)]
fn cell(core: CoreKind, gi: &mut [f32], gh: &[f32], h: &mut [f32], c: &mut [f32], tmp: &mut [f32]) {
    let n = h.len();
    match core {
        CoreKind::Lstm => {
            for (x, y) in gi.iter_mut().zip(gh) {
                *x += y;
            }
            // Gate order i, f, g, o (PyTorch): squash each block in one vectorisable pass.
            sigmoid_in_place(&mut gi[..2 * n]);
            tanh_in_place(&mut gi[2 * n..3 * n]);
            sigmoid_in_place(&mut gi[3 * n..]);
            for j in 0..n {
                c[j] = gi[n + j] * c[j] + gi[j] * gi[2 * n + j];
            }
            tmp.copy_from_slice(c);
            tanh_in_place(tmp);
            for j in 0..n {
                h[j] = gi[3 * n + j] * tmp[j];
            }
        }
        CoreKind::Gru => {
            for j in 0..2 * n {
                gi[j] += gh[j];
            }
            sigmoid_in_place(&mut gi[..2 * n]);
            for j in 0..n {
                tmp[j] = gi[2 * n + j] + gi[j] * gh[2 * n + j];
            }
            tanh_in_place(tmp);
            for j in 0..n {
                let z = gi[n + j];
                h[j] = (1.0 - z) * tmp[j] + z * h[j];
            }
        }
        CoreKind::Rnn => {
            for j in 0..n {
                h[j] = gi[j] + gh[j];
            }
            tanh_in_place(h);
        }
        CoreKind::None => {}
    }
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

/// The AVX2 + FMA kernel of [`Dense::block`]: `acc[r][g]` (16 lanes) gets `sum_i xs[r][i] * wt[i][g0 + g]`
/// for `R` rows and `G` 16-output groups, every weight vector loaded once per input for all rows.
///
/// # Safety
/// The CPU must support AVX2 and FMA; `wt` holds `xs[r].len()` rows of `padded` floats and
/// `(g0 + G) * 16 <= padded`.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn block_fma<const R: usize, const G: usize>(
    wt: &[f32],
    padded: usize,
    g0: usize,
    xs: &[&[f32]; R],
    acc: &mut [[[f32; LANES]; G]; R],
) {
    use std::arch::x86_64::*;
    let ni = xs.first().map_or(0, |x| x.len());
    // SAFETY: every load reads inside `wt` (row `i < ni`, columns below `(g0 + G) * 16 <= padded`) or
    // inside `xs[r]` (index `i < ni`); the stores write the caller's array.
    unsafe {
        let mut v = [[[_mm256_setzero_ps(); 2]; G]; R];
        let wp = wt.as_ptr().add(g0 * LANES);
        for i in 0..ni {
            let row = wp.add(i * padded);
            let mut w = [[_mm256_setzero_ps(); 2]; G];
            for (g, wg) in w.iter_mut().enumerate() {
                wg[0] = _mm256_loadu_ps(row.add(g * LANES));
                wg[1] = _mm256_loadu_ps(row.add(g * LANES + 8));
            }
            for r in 0..R {
                let xv = _mm256_broadcast_ss(&*xs[r].as_ptr().add(i));
                for g in 0..G {
                    v[r][g][0] = _mm256_fmadd_ps(xv, w[g][0], v[r][g][0]);
                    v[r][g][1] = _mm256_fmadd_ps(xv, w[g][1], v[r][g][1]);
                }
            }
        }
        for r in 0..R {
            for g in 0..G {
                _mm256_storeu_ps(acc[r][g].as_mut_ptr(), v[r][g][0]);
                _mm256_storeu_ps(acc[r][g].as_mut_ptr().add(8), v[r][g][1]);
            }
        }
    }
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

/// The recurrent state carried between steps of one episode (zeros at its start), for `n` episodes
/// stepped together: row `r` of each is `[r * hidden..][..hidden]`.
#[derive(Debug, Clone, PartialEq)]
pub struct PolicyState {
    pub h: Vec<f32>,
    /// LSTM cell state (empty for the other cores).
    pub c: Vec<f32>,
    n: usize,
}

impl PolicyState {
    /// How many episodes this state steps together.
    pub fn batch(&self) -> usize {
        self.n
    }

    /// Zeros row `r` (an episode that starts again while the others go on).
    pub fn reset_row(&mut self, r: usize) {
        let h = self.h.len() / self.n.max(1);
        self.h[r * h..][..h].fill(0.0);
        let c = self.c.len() / self.n.max(1);
        self.c[r * c..][..c].fill(0.0);
    }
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
        Ok(Dense::new(self.take(&format!("{name}.weight"))?, self.take(&format!("{name}.bias"))?, inputs))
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
    /// Run the portable kernels even where the CPU has AVX2 and FMA ([`Policy::set_portable`]).
    portable: bool,
}

/// Per-row working buffers, grown to the largest batch seen (never shrunk, so a step allocates nothing
/// once warm). Row strides: the width of each buffer's layer.
#[derive(Debug, Clone, Default)]
struct Scratch {
    rows: usize,
    conv: Vec<Vec<f32>>,
    embed_in: Vec<f32>,
    core_in: Vec<f32>,
    gates_i: Vec<f32>,
    gates_h: Vec<f32>,
    /// One hidden-state-sized temporary per row (tanh of the LSTM cell, the GRU candidate).
    tmp: Vec<f32>,
    /// `[h, e]` per row, the head's input with `skip` (empty without).
    skip_in: Vec<f32>,
    layers: Vec<Vec<f32>>,
}

impl Policy {
    /// Runs the portable kernels (plain loops, no fused multiply-add), which a CPU without AVX2 and FMA
    /// runs, even on one that has them, so tests check both paths on any host. Off by default.
    pub fn set_portable(&mut self, portable: bool) {
        self.portable = portable;
    }

    /// Whether [`Policy::step_batch`] runs the AVX2 + FMA kernels on this CPU.
    pub fn uses_avx2(&self) -> bool {
        !self.portable && has_avx2_fma()
    }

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
            let w_ih = Dense::new(src.take("core.weight_ih_l0")?, src.take("core.bias_ih_l0")?, arch.core_input());
            let w_hh = Dense::new(src.take("core.weight_hh_l0")?, src.take("core.bias_hh_l0")?, arch.hidden);
            (Some(act), Some(w_ih), Some(w_hh))
        };
        let mut features = arch.features();
        let mut head = Vec::new();
        for (i, &width) in arch.head.iter().enumerate() {
            head.push(src.dense(&format!("head.{i}"), features)?);
            features = width;
        }
        let out = src.dense("out", features)?;
        let mut policy = Policy {
            arch,
            version: snapshot.version,
            conv,
            obs_embed,
            act_embed,
            w_ih,
            w_hh,
            head,
            out,
            scratch: Scratch::default(),
            portable: false,
        };
        policy.grow_scratch(1);
        Ok(policy)
    }

    pub fn arch(&self) -> &Architecture {
        &self.arch
    }

    pub fn version(&self) -> u64 {
        self.version
    }

    /// The state at the start of an episode.
    pub fn initial_state(&self) -> PolicyState {
        self.initial_states(1)
    }

    /// The start state of `n` episodes stepped together by [`Policy::step_batch`].
    pub fn initial_states(&self, n: usize) -> PolicyState {
        let h = if self.arch.core == CoreKind::None { 0 } else { self.arch.hidden };
        let c = if self.arch.core == CoreKind::Lstm { h } else { 0 };
        PolicyState { h: vec![0.0; n * h], c: vec![0.0; n * c], n }
    }

    fn grow_scratch(&mut self, rows: usize) {
        let s = &mut self.scratch;
        if s.rows >= rows {
            return;
        }
        let a = &self.arch;
        let g = a.core.gates() * a.hidden;
        s.conv = self.conv.iter().map(|c| vec![0.0; c.layer.channels * c.out_side.0 * c.out_side.1]).collect();
        s.embed_in = vec![0.0; rows * a.obs_embed_input()];
        s.core_in = vec![0.0; rows * a.core_input().max(a.obs_embed)];
        s.gates_i = vec![0.0; rows * g];
        s.gates_h = vec![0.0; rows * g];
        s.tmp = vec![0.0; rows * a.hidden];
        s.skip_in = if a.skip { vec![0.0; rows * a.features()] } else { Vec::new() };
        s.layers = self.head.iter().map(|d| vec![0.0; rows * d.outputs()]).collect();
        s.rows = rows;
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
        self.step_batch(state, obs, prev_action, out)
    }

    /// One step of `state.batch()` episodes at once, each layer as one matrix product over the rows:
    /// `obs` is `[n, obs_dim]`, `prev_action` `[n, act_dim]`, `out` `[n, out_dim]`, row-major. Row `r`
    /// gives what [`Policy::step`] gives for episode `r` alone (to float rounding).
    pub fn step_batch(
        &mut self,
        state: &mut PolicyState,
        obs: &[f32],
        prev_action: &[f32],
        out: &mut [f32],
    ) -> Result<(), PolicyError> {
        let a = &self.arch;
        let n = state.n;
        let check = |what, got: usize, expected| {
            if got == expected { Ok(()) } else { Err(PolicyError::Input { what, got, expected }) }
        };
        check("observation", obs.len(), n * a.obs_dim)?;
        check("previous action", prev_action.len(), n * a.act_dim)?;
        check("output", out.len(), n * a.out_dim())?;
        let (h, c) =
            (if a.core == CoreKind::None { 0 } else { a.hidden }, if a.core == CoreKind::Lstm { a.hidden } else { 0 });
        check("recurrent state", state.h.len() + state.c.len(), n * (h + c))?;
        self.grow_scratch(n);
        #[cfg(target_arch = "x86_64")]
        if !self.portable && has_avx2_fma() {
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

    /// The forward pass proper; sizes were checked by [`Policy::step_batch`]. `F`: fused multiply-add.
    #[inline(always)]
    fn step_impl<const F: bool>(&mut self, state: &mut PolicyState, obs: &[f32], prev_action: &[f32], out: &mut [f32]) {
        let a = &self.arch;
        let s = &mut self.scratch;
        let n = state.n;
        let (od, ad, ei) = (a.obs_dim, a.act_dim, a.obs_embed_input());
        // 1. Encoder (per row: a convolution reads one frame).
        match a.frame {
            None => s.embed_in[..n * od].copy_from_slice(obs),
            Some(f) => {
                let pixels = f.height * f.width;
                for r in 0..n {
                    let o = &obs[r * od..][..od];
                    let mut input: &[f32] = &o[..pixels];
                    for (conv, buf) in self.conv.iter().zip(s.conv.iter_mut()) {
                        conv.forward::<F>(input, buf);
                        input = buf;
                    }
                    let k = input.len();
                    let row = &mut s.embed_in[r * ei..][..ei];
                    row[..k].copy_from_slice(input);
                    row[k..].copy_from_slice(&o[pixels..]);
                }
            }
        }
        // 2. Observation embedding, into the first `e` columns of the core input.
        let (e, ci) = (a.obs_embed, a.core_input().max(a.obs_embed));
        self.obs_embed.forward::<F>(&s.embed_in, ei, &mut s.core_in, ci, n);
        // 3. Core.
        let (features, ld): (&[f32], usize) = match (&self.act_embed, &self.w_ih, &self.w_hh) {
            (Some(act), Some(w_ih), Some(w_hh)) => {
                act.forward::<F>(prev_action, ad, &mut s.core_in[e..], ci, n);
                relu(&mut s.core_in[..n * ci]);
                let (h, g) = (a.hidden, a.core.gates() * a.hidden);
                w_ih.forward::<F>(&s.core_in, ci, &mut s.gates_i, g, n);
                w_hh.forward::<F>(&state.h, h, &mut s.gates_h, g, n);
                for r in 0..n {
                    let c = if a.core == CoreKind::Lstm { &mut state.c[r * h..][..h] } else { &mut [][..] };
                    cell(
                        a.core,
                        &mut s.gates_i[r * g..][..g],
                        &s.gates_h[r * g..][..g],
                        &mut state.h[r * h..][..h],
                        c,
                        &mut s.tmp[r * h..][..h],
                    );
                }
                if a.skip {
                    let f = a.features();
                    for r in 0..n {
                        let row = &mut s.skip_in[r * f..][..f];
                        row[..h].copy_from_slice(&state.h[r * h..][..h]);
                        row[h..].copy_from_slice(&s.core_in[r * ci..][..e]);
                    }
                    (&s.skip_in, f)
                } else {
                    (&state.h, h)
                }
            }
            _ => {
                relu(&mut s.core_in[..n * ci]);
                (&s.core_in, ci)
            }
        };
        // 4. Head.
        let (mut input, mut ldx) = (features, ld);
        for (layer, buf) in self.head.iter().zip(s.layers.iter_mut()) {
            let w = layer.outputs();
            layer.forward::<F>(input, ldx, buf, w, n);
            relu(&mut buf[..n * w]);
            (input, ldx) = (buf, w);
        }
        let o = a.out_dim();
        self.out.forward::<F>(input, ldx, out, o, n);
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
            skip: false,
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
    fn a_batch_step_matches_single_steps_row_by_row() {
        let cases = [(CoreKind::Lstm, false), (CoreKind::Lstm, true), (CoreKind::Gru, true), (CoreKind::Gru, false)];
        for (core, skip) in cases.into_iter().chain([(CoreKind::Rnn, false), (CoreKind::None, false)]) {
            // Wide enough for the blocked kernel (gates 4 x 20 = 80: five 16-lane groups; head 40: a
            // partial group) and 6 rows: one block of 4 and two single rows.
            let arch = Architecture {
                obs_embed: 32,
                act_embed: if core == CoreKind::None { 0 } else { 8 },
                hidden: 20,
                head: vec![40],
                skip,
                ..arch(core)
            };
            let snap = snapshot(arch);
            let (mut single, mut batch) =
                (Policy::from_snapshot(&snap).unwrap(), Policy::from_snapshot(&snap).unwrap());
            let n = 6;
            let mut states: Vec<PolicyState> = (0..n).map(|_| single.initial_state()).collect();
            let mut bstate = batch.initial_states(n);
            for t in 0..5 {
                let obs: Vec<f32> = (0..n * 3).map(|i| ((i * 13 + t * 7) % 17) as f32 / 8.0 - 1.0).collect();
                let prev: Vec<f32> = (0..n * 2).map(|i| ((i * 5 + t) % 9) as f32 / 4.5 - 1.0).collect();
                let mut bout = vec![0.0; n * 2];
                batch.step_batch(&mut bstate, &obs, &prev, &mut bout).unwrap();
                for r in 0..n {
                    let mut out = [0.0; 2];
                    single.step(&mut states[r], &obs[r * 3..][..3], &prev[r * 2..][..2], &mut out).unwrap();
                    for j in 0..2 {
                        assert!((out[j] - bout[r * 2 + j]).abs() < 1e-5, "{core:?} t {t} row {r}: {out:?} vs batch");
                    }
                    let hs = states[r].h.len();
                    for (x, y) in states[r].h.iter().zip(&bstate.h[r * hs..][..hs]) {
                        assert!((x - y).abs() < 1e-5, "{core:?} hidden state of row {r}");
                    }
                }
            }
            bstate.reset_row(2);
            assert!(
                core == CoreKind::None
                    || bstate.h[40..60].iter().all(|&v| v == 0.0) && bstate.h[60..80].iter().any(|&v| v != 0.0)
            );
        }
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
