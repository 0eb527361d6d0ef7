//! The distributed actor: a [`Runner`] stepping its task on a thread of its own, fed policy snapshots by
//! the learner's `WatchPolicy` stream, and an uploader that streams every finished episode to the replay
//! server over gRPC.
//!
//! Delivery: an episode stays in the uploader's `unacked` queue until the replay server acknowledges it
//! (after its fsync). When the connection fails, the uploader reconnects with exponential backoff (100 ms
//! doubling to 10 s) and resends everything unacknowledged; the server's `(actor_id, seq)` keys make a
//! resend harmless. A killed actor loses its unfinished episode and whatever was not yet acknowledged;
//! the replay never holds part of an episode.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use proto::v1::learner_client::LearnerClient;
use proto::v1::replay_client::ReplayClient;
use proto::v1::{self, PolicyRequest};
use serde::{Deserialize, Serialize};
use tokio::sync::mpsc;
use tokio_stream::StreamExt;
use tonic::transport::Channel;
use tonic::{Request, Streaming};

use net::{Backoff, CancellationToken};

use contract::{PolicyError, PolicySnapshot};
use policy::rollout::{EpisodeInfo, NoiseConfig, Runner, Wiring, act};
use tasks::{self, TaskConfig};

/// One actor process's config (TOML file, flags and `HIPPO_*` environment).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActorConfig {
    pub task: TaskConfig,
    /// Distinguishes this actor's episodes; with the episode counter it keys every episode. Default:
    /// none, and the process draws a fresh random id at every start (what replicas want). A fixed id asks
    /// replay where its numbering stopped and continues there, so a restart never reuses a key.
    #[serde(default)]
    pub actor_id: Option<u64>,
    /// Replay server URL. Default `http://127.0.0.1:50051`.
    #[serde(default = "default_replay")]
    pub replay: String,
    /// How episodes reach replay: `grpc` (any host) or `ipc` (iceoryx2 shared memory, same host).
    /// Default `grpc`.
    #[serde(default)]
    pub transport: Transport,
    /// The iceoryx2 service name for `ipc`. Default `hippo/replay/insert`.
    #[serde(default = "default_ipc_service")]
    pub ipc_service: String,
    /// Learner URL for policy snapshots; without one the actor acts randomly. Default none.
    #[serde(default)]
    pub learner: Option<String>,
    /// The shared write token for inserts.
    #[serde(default)]
    pub token: Option<String>,
    /// Exploration noise. Default Gaussian 0.1.
    #[serde(default)]
    pub noise: NoiseConfig,
    /// Seeds the episodes and the noise. Default 0.
    #[serde(default)]
    pub seed: u64,
    /// Episodes with random actions before the policy acts (and whenever no snapshot arrived). Default 5.
    #[serde(default = "default_warmup")]
    pub warmup_episodes: u64,
    /// Stop after this many episodes (0: run until stopped). Default 0.
    #[serde(default)]
    pub max_episodes: u64,
    /// Task instances stepped side by side, their policy steps batched into one forward pass (more
    /// steps per second per core; episodes are sent as each batch of them ends). Default 1.
    #[serde(default = "default_envs")]
    pub envs: usize,
    /// Largest gRPC message, bytes. Default 64 MiB.
    #[serde(default = "default_max_message")]
    pub max_message_bytes: usize,
    /// CA certificate (PEM) that `https://` replay and learner URLs are checked against. Default none.
    #[serde(default)]
    pub tls_ca: Option<std::path::PathBuf>,
    /// A file to which every acknowledgement is appended as a line `actor_id seq`: the actor's own record
    /// of what replay promised to keep (`hippo-replay audit` checks replay's log against it). An existing
    /// directory instead gets one file per actor id, `acks-<actor_id>.log` (what replicas sharing a
    /// folder want). Default none.
    #[serde(default)]
    pub ack_log: Option<std::path::PathBuf>,
}

fn default_replay() -> String {
    "http://127.0.0.1:50051".into()
}
fn default_ipc_service() -> String {
    net::ipc::SERVICE.into()
}

