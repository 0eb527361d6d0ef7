//! The replay server: the [`EpisodeBuffer`] behind gRPC, made durable by the [`EpisodeLog`].
//!
//! - `Insert` (client stream → ack stream) requires the shared write token (`authorization: Bearer
//!   <token>`). Each episode is validated, checked against the stored keys (a resend is acknowledged as a
//!   duplicate and changes nothing), appended to the log and fsynced, inserted, then acknowledged. The
//!   episodes that arrive together (those a gRPC stream has already delivered, the iceoryx2 requests
//!   waiting at once) share one write and one fsync — a group commit — and each still gets its own answer.
//! - `Sample` draws whole episodes uniformly once the rate limiter allows it: at least `min_episodes`
//!   stored, and with `samples_per_insert` set, sampled episodes may run ahead of
//!   `samples_per_insert * inserted` by at most `spi_tolerance`. A blocked call waits up to its timeout.
//! - The same ratio holds inserts back: once `min_episodes` are stored, an insert waits (up to
//!   `insert_timeout_ms`, then `DEADLINE_EXCEEDED`; nothing stored) while the sampler lags more than
//!   `spi_tolerance` behind. Actors wait for their acknowledgements, so they slow to the learner's pace.
//! - `Info` reports sizes, the actor ids seen and, for an asked actor id, the seq it should continue at. Health and reflection are served beside it.
//!
//! Errors map to gRPC codes in one place ([`Refusal`]); nothing is stored when an insert is refused.

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::pin::Pin;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use proto::v1::replay_server::{Replay, ReplayServer};
use proto::v1::{self, InfoRequest, InsertAck, ReplayInfo, SampleRequest, SampleResponse};
use serde::{Deserialize, Serialize};
use tokio::net::TcpListener;
use tokio::sync::{Notify, mpsc};
use tokio_stream::Stream;
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Request, Response, Status, Streaming};

use crate::log::{Compaction, EpisodeLog};
use crate::turns::Turns;
use crate::{Episode, EpisodeBuffer, EpisodeError, Inserted, Sampling};

/// The replay server's config (`[replay]`-less TOML file, flags and `HIPPO_*` environment override it).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ReplayConfig {
    /// Address to listen on. Default `127.0.0.1:50051` (loopback only).
    pub listen: SocketAddr,
    /// Directory of the episode log. Default `replay-data`.
    pub data_dir: PathBuf,
    /// Capacity in steps; the oldest episodes are evicted first. Default 1 000 000.
    pub capacity_steps: usize,
    /// Episodes stored before `Sample` answers. Default 1.
    pub min_episodes: usize,
    /// Sampled episodes per inserted episode (per inserted step with `insert_unit = "steps"`) that the
    /// rate limiter keeps (both ways: samples wait when ahead, inserts when behind); 0 turns the ratio
    /// off. Default 0.
    pub samples_per_insert: f64,
    /// What the ratio counts as one insert: `"episodes"` (default), or `"steps"` for environments whose
    /// episodes vary in length (ones that terminate), so that the learner's updates keep pace with the
    /// steps the actors take rather than with their episodes.
    pub insert_unit: InsertUnit,
    /// How far (in sampled episodes) sampling may run ahead of or behind the ratio; at least
    /// `samples_per_insert`. Default 1000.
    pub spi_tolerance: f64,
    /// Longest an insert waits for the rate limiter before it is refused with DEADLINE_EXCEEDED, ms.
    /// Default 30 000.
    pub insert_timeout_ms: u64,
    /// Largest gRPC message accepted or sent, bytes (pixel episodes exceed tonic's 4 MiB). Default 64 MiB.
    pub max_message_bytes: usize,
    /// Longest a `Sample` call waits when its request gives no timeout, ms. Default 10 000.
    pub default_sample_timeout_ms: u64,
    /// The shared write token (or set `HIPPO_TOKEN`). Required unless `allow_unauthenticated`.
    pub token: Option<String>,
    /// Accept writes without a token (local experiments only). Default false.
    pub allow_unauthenticated: bool,
    /// fsync the log before acknowledging (the durability guarantee). Turn off only to benchmark the
    /// transports themselves. Default true.
    pub fsync: bool,
    /// Also ingest over iceoryx2 shared memory (same-host actors). Default true.
    pub ipc: bool,
    /// The iceoryx2 service name. Default `hippo/replay/insert`.
    pub ipc_service: String,
    /// Serve gRPC over TLS with this certificate (PEM; with `tls_key`). Default none: plain text.
    pub tls_cert: Option<PathBuf>,
    /// The TLS certificate's private key (PEM).
    pub tls_key: Option<PathBuf>,
    /// Serve Prometheus metrics (HTTP, `GET /metrics`) on this address. Default none: no metrics server.
    pub metrics_listen: Option<SocketAddr>,
}

/// What the rate limiter's ratio counts as one insert ([`ReplayConfig::insert_unit`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum InsertUnit {
    /// One stored episode.
    #[default]
    Episodes,
    /// One stored step.
    Steps,
}

impl InsertUnit {
    /// `episode` measured in this unit.
    fn of(self, episode: &Episode) -> u64 {
        match self {
            InsertUnit::Episodes => 1,
            InsertUnit::Steps => episode.len() as u64,
        }
    }

    /// What `buffer` has stored over its log's life, in this unit.
    fn inserted(self, buffer: &EpisodeBuffer) -> u64 {
        match self {
            InsertUnit::Episodes => buffer.inserted_episodes(),
            InsertUnit::Steps => buffer.inserted_steps(),
        }
    }

    fn name(self) -> &'static str {
        match self {
            InsertUnit::Episodes => "episode",
            InsertUnit::Steps => "step",
        }
    }
}

impl Default for ReplayConfig {
    fn default() -> Self {
        ReplayConfig {
            listen: SocketAddr::from(([127, 0, 0, 1], 50051)),
            data_dir: PathBuf::from("replay-data"),
            capacity_steps: 1_000_000,
            min_episodes: 1,
            samples_per_insert: 0.0,
            insert_unit: InsertUnit::Episodes,
            spi_tolerance: 1000.0,
            insert_timeout_ms: 30_000,
            max_message_bytes: 64 << 20,
            default_sample_timeout_ms: 10_000,
            token: None,
            allow_unauthenticated: false,
            fsync: true,
            ipc: true,
            ipc_service: net::ipc::SERVICE.to_owned(),
            tls_cert: None,
            tls_key: None,
            metrics_listen: None,
        }
    }
}

impl ReplayConfig {
    pub fn validate(&self) -> Result<(), String> {
        if self.capacity_steps == 0 {
            return Err("capacity_steps must be positive".into());
        }
        if !(self.samples_per_insert >= 0.0 && self.spi_tolerance >= 0.0) {
            return Err("samples_per_insert and spi_tolerance must be >= 0".into());
        }
        if self.samples_per_insert > 0.0 && self.spi_tolerance < self.samples_per_insert {
            return Err(format!(
                "spi_tolerance ({}) must be at least samples_per_insert ({}), or inserts and samples could block each other",
                self.spi_tolerance, self.samples_per_insert
            ));
        }
        if self.max_message_bytes < 1024 {
            return Err("max_message_bytes must be at least 1024".into());
        }
        net::tls_pair(self.tls_cert.as_deref(), self.tls_key.as_deref())?;
        if self.token.as_deref().is_none_or(str::is_empty) && !self.allow_unauthenticated {
            return Err("a write token is required: set token in the config or HIPPO_TOKEN (or allow_unauthenticated = true for local experiments)".into());
        }
        self.token.as_deref().map_or(Ok(()), net::check_token)
    }
}

