//! The embedded mode: actors (threads), an in-memory episode replay and the learner in one process, wired
//! with channels instead of sockets. The parts are the ones the distributed service runs: each actor
//! thread runs `policy::rollout::act` with a [`ThreadWiring`], replay is `contract::EpisodeBuffer`, the
//! learner takes `learner::learn::Learner::step`, and the run folder is a `learner::run::Run`.
//!
//! The loop ([`Trainer::train`]): update while the learner is behind `embedded.updates_per_env_step`
//! (batches sampled from the buffer), take in the actor threads' next episode, evaluate when due,
//! checkpoint when due; after the episode that reaches `embedded.env_steps` (or the next one once
//! interrupted) it evaluates and checkpoints a last time. Actor threads send finished episodes over a
//! rendezvous channel, which holds them back while the learner is behind, so the ratio holds.
//!
//! A run folder holds `config.toml` (resolved), `metrics.jsonl`, `eval.csv`, TensorBoard event files,
//! `learning_curve.png` and `checkpoints/`. With `resume`, the newest checkpoint restores the agent (its
//! optimiser state included), the counters, the RNG states and (with `embedded.checkpoint_replay`, the
//! default) the replay buffer's contents.

use std::fs;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, sync_channel};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use contract::EpisodeBuffer;
use contract::{Episode, PolicyError, PolicySnapshot};
use net::CancellationToken;
use policy::rollout::{EpisodeInfo, Runner, Wiring, act};
use tasks::rng::SplitMix64;
use tch::Device;

use learner::config::TrainConfig;
use learner::eval::EvalResult;
use learner::metrics::{Metrics, TimeSplit};
use learner::run::{Run, Start};

/// The replay buffer's contents inside a checkpoint (when `embedded.checkpoint_replay`).
const REPLAY_FILE: &str = "replay.bin";

/// What a finished run reports.
#[derive(Debug, Clone)]
pub struct Summary {
    pub run_dir: PathBuf,
    pub env_steps: u64,
    pub updates: u64,
    pub episodes: u64,
    pub final_eval: Option<EvalResult>,
    pub seconds: f64,
    /// Where the learner's thread spent those seconds.
    pub time: TimeSplit,
}

/// The newest published snapshot, shared by the actor threads.
type Board = Arc<Mutex<Arc<PolicySnapshot>>>;

/// What an actor thread hands the learner's thread: a finished episode, or why it stopped.
type Delivery = Result<(Episode, EpisodeInfo)>;

/// Runs one training run in `run_dir` (created if needed). See the module docs.
pub fn train(config: &TrainConfig, run_dir: &Path, resume: bool, device: Device) -> Result<Summary> {
    train_until(config, run_dir, resume, device, &CancellationToken::new())
}

/// [`train`], which also stops early once `interrupt` is cancelled (by `hippo train` on Ctrl-C or SIGTERM):
/// after the next episode it evaluates, writes a checkpoint and returns, so `--resume` continues from
/// there and nothing collected is lost.
pub fn train_until(
    config: &TrainConfig,
    run_dir: &Path,
    resume: bool,
    device: Device,
    interrupt: &CancellationToken,
) -> Result<Summary> {
    let start = Instant::now();
    let task_config = config.task("hippo train")?;
    let spec = tasks::make(task_config)?.spec().clone();
    let mut run = Run::open(config, &spec, run_dir, if resume { Start::Resume } else { Start::Fresh }, device)?;
    let e = &config.embedded;
    run.learner.state.actor_seqs.resize(e.actors, 0);
    let mut buffer = EpisodeBuffer::new(e.replay_capacity_steps);
    let replay_file = run.resumed_from.as_ref().map(|c| c.join(REPLAY_FILE));
    if let Some((replay_file, bytes)) = replay_file.and_then(|f| fs::read(&f).ok().map(|b| (f, b))) {
        let n = buffer.read_from(&bytes).with_context(|| format!("reading {}", replay_file.display()))?;
        tracing::info!(episodes = n, steps = buffer.steps(), "replay restored");
    }
    let metrics = run.metrics()?;
    run.learner.state.snapshot_version += 1;
    let board: Board = Arc::new(Mutex::new(Arc::new(run.learner.snapshot())));
    // The actor threads stop on this one, after the learner's loop ends.
    let stop = CancellationToken::new();
    let started = Arc::new(AtomicU64::new(run.learner.state.episodes));
    // A rendezvous channel: an actor holds at most its one finished episode, so episodes are never more
    // than one episode stale beyond the snapshot they were started with.
    let (tx, rx) = sync_channel::<Delivery>(0);
    let state = &run.learner.state;
    let mut trainer = Trainer {
        config,
        sampler: SplitMix64::new(state.sampler_rng),
        progress: Progress::new(e.env_steps, state.env_steps),
        resumed_at: state.env_steps,
        run,
        buffer,
        episodes: rx,
        board: Arc::clone(&board),
        metrics,
        start,
        last_critic_loss: None,
        last_log: Instant::now(),
        recent: (0.0, 0),
        time: TimeSplit::default(),
    };

    std::thread::scope(|scope| -> Result<()> {
        for actor_id in 0..e.actors {
            let (tx, board, stop, started) = (tx.clone(), Arc::clone(&board), stop.clone(), Arc::clone(&started));
            let task = tasks::make(task_config)?;
            let seq0 = trainer.run.learner.state.actor_seqs[actor_id];
            let noise = config.noise.clone();
            let (seed, warmup) = (config.run.seed, e.warmup_episodes);
            scope.spawn(move || {
                let mut runner = Runner::new(task, noise, actor_id as u64, seed ^ (actor_id as u64) << 40 ^ seq0);
                runner.set_seq(seq0);
                let mut wiring = ThreadWiring { board, started, warmup, stop, tx: tx.clone() };
                if let Err(e) = act(&mut runner, seed, &mut wiring) {
                    let _ = tx.send(Err(e.into()));
                }
            });
        }
        drop(tx);
        let result = trainer.train(interrupt);
        stop.cancel();
        // The trainer's end of the episode channel goes with it, which unblocks actors waiting to send.
        drop(std::mem::replace(&mut trainer.episodes, sync_channel(0).1));
        result
    })?;
    trainer.metrics.flush()?;
    trainer.progress.finish();
    let Trainer { run, time, .. } = trainer;
    Ok(Summary {
        run_dir: run_dir.to_owned(),
        env_steps: run.learner.state.env_steps,
        updates: run.learner.agent.updates,
        episodes: run.learner.state.episodes,
        final_eval: run.learner.state.evals.last().cloned(),
        seconds: start.elapsed().as_secs_f64(),
        time,
    })
}

