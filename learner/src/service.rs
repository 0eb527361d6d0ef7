//! The distributed learner: the same [`Agent`] as the embedded mode, fed by the replay server over gRPC
//! and publishing snapshots to actors over gRPC.
//!
//! - A prefetch task keeps up to [`PREFETCH`] sampled batches ready, so the update thread never waits for
//!   the network when replay has data.
//! - The update thread (libtorch, off the async runtime) runs updates, publishes a snapshot every
//!   `run.publish_every_updates` updates (actors get it from `WatchPolicy` or poll `GetPolicy`), and
//!   checkpoints every `checkpoint_every_updates` updates and on the `Checkpoint` RPC (token required).
//! - On start it resumes from the newest checkpoint in the run folder: same update count, same snapshot
//!   version, optimiser state restored.
//! - Prometheus metrics are served over plain HTTP at `/metrics`.

use std::path::PathBuf;
use std::pin::Pin;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use proto::v1::learner_server::{Learner, LearnerServer};
use proto::v1::replay_client::ReplayClient;
use proto::v1::{self, CheckpointReply, CheckpointRequest, LearnerStatus, PolicyRequest, SampleRequest, StatusRequest};
use replay::Episode;
use serde::{Deserialize, Serialize};
use tch::Device;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpListener;
use tokio::sync::{oneshot, watch};
use tokio_stream::{Stream, StreamExt};
use tonic::transport::Channel;
use tonic::{Request, Response, Status};

use crate::agent::Agent;
use crate::batch::Batch;
use crate::checkpoint;
use crate::config::TrainConfig;

/// Sampled batches kept ready ahead of the update thread.
pub const PREFETCH: usize = 2;

/// The learner process's settings beside its training config.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LearnerOptions {
    /// Replay server URL.
    pub replay: String,
    /// Run folder: checkpoints and the resolved config.
    pub run_dir: PathBuf,
    /// Updates between checkpoints.
    pub checkpoint_every_updates: u64,
    /// Stop after this many updates (0: run until stopped).
    pub max_updates: u64,
    /// The shared token for admin RPCs (Checkpoint).
    pub token: Option<String>,
    /// Largest gRPC message, bytes.
    pub max_message_bytes: usize,
}

#[derive(Debug, Default, Clone)]
struct Stats {
    updates: u64,
    snapshot_version: u64,
    sampled_steps: u64,
    critic_loss: f64,
    actor_loss: f64,
    updates_per_second: f64,
    last_checkpoint_updates: u64,
}

type CheckpointReq = oneshot::Sender<Result<(String, u64), String>>;

#[derive(Clone)]
struct LearnerService {
    stats: Arc<Mutex<Stats>>,
    policy: watch::Receiver<Arc<v1::PolicySnapshot>>,
    checkpoints: std::sync::mpsc::Sender<CheckpointReq>,
    token: Option<String>,
    algorithm: String,
    task: String,
}

#[tonic::async_trait]
impl Learner for LearnerService {
    type WatchPolicyStream = Pin<Box<dyn Stream<Item = Result<v1::PolicySnapshot, Status>> + Send>>;

    async fn status(&self, _r: Request<StatusRequest>) -> Result<Response<LearnerStatus>, Status> {
        let s = self.stats.lock().map_err(|_| Status::internal("learner state poisoned"))?.clone();
        Ok(Response::new(LearnerStatus {
            updates: s.updates,
            snapshot_version: s.snapshot_version,
            sampled_steps: s.sampled_steps,
            critic_loss: s.critic_loss,
            actor_loss: s.actor_loss,
            updates_per_second: s.updates_per_second,
            algorithm: self.algorithm.clone(),
            task: self.task.clone(),
            last_checkpoint_updates: s.last_checkpoint_updates,
        }))
    }

    async fn get_policy(&self, r: Request<PolicyRequest>) -> Result<Response<v1::PolicySnapshot>, Status> {
        let p = Arc::clone(&self.policy.borrow());
        if p.version < r.get_ref().min_version {
            return Err(Status::not_found(format!(
                "newest snapshot is version {}, asked for >= {}",
                p.version,
                r.get_ref().min_version
            )));
        }
        Ok(Response::new((*p).clone()))
    }