/// The episode transport to the replay server.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Transport {
    #[default]
    Grpc,
    Ipc,
}

fn default_envs() -> usize {
    1
}
fn default_warmup() -> u64 {
    5
}
fn default_max_message() -> usize {
    64 << 20
}

/// Throughput counters, shared with the logging loop.
#[derive(Debug, Default)]
pub struct ActorStats {
    pub steps: AtomicU64,
    pub episodes: AtomicU64,
    pub acked: AtomicU64,
    pub policy_version: AtomicU64,
}

/// The appended record of acknowledgements (`ActorConfig::ack_log`). A line is written, unbuffered,
/// after the acknowledgement arrives: a crash between the two leaves an episode stored but not listed,
/// never one listed but not stored.
struct AckLog(Option<std::fs::File>);

impl AckLog {
    fn open(path: Option<&std::path::Path>, actor_id: u64) -> anyhow::Result<Self> {
        let Some(path) = path else { return Ok(AckLog(None)) };
        let path = if path.is_dir() { path.join(format!("acks-{actor_id}.log")) } else { path.to_owned() };
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .map_err(|e| anyhow::anyhow!("cannot open the ack log {}: {e}", path.display()))?;
        Ok(AckLog(Some(file)))
    }

    fn acked(&mut self, actor_id: u64, seq: u64) -> anyhow::Result<()> {
        use std::io::Write;
        if let Some(f) = &mut self.0 {
            f.write_all(format!("{actor_id} {seq}\n").as_bytes())
                .map_err(|e| anyhow::anyhow!("cannot append to the ack log: {e}"))?;
        }
        Ok(())
    }
}

/// Runs until `stop` is cancelled (or `max_episodes` are acknowledged).
pub async fn run(config: ActorConfig, stop: CancellationToken) -> anyhow::Result<Arc<ActorStats>> {
    if !(1..=4096).contains(&config.envs) {
        anyhow::bail!("envs must be between 1 and 4096, got {}", config.envs);
    }
    let instances = (0..config.envs).map(|_| tasks::make(&config.task)).collect::<Result<Vec<_>, _>>()?;
    run_tasks(config, instances, None, stop).await
}

