//! `hippo eval`: a run's checkpoints on greedy episodes, and the reports drawn from the last one's
//! episodes (episodes, attempts and trajectories CSVs, trajectory and frame pictures, the memory probe).

use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context, Result, bail};
use contract::Episode;
use learner::agent::Agent;
use learner::config::TrainConfig;
use learner::{checkpoint, eval, plot, reports};
use policy::rollout::EpisodeInfo;

use super::print_eval;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The run folder.
    pub run_dir: PathBuf,
    /// Evaluation episodes.
    #[arg(long, default_value_t = 100)]
    pub episodes: usize,
    /// Evaluate this checkpoint instead of the newest: a folder, or its name under RUN_DIR/checkpoints
    /// (they are named by learner updates, e.g. ckpt-0000004980).
    #[arg(long, conflicts_with = "all_checkpoints")]
    pub checkpoint: Option<PathBuf>,
    /// Evaluate every checkpoint the run kept, oldest first.
    #[arg(long)]
    pub all_checkpoints: bool,
    /// Also write the results to this CSV file (eval.csv's columns).
    #[arg(long)]
    pub csv: Option<PathBuf>,
    /// Water maze: also draw the first six evaluation episodes' paths, attempt by attempt, with the
    /// hidden platform, into this PNG (the paper's figure 3c-e). With --all-checkpoints: the newest
    /// checkpoint's episodes.
    #[arg(long)]
    pub trajectories: Option<PathBuf>,
    /// Water maze: also write the same six episodes' paths to this CSV (one row per position:
    /// episode, seed, the platform's centre, attempt, step, x, y), which `hippo plot-trajectories`
    /// redraws without the checkpoint.
    #[arg(long)]
    pub trajectories_csv: Option<PathBuf>,
    /// Water maze: also write one CSV row per attempt of each of the --episodes evaluation episodes:
    /// episode, seed, the platform's centre, attempt, start x and y, start distance to the platform's
    /// edge, the fewest steps a straight path needs, steps to the platform (empty where the episode
    /// ended first), the position 3 steps on,
    /// and the heading error (degrees between that displacement and the platform's direction).
    /// `python3 scripts/watermaze_attempts.py FILE` summarises it. With --all-checkpoints: the newest
    /// checkpoint's episodes.
    #[arg(long)]
    pub attempts_csv: Option<PathBuf>,
    /// Also write one CSV row per evaluation episode (of the newest checkpoint with
    /// --all-checkpoints): episode, seed, steps, return, success (empty where the task has none) and
    /// the last step's reward. For the reacher and the pixel reacher that is minus the distance to the
    /// target at the end, which tells a reach that ends just outside the success radius from one that
    /// goes elsewhere; for the gripper it is minus the payload's distance from home and half the
    /// hand's from the payload, plus 0.1 while the payload is held.
    #[arg(long)]
    pub episodes_csv: Option<PathBuf>,
    /// Also write one CSV row per step of each evaluation episode (of the newest checkpoint with
    /// --all-checkpoints): episode, seed, step, the observation's features (obs0, obs1, ...), the
    /// action the policy took (action0, ...) and the reward, each value exactly as the episode holds it.
    /// A policy exported elsewhere (hippo.torch.load_policy) can be held to these actions.
    #[arg(long)]
    pub steps_csv: Option<PathBuf>,
    /// Water maze, reacher and gripper: also run the memory probe on the --episodes evaluation episodes
    /// (at least 20). It reads what the task hides linearly from the actor's and the critics' trunk
    /// features (fitted on half the episodes, tested on the other half), and prints R² and the error in
    /// metres beside the observation alone (no memory). The water maze: the platform's centre 0, 5 and
    /// 10 steps after each relocation, before the platform is found again, beside a perfect memory of
    /// the first find. The reacher and the gripper: the target (the home) that only the first
    /// observation shows, at steps 1, T/4, T/2 and T-1; for the reacher beside where the fingertip is.
    /// With --all-checkpoints: the newest checkpoint.
    #[arg(long)]
    pub probe: bool,
    /// Reacher and gripper: also draw --frame-count pictures of the first evaluation episode, evenly
    /// spaced from the start to the last step, side by side into this PNG (the paper's figure 2c-d):
    /// the arm, the goal as a disc of the success radius (pale while the agent cannot see it), the
    /// payload. Pixel tasks: the frames the agent saw at those steps. With --all-checkpoints: the
    /// newest checkpoint's episode.
    #[arg(long)]
    pub frames: Option<PathBuf>,
    /// Pictures in the --frames strip (2 to 16).
    #[arg(long, default_value_t = 8, value_parser = clap::value_parser!(u8).range(2..=16))]
    pub frame_count: u8,
    /// Evaluate on the held-out test seeds (2^63 + 2^62 + i) instead of the seeds of the evaluations
    /// during training (2^63 + i). No training-time evaluation, and so no choice of recipe, ever saw
    /// these episodes: the figures held to a bar come from them.
    #[arg(long)]
    pub test: bool,
}