/// The embedded trainer's loop and what it holds: the run, the in-process replay buffer and its sampler,
/// the actor threads' episode channel and snapshot slot, and the run's records.
struct Trainer<'a> {
    config: &'a TrainConfig,
    run: Run,
    buffer: EpisodeBuffer,
    sampler: SplitMix64,
    episodes: Receiver<Delivery>,
    /// The snapshot slot the actor threads read between episodes.
    board: Board,
    metrics: Metrics,
    progress: Progress,
    start: Instant,
    /// Environment steps when this process started (a resumed run's earlier steps were not collected now).
    resumed_at: u64,
    last_critic_loss: Option<f64>,
    last_log: Instant,
    /// Returns and count of the episodes since the last progress line.
    recent: (f64, u32),
    time: TimeSplit,
}

impl Trainer<'_> {
    /// Trains until `embedded.env_steps`, or until the episode after `interrupt` is cancelled.
    fn train(&mut self, interrupt: &CancellationToken) -> Result<()> {
        let target = self.config.embedded.env_steps;
        while self.run.learner.state.env_steps < target {
            self.update_while_due()?;
            let (episode, info) = self.receive()?;
            self.take_in(episode, &info)?;
            let interrupted = interrupt.is_cancelled();
            let finished = self.run.learner.state.env_steps >= target || interrupted;
            if self.run.eval_due() || finished {
                self.evaluate()?;
            }
            if self.run.checkpoint_due() || finished {
                self.checkpoint()?;
            }
            if interrupted {
                let env_steps = self.run.learner.state.env_steps;
                tracing::info!(env_steps, "interrupted: evaluated and checkpointed; --resume continues");
                break;
            }
        }
        Ok(())
    }

    /// Updates on batches from the buffer while the learner is behind its ratio (once the buffer holds
    /// the warm-up episodes), publishing the snapshots the updates make due.
    fn update_while_due(&mut self) -> Result<()> {
        let e = &self.config.embedded;
        let ready = self.buffer.len() as u64 >= e.warmup_episodes.max(1);
        let learner = &mut self.run.learner;
        while ready && (learner.agent.updates as f64) < e.updates_per_env_step * learner.state.env_steps as f64 {
            let t = Instant::now();
            let sampler = &mut self.sampler;
            let batch = self.buffer.sample(self.config.run.batch_episodes, e.sampling, |k| sampler.next_u64() % k);
            let step = learner.step(&batch);
            self.time.updating_s += t.elapsed().as_secs_f64();
            self.metrics.update(learner.agent.updates, learner.state.env_steps, &step.stats, step.sample_s)?;
            self.last_critic_loss = Some(step.stats.critic_loss);
            if let (Some(snapshot), Ok(mut slot)) = (step.published, self.board.lock()) {
                *slot = Arc::new(snapshot);
            }
        }
        Ok(())
    }

    /// The actor threads' next episode (waiting counts as `waiting_for_episodes_s`).
    fn receive(&mut self) -> Result<(Episode, EpisodeInfo)> {
        let waiting = Instant::now();
        let received = self.episodes.recv_timeout(Duration::from_secs(60));
        self.time.waiting_for_episodes_s += waiting.elapsed().as_secs_f64();
        match received {
            Ok(delivery) => delivery,
            Err(RecvTimeoutError::Timeout) => bail!("no episode from any actor for 60 s"),
            Err(RecvTimeoutError::Disconnected) => bail!("every actor thread stopped"),
        }
    }

    /// Counts, records and stores an episode, and reports progress.
    fn take_in(&mut self, episode: Episode, info: &EpisodeInfo) -> Result<()> {
        let (state, updates) = (&mut self.run.learner.state, self.run.learner.agent.updates);
        state.env_steps += episode.len() as u64;
        state.episodes += 1;
        let aid = episode.actor_id as usize;
        state.actor_seqs[aid] = state.actor_seqs[aid].max(episode.seq + 1);
        self.recent.0 += episode.total_reward();
        self.recent.1 += 1;
        self.metrics.episode(state.env_steps, &episode, info)?;
        self.buffer.insert(episode).context("inserting an actor's episode")?;
        let recent_return = self.recent.0 / f64::from(self.recent.1.max(1));
        self.progress.set(state.env_steps, recent_return, updates);
        if self.last_log.elapsed() > Duration::from_secs(10) {
            let steps_per_s = (state.env_steps - self.resumed_at) as f64 / self.start.elapsed().as_secs_f64();
            tracing::info!(
                env_steps = state.env_steps,
                updates,
                episodes = state.episodes,
                recent_return = format!("{recent_return:.1}"),
                critic_loss = self.last_critic_loss.map(|l| format!("{l:.4}")).unwrap_or_default(),
                steps_per_s = format!("{steps_per_s:.0}"),
                "progress"
            );
            self.metrics.scalar("charts/steps_per_second", state.env_steps, steps_per_s)?;
            self.last_log = Instant::now();
            self.recent = (0.0, 0);
        }
        Ok(())
    }

    /// The run's evaluation, and where the time went so far.
    fn evaluate(&mut self) -> Result<()> {
        let evaluating = Instant::now();
        self.run.evaluate(&mut self.metrics)?;
        self.time.evaluating_s += evaluating.elapsed().as_secs_f64();
        let wall_s = self.start.elapsed().as_secs_f64();
        self.metrics.time(self.run.learner.state.env_steps, wall_s, &self.time)
    }

    /// The run's checkpoint, with the replay buffer's contents (`embedded.checkpoint_replay`).
    fn checkpoint(&mut self) -> Result<()> {
        self.run.learner.state.sampler_rng = self.sampler.state();
        let checkpointing = Instant::now();
        let (buffer, keep_replay) = (&self.buffer, self.config.embedded.checkpoint_replay);
        self.run.checkpoint_with(|dir| {
            if !keep_replay {
                return Ok(());
            }
            let mut f = std::io::BufWriter::new(fs::File::create(dir.join(REPLAY_FILE))?);
            buffer.write_to(&mut f)?;
            f.into_inner().map_err(|e| e.into_error())?.sync_all()
        })?;
        self.time.checkpointing_s += checkpointing.elapsed().as_secs_f64();
        Ok(())
    }
}

