//! `replay-bench`: replay ingest over gRPC and over iceoryx2, and `Sample` latency, against a real replay
//! server in this process (loopback gRPC, iceoryx2 shared memory). Prints its figures and the machine.

use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use clap::Parser;
use contract::Episode;
use net::ipc::{Answer, IpcClient};
use proto::v1::replay_client::ReplayClient;
use proto::v1::{self, SampleRequest};
use replay::server::{ReplayConfig, ReplayService};

#[derive(Debug, Parser)]
#[command(name = "replay-bench", about = "Replay ingest (gRPC vs iceoryx2) and sample latency")]
struct Cli {
    /// Episodes inserted per transport and size.
    #[arg(long, default_value_t = 2000)]
    episodes: u64,
    /// Sample calls timed.
    #[arg(long, default_value_t = 500)]
    samples: usize,
    /// fsync before acknowledging (the server's default; one fsync per group commit). Off by default here, so the
    /// figures measure the transports rather than the disk.
    #[arg(long)]
    fsync: bool,
}

fn episode(actor_id: u64, seq: u64, steps: usize, obs_dim: usize) -> Episode {
    Episode {
        actor_id,
        seq,
        policy_version: 1,
        obs_dim,
        act_dim: 1,
        observations: (0..(steps + 1) * obs_dim).map(|i| (i % 97) as f32 / 97.0).collect(),
        actions: vec![0.1; steps],
        rewards: vec![-1.0; steps],
        terminated: false,
        truncated: true,
    }
}

#[tokio::main]
async fn main() -> Result<()> {
    let cli = Cli::parse();
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines().find(|l| l.starts_with("model name")).map(|l| l.split(':').nth(1).unwrap_or("").trim().to_owned())
        })
        .unwrap_or_default();
    println!("machine: {cpu}, {} logical cores", std::thread::available_parallelism().map(|n| n.get()).unwrap_or(0));
    println!("fsync before acknowledging: {}", cli.fsync);
    println!("{:<34} {:>12} {:>14} {:>12}", "ingest", "episodes/s", "steps/s", "MB/s");
    let sizes = [("pendulum (T=200, obs 2)", 200usize, 2usize), ("pixels (T=40, 32x32 frames)", 40, 1024)];
    for (label, steps, obs) in sizes {
        for transport in ["grpc", "iceoryx2"] {
            let dir = std::env::temp_dir().join(format!("hippo-replay-bench-{}-{transport}-{obs}", std::process::id()));
            let _ = std::fs::remove_dir_all(&dir);
            let ipc_service = format!("hippo/bench/{}-{transport}-{obs}", std::process::id());
            let config = ReplayConfig {
                data_dir: dir.clone(),
                capacity_steps: 10_000_000,
                token: Some("bench".into()),
                fsync: cli.fsync,
                ipc_service: ipc_service.clone(),
                ..ReplayConfig::default()
            };
            let service = ReplayService::open(config).map_err(anyhow::Error::msg)?;
            let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
            let url = format!("http://{}", listener.local_addr()?);
            let stop = net::CancellationToken::new();
            let server = tokio::spawn(replay::server::run(listener, service, stop.clone().cancelled_owned()));
            let episodes: Vec<Episode> = (0..cli.episodes).map(|s| episode(1, s, steps, obs)).collect();
            let bytes: usize =
                episodes.iter().map(|e| 4 * (e.observations.len() + e.actions.len() + e.rewards.len())).sum();
            let seconds = match transport {
                "grpc" => {
                    let mut c = connect(&url).await?;
                    let wire: Vec<v1::Episode> = episodes.iter().map(v1::Episode::from).collect();
                    let start = Instant::now();
                    let mut req = tonic::Request::new(tokio_stream::iter(wire));
                    req.metadata_mut().insert("authorization", "Bearer bench".parse()?);
                    let mut acks = c.insert(req).await?.into_inner();
                    let mut n = 0;
                    while acks.message().await?.is_some() {
                        n += 1;
                    }
                    anyhow::ensure!(n == cli.episodes, "only {n} acks");
                    start.elapsed().as_secs_f64()
                }
                _ => {
                    let service = ipc_service.clone();
                    tokio::task::spawn_blocking(move || -> Result<f64> {
                        let client = IpcClient::connect(&service, "bench").map_err(anyhow::Error::msg)?;
                        // Wait for the server's port to exist (it starts with the gRPC server).
                        let probe = episode(9, 0, 1, obs);
                        while client.insert(&probe, Duration::from_millis(50)).map_err(anyhow::Error::msg)?.is_none() {}
                        // As an actor sends: up to the client's window in flight.
                        let start = Instant::now();
                        let answers =
                            client.insert_all(&episodes, Duration::from_secs(5)).map_err(anyhow::Error::msg)?;
                        if let Some(other) = answers.iter().find(|a| **a != Some(Answer::Stored)) {
                            anyhow::bail!("unexpected answer {other:?}");
                        }
                        Ok(start.elapsed().as_secs_f64())
                    })
                    .await??
                }
            };
            let n = cli.episodes as f64;
            println!(
                "{:<34} {:>12.0} {:>14.0} {:>12.1}",
                format!("{label}, {transport}"),
                n / seconds,
                n * steps as f64 / seconds,
                bytes as f64 / seconds / 1e6
            );
            if transport == "grpc" && obs == 2 {
                // Sample latency on the pendulum-sized buffer: batches of 16 x 200.
                let mut c = connect(&url).await?;
                let mut lat = Vec::with_capacity(cli.samples);
                for _ in 0..cli.samples {
                    let t = Instant::now();
                    let b = c.sample(SampleRequest { batch: 16, timeout_ms: 1000 }).await?.into_inner();
                    lat.push(t.elapsed().as_secs_f64() * 1e3);
                    anyhow::ensure!(b.episodes.len() == 16);
                }
                lat.sort_by(f64::total_cmp);
                let pct = |p: f64| lat[((lat.len() as f64 - 1.0) * p) as usize];
                println!(
                    "{:<34} p50 {:.3} ms, p99 {:.3} ms (gRPC Sample, batch 16 x 200, client to client)",
                    "sample latency",
                    pct(0.5),
                    pct(0.99)
                );
            }
            stop.cancel();
            server.await?.map_err(anyhow::Error::msg)?;
            std::fs::remove_dir_all(&dir).with_context(|| format!("removing {}", dir.display()))?;
        }
    }
    Ok(())
}

async fn connect(url: &str) -> Result<ReplayClient<tonic::transport::Channel>> {
    Ok(ReplayClient::connect(url.to_owned())
        .await?
        .max_decoding_message_size(256 << 20)
        .max_encoding_message_size(256 << 20))
}
