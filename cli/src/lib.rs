//! hippo's front door: what the `hippo` command runs on top of the roles.
//!
//! - [`train`]: the embedded mode: actor threads (`policy::rollout::Runner`), the in-memory replay
//!   (`contract::EpisodeBuffer`) and the learner (`learner::agent::Agent`) in one process, wired with
//!   channels instead of sockets; the same components the distributed service wires over gRPC and
//!   iceoryx2.
//! - [`bench`]: learner updates per second on synthetic episodes (`hippo bench-learner`).
//! - [`timing`]: a run's evaluations joined with its time records, and when it first met a bar
//!   (`hippo time`).
//! - [`commands`]: the `hippo` subcommands, one module each with its arguments and what it runs: train,
//!   eval, bench-learner, status, plot, time, plot-attempts, plot-trajectories. The binary
//!   (`src/main.rs`) parses the command line and dispatches to them.

pub mod bench;
pub mod commands;
pub mod timing;
pub mod train;
