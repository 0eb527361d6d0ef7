//! The embedded mode: actors (threads), an in-memory episode replay and the learner in one process, wired
//! with channels instead of sockets. The parts and the loops are the ones the distributed service runs:
//! each actor thread runs `policy::rollout::act` with a [`ThreadWiring`], replay is `replay::EpisodeBuffer`,
//! and the learner's loop `learner::learn::learn` takes its batches from [`EmbeddedReplay`].
//!
//! Data path: actor threads run whole episodes with the newest published snapshot (swapped only between
//! episodes) and send them over a rendezvous channel; the learner's source inserts them into the buffer
//! and hands out batches while `updates < updates_per_env_step * env_steps`; when the learner has caught
//! up it waits for the next episode. The channel holds actors back when the learner is behind, so the
//! ratio holds.
//!
//! A run folder holds `config.toml` (resolved), `metrics.jsonl`, `eval.csv`, TensorBoard event files,
//! `learning_curve.png` and `checkpoints/`. With `resume`, the newest checkpoint restores the agent (its
//! optimiser state included), the counters, the RNG states and (with `run.checkpoint_replay`, the default)
//! the replay buffer's contents.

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
use tasks::{self};
use tch::Device;

use learner::agent::{Agent, UpdateStats};
use learner::checkpoint::{self, RunState};
use learner::config::TrainConfig;
use learner::eval::{self, EvalResult};
use learner::learn::{BatchSource, Learner, SnapshotSink, learn};
use learner::metrics::{Metrics, TimeSplit, record_eval};

/// The replay buffer's contents inside a checkpoint (when `run.checkpoint_replay`).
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
    let ckpt_dir = run_dir.join("checkpoints");
    fs::create_dir_all(&ckpt_dir).with_context(|| format!("creating {}", ckpt_dir.display()))?;
    if !resume && checkpoint::latest(&ckpt_dir).is_some() {
        bail!(
            "{} already holds checkpoints; pass --resume to continue it or choose another --run-dir",
            run_dir.display()
        );
    }
    fs::write(run_dir.join("config.toml"), config.to_toml()).context("writing config.toml")?;
    let run = &config.run;
    if run.torch_threads > 0 {
        tch::set_num_threads(run.torch_threads as i32);
    }
    let probe = tasks::make(&config.task)?;
    let spec = probe.spec().clone();
    let mut agent = Agent::new(config.agent.clone(), &spec, run.seed, device).map_err(anyhow::Error::msg)?;
    agent.set_threads(tch::get_num_threads().max(1) as usize).map_err(anyhow::Error::msg)?;
    let mut state = RunState {
        sampler_rng: run.seed ^ 0x5a3e_11e5,
        actor_seqs: vec![0; run.actors],
        next_eval: run.eval_every_env_steps,
        next_checkpoint: run.checkpoint_every_env_steps,
        ..RunState::default()
    };
    let mut buffer = EpisodeBuffer::new(run.replay_capacity_steps);
    if resume {
        if let Some(latest) = checkpoint::newest_sound(&ckpt_dir) {
            let saved = agent.load_checkpoint(&latest)?;
            state = saved.run;
            state.actor_seqs.resize(run.actors, 0);
            let replay_file = latest.join(REPLAY_FILE);
            if let Ok(bytes) = fs::read(&replay_file) {
                let n = buffer.read_from(&bytes).with_context(|| format!("reading {}", replay_file.display()))?;
                tracing::info!(episodes = n, steps = buffer.steps(), "replay restored");
            }
            tracing::info!(checkpoint = %latest.display(), updates = agent.updates, env_steps = state.env_steps, "resumed");
        } else {
            tracing::warn!(dir = %ckpt_dir.display(), "no checkpoint to resume from; starting fresh");
        }
    }

    let metrics = Metrics::open(run_dir, resume)?;
    state.snapshot_version += 1;
    let board: Board = Arc::new(Mutex::new(Arc::new(agent.snapshot(state.snapshot_version))));
    // The actor threads stop on this one, after the learner's loop ends.
    let stop = CancellationToken::new();
    let started = Arc::new(AtomicU64::new(state.episodes));
    // A rendezvous channel: an actor holds at most its one finished episode, so episodes are never more
    // than one episode stale beyond the snapshot they were started with.
    let (tx, rx) = sync_channel::<Result<(Episode, EpisodeInfo)>>(0);
    let sampler = SplitMix64::new(state.sampler_rng);
    let progress = Progress::new(run.env_steps, state.env_steps);
    let mut learner = Learner { agent, state, publish_every: run.publish_every_updates };
    let mut source = EmbeddedReplay {
        config,
        run_dir,
        ckpt_dir: &ckpt_dir,
        interrupt,
        buffer,
        sampler,
        episodes: rx,
        metrics,
        progress,
        start,
        resumed_at: learner.state.env_steps,
        last: None,
        last_log: Instant::now(),
        recent: (0.0, 0),
        time: TimeSplit::default(),
        batch_given: None,
    };

    let (mut metrics, progress, time) = std::thread::scope(|scope| -> Result<(Metrics, Progress, TimeSplit)> {
        for actor_id in 0..run.actors {
            let (tx, board, stop, started) = (tx.clone(), Arc::clone(&board), stop.clone(), Arc::clone(&started));
            let task = tasks::make(&config.task)?;
            let seq0 = learner.state.actor_seqs[actor_id];
            let noise = config.noise.clone();
            let (seed, warmup) = (run.seed, run.warmup_episodes);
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
        let result = learn(&mut learner, &mut source, &mut Slot(Arc::clone(&board)));
        stop.cancel();
        // The source's end of the episode channel goes with it, which unblocks actors waiting to send.
        let EmbeddedReplay { metrics, progress, time, .. } = source;
        result.map(|()| (metrics, progress, time))
    })?;
    metrics.flush()?;
    progress.finish();
    Ok(Summary {
        run_dir: run_dir.to_owned(),
        env_steps: learner.state.env_steps,
        updates: learner.agent.updates,
        episodes: learner.state.episodes,
        final_eval: learner.state.evals.last().cloned(),
        seconds: start.elapsed().as_secs_f64(),
        time,
    })
}