/// Why a request was refused, mapped to its gRPC status in one place.
#[derive(Debug, thiserror::Error)]
pub enum Refusal {
    #[error("missing or wrong write token")]
    Unauthenticated,
    #[error("invalid episode (actor {actor_id}, seq {seq}): {source}")]
    Invalid { actor_id: u64, seq: u64, source: EpisodeError },
    #[error("episode log: {0}")]
    Storage(#[from] std::io::Error),
    #[error("replay's disk is full ({0}); nothing of this write was stored: send it again later")]
    DiskFull(std::io::Error),
    #[error("rate limited: {0}")]
    RateLimited(String),
    #[error("batch must be between 1 and {max}, got {got}")]
    BadBatch { got: u32, max: u32 },
    #[error("replay state is unavailable (a previous request panicked)")]
    Poisoned,
}

impl From<Refusal> for Status {
    fn from(r: Refusal) -> Status {
        let msg = r.to_string();
        match r {
            Refusal::Unauthenticated => Status::unauthenticated(msg),
            Refusal::Invalid { source: EpisodeError::Shape { .. } | EpisodeError::TooLong { .. }, .. } => {
                Status::failed_precondition(msg)
            }
            Refusal::Invalid { .. } | Refusal::BadBatch { .. } => Status::invalid_argument(msg),
            Refusal::Storage(_) | Refusal::Poisoned => Status::internal(msg),
            Refusal::DiskFull(_) => Status::resource_exhausted(msg),
            Refusal::RateLimited(_) => Status::deadline_exceeded(msg),
        }
    }
}

impl Refusal {
    /// A storage error as the refusal it is: a full disk (or quota) apart from every other failure.
    fn storage(e: std::io::Error) -> Refusal {
        use std::io::ErrorKind::{QuotaExceeded, StorageFull};
        if matches!(e.kind(), StorageFull | QuotaExceeded) { Refusal::DiskFull(e) } else { Refusal::Storage(e) }
    }

    /// The same refusal again, for a repeat of the episode it refused.
    fn again(&self) -> Refusal {
        let io = |e: &std::io::Error| std::io::Error::new(e.kind(), e.to_string());
        match self {
            Refusal::Unauthenticated => Refusal::Unauthenticated,
            Refusal::Invalid { actor_id, seq, source } => {
                Refusal::Invalid { actor_id: *actor_id, seq: *seq, source: source.clone() }
            }
            Refusal::Storage(e) => Refusal::Storage(io(e)),
            Refusal::DiskFull(e) => Refusal::DiskFull(io(e)),
            Refusal::RateLimited(m) => Refusal::RateLimited(m.clone()),
            Refusal::BadBatch { got, max } => Refusal::BadBatch { got: *got, max: *max },
            Refusal::Poisoned => Refusal::Poisoned,
        }
    }

    /// The same episode may be accepted later, unchanged (a full disk, a failing write, the rate
    /// limiter): the sender should keep it and send it again.
    pub fn is_transient(&self) -> bool {
        matches!(self, Refusal::Storage(_) | Refusal::DiskFull(_) | Refusal::RateLimited(_))
    }
}

/// Largest batch one `Sample` may ask for.
pub const MAX_BATCH: u32 = 4096;
/// At most this many episodes, and about this many bytes of observations, share one group commit.
const MAX_GROUP: usize = 64;
const MAX_GROUP_BYTES: usize = 32 << 20;

/// iceoryx2 requests that arrived together, decoded and checked ([`ReplayService::prepare_ipc`]), ready
/// for their group commit ([`ReplayService::commit_ipc`]).
#[derive(Debug)]
pub struct IpcGroup {
    /// Per request: its answer where it is already known (undecodable, a wrong token), else `None`.
    answers: Vec<Option<(net::ipc::Answer, u64, u64)>>,
    /// The episodes of the `None`s, in order, with their checks.
    episodes: Vec<Episode>,
    validity: Vec<Result<(), EpisodeError>>,
}

struct State {
    buffer: EpisodeBuffer,
    log: EpisodeLog,
    sampled_episodes: u64,
    sampled_batches: u64,
    /// Per actor id: one past the highest seq stored.
    next_seq: BTreeMap<u64, u64>,
    rng: u64,
    storage: StorageHealth,
    /// What this start's recovery found damaged in the log.
    damage: Vec<crate::log::Damage>,
    /// Which actor's insert the rate limiter lets through next.
    turns: Turns,
}

/// Failed log writes, logged as they begin, at most every 10 s while they go on, and when they end.
#[derive(Debug, Default)]
struct StorageHealth {
    /// Episodes refused since the last log line, and when that line was written (`None` while writes
    /// succeed).
    refused: u64,
    warned: Option<std::time::Instant>,
    /// When a compaction with no room for its copy was last logged.
    no_room_warned: Option<std::time::Instant>,
}

impl StorageHealth {
    fn failed(&mut self, e: &std::io::Error, episodes: usize) {
        self.refused += episodes as u64;
        if self.warned.is_none_or(|t| t.elapsed() >= Duration::from_secs(10)) {
            tracing::warn!(error = %e, refused_episodes = self.refused, "the episode log cannot be written: inserts are refused until it can");
            self.refused = 0;
            self.warned = Some(std::time::Instant::now());
        }
    }

    /// A compaction that is due but whose copy the disk has no room for.
    fn no_room(&mut self, free: u64, needed: u64) {
        if self.no_room_warned.is_none_or(|t| t.elapsed() >= Duration::from_secs(10)) {
            tracing::warn!(
                free_bytes = free,
                needed_bytes = needed,
                "the episode log is due for compaction, but its disk has no room for the copy of the live episodes: \
                 once the disk is full, inserts are refused until space is freed or --capacity-steps is lowered"
            );
            self.no_room_warned = Some(std::time::Instant::now());
        }
    }

    fn succeeded(&mut self) {
        if self.warned.is_some() {
            tracing::info!(refused_episodes = self.refused, "the episode log is written again");
            self.refused = 0;
            self.warned = None;
        }
    }
}

impl State {
    /// What this start's recovery found damaged: records and bytes (for `Info` and `/metrics`).
    fn damaged(&self) -> (u64, u64) {
        (self.damage.iter().map(|d| d.records as u64).sum(), self.damage.iter().map(|d| d.bytes).sum())
    }

    /// Notes that `(actor_id, seq)` is stored: that actor's numbering continues after it.
    fn stored_seq(&mut self, actor_id: u64, seq: u64) {
        crate::log::mark(&mut self.next_seq, actor_id, seq.saturating_add(1));
    }
}

/// The resends replay stored once and the episodes it refused, by reason, since it started: for
/// `Info`, `hippo status` and the chaos audit.
#[derive(Debug, Default)]
struct Counters {
    /// Episodes it already held, answered as duplicates (an actor's resend, or a repeat within a group).
    resends: AtomicU64,
    /// Refused for their shape or structure (dimensions, lengths, ends, an undecodable request).
    shape: AtomicU64,
    /// Refused for a value that is not finite.
    values: AtomicU64,
    /// Refused for a missing or wrong token (per request: a gRPC stream, an iceoryx2 request).
    token: AtomicU64,
    /// Refused for their size (past the largest episode, the buffer's capacity or the message limit).
    size: AtomicU64,
}

impl Counters {
    fn refused(&self, e: &EpisodeError) {
        let counter = match e {
            EpisodeError::NonFinite { .. } => &self.values,
            EpisodeError::TooLarge { .. } | EpisodeError::TooLong { .. } => &self.size,
            _ => &self.shape,
        };
        counter.fetch_add(1, Ordering::Relaxed);
    }

