//! hippo's learner: RDPG, RSVG(0) and DDPG in libtorch.
//!
//! - [`nets`]: actor and critic networks (LSTM / GRU / tanh RNN / feed-forward, conv encoder for pixels);
//! - [`agent`]: the update of the paper's Algorithms 1 and 2, readable top to bottom;
//! - [`adam`]: Adam with state we own (for checkpoints), clipping, soft target updates;
//! - [`batch`]: whole episodes to padded, masked tensors.

pub mod adam;
pub mod agent;
pub mod batch;
pub mod nets;