/// The embedded mode's [`SnapshotSink`]: the slot the actor threads read between episodes.
struct Slot(Board);

impl SnapshotSink for Slot {
    fn publish(&mut self, snapshot: PolicySnapshot) {
        if let Ok(mut b) = self.0.lock() {
            *b = Arc::new(snapshot);
        }
    }
}

/// The embedded mode's [`BatchSource`]: the in-process replay buffer. While the learner is at its
/// `run.updates_per_env_step` it hands out batches; otherwise it takes in the actor threads' next episode,
/// and evaluates and checkpoints when that episode's steps make one due. It ends the run after the
/// episode that reaches `run.env_steps`, or after the next one once `interrupt` is cancelled.
struct EmbeddedReplay<'a> {
    config: &'a TrainConfig,
    run_dir: &'a Path,
    ckpt_dir: &'a Path,
    interrupt: &'a CancellationToken,
    buffer: EpisodeBuffer,
    sampler: SplitMix64,
    episodes: Receiver<Result<(Episode, EpisodeInfo)>>,
    metrics: Metrics,
    progress: Progress,
    start: Instant,
    /// Environment steps when this process started (a resumed run's earlier steps were not collected now).
    resumed_at: u64,
    last: Option<UpdateStats>,
    last_log: Instant,
    /// Returns and count of the episodes since the last progress line.
    recent: (f64, u32),
    time: TimeSplit,
    /// When the batch the learner is updating on was handed out.
    batch_given: Option<Instant>,
}