/// [`run`] on task instances the caller built (the Python package's actor passes Gymnasium environments
/// behind [`tasks::Task`]); `config.task` and `config.envs` are not read, everything else is.
///
/// With an `evaluator` instance and a learner, the actor also runs its share of the learner's evaluations
/// on it ([`crate::evaluate`]). Instances of an external environment (`TaskName::External`) send nothing
/// before the learner's snapshot has confirmed their sizes: replay keeps the shape of the first episode
/// it stores, so a wrong one must never be first.
pub async fn run_tasks(
    mut config: ActorConfig,
    instances: Vec<Box<dyn tasks::Task>>,
    evaluator: Option<Box<dyn tasks::Task>>,
    stop: CancellationToken,
) -> anyhow::Result<Arc<ActorStats>> {
    // The actor's own parts stop on this one: the caller's cancels it, and so does the uploader's end.
    let stop = stop.child_token();
    let Some(first) = instances.first() else { anyhow::bail!("an actor needs at least one task instance") };
    let spec = first.spec().clone();
    let task_name = spec.name;
    config.noise.validate().map_err(anyhow::Error::msg)?;
    config.token.as_deref().map_or(Ok(()), net::check_token).map_err(anyhow::Error::msg)?;
    let (actor_id, first_seq) = match config.actor_id {
        Some(id) => (id, next_seq(&config, id, &stop).await?),
        None => (random_actor_id(), 0),
    };
    config.actor_id = Some(actor_id);
    tracing::info!(actor_id, first_seq, task = %task_name, replay = %config.replay, transport = ?config.transport, "actor starting");
    let stats = Arc::new(ActorStats::default());
    let latest: Arc<Mutex<Option<Arc<PolicySnapshot>>>> = Arc::new(Mutex::new(None));
    if task_name == tasks::TaskName::External
        && let Some(url) = &config.learner
    {
        let snapshot = confirmed_snapshot(&config, url, &spec, &stop).await?;
        if let Ok(mut l) = latest.lock() {
            *l = Some(Arc::new(snapshot));
        }
    }
    let evaluations = match (evaluator, config.learner.is_some()) {
        (Some(task), true) => {
            let (config, stop) = (config.clone(), stop.clone());
            Some(tokio::spawn(async move {
                let result = crate::evaluate::serve(config, actor_id, task, stop.clone()).await;
                if result.is_err() {
                    stop.cancel();
                }
                result
            }))
        }
        _ => None,
    };
    if let Some(url) = config.learner.clone() {
        let endpoint = net::endpoint(&url, config.tls_ca.as_deref()).map_err(anyhow::Error::msg)?;
        tokio::spawn(watch_policies(endpoint, Arc::clone(&latest), stop.clone(), config.max_message_bytes));
    }
    let (tx, rx) = mpsc::channel::<contract::Episode>(8);
    let stepper = {
        let (latest, stop, stats, config) = (Arc::clone(&latest), stop.clone(), Arc::clone(&stats), config.clone());
        std::thread::spawn(move || -> anyhow::Result<()> {
            let mut runner =
                Runner::batched(instances, config.noise.clone(), actor_id, config.seed ^ actor_id.rotate_left(17))?;
            runner.set_seq(first_seq);
            let (seed, warmup, max_episodes) = (config.seed, config.warmup_episodes, config.max_episodes);
            let mut wiring = ProcessWiring { latest, stop, stats, tx, first_seq, warmup, max_episodes };
            Ok(act(&mut runner, seed, &mut wiring)?)
        })
    };
    let acks = AckLog::open(config.ack_log.as_deref(), actor_id)?;
    let uploader = match config.transport {
        Transport::Grpc => tokio::spawn(upload(config.clone(), rx, Arc::clone(&stats), acks, stop.clone())),
        Transport::Ipc => {
            let (config, stats, stop) = (config.clone(), Arc::clone(&stats), stop.clone());
            tokio::task::spawn_blocking(move || upload_ipc(config, rx, stats, acks, stop))
        }
    };
    let start = Instant::now();
    let upload_result = log_throughput(uploader, &stop, &stats, actor_id).await;
    stop.cancel();
    match stepper.join() {
        Ok(r) => r?,
        Err(_) => anyhow::bail!("the stepping thread panicked"),
    }
    if let Some(evaluations) = evaluations {
        let reported = evaluations.await??;
        tracing::info!(episodes = reported, "evaluation episodes reported");
    }
    upload_result??;
    tracing::info!(seconds = start.elapsed().as_secs_f64(), "actor stopped");
    Ok(stats)
}

/// The learner's first snapshot, for an external environment's instances: refused unless it trains
/// episodes of `spec`'s observation and action sizes.
async fn confirmed_snapshot(
    config: &ActorConfig,
    url: &str,
    spec: &tasks::TaskSpec,
    stop: &CancellationToken,
) -> anyhow::Result<PolicySnapshot> {
    let snapshot = first_snapshot(config, url, stop).await?;
    let a = &snapshot.arch;
    if (a.obs_dim, a.act_dim) != (spec.obs_dim, spec.act_dim) {
        anyhow::bail!(
            "the learner trains episodes of {} observation and {} action values; this environment's have {} \
             and {}",
            a.obs_dim,
            a.act_dim,
            spec.obs_dim,
            spec.act_dim
        );
    }
    Ok(snapshot)
}

