//! hippo's contract: the types every role agrees on, written once with their validation.
//!
//! - [`Episode`] ([`episode`]): one whole episode as an actor recorded it, keyed `(actor_id, seq)`, its
//!   checks ([`Episode::validate`]) and its binary encoding ([`Episode::encode`], [`Episode::decode`]),
//!   which the replay log, checkpoints and the iceoryx2 request carry.
//! - [`PolicySnapshot`] ([`snapshot`]): what the learner publishes and actors run: a version, an
//!   [`Architecture`] and named `f32` tensors, checked against each other by [`Architecture::tensor_shapes`].
//! - [`Sampling`]: how replay draws episodes; [`FrameShape`]: the frame at the front of a pixel
//!   observation.
//! - [`EpisodeBuffer`] ([`buffer`]): whole episodes in memory, capacity in steps, FIFO eviction, resends
//!   stored once, sampling: the replay server's store and the embedded trainer's.
//!
//! Nothing here knows a wire format (that is `proto`), a task's physics (`tasks`) or a network library.

pub mod buffer;
pub mod episode;
pub mod snapshot;

pub use buffer::{EpisodeBuffer, Inserted};
pub use episode::{DecodeError, Episode, EpisodeError, MAX_ACT_DIM, MAX_OBS_DIM, MAX_STEPS, Sampling};
pub use snapshot::{
    Architecture, ConvLayer, CoreKind, LOG_STD_MAX, LOG_STD_MIN, NamedTensor, OutputKind, PolicyError, PolicySnapshot,
};

use serde::{Deserialize, Serialize};

/// Shape of the frame at the front of a pixel task's observation: its first `height * width` entries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct FrameShape {
    pub height: usize,
    pub width: usize,
}
