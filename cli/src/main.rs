//! `hippo`: train, evaluate and plot memory-based control agents.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use cli::{timing, train};
use learner::agent::Agent;
use learner::config::TrainConfig;
use learner::device::{self, DeviceChoice};
use learner::{checkpoint, eval, plot};

#[derive(Debug, Parser)]
#[command(name = "hippo", version, about = "Memory-based control: RDPG, RSVG(0) and DDPG on partially observed tasks")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Train an agent in one process (actor threads, in-memory replay, libtorch learner).
    ///
    /// Writes a run folder with the resolved config, metrics.jsonl, eval.csv, TensorBoard event files,
    /// learning_curve.png and checkpoints/. Without --config it trains RDPG on pendulum
    /// (configs/pendulum-rdpg.toml).
    Train {
        /// A training config (TOML). Presets are in configs/.
        #[arg(long, default_value = "configs/pendulum-rdpg.toml")]
        config: PathBuf,
        /// Override a config value, e.g. --set embedded.env_steps=20000 --set agent.actor.core=\"gru\".
        #[arg(long = "set", value_name = "KEY=VALUE")]
        overrides: Vec<String>,
        /// The run folder (default: runs/<task>-<algorithm>-seed<seed>).
        #[arg(long)]
        run_dir: Option<PathBuf>,
        /// Continue the run in --run-dir from its newest checkpoint.
        #[arg(long)]
        resume: bool,
        /// Where the learner runs.
        #[arg(long, value_enum, default_value_t = DeviceChoice::Auto)]
        device: DeviceChoice,
    },
    /// Evaluate a run's newest checkpoint (deterministic policy, seeds disjoint from training).
    ///
    /// With --all-checkpoints it evaluates every kept checkpoint, oldest first; with --csv it also writes
    /// the results in eval.csv's layout, which `hippo plot LABEL=FILE.csv` reads.
    Eval {
        /// The run folder.
        run_dir: PathBuf,
        /// Evaluation episodes.
        #[arg(long, default_value_t = 100)]
        episodes: usize,
        /// Evaluate this checkpoint instead of the newest: a folder, or its name under RUN_DIR/checkpoints
        /// (they are named by learner updates, e.g. ckpt-0000004980).
        #[arg(long, conflicts_with = "all_checkpoints")]
        checkpoint: Option<PathBuf>,
        /// Evaluate every checkpoint the run kept, oldest first.
        #[arg(long)]
        all_checkpoints: bool,
        /// Also write the results to this CSV file (eval.csv's columns).
        #[arg(long)]
        csv: Option<PathBuf>,
        /// Water maze: also draw the first six evaluation episodes' paths, attempt by attempt, with the
        /// hidden platform, into this PNG (the paper's figure 3c-e). With --all-checkpoints: the newest
        /// checkpoint's episodes.
        #[arg(long)]
        trajectories: Option<PathBuf>,
        /// Water maze: also write the same six episodes' paths to this CSV (one row per position:
        /// episode, seed, the platform's centre, attempt, step, x, y), which `hippo plot-trajectories`
        /// redraws without the checkpoint.
        #[arg(long)]
        trajectories_csv: Option<PathBuf>,
        /// Water maze: also write one CSV row per attempt of each of the --episodes evaluation episodes:
        /// episode, seed, the platform's centre, attempt, start x and y, start distance to the platform's
        /// edge, the fewest steps a straight path needs, steps to the platform (empty where the episode
        /// ended first), the position 3 steps on,
        /// and the heading error (degrees between that displacement and the platform's direction).
        /// `python3 scripts/watermaze_attempts.py FILE` summarises it. With --all-checkpoints: the newest
        /// checkpoint's episodes.
        #[arg(long)]
        attempts_csv: Option<PathBuf>,
        /// Also write one CSV row per evaluation episode (of the newest checkpoint with
        /// --all-checkpoints): episode, seed, steps, return, success (empty where the task has none) and
        /// the last step's reward. For the reacher and the pixel reacher that is minus the distance to the
        /// target at the end, which tells a reach that ends just outside the success radius from one that
        /// goes elsewhere; for the gripper it is minus the payload's distance from home and half the
        /// hand's from the payload, plus 0.1 while the payload is held.
        #[arg(long)]
        episodes_csv: Option<PathBuf>,
        /// Water maze, reacher and gripper: also run the memory probe on the --episodes evaluation episodes
        /// (at least 20). It reads what the task hides linearly from the actor's and the critics' trunk
        /// features (fitted on half the episodes, tested on the other half), and prints R² and the error in
        /// metres beside the observation alone (no memory). The water maze: the platform's centre 0, 5 and
        /// 10 steps after each relocation, before the platform is found again, beside a perfect memory of
        /// the first find. The reacher and the gripper: the target (the home) that only the first
        /// observation shows, at steps 1, T/4, T/2 and T-1; for the reacher beside where the fingertip is.
        /// With --all-checkpoints: the newest checkpoint.
        #[arg(long)]
        probe: bool,
        /// Reacher and gripper: also draw --frame-count pictures of the first evaluation episode, evenly
        /// spaced from the start to the last step, side by side into this PNG (the paper's figure 2c-d):
        /// the arm, the goal as a disc of the success radius (pale while the agent cannot see it), the
        /// payload. Pixel tasks: the frames the agent saw at those steps. With --all-checkpoints: the
        /// newest checkpoint's episode.
        #[arg(long)]
        frames: Option<PathBuf>,
        /// Pictures in the --frames strip (2 to 16).
        #[arg(long, default_value_t = 8, value_parser = clap::value_parser!(u8).range(2..=16))]
        frame_count: u8,
        /// Evaluate on the held-out test seeds (2^63 + 2^62 + i) instead of the seeds of the evaluations
        /// during training (2^63 + i). No training-time evaluation, and so no choice of recipe, ever saw
        /// these episodes: the figures held to a bar come from them.
        #[arg(long)]
        test: bool,
    },
    /// Learner updates per second on synthetic pendulum-shaped episodes, with the time split into sampling,
    /// forward, backward and optimizer (CPU unless --device says otherwise).
    BenchLearner {
        /// Time this training config's update instead (its task's observation shape, episode length and
        /// agent; its run.batch_episodes unless --batch is given): e.g. a pixel preset, to choose its frame
        /// size and replay ratio from the learner's speed. --steps and --algorithm are then the config's.
        #[arg(long, conflicts_with_all = ["steps", "algorithm"])]
        config: Option<PathBuf>,
        /// Episodes per batch (default 16, or the config's).
        #[arg(long)]
        batch: Option<usize>,
        /// Steps per episode.
        #[arg(long, default_value_t = 200)]
        steps: usize,
        /// Timed updates (after 5 warm-up updates).
        #[arg(long, default_value_t = 50)]
        updates: usize,
        /// libtorch threads (0: libtorch's default). With 2 or more, the update is timed twice: every
        /// operation on all threads in turn, then the critic's and the actor's halves side by side on
        /// half the threads each (what `train` and `hippo-learner` do).
        #[arg(long, default_value_t = 0)]
        threads: i32,
        /// rdpg, rsvg0 or ddpg.
        #[arg(long, default_value = "rdpg")]
        algorithm: String,
        #[arg(long, value_enum, default_value_t = DeviceChoice::Cpu)]
        device: DeviceChoice,
    },
    /// Ask a running service how training goes: the learner's updates, snapshot version, losses and
    /// newest evaluation, and the replay server's size and actors (gRPC, read-only, no token).
    Status {
        /// The learner's gRPC URL (HIPPO_LEARNER_URL).
        #[arg(long, env = "HIPPO_LEARNER_URL", default_value = "http://127.0.0.1:50052")]
        learner: String,
        /// The replay server's gRPC URL; "" skips it (HIPPO_REPLAY_URL).
        #[arg(long, env = "HIPPO_REPLAY_URL", default_value = "http://127.0.0.1:50051")]
        replay: String,
        /// Print one JSON object instead of text.
        #[arg(long)]
        json: bool,
        #[command(flatten)]
        tls: net::flags::ClientTls,
    },
    /// Plot several runs' evaluation curves on one chart.
    ///
    /// Runs given the same LABEL are one curve: the mean over runs of their metric (default: the mean
    /// evaluation return), with a band of +-1 std across runs or, with --band range, from the lowest run
    /// to the highest (a single run's return band is its std over evaluation episodes).
    Plot {
        /// Run folders (each with eval.csv) or CSV files in its layout (`hippo eval --csv`); a label can be
        /// given as LABEL=DIR or LABEL=FILE.csv.
        runs: Vec<String>,
        /// Output PNG.
        #[arg(long, default_value = "learning_curves.png")]
        out: PathBuf,
        /// Chart title (default: "evaluation" and the metric).
        #[arg(long)]
        title: Option<String>,
        /// What to plot from each eval.csv (evaluations where it is undefined, e.g. no episode reached a
        /// second attempt, are left out).
        #[arg(long, value_enum, default_value_t = Metric::Return)]
        metric: Metric,
        /// The horizontal axis: environment steps, or learner updates (to set runs with different
        /// embedded.updates_per_env_step side by side). Runs grouped under one label are averaged where
        /// they share a value of it.
        #[arg(long, value_enum, default_value_t = XAxis::EnvSteps)]
        x: XAxis,
        /// The band of a curve of several runs: +-1 std across them, or their range (min to max).
        #[arg(long, value_enum, default_value_t = Band::Std)]
        band: Band,
        /// Draw the curve of this label dashed (an oracle, say); may be given more than once.
        #[arg(long, value_name = "LABEL")]
        dashed: Vec<String>,
    },
    /// How long a run took to reach a bar, and where its time went: every evaluation of eval.csv with the
    /// run's wall-clock at that point (summed over a resumed run's processes), the updates per second so
    /// far and the learner's split (updating, waiting for episodes, evaluating, checkpointing), then the
    /// first evaluation that meets the bar. Reads the run folder only.
    Time {
        /// The run folder (written by `hippo train`).
        run_dir: PathBuf,
        /// The bar: mean evaluation return at least this.
        #[arg(long, allow_hyphen_values = true)]
        min_return: Option<f64>,
        /// The bar: success rate (a fraction, 0 to 1) at least this.
        #[arg(long)]
        min_success: Option<f64>,
        /// The bar, water maze: attempt 2 / attempt 1 over the same episodes (eval.csv's paired2) at most
        /// this.
        #[arg(long)]
        max_paired2: Option<f64>,
        /// The bar counts as met at the first evaluation from which it holds at this many evaluations in
        /// a row (for tasks whose evaluations swing, such as the water maze's ratio early in training).
        #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..))]
        hold: u32,
        /// Also write the joined rows to this CSV file.
        #[arg(long)]
        csv: Option<PathBuf>,
    },
    /// Water maze: the paper's figure 3b. Per agent, bars of the steps to the platform on attempts 1, 2
    /// and 3 relative to attempt 1 over the same episodes (eval.csv's paired2 and paired3), the mean over
    /// seeds with a whisker from the lowest seed to the highest.
    PlotAttempts {
        /// LABEL=FILE.csv, one per seed (eval.csv's layout, `hippo eval --csv`); each file's last row is
        /// read (or its row at --at). Files given the same LABEL are one agent's seeds.
        runs: Vec<String>,
        /// Read each file's evaluation at this many environment steps instead of its last.
        #[arg(long, value_name = "ENV_STEPS")]
        at: Option<u64>,
        /// Output PNG.
        #[arg(long, default_value = "attempts.png")]
        out: PathBuf,
        /// Chart title.
        #[arg(long, default_value = "water maze: steps to the platform, relative to attempt 1")]
        title: String,
    },
    /// Water maze: redraw the episodes of a `hippo eval --trajectories-csv` file, attempt by attempt, with
    /// the hidden platform (the paper's figure 3c-e).
    PlotTrajectories {
        /// The CSV file.
        csv: PathBuf,
        /// Output PNG.
        #[arg(long, default_value = "trajectories.png")]
        out: PathBuf,
        /// Chart title (default: the file's name).
        #[arg(long)]
        title: Option<String>,
    },
}