/// One checkpoint's evaluation episodes, with what the rollout recorded of each.
type Runs = [(Episode, EpisodeInfo)];

pub fn run(args: Args) -> Result<()> {
    let seed_base = if args.test { eval::TEST_SEED_BASE } else { eval::EVAL_SEED_BASE };
    let config = TrainConfig::load(&args.run_dir.join("config.toml"))?;
    let task = config.task("hippo eval")?;
    let ckpts = checkpoints(&args.run_dir, args.checkpoint.clone(), args.all_checkpoints)?;
    let mut sample = tasks::make(task)?;
    let spec = sample.spec().clone();
    sample.reset_vec(0)?;
    check_task(&args, &spec, sample.as_ref())?;
    let mut agent =
        Agent::new(config.agent.clone(), &spec, config.run.seed, tch::Device::Cpu).map_err(anyhow::Error::msg)?;
    // Each row is written as it is measured, so a long evaluation stopped halfway keeps its rows.
    let mut csv_file = create_csv(args.csv.as_deref(), &args.run_dir)?;
    // The last checkpoint's evaluation episodes are kept whole: the attempts, the trajectories and
    // the probe read those same episodes (the trajectories the first six).
    let drawn = args.trajectories.is_some() || args.trajectories_csv.is_some();
    let keep =
        args.attempts_csv.is_some() || drawn || args.probe || args.episodes_csv.is_some() || args.steps_csv.is_some();
    let episodes = args.episodes;
    let mut last = None;
    for (n, ckpt) in ckpts.iter().enumerate() {
        let state = agent.load_checkpoint(ckpt)?;
        let env_steps = state.run.env_steps;
        let s = Arc::new(agent.snapshot(state.run.snapshot_version));
        println!("checkpoint {} ({} seeds)", ckpt.display(), if args.test { "test" } else { "evaluation" });
        let wanted = if keep && n + 1 == ckpts.len() { episodes.max(6) } else { episodes };
        let runs = eval::greedy_episodes(tasks::make(task)?, &s, wanted, seed_base)?;
        let result = eval::summarise(task, &runs[..episodes], &s, env_steps);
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
    // Every checkpoint was evaluated (there is at least one); the reports read the last one's episodes.
    let Some((env_steps, runs)) = last else { return Ok(()) };
    if let Some(path) = &args.episodes_csv {
        write_csv(path, reports::EPISODES_CSV_HEADER, reports::episodes_csv_rows(&runs[..episodes]))?;
        println!("episodes {}", path.display());
    }
    if let Some(path) = &args.steps_csv {
        write_csv(
            path,
            &reports::steps_csv_header(spec.obs_dim, spec.act_dim),
            reports::steps_csv_rows(&runs[..episodes]),
        )?;
        println!("steps {}", path.display());
    }
    if args.attempts_csv.is_some() || drawn {
        watermaze_reports(&args, &config, env_steps, &runs)?;
    }
    if let Some(png) = &args.frames {
        frame_strip(png, args.frame_count, &spec, &config, env_steps, &runs)?;
    }
    // Last, so a probe that finds too few relocations costs none of the files above.
    if args.probe {
        // The agent still holds the last evaluated checkpoint.
        let runs = &runs[..episodes];
        let probe = if spec.name == tasks::TaskName::Watermaze {
            learner::probe::memory_probe(task, &agent, runs)?
        } else {
            learner::probe::first_observation_probe(task, &agent, runs)?
        };
        probe.print();
    }
    Ok(())
}

/// The checkpoints to evaluate, oldest first: `--checkpoint`'s, every one with `--all-checkpoints`, or
/// the newest sound one.
fn checkpoints(run_dir: &Path, checkpoint: Option<PathBuf>, all_checkpoints: bool) -> Result<Vec<PathBuf>> {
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
    Ok(ckpts)
}

/// Refuses the reports that the run's task cannot give, before any checkpoint is evaluated.
fn check_task(args: &Args, spec: &tasks::TaskSpec, sample: &dyn tasks::Task) -> Result<()> {
    if args.frames.is_some() && sample.scene().is_none() && spec.frame.is_none() {
        bail!("--frames draws every task's scene or frame but the water maze's; this run's task is {}", spec.name);
    }
    if spec.name != tasks::TaskName::Watermaze {
        if args.trajectories.is_some() || args.trajectories_csv.is_some() {
            bail!("--trajectories draws water-maze episodes; this run's task is {}", spec.name);
        }
        if args.attempts_csv.is_some() {
            bail!("--attempts-csv lists water-maze attempts; this run's task is {}", spec.name);
        }
    }
    if args.probe
        && !matches!(spec.name, tasks::TaskName::Watermaze | tasks::TaskName::Reacher | tasks::TaskName::Gripper)
    {
        bail!(
            "--probe reads the water maze's platform, the reacher's target or the gripper's home; this run's task \
             is {}",
            spec.name
        );
    }
    Ok(())
}

/// `--csv`'s file with eval.csv's header written, and its path; never the run's own eval.csv.
fn create_csv<'a>(csv: Option<&'a Path>, run_dir: &Path) -> Result<Option<(File, &'a Path)>> {
    Ok(match csv {
        Some(path)
            if matches!((path.canonicalize(), run_dir.join("eval.csv").canonicalize()),
                        (Ok(a), Ok(b)) if a == b) =>
        {
            bail!("--csv {}: that is the run's own eval.csv; name another file", path.display())
        }
        Some(path) => {
            let mut f = File::create(path).with_context(|| format!("creating {}", path.display()))?;
            writeln!(f, "{}", eval::CSV_HEADER).with_context(|| format!("writing {}", path.display()))?;
            Some((f, path))
        }
        None => None,
    })
}