/// Logs the actor's throughput every 10 s until the uploader returns (it sees `stop` too), and gives
/// back what it returned.
async fn log_throughput(
    mut uploader: tokio::task::JoinHandle<anyhow::Result<()>>,
    stop: &CancellationToken,
    stats: &ActorStats,
    actor_id: u64,
) -> Result<anyhow::Result<()>, tokio::task::JoinError> {
    let mut last = (Instant::now(), 0u64);
    let mut throughput = tokio::time::interval(Duration::from_secs(10));
    throughput.tick().await;
    loop {
        tokio::select! {
            r = &mut uploader => return r,
            () = stop.cancelled() => return uploader.await,
            _ = throughput.tick() => {
                let steps = stats.steps.load(Ordering::Relaxed);
                tracing::info!(
                    actor_id,
                    steps,
                    episodes = stats.episodes.load(Ordering::Relaxed),
                    acked = stats.acked.load(Ordering::Relaxed),
                    policy_version = stats.policy_version.load(Ordering::Relaxed),
                    steps_per_s = format!("{:.0}", (steps - last.1) as f64 / last.0.elapsed().as_secs_f64()),
                    "throughput"
                );
                last = (Instant::now(), steps);
            }
        }
    }
}

/// The actor process's [`Wiring`]: the newest snapshot the learner streamed, warm-up counted over this
/// process's own episodes (and random actions until a first snapshot arrives), each finished episode
/// handed to the uploader.
struct ProcessWiring {
    latest: Arc<Mutex<Option<Arc<PolicySnapshot>>>>,
    stop: CancellationToken,
    stats: Arc<ActorStats>,
    tx: mpsc::Sender<contract::Episode>,
    first_seq: u64,
    warmup: u64,
    /// 0: no limit.
    max_episodes: u64,
}

impl Wiring for ProcessWiring {
    fn running(&mut self, runner: &Runner) -> bool {
        !self.stop.is_cancelled() && (self.max_episodes == 0 || runner.seq() - self.first_seq < self.max_episodes)
    }

    fn newest(&mut self) -> Option<Arc<PolicySnapshot>> {
        self.latest.lock().ok().and_then(|s| s.clone())
    }

    fn refused(&mut self, error: PolicyError) -> Result<(), PolicyError> {
        tracing::warn!(error = %error, "refusing a policy snapshot");
        Ok(())
    }

    fn warming_up(&mut self, runner: &Runner) -> bool {
        runner.seq() - self.first_seq < self.warmup || runner.policy_version() == 0
    }

    fn send(&mut self, episode: contract::Episode, _: EpisodeInfo) -> bool {
        self.stats.steps.fetch_add(episode.len() as u64, Ordering::Relaxed);
        self.stats.episodes.fetch_add(1, Ordering::Relaxed);
        self.stats.policy_version.store(episode.policy_version, Ordering::Relaxed);
        self.tx.blocking_send(episode).is_ok()
    }
}

/// A random actor id from the OS's entropy (time and pid mixed in should `/dev/urandom` be missing).
fn random_actor_id() -> u64 {
    use std::io::Read;
    let mut bytes = [0u8; 8];
    let from_os = std::fs::File::open("/dev/urandom").and_then(|mut f| f.read_exact(&mut bytes)).is_ok();
    let mut seed = u64::from_le_bytes(bytes);
    if !from_os {
        let nanos = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos());
        seed ^= (nanos as u64) ^ (u64::from(std::process::id()) << 32);
    }
    tasks::rng::SplitMix64::new(seed).next_u64() >> 1
}

/// Where a fixed actor id's numbering continues: replay's `next_seq` for it. Retries with backoff until
/// replay answers (nothing can be delivered before that anyway).
async fn next_seq(config: &ActorConfig, actor_id: u64, stop: &CancellationToken) -> anyhow::Result<u64> {
    let asking = format!("asking replay where actor {actor_id} stopped");
    until_answered("replay", &asking, stop, || async {
        let mut client = connect(config).await?;
        let info = client.info(v1::InfoRequest { actor_id: Some(actor_id) }).await?.into_inner();
        anyhow::Ok(info.next_seq)
    })
    .await
}