    /// Counts the answers of one group.
    fn answered(&self, answers: &[Option<Result<InsertAck, Refusal>>]) {
        for answer in answers.iter().flatten() {
            match answer {
                Ok(ack) if ack.duplicate => {
                    self.resends.fetch_add(1, Ordering::Relaxed);
                }
                Err(Refusal::Invalid { source, .. }) => self.refused(source),
                _ => {}
            }
        }
    }
}

/// The gRPC service over the shared state.
#[derive(Clone)]
pub struct ReplayService {
    config: Arc<ReplayConfig>,
    state: Arc<Mutex<State>>,
    inserted: Arc<Notify>,
    /// Signalled after every sample, for inserts the rate limiter holds back.
    sampled: Arc<std::sync::Condvar>,
    /// True once the server begins to shut down: held-back inserts give up and insert streams end, so
    /// the graceful shutdown does not wait for actors' endless streams.
    closing: Arc<tokio::sync::watch::Sender<bool>>,
    counters: Arc<Counters>,
}

/// What [`ReplayService::admit`] decided for a group commit's episodes.
struct Admitted {
    /// One per episode up to `rest_from`, in order; `None` for those taken (answered once committed) and
    /// for repeats.
    answers: Vec<Option<Result<InsertAck, Refusal>>>,
    /// The episodes that go into the log, as indices into the group.
    take: Vec<usize>,
    /// Episodes that repeat one taken before them in the group, `(i, j)`: answered as `j` is, once it is
    /// committed (a duplicate of an episode that then fails is not stored either).
    repeats: Vec<(usize, usize)>,
    /// The first episode the rate limiter held back behind the others: it and those after it are offered
    /// again.
    rest_from: usize,
}

/// The samples-per-insert limiter's view of one group commit.
struct Limiter<'a> {
    config: &'a ReplayConfig,
    episodes: &'a [Episode],
}

impl Limiter<'_> {
    fn on(&self) -> bool {
        self.config.samples_per_insert > 0.0
    }

    /// Whether the sampler lags too far behind. `pending`: the episodes of this group taken but not
    /// inserted yet, counted as inserted. In episodes the one asking counts too; in steps it does not, so
    /// that a long episode never waits on a sampler that waits for it (the two sides' conditions exclude
    /// each other, as in `try_sample`).
    fn behind(&self, st: &State, pending: &[usize]) -> bool {
        let unit = self.config.insert_unit;
        let pending_units: u64 = pending.iter().map(|&j| unit.of(&self.episodes[j])).sum();
        let own = u64::from(unit == InsertUnit::Episodes);
        self.on()
            && st.buffer.len() + pending.len() >= self.config.min_episodes
            && (unit.inserted(&st.buffer) + pending_units + own) as f64 * self.config.samples_per_insert
                - st.sampled_episodes as f64
                > self.config.spi_tolerance
    }

    /// Whether `actor`'s episode must wait: the limiter is closed, or it is open but another actor that is
    /// waiting has the turn ([`Turns`]). A waiting actor is noted in line.
    fn held(&self, st: &mut State, pending: &[usize], actor: u64) -> bool {
        if !self.on() {
            return false;
        }
        let now = std::time::Instant::now();
        let closed = self.behind(st, pending);
        let turn = st.turns.may_go(actor, now);
        if closed {
            st.turns.waits(actor, now);
        }
        closed || !turn
    }

    /// The refusal's message for an episode held back `hold`.
    fn why_held(&self, st: &State, hold: Duration) -> String {
        let unit = self.config.insert_unit;
        format!(
            "insert held back {} ms: the sampler is more than {} episodes behind {} samples per inserted {} ({} sampled for {} {}s inserted)",
            hold.as_millis(),
            self.config.spi_tolerance,
            self.config.samples_per_insert,
            unit.name(),
            st.sampled_episodes,
            unit.inserted(&st.buffer),
            unit.name()
        )
    }
}

/// Compacts the log if it is due, after a write (or a failed one).
fn compact_if_due(st: &mut State) {
    let State { log, buffer, next_seq, storage, .. } = st;
    match log.maybe_compact(buffer, next_seq) {
        Ok(Compaction::Done) => tracing::info!(bytes = log.len_bytes(), "episode log compacted"),
        Ok(Compaction::NotDue) => {}
        Ok(Compaction::NoRoom { free, needed }) => storage.no_room(free, needed),
        // The episodes are durable in the old log (the failed copy is deleted); the next write tries
        // again.
        Err(e) => tracing::error!(error = %e, "episode log compaction failed"),
    }
}

impl std::fmt::Debug for ReplayService {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ReplayService").field("config", &self.config).finish_non_exhaustive()
    }
}

impl ReplayService {
    /// Opens the log in `config.data_dir` and recovers every acknowledged episode from it.
    pub fn open(config: ReplayConfig) -> Result<Self, String> {
        config.validate()?;
        let mut buffer = EpisodeBuffer::new(config.capacity_steps);
        let (log, recovery) = EpisodeLog::open(&config.data_dir, &mut buffer)
            .map_err(|e| format!("opening the episode log in {}: {e}", config.data_dir.display()))?;
        tracing::info!(
            records = recovery.records,
            discarded_bytes = recovery.discarded_bytes,
            episodes = buffer.len(),
            steps = buffer.steps(),
            "episode log recovered"
        );
        for d in &recovery.damage {
            let keys: Vec<String> = d.keys.iter().map(|(a, s)| format!("{a}/{s}")).collect();
            tracing::warn!(
                offset = d.offset,
                bytes = d.bytes,
                records = d.records,
                lost_episodes = %keys.join(" "),
                saved_to = %d.saved_to.as_deref().map(|p| p.display().to_string()).unwrap_or_default(),
                "damaged bytes in the episode log: the records they held are lost (the episodes named by actor/seq), \
                 every record after them was recovered, and the bytes moved to the side file"
            );
        }
        if recovery.upgraded {
            tracing::info!("episode log rewritten in the current format");
        }
        // Every actor that ever stored here, also those whose episodes were all evicted since.
        let next_seq = recovery.next_seq;
        let damage = recovery.damage;
        // The rate limiter balances what arrives from this start on: the recovered episodes count as
        // sampled at the ratio already. (Counting none as sampled would hold every insert back after a
        // restart until the learner had drawn `samples_per_insert` times the whole log again.)
        let sampled_episodes = (config.samples_per_insert * config.insert_unit.inserted(&buffer) as f64).ceil() as u64;
        let state = State {
            buffer,
            log,
            sampled_episodes,
            sampled_batches: 0,
            next_seq,
            rng: 0x9E37_79B9,
            storage: StorageHealth::default(),
            damage,
            turns: Turns::default(),
        };
        Ok(ReplayService {
            config: Arc::new(config),
            state: Arc::new(Mutex::new(state)),
            inserted: Arc::new(Notify::new()),
            sampled: Arc::new(std::sync::Condvar::new()),
            counters: Arc::new(Counters::default()),
            closing: Arc::new(tokio::sync::watch::Sender::new(false)),
        })
    }

    fn authorized<T>(&self, req: &Request<T>) -> Result<(), Refusal> {
        let allowed = self.token_holds(req);
        if allowed.is_err() {
            self.counters.token.fetch_add(1, Ordering::Relaxed);
        }
        allowed
    }