/// The embedded actor thread's [`Wiring`]: the newest snapshot from the shared slot, warm-up counted over
/// every actor's episodes, each finished episode handed to the learner's thread over the rendezvous channel.
struct ThreadWiring {
    board: Board,
    /// Episodes started by all actor threads together.
    started: Arc<AtomicU64>,
    warmup: u64,
    stop: CancellationToken,
    tx: SyncSender<Delivery>,
}

impl Wiring for ThreadWiring {
    fn running(&mut self, _: &Runner) -> bool {
        !self.stop.is_cancelled()
    }

    fn newest(&mut self) -> Option<Arc<PolicySnapshot>> {
        self.board.lock().map(|s| Arc::clone(&s)).ok()
    }

    fn refused(&mut self, error: PolicyError) -> Result<(), PolicyError> {
        // The learner's own snapshot: refusing it is a bug, reported to the learner's thread.
        Err(error)
    }

    fn warming_up(&mut self, _: &Runner) -> bool {
        self.started.fetch_add(1, Ordering::Relaxed) < self.warmup
    }

    fn send(&mut self, episode: Episode, info: EpisodeInfo) -> bool {
        self.tx.send(Ok((episode, info))).is_ok()
    }
}

/// A progress bar on a terminal; nothing otherwise (the tracing logs carry progress then).
struct Progress(Option<indicatif::ProgressBar>);

impl Progress {
    fn new(total: u64, at: u64) -> Self {
        if !std::io::stderr().is_terminal() {
            return Progress(None);
        }
        let bar = indicatif::ProgressBar::new(total);
        let style = indicatif::ProgressStyle::with_template(
            "{elapsed_precise} [{bar:30}] {pos}/{len} env steps ({per_sec}, eta {eta}) {msg}",
        )
        .map(|s| s.progress_chars("=> "));
        if let Ok(style) = style {
            bar.set_style(style);
        }
        bar.set_position(at);
        Progress(Some(bar))
    }

    fn set(&self, steps: u64, recent_return: f64, updates: u64) {
        if let Some(bar) = &self.0 {
            bar.set_position(steps);
            bar.set_message(format!("return {recent_return:.1}, {updates} updates"));
        }
    }

    fn finish(&self) {
        if let Some(bar) = &self.0 {
            bar.finish();
        }
    }
}
