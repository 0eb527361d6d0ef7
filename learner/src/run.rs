//! A run's lifecycle, the one both modes follow: open a run folder (or resume it from its newest sound
//! checkpoint) with the agent built and its threads set, then, as environment steps come in, evaluate and
//! record when an evaluation is due, and checkpoint and prune when a checkpoint is due. Both cadences are
//! `[run]`'s, in environment steps: what the embedded actor threads collected, or what replay had taken in
//! when the learner service drew its newest batch.
//!
//! The embedded trainer (`cli::train`) and the learner service ([`crate::service`]) each hold a [`Run`]
//! and drive it from their own loop: take in episodes or batches, [`Learner::step`], then ask the run
//! what is due.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context, Result, bail};
use contract::PolicySnapshot;
use tasks::TaskSpec;
use tch::Device;

use crate::agent::Agent;
use crate::checkpoint::{self, RunState};
use crate::config::TrainConfig;
use crate::eval::{self, EvalResult};
use crate::learn::Learner;
use crate::metrics::{Metrics, record_eval};

/// How a run folder is opened.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Start {
    /// A new run: a folder that already holds checkpoints is refused.
    Fresh,
    /// Continue from the newest sound checkpoint; a folder with none starts fresh, with a warning.
    Resume,
}

/// An open run folder and the learner it trains.
#[derive(Debug)]
pub struct Run {
    /// The run folder: `config.toml`, the metric files, `checkpoints/`.
    pub dir: PathBuf,
    /// The agent and the counters that checkpoints save.
    pub learner: Learner,
    /// The checkpoint this process resumed from.
    pub resumed_from: Option<PathBuf>,
    config: TrainConfig,
    start: Start,
}

impl Run {
    /// Opens `dir` (created if needed): writes the resolved `config.toml`, sets libtorch's threads, builds
    /// the agent for `spec` and, with [`Start::Resume`], restores the newest sound checkpoint (damaged
    /// ones are set aside by [`checkpoint::newest_sound`]).
    pub fn open(config: &TrainConfig, spec: &TaskSpec, dir: &Path, start: Start, device: Device) -> Result<Run> {
        let ckpt_dir = dir.join("checkpoints");
        std::fs::create_dir_all(&ckpt_dir).with_context(|| format!("creating {}", ckpt_dir.display()))?;
        if start == Start::Fresh && checkpoint::latest(&ckpt_dir).is_some() {
            bail!(
                "{} already holds checkpoints; pass --resume to continue it or choose another --run-dir",
                dir.display()
            );
        }
        std::fs::write(dir.join("config.toml"), config.to_toml()).context("writing config.toml")?;
        let run = &config.run;
        if run.torch_threads > 0 {
            tch::set_num_threads(run.torch_threads as i32);
        }
        let mut agent = Agent::new(config.agent.clone(), spec, run.seed, device).map_err(anyhow::Error::msg)?;
        agent.set_threads(tch::get_num_threads().max(1) as usize).map_err(anyhow::Error::msg)?;
        let mut state = RunState {
            sampler_rng: run.seed ^ 0x5a3e_11e5,
            next_eval: run.eval_every_env_steps,
            next_checkpoint: run.checkpoint_every_env_steps,
            ..RunState::default()
        };
        let mut resumed_from = None;
        if start == Start::Resume {
            match checkpoint::newest_sound(&ckpt_dir) {
                Some(latest) => {
                    state = agent.load_checkpoint(&latest)?.run;
                    tracing::info!(
                        checkpoint = %latest.display(),
                        updates = agent.updates,
                        env_steps = state.env_steps,
                        version = state.snapshot_version,
                        "resumed"
                    );
                    resumed_from = Some(latest);
                }
                None => tracing::warn!(dir = %ckpt_dir.display(), "no checkpoint to resume from; starting fresh"),
            }
        }
        let learner = Learner { agent, state, publish_every: run.publish_every_updates };
        Ok(Run { dir: dir.to_owned(), learner, resumed_from, config: config.clone(), start })
    }

    /// The run folder's metric files, appended to when the run was opened to resume.
    pub fn metrics(&self) -> Result<Metrics> {
        Metrics::open(&self.dir, self.start == Start::Resume)
    }

