//! hippo's learner: RDPG, RSVG(0) and DDPG in libtorch, its checkpoints and evaluation, and the learner
//! service (`hippo-learner`).
//!
//! - [`nets`]: actor and critic networks (LSTM / GRU / tanh RNN / feed-forward, conv encoder for pixels);
//! - [`agent`]: the update of the paper's Algorithms 1 and 2, readable top to bottom;
//! - [`agent_config`]: the agent's config (`[agent]`) with its defaults and validation;
//! - [`adam`]: Adam with state we own (for checkpoints), clipping, soft target updates;
//! - [`batch`]: whole episodes to padded, masked tensors;
//! - [`checkpoint`]: atomic safetensors + JSON checkpoints;
//! - [`eval`]: the evaluation protocol (deterministic policy, disjoint seeds, attempt statistics);
//! - [`actor_eval`]: the evaluations the actors run for a learner that cannot step its environment;
//! - [`learn`]: the learner's step, the same in both modes: a batch, an update, a snapshot when due;
//! - [`run`]: a run's lifecycle, the same in both modes: open or resume a run folder, evaluate,
//!   checkpoint and prune when due;
//! - [`probe`]: the memory probes (how precisely each network's state holds the water maze's platform, the
//!   reacher's target or the gripper's home);
//! - [`metrics`]: a run folder's metric files (metrics.jsonl, eval.csv, TensorBoard, the learning curve);
//! - [`service`]: the learner process: samples from the replay server, updates, publishes snapshots,
//!   answers gRPC queries, serves Prometheus metrics;
//! - [`config`], [`device`], [`plot`], [`tensorboard`]: the run's config, device, PNG curves and event files;
//! - [`alloc`]: the C allocator's settings that keep libtorch's freed CPU memory for the next update.

pub mod actor_eval;
pub mod adam;
pub mod agent;
pub mod agent_config;
pub mod alloc;
pub mod batch;
pub mod checkpoint;
pub mod config;
pub mod device;
pub mod eval;
pub mod learn;
pub mod metrics;
pub mod nets;
pub mod plot;
pub mod probe;
pub mod reports;
pub mod run;
pub mod service;
pub mod tensorboard;
mod trained;
