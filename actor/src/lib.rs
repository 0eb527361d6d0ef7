//! hippo's actor: the process that steps tasks with frozen policy snapshots and streams whole episodes to
//! replay.
//!
//! - [`process`]: the actor process: `envs` task instances stepped together by one
//!   `policy::rollout::Runner`, the snapshot watched from the learner and swapped only between
//!   episodes, each finished episode sent to replay over gRPC (any host) or iceoryx2 (same host) and
//!   resent until it is acknowledged.
//! - [`evaluate`]: the actor's share of the evaluations of a learner that cannot step its environment
//!   (`hippo.Actor`'s evaluation instance).
//! - [`bench`]: task steps per second beside the bare MuJoCo step, policy step time, actor steps per second.
//!
//! The actor links no libtorch and no replay server: it knows episodes and snapshots through `contract`,
//! the wire through `proto` and `net`.

pub mod bench;
pub mod evaluate;
pub mod process;