/// The water maze's reports on the last checkpoint's episodes: `--attempts-csv` (of the --episodes),
/// `--trajectories` and `--trajectories-csv` (of the first six).
fn watermaze_reports(args: &Args, config: &TrainConfig, env_steps: u64, runs: &Runs) -> Result<()> {
    let paths = reports::watermaze_trajectories(config.task("hippo eval")?, runs)?;
    if let Some(path) = &args.attempts_csv {
        let rows = reports::attempts_csv_rows(&paths[..args.episodes.min(paths.len())]);
        write_csv(path, reports::ATTEMPTS_CSV_HEADER, rows)?;
        println!("attempts {}", path.display());
    }
    if let Some(png) = &args.trajectories {
        let title = format!("{}: greedy episodes at {env_steps} env steps", args.run_dir.display());
        plot::maze_trajectories(png, &title, &paths[..6.min(paths.len())])?;
        println!("trajectories {}", png.display());
    }
    if let Some(path) = &args.trajectories_csv {
        write_csv(
            path,
            reports::TRAJECTORIES_CSV_HEADER,
            reports::trajectories_csv_rows(&paths[..6.min(paths.len())]),
        )?;
        println!("trajectories {}", path.display());
    }
    Ok(())
}

/// `--frames`: `frame_count` pictures of the first episode, evenly spaced from its start to its last
/// step, side by side: the task's scenes, or a pixel task's frames.
fn frame_strip(
    png: &Path,
    frame_count: u8,
    spec: &tasks::TaskSpec,
    config: &TrainConfig,
    env_steps: u64,
    runs: &Runs,
) -> Result<()> {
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
    let title = format!("{}: greedy episode at {env_steps} env steps ({outcome}return {ret:.1})", spec.name);
    let per_row = if n <= 8 { n } else { n.div_ceil(2) };
    if let Some(shape) = spec.frame {
        let pixels = reports::episode_frames(spec, episode, &steps).map_err(anyhow::Error::msg)?;
        plot::pixel_strip(png, &title, shape, &labels.zip(pixels).collect::<Vec<_>>(), per_row)?;
    } else {
        let scenes = reports::episode_scenes(config.task("hippo eval")?, episode, info.seed, &steps)?;
        plot::frame_strip(png, &title, &labels.zip(scenes).collect::<Vec<_>>(), per_row)?;
    }
    println!("frames {}", png.display());
    Ok(())
}

/// Writes `header` and `rows` to `path`, one line each.
fn write_csv(path: &Path, header: &str, rows: Vec<String>) -> Result<()> {
    let text = std::iter::once(header.to_string()).chain(rows).collect::<Vec<_>>().join("\n") + "\n";
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}