/// The band around a curve of several runs in `hippo plot`.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum Band {
    /// +-1 standard deviation across the runs.
    Std,
    /// From the lowest run to the highest.
    Range,
}

/// The horizontal axis of `hippo plot`.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum XAxis {
    EnvSteps,
    Updates,
}

/// A column of eval.csv to plot.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum Metric {
    /// Mean evaluation return, with its std over evaluation episodes as the band.
    Return,
    /// Fraction of evaluation episodes meeting the task's success criterion.
    Success,
    /// Water maze: steps to the platform on attempt 2 divided by attempt 1, mean over episodes.
    Attempt2Ratio,
    /// Water maze: the same for attempt 3.
    Attempt3Ratio,
    /// Water maze: mean steps of attempt 2 (over the episodes that completed it) divided by the mean
    /// steps of attempt 1. Unlike the mean of per-episode ratios it is not dominated by the episodes
    /// whose first attempt was short.
    Attempt2OfMeans,
    /// Water maze: the same for attempt 3.
    Attempt3OfMeans,
    /// Water maze: mean steps of attempt 2 divided by the mean steps of attempt 1, both over the
    /// episodes that completed attempt 2 (a searcher without memory scores about 1).
    Attempt2Paired,
    /// Water maze: the same for attempt 3.
    Attempt3Paired,
}