/// `ask`'s answer, asked again with backoff after every failure until `who` answers or `stop` is
/// cancelled; `asking` says in the log what is asked.
async fn until_answered<T, F, Fut>(who: &str, asking: &str, stop: &CancellationToken, mut ask: F) -> anyhow::Result<T>
where
    F: FnMut() -> Fut,
    Fut: std::future::Future<Output = anyhow::Result<T>>,
{
    let mut backoff = Backoff::default();
    loop {
        match ask().await {
            Ok(answer) => return Ok(answer),
            Err(e) if !stop.is_cancelled() => {
                let wait = backoff.next_delay();
                tracing::warn!(error = %e, retry_in_ms = wait.as_millis() as u64, "{asking}");
                tokio::time::sleep(wait).await;
            }
            Err(e) => return Err(e.context(format!("stopped before {who} answered"))),
        }
    }
}

/// Sends episodes over iceoryx2, as many as have finished (up to the client's window of requests of up to
/// a batch each) in flight at once, each until the server answers; those without an answer in 10 s (no server, or a restarting one; a
/// busy server answers within milliseconds, or within seconds while it compacts its log) are sent again
/// after a reconnect with backoff.
fn upload_ipc(
    config: ActorConfig,
    mut episodes: mpsc::Receiver<contract::Episode>,
    stats: Arc<ActorStats>,
    mut acks: AckLog,
    stop: CancellationToken,
) -> anyhow::Result<()> {
    use net::ipc::{Answer, BATCH, IpcClient, WINDOW};
    let token = config.token.clone().unwrap_or_default();
    let mut client: Option<IpcClient> = None;
    let mut backoff = Backoff::default();
    let mut unanswered: Vec<contract::Episode> = Vec::with_capacity(WINDOW * BATCH);
    while let Some(first) = episodes.blocking_recv() {
        unanswered.push(first);
        while unanswered.len() < WINDOW * BATCH
            && let Ok(e) = episodes.try_recv()
        {
            unanswered.push(e);
        }
        while !unanswered.is_empty() {
            if stop.is_cancelled() {
                return Ok(());
            }
            let c = match &client {
                Some(c) => c,
                None => match IpcClient::connect(&config.ipc_service, &token) {
                    Ok(c) => client.insert(c),
                    Err(e) => {
                        let wait = backoff.next_delay();
                        tracing::warn!(error = %e, retry_in_ms = wait.as_millis() as u64, "iceoryx2 service unavailable");
                        std::thread::sleep(wait);
                        continue;
                    }
                },
            };
            let answers = match c.insert_all(&unanswered, Duration::from_secs(10)) {
                Ok(a) => a,
                Err(e) => {
                    tracing::warn!(error = %e, "iceoryx2 insert failed; reconnecting and resending");
                    vec![None; unanswered.len()]
                }
            };
            let (mut kept, mut later, mut silent) = (Vec::new(), None, 0);
            for (episode, answer) in unanswered.drain(..).zip(answers) {
                match answer {
                    Some(Answer::Stored | Answer::Duplicate) => {
                        stats.acked.fetch_add(1, Ordering::Relaxed);
                        acks.acked(episode.actor_id, episode.seq)?;
                    }
                    Some(Answer::Refused(msg)) => anyhow::bail!("replay refused episode {}: {msg}", episode.seq),
                    Some(Answer::Retry(msg)) => {
                        later = Some(msg);
                        kept.push(episode);
                    }
                    // The rate limiter held it as long as a request may wait: again at once.
                    Some(Answer::HeldBack) => kept.push(episode),
                    None => {
                        silent += 1;
                        kept.push(episode);
                    }
                }
            }
            unanswered = kept;
            if unanswered.is_empty() || (silent == 0 && later.is_none()) {
                // All answered, or only held back by the rate limiter (replay did the waiting).
                backoff.reset();
            } else if let Some(msg) = later.filter(|_| silent == 0) {
                // Replay is there but cannot store now (a full disk, say): the same episodes again later.
                let wait = backoff.next_delay();
                tracing::warn!(unstored = unanswered.len(), retry_in_ms = wait.as_millis() as u64, reason = %msg, "replay asked to send again later");
                std::thread::sleep(wait);
            } else {
                tracing::warn!(unanswered = unanswered.len(), "no answer over iceoryx2; reconnecting and resending");
                client = None;
                std::thread::sleep(backoff.next_delay());
            }
        }
    }
    Ok(())
}

