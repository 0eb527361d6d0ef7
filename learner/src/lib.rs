//! hippo's learner: RDPG, RSVG(0) and DDPG in libtorch, and the embedded `train` loop.
//!
//! - [`nets`]: actor and critic networks (LSTM / GRU / tanh RNN / feed-forward, conv encoder for pixels);
//! - [`agent`]: the update of the paper's Algorithms 1 and 2, readable top to bottom;
//! - [`adam`]: Adam with state we own (for checkpoints), clipping, soft target updates;
//! - [`batch`]: whole episodes to padded, masked tensors;
//! - [`checkpoint`]: atomic safetensors + JSON checkpoints;
//! - [`eval`]: the evaluation protocol (deterministic policy, disjoint seeds, attempt statistics);
//! - [`probe`]: the water maze's memory probe (how precisely each network's state holds the platform);
//! - [`train`]: the embedded mode, actors and replay in one process;
//! - [`config`], [`device`], [`plot`], [`tensorboard`]: the run's config, device, PNG curves and event files.

pub mod adam;
pub mod agent;
pub mod batch;
pub mod bench;
pub mod checkpoint;
pub mod config;
pub mod device;
pub mod eval;
pub mod nets;
pub mod plot;
pub mod probe;
pub mod service;
pub mod tensorboard;
pub mod train;
