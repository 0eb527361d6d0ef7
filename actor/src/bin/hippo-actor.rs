//! `hippo-actor`: the task suite from the command line.

use std::path::PathBuf;
use std::time::Duration;

use actor::bench;
use anyhow::{Context, Result, bail};
use clap::{Args, Parser, Subcommand};
use tasks::rng::SplitMix64;
use tasks::scripted::{self, episode_return, random_action};
use tasks::{self, TaskConfig, TaskName};

#[derive(Debug, Parser)]
#[command(name = "hippo-actor", version, about = "hippo's task suite: list, demonstrate and benchmark the tasks")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// List the tasks with their observation and action sizes and horizons.
    Tasks,
    /// Run scripted controllers (on the full variant) and random actions on each task and print returns.
    Demo {
        #[command(flatten)]
        select: Select,
        /// Episodes per task and policy.
        #[arg(long, default_value_t = 10)]
        episodes: u64,
    },
    /// Print one episode of a task as JSON lines, for checking another implementation against this one:
    /// first `{"seed": S, "obs": [...]}` (the reset), then per step `{"action": [...], "obs": [...],
    /// "reward": R, "terminated": B, "truncated": B}`. Actions are uniform in [-1, 1] from SplitMix64 of
    /// --action-seed, the same stream `demo`'s random policy uses.
    Trace {
        /// Task name.
        #[arg(long)]
        task: String,
        /// The `full` oracle variant.
        #[arg(long)]
        full: bool,
        /// Side of the pixel tasks' frame.
        #[arg(long, default_value_t = 32)]
        frame_size: u32,
        /// The episode's seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// The seed of the random actions.
        #[arg(long, default_value_t = 0)]
        action_seed: u64,
    },
    /// Run as a distributed actor: step the task with the learner's newest snapshot and stream every
    /// finished episode to the replay server (resending unacknowledged ones after reconnecting).
    Run(RunFlags),
    /// Steps per second of one actor thread — task steps plus the LSTM-64 policy step — with 1 and with
    /// many task instances batched, next to the bare task step rate, on one core.
    BenchActor {
        /// Task name.
        #[arg(long, default_value = "pendulum")]
        task: String,
        /// Instance counts to measure.
        #[arg(long, value_delimiter = ',', default_value = "1,4,16,64")]
        envs: Vec<usize>,
        /// Seconds per row.
        #[arg(long, default_value_t = 2.0)]
        seconds: f64,
    },
    /// Microseconds per plain-Rust policy step (the actors' forward pass), per recurrent core.
    BenchPolicy {
        /// Seconds per row.
        #[arg(long, default_value_t = 1.0)]
        seconds: f64,
    },
    /// Environment steps per second with random actions, one core, next to the bare MuJoCo step rate.
    Bench {
        #[command(flatten)]
        select: Select,
        /// Seconds to spend on each task.
        #[arg(long, default_value_t = 1.0)]
        seconds: f64,
    },
}

/// Which tasks to run: all by default, or one by name or from a config file's `[task]` table.
#[derive(Debug, Args)]
struct Select {
    /// A task name (pendulum, cartpole, reacher, gripper, watermaze, pixel-pendulum, pixel-reacher).
    #[arg(long, conflicts_with = "config")]
    task: Option<String>,
    /// A TOML file with the task config (fields: name, full, frame_size).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Use the `full` oracle variant (where the command lets you choose).
    #[arg(long)]
    full: bool,
}

impl Select {
    fn configs(&self) -> Result<Vec<TaskConfig>> {
        if let Some(path) = &self.config {
            let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
            let config = TaskConfig::from_toml(&text).with_context(|| format!("in {}", path.display()))?;
            return Ok(vec![config]);
        }
        if let Some(name) = &self.task {
            let name: TaskName = name.parse()?;
            return Ok(vec![TaskConfig::new(name).full(self.full)]);
        }
        Ok(TaskName::ALL.iter().map(|&n| TaskConfig::new(n).full(self.full)).collect())
    }
}