/// A stream with episodes outstanding and no acknowledgement for this long is given up and reopened
/// (longer than replay's default 30 s insert hold-back).
const ACK_STALL: Duration = Duration::from_secs(45);

/// At most this many finished episodes wait for replay while it is unreachable.
const MAX_UNACKED: usize = 1024;

/// At most this many episodes are on a stream unacknowledged. Past it the stepping thread waits (on its
/// channel), so an actor that replay's rate limiter holds back acts on with a fresh snapshot rather than
/// piling up episodes of an old one.
const IN_FLIGHT: usize = 4;

/// Streams episodes to the replay server, resending the unacknowledged ones after every reconnect.
async fn upload(
    config: ActorConfig,
    episodes: mpsc::Receiver<contract::Episode>,
    stats: Arc<ActorStats>,
    ack_log: AckLog,
    stop: CancellationToken,
) -> anyhow::Result<()> {
    let mut upload = Upload {
        config,
        episodes,
        stats,
        ack_log,
        stop,
        unacked: VecDeque::new(),
        backoff: Backoff::default(),
        closed: false,
    };
    loop {
        if upload.stop.is_cancelled() || (upload.closed && upload.unacked.is_empty()) {
            return Ok(());
        }
        let client = match connect(&upload.config).await {
            Ok(c) => c,
            Err(e) => {
                upload.unreachable(e).await;
                continue;
            }
        };
        let Some((sender, acks)) = upload.open(client).await? else { continue };
        if upload.stream(sender, acks).await? == StreamEnd::Done {
            return Ok(());
        }
    }
}

/// The gRPC uploader's state across its streams: what is sent but not acknowledged, and whether the
/// stepping thread's channel has closed.
struct Upload {
    config: ActorConfig,
    episodes: mpsc::Receiver<contract::Episode>,
    stats: Arc<ActorStats>,
    ack_log: AckLog,
    stop: CancellationToken,
    unacked: VecDeque<v1::Episode>,
    backoff: Backoff,
    closed: bool,
}

/// How one insert stream ended.
#[derive(Debug, PartialEq, Eq)]
enum StreamEnd {
    /// Stopped, or every episode is acknowledged and no more will come.
    Done,
    /// Broken, stalled or closed by replay: the unacknowledged episodes go again on a new stream.
    Reconnect,
}

impl Upload {
    /// Replay could not be reached: waits out the backoff, then takes in finished episodes while
    /// disconnected, up to a bound; past it the stepping thread waits on its channel instead of the memory
    /// growing for as long as replay is away.
    async fn unreachable(&mut self, error: anyhow::Error) {
        let wait = self.backoff.next_delay();
        tracing::warn!(error = %error, retry_in_ms = wait.as_millis() as u64, "replay unreachable");
        tokio::time::sleep(wait).await;
        while self.unacked.len() < MAX_UNACKED
            && let Ok(e) = self.episodes.try_recv()
        {
            self.unacked.push_back(v1::Episode::from(&e));
        }
    }

    /// Opens an insert stream that starts with every unacknowledged episode and then carries what the
    /// returned sender sends, with the write token. The resends are part of the stream itself: queueing
    /// them into the channel before the call would wait forever once more than the channel holds were
    /// outstanding. `None`: the call failed, after a backoff; an error: the token was refused.
    async fn open(
        &mut self,
        mut client: ReplayClient<Channel>,
    ) -> anyhow::Result<Option<(mpsc::Sender<v1::Episode>, Streaming<v1::InsertAck>)>> {
        let (stream_tx, stream_rx) = mpsc::channel::<v1::Episode>(64);
        let resend = tokio_stream::iter(self.unacked.iter().cloned().collect::<Vec<_>>());
        let mut req = Request::new(resend.chain(tokio_stream::wrappers::ReceiverStream::new(stream_rx)));
        if let Some(t) = &self.config.token {
            match format!("Bearer {t}").parse() {
                Ok(v) => {
                    req.metadata_mut().insert("authorization", v);
                }
                Err(_) => anyhow::bail!("the token contains characters not allowed in a header"),
            }
        }
        match client.insert(req).await {
            Ok(r) => Ok(Some((stream_tx, r.into_inner()))),
            Err(status) if status.code() == tonic::Code::Unauthenticated => {
                anyhow::bail!("replay refused the write token: {}", status.message())
            }
            Err(status) => {
                tracing::warn!(%status, "insert stream failed; reconnecting");
                tokio::time::sleep(self.backoff.next_delay()).await;
                Ok(None)
            }
        }
    }