    fn token_holds<T>(&self, req: &Request<T>) -> Result<(), Refusal> {
        let Some(token) = self.config.token.as_deref().filter(|t| !t.is_empty()) else {
            return if self.config.allow_unauthenticated { Ok(()) } else { Err(Refusal::Unauthenticated) };
        };
        let given = req.metadata().get("authorization").and_then(|v| v.to_str().ok());
        match given.and_then(|v| v.strip_prefix("Bearer ")) {
            Some(t) if constant_time_eq(t.as_bytes(), token.as_bytes()) => Ok(()),
            _ => Err(Refusal::Unauthenticated),
        }
    }

    /// Validates, logs and stores episodes, with one log write and one fsync for all that are stored (a
    /// group commit): each gets its own answer, in order, exactly as if it had come alone, and none is
    /// answered before every stored one is durable. When the samples-per-insert limiter would hold an
    /// episode back, the ones before it are committed and answered first: the answers cover a prefix, and
    /// the episodes after it come back to be offered again. Blocking: runs on the blocking pool or the
    /// iceoryx2 thread.
    fn insert_durable_all(&self, episodes: Vec<Episode>) -> (Vec<Result<InsertAck, Refusal>>, Vec<Episode>) {
        self.insert_durable_within(episodes, Duration::from_millis(self.config.insert_timeout_ms))
    }

    /// [`Self::insert_durable_all`], holding the group's first episode back for the rate limiter at most
    /// `hold`.
    fn insert_durable_within(
        &self,
        episodes: Vec<Episode>,
        hold: Duration,
    ) -> (Vec<Result<InsertAck, Refusal>>, Vec<Episode>) {
        // The per-value checks (NaN, lengths) need no state: done before the lock is taken.
        let validity = episodes.iter().map(Episode::validate).collect();
        self.insert_validated_within(episodes, validity, hold)
    }

    /// [`Self::insert_durable_within`] with each episode's [`Episode::validate`] already done: admits the
    /// group's episodes one by one under the lock ([`Self::admit`]), writes the admitted ones to the log
    /// with one fsync and then stores them ([`Self::commit`]), and answers every episode in order.
    fn insert_validated_within(
        &self,
        mut episodes: Vec<Episode>,
        validity: Vec<Result<(), EpisodeError>>,
        hold: Duration,
    ) -> (Vec<Result<InsertAck, Refusal>>, Vec<Episode>) {
        let poisoned = |episodes: &[Episode]| (episodes.iter().map(|_| Err(Refusal::Poisoned)).collect(), Vec::new());
        let Ok(st) = self.state.lock() else { return poisoned(&episodes) };
        // Nothing of this group is stored yet when admitting fails: refuse all of it.
        let Some((mut st, admitted)) = self.admit(st, &episodes, validity, hold) else { return poisoned(&episodes) };
        let Admitted { mut answers, mut take, repeats, rest_from } = admitted;
        let rest = episodes.split_off(rest_from);
        // Whether the log was written to (or tried): then it may be due for compaction.
        let wrote = !take.is_empty();
        self.commit(&mut st, episodes, &mut take, &mut answers);
        for (i, j) in repeats {
            answers[i] = match &answers[j] {
                Some(Ok(ack)) => Some(Ok(InsertAck { duplicate: true, ..*ack })),
                Some(Err(e)) => Some(Err(e.again())),
                None => None,
            };
        }
        // Also after a failed write: a full disk may be one whose evicted episodes a compaction frees.
        if wrote {
            compact_if_due(&mut st);
        }
        drop(st);
        if !take.is_empty() {
            self.inserted.notify_waiters();
            // The actor next in line may go now, if the limiter is open.
            if self.config.samples_per_insert > 0.0 {
                self.sampled.notify_all();
            }
        }
        self.counters.answered(&answers);
        (answers.into_iter().map(|a| a.unwrap_or(Err(Refusal::Poisoned))).collect(), rest)
    }

