//! `hippo-replay`: the durable episode replay server (gRPC, with health and reflection).

use std::net::SocketAddr;
use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Parser;
use replay::server::{self, ReplayConfig, ReplayService};

#[derive(Debug, Parser, serde::Serialize)]
#[command(
    name = "hippo-replay",
    version,
    about = "hippo's episode replay server: durable, deduplicating, rate-limited",
    long_about = "hippo's episode replay server: durable, deduplicating, rate-limited.\n\nIts settings come \
                  from the defaults, then a --config TOML file (fields as the flags below, e.g. listen = \
                  \"0.0.0.0:50051\"), then HIPPO_* variables, then flags."
)]
#[command(args_conflicts_with_subcommands = true)]
struct Cli {
    #[command(subcommand)]
    #[serde(skip)]
    command: Option<Command>,
    /// A TOML config file (fields as in ReplayConfig; flags and HIPPO_* variables override it).
    #[arg(long)]
    #[serde(skip)]
    config: Option<PathBuf>,
    /// Address to listen on (default 127.0.0.1:50051; port 0 picks a free one).
    #[arg(long, env = "HIPPO_REPLAY_LISTEN")]
    #[serde(skip_serializing_if = "Option::is_none")]
    listen: Option<SocketAddr>,
    /// Directory of the episode log (default replay-data).
    #[arg(long, env = "HIPPO_REPLAY_DATA_DIR")]
    #[serde(skip_serializing_if = "Option::is_none")]
    data_dir: Option<PathBuf>,
    /// Capacity in steps (default 1 000 000).
    #[arg(long)]
    #[serde(skip_serializing_if = "Option::is_none")]
    capacity_steps: Option<usize>,
    /// Episodes stored before sampling answers (default 1).
    #[arg(long)]
    #[serde(skip_serializing_if = "Option::is_none")]
    min_episodes: Option<usize>,
    /// Sampled episodes per inserted episode (or step, --insert-unit) the rate limiter keeps, both ways
    /// (default 0: off).
    #[arg(long)]
    #[serde(skip_serializing_if = "Option::is_none")]
    samples_per_insert: Option<f64>,
    /// What the ratio counts as one insert: an episode, or a step, for environments whose episodes vary
    /// in length (default episodes).
    #[arg(long, value_enum)]
    #[serde(skip_serializing_if = "Option::is_none")]
    insert_unit: Option<replay::server::InsertUnit>,
    /// How far sampling may run ahead of or behind that ratio, in episodes (default 1000).
    #[arg(long)]
    #[serde(skip_serializing_if = "Option::is_none")]
    spi_tolerance: Option<f64>,
    /// Largest gRPC message in bytes (default 64 MiB).
    #[arg(long)]
    #[serde(skip_serializing_if = "Option::is_none")]
    max_message_bytes: Option<usize>,
    /// The shared write token.
    #[arg(long, env = "HIPPO_TOKEN", hide_env_values = true)]
    #[serde(skip_serializing_if = "Option::is_none")]
    token: Option<String>,
    /// Accept writes without a token (local experiments only).
    #[arg(long)]
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    allow_unauthenticated: bool,
    #[command(flatten)]
    #[serde(flatten)]
    tls: net::flags::ServerTls,
    /// Serve Prometheus metrics (HTTP, GET /metrics) on this address (default: none; port 0 picks a free one).
    #[arg(long, env = "HIPPO_REPLAY_METRICS_LISTEN")]
    #[serde(skip_serializing_if = "Option::is_none")]
    metrics_listen: Option<SocketAddr>,
    /// Do not ingest over iceoryx2 (gRPC only).
    #[arg(long)]
    #[serde(skip)]
    no_ipc: bool,
    /// The iceoryx2 service name (default hippo/replay/insert).
    #[arg(long, env = "HIPPO_IPC_SERVICE")]
    #[serde(skip_serializing_if = "Option::is_none")]
    ipc_service: Option<String>,
}