    async fn watch_policy(&self, r: Request<PolicyRequest>) -> Result<Response<Self::WatchPolicyStream>, Status> {
        let after = r.get_ref().min_version;
        let stream = tokio_stream::wrappers::WatchStream::new(self.policy.clone())
            .filter(move |p| p.version > after)
            .map(|p| Ok((*p).clone()));
        Ok(Response::new(Box::pin(stream)))
    }

    async fn checkpoint(&self, r: Request<CheckpointRequest>) -> Result<Response<CheckpointReply>, Status> {
        let expected = self.token.as_deref().filter(|t| !t.is_empty());
        let given =
            r.metadata().get("authorization").and_then(|v| v.to_str().ok()).and_then(|v| v.strip_prefix("Bearer "));
        if expected.is_none() || given != expected {
            return Err(Status::unauthenticated("missing or wrong admin token"));
        }
        let (tx, rx) = oneshot::channel();
        self.checkpoints.send(tx).map_err(|_| Status::unavailable("the update thread has stopped"))?;
        match rx.await {
            Ok(Ok((path, updates))) => Ok(Response::new(CheckpointReply { path, updates })),
            Ok(Err(e)) => Err(Status::internal(e)),
            Err(_) => Err(Status::unavailable("the update thread has stopped")),
        }
    }
}