/// The flags of `hippo-actor run`; with their `HIPPO_*` variables they override the --config file.
#[derive(Debug, clap::Args, serde::Serialize)]
struct RunFlags {
    /// A TOML actor config (task, actor_id, replay, learner, token, noise, seed, ...).
    #[arg(long)]
    #[serde(skip)]
    config: Option<PathBuf>,
    /// Task name when no config file is given (HIPPO_TASK).
    #[arg(long, env = "HIPPO_TASK")]
    #[serde(skip)]
    task: Option<String>,
    /// Use the full oracle variant (HIPPO_FULL).
    #[arg(long, env = "HIPPO_FULL")]
    #[serde(skip)]
    full: bool,
    /// This actor's id (HIPPO_ACTOR_ID). Without one, a random id per process start; with one, the
    /// actor asks replay where that id's numbering stopped.
    #[arg(long, env = "HIPPO_ACTOR_ID")]
    #[serde(skip_serializing_if = "Option::is_none")]
    actor_id: Option<u64>,
    /// Replay server URL (HIPPO_REPLAY_URL).
    #[arg(long, env = "HIPPO_REPLAY_URL")]
    #[serde(skip_serializing_if = "Option::is_none")]
    replay: Option<String>,
    /// Episode transport: grpc (any host) or ipc (iceoryx2, same host as replay).
    #[arg(long, value_enum, env = "HIPPO_TRANSPORT")]
    #[serde(skip_serializing_if = "Option::is_none")]
    transport: Option<actor::process::Transport>,
    /// The iceoryx2 service name for --transport ipc (HIPPO_IPC_SERVICE).
    #[arg(long, env = "HIPPO_IPC_SERVICE")]
    #[serde(skip_serializing_if = "Option::is_none")]
    ipc_service: Option<String>,
    /// Learner URL for policy snapshots (HIPPO_LEARNER_URL).
    #[arg(long, env = "HIPPO_LEARNER_URL")]
    #[serde(skip_serializing_if = "Option::is_none")]
    learner: Option<String>,
    /// The shared write token (HIPPO_TOKEN).
    #[arg(long, env = "HIPPO_TOKEN", hide_env_values = true)]
    #[serde(skip_serializing_if = "Option::is_none")]
    token: Option<String>,
    /// Seed of the episodes and the noise.
    #[arg(long)]
    #[serde(skip_serializing_if = "Option::is_none")]
    seed: Option<u64>,
    /// Random-action episodes before the policy acts.
    #[arg(long)]
    #[serde(skip_serializing_if = "Option::is_none")]
    warmup_episodes: Option<u64>,
    /// Stop after this many episodes (0: run until stopped; with --envs, rounded up to whole batches).
    #[arg(long)]
    #[serde(skip_serializing_if = "Option::is_none")]
    max_episodes: Option<u64>,
    #[command(flatten)]
    #[serde(flatten)]
    tls: net::flags::ClientTls,
    /// Append every acknowledgement to this file as a line `actor_id seq`, or, if it is a directory, to
    /// `acks-<actor_id>.log` in it (HIPPO_ACK_LOG); `hippo-replay audit` checks replay's log against them.
    #[arg(long, env = "HIPPO_ACK_LOG")]
    #[serde(skip_serializing_if = "Option::is_none")]
    ack_log: Option<PathBuf>,
    /// Task instances stepped side by side with one batched policy forward pass (HIPPO_ENVS).
    #[arg(long, env = "HIPPO_ENVS")]
    #[serde(skip_serializing_if = "Option::is_none")]
    envs: Option<usize>,
}

