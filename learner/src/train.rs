//! The embedded mode: actors (threads), an in-memory episode replay and the learner in one process, wired
//! with channels instead of sockets. The parts are the ones the distributed service uses: actors are
//! `actor::rollout::Runner`s driven by policy snapshots, replay is `replay::EpisodeBuffer`, the learner is
//! `agent::Agent`.
//!
//! Data path: actor threads run whole episodes with the newest published snapshot (swapped only between
//! episodes) and send them over a bounded channel; the learner thread inserts them into the buffer and
//! runs updates while `updates < updates_per_env_step * env_steps`; when it has caught up it waits for the
//! next episode. The bounded channel holds actors back when the learner is behind, so the ratio holds.
//!
//! A run folder holds `config.toml` (resolved), `metrics.jsonl`, `eval.csv`, TensorBoard event files,
//! `learning_curve.png` and `checkpoints/`. With `resume`, the newest checkpoint restores the agent (its
//! optimiser state included), the counters, the RNG states and (with `run.checkpoint_replay`, the default)
//! the replay buffer's contents.

use std::fs;
use std::io::{BufWriter, IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{RecvTimeoutError, sync_channel};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use actor::policy::PolicySnapshot;
use actor::rollout::{EpisodeInfo, Mode, Runner, training_seed};
use actor::tasks::rng::SplitMix64;
use actor::tasks::{self};
use anyhow::{Context, Result, bail};
use replay::{Episode, EpisodeBuffer};
use serde::{Deserialize, Serialize};
use tch::Device;

use crate::agent::{Agent, UpdateStats};
use crate::batch::Batch;
use crate::config::TrainConfig;
use crate::eval::{self, EvalResult};
use crate::tensorboard::EventWriter;
use crate::{checkpoint, plot};

/// The replay buffer's contents inside a checkpoint (when `run.checkpoint_replay`).
const REPLAY_FILE: &str = "replay.bin";

/// The trainer's own state, saved in checkpoints beside the agent's.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
struct TrainerState {
    env_steps: u64,
    episodes: u64,
    snapshot_version: u64,
    sampler_rng: u64,
    /// Episodes each actor has started (its next episode sequence number).
    actor_seqs: Vec<u64>,
    next_eval: u64,
    next_checkpoint: u64,
    evals: Vec<EvalResult>,
}

/// What a finished run reports.
#[derive(Debug, Clone)]
pub struct Summary {
    pub run_dir: PathBuf,
    pub env_steps: u64,
    pub updates: u64,
    pub episodes: u64,
    pub final_eval: Option<EvalResult>,
    pub seconds: f64,
}

/// The newest published snapshot, shared by the actor threads.
type Board = Arc<Mutex<Arc<PolicySnapshot>>>;

/// Runs one training run in `run_dir` (created if needed). See the module docs.
pub fn train(config: &TrainConfig, run_dir: &Path, resume: bool, device: Device) -> Result<Summary> {
    train_until(config, run_dir, resume, device, &AtomicBool::new(false))
}

/// [`train`], which also stops early once `interrupt` is set (by `hippo train` on Ctrl-C or SIGTERM):
/// after the next episode it evaluates, writes a checkpoint and returns, so `--resume` continues from
/// there and nothing collected is lost.
pub fn train_until(
    config: &TrainConfig,
    run_dir: &Path,
    resume: bool,
    device: Device,
    interrupt: &AtomicBool,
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
    let mut state = TrainerState {
        sampler_rng: run.seed ^ 0x5a3e_11e5,
        actor_seqs: vec![0; run.actors],
        next_eval: run.eval_every_env_steps,
        next_checkpoint: run.checkpoint_every_env_steps,
        ..TrainerState::default()
    };
    let mut buffer = EpisodeBuffer::new(run.replay_capacity_steps);
    if resume {
        if let Some(latest) = checkpoint::latest(&ckpt_dir) {
            let saved = agent.load_checkpoint(&latest)?;
            state = serde_json::from_value(saved.extra)
                .with_context(|| format!("trainer state in {}", latest.display()))?;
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

    let mut metrics = Metrics::open(run_dir, resume)?;
    state.snapshot_version += 1;
    let board: Board = Arc::new(Mutex::new(Arc::new(agent.snapshot(state.snapshot_version))));
    let stop = Arc::new(AtomicBool::new(false));
    let started = Arc::new(AtomicU64::new(state.episodes));
    // A rendezvous channel: an actor holds at most its one finished episode, so episodes are never more
    // than one episode stale beyond the snapshot they were started with.
    let (tx, rx) = sync_channel::<Result<(Episode, EpisodeInfo)>>(0);
    let mut sampler = SplitMix64::new(state.sampler_rng);
    let progress = Progress::new(run.env_steps, state.env_steps);
    let resumed_at = state.env_steps;
    let mut last: Option<UpdateStats> = None;
    let mut last_log = Instant::now();
    let (mut recent_return, mut recent_n) = (0.0, 0u32);

    std::thread::scope(|scope| -> Result<()> {
        for actor_id in 0..run.actors {
            let (tx, board, stop, started) = (tx.clone(), Arc::clone(&board), Arc::clone(&stop), Arc::clone(&started));
            let task = tasks::make(&config.task)?;
            let seq0 = state.actor_seqs[actor_id];
            let noise = config.noise.clone();
            let (seed, warmup) = (run.seed, run.warmup_episodes);
            scope.spawn(move || {
                let mut runner = Runner::new(task, noise, actor_id as u64, seed ^ (actor_id as u64) << 40 ^ seq0);
                runner.set_seq(seq0);
                while !stop.load(Ordering::Relaxed) {
                    let snapshot = board.lock().map(|s| Arc::clone(&s)).ok();
                    let result = (|| {
                        if let Some(s) = &snapshot {
                            runner.update_policy(s)?;
                        }
                        let mode =
                            if started.fetch_add(1, Ordering::Relaxed) < warmup { Mode::Random } else { Mode::Explore };
                        let seq = runner.seq();
                        Ok(runner.run_episode(training_seed(seed, actor_id as u64, seq), mode)?)
                    })();
                    if tx.send(result).is_err() {
                        return;
                    }
                }
            });
        }
        drop(tx);

        while state.env_steps < run.env_steps {
            let ready = buffer.len() as u64 >= run.warmup_episodes.max(1);
            let due = run.updates_per_env_step * state.env_steps as f64;
            if ready && (agent.updates as f64) < due {
                let episodes = buffer.sample(run.batch_episodes, run.sampling, |k| sampler.next_u64() % k);
                let t = Instant::now();
                let batch = Batch::new(&episodes, device);
                let sample_s = t.elapsed().as_secs_f64();
                let stats = agent.update(&batch);
                metrics.update(agent.updates, state.env_steps, &stats, sample_s)?;
                last = Some(stats);
                if agent.updates % run.publish_every_updates == 0 {
                    state.snapshot_version += 1;
                    let snap = Arc::new(agent.snapshot(state.snapshot_version));
                    if let Ok(mut b) = board.lock() {
                        *b = snap;
                    }
                }
                continue;
            }
            let (episode, info) = match rx.recv_timeout(Duration::from_secs(60)) {
                Ok(result) => result?,
                Err(RecvTimeoutError::Timeout) => bail!("no episode from any actor for 60 s"),
                Err(RecvTimeoutError::Disconnected) => bail!("every actor thread stopped"),
            };
            state.env_steps += episode.len() as u64;
            state.episodes += 1;
            let aid = episode.actor_id as usize;
            state.actor_seqs[aid] = state.actor_seqs[aid].max(episode.seq + 1);
            recent_return += episode.total_reward();
            recent_n += 1;
            metrics.episode(state.env_steps, &episode, &info)?;
            buffer.insert(episode).context("inserting an actor's episode")?;
            progress.set(state.env_steps, recent_return / f64::from(recent_n.max(1)), agent.updates);
            if last_log.elapsed() > Duration::from_secs(10) {
                // The rate of this process: a resumed run's earlier steps were not collected now.
                let steps_per_s = (state.env_steps - resumed_at) as f64 / start.elapsed().as_secs_f64();
                tracing::info!(
                    env_steps = state.env_steps,
                    updates = agent.updates,
                    episodes = state.episodes,
                    recent_return = format!("{:.1}", recent_return / f64::from(recent_n.max(1))),
                    critic_loss = last.as_ref().map(|s| format!("{:.4}", s.critic_loss)).unwrap_or_default(),
                    steps_per_s = format!("{steps_per_s:.0}"),
                    "progress"
                );
                metrics.scalar("charts/steps_per_second", state.env_steps, steps_per_s)?;
                last_log = Instant::now();
                (recent_return, recent_n) = (0.0, 0);
            }
            let interrupted = interrupt.load(Ordering::Relaxed);
            let finished = state.env_steps >= run.env_steps || interrupted;
            if state.env_steps >= state.next_eval || finished {
                let snap = Arc::new(agent.snapshot(state.snapshot_version));
                let result = eval::evaluate(&config.task, &snap, run.eval_episodes, state.env_steps)?;
                tracing::info!(
                    env_steps = state.env_steps,
                    return_mean = format!("{:.1}", result.return_mean),
                    return_std = format!("{:.1}", result.return_std),
                    success_rate = result.success_rate.map(|s| format!("{s:.2}")).unwrap_or_default(),
                    "evaluation"
                );
                state.evals.push(result);
                record_eval(run_dir, config, &mut metrics, &state.evals)?;
                while state.next_eval <= state.env_steps {
                    state.next_eval += run.eval_every_env_steps;
                }
            }
            if state.env_steps >= state.next_checkpoint || finished {
                state.sampler_rng = sampler.state();
                let extra = serde_json::to_value(&state)?;
                let path = agent.save_checkpoint_with(&ckpt_dir, extra, |dir| {
                    if !run.checkpoint_replay {
                        return Ok(());
                    }
                    let path = dir.join(REPLAY_FILE);
                    let mut f = std::io::BufWriter::new(fs::File::create(&path)?);
                    buffer.write_to(&mut f)?;
                    f.into_inner().map_err(|e| e.into_error())?.sync_all()
                })?;
                checkpoint::prune(&ckpt_dir, run.keep_checkpoints)?;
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
                break;
            }
        }
        stop.store(true, Ordering::Relaxed);
        drop(rx); // unblocks actors waiting to send
        Ok(())
    })?;
    metrics.flush()?;
    progress.finish();
    Ok(Summary {
        run_dir: run_dir.to_owned(),
        env_steps: state.env_steps,
        updates: agent.updates,
        episodes: state.episodes,
        final_eval: state.evals.last().cloned(),
        seconds: start.elapsed().as_secs_f64(),
    })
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

/// The run folder's metric files.
pub(crate) struct Metrics {
    jsonl: BufWriter<fs::File>,
    eval_csv: BufWriter<fs::File>,
    /// How many of [`eval::CSV_HEADER`]'s columns `eval.csv` has (older runs have fewer).
    eval_csv_columns: usize,
    tb: EventWriter,
}

impl Metrics {
    pub(crate) fn open(dir: &Path, append: bool) -> Result<Self> {
        let open = |name: &str| -> Result<fs::File> {
            let path = dir.join(name);
            let f = fs::OpenOptions::new().create(true).append(append).write(true).truncate(!append).open(&path);
            f.with_context(|| format!("opening {}", path.display()))
        };
        let csv_path = dir.join("eval.csv");
        // A resumed run keeps its file's layout (runs from before the `reached` columns have 12, from
        // before the `paired` ones 15); an empty file gets the header.
        let old_header = if append && csv_path.exists() {
            let text = fs::read_to_string(&csv_path).with_context(|| format!("reading {}", csv_path.display()))?;
            text.lines().next().map(str::to_owned)
        } else {
            None
        };
        let new_csv = old_header.is_none();
        let eval_csv_columns = old_header.map_or(eval::CSV_COLUMNS, |header| header.split(',').count());
        if !eval::CSV_LAYOUTS.contains(&eval_csv_columns) {
            anyhow::bail!(
                "{}: a header of {eval_csv_columns} columns is none of eval.csv's layouts",
                csv_path.display()
            );
        }
        let mut eval_csv = BufWriter::new(open("eval.csv")?);
        if new_csv {
            writeln!(eval_csv, "{}", eval::CSV_HEADER)?;
        }
        Ok(Metrics {
            jsonl: BufWriter::new(open("metrics.jsonl")?),
            eval_csv,
            eval_csv_columns,
            tb: EventWriter::create(dir)?,
        })
    }

    fn scalar(&mut self, tag: &str, step: u64, value: f64) -> Result<()> {
        Ok(self.tb.scalar(tag, step, value)?)
    }

    fn update(&mut self, updates: u64, env_steps: u64, s: &UpdateStats, sample_s: f64) -> Result<()> {
        if updates % 10 != 0 {
            return Ok(());
        }
        for (tag, v) in [
            ("losses/critic", s.critic_loss),
            ("losses/actor", s.actor_loss),
            ("losses/q_mean", s.q_mean),
            ("losses/critic_grad_norm", s.critic_grad_norm),
            ("losses/actor_grad_norm", s.actor_grad_norm),
        ] {
            self.tb.scalar(tag, env_steps, v)?;
        }
        if let Some(v) = s.critic2_grad_norm {
            self.tb.scalar("losses/critic2_grad_norm", env_steps, v)?;
        }
        let record = serde_json::json!({
            "kind": "update", "updates": updates, "env_steps": env_steps, "critic_loss": s.critic_loss,
            "actor_loss": s.actor_loss, "q_mean": s.q_mean, "critic_grad_norm": s.critic_grad_norm,
            "actor_grad_norm": s.actor_grad_norm, "critic2_grad_norm": s.critic2_grad_norm,
            "sample_s": sample_s, "forward_s": s.forward_s, "backward_s": s.backward_s,
            "optimizer_s": s.optimizer_s,
        });
        writeln!(self.jsonl, "{record}")?;
        Ok(())
    }

    fn episode(&mut self, env_steps: u64, e: &Episode, info: &EpisodeInfo) -> Result<()> {
        let ret = e.total_reward();
        self.tb.scalar("charts/episode_return", env_steps, ret)?;
        let record = serde_json::json!({
            "kind": "episode", "env_steps": env_steps, "actor_id": e.actor_id, "seq": e.seq,
            "policy_version": e.policy_version, "return": ret, "length": e.len(), "success": info.success,
        });
        writeln!(self.jsonl, "{record}")?;
        Ok(())
    }

    pub(crate) fn eval(&mut self, r: &EvalResult) -> Result<()> {
        self.tb.scalar("eval/return_mean", r.env_steps, r.return_mean)?;
        self.tb.scalar("eval/return_std", r.env_steps, r.return_std)?;
        if let Some(s) = r.success_rate {
            self.tb.scalar("eval/success_rate", r.env_steps, s)?;
        }
        writeln!(self.eval_csv, "{}", eval::csv_row(r, self.eval_csv_columns))?;
        writeln!(self.jsonl, "{}", serde_json::json!({"kind": "eval", "result": r}))?;
        self.flush()
    }

    fn flush(&mut self) -> Result<()> {
        self.jsonl.flush()?;
        self.eval_csv.flush()?;
        self.tb.flush()?;
        Ok(())
    }
}

/// Writes the newest evaluation of `history` to the run folder: a row of eval.csv and TensorBoard, and the
/// learning curve over all of them (the embedded trainer and the learner service both record this way).
pub(crate) fn record_eval(
    run_dir: &Path,
    config: &TrainConfig,
    metrics: &mut Metrics,
    history: &[EvalResult],
) -> Result<()> {
    let Some(newest) = history.last() else { return Ok(()) };
    metrics.eval(newest)?;
    let algorithm = format!("{:?}", config.agent.algorithm);
    plot::learning_curve(&run_dir.join("learning_curve.png"), &config.task.name, &algorithm, history)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn eval_csv_holds_the_reached_counts_and_a_resumed_older_run_keeps_its_layout() {
        let dir = std::env::temp_dir().join(format!("hippo-metrics-test-{}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        fs::create_dir_all(&dir).unwrap();
        let r = EvalResult {
            env_steps: 10_000,
            updates: 2_500,
            policy_version: 50,
            episodes: 100,
            return_mean: 9.5,
            return_std: 3.0,
            success_rate: Some(0.9),
            attempt_steps: Some([50.0, 20.0, f64::NAN]),
            attempt_ratio: Some([0.5, f64::NAN]),
            attempt_reached: Some([90, 40, 0]),
            attempt_paired_ratio: Some([0.4, f64::NAN]),
        };
        let csv = dir.join("eval.csv");
        Metrics::open(&dir, false).unwrap().eval(&r).unwrap();
        let back = eval::read_csv(&csv).unwrap();
        assert_eq!(
            (back.len(), back[0].attempt_reached, back[0].attempt_ratio.unwrap()[0]),
            (1, Some([90, 40, 0]), 0.5)
        );
        assert_eq!(back[0].attempt_paired_ratio.unwrap()[0], 0.4);
        assert!(back[0].attempt_paired_ratio.unwrap()[1].is_nan());

        // Run folders from before the reached columns (12) and before the paired ones (15): appending keeps
        // the file's layout, and it reads back.
        for (columns, row, reached) in [
            (12, "1,1,1,1,0,0,,3,NaN,NaN,NaN,NaN", None),
            (15, "1,1,1,1,0,0,,3,NaN,NaN,NaN,NaN,1,0,0", Some([90, 40, 0])),
        ] {
            let old_header = eval::CSV_HEADER.split(',').take(columns).collect::<Vec<_>>();
            fs::write(&csv, format!("{}\n{row}\n", old_header.join(","))).unwrap();
            Metrics::open(&dir, true).unwrap().eval(&r).unwrap();
            let text = fs::read_to_string(&csv).unwrap();
            assert!(text.lines().all(|l| l.split(',').count() == columns), "{text}");
            let back = eval::read_csv(&csv).unwrap();
            assert_eq!((back.len(), back[1].attempt_reached, back[1].return_mean), (2, reached, 9.5));
            assert_eq!(back[1].attempt_paired_ratio, None);
        }
        fs::remove_dir_all(&dir).unwrap();
    }
}
