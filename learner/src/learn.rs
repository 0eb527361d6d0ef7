//! The learner's loop, the one both modes run: take a batch from a [`BatchSource`], run the update on it,
//! let the source record what the update measured, and publish a snapshot to a [`SnapshotSink`] every
//! `publish_every` updates. The embedded mode's source is the in-process `EpisodeBuffer`, which takes in
//! the actor threads' episodes (and evaluates and checkpoints) while the learner waits for its next
//! batch; the learner service's source is replay's gRPC `Sample`, prefetched. Its sinks are a shared slot
//! and the `WatchPolicy` stream.

use std::sync::Arc;
use std::time::Instant;

use anyhow::Result;
use contract::{Episode, PolicySnapshot};

use crate::agent::{Agent, UpdateStats};
use crate::batch::Batch;
use crate::checkpoint::RunState;

/// The agent and the run's state, as the loop and its source share them.
#[derive(Debug)]
pub struct Learner {
    pub agent: Agent,
    /// What the checkpoints save beside the agent (environment steps, snapshot version, ...).
    pub state: RunState,
    /// Updates between published snapshots.
    pub publish_every: u64,
}

impl Learner {
    /// The current policy, versioned as the newest published snapshot.
    pub fn snapshot(&self) -> PolicySnapshot {
        self.agent.snapshot(self.state.snapshot_version)
    }
}

/// Where the learner's batches come from.
pub trait BatchSource {
    /// The next batch to learn from, or `None` to end the loop. The source may do its other work here
    /// while the learner waits (the embedded one takes in episodes, evaluates and checkpoints; the
    /// service's answers checkpoint requests and checkpoints on schedule).
    fn next_batch(&mut self, learner: &mut Learner) -> Result<Option<Vec<Arc<Episode>>>>;
    /// What the update on the batch just taken measured; `sample_s`: seconds to make its tensors.
    fn updated(&mut self, learner: &Learner, stats: &UpdateStats, sample_s: f64) -> Result<()>;
}

/// Where the learner's snapshots go.
pub trait SnapshotSink {
    fn publish(&mut self, snapshot: PolicySnapshot);
}

/// Runs the learner until `source` has no more batches.
pub fn learn(learner: &mut Learner, source: &mut impl BatchSource, sink: &mut impl SnapshotSink) -> Result<()> {
    while let Some(episodes) = source.next_batch(learner)? {
        let t = Instant::now();
        let batch = Batch::new(&episodes, learner.agent.device);
        let sample_s = t.elapsed().as_secs_f64();
        let stats = learner.agent.update(&batch);
        learner.state.sampled_steps += batch.steps as u64;
        source.updated(learner, &stats, sample_s)?;
        if learner.agent.updates.is_multiple_of(learner.publish_every) {
            learner.state.snapshot_version += 1;
            sink.publish(learner.snapshot());
        }
    }
    Ok(())
}