    /// Checks the group's episodes one by one exactly as if each came alone, and decides for each: refused
    /// (invalid, a shape other than the buffer's or the group's), stored already, a repeat of one taken
    /// before it in the group, or taken into the log. When the rate limiter holds an episode back, the
    /// ones before it go on to be committed and answered, and it and those after it come back to be
    /// offered again; the group's first one waits (unlocked) at most `hold`. `None`: the lock was poisoned
    /// while the first one waited.
    fn admit<'a>(
        &self,
        mut st: MutexGuard<'a, State>,
        episodes: &[Episode],
        mut validity: Vec<Result<(), EpisodeError>>,
        hold: Duration,
    ) -> Option<(MutexGuard<'a, State>, Admitted)> {
        let limiter = Limiter { config: &self.config, episodes };
        let mut admitted = Admitted {
            answers: Vec::with_capacity(episodes.len()),
            take: Vec::new(),
            repeats: Vec::new(),
            rest_from: episodes.len(),
        };
        let Admitted { answers, take, repeats, rest_from } = &mut admitted;
        for (i, episode) in episodes.iter().enumerate() {
            let (actor_id, seq) = (episode.actor_id, episode.seq);
            let invalid = |source| Refusal::Invalid { actor_id, seq, source };
            if let Err(e) = std::mem::replace(&mut validity[i], Ok(())) {
                answers.push(Some(Err(invalid(e))));
                continue;
            }
            if st.buffer.contains(actor_id, seq) {
                answers.push(Some(Ok(InsertAck { actor_id, seq, duplicate: true })));
                continue;
            }
            if let Some(&j) = take.iter().find(|&&j| episodes[j].actor_id == actor_id && episodes[j].seq == seq) {
                repeats.push((i, j));
                answers.push(None);
                continue;
            }
            // Shape and size checks before the log sees it, so a refused episode is never written. Into an
            // empty buffer, the group's first episode sets the shape the others must have.
            let group_shape = take.first().map(|&j| (episodes[j].obs_dim, episodes[j].act_dim));
            let checked = st.buffer.check(episode).and_then(|()| match group_shape {
                Some((want_obs, want_act)) if (episode.obs_dim, episode.act_dim) != (want_obs, want_act) => {
                    Err(EpisodeError::Shape { got_obs: episode.obs_dim, got_act: episode.act_dim, want_obs, want_act })
                }
                _ => Ok(()),
            });
            if let Err(e) = checked {
                answers.push(Some(Err(invalid(e))));
                continue;
            }
            // The samples-per-insert limiter: while the sampler lags too far behind, or another actor
            // has the turn, wait (unlocked) — but first let the episodes before this one be committed
            // and answered.
            if limiter.held(&mut st, take, actor_id) && !answers.is_empty() {
                *rest_from = i;
                break;
            }
            let (guard, verdict) = self.wait_for_turn(st, &limiter, take, episode, hold)?;
            st = guard;
            if verdict.is_none() {
                if limiter.on() {
                    st.turns.went(actor_id);
                }
                take.push(i);
            }
            answers.push(verdict);
        }
        Some((st, admitted))
    }

    /// Waits, unlocked, while the rate limiter holds `episode` back, at most `hold`: `None` once it may go
    /// into the log; an answer if replay began shutting down, the wait ran out, or another request
    /// stored the same episode meanwhile. `None` (the outer one): the lock was poisoned while it waited.
    fn wait_for_turn<'a>(
        &self,
        mut st: MutexGuard<'a, State>,
        limiter: &Limiter<'_>,
        pending: &[usize],
        episode: &Episode,
        hold: Duration,
    ) -> Option<(MutexGuard<'a, State>, Option<Result<InsertAck, Refusal>>)> {
        let (actor_id, seq) = (episode.actor_id, episode.seq);
        let start = std::time::Instant::now();
        while limiter.held(&mut st, pending, actor_id) {
            if *self.closing.borrow() {
                return Some((st, Some(Err(Refusal::RateLimited("replay is shutting down".into())))));
            }
            if start.elapsed() >= hold {
                let why = limiter.why_held(&st, hold);
                return Some((st, Some(Err(Refusal::RateLimited(why)))));
            }
            st = self.sampled.wait_timeout(st, Duration::from_millis(200)).ok()?.0;
            if st.buffer.contains(actor_id, seq) {
                return Some((st, Some(Ok(InsertAck { actor_id, seq, duplicate: true }))));
            }
        }
        Some((st, None))
    }

    /// Writes the episodes `take` (indices into `episodes`) to the log as one append with one fsync, then
    /// inserts them into the buffer and answers each. A failed write refuses all of them, stores none,
    /// and clears `take`.
    fn commit(
        &self,
        st: &mut State,
        episodes: Vec<Episode>,
        take: &mut Vec<usize>,
        answers: &mut [Option<Result<InsertAck, Refusal>>],
    ) {
        if take.is_empty() {
            return;
        }
        let batch: Vec<&Episode> = take.iter().map(|&i| &episodes[i]).collect();
        if let Err(e) = st.log.append_all(&batch, self.config.fsync) {
            let msg = e.to_string();
            for &i in take.iter() {
                answers[i] = Some(Err(Refusal::storage(std::io::Error::new(e.kind(), msg.clone()))));
            }
            st.storage.failed(&e, take.len());
            take.clear();
            return;
        }
        st.storage.succeeded();
        let mut episodes: Vec<Option<Episode>> = episodes.into_iter().map(Some).collect();
        for &i in take.iter() {
            let Some(episode) = episodes[i].take() else { continue };
            let (actor_id, seq) = (episode.actor_id, episode.seq);
            answers[i] = Some(match st.buffer.insert(episode) {
                Ok(outcome) => {
                    st.stored_seq(actor_id, seq);
                    Ok(InsertAck { actor_id, seq, duplicate: outcome == Inserted::Duplicate })
                }
                Err(e) => Err(Refusal::Invalid { actor_id, seq, source: e }),
            });
        }
    }

    /// Answers iceoryx2 insert requests on this thread until `stop` is set (see [`net::ipc::serve`]): the
    /// requests waiting together are decoded and checked here ([`Self::prepare_ipc`]) and stored as one
    /// group commit on a second thread ([`Self::commit_ipc`]) while the next group is decoded.
    pub fn serve_ipc(&self, stop: &net::CancellationToken) -> Result<(), String> {
        net::ipc::serve(
            &self.config.ipc_service,
            stop,
            |requests| self.prepare_ipc(requests),
            |group| self.commit_ipc(group),
        )
    }

    /// Serves iceoryx2 until `stop`, starting the ingest again after an error ([`net::restarting`]).
    /// What an ingest had received but not answered when it failed gets no answer, and its clients
    /// resend it; what it answered stored is already durable.
    pub fn serve_ipc_until(&self, stop: &net::CancellationToken) {
        net::restarting("iceoryx2 ingest", stop, || self.serve_ipc(stop));
    }

    /// Stores the iceoryx2 requests `(token, episode bytes)` that arrived together as one group commit
    /// and answers each, in order. Undecodable episodes and wrong tokens are refused; the others are
    /// stored, found duplicate, refused or retried as [`Refusal`] says, or held back by the rate limiter
    /// (it holds the group's first at most [`net::ipc::HOLD`]; what waits behind it is answered held back
    /// at once).
    pub fn answer_ipc(&self, requests: &[(&[u8], &[u8])]) -> Vec<(net::ipc::Answer, u64, u64)> {
        self.commit_ipc(self.prepare_ipc(requests))
    }

    /// The part of [`Self::answer_ipc`] that needs no lock: decoding, the token, [`Episode::validate`].
    pub fn prepare_ipc(&self, requests: &[(&[u8], &[u8])]) -> IpcGroup {
        use net::ipc::Answer;
        let expected = self.config.token.as_deref().filter(|t| !t.is_empty());
        let mut answers: Vec<Option<(Answer, u64, u64)>> = Vec::with_capacity(requests.len());
        let mut episodes = Vec::new();
        for (token, bytes) in requests {
            let allowed = match expected {
                Some(t) => constant_time_eq(token, t.as_bytes()),
                None => self.config.allow_unauthenticated,
            };
            match Episode::decode(bytes) {
                Err(e) => {
                    self.counters.shape.fetch_add(1, Ordering::Relaxed);
                    answers.push(Some((Answer::Refused(format!("undecodable episode: {e}")), 0, 0)))
                }
                Ok((e, _)) if !allowed => {
                    self.counters.token.fetch_add(1, Ordering::Relaxed);
                    answers.push(Some((Answer::Refused(Refusal::Unauthenticated.to_string()), e.actor_id, e.seq)))
                }
                Ok((e, _)) => {
                    answers.push(None);
                    episodes.push(e);
                }
            }
        }
        let validity = episodes.iter().map(Episode::validate).collect();
        IpcGroup { answers, episodes, validity }
    }

    /// The rest of [`Self::answer_ipc`]: the group commit of what [`Self::prepare_ipc`] made, and the answers.
    pub fn commit_ipc(&self, group: IpcGroup) -> Vec<(net::ipc::Answer, u64, u64)> {
        use net::ipc::Answer;
        let IpcGroup { answers, episodes, validity } = group;
        let ids: Vec<(u64, u64)> = episodes.iter().map(|e| (e.actor_id, e.seq)).collect();
        // Held back no longer than an actor waits for an answer.
        let hold = Duration::from_millis(self.config.insert_timeout_ms).min(net::ipc::HOLD);
        let (stored, _rest) = self.insert_validated_within(episodes, validity, hold);
        // The limiter's rest is answered at once as held back too: it waits behind the same ratio, and
        // holding each of an actor's requests in turn would keep its last one past the actor's wait.
        let mut stored = stored.into_iter().map(Some).chain(std::iter::repeat_with(|| None)).zip(ids);
        answers
            .into_iter()
            .map(|a| {
                a.unwrap_or_else(|| match stored.next() {
                    Some((Some(Ok(ack)), _)) if ack.duplicate => (Answer::Duplicate, ack.actor_id, ack.seq),
                    Some((Some(Ok(ack)), _)) => (Answer::Stored, ack.actor_id, ack.seq),
                    Some((Some(Err(Refusal::RateLimited(_))) | None, (actor_id, seq))) => {
                        (Answer::HeldBack, actor_id, seq)
                    }
                    Some((Some(Err(e)), (actor_id, seq))) if e.is_transient() => {
                        (Answer::Retry(e.to_string()), actor_id, seq)
                    }
                    Some((Some(Err(e)), (actor_id, seq))) => (Answer::Refused(e.to_string()), actor_id, seq),
                    None => (Answer::Refused("no answer from the store".into()), 0, 0),
                })
            })
            .collect()
    }

    /// Draws a batch if the rate limiter allows it now.
    /// A batch of `batch` episodes and the steps inserted so far, or `None` while the rate limiter or the
    /// minimum size holds sampling back.
    fn try_sample(&self, batch: usize) -> Result<Option<Drawn>, Refusal> {
        let mut st = self.state.lock().map_err(|_| Refusal::Poisoned)?;
        if st.buffer.len() < self.config.min_episodes.max(1) {
            return Ok(None);
        }
        let spi = self.config.samples_per_insert;
        // Ahead of the ratio by more than the tolerance: wait for inserts. (The check is on the episodes
        // sampled so far, not with this batch, so that with tolerance >= ratio the two sides never both
        // wait.)
        if spi > 0.0
            && st.sampled_episodes as f64
                > spi * self.config.insert_unit.inserted(&st.buffer) as f64 + self.config.spi_tolerance
        {
            return Ok(None);
        }
        let mut rng = st.rng;
        let episodes = st.buffer.sample(batch, Sampling::Uniform, |k| {
            rng = rng.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = rng;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            (z ^ (z >> 31)) % k
        });
        st.rng = rng;
        st.sampled_episodes += batch as u64;
        st.sampled_batches += 1;
        self.sampled.notify_all();
        Ok(Some((episodes, st.buffer.inserted_steps())))
    }
}

