//! hippo's episode replay: where episodes are kept and drawn from.
//!
//! - [`EpisodeBuffer`] (from `contract`, where the embedded trainer reaches it without linking the
//!   server): the in-memory store of whole [`Episode`]s that the server keeps behind its log.
//! - [`log`]: the durable episode log (append, group commit with fsync, CRC-checked recovery,
//!   compaction) that makes an acknowledgement mean "stored".
//! - [`server`]: the replay server: gRPC ingest and sampling, the iceoryx2 ingest loop, rate limiting
//!   (minimum size, samples per insert), the admin RPCs, Prometheus metrics.
//! - [`turns`]: which actor's insert the samples-per-insert limiter lets through next (first come, first
//!   served), so that no actor starves.
//!
//! Replay knows episodes only as [`contract::Episode`]: it links neither MuJoCo nor libtorch.

pub mod audit;
pub mod log;
pub mod server;
pub mod turns;

pub use contract::buffer::{EpisodeBuffer, Inserted};
pub use contract::{DecodeError, Episode, EpisodeError, MAX_ACT_DIM, MAX_OBS_DIM, MAX_STEPS, Sampling};

#[cfg(test)]
pub(crate) mod tests {
    use super::Episode;

    /// An episode of `steps` steps, observations 2-wide and actions 1-wide, for the log's and the
    /// server's tests.
    pub(crate) fn episode(actor_id: u64, seq: u64, steps: usize) -> Episode {
        Episode {
            actor_id,
            seq,
            policy_version: 0,
            obs_dim: 2,
            act_dim: 1,
            observations: (0..(steps + 1) * 2).map(|i| i as f32).collect(),
            actions: vec![0.5; steps],
            rewards: vec![-1.0; steps],
            terminated: false,
            truncated: true,
        }
    }
}
