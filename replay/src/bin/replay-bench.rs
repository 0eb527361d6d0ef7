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
    /// Actors sending at once, each its own share of the episodes: its own gRPC stream, or its own
    /// iceoryx2 client on its own thread.
    #[arg(long, default_value_t = 2)]
    actors: u64,
    /// fsync before acknowledging (the server's default; one fsync per group commit): off, on, or both in
    /// turn. Off measures the transports rather than the disk.
    #[arg(long, value_enum, default_value_t = Fsync::Both)]
    fsync: Fsync,
    /// Only this transport (both by default).
    #[arg(long, value_parser = ["grpc", "iceoryx2"])]
    only: Option<String>,
    /// Which episodes: pendulum-shaped, 32x32-pixel, or both in turn.
    #[arg(long, value_enum, default_value_t = Shapes::Both)]
    shapes: Shapes,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum Shapes {
    Pendulum,
    Pixels,
    Both,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum Fsync {
    Off,
    On,
    Both,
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
    anyhow::ensure!(cli.actors >= 1 && cli.episodes >= cli.actors, "--actors must be 1 to --episodes");
    println!("{} actors at once, {} episodes per transport and size", cli.actors, cli.episodes);
    let fsyncs: &[bool] = match cli.fsync {
        Fsync::Off => &[false],
        Fsync::On => &[true],
        Fsync::Both => &[false, true],
    };
    let sizes = [("pendulum (T=200, obs 2)", 200usize, 2usize), ("pixels (T=40, 32x32 frames)", 40, 1024)];
    let sizes = match cli.shapes {
        Shapes::Pendulum => &sizes[..1],
        Shapes::Pixels => &sizes[1..],
        Shapes::Both => &sizes[..],
    };
    for &fsync in fsyncs {
        println!("\nfsync before acknowledging: {fsync}");
        println!("{:<34} {:>12} {:>14} {:>12}", "ingest", "episodes/s", "steps/s", "MB/s");
        for &(label, steps, obs) in sizes {
            let mut rates = Vec::new();
            for transport in ["grpc", "iceoryx2"].into_iter().filter(|t| cli.only.as_deref().is_none_or(|o| o == *t)) {
                let rate = ingest(&cli, fsync, transport, steps, obs).await?;
                let n = cli.episodes as f64;
                let bytes = n * 4.0 * ((steps + 1) * obs + 2 * steps) as f64;
                let seconds = n / rate;
                println!(
                    "{:<34} {:>12.0} {:>14.0} {:>12.1}",
                    format!("{label}, {transport}"),
                    rate,
                    rate * steps as f64,
                    bytes / seconds / 1e6
                );
                rates.push(rate);
            }
            if let [grpc, ipc] = rates[..] {
                println!("{:<34} {:>12.2}x", format!("{label}, iceoryx2 / gRPC"), ipc / grpc);
            }
        }
    }
    Ok(())
}

/// Episodes per second into a fresh replay server over `transport`, from `cli.actors` actors at once.
async fn ingest(cli: &Cli, fsync: bool, transport: &str, steps: usize, obs: usize) -> Result<f64> {
    let tag = format!("{}-{transport}-{obs}-{fsync}", std::process::id());
    let dir = std::env::temp_dir().join(format!("hippo-replay-bench-{tag}"));
    let _ = std::fs::remove_dir_all(&dir);
    let ipc_service = format!("hippo/bench/{tag}");
    let config = ReplayConfig {
        data_dir: dir.clone(),
        capacity_steps: 10_000_000,
        token: Some("bench".into()),
        fsync,
        ipc_service: ipc_service.clone(),
        ..ReplayConfig::default()
    };
    let service = ReplayService::open(config).map_err(anyhow::Error::msg)?;
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
    let url = format!("http://{}", listener.local_addr()?);
    let stop = net::CancellationToken::new();
    let server = tokio::spawn(replay::server::run(listener, None, service, stop.clone().cancelled_owned()));
    // Actor k sends episodes k, k + actors, ...: the same total whatever the number of actors.
    let shares: Vec<Vec<Episode>> = (0..cli.actors)
        .map(|k| (0..cli.episodes).filter(|s| s % cli.actors == k).map(|s| episode(k + 1, s, steps, obs)).collect())
        .collect();
    let seconds = if transport == "grpc" {
        ingest_grpc(&url, shares).await?
    } else {
        ingest_ipc(&ipc_service, shares, obs).await?
    };
    if transport == "grpc" && obs == 2 && !fsync {
        sample_latency(&url, cli.samples).await?;
    }
    stop.cancel();
    server.await?.map_err(anyhow::Error::msg)?;
    std::fs::remove_dir_all(&dir).with_context(|| format!("removing {}", dir.display()))?;
    Ok(cli.episodes as f64 / seconds)
}

/// Seconds for each share of episodes to be stored over its own gRPC stream, all at once, to the last
/// acknowledgement.
async fn ingest_grpc(url: &str, shares: Vec<Vec<Episode>>) -> Result<f64> {
    let mut streams = Vec::new();
    for share in &shares {
        let c = connect(url).await?;
        let wire: Vec<v1::Episode> = share.iter().map(v1::Episode::from).collect();
        streams.push((c, wire));
    }
    let start = Instant::now();
    let mut tasks = Vec::new();
    for (mut c, wire) in streams {
        tasks.push(tokio::spawn(async move {
            let n = wire.len();
            let mut req = tonic::Request::new(tokio_stream::iter(wire));
            req.metadata_mut().insert("authorization", "Bearer bench".parse()?);
            let mut acks = c.insert(req).await?.into_inner();
            let mut got = 0;
            while acks.message().await?.is_some() {
                got += 1;
            }
            anyhow::ensure!(got == n, "only {got} acks of {n}");
            Ok(())
        }));
    }
    for t in tasks {
        t.await??;
    }
    Ok(start.elapsed().as_secs_f64())
}

/// Seconds for each share of episodes to be stored over iceoryx2, each actor on its own thread (each is
/// its own process in the service), connected and its first request answered before all start together;
/// timed to the last answer.
async fn ingest_ipc(ipc_service: &str, shares: Vec<Vec<Episode>>, obs: usize) -> Result<f64> {
    let gate = std::sync::Arc::new(std::sync::Barrier::new(shares.len() + 1));
    let finish = std::sync::Arc::new(std::sync::Barrier::new(shares.len()));
    let threads: Vec<_> = shares
        .into_iter()
        .map(|share| {
            let (gate, finish, service) = (gate.clone(), finish.clone(), ipc_service.to_owned());
            std::thread::spawn(move || -> Result<Instant> {
                let ready = || -> Result<IpcClient> {
                    let client = IpcClient::connect(&service, "bench").map_err(anyhow::Error::msg)?;
                    // Wait for the server's port to exist (it starts with the gRPC server).
                    let probe = episode(999 + share[0].actor_id, 0, 1, obs);
                    while client.insert(&probe, Duration::from_millis(50)).map_err(anyhow::Error::msg)?.is_none() {}
                    Ok(client)
                };
                let client = ready();
                gate.wait();
                let sent = client.and_then(|c| {
                    let answers = c.insert_all(&share, Duration::from_secs(30)).map_err(anyhow::Error::msg)?;
                    Ok((Instant::now(), answers, c))
                });
                // Timed to the last answer. Every client stays connected until all are done: a port's
                // teardown costs the server milliseconds, which a real actor pays once, not per run.
                finish.wait();
                let (done, answers, _client) = sent?;
                if let Some(other) = answers.iter().find(|a| **a != Some(Answer::Stored)) {
                    anyhow::bail!("unexpected answer {other:?}");
                }
                Ok(done)
            })
        })
        .collect();
    tokio::task::spawn_blocking(move || -> Result<f64> {
        gate.wait();
        let start = Instant::now();
        let mut last = start;
        for t in threads {
            last = last.max(t.join().map_err(|_| anyhow::anyhow!("an actor thread panicked"))??);
        }
        Ok((last - start).as_secs_f64())
    })
    .await?
}

/// Prints the latency of gRPC `Sample` calls of 16 episodes on the pendulum-sized buffer.
async fn sample_latency(url: &str, samples: usize) -> Result<()> {
    let mut c = connect(url).await?;
    let mut lat = Vec::with_capacity(samples);
    for _ in 0..samples {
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
    Ok(())
}

async fn connect(url: &str) -> Result<ReplayClient<tonic::transport::Channel>> {
    Ok(ReplayClient::connect(url.to_owned())
        .await?
        .max_decoding_message_size(256 << 20)
        .max_encoding_message_size(256 << 20))
}