#[derive(Debug, clap::Subcommand)]
enum Command {
    /// Check a replay log against the actors' ack logs (hippo-actor run --ack-log): every acknowledged
    /// episode stored (or evicted by the FIFO) and none stored twice. Reads the log without changing it;
    /// exits with status 1 if anything was lost or duplicated.
    Audit {
        /// The replay server's data directory (holding episodes.log).
        #[arg(long)]
        data_dir: PathBuf,
        /// Ack logs: files, or directories whose *.log files are read.
        #[arg(long, required = true, num_args = 1..)]
        acks: Vec<PathBuf>,
        /// Print the findings as one JSON object.
        #[arg(long)]
        json: bool,
    },
}

fn audit(data_dir: &std::path::Path, acks: &[PathBuf], json: bool) -> Result<()> {
    let contents = replay::log::read_contents(data_dir)
        .with_context(|| format!("reading the replay log in {}", data_dir.display()))?;
    let acked = replay::audit::read_acks(acks).map_err(anyhow::Error::msg)?;
    let a = replay::audit::audit(&contents, &acked);
    if json {
        println!("{}", serde_json::to_string(&a)?);
    } else {
        println!(
            "acknowledged {} episodes from {} actors; the log holds {} episodes in {} records{}",
            a.acknowledged,
            a.actors,
            a.logged_episodes,
            a.logged_records,
            if a.compacted { " (compacted)" } else { "" }
        );
        println!(
            "acknowledged and stored {}, evicted {}, lost {}, stored twice {}",
            a.acknowledged_logged,
            a.evicted,
            a.lost.len(),
            a.duplicates.len()
        );
        if a.damaged_spans > 0 {
            println!(
                "damaged: {} spans, {} records, {} bytes (in the log and its side files); acknowledged and lost to the damage {}",
                a.damaged_spans,
                a.damaged_records,
                a.damaged_bytes,
                a.lost_to_damage.len()
            );
        }
        for (actor, seq) in a.lost_to_damage.iter().take(20) {
            println!("  lost to damage: actor {actor} seq {seq}");
        }
        for (actor, seq) in a.lost.iter().take(20) {
            println!("  lost: actor {actor} seq {seq}");
        }
        for (actor, seq, n) in a.duplicates.iter().take(20) {
            println!("  stored {n} times: actor {actor} seq {seq}");
        }
    }
    if !a.clean() {
        std::process::exit(1);
    }
    Ok(())
}

#[tokio::main]
async fn main() -> Result<()> {
    net::init_tracing();
    let cli = Cli::parse();
    if let Some(Command::Audit { data_dir, acks, json }) = &cli.command {
        return audit(data_dir, acks, *json);
    }
    let mut config: ReplayConfig = net::settings::layered(cli.config.as_deref(), &cli).map_err(anyhow::Error::msg)?;
    // A flag that turns something off: it only ever overrides.
    config.ipc &= !cli.no_ipc;
    let service = ReplayService::open(config.clone()).map_err(anyhow::Error::msg)?;
    let listener =
        tokio::net::TcpListener::bind(config.listen).await.with_context(|| format!("binding {}", config.listen))?;
    let addr = listener.local_addr()?;
    // The first stdout line is the bound address: scripts and tests read it (port 0 picks one); the
    // metrics address, when there is one, is the second.
    println!("listening on {addr}");
    let metrics = match config.metrics_listen {
        Some(at) => {
            let metrics =
                tokio::net::TcpListener::bind(at).await.with_context(|| format!("binding {at} for metrics"))?;
            println!("metrics on {}", metrics.local_addr()?);
            Some(metrics)
        }
        None => None,
    };
    tracing::info!(%addr, data_dir = %config.data_dir.display(), "replay server up");
    let shutdown = async {
        net::stop_signal().await;
        tracing::info!("shutting down: no new requests, draining");
    };
    server::run(listener, metrics, service, shutdown).await.map_err(anyhow::Error::msg)
}