    /// The config the run was opened with.
    pub fn config(&self) -> &TrainConfig {
        &self.config
    }

    /// Whether an evaluation is due: the run's environment steps reached the next one (never with
    /// `eval_every_env_steps = 0`).
    pub fn eval_due(&self) -> bool {
        let s = &self.learner.state;
        self.config.run.eval_every_env_steps > 0 && s.env_steps >= s.next_eval
    }

    /// Whether a checkpoint is due.
    pub fn checkpoint_due(&self) -> bool {
        let s = &self.learner.state;
        s.env_steps >= s.next_checkpoint
    }

    /// Evaluates the current policy on the task's evaluation seeds, keeps the result in the run's state
    /// (which checkpoints save), records it, and sets the next evaluation after the current steps.
    pub fn evaluate(&mut self, metrics: &mut Metrics) -> Result<&EvalResult> {
        let snapshot = Arc::new(self.learner.snapshot());
        let env_steps = self.learner.state.env_steps;
        let mut history = std::mem::take(&mut self.learner.state.evals);
        let recorded = evaluate_and_record(&self.config, &self.dir, metrics, &mut history, &snapshot, env_steps);
        self.learner.state.evals = history;
        recorded?;
        let (state, every) = (&mut self.learner.state, self.config.run.eval_every_env_steps.max(1));
        while state.next_eval <= state.env_steps {
            state.next_eval += every;
        }
        state.evals.last().context("an evaluation was just recorded")
    }

    /// Writes a checkpoint of the agent and the run's state (with `write_more` adding files to it before it
    /// is renamed into place), keeps the newest `keep_checkpoints`, and sets the next checkpoint after the
    /// current steps.
    pub fn checkpoint_with(&mut self, write_more: impl FnOnce(&Path) -> std::io::Result<()>) -> Result<PathBuf> {
        let ckpt_dir = self.dir.join("checkpoints");
        let path = self.learner.agent.save_checkpoint_with(&ckpt_dir, &self.learner.state, write_more)?;
        checkpoint::prune(&ckpt_dir, self.config.run.keep_checkpoints)?;
        tracing::info!(path = %path.display(), "checkpoint");
        let (state, every) = (&mut self.learner.state, self.config.run.checkpoint_every_env_steps.max(1));
        while state.next_checkpoint <= state.env_steps {
            state.next_checkpoint += every;
        }
        Ok(path)
    }

    /// [`Run::checkpoint_with`] the checkpoint's own files only.
    pub fn checkpoint(&mut self) -> Result<PathBuf> {
        self.checkpoint_with(|_| Ok(()))
    }
}

/// The evaluation of both modes: `run.eval_episodes` greedy episodes of `snapshot` on the evaluation seeds
/// ([`eval::evaluate`]), appended to `history` and recorded in the run folder (eval.csv, TensorBoard,
/// learning_curve.png), then logged. The learner service runs it off its update thread.
pub fn evaluate_and_record(
    config: &TrainConfig,
    dir: &Path,
    metrics: &mut Metrics,
    history: &mut Vec<EvalResult>,
    snapshot: &Arc<PolicySnapshot>,
    env_steps: u64,
) -> Result<EvalResult> {
    let result =
        eval::evaluate(config.task("the learner's own evaluation")?, snapshot, config.run.eval_episodes, env_steps)?;
    record(config, dir, metrics, history, result)
}

/// Appends an evaluation (the learner's own, or one the actors ran: [`crate::actor_eval`]) to `history`,
/// records it in the run folder (eval.csv, TensorBoard, learning_curve.png) and logs it.
pub fn record(
    config: &TrainConfig,
    dir: &Path,
    metrics: &mut Metrics,
    history: &mut Vec<EvalResult>,
    result: EvalResult,
) -> Result<EvalResult> {
    let env_steps = result.env_steps;
    tracing::info!(
        env_steps,
        updates = result.updates,
        return_mean = format!("{:.1}", result.return_mean),
        return_std = format!("{:.1}", result.return_std),
        success_rate = result.success_rate.map(|s| format!("{s:.2}")).unwrap_or_default(),
        "evaluation"
    );
    history.push(result.clone());
    record_eval(dir, config, metrics, history)?;
    Ok(result)
}
