//! `hippo-learner`: the distributed learner process. Samples whole episodes from the replay server, runs
//! the BPTT updates, publishes policy snapshots to actors, checkpoints, serves gRPC queries and Prometheus
//! metrics.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{Context, Result};
use clap::Parser;
use learner::config::TrainConfig;
use learner::device::{self, DeviceChoice};
use learner::service::{self, LearnerOptions};
use tracing_subscriber::EnvFilter;

#[derive(Debug, Parser)]
#[command(name = "hippo-learner", version, about = "hippo's learner process: replay in, policy snapshots out")]
struct Cli {
    /// The training config (TOML: [task], [agent], [run]); the same files the embedded mode uses
    /// (HIPPO_CONFIG).
    #[arg(long, env = "HIPPO_CONFIG", default_value = "configs/pendulum-rdpg.toml")]
    config: PathBuf,
    /// Override a config value, e.g. --set run.batch_episodes=8.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    overrides: Vec<String>,
    /// Replay server URL.
    #[arg(long, env = "HIPPO_REPLAY_URL", default_value = "http://127.0.0.1:50051")]
    replay: String,
    /// gRPC address (loopback by default; port 0 picks one).
    #[arg(long, env = "HIPPO_LEARNER_LISTEN", default_value = "127.0.0.1:50052")]
    listen: SocketAddr,
    /// Prometheus metrics address (HTTP, /metrics).
    #[arg(long, env = "HIPPO_METRICS_LISTEN", default_value = "127.0.0.1:9090")]
    metrics_listen: SocketAddr,
    /// Run folder for checkpoints; an existing one is resumed.
    #[arg(long, env = "HIPPO_RUN_DIR", default_value = "runs/learner")]
    run_dir: PathBuf,
    /// Updates between checkpoints (HIPPO_CHECKPOINT_EVERY_UPDATES).
    #[arg(long, env = "HIPPO_CHECKPOINT_EVERY_UPDATES", default_value_t = 1000)]
    checkpoint_every_updates: u64,
    /// Updates between evaluations of the newest policy (run.eval_episodes episodes on held-out seeds,
    /// written to the run folder's eval.csv and learning_curve.png); 0: never (HIPPO_EVAL_EVERY_UPDATES).
    #[arg(long, env = "HIPPO_EVAL_EVERY_UPDATES", default_value_t = 2000)]
    eval_every_updates: u64,
    /// Stop after this many updates (0: run until stopped).
    #[arg(long, default_value_t = 0)]
    max_updates: u64,
    /// The shared token for admin RPCs.
    #[arg(long, env = "HIPPO_TOKEN", hide_env_values = true)]
    token: Option<String>,
    /// Largest gRPC message, bytes.
    #[arg(long, default_value_t = 64 << 20)]
    max_message_bytes: usize,
    #[arg(long, value_enum, default_value_t = DeviceChoice::Auto)]
    device: DeviceChoice,
    /// CA certificate (PEM) for an https:// replay URL (HIPPO_TLS_CA).
    #[arg(long, env = "HIPPO_TLS_CA")]
    tls_ca: Option<PathBuf>,
    /// Serve gRPC over TLS with this certificate (PEM; with --tls-key) (HIPPO_TLS_CERT).
    #[arg(long, env = "HIPPO_TLS_CERT")]
    tls_cert: Option<PathBuf>,
    /// The TLS certificate's private key (PEM) (HIPPO_TLS_KEY).
    #[arg(long, env = "HIPPO_TLS_KEY")]
    tls_key: Option<PathBuf>,
}

#[tokio::main]
async fn main() -> Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info")))
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    let cli = Cli::parse();
    let config = TrainConfig::load(&cli.config)?.with_overrides(&cli.overrides)?;
    let device = device::select(cli.device).map_err(anyhow::Error::msg)?;
    let grpc = tokio::net::TcpListener::bind(cli.listen).await.with_context(|| format!("binding {}", cli.listen))?;
    let metrics = tokio::net::TcpListener::bind(cli.metrics_listen)
        .await
        .with_context(|| format!("binding {}", cli.metrics_listen))?;
    // The first two stdout lines are the bound addresses (scripts and tests read them).
    println!("listening on {}", grpc.local_addr()?);
    println!("metrics on {}", metrics.local_addr()?);
    let stop = Arc::new(AtomicBool::new(false));
    let flag = Arc::clone(&stop);
    tokio::spawn(async move {
        let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()).ok();
        tokio::select! {
            _ = tokio::signal::ctrl_c() => {}
            _ = async { match term.as_mut() { Some(t) => { t.recv().await; } None => std::future::pending().await } } => {}
        }
        tracing::info!("stopping: final checkpoint, then exit");
        flag.store(true, Ordering::Relaxed);
    });
    let options = LearnerOptions {
        replay: cli.replay,
        run_dir: cli.run_dir,
        checkpoint_every_updates: cli.checkpoint_every_updates,
        max_updates: cli.max_updates,
        token: cli.token,
        max_message_bytes: cli.max_message_bytes,
        eval_every_updates: cli.eval_every_updates,
        tls_ca: cli.tls_ca,
        tls_cert: cli.tls_cert,
        tls_key: cli.tls_key,
    };
    service::run(config, options, grpc, metrics, device, stop).await
}
