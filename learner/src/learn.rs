//! The learner's step, the one both modes take: make a batch's tensors, run the update on them, and every
//! `publish_every` updates, version a new snapshot for the actors. The embedded trainer feeds it from its
//! in-process `EpisodeBuffer` and hands the snapshot to its actor threads; the learner service feeds it
//! replay's prefetched batches and publishes on the `WatchPolicy` stream.

use std::sync::Arc;
use std::time::Instant;

use contract::{Episode, PolicySnapshot};

use crate::agent::{Agent, UpdateStats};
use crate::batch::Batch;
use crate::checkpoint::RunState;

/// The agent and the run's state.
#[derive(Debug)]
pub struct Learner {
    pub agent: Agent,
    /// What the checkpoints save beside the agent (environment steps, snapshot version, ...).
    pub state: RunState,
    /// Updates between published snapshots.
    pub publish_every: u64,
}

/// What one [`Learner::step`] did.
#[derive(Debug)]
pub struct Step {
    /// What the update measured.
    pub stats: UpdateStats,
    /// Seconds to make the batch's tensors.
    pub sample_s: f64,
    /// The snapshot to publish, when this update made one due.
    pub published: Option<PolicySnapshot>,
}

impl Learner {
    /// The current policy, versioned as the newest published snapshot.
    pub fn snapshot(&self) -> PolicySnapshot {
        self.agent.snapshot(self.state.snapshot_version)
    }

    /// One update on `episodes`; every `publish_every` updates, a new snapshot version.
    pub fn step(&mut self, episodes: &[Arc<Episode>]) -> Step {
        let t = Instant::now();
        let batch = Batch::new(episodes, self.agent.device);
        let sample_s = t.elapsed().as_secs_f64();
        let stats = self.agent.update(&batch);
        self.state.sampled_steps += batch.steps as u64;
        let published = self.agent.updates.is_multiple_of(self.publish_every).then(|| {
            self.state.snapshot_version += 1;
            self.snapshot()
        });
        Step { stats, sample_s, published }
    }
}