    /// Sends new episodes on one stream and takes in its acknowledgements until it breaks, stalls, or the
    /// work is done. An error: replay refused an episode, or the ack log could not be written.
    async fn stream(
        &mut self,
        sender: mpsc::Sender<v1::Episode>,
        mut acks: Streaming<v1::InsertAck>,
    ) -> anyhow::Result<StreamEnd> {
        let mut last_ack = Instant::now();
        loop {
            tokio::select! {
                // Stopped: what is not acknowledged is not kept (as for a killed actor); acknowledgements
                // that arrive faster than the stall check's tick must not keep the stop waiting.
                () = self.stop.cancelled() => return Ok(StreamEnd::Done),
                // A new episode only while the stream has room for it, so that it is queued without
                // waiting: a send that waited for replay to read (replay reads on once the episodes
                // before it are stored, which the rate limiter may spread over minutes) would leave the
                // acknowledgements unread and the stall check unchecked all that while. And only while
                // fewer than IN_FLIGHT wait for their acknowledgement.
                next = self.episodes.recv(), if !self.closed && sender.capacity() > 0 && self.unacked.len() < IN_FLIGHT => match next.map(|e| v1::Episode::from(&e)) {
                    Some(e) => {
                        if self.unacked.is_empty() {
                            last_ack = Instant::now(); // the wait for an answer starts now
                        }
                        self.unacked.push_back(e.clone());
                        // This task is the only sender and saw room: the episode is queued at once.
                        if sender.try_send(e).is_err() {
                            return Ok(StreamEnd::Reconnect);
                        }
                    }
                    None => {
                        self.closed = true;
                        if self.unacked.is_empty() { return Ok(StreamEnd::Done); }
                    }
                },
                ack = acks.message() => match ack {
                    Ok(Some(ack)) => {
                        last_ack = Instant::now();
                        self.backoff.reset();
                        if let Some(pos) = self.unacked.iter().position(|e| e.actor_id == ack.actor_id && e.seq == ack.seq) {
                            self.unacked.remove(pos);
                        }
                        self.stats.acked.fetch_add(1, Ordering::Relaxed);
                        self.ack_log.acked(ack.actor_id, ack.seq)?;
                        if self.closed && self.unacked.is_empty() {
                            return Ok(StreamEnd::Done);
                        }
                    }
                    Ok(None) => return Ok(StreamEnd::Reconnect),
                    Err(status) if matches!(status.code(), tonic::Code::InvalidArgument | tonic::Code::FailedPrecondition) => {
                        anyhow::bail!("replay refused an episode: {}", status.message());
                    }
                    Err(status) => {
                        // A full disk (RESOURCE_EXHAUSTED), a restarting server, a failing write: the
                        // unacknowledged episodes go again on a new stream, after a backoff that only
                        // an acknowledgement resets.
                        let wait = self.backoff.next_delay();
                        tracing::warn!(%status, unacked = self.unacked.len(), retry_in_ms = wait.as_millis() as u64, "insert stream broke; resending on a new one");
                        tokio::time::sleep(wait).await;
                        return Ok(StreamEnd::Reconnect);
                    }
                },
                _ = tokio::time::sleep(Duration::from_millis(200)) => {
                    if self.stop.is_cancelled() { return Ok(StreamEnd::Done); }
                    // Replay answers within its insert timeout (or within seconds while it compacts); a
                    // stream silent for longer than that with episodes outstanding is broken.
                    if !self.unacked.is_empty() && last_ack.elapsed() > ACK_STALL {
                        tracing::warn!(unacked = self.unacked.len(), seconds = ACK_STALL.as_secs(), "no acknowledgement; reconnecting and resending");
                        return Ok(StreamEnd::Reconnect);
                    }
                }
            }
        }
    }
}

