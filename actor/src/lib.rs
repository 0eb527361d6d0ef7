//! hippo's actor crate.
//!
//! Today it holds the task suite that actors step ([`tasks`]): seven partially observed control tasks of the
//! paper, each with a `full` oracle variant, behind one Gymnasium-shaped [`tasks::Task`] trait, plus scripted
//! controllers that show each task is solvable ([`tasks::scripted`]) and the throughput benchmark
//! ([`bench`]). The actor process (policy snapshots, noise, episode streaming) builds on these.

pub mod bench;
pub mod policy;
pub mod process;
pub mod rollout;
pub mod tasks;
pub mod wire;