/// A sampled batch and the steps replay had taken in when it was drawn.
type Drawn = (Vec<Arc<Episode>>, u64);

fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

#[tonic::async_trait]
impl Replay for ReplayService {
    type InsertStream = Pin<Box<dyn Stream<Item = Result<InsertAck, Status>> + Send>>;

    async fn insert(&self, request: Request<Streaming<v1::Episode>>) -> Result<Response<Self::InsertStream>, Status> {
        self.authorized(&request)?;
        let mut incoming = request.into_inner();
        let (tx, rx) = mpsc::channel(64);
        let service = self.clone();
        let mut closing = self.closing.subscribe();
        tokio::spawn(async move {
            loop {
                let next = tokio::select! {
                    next = incoming.message() => next,
                    () = async { let _ = closing.wait_for(|&c| c).await; } => {
                        let _ = tx.send(Err(Status::unavailable("replay is shutting down; resend unacknowledged episodes"))).await;
                        return;
                    }
                };
                let first = match next {
                    Ok(Some(msg)) => msg,
                    Ok(None) => return,
                    Err(status) => {
                        // tonic's answer to a message past the decode limit.
                        if status.code() == tonic::Code::OutOfRange {
                            service.counters.size.fetch_add(1, Ordering::Relaxed);
                        }
                        let _ = tx.send(Err(status)).await;
                        return;
                    }
                };
                // Whatever else the client has already sent joins this one group commit (one fsync).
                let mut group = vec![Episode::from(first)];
                let mut bytes = group[0].observations.len() * 4;
                let mut ended: Option<Result<(), Status>> = None;
                while group.len() < MAX_GROUP && bytes < MAX_GROUP_BYTES {
                    let more = tokio::select! {
                        biased;
                        m = incoming.message() => Some(m),
                        () = std::future::ready(()) => None,
                    };
                    match more {
                        None => break,
                        Some(Ok(Some(msg))) => {
                            bytes += msg.observations.len() * 4;
                            group.push(Episode::from(msg));
                        }
                        Some(Ok(None)) => {
                            ended = Some(Ok(()));
                            break;
                        }
                        Some(Err(status)) => {
                            ended = Some(Err(status));
                            break;
                        }
                    }
                }
                while !group.is_empty() {
                    let svc = service.clone();
                    let (answers, rest) = match tokio::task::spawn_blocking(move || svc.insert_durable_all(group)).await
                    {
                        Ok(r) => r,
                        Err(e) => {
                            let _ = tx.send(Err(Status::internal(format!("insert task failed: {e}")))).await;
                            return;
                        }
                    };
                    for answer in answers {
                        let failed = answer.is_err();
                        if tx.send(answer.map_err(Status::from)).await.is_err() || failed {
                            return;
                        }
                    }
                    group = rest;
                }
                match ended {
                    None => {}
                    Some(Ok(())) => return,
                    Some(Err(status)) => {
                        let _ = tx.send(Err(status)).await;
                        return;
                    }
                }
            }
        });
        Ok(Response::new(Box::pin(ReceiverStream::new(rx))))
    }

    async fn sample(&self, request: Request<SampleRequest>) -> Result<Response<SampleResponse>, Status> {
        let req = request.into_inner();
        if req.batch == 0 || req.batch > MAX_BATCH {
            return Err(Refusal::BadBatch { got: req.batch, max: MAX_BATCH }.into());
        }
        let timeout_ms =
            if req.timeout_ms == 0 { self.config.default_sample_timeout_ms } else { u64::from(req.timeout_ms) };
        let deadline = tokio::time::Instant::now() + Duration::from_millis(timeout_ms);
        loop {
            let notified = self.inserted.notified();
            if let Some((episodes, inserted_steps)) = self.try_sample(req.batch as usize)? {
                let episodes = episodes.iter().map(|e| v1::Episode::from(e.as_ref())).collect();
                return Ok(Response::new(SampleResponse { episodes, inserted_steps }));
            }
            if tokio::time::timeout_at(deadline, notified).await.is_err() {
                let st = self.state.lock().map_err(|_| Status::from(Refusal::Poisoned))?;
                return Err(Refusal::RateLimited(format!(
                    "no batch of {} within {timeout_ms} ms ({} episodes stored, {} needed; {} sampled for {} inserted)",
                    req.batch,
                    st.buffer.len(),
                    self.config.min_episodes,
                    st.sampled_episodes,
                    st.buffer.inserted_episodes()
                ))
                .into());
            }
        }
    }

    async fn info(&self, request: Request<InfoRequest>) -> Result<Response<ReplayInfo>, Status> {
        let asked = request.into_inner().actor_id;
        let st = self.state.lock().map_err(|_| Status::from(Refusal::Poisoned))?;
        let (damaged_records, damaged_bytes) = st.damaged();
        Ok(Response::new(ReplayInfo {
            episodes: st.buffer.len() as u64,
            steps: st.buffer.steps() as u64,
            capacity_steps: st.buffer.capacity_steps() as u64,
            inserted_episodes: st.buffer.inserted_episodes(),
            inserted_steps: st.buffer.inserted_steps(),
            sampled_batches: st.sampled_batches,
            actor_ids: st.next_seq.keys().copied().collect(),
            next_seq: asked.and_then(|id| st.next_seq.get(&id).copied()).unwrap_or(0),
            damaged_records,
            damaged_bytes,
            damaged_keys: st
                .damage
                .iter()
                .flat_map(|d| &d.keys)
                .map(|&(actor_id, seq)| proto::v1::EpisodeKey { actor_id, seq })
                .collect(),
            resends_stored_once: self.counters.resends.load(Ordering::Relaxed),
            refused_shape: self.counters.shape.load(Ordering::Relaxed),
            refused_values: self.counters.values.load(Ordering::Relaxed),
            refused_token: self.counters.token.load(Ordering::Relaxed),
            refused_size: self.counters.size.load(Ordering::Relaxed),
        }))
    }
}

/// Replay's figures as Prometheus reads them (prefix `hippo_replay_`), read at each scrape: what it holds,
/// what it took in and sampled, the resends it stored once and what it refused by reason since it
/// started, and what its start found damaged in the log.
#[derive(Debug)]
pub struct ReplayMetrics {
    service: ReplayService,
}