/// Runs the learner until `stop` is set or `max_updates` are done.
pub async fn run(
    config: TrainConfig,
    options: LearnerOptions,
    grpc: TcpListener,
    metrics: TcpListener,
    device: Device,
    stop: Arc<AtomicBool>,
) -> Result<()> {
    let ckpt_dir = options.run_dir.join("checkpoints");
    std::fs::create_dir_all(&ckpt_dir).with_context(|| format!("creating {}", ckpt_dir.display()))?;
    std::fs::write(options.run_dir.join("config.toml"), config.to_toml())?;
    if config.run.torch_threads > 0 {
        tch::set_num_threads(config.run.torch_threads as i32);
    }
    let spec = actor::tasks::make(&config.task)?.spec().clone();
    let mut agent = Agent::new(config.agent.clone(), &spec, config.run.seed, device).map_err(anyhow::Error::msg)?;
    let mut stats = Stats::default();
    if let Some(latest) = checkpoint::latest(&ckpt_dir) {
        let saved = agent.load_checkpoint(&latest)?;
        stats.snapshot_version = saved.extra.get("snapshot_version").and_then(|v| v.as_u64()).unwrap_or(0);
        stats.sampled_steps = saved.extra.get("sampled_steps").and_then(|v| v.as_u64()).unwrap_or(0);
        stats.last_checkpoint_updates = agent.updates;
        tracing::info!(checkpoint = %latest.display(), updates = agent.updates, version = stats.snapshot_version, "resumed");
    }
    stats.updates = agent.updates;
    stats.snapshot_version += 1;
    let first = Arc::new(v1::PolicySnapshot::from(&agent.snapshot(stats.snapshot_version)));
    let (policy_tx, policy_rx) = watch::channel(first);
    let stats = Arc::new(Mutex::new(stats));
    let (ckpt_tx, ckpt_rx) = std::sync::mpsc::channel::<CheckpointReq>();

    // Prefetch: sample from replay ahead of the update thread.
    let (batch_tx, batch_rx) = std::sync::mpsc::sync_channel::<Vec<Arc<Episode>>>(PREFETCH);
    let prefetch = {
        let (url, stop, limit, n) =
            (options.replay.clone(), Arc::clone(&stop), options.max_message_bytes, config.run.batch_episodes as u32);
        tokio::spawn(async move { prefetch(url, n, limit, batch_tx, stop).await })
    };

    // The update thread.
    let updater = {
        let (stats, stop, run) = (Arc::clone(&stats), Arc::clone(&stop), config.run.clone());
        let (ckpt_dir, every_ckpt, max_updates) =
            (ckpt_dir.clone(), options.checkpoint_every_updates.max(1), options.max_updates);
        std::thread::spawn(move || -> Result<()> {
            let mut window = (Instant::now(), agent.updates);
            let save = |agent: &Agent, stats: &Arc<Mutex<Stats>>| -> Result<(String, u64)> {
                let (version, sampled) =
                    stats.lock().map(|s| (s.snapshot_version, s.sampled_steps)).unwrap_or_default();
                let extra = serde_json::json!({"snapshot_version": version, "sampled_steps": sampled});
                let path = agent.save_checkpoint(&ckpt_dir, extra)?;
                checkpoint::prune(&ckpt_dir, run.keep_checkpoints)?;
                if let Ok(mut s) = stats.lock() {
                    s.last_checkpoint_updates = agent.updates;
                }
                Ok((path.display().to_string(), agent.updates))
            };
            while !stop.load(Ordering::Relaxed) && (max_updates == 0 || agent.updates < max_updates) {
                while let Ok(reply) = ckpt_rx.try_recv() {
                    let _ = reply.send(save(&agent, &stats).map_err(|e| e.to_string()));
                }
                let episodes = match batch_rx.recv_timeout(Duration::from_millis(200)) {
                    Ok(e) => e,
                    Err(std::sync::mpsc::RecvTimeoutError::Timeout) => continue,
                    Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => break,
                };
                let batch = Batch::new(&episodes, device);
                let s = agent.update(&batch);
                let publish = agent.updates % run.publish_every_updates == 0;
                let mut version = 0;
                if let Ok(mut st) = stats.lock() {
                    st.updates = agent.updates;
                    st.sampled_steps += batch.steps as u64;
                    st.critic_loss = s.critic_loss;
                    st.actor_loss = s.actor_loss;
                    if window.0.elapsed() >= Duration::from_secs(2) {
                        st.updates_per_second = (agent.updates - window.1) as f64 / window.0.elapsed().as_secs_f64();
                        window = (Instant::now(), agent.updates);
                    }
                    if publish {
                        st.snapshot_version += 1;
                        version = st.snapshot_version;
                    }
                }
                if publish {
                    let _ = policy_tx.send(Arc::new(v1::PolicySnapshot::from(&agent.snapshot(version))));
                }
                if agent.updates % every_ckpt == 0 {
                    save(&agent, &stats)?;
                }
            }
            save(&agent, &stats)?;
            stop.store(true, Ordering::Relaxed);
            Ok(())
        })
    };

    let service = LearnerService {
        stats: Arc::clone(&stats),
        policy: policy_rx,
        checkpoints: ckpt_tx,
        token: options.token.clone(),
        algorithm: format!("{:?}", config.agent.algorithm).to_lowercase(),
        task: config.task.name.clone(),
    };
    tokio::spawn(serve_metrics(metrics, Arc::clone(&stats), Arc::clone(&stop)));
    let (health, health_service) = tonic_health::server::health_reporter();
    health.set_serving::<LearnerServer<LearnerService>>().await;
    let reflection = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(proto::v1::FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        .build_v1()?;
    let limit = options.max_message_bytes;
    let stop_serving = Arc::clone(&stop);
    tonic::transport::Server::builder()
        .add_service(health_service)
        .add_service(reflection)
        .add_service(LearnerServer::new(service).max_encoding_message_size(limit).max_decoding_message_size(limit))
        .serve_with_incoming_shutdown(replay::server::nodelay(grpc), async move {
            while !stop_serving.load(Ordering::Relaxed) {
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
        })
        .await?;
    stop.store(true, Ordering::Relaxed);
    prefetch.await??;
    match updater.join() {
        Ok(r) => r,
        Err(_) => anyhow::bail!("the update thread panicked"),
    }
}

async fn prefetch(
    url: String,
    batch: u32,
    limit: usize,
    out: std::sync::mpsc::SyncSender<Vec<Arc<Episode>>>,
    stop: Arc<AtomicBool>,
) -> Result<()> {
    let mut backoff = Duration::from_millis(100);
    let mut client: Option<ReplayClient<Channel>> = None;
    while !stop.load(Ordering::Relaxed) {
        let c = match &mut client {
            Some(c) => c,
            None => match Channel::from_shared(url.clone())?.connect_timeout(Duration::from_secs(5)).connect().await {
                Ok(ch) => client.insert(ReplayClient::new(ch).max_decoding_message_size(limit)),
                Err(e) => {
                    tracing::warn!(error = %e, "replay unreachable");
                    tokio::time::sleep(backoff).await;
                    backoff = (backoff * 2).min(Duration::from_secs(10));
                    continue;
                }
            },
        };
        match c.sample(SampleRequest { batch, timeout_ms: 1000 }).await {
            Ok(r) => {
                backoff = Duration::from_millis(100);
                let episodes: Vec<Arc<Episode>> =
                    r.into_inner().episodes.into_iter().map(|e| Arc::new(Episode::from(e))).collect();
                // The replay validated every episode it stored; an invalid one here would be a server bug.
                if let Some(bad) = episodes.iter().find_map(|e| e.validate().err()) {
                    anyhow::bail!("replay sent an invalid episode: {bad}");
                }
                let mut pending = Some(episodes);
                while let Some(batch) = pending.take() {
                    match out.try_send(batch) {
                        Ok(()) => {}
                        Err(std::sync::mpsc::TrySendError::Full(b)) => {
                            if stop.load(Ordering::Relaxed) {
                                return Ok(());
                            }
                            tokio::time::sleep(Duration::from_millis(2)).await;
                            pending = Some(b);
                        }
                        Err(std::sync::mpsc::TrySendError::Disconnected(_)) => return Ok(()),
                    }
                }
            }
            Err(s) if s.code() == tonic::Code::DeadlineExceeded => {}
            Err(s) => {
                tracing::warn!(status = %s, "sampling failed; reconnecting");
                client = None;
                tokio::time::sleep(backoff).await;
                backoff = (backoff * 2).min(Duration::from_secs(10));
            }
        }
    }
    Ok(())
}

/// Prometheus text exposition at `GET /metrics` (anything else: 404).
async fn serve_metrics(listener: TcpListener, stats: Arc<Mutex<Stats>>, stop: Arc<AtomicBool>) {
    while !stop.load(Ordering::Relaxed) {
        let Ok(Ok((mut sock, _))) = tokio::time::timeout(Duration::from_millis(200), listener.accept()).await else {
            continue;
        };
        let stats = Arc::clone(&stats);
        tokio::spawn(async move {
            let mut buf = [0u8; 1024];
            let n = sock.read(&mut buf).await.unwrap_or(0);
            let req = String::from_utf8_lossy(&buf[..n]);
            let reply = if req.starts_with("GET /metrics") {
                let s = stats.lock().map(|s| s.clone()).unwrap_or_default();
                let body = format!(
                    "# HELP hippo_learner_updates_total Learner updates done.\n# TYPE hippo_learner_updates_total counter\nhippo_learner_updates_total {}\n\
                     # HELP hippo_learner_snapshot_version Newest published policy snapshot.\n# TYPE hippo_learner_snapshot_version gauge\nhippo_learner_snapshot_version {}\n\
                     # HELP hippo_learner_sampled_steps_total Environment steps in sampled batches.\n# TYPE hippo_learner_sampled_steps_total counter\nhippo_learner_sampled_steps_total {}\n\
                     # HELP hippo_learner_critic_loss Critic loss of the last update.\n# TYPE hippo_learner_critic_loss gauge\nhippo_learner_critic_loss {}\n\
                     # HELP hippo_learner_actor_loss Actor loss of the last update.\n# TYPE hippo_learner_actor_loss gauge\nhippo_learner_actor_loss {}\n\
                     # HELP hippo_learner_updates_per_second Recent update rate.\n# TYPE hippo_learner_updates_per_second gauge\nhippo_learner_updates_per_second {}\n",
                    s.updates, s.snapshot_version, s.sampled_steps, s.critic_loss, s.actor_loss, s.updates_per_second
                );
                format!(
                    "HTTP/1.1 200 OK\r\nContent-Type: text/plain; version=0.0.4\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
                    body.len()
                )
            } else {
                "HTTP/1.1 404 Not Found\r\nContent-Length: 0\r\nConnection: close\r\n\r\n".to_owned()
            };
            let _ = sock.write_all(reply.as_bytes()).await;
        });
    }
}