/// `hippo-actor trace`: one episode as JSON lines on stdout (Rust's float formatting is the shortest text
/// that reads back to the same f32).
fn trace(config: &TaskConfig, seed: u64, action_seed: u64) -> Result<()> {
    use std::io::Write;
    fn list(v: &[f32]) -> String {
        let items: Vec<String> = v.iter().map(|x| format!("{x:?}")).collect();
        format!("[{}]", items.join(","))
    }
    let mut task = tasks::make(config)?;
    let spec = task.spec().clone();
    let mut out = std::io::BufWriter::new(std::io::stdout().lock());
    let mut obs = vec![0.0; spec.obs_dim];
    task.reset(seed, &mut obs)?;
    writeln!(out, "{{\"seed\":{seed},\"obs\":{}}}", list(&obs))?;
    let mut rng = SplitMix64::new(action_seed);
    let mut action = vec![0.0; spec.act_dim];
    loop {
        random_action(&mut rng, &mut action);
        let step = task.step(&action, &mut obs)?;
        writeln!(
            out,
            "{{\"action\":{},\"obs\":{},\"reward\":{:?},\"terminated\":{},\"truncated\":{}}}",
            list(&action),
            list(&obs),
            step.reward,
            step.terminated,
            step.truncated
        )?;
        if step.terminated || step.truncated {
            break;
        }
    }
    out.flush()?;
    Ok(())
}