impl prometheus_client::collector::Collector for ReplayMetrics {
    fn encode(&self, mut encoder: prometheus_client::encoding::DescriptorEncoder) -> Result<(), std::fmt::Error> {
        use prometheus_client::encoding::EncodeMetric;
        use prometheus_client::metrics::family::Family;
        let c = &self.service.counters;
        let (held, inserted, sampled, damage, (log_bytes, free)) = {
            let Ok(st) = self.service.state.lock() else { return Ok(()) };
            let held = (st.buffer.len() as f64, st.buffer.steps() as f64, st.buffer.capacity_steps() as f64);
            let inserted = (st.buffer.inserted_episodes(), st.buffer.inserted_steps());
            (held, inserted, st.sampled_batches, st.damaged(), (st.log.len_bytes(), st.log.free_bytes()))
        };
        let counters = [
            ("inserted_episodes", "Episodes stored, over the log's life (evicted ones included).", inserted.0),
            ("inserted_steps", "Steps stored, over the log's life.", inserted.1),
            ("sampled_batches", "Batches sampled since this start.", sampled),
            (
                "resends_stored_once",
                "Episodes already held, answered as duplicates, since this start.",
                c.resends.load(Ordering::Relaxed),
            ),
        ];
        let gauges = [
            ("episodes", "Episodes held.", held.0),
            ("steps", "Steps held.", held.1),
            ("capacity_steps", "Capacity in steps.", held.2),
            ("damaged_records", "Records this start found damaged in the log (moved to side files).", damage.0 as f64),
            ("damaged_bytes", "Bytes this start found damaged in the log (moved to side files).", damage.1 as f64),
            ("log_bytes", "Bytes in the episode log.", log_bytes as f64),
            (
                "disk_free_bytes",
                "Free bytes on the log's file system (NaN where unknown).",
                free.map_or(f64::NAN, |b| b as f64),
            ),
        ];
        net::metrics::encode_values(&mut encoder, &counters, &gauges)?;
        let refused =
            Family::<[(&'static str, &'static str); 1], prometheus_client::metrics::counter::Counter>::default();
        for (reason, counter) in [("shape", &c.shape), ("values", &c.values), ("token", &c.token), ("size", &c.size)] {
            refused.get_or_create(&[("reason", reason)]).inc_by(counter.load(Ordering::Relaxed));
        }
        refused.encode(encoder.encode_descriptor(
            "refused_episodes",
            "Episodes refused since this start, by reason: shape or structure, a value that is not finite, a missing or wrong token, their size.",
            None,
            refused.metric_type(),
        )?)
    }
}

/// How long a shutting-down server waits for open connections to finish.
pub const DRAIN: Duration = Duration::from_secs(5);