impl Metric {
    /// The metric's value and band of one evaluation, if it is defined there.
    fn of(self, r: &eval::EvalResult) -> Option<(f64, f64)> {
        let v = match self {
            Metric::Return => return Some((r.return_mean, r.return_std)),
            Metric::Success => r.success_rate?,
            Metric::Attempt2Ratio => r.attempt_ratio?[0],
            Metric::Attempt3Ratio => r.attempt_ratio?[1],
            Metric::Attempt2OfMeans => r.attempt_steps?[1] / r.attempt_steps?[0],
            Metric::Attempt3OfMeans => r.attempt_steps?[2] / r.attempt_steps?[0],
            Metric::Attempt2Paired => r.attempt_paired_ratio?[0],
            Metric::Attempt3Paired => r.attempt_paired_ratio?[1],
        };
        v.is_finite().then_some((v, 0.0))
    }

    fn axis(self) -> &'static str {
        match self {
            Metric::Return => "return",
            Metric::Success => "success rate",
            Metric::Attempt2Ratio => "attempt 2 / attempt 1 steps",
            Metric::Attempt3Ratio => "attempt 3 / attempt 1 steps",
            Metric::Attempt2OfMeans => "mean attempt 2 / mean attempt 1 steps",
            Metric::Attempt3OfMeans => "mean attempt 3 / mean attempt 1 steps",
            Metric::Attempt2Paired => "attempt 2 / 1 mean steps, same episodes",
            Metric::Attempt3Paired => "attempt 3 / 1 mean steps, same episodes",
        }
    }
}