async fn connect(config: &ActorConfig) -> anyhow::Result<ReplayClient<Channel>> {
    let limit = config.max_message_bytes;
    let channel =
        net::endpoint(&config.replay, config.tls_ca.as_deref()).map_err(anyhow::Error::msg)?.connect().await?;
    Ok(ReplayClient::new(channel).max_decoding_message_size(limit).max_encoding_message_size(limit))
}

/// The learner's newest snapshot, asked for with backoff until the learner answers.
async fn first_snapshot(config: &ActorConfig, url: &str, stop: &CancellationToken) -> anyhow::Result<PolicySnapshot> {
    let endpoint = net::endpoint(url, config.tls_ca.as_deref()).map_err(anyhow::Error::msg)?;
    until_answered("the learner", "asking the learner for its policy", stop, || async {
        let channel = endpoint.connect().await?;
        let mut client = LearnerClient::new(channel).max_decoding_message_size(config.max_message_bytes);
        let wire = client.get_policy(PolicyRequest { min_version: 0 }).await?.into_inner();
        anyhow::Ok(PolicySnapshot::try_from(wire)?)
    })
    .await
}

/// Keeps `latest` at the learner's newest snapshot, reconnecting with backoff.
async fn watch_policies(
    endpoint: tonic::transport::Endpoint,
    latest: Arc<Mutex<Option<Arc<PolicySnapshot>>>>,
    stop: CancellationToken,
    limit: usize,
) {
    let mut backoff = Backoff::default();
    while !stop.is_cancelled() {
        let result: anyhow::Result<()> = async {
            let channel = endpoint.connect().await?;
            let mut client = LearnerClient::new(channel).max_decoding_message_size(limit);
            let have = latest.lock().ok().and_then(|s| s.as_ref().map(|s| s.version)).unwrap_or(0);
            let mut stream = client.watch_policy(PolicyRequest { min_version: have }).await?.into_inner();
            backoff.reset();
            while let Some(wire) = stream.message().await? {
                let snapshot = PolicySnapshot::try_from(wire)?;
                if let Ok(mut l) = latest.lock() {
                    *l = Some(Arc::new(snapshot));
                }
                if stop.is_cancelled() {
                    break;
                }
            }
            Ok(())
        }
        .await;
        if let Err(e) = result {
            tracing::debug!(error = %e, "policy stream ended; reconnecting");
        }
        tokio::select! {
            () = stop.cancelled() => {}
            _ = tokio::time::sleep(backoff.next_delay()) => {}
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_ack_log_appends_a_line_per_acknowledgement_to_a_file_or_to_a_file_per_actor_in_a_folder() {
        let dir = std::env::temp_dir().join(format!("hippo-ack-log-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let mut log = AckLog::open(Some(&dir), 7).unwrap();
        log.acked(7, 0).unwrap();
        log.acked(7, 1).unwrap();
        drop(log);
        // A restart with the same id appends.
        AckLog::open(Some(&dir), 7).unwrap().acked(7, 2).unwrap();
        assert_eq!(std::fs::read_to_string(dir.join("acks-7.log")).unwrap(), "7 0\n7 1\n7 2\n");
        let file = dir.join("mine.txt");
        AckLog::open(Some(&file), 9).unwrap().acked(9, 4).unwrap();
        assert_eq!(std::fs::read_to_string(&file).unwrap(), "9 4\n");
        let err = AckLog::open(Some(&dir.join("no/such/dir/acks")), 1).err().expect("an unopenable path is refused");
        assert!(err.to_string().contains("ack log"), "{err}");
        AckLog::open(None, 1).unwrap().acked(1, 1).unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