fn main() -> Result<()> {
    net::init_tracing();
    let cli = Cli::parse();
    match cli.command {
        Command::Run(flags) => {
            if flags.config.is_none() && flags.task.is_none() {
                anyhow::bail!("give --task or --config");
            }
            let mut layer = toml::Table::try_from(&flags).context("reading the flags")?;
            if let Some(name) = &flags.task {
                let name: TaskName = name.parse()?;
                layer.insert("task".into(), toml::toml! { name = (name.to_string()) full = (flags.full) }.into());
            } else if flags.full {
                layer.insert("task".into(), toml::toml! { full = true }.into());
            }
            let cfg: actor::process::ActorConfig =
                net::settings::layered(flags.config.as_deref(), &layer).map_err(anyhow::Error::msg)?;
            cfg.task.validate()?;
            let runtime = tokio::runtime::Runtime::new()?;
            runtime.block_on(async move {
                let stop = net::CancellationToken::new();
                net::cancel_on_signal(&stop, "the actor stops; episodes replay has not acknowledged are not kept");
                actor::process::run(cfg, stop).await.map(|_| ())
            })?;
        }
        Command::Tasks => {
            println!("{:<16} {:>8} {:>8} {:>8} {:>8} {:>9}", "task", "obs", "obs full", "actions", "horizon", "dt (s)");
            for name in TaskName::ALL {
                let partial = tasks::make(&TaskConfig::new(name))?;
                let full = tasks::make(&TaskConfig::new(name).full(true))?;
                let s = partial.spec();
                println!(
                    "{:<16} {:>8} {:>8} {:>8} {:>8} {:>9}",
                    name.as_str(),
                    s.obs_dim,
                    full.spec().obs_dim,
                    s.act_dim,
                    s.horizon,
                    s.control_dt
                );
            }
        }
        Command::Trace { task, full, frame_size, seed, action_seed } => {
            trace(&TaskConfig { name: task, full, frame_size }, seed, action_seed)?;
        }
        Command::Demo { select, episodes } => {
            println!(
                "mean return over {episodes} episodes (seeds 0..{episodes}); scripted controllers read the full variant"
            );
            println!("{:<16} {:>14} {:>14} {:>16}", "task", "random", "scripted", "scripted success");
            for config in select.configs()? {
                let name = config.validate()?;
                let mut task = tasks::make(&config)?;
                let mut rng = SplitMix64::new(0);
                let mut random = 0.0;
                for seed in 0..episodes {
                    random += episode_return(task.as_mut(), seed, |_, a| random_action(&mut rng, a))?;
                }
                let (scripted, success) = match scripted::controller(name) {
                    Some(controller) => {
                        let mut full = tasks::make(&config.clone().full(true))?;
                        let (mut total, mut wins) = (0.0, 0);
                        for seed in 0..episodes {
                            total += episode_return(full.as_mut(), seed, controller)?;
                            wins += u64::from(full.success() == Some(true));
                        }
                        (format!("{:.1}", total / episodes as f64), format!("{wins}/{episodes}"))
                    }
                    None => ("-".into(), "-".into()),
                };
                println!("{:<16} {:>14.1} {:>14} {:>16}", name.as_str(), random / episodes as f64, scripted, success);
            }
        }
        Command::BenchPolicy { seconds } => {
            use contract::{Architecture, ConvLayer, CoreKind, OutputKind};
            if !(seconds.is_finite() && seconds > 0.0) {
                bail!("--seconds must be a positive number, got {seconds}");
            }
            println!("machine: {}", policy::bench::machine());
            println!("one thread; pendulum-shaped actor (obs 2, act 1), embeddings 32/8, head 128x128");
            println!("{:<40} {:>12}", "network", "us/step");
            let base = Architecture {
                obs_dim: 2,
                act_dim: 1,
                frame: None,
                conv: vec![],
                obs_embed: 32,
                act_embed: 8,
                core: CoreKind::Lstm,
                hidden: 64,
                head: vec![128, 128],
                output: OutputKind::Deterministic,
                skip: false,
            };
            let budget = Duration::from_secs_f64(seconds);
            for (label, core) in [
                ("LSTM-64", CoreKind::Lstm),
                ("GRU-64", CoreKind::Gru),
                ("RNN-64 (tanh)", CoreKind::Rnn),
                ("MLP (DDPG)", CoreKind::None),
            ] {
                let act_embed = if core == CoreKind::None { 0 } else { 8 };
                let us = bench::policy_step(Architecture { core, act_embed, ..base.clone() }, budget)?;
                println!("{label:<40} {us:>12.2}");
            }
            let pixel = Architecture {
                obs_dim: 32 * 32,
                frame: Some(tasks::FrameShape { height: 32, width: 32 }),
                conv: vec![
                    ConvLayer { channels: 16, kernel: 5, stride: 2 },
                    ConvLayer { channels: 32, kernel: 5, stride: 2 },
                ],
                ..base.clone()
            };
            let us = bench::policy_step(pixel, budget)?;
            println!("{:<40} {us:>12.2}", "conv 32x32 + LSTM-64");
        }
        Command::BenchActor { task, envs, seconds } => {
            if !(seconds.is_finite() && seconds > 0.0) {
                bail!("--seconds must be a positive number, got {seconds}");
            }
            if cfg!(debug_assertions) {
                eprintln!("warning: this is a debug build; run `./hippo bench-actor` for release figures");
            }
            let config = TaskConfig::new(task.parse()?);
            let budget = Duration::from_secs_f64(seconds);
            println!("machine: {}", policy::bench::machine());
            println!(
                "one thread; {task} with an LSTM-64 snapshot (embeddings 32/8, head 128x128), Gaussian noise, {seconds} s per row"
            );
            let bare = bench::task(&config, budget)?;
            println!("{:<36} {:>14} {:>12}", "", "steps/s", "vs bare task");
            println!(
                "{:<36} {:>14.0} {:>12}",
                format!("bare {task} step (random actions)"),
                bare.steps_per_second(),
                "1.00"
            );
            for n in envs {
                let row = bench::actor(&config, n, budget)?;
                println!(
                    "{:<36} {:>14.0} {:>11.2}x",
                    row.label,
                    row.steps_per_second(),
                    row.steps_per_second() / bare.steps_per_second()
                );
            }
        }
        Command::Bench { select, seconds } => {
            if !(seconds.is_finite() && seconds > 0.0) {
                bail!("--seconds must be a positive number, got {seconds}");
            }
            if cfg!(debug_assertions) {
                eprintln!("warning: this is a debug build; run `./hippo bench` for release figures");
            }
            let budget = Duration::from_secs_f64(seconds);
            println!("machine: {}", policy::bench::machine());
            println!("one thread, random actions, {seconds} s per row");
            let bare = bench::bare_mujoco_pendulum(budget)?;
            println!("{:<36} {:>14} {:>12}", "task", "steps/s", "vs bare");
            println!("{:<36} {:>14.0} {:>12}", bare.label, bare.steps_per_second(), "1.00");
            for config in select.configs()? {
                let row = bench::task(&config, budget)?;
                let ratio = bare.steps_per_second() / row.steps_per_second();
                let label = if config.full { format!("{} (full)", row.label) } else { row.label.clone() };
                println!("{:<36} {:>14.0} {:>11.2}x", label, row.steps_per_second(), ratio);
            }
        }
    }
    Ok(())
}