/// Serves replay, health and reflection on an already bound `listener` until `shutdown` resolves, and
/// Prometheus metrics ([`ReplayMetrics`]) on `metrics` when given.
pub async fn run(
    listener: TcpListener,
    metrics: Option<TcpListener>,
    service: ReplayService,
    shutdown: impl std::future::Future<Output = ()> + Send,
) -> Result<(), String> {
    let limit = service.config.max_message_bytes;
    let closing = Arc::clone(&service.closing);
    let mut drained = closing.subscribe();
    let shutdown = async move {
        shutdown.await;
        closing.send_replace(true);
    };
    let tls = net::tls_pair(service.config.tls_cert.as_deref(), service.config.tls_key.as_deref())?;
    let mut builder = net::server(tls)?;
    let router = net::with_health_and_reflection::<ReplayServer<ReplayService>>(&mut builder).await?;
    let stop = net::CancellationToken::new();
    if let Some(listener) = metrics {
        let mut registry = prometheus_client::registry::Registry::with_prefix("hippo_replay");
        registry.register_collector(Box::new(ReplayMetrics { service: service.clone() }));
        tokio::spawn(net::metrics::serve(listener, registry, stop.clone()));
    }
    let ipc = service.config.ipc.then(|| {
        let (svc, stop) = (service.clone(), stop.clone());
        std::thread::spawn(move || svc.serve_ipc_until(&stop))
    });
    let replay = ReplayServer::new(service).max_decoding_message_size(limit).max_encoding_message_size(limit);
    let serve = router.add_service(replay).serve_with_incoming_shutdown(net::nodelay(listener), shutdown);
    // Every acknowledged episode is already durable, so the drain is bounded: clients that keep idle
    // connections open do not keep the process alive.
    let result = tokio::select! {
        r = serve => r.map_err(|e| format!("replay server: {e}")),
        () = async {
            let _ = drained.wait_for(|&c| c).await;
            tokio::time::sleep(DRAIN).await;
        } => {
            tracing::warn!(seconds = DRAIN.as_secs(), "connections still open after draining; stopping anyway");
            Ok(())
        }
    };
    tracing::info!("gRPC stopped; stopping the iceoryx2 ingest");
    stop.cancel();
    if let Some(t) = ipc {
        let _ = t.join();
    }
    tracing::info!("replay stopped");
    result
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_group_commit_answers_each_episode_as_if_it_came_alone_and_stores_the_good_ones_durably() {
        let dir = std::env::temp_dir().join(format!("hippo-group-commit-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let config = || ReplayConfig {
            data_dir: dir.clone(),
            token: Some("t".into()),
            capacity_steps: 10_000,
            ..ReplayConfig::default()
        };
        let service = ReplayService::open(config()).unwrap();
        let mut nan = crate::tests::episode(1, 1, 20);
        nan.rewards[3] = f32::NAN;
        let mut wrong_shape = crate::tests::episode(2, 0, 20);
        wrong_shape.obs_dim = 3;
        wrong_shape.observations = vec![0.0; 21 * 3];
        let group = vec![
            crate::tests::episode(1, 0, 20),
            crate::tests::episode(1, 0, 20), // the same key again within the group
            nan,
            crate::tests::episode(1, 2, 20),
            wrong_shape,
            crate::tests::episode(3, 7, 10),
        ];
        let (answers, rest) = service.insert_durable_all(group);
        assert!(rest.is_empty());
        let summary: Vec<String> = answers
            .iter()
            .map(|a| match a {
                Ok(ack) if ack.duplicate => "duplicate".to_owned(),
                Ok(_) => "stored".to_owned(),
                Err(Refusal::Invalid { .. }) => "invalid".to_owned(),
                Err(e) => format!("other: {e}"),
            })
            .collect();
        assert_eq!(summary, ["stored", "duplicate", "invalid", "stored", "invalid", "stored"]);
        // A resend of the group later: every stored one is a duplicate now.
        let (again, _) =
            service.insert_durable_all(vec![crate::tests::episode(1, 2, 20), crate::tests::episode(3, 7, 10)]);
        assert!(again.iter().all(|a| matches!(a, Ok(ack) if ack.duplicate)), "{again:?}");
        drop(service);
        // What the group stored is in the log: a restart recovers exactly those three.
        let reopened = ReplayService::open(config()).unwrap();
        let st = reopened.state.lock().unwrap();
        assert_eq!(st.buffer.len(), 3);
        assert!(st.buffer.contains(1, 0) && st.buffer.contains(1, 2) && st.buffer.contains(3, 7));
        assert_eq!(st.next_seq.get(&1), Some(&3));
        drop(st);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn the_example_token_is_refused_saying_where_it_came_from() {
        let example = include_str!("../../deploy/env.example");
        assert!(example.contains(&format!("HIPPO_TOKEN={}", net::EXAMPLE_TOKEN)), "env.example's token moved");
        let config = ReplayConfig { token: Some(net::EXAMPLE_TOKEN.into()), ..ReplayConfig::default() };
        let err = config.validate().unwrap_err();
        assert!(err.contains("deploy/env.example") && err.contains("HIPPO_TOKEN"), "{err}");
        let config = ReplayConfig { token: Some("a-token-of-my-own".into()), ..ReplayConfig::default() };
        assert_eq!(config.validate(), Ok(()));
    }

    /// Found by the chaos soak: after a restart, the recovered episodes counted as inserted but none as
    /// sampled, so every insert was held back until the learner had drawn the ratio times the whole log.
    #[test]
    fn after_a_restart_the_rate_limiter_counts_the_recovered_episodes_as_sampled_at_the_ratio() {
        let dir = std::env::temp_dir().join(format!("hippo-spi-restart-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let config = || ReplayConfig {
            data_dir: dir.clone(),
            token: Some("t".into()),
            min_episodes: 1,
            samples_per_insert: 4.0,
            spi_tolerance: 8.0,
            insert_timeout_ms: 100,
            ..ReplayConfig::default()
        };
        let insert = |service: &ReplayService, seq| {
            let (answers, rest) = service.insert_durable_all(vec![crate::tests::episode(1, seq, 20)]);
            assert!(rest.is_empty());
            match &answers[0] {
                Ok(_) => "stored",
                Err(Refusal::RateLimited(_)) => "held back",
                Err(e) => panic!("episode {seq}: {e}"),
            }
        };
        let service = ReplayService::open(config()).unwrap();
        // Nothing sampled: the third insert would put inserts 12 - 0 > 8 sampled episodes ahead.
        assert_eq!([0, 1, 2].map(|seq| insert(&service, seq)), ["stored", "stored", "held back"]);
        drop(service);
        // Restarted with 2 episodes recovered, counted as 8 sampled: inserts may run 8 ahead again.
        let service = ReplayService::open(config()).unwrap();
        assert_eq!([2, 3, 4].map(|seq| insert(&service, seq)), ["stored", "stored", "held back"]);
        drop(service);
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// Found by the compose test with the rate limiter on: an iceoryx2 request held back longer than the
    /// actor waits for an answer was taken for a lost server, so iceoryx2 actors starved beside gRPC ones.
    #[test]
    fn an_iceoryx2_request_the_limiter_holds_back_is_answered_held_back_within_the_hold() {
        let dir = std::env::temp_dir().join(format!("hippo-ipc-held-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let config = ReplayConfig {
            data_dir: dir.clone(),
            token: Some("t".into()),
            min_episodes: 1,
            samples_per_insert: 4.0,
            spi_tolerance: 8.0,
            insert_timeout_ms: 60_000,
            ..ReplayConfig::default()
        };
        let service = ReplayService::open(config).unwrap();
        let ask = |seq| {
            let bytes = net::ipc::encode_request("t", &[&crate::tests::episode(1, seq, 20)]);
            let (token, episodes) = net::ipc::decode_request(&bytes).unwrap();
            service.answer_ipc(&[(token, episodes[0])]).remove(0).0
        };
        assert_eq!((ask(0), ask(1)), (net::ipc::Answer::Stored, net::ipc::Answer::Stored));
        let start = std::time::Instant::now();
        assert_eq!(ask(2), net::ipc::Answer::HeldBack);
        let waited = start.elapsed();
        assert!(
            waited >= net::ipc::HOLD && waited < net::ipc::HOLD * 2,
            "held {waited:?}, not the 60 s insert timeout"
        );
        drop(service);
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// Two actors at a closed limiter, each sample letting one insert through: one waits in its insert
    /// (as a gRPC insert waits up to its timeout), the other asks again every millisecond and gives up at
    /// once when held back (as requests that come in anew). Without turns the waiter, woken inside the
    /// lock as each sample ends, took 37 and 39 of the 40 openings in two runs; with them the two
    /// alternate.
    #[test]
    fn at_a_closed_limiter_actors_take_turns_and_one_that_waits_in_its_insert_is_not_starved() {
        let dir = std::env::temp_dir().join(format!("hippo-turns-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let config = ReplayConfig {
            data_dir: dir.clone(),
            token: Some("t".into()),
            min_episodes: 1,
            samples_per_insert: 4.0,
            spi_tolerance: 4.0,
            insert_timeout_ms: 2_000,
            fsync: false,
            ..ReplayConfig::default()
        };
        let service = ReplayService::open(config).expect("replay opens");
        // Fill to the limit first.
        let (first, _) = service.insert_durable_all(vec![crate::tests::episode(9, 0, 5)]);
        assert!(first[0].is_ok());
        let done = std::sync::atomic::AtomicBool::new(false);
        let stored = [AtomicU64::new(0), AtomicU64::new(0)];
        std::thread::scope(|scope| {
            // (hold, pause after each answer) in ms: the waiter, and the one that asks again.
            for (k, (hold, pause)) in [(0usize, (1_000u64, 0u64)), (1, (0, 1))] {
                let (service, done, stored) = (&service, &done, &stored);
                scope.spawn(move || {
                    let mut seq = 0;
                    while !done.load(Ordering::Relaxed) {
                        let episode = crate::tests::episode(k as u64 + 1, seq, 5);
                        let (answers, _) = service.insert_durable_within(vec![episode], Duration::from_millis(hold));
                        if answers[0].is_ok() {
                            stored[k].fetch_add(1, Ordering::Relaxed);
                            seq += 1;
                        }
                        std::thread::sleep(Duration::from_millis(pause));
                    }
                });
            }
            // The learner: one batch of 4 episodes (one insert's worth) every 30 ms, 40 times.
            for _ in 0..40 {
                std::thread::sleep(Duration::from_millis(30));
                while service.try_sample(4).unwrap().is_none() {
                    std::thread::sleep(Duration::from_millis(1));
                }
            }
            done.store(true, Ordering::Relaxed);
        });
        let counts = stored.each_ref().map(|c| c.load(Ordering::Relaxed));
        assert!(counts[0] + counts[1] >= 30, "the limiter let {counts:?} through for 40 samples");
        assert!(counts.iter().all(|&c| c >= 16), "an actor took few of 40 openings: {counts:?}");
        drop(service);
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// Found by the `ipc_request` fuzz target: into an empty replay, a group's first episode sets the
    /// shape, so a second shape in the same group was written to the log and only then refused, and its
    /// repeat in the group was answered as a stored duplicate.
    #[test]
    fn into_an_empty_replay_a_group_of_two_shapes_logs_only_the_first_and_a_repeat_is_answered_as_its_original() {
        let dir = std::env::temp_dir().join(format!("hippo-group-shapes-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let config = ReplayConfig { data_dir: dir.clone(), token: Some("t".into()), ..ReplayConfig::default() };
        let service = ReplayService::open(config).unwrap();
        let mut wide = crate::tests::episode(2, 7, 20);
        wide.obs_dim = 3;
        wide.observations = vec![0.5; 21 * 3];
        let (answers, _) = service.insert_durable_all(vec![
            crate::tests::episode(1, 0, 20),
            wide.clone(),
            wide,
            crate::tests::episode(1, 0, 20),
        ]);
        let summary: Vec<&str> = answers
            .iter()
            .map(|a| match a {
                Ok(ack) if ack.duplicate => "duplicate",
                Ok(_) => "stored",
                Err(Refusal::Invalid { source: EpisodeError::Shape { .. }, .. }) => "wrong shape",
                Err(_) => "other",
            })
            .collect();
        assert_eq!(summary, ["stored", "wrong shape", "wrong shape", "duplicate"]);
        drop(service);
        let (_, recovery) = EpisodeLog::open(&dir, &mut EpisodeBuffer::new(10_000)).unwrap();
        assert_eq!(recovery.records, 1, "only the stored episode was written to the log");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
