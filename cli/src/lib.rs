//! hippo's front door: what the `hippo` command runs on top of the roles.
//!
//! - [`train`]: the embedded mode: actor threads (`policy::rollout::Runner`), the in-memory replay
//!   (`contract::EpisodeBuffer`) and the learner (`learner::agent::Agent`) in one process, wired with
//!   channels instead of sockets; the same components the distributed service wires over gRPC and
//!   iceoryx2.
//! - [`bench`]: learner updates per second on synthetic episodes (`hippo bench-learner`).
//! - [`timing`]: a run's evaluations joined with its time records, and when it first met a bar
//!   (`hippo time`).
//!
//! The binary (`src/main.rs`) holds the subcommands: train, eval, time, plot, status, bench-learner.

pub mod bench;
pub mod timing;
pub mod train;
