//! `hippo-replay`: the durable episode replay server (gRPC, with health and reflection).

use std::net::SocketAddr;
use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Parser;
use replay::server::{self, ReplayConfig, ReplayService};
use tracing_subscriber::EnvFilter;

#[derive(Debug, Parser)]
#[command(
    name = "hippo-replay",
    version,
    about = "hippo's episode replay server: durable, deduplicating, rate-limited"
)]
struct Cli {
    /// A TOML config file (fields as in ReplayConfig; flags and HIPPO_* variables override it).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Address to listen on (default 127.0.0.1:50051; port 0 picks a free one).
    #[arg(long, env = "HIPPO_REPLAY_LISTEN")]
    listen: Option<SocketAddr>,
    /// Directory of the episode log (default replay-data).
    #[arg(long, env = "HIPPO_REPLAY_DATA_DIR")]
    data_dir: Option<PathBuf>,
    /// Capacity in steps (default 1 000 000).
    #[arg(long)]
    capacity_steps: Option<usize>,
    /// Episodes stored before sampling answers (default 1).
    #[arg(long)]
    min_episodes: Option<usize>,
    /// Sampled episodes per inserted episode the rate limiter keeps, both ways (default 0: off).
    #[arg(long)]
    samples_per_insert: Option<f64>,
    /// How far sampling may run ahead of or behind that ratio, in episodes (default 1000).
    #[arg(long)]
    spi_tolerance: Option<f64>,
    /// Largest gRPC message in bytes (default 64 MiB).
    #[arg(long)]
    max_message_bytes: Option<usize>,
    /// The shared write token.
    #[arg(long, env = "HIPPO_TOKEN", hide_env_values = true)]
    token: Option<String>,
    /// Accept writes without a token (local experiments only).
    #[arg(long)]
    allow_unauthenticated: bool,
    /// Serve gRPC over TLS with this certificate (PEM; with --tls-key) (HIPPO_TLS_CERT).
    #[arg(long, env = "HIPPO_TLS_CERT")]
    tls_cert: Option<PathBuf>,
    /// The TLS certificate's private key (PEM) (HIPPO_TLS_KEY).
    #[arg(long, env = "HIPPO_TLS_KEY")]
    tls_key: Option<PathBuf>,
    /// Do not ingest over iceoryx2 (gRPC only).
    #[arg(long)]
    no_ipc: bool,
    /// The iceoryx2 service name (default hippo/replay/insert).
    #[arg(long, env = "HIPPO_IPC_SERVICE")]
    ipc_service: Option<String>,
}

#[tokio::main]
async fn main() -> Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info")))
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    let cli = Cli::parse();
    let mut config = match &cli.config {
        Some(path) => {
            let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
            toml::from_str::<ReplayConfig>(&text).with_context(|| format!("in {}", path.display()))?
        }
        None => ReplayConfig::default(),
    };
    if let Some(v) = cli.listen {
        config.listen = v;
    }
    if let Some(v) = cli.data_dir {
        config.data_dir = v;
    }
    if let Some(v) = cli.capacity_steps {
        config.capacity_steps = v;
    }
    if let Some(v) = cli.min_episodes {
        config.min_episodes = v;
    }
    if let Some(v) = cli.samples_per_insert {
        config.samples_per_insert = v;
    }
    if let Some(v) = cli.spi_tolerance {
        config.spi_tolerance = v;
    }
    if let Some(v) = cli.max_message_bytes {
        config.max_message_bytes = v;
    }
    if cli.token.is_some() {
        config.token = cli.token;
    }
    if cli.tls_cert.is_some() {
        config.tls_cert = cli.tls_cert;
    }
    if cli.tls_key.is_some() {
        config.tls_key = cli.tls_key;
    }
    config.allow_unauthenticated |= cli.allow_unauthenticated;
    config.ipc &= !cli.no_ipc;
    if let Some(v) = cli.ipc_service {
        config.ipc_service = v;
    }
    let service = ReplayService::open(config.clone()).map_err(anyhow::Error::msg)?;
    let listener =
        tokio::net::TcpListener::bind(config.listen).await.with_context(|| format!("binding {}", config.listen))?;
    let addr = listener.local_addr()?;
    // The first stdout line is the bound address: scripts and tests read it (port 0 picks one).
    println!("listening on {addr}");
    tracing::info!(%addr, data_dir = %config.data_dir.display(), "replay server up");
    let shutdown = async {
        net::stop_signal().await;
        tracing::info!("shutting down: no new requests, draining");
    };
    server::run(listener, service, shutdown).await.map_err(anyhow::Error::msg)
}
