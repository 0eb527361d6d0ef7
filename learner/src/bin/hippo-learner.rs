//! `hippo-learner`: the distributed learner process. Samples whole episodes from the replay server, runs
//! the BPTT updates, publishes policy snapshots to actors, checkpoints, serves gRPC queries and Prometheus
//! metrics.

use std::net::SocketAddr;
use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Parser;
use learner::config::TrainConfig;
use learner::device::{self, DeviceChoice};
use learner::service::{self, LearnerOptions};

#[derive(Debug, Parser, serde::Serialize)]
#[command(
    name = "hippo-learner",
    version,
    about = "hippo's learner process: replay in, policy snapshots out",
    long_about = "hippo's learner process: replay in, policy snapshots out.\n\nIts own settings come from \
                  defaults, then an --options TOML file (fields as the flags below, e.g. listen = \
                  \"0.0.0.0:50052\"), then HIPPO_* variables, then flags."
)]
struct Cli {
    /// The training config (TOML: [task], [agent], [run]); the same files the embedded mode uses, of
    /// which the learner reads [task], [agent] and [run]. Instead of a built-in [task], an [episode]
    /// table (obs_dim, act_dim, horizon, name) trains an environment only the actors step, such as a
    /// Gymnasium one behind hippo.Actor, which then also run its evaluations. [run]: the seed, the batch size, the publishing,
    /// evaluation and checkpoint cadences (run.eval_every_env_steps, run.checkpoint_every_env_steps, in
    /// the environment steps replay has taken in), run.eval_episodes, keep_checkpoints, torch_threads
    /// (HIPPO_CONFIG).
    #[arg(long, env = "HIPPO_CONFIG", default_value = "configs/pendulum-rdpg.toml")]
    #[serde(skip)]
    config: PathBuf,
    /// Override a training config value, e.g. --set run.batch_episodes=8.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    #[serde(skip)]
    overrides: Vec<String>,
    /// A TOML file with the learner process's own settings (HIPPO_LEARNER_OPTIONS).
    #[arg(long, env = "HIPPO_LEARNER_OPTIONS")]
    #[serde(skip)]
    options: Option<PathBuf>,
    /// Replay server URL (default http://127.0.0.1:50051) (HIPPO_REPLAY_URL).
    #[arg(long, env = "HIPPO_REPLAY_URL")]
    #[serde(skip_serializing_if = "Option::is_none")]
    replay: Option<String>,
    /// gRPC address (default 127.0.0.1:50052; port 0 picks one) (HIPPO_LEARNER_LISTEN).
    #[arg(long, env = "HIPPO_LEARNER_LISTEN")]
    #[serde(skip_serializing_if = "Option::is_none")]
    listen: Option<SocketAddr>,
    /// Prometheus metrics address, HTTP /metrics (default 127.0.0.1:9090) (HIPPO_METRICS_LISTEN).
    #[arg(long, env = "HIPPO_METRICS_LISTEN")]
    #[serde(skip_serializing_if = "Option::is_none")]
    metrics_listen: Option<SocketAddr>,
    /// Run folder for checkpoints; an existing one is resumed (default runs/learner) (HIPPO_RUN_DIR).
    #[arg(long, env = "HIPPO_RUN_DIR")]
    #[serde(skip_serializing_if = "Option::is_none")]
    run_dir: Option<PathBuf>,
    /// Refused, with the setting that replaced it: checkpoints are due by the training config's
    /// run.checkpoint_every_env_steps, as in the embedded mode.
    #[arg(long, env = "HIPPO_CHECKPOINT_EVERY_UPDATES", hide = true)]
    #[serde(skip_serializing_if = "Option::is_none")]
    checkpoint_every_updates: Option<u64>,
    /// Refused, with the setting that replaced it: evaluations are due by run.eval_every_env_steps.
    #[arg(long, env = "HIPPO_EVAL_EVERY_UPDATES", hide = true)]
    #[serde(skip_serializing_if = "Option::is_none")]
    eval_every_updates: Option<u64>,
    /// Stop after this many updates (default 0: run until stopped).
    #[arg(long)]
    #[serde(skip_serializing_if = "Option::is_none")]
    max_updates: Option<u64>,
    /// The shared token for admin RPCs (HIPPO_TOKEN).
    #[arg(long, env = "HIPPO_TOKEN", hide_env_values = true)]
    #[serde(skip_serializing_if = "Option::is_none")]
    token: Option<String>,
    /// Largest gRPC message, bytes (default 64 MiB).
    #[arg(long)]
    #[serde(skip_serializing_if = "Option::is_none")]
    max_message_bytes: Option<usize>,
    #[arg(long, value_enum, default_value_t = DeviceChoice::Auto)]
    #[serde(skip)]
    device: DeviceChoice,
    #[command(flatten)]
    #[serde(flatten)]
    client_tls: net::flags::ClientTls,
    #[command(flatten)]
    #[serde(flatten)]
    server_tls: net::flags::ServerTls,
}

impl Cli {
    fn options(&self) -> Result<LearnerOptions> {
        let o: LearnerOptions = net::settings::layered(self.options.as_deref(), self).map_err(anyhow::Error::msg)?;
        o.validate()?;
        Ok(o)
    }
}

#[tokio::main]
async fn main() -> Result<()> {
    learner::alloc::keep_freed_memory();
    net::init_tracing();
    let cli = Cli::parse();
    let options = cli.options()?;
    let config = TrainConfig::load(&cli.config)?.with_overrides(&cli.overrides)?;
    let device = device::select(cli.device).map_err(anyhow::Error::msg)?;
    let grpc =
        tokio::net::TcpListener::bind(options.listen).await.with_context(|| format!("binding {}", options.listen))?;
    let metrics = tokio::net::TcpListener::bind(options.metrics_listen)
        .await
        .with_context(|| format!("binding {}", options.metrics_listen))?;
    // The first two stdout lines are the bound addresses (scripts and tests read them).
    println!("listening on {}", grpc.local_addr()?);
    println!("metrics on {}", metrics.local_addr()?);
    let stop = net::CancellationToken::new();
    net::cancel_on_signal(&stop, "final checkpoint, then exit");
    service::run(config, options, grpc, metrics, device, stop).await
}