impl BatchSource for EmbeddedReplay<'_> {
    fn next_batch(&mut self, learner: &mut Learner) -> Result<Option<Vec<Arc<Episode>>>> {
        let run = &self.config.run;
        loop {
            let state = &mut learner.state;
            if state.env_steps >= run.env_steps {
                return Ok(None);
            }
            let ready = self.buffer.len() as u64 >= run.warmup_episodes.max(1);
            let due = run.updates_per_env_step * state.env_steps as f64;
            if ready && (learner.agent.updates as f64) < due {
                let sampler = &mut self.sampler;
                self.batch_given = Some(Instant::now());
                return Ok(Some(self.buffer.sample(run.batch_episodes, run.sampling, |k| sampler.next_u64() % k)));
            }
            let waiting = Instant::now();
            let received = self.episodes.recv_timeout(Duration::from_secs(60));
            self.time.waiting_for_episodes_s += waiting.elapsed().as_secs_f64();
            let (episode, info) = match received {
                Ok(result) => result?,
                Err(RecvTimeoutError::Timeout) => bail!("no episode from any actor for 60 s"),
                Err(RecvTimeoutError::Disconnected) => bail!("every actor thread stopped"),
            };
            state.env_steps += episode.len() as u64;
            state.episodes += 1;
            let aid = episode.actor_id as usize;
            state.actor_seqs[aid] = state.actor_seqs[aid].max(episode.seq + 1);
            self.recent.0 += episode.total_reward();
            self.recent.1 += 1;
            self.metrics.episode(state.env_steps, &episode, &info)?;
            self.buffer.insert(episode).context("inserting an actor's episode")?;
            let recent_return = self.recent.0 / f64::from(self.recent.1.max(1));
            self.progress.set(state.env_steps, recent_return, learner.agent.updates);
            if self.last_log.elapsed() > Duration::from_secs(10) {
                let steps_per_s = (state.env_steps - self.resumed_at) as f64 / self.start.elapsed().as_secs_f64();
                tracing::info!(
                    env_steps = state.env_steps,
                    updates = learner.agent.updates,
                    episodes = state.episodes,
                    recent_return = format!("{recent_return:.1}"),
                    critic_loss = self.last.as_ref().map(|s| format!("{:.4}", s.critic_loss)).unwrap_or_default(),
                    steps_per_s = format!("{steps_per_s:.0}"),
                    "progress"
                );
                self.metrics.scalar("charts/steps_per_second", state.env_steps, steps_per_s)?;
                self.last_log = Instant::now();
                self.recent = (0.0, 0);
            }
            let interrupted = self.interrupt.is_cancelled();
            let finished = state.env_steps >= run.env_steps || interrupted;
            if state.env_steps >= state.next_eval || finished {
                let snap = Arc::new(learner.snapshot());
                let state = &mut learner.state;
                let evaluating = Instant::now();
                let result = eval::evaluate(&self.config.task, &snap, run.eval_episodes, state.env_steps)?;
                self.time.evaluating_s += evaluating.elapsed().as_secs_f64();
                tracing::info!(
                    env_steps = state.env_steps,
                    return_mean = format!("{:.1}", result.return_mean),
                    return_std = format!("{:.1}", result.return_std),
                    success_rate = result.success_rate.map(|s| format!("{s:.2}")).unwrap_or_default(),
                    "evaluation"
                );
                state.evals.push(result);
                record_eval(self.run_dir, self.config, &mut self.metrics, &state.evals)?;
                self.metrics.time(state.env_steps, self.start.elapsed().as_secs_f64(), &self.time)?;
                while state.next_eval <= state.env_steps {
                    state.next_eval += run.eval_every_env_steps;
                }
            }
            let state = &mut learner.state;
            if state.env_steps >= state.next_checkpoint || finished {
                state.sampler_rng = self.sampler.state();
                let checkpointing = Instant::now();
                let buffer = &self.buffer;
                let path = learner.agent.save_checkpoint_with(self.ckpt_dir, state, |dir| {
                    if !run.checkpoint_replay {
                        return Ok(());
                    }
                    let path = dir.join(REPLAY_FILE);
                    let mut f = std::io::BufWriter::new(fs::File::create(&path)?);
                    buffer.write_to(&mut f)?;
                    f.into_inner().map_err(|e| e.into_error())?.sync_all()
                })?;
                checkpoint::prune(self.ckpt_dir, run.keep_checkpoints)?;
                self.time.checkpointing_s += checkpointing.elapsed().as_secs_f64();
                tracing::info!(path = %path.display(), "checkpoint");
                while state.next_checkpoint <= state.env_steps {
                    state.next_checkpoint += run.checkpoint_every_env_steps;
                }
            }
            if interrupted {
                tracing::info!(
                    env_steps = state.env_steps,
                    "interrupted: evaluated and checkpointed; --resume continues"
                );
                return Ok(None);
            }
        }
    }

    fn updated(&mut self, learner: &Learner, stats: &UpdateStats, sample_s: f64) -> Result<()> {
        if let Some(given) = self.batch_given.take() {
            self.time.updating_s += given.elapsed().as_secs_f64();
        }
        self.metrics.update(learner.agent.updates, learner.state.env_steps, stats, sample_s)?;
        self.last = Some(stats.clone());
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
    tx: SyncSender<Result<(Episode, EpisodeInfo)>>,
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
