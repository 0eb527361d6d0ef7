//! Policy snapshots: the contract between the learner and the actors. A [`PolicySnapshot`] is a version,
//! an [`Architecture`] and named `f32` tensors; [`Architecture::tensor_shapes`] says which tensors an
//! architecture needs, so a snapshot is checked before anything runs it. The `policy` crate runs one in
//! plain Rust; the learner's tch network (`learner::nets::Actor`) computes the same function.
//!
//! Tensor names follow the learner's variable store: `conv{i}.weight` `[out, in, k, k]`, `conv{i}.bias`,
//! `obs_embed.weight` `[out, in]`, `act_embed.*`, `core.weight_ih_l0` `[gates * hidden, in]`,
//! `core.weight_hh_l0`, `core.bias_ih_l0`, `core.bias_hh_l0` (PyTorch gate order: LSTM `i, f, g, o`,
//! GRU `r, z, n`), `head.{i}.*`, `out.*`.

use serde::{Deserialize, Serialize};

use crate::FrameShape;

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
    /// Recurrent cores only: the head also reads the observation embedding `e` beside the hidden state,
    /// `[h, e]`. The core then need not carry the current observation through its state and can spend it
    /// on what must be remembered. Absent in snapshots from before it: `false`.
    #[serde(default)]
    pub skip: bool,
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

    /// Width of what the head reads: the hidden state (with `skip` and the embedding beside it), or the
    /// embedding of a feed-forward net.
    pub fn features(&self) -> usize {
        match (self.core, self.skip) {
            (CoreKind::None, _) => self.obs_embed,
            (_, false) => self.hidden,
            (_, true) => self.hidden + self.obs_embed,
        }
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
        let mut features = self.features();
        if self.core != CoreKind::None {
            v.push(("act_embed.weight".into(), vec![self.act_embed, self.act_dim]));
            v.push(("act_embed.bias".into(), vec![self.act_embed]));
            let g = self.core.gates() * self.hidden;
            v.push(("core.weight_ih_l0".into(), vec![g, self.core_input()]));
            v.push(("core.weight_hh_l0".into(), vec![g, self.hidden]));
            v.push(("core.bias_ih_l0".into(), vec![g]));
            v.push(("core.bias_hh_l0".into(), vec![g]));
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

    /// Checks the sizes are positive and consistent (conv layers fit the frame, recurrent cores have a
    /// width, skip only with a recurrent core).
    pub fn validate(&self) -> Result<(), PolicyError> {
        let bad = |m: String| Err(PolicyError::Architecture(m));
        if self.obs_dim == 0 || self.act_dim == 0 || self.obs_embed == 0 {
            return bad("obs_dim, act_dim and obs_embed must be positive".into());
        }
        if self.core != CoreKind::None && (self.hidden == 0 || self.act_embed == 0) {
            return bad("a recurrent core needs hidden > 0 and act_embed > 0".into());
        }
        if self.skip && self.core == CoreKind::None {
            return bad("skip needs a recurrent core (a feed-forward head reads the embedding anyway)".into());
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