/// A closed stdout (`hippo eval ... | head`) ends the process quietly, as it ends other command-line tools,
/// instead of a panic in `println!` (Rust starts programs with SIGPIPE ignored). A socket whose peer has
/// gone raises the signal too, so the one command with connections (`status`) keeps it ignored.
fn end_on_closed_stdout() {
    // SAFETY: restores the default disposition of one signal before any thread starts.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}

fn main() -> Result<()> {
    learner::alloc::keep_freed_memory();
    net::init_tracing();
    let cli = Cli::parse();
    if !matches!(cli.command, Command::Status { .. }) {
        end_on_closed_stdout();
    }
    match cli.command {
        Command::Train { config, overrides, run_dir, resume, device } => {
            let config = TrainConfig::load(&config)?.with_overrides(&overrides)?;
            let run_dir = run_dir.unwrap_or_else(|| {
                PathBuf::from(
                    format!("runs/{}-{:?}-seed{}", config.task.name, config.agent.algorithm, config.run.seed)
                        .to_lowercase(),
                )
            });
            let device = device::select(device).map_err(anyhow::Error::msg)?;
            tracing::info!(run_dir = %run_dir.display(), ?device, task = %config.task.name, algorithm = ?config.agent.algorithm, "training");
            let summary = train::train_until(&config, &run_dir, resume, device, &stop_requested())?;
            println!(
                "trained {} env steps, {} updates, {} episodes in {:.0} s; run folder {}",
                summary.env_steps,
                summary.updates,
                summary.episodes,
                summary.seconds,
                summary.run_dir.display()
            );
            println!("time: {}", summary.time);
            if let Some(e) = summary.final_eval {
                print_eval(&e);
            }
            println!("learning curve: {}", summary.run_dir.join("learning_curve.png").display());
        }
        Command::Eval {
            run_dir,
            episodes,
            checkpoint,
            all_checkpoints,
            csv,
            trajectories,
            trajectories_csv,
            attempts_csv,
            episodes_csv,
            probe,
            frames,
            frame_count,
            test,
        } => {
            let seed_base = if test { eval::TEST_SEED_BASE } else { eval::EVAL_SEED_BASE };
            let config = TrainConfig::load(&run_dir.join("config.toml"))?;
            let ckpt_dir = run_dir.join("checkpoints");
            let ckpts = match checkpoint {
                Some(c) if ckpt_dir.join(&c).is_dir() => vec![ckpt_dir.join(c)],
                Some(c) if c.is_dir() => vec![c],
                Some(c) => {
                    bail!("--checkpoint {}: neither a folder nor a checkpoint in {}", c.display(), ckpt_dir.display())
                }
                None if all_checkpoints => checkpoint::list(&ckpt_dir),
                None => checkpoint::newest_sound(&ckpt_dir).into_iter().collect(),
            };
            if ckpts.is_empty() {
                bail!("no checkpoint in {}", ckpt_dir.display());
            }
            let mut sample = tasks::make(&config.task)?;
            let spec = sample.spec().clone();
            sample.reset_vec(0)?;
            if frames.is_some() && sample.scene().is_none() && spec.frame.is_none() {
                bail!(
                    "--frames draws every task's scene or frame but the water maze's; this run's task is {}",
                    spec.name
                );
            }
            if spec.name != tasks::TaskName::Watermaze {
                if trajectories.is_some() || trajectories_csv.is_some() {
                    bail!("--trajectories draws water-maze episodes; this run's task is {}", spec.name);
                }
                if attempts_csv.is_some() {
                    bail!("--attempts-csv lists water-maze attempts; this run's task is {}", spec.name);
                }
            }
            if probe
                && !matches!(
                    spec.name,
                    tasks::TaskName::Watermaze | tasks::TaskName::Reacher | tasks::TaskName::Gripper
                )
            {
                bail!(
                    "--probe reads the water maze's platform, the reacher's target or the gripper's home; this run's task \
                     is {}",
                    spec.name
                );
            }
            let mut agent = Agent::new(config.agent.clone(), &spec, config.run.seed, tch::Device::Cpu)
                .map_err(anyhow::Error::msg)?;
            // Each row is written as it is measured, so a long evaluation stopped halfway keeps its rows.
            let mut csv_file = match &csv {
                Some(path)
                    if matches!((path.canonicalize(), run_dir.join("eval.csv").canonicalize()),
                                (Ok(a), Ok(b)) if a == b) =>
                {
                    bail!("--csv {}: that is the run's own eval.csv; name another file", path.display())
                }
                Some(path) => {
                    let mut f = std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
                    writeln!(f, "{}", eval::CSV_HEADER).with_context(|| format!("writing {}", path.display()))?;
                    Some((f, path))
                }
                None => None,
            };
            // The last checkpoint's evaluation episodes are kept whole: the attempts, the trajectories and
            // the probe read those same episodes (the trajectories the first six).
            let drawn = trajectories.is_some() || trajectories_csv.is_some();
            let keep = attempts_csv.is_some() || drawn || probe || episodes_csv.is_some();
            let mut last = None;
            for (n, ckpt) in ckpts.iter().enumerate() {
                let state = agent.load_checkpoint(ckpt)?;
                let env_steps = state.run.env_steps;
                let s = Arc::new(agent.snapshot(state.run.snapshot_version));
                println!("checkpoint {} ({} seeds)", ckpt.display(), if test { "test" } else { "evaluation" });
                let wanted = if keep && n + 1 == ckpts.len() { episodes.max(6) } else { episodes };
                let runs = eval::greedy_episodes(tasks::make(&config.task)?, &s, wanted, seed_base)?;
                let result = eval::summarise(&config.task, &runs[..episodes], &s, env_steps);
                print_eval(&result);
                if let Some((f, path)) = &mut csv_file {
                    writeln!(f, "{}", eval::csv_row(&result, eval::CSV_COLUMNS))
                        .and_then(|()| f.flush())
                        .with_context(|| format!("writing {}", path.display()))?;
                }
                last = Some((env_steps, runs));
            }
            if let Some((_, path)) = csv_file {
                println!("wrote {}", path.display());
            }
            if let (Some(path), Some((_, runs))) = (&episodes_csv, last.as_ref()) {
                write_csv(path, eval::EPISODES_CSV_HEADER, eval::episodes_csv_rows(&runs[..episodes]))?;
                println!("episodes {}", path.display());
            }
            if let Some((env_steps, runs)) = last.as_ref().filter(|_| attempts_csv.is_some() || drawn) {
                let paths = eval::watermaze_trajectories(&config.task, runs)?;
                if let Some(path) = &attempts_csv {
                    let rows = eval::attempts_csv_rows(&paths[..episodes.min(paths.len())]);
                    write_csv(path, eval::ATTEMPTS_CSV_HEADER, rows)?;
                    println!("attempts {}", path.display());
                }
                if let Some(png) = trajectories {
                    let title = format!("{}: greedy episodes at {env_steps} env steps", run_dir.display());
                    plot::maze_trajectories(&png, &title, &paths[..6.min(paths.len())])?;
                    println!("trajectories {}", png.display());
                }
                if let Some(path) = trajectories_csv {
                    write_csv(
                        &path,
                        eval::TRAJECTORIES_CSV_HEADER,
                        eval::trajectories_csv_rows(&paths[..6.min(paths.len())]),
                    )?;
                    println!("trajectories {}", path.display());
                }
            }
            if let (Some(png), Some((env_steps, runs))) = (&frames, last.as_ref()) {
                let (episode, info) = runs.first().context("--frames needs at least one --episodes")?;
                let len = episode.rewards.len();
                let n = usize::from(frame_count);
                let steps: Vec<usize> = (0..n).map(|k| (k * len + (n - 1) / 2) / (n - 1)).collect();
                let labels = steps.iter().map(|t| format!("t = {t}"));
                let outcome = match info.success {
                    Some(true) => "success, ",
                    Some(false) => "no success, ",
                    None => "",
                };
                let ret: f32 = episode.rewards.iter().sum();
                let title =
                    format!("{}: greedy episode at {env_steps} env steps ({outcome}return {ret:.1})", spec.name);
                let per_row = if n <= 8 { n } else { n.div_ceil(2) };
                if let Some(shape) = spec.frame {
                    let pixels = eval::episode_frames(&spec, episode, &steps).map_err(anyhow::Error::msg)?;
                    plot::pixel_strip(png, &title, shape, &labels.zip(pixels).collect::<Vec<_>>(), per_row)?;
                } else {
                    let scenes = eval::episode_scenes(&config.task, episode, info.seed, &steps)?;
                    plot::frame_strip(png, &title, &labels.zip(scenes).collect::<Vec<_>>(), per_row)?;
                }
                println!("frames {}", png.display());
            }
            // Last, so a probe that finds too few relocations costs none of the files above.
            if let Some((_, runs)) = last.as_ref().filter(|_| probe) {
                // The agent still holds the last evaluated checkpoint.
                let runs = &runs[..episodes];
                let probe = if spec.name == tasks::TaskName::Watermaze {
                    learner::probe::memory_probe(&config.task, &agent, runs)?
                } else {
                    learner::probe::first_observation_probe(&config.task, &agent, runs)?
                };
                probe.print();
            }
        }
        Command::BenchLearner { config, batch, steps, updates, threads, algorithm, device } => {
            let device = device::select(device).map_err(anyhow::Error::msg)?;
            if threads > 0 {
                tch::set_num_threads(threads);
            }
            let (config, spec, batch) = match config {
                Some(path) => {
                    let train = TrainConfig::load(&path)?;
                    let spec = tasks::make(&train.task)?.spec().clone();
                    println!("config {}: task {}, {} observations per step", path.display(), spec.name, spec.obs_dim);
                    (train.agent, spec, batch.unwrap_or(train.run.batch_episodes))
                }
                None => {
                    let config: learner::agent::AgentConfig =
                        toml::from_str(&format!("algorithm = \"{algorithm}\"")).context("--algorithm")?;
                    (config, cli::bench::pendulum_shaped(steps), batch.unwrap_or(16))
                }
            };
            // The same update both ways, side by side: one pool of threads over each operation in turn,
            // and (with two or more threads, on the CPU) the critic's and the actor's halves at once.
            let serial = cli::bench::learner(config.clone(), &spec, batch, updates, false, device)?;
            serial.print();
            if tch::get_num_threads() >= 2 && device == tch::Device::Cpu {
                println!();
                let split = cli::bench::learner(config, &spec, batch, updates, true, device)?;
                split.print();
                let rate = |b: &cli::bench::LearnerBench| b.updates as f64 / b.total_s;
                println!("\nhalves side by side / one after the other: {:.2}x", rate(&split) / rate(&serial));
            }
        }
        Command::Status { learner, replay, json, tls } => {
            let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
            runtime.block_on(status(&learner, &replay, json, tls.ca()))?;
        }
        Command::Plot { runs, out, title, metric, x, band, dashed } => {
            if runs.is_empty() {
                bail!("give at least one run folder");
            }
            let mut groups: Vec<(String, Vec<Vec<(f64, f64, f64)>>)> = Vec::new();
            for run in &runs {
                let (label, dir) = match run.split_once('=') {
                    Some((l, d)) => (l.to_owned(), PathBuf::from(d)),
                    None => {
                        let p = Path::new(run);
                        let name = if p.is_file() { p.file_stem() } else { p.file_name() };
                        let name = name.map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
                        // results/*/NAME.eval.csv and NAME.checkpoints.csv are labelled NAME.
                        let name = name.trim_end_matches(".eval").trim_end_matches(".checkpoints").to_owned();
                        (name, p.to_path_buf())
                    }
                };
                let csv = if dir.is_file() { dir } else { dir.join("eval.csv") };
                let points: Vec<(f64, f64, f64)> = eval::read_csv(&csv)?
                    .iter()
                    .filter_map(|r| {
                        let at = match x {
                            XAxis::EnvSteps => r.env_steps,
                            XAxis::Updates => r.updates,
                        };
                        metric.of(r).map(|(v, band)| (at as f64, v, band))
                    })
                    .collect();
                match groups.iter_mut().find(|(l, _)| *l == label) {
                    Some((_, runs)) => runs.push(points),
                    None => groups.push((label, vec![points])),
                }
            }
            if let Some(missing) = dashed.iter().find(|d| !groups.iter().any(|(l, _)| l == *d)) {
                bail!("--dashed {missing}: no run has that label");
            }
            let series: Vec<plot::Series> = groups
                .into_iter()
                .map(|(label, runs)| {
                    let dashed = dashed.contains(&label);
                    if runs.len() == 1 {
                        let points = runs.into_iter().next().unwrap_or_default();
                        let points = points.into_iter().map(|(x, m, sd)| (x, m, m - sd, m + sd)).collect();
                        return plot::Series { label, points, dashed };
                    }
                    // The evaluations every run of the group has (a metric can be undefined in some).
                    let points = runs[0]
                        .iter()
                        .filter_map(|&(step, _, _)| {
                            let xs: Option<Vec<f64>> =
                                runs.iter().map(|r| r.iter().find(|p| p.0 == step).map(|p| p.1)).collect();
                            let xs = xs?;
                            let m = xs.iter().sum::<f64>() / xs.len() as f64;
                            let (lo, hi) = match band {
                                Band::Std => {
                                    let sd = (xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / xs.len() as f64).sqrt();
                                    (m - sd, m + sd)
                                }
                                Band::Range => (
                                    xs.iter().copied().fold(f64::MAX, f64::min),
                                    xs.iter().copied().fold(f64::MIN, f64::max),
                                ),
                            };
                            Some((step, m, lo, hi))
                        })
                        .collect();
                    plot::Series { label: format!("{label} ({} seeds)", runs.len()), points, dashed }
                })
                .collect();
            let title = title.unwrap_or_else(|| format!("evaluation {}", metric.axis()));
            let xlabel = match x {
                XAxis::EnvSteps => "environment steps",
                XAxis::Updates => "learner updates",
            };
            plot::curves(&out, &title, xlabel, metric.axis(), &series)?;
            println!("wrote {}", out.display());
        }
        Command::Time { run_dir, min_return, min_success, max_paired2, hold, csv } => {
            let bar = timing::Bar { min_return, min_success, max_paired2 };
            if let Some(s) = min_success
                && !(0.0..=1.0).contains(&s)
            {
                bail!("--min-success is a fraction of episodes, 0 to 1; got {s}");
            }
            let timed = timing::read_run(&run_dir)?;
            if let Some(path) = &csv {
                timing::write_csv(path, &timed)?;
            }
            print!("{}", timing::report(&timed, &bar, hold as usize));
        }
        Command::PlotAttempts { runs, at, out, title } => {
            if runs.is_empty() {
                bail!("give at least one LABEL=FILE.csv");
            }
            let mut agents: Vec<(String, Vec<[f64; 2]>)> = Vec::new();
            for run in &runs {
                let Some((label, file)) = run.split_once('=') else {
                    bail!("{run}: give each file as LABEL=FILE.csv");
                };
                let rows = eval::read_csv(Path::new(file))?;
                let last = match at {
                    Some(steps) => rows.iter().find(|r| r.env_steps == steps),
                    None => rows.last(),
                };
                let last = last.with_context(|| match at {
                    Some(steps) => format!("{file}: no evaluation at {steps} env steps"),
                    None => format!("{file}: no evaluation in it"),
                })?;
                let paired = last.attempt_paired_ratio.with_context(|| {
                    format!("{file}: its last row has no attempt 2 / 1 over the same episodes (not a water-maze run?)")
                })?;
                match agents.iter_mut().find(|(l, _)| l == label) {
                    Some((_, seeds)) => seeds.push(paired),
                    None => agents.push((label.to_owned(), vec![paired])),
                }
            }
            plot::attempt_bars(&out, &title, &agents)?;
            for (label, seeds) in &agents {
                let show = |j: usize| seeds.iter().map(|s| format!("{:.2}", s[j])).collect::<Vec<_>>().join(" ");
                println!("{label}: attempt 2 / 1 {}; attempt 3 / 1 {}", show(0), show(1));
            }
            println!("wrote {}", out.display());
        }
        Command::PlotTrajectories { csv, out, title } => {
            let paths = eval::read_trajectories_csv(&csv)?;
            if paths.is_empty() {
                bail!("{}: no episode in it", csv.display());
            }
            let title = title.unwrap_or_else(|| csv.display().to_string());
            plot::maze_trajectories(&out, &title, &paths[..6.min(paths.len())])?;
            println!("wrote {}", out.display());
        }
    }
    Ok(())
}

/// A token that a background thread cancels on the first Ctrl-C or SIGTERM (what `docker stop` and a
/// scheduler's kill send), so training can checkpoint and stop; a second one exits at once.
fn stop_requested() -> net::CancellationToken {
    let token = net::CancellationToken::new();
    let cancel = token.clone();
    std::thread::spawn(move || {
        let Ok(runtime) = tokio::runtime::Builder::new_current_thread().enable_all().build() else { return };
        runtime.block_on(async {
            net::stop_signal().await;
            cancel.cancel();
            eprintln!("hippo: stopping after the next episode (evaluation and checkpoint); again to quit now");
            net::stop_signal().await;
            std::process::exit(130);
        });
    });
    token
}

/// Writes `header` and `rows` to `path`, one line each.
fn write_csv(path: &std::path::Path, header: &str, rows: Vec<String>) -> Result<()> {
    let text = std::iter::once(header.to_string()).chain(rows).collect::<Vec<_>>().join("\n") + "\n";
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

fn print_eval(e: &eval::EvalResult) {
    println!(
        "evaluation over {} episodes at {} env steps: return {:.1} +- {:.1}",
        e.episodes, e.env_steps, e.return_mean, e.return_std
    );
    if let Some(s) = e.success_rate {
        println!("  success rate {:.2}", s);
    }
    if let (Some(a), Some(r)) = (e.attempt_steps, e.attempt_ratio) {
        println!("  steps to the platform: attempt 1 {:.1}, 2 {:.1}, 3 {:.1}", a[0], a[1], a[2]);
        println!("  attempt 2 / 1, 3 / 1: mean of per-episode ratios     {:.2}, {:.2}", r[0], r[1]);
        println!("                        ratio of the mean steps         {:.2}, {:.2}", a[1] / a[0], a[2] / a[0]);
    }
    if let Some(p) = e.attempt_paired_ratio {
        println!("                        the same over the same episodes {:.2}, {:.2}", p[0], p[1]);
    }
    if let Some(n) = e.attempt_reached {
        println!("  episodes that reached attempt 1: {}, 2: {}, 3: {}", n[0], n[1], n[2]);
    }
}

async fn status(learner: &str, replay: &str, json: bool, tls_ca: Option<&Path>) -> Result<()> {
    use proto::v1::learner_client::LearnerClient;
    use proto::v1::replay_client::ReplayClient;
    use proto::v1::{EvalResultsRequest, InfoRequest, PolicyRequest, StatusRequest};
    let connect = |url: &str| {
        let url = url.to_owned();
        async move {
            net::endpoint(&url, tls_ca)
                .map_err(anyhow::Error::msg)?
                .connect()
                .await
                .with_context(|| format!("cannot reach {url}"))
        }
    };
    let mut lc = LearnerClient::new(connect(learner).await?).max_decoding_message_size(256 << 20);
    let st = lc.status(StatusRequest {}).await.context("learner Status")?.into_inner();
    let policy = lc.get_policy(PolicyRequest { min_version: 0 }).await.context("learner GetPolicy")?.into_inner();
    let evals = lc.eval_results(EvalResultsRequest {}).await.context("learner EvalResults")?.into_inner().results;
    let params: usize = policy.tensors.iter().map(|t| t.data.len()).sum();
    let info = if replay.is_empty() {
        None
    } else {
        let mut rc = ReplayClient::new(connect(replay).await?);
        Some(rc.info(InfoRequest::default()).await.context("replay Info")?.into_inner())
    };
    let last = evals.last();
    if json {
        let value = serde_json::json!({
            "learner": {
                "algorithm": st.algorithm, "task": st.task, "updates": st.updates,
                "snapshot_version": st.snapshot_version, "sampled_steps": st.sampled_steps,
                "critic_loss": st.critic_loss, "actor_loss": st.actor_loss,
                "updates_per_second": st.updates_per_second, "last_checkpoint_updates": st.last_checkpoint_updates,
                "policy_parameters": params, "evaluations": evals.len(),
                "last_eval": last.map(|e| serde_json::json!({
                    "updates": e.updates, "env_steps": e.env_steps, "return_mean": e.return_mean,
                    "return_std": e.return_std, "success_rate": e.success_rate,
                })),
            },
            "replay": info.as_ref().map(|i| serde_json::json!({
                "episodes": i.episodes, "steps": i.steps, "capacity_steps": i.capacity_steps,
                "inserted_episodes": i.inserted_episodes, "inserted_steps": i.inserted_steps,
                "sampled_batches": i.sampled_batches, "actor_ids": i.actor_ids,
                "damaged_records": i.damaged_records, "damaged_bytes": i.damaged_bytes,
                "resends_stored_once": i.resends_stored_once,
                "refused": { "shape": i.refused_shape, "values": i.refused_values, "token": i.refused_token,
                             "size": i.refused_size },
                "damaged_keys": i.damaged_keys.iter().map(|k| [k.actor_id, k.seq]).collect::<Vec<_>>(),
            })),
        });
        println!("{value}");
        return Ok(());
    }
    println!("learner   {learner}");
    println!(
        "  {} on {}: {} updates ({:.1}/s), snapshot v{} ({params} parameters), last checkpoint at {} updates",
        st.algorithm, st.task, st.updates, st.updates_per_second, st.snapshot_version, st.last_checkpoint_updates
    );
    println!("  losses: critic {:.4}, actor {:.4}; {} steps sampled", st.critic_loss, st.actor_loss, st.sampled_steps);
    match last {
        Some(e) => println!(
            "  newest of {} evaluations: return {:.1} +- {:.1} over {} episodes at {} updates, {} env steps",
            evals.len(),
            e.return_mean,
            e.return_std,
            e.episodes,
            e.updates,
            e.env_steps
        ),
        None => println!("  no evaluation yet"),
    }
    if let Some(i) = info {
        println!("replay    {replay}");
        println!(
            "  {} episodes, {} / {} steps; {} episodes inserted, {} batches sampled; {} actors",
            i.episodes,
            i.steps,
            i.capacity_steps,
            i.inserted_episodes,
            i.sampled_batches,
            i.actor_ids.len()
        );
        println!(
            "  {} resends stored once; refused: {} for their shape, {} for values, {} for the token, {} for size",
            i.resends_stored_once, i.refused_shape, i.refused_values, i.refused_token, i.refused_size
        );
        if i.damaged_records > 0 {
            let keys: Vec<String> = i.damaged_keys.iter().map(|k| format!("{}/{}", k.actor_id, k.seq)).collect();
            println!(
                "  its start found {} damaged records ({} bytes) in the log, moved to side files; episodes lost: {}",
                i.damaged_records,
                i.damaged_bytes,
                if keys.is_empty() { "none readable".to_owned() } else { keys.join(" ") }
            );
        }
    }
    Ok(())
}
