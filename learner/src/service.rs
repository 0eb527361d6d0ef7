//! The distributed learner: the same [`Agent`] as the embedded mode, fed by the replay server over gRPC
//! and publishing snapshots to actors over gRPC.
//!
//! - A prefetch task keeps up to [`PREFETCH`] sampled batches ready, so the update thread never waits for
//!   the network when replay has data.
//! - The update thread (libtorch, off the async runtime) holds the run ([`crate::run::Run`], as the
//!   embedded trainer does) and loops: take a prefetched batch, [`crate::learn::Learner::step`], publish the snapshot
//!   it makes due (actors get it from `WatchPolicy` or poll `GetPolicy`), then checkpoint when
//!   `run.checkpoint_every_env_steps` is due (and on the `Checkpoint` RPC, token required) and hand the
//!   newest snapshot to the evaluation task when `run.eval_every_env_steps` is due. Environment steps
//!   are what replay had taken in when it drew the newest batch.
//! - On start it resumes from the newest checkpoint in the run folder: same update count, same snapshot
//!   version, optimiser state restored.
//! - The evaluation task runs the run's evaluation ([`crate::run::evaluate_and_record`]) off the update
//!   thread, appends it to the run folder's `eval.csv` (with TensorBoard events and `learning_curve.png`,
//!   as the embedded mode writes them) and serves the history by `EvalResults`.
//! - A config with an `[episode]` shape instead of a built-in `[task]` has no task to evaluate on: the
//!   evaluation task then opens each due evaluation on the [`Board`] of [`crate::actor_eval`], which the
//!   actors take seeds from (`TakeEvaluation`) and report episodes to (`ReportEvaluation`); a complete one is
//!   recorded the same way.
//! - Prometheus metrics are served over plain HTTP at `/metrics`.

use std::path::PathBuf;
use std::pin::Pin;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::Result;
use contract::{Episode, PolicySnapshot};
use net::CancellationToken;
use proto::v1::learner_server::{self, LearnerServer};
use proto::v1::replay_client::ReplayClient;
use proto::v1::{
    self, CheckpointReply, CheckpointRequest, EvalResultsReply, EvalResultsRequest, EvaluationReport,
    EvaluationReportReply, EvaluationWork, LearnerStatus, PolicyRequest, SampleRequest, StatusRequest,
    TakeEvaluationRequest,
};
use serde::{Deserialize, Serialize};
use tch::Device;
use tokio::net::TcpListener;
use tokio::sync::{oneshot, watch};
use tokio_stream::{Stream, StreamExt};
use tonic::transport::Channel;
use tonic::{Request, Response, Status};

use crate::actor_eval::{Board, ReportError};
use crate::agent::UpdateStats;
use crate::config::TrainConfig;
use crate::eval::{self, EvalResult};
use crate::metrics::Metrics;
use crate::run::{Run, Start, evaluate_and_record, record};

/// Sampled batches kept ready ahead of the update thread.
pub const PREFETCH: usize = 2;

/// The learner process's settings beside its training config: a TOML file (`hippo-learner --options`),
/// then `HIPPO_*` variables and flags over it. Every field has the default written next to it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LearnerOptions {
    /// Replay server URL. Default `http://127.0.0.1:50051`.
    pub replay: String,
    /// gRPC address (port 0 picks one). Default `127.0.0.1:50052` (loopback only).
    pub listen: std::net::SocketAddr,
    /// Prometheus metrics address (HTTP, `/metrics`). Default `127.0.0.1:9090`.
    pub metrics_listen: std::net::SocketAddr,
    /// Run folder: checkpoints, the resolved config, evaluations; an existing one is resumed. Default
    /// `runs/learner`.
    pub run_dir: PathBuf,
    /// Stop after this many updates (0: run until stopped). Default 0.
    pub max_updates: u64,
    /// The shared token for admin RPCs (Checkpoint); better given as `HIPPO_TOKEN`. Default none.
    pub token: Option<String>,
    /// Largest gRPC message, bytes. Default 64 MiB.
    pub max_message_bytes: usize,
    /// Refused: checkpoints are due by the training config's `run.checkpoint_every_env_steps`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub checkpoint_every_updates: Option<u64>,
    /// Refused: evaluations are due by the training config's `run.eval_every_env_steps`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub eval_every_updates: Option<u64>,
    /// CA certificate (PEM) for an `https://` replay URL. Default none.
    pub tls_ca: Option<PathBuf>,
    /// Serve gRPC over TLS with this certificate (PEM; with `tls_key`). Default none.
    pub tls_cert: Option<PathBuf>,
    /// The TLS certificate's private key (PEM). Default none.
    pub tls_key: Option<PathBuf>,
}

impl Default for LearnerOptions {
    fn default() -> Self {
        LearnerOptions {
            replay: "http://127.0.0.1:50051".into(),
            listen: std::net::SocketAddr::from(([127, 0, 0, 1], 50052)),
            metrics_listen: std::net::SocketAddr::from(([127, 0, 0, 1], 9090)),
            run_dir: PathBuf::from("runs/learner"),
            max_updates: 0,
            token: None,
            max_message_bytes: 64 << 20,
            checkpoint_every_updates: None,
            eval_every_updates: None,
            tls_ca: None,
            tls_cert: None,
            tls_key: None,
        }
    }
}

impl LearnerOptions {
    pub fn validate(&self) -> Result<()> {
        for (given, old, new) in [
            (self.checkpoint_every_updates, "checkpoint_every_updates", "checkpoint_every_env_steps"),
            (self.eval_every_updates, "eval_every_updates", "eval_every_env_steps"),
        ] {
            if given.is_some() {
                anyhow::bail!(
                    "{old} is no longer a learner setting: both modes count the run's cadence in environment \
                     steps, in the training config's [run] {new} (--set run.{new}=N; N updates are about \
                     N / updates_per_env_step steps at replay's ratio)"
                );
            }
        }
        if self.max_message_bytes < 1024 {
            anyhow::bail!("max_message_bytes must be at least 1024, got {}", self.max_message_bytes);
        }
        net::tls_pair(self.tls_cert.as_deref(), self.tls_key.as_deref()).map_err(anyhow::Error::msg)?;
        self.token.as_deref().map_or(Ok(()), net::check_token).map_err(anyhow::Error::msg)
    }
}

#[derive(Debug, Default, Clone)]
struct Stats {
    updates: u64,
    /// Environment steps replay had taken in when it drew the newest batch.
    env_steps: u64,
    snapshot_version: u64,
    sampled_steps: u64,
    critic_loss: f64,
    actor_loss: f64,
    updates_per_second: f64,
    last_checkpoint_updates: u64,
}

type CheckpointReq = oneshot::Sender<Result<(String, u64), String>>;

/// What the evaluation task is handed: a snapshot whose evaluation is due, or an evaluation the actors
/// completed, to record.
enum Due {
    Snapshot(Arc<PolicySnapshot>, u64),
    Reported(EvalResult),
}

#[derive(Clone)]
struct LearnerService {
    stats: Arc<Mutex<Stats>>,
    policy: watch::Receiver<Arc<v1::PolicySnapshot>>,
    checkpoints: std::sync::mpsc::Sender<CheckpointReq>,
    token: Option<String>,
    algorithm: String,
    task: String,
    evals: Arc<Mutex<Vec<EvalResult>>>,
    /// The evaluations the actors run: `Some` for an `[episode]` config, whose learner cannot step it.
    board: Option<Arc<Mutex<Board>>>,
    /// Completed evaluations to the evaluation task, which records them.
    recorder: tokio::sync::mpsc::Sender<Due>,
}

impl LearnerService {
    /// The admin token's check: the request carries `authorization: Bearer <token>` and the learner has one.
    fn authorize<T>(&self, r: &Request<T>) -> Result<(), Status> {
        let expected = self.token.as_deref().filter(|t| !t.is_empty());
        let given =
            r.metadata().get("authorization").and_then(|v| v.to_str().ok()).and_then(|v| v.strip_prefix("Bearer "));
        if expected.is_none() || given != expected {
            return Err(Status::unauthenticated("missing or wrong admin token"));
        }
        Ok(())
    }

    /// The board, or the answer to an actor that offers to evaluate for a learner that evaluates itself.
    fn board(&self) -> Result<&Arc<Mutex<Board>>, Status> {
        self.board.as_ref().ok_or_else(|| {
            Status::failed_precondition(format!(
                "this learner evaluates its built-in task ({}) itself; only a learner whose config names an \
                 [episode] shape takes evaluations from the actors",
                self.task
            ))
        })
    }
}

#[tonic::async_trait]
impl learner_server::Learner for LearnerService {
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
        self.authorize(&r)?;
        let (tx, rx) = oneshot::channel();
        self.checkpoints.send(tx).map_err(|_| Status::unavailable("the update thread has stopped"))?;
        match rx.await {
            Ok(Ok((path, updates))) => Ok(Response::new(CheckpointReply { path, updates })),
            Ok(Err(e)) => Err(Status::internal(e)),
            Err(_) => Err(Status::unavailable("the update thread has stopped")),
        }
    }

    async fn eval_results(&self, _r: Request<EvalResultsRequest>) -> Result<Response<EvalResultsReply>, Status> {
        let evals = self.evals.lock().map_err(|_| Status::internal("learner state poisoned"))?;
        Ok(Response::new(EvalResultsReply { results: evals.iter().map(wire_eval).collect() }))
    }

    async fn take_evaluation(&self, r: Request<TakeEvaluationRequest>) -> Result<Response<EvaluationWork>, Status> {
        self.authorize(&r)?;
        let max = r.get_ref().max_episodes as usize;
        let mut board = self.board()?.lock().map_err(|_| Status::internal("evaluation board poisoned"))?;
        Ok(Response::new(match board.take(max, Instant::now()) {
            Some((evaluation, snapshot, seeds)) => {
                EvaluationWork { evaluation, snapshot: Some((*snapshot).clone()), seeds }
            }
            None => EvaluationWork::default(),
        }))
    }

    async fn report_evaluation(&self, r: Request<EvaluationReport>) -> Result<Response<EvaluationReportReply>, Status> {
        self.authorize(&r)?;
        let env_steps = self.stats.lock().map(|s| s.env_steps).unwrap_or(0);
        let report = r.into_inner();
        let reply = {
            let mut board = self.board()?.lock().map_err(|_| Status::internal("evaluation board poisoned"))?;
            board.report(report.evaluation, &report.episodes, env_steps)
        };
        let reply = reply.map_err(|e| match e {
            ReportError::NotOpen { .. } => Status::failed_precondition(e.to_string()),
            ReportError::Invalid(m) => Status::invalid_argument(format!("evaluation {}: {m}", report.evaluation)),
        })?;
        if let Some(result) = reply.complete {
            self.recorder
                .send(Due::Reported(result))
                .await
                .map_err(|_| Status::unavailable("the learner is stopping"))?;
        }
        Ok(Response::new(EvaluationReportReply {
            accepted: reply.accepted as u32,
            outstanding: reply.outstanding as u32,
        }))
    }
}

fn wire_eval(r: &EvalResult) -> v1::EvalResult {
    v1::EvalResult {
        env_steps: r.env_steps,
        updates: r.updates,
        policy_version: r.policy_version,
        episodes: r.episodes as u32,
        return_mean: r.return_mean,
        return_std: r.return_std,
        success_rate: r.success_rate,
        attempt_steps: r.attempt_steps.map(Vec::from).unwrap_or_default(),
        attempt_ratio: r.attempt_ratio.map(Vec::from).unwrap_or_default(),
        attempt_reached: r.attempt_reached.map(|a| a.map(|n| n as u32).to_vec()).unwrap_or_default(),
        attempt_paired_ratio: r.attempt_paired_ratio.map(Vec::from).unwrap_or_default(),
    }
}

/// Runs the learner until `stop` is cancelled or `max_updates` are done. Shutdown, in order: the update
/// thread writes its last checkpoint, then gRPC, the metrics server, the evaluator and the prefetch stop.
pub async fn run(
    config: TrainConfig,
    options: LearnerOptions,
    grpc: TcpListener,
    metrics: TcpListener,
    device: Device,
    stop: CancellationToken,
) -> Result<()> {
    // The learner's own parts stop on this one: the caller's cancels it, and so does the update thread's end.
    let stop = stop.child_token();
    let spec = config.spec()?;
    let mut run = Run::open(&config, &spec, &options.run_dir, Start::Resume, device)?;
    run.learner.state.snapshot_version += 1;
    let learner = &run.learner;
    let first = Arc::new(v1::PolicySnapshot::from(&learner.snapshot()));
    let (policy_tx, policy_rx) = watch::channel(first);
    let stats = Arc::new(Mutex::new(Stats {
        updates: learner.agent.updates,
        env_steps: learner.state.env_steps,
        snapshot_version: learner.state.snapshot_version,
        sampled_steps: learner.state.sampled_steps,
        last_checkpoint_updates: learner.agent.updates,
        ..Stats::default()
    }));
    let (ckpt_tx, ckpt_rx) = std::sync::mpsc::channel::<CheckpointReq>();

    // Prefetch: sample from replay ahead of the update thread.
    let (batch_tx, batch_rx) = std::sync::mpsc::sync_channel::<Sampled>(PREFETCH);
    let prefetch = {
        let endpoint = net::endpoint(&options.replay, options.tls_ca.as_deref()).map_err(anyhow::Error::msg)?;
        let (stop, limit, n) = (stop.clone(), options.max_message_bytes, config.run.batch_episodes as u32);
        tokio::spawn(async move { prefetch(endpoint, n, limit, batch_tx, stop).await })
    };

    // Evaluation history: what this run folder recorded before a restart, then every new evaluation.
    let eval_csv = options.run_dir.join("eval.csv");
    let evals = Arc::new(Mutex::new(if eval_csv.exists() { eval::read_csv(&eval_csv)? } else { Vec::new() }));
    // The update thread hands the evaluator the snapshot to evaluate; one waits while another runs.
    let (eval_tx, eval_rx) = tokio::sync::mpsc::channel::<Due>(1);
    let board = config.task.is_none().then(|| Arc::new(Mutex::new(Board::new(config.run.eval_episodes, spec.horizon))));
    if config.run.eval_every_env_steps > 0 {
        let job = Evaluator {
            config: config.clone(),
            run_dir: options.run_dir.clone(),
            evals: Arc::clone(&evals),
            board: board.clone(),
        };
        tokio::spawn(job.run(run.metrics()?, eval_rx, stop.clone()));
    }

    // The update thread: the run's loop between the prefetched batches and the WatchPolicy stream.
    let updater = {
        let mut updater = Updater {
            run,
            batches: batch_rx,
            checkpoint_requests: ckpt_rx,
            watchers: policy_tx,
            evaluations: eval_tx.clone(),
            shape: (spec.obs_dim, spec.act_dim, spec.horizon),
            stats: Arc::clone(&stats),
            stop: stop.clone(),
            max_updates: options.max_updates,
            window: (Instant::now(), 0),
        };
        let stop = stop.clone();
        std::thread::spawn(move || -> Result<()> {
            let result = updater.train();
            // The last checkpoint, whatever ended the loop.
            updater.save()?;
            stop.cancel();
            result
        })
    };

    let service = LearnerService {
        evals: Arc::clone(&evals),
        stats: Arc::clone(&stats),
        policy: policy_rx,
        checkpoints: ckpt_tx,
        token: options.token.clone(),
        algorithm: format!("{:?}", config.agent.algorithm).to_lowercase(),
        task: config.env_name().to_owned(),
        board,
        recorder: eval_tx,
    };
    tokio::spawn(serve_metrics(metrics, Arc::clone(&stats), evals, stop.clone()));
    serve_grpc(service, grpc, &options, &stop).await?;
    stop.cancel();
    prefetch.await??;
    match updater.join() {
        Ok(r) => r,
        Err(_) => anyhow::bail!("the update thread panicked"),
    }
}

/// Serves the learner's gRPC API (with health and reflection) on `grpc` until `stop`.
async fn serve_grpc(
    service: LearnerService,
    grpc: TcpListener,
    options: &LearnerOptions,
    stop: &CancellationToken,
) -> Result<()> {
    let tls = net::tls_pair(options.tls_cert.as_deref(), options.tls_key.as_deref()).map_err(anyhow::Error::msg)?;
    let mut builder = net::server(tls).map_err(anyhow::Error::msg)?;
    let router = net::with_health_and_reflection::<LearnerServer<LearnerService>>(&mut builder)
        .await
        .map_err(anyhow::Error::msg)?;
    let limit = options.max_message_bytes;
    router
        .add_service(LearnerServer::new(service).max_encoding_message_size(limit).max_decoding_message_size(limit))
        .serve_with_incoming_shutdown(net::nodelay(grpc), stop.clone().cancelled_owned())
        .await?;
    Ok(())
}

/// The learner service's update thread: the run and what it talks to — the prefetched batches, the
/// `Checkpoint` calls, the `WatchPolicy` streams, the evaluation task and what `Status` reports.
struct Updater {
    run: Run,
    batches: std::sync::mpsc::Receiver<Sampled>,
    checkpoint_requests: std::sync::mpsc::Receiver<CheckpointReq>,
    watchers: watch::Sender<Arc<v1::PolicySnapshot>>,
    evaluations: tokio::sync::mpsc::Sender<Due>,
    /// The episodes the run trains on: observation and action sizes, the longest.
    shape: (usize, usize, usize),
    stats: Arc<Mutex<Stats>>,
    stop: CancellationToken,
    /// 0: no limit.
    max_updates: u64,
    /// Start and update count of the window the update rate is measured over.
    window: (Instant, u64),
}

impl Updater {
    /// Takes batches until the service stops, the prefetch ends or `max_updates` are done: each one an
    /// update, its snapshot published when due, then the checkpoint and the evaluation when due.
    fn train(&mut self) -> Result<()> {
        self.window = (Instant::now(), self.run.learner.agent.updates);
        loop {
            let updates = self.run.learner.agent.updates;
            if self.stop.is_cancelled() || (self.max_updates != 0 && updates >= self.max_updates) {
                return Ok(());
            }
            while let Ok(reply) = self.checkpoint_requests.try_recv() {
                let _ = reply.send(self.save().map_err(|e| e.to_string()));
            }
            let Sampled { episodes, inserted_steps } = match self.batches.recv_timeout(Duration::from_millis(200)) {
                Ok(sampled) => sampled,
                Err(std::sync::mpsc::RecvTimeoutError::Timeout) => continue,
                Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => return Ok(()),
            };
            let episodes = self.fitting(episodes);
            let learner = &mut self.run.learner;
            learner.state.env_steps = learner.state.env_steps.max(inserted_steps);
            if episodes.is_empty() {
                continue;
            }
            let step = learner.step(&episodes);
            self.report(&step.stats);
            if let Some(snapshot) = step.published {
                if let Ok(mut st) = self.stats.lock() {
                    st.snapshot_version = snapshot.version;
                }
                let _ = self.watchers.send(Arc::new(v1::PolicySnapshot::from(&snapshot)));
            }
            if self.run.checkpoint_due() {
                self.save()?;
            }
            if self.run.eval_due() {
                self.hand_to_evaluator();
            }
        }
    }

    /// The batch's episodes of the run's shape. Replay holds episodes of one shape (the first it stored
    /// sets it), and `hippo.Actor` checks its environment's sizes against the learner's snapshot before
    /// it sends any; what does not fit (an actor that bypassed both, or an episode longer than an
    /// `[episode]` config's horizon) is left out with a warning rather than stopping the learner.
    fn fitting(&self, mut episodes: Vec<Arc<Episode>>) -> Vec<Arc<Episode>> {
        let (obs_dim, act_dim, horizon) = self.shape;
        let fits = |e: &Episode| e.obs_dim == obs_dim && e.act_dim == act_dim && e.len() <= horizon;
        if let Some(bad) = episodes.iter().find(|e| !fits(e)) {
            tracing::warn!(
                actor_id = bad.actor_id,
                seq = bad.seq,
                "left out of the batch: an episode of obs_dim {}, act_dim {} and {} steps, where this learner \
                 trains obs_dim {obs_dim}, act_dim {act_dim} and at most {horizon} steps",
                bad.obs_dim,
                bad.act_dim,
                bad.len()
            );
            episodes.retain(|e| fits(e));
        }
        episodes
    }

    /// The newest snapshot to the evaluation task; while it is busy with one and holds another, this one is
    /// skipped (the next due evaluation takes a newer snapshot).
    fn hand_to_evaluator(&mut self) {
        let every = self.run.config().run.eval_every_env_steps.max(1);
        let snapshot = Arc::new(self.run.learner.snapshot());
        let state = &mut self.run.learner.state;
        if self.evaluations.try_send(Due::Snapshot(snapshot, state.env_steps)).is_err() {
            tracing::debug!(env_steps = state.env_steps, "evaluation skipped: the evaluator is busy");
        }
        while state.next_eval <= state.env_steps {
            state.next_eval += every;
        }
    }

    /// What `Status` and `/metrics` report after an update.
    fn report(&mut self, stats: &UpdateStats) {
        let learner = &self.run.learner;
        let updates = learner.agent.updates;
        if let Ok(mut st) = self.stats.lock() {
            st.updates = updates;
            st.env_steps = learner.state.env_steps;
            st.sampled_steps = learner.state.sampled_steps;
            st.critic_loss = stats.critic_loss;
            st.actor_loss = stats.actor_loss;
            if self.window.0.elapsed() >= Duration::from_secs(2) {
                st.updates_per_second = (updates - self.window.1) as f64 / self.window.0.elapsed().as_secs_f64();
                self.window = (Instant::now(), updates);
            }
        }
    }

    /// The run's checkpoint, as `Status` then reports it.
    fn save(&mut self) -> Result<(String, u64)> {
        let path = self.run.checkpoint()?;
        let updates = self.run.learner.agent.updates;
        if let Ok(mut s) = self.stats.lock() {
            s.last_checkpoint_updates = updates;
        }
        Ok((path.display().to_string(), updates))
    }
}

/// Evaluates the snapshots the update thread hands it, one at a time, and records them; for an
/// `[episode]` config it opens each on the board instead and records the evaluations the actors complete.
struct Evaluator {
    config: TrainConfig,
    run_dir: PathBuf,
    evals: Arc<Mutex<Vec<EvalResult>>>,
    board: Option<Arc<Mutex<Board>>>,
}

impl Evaluator {
    async fn run(self, mut metrics: Metrics, mut due: tokio::sync::mpsc::Receiver<Due>, stop: CancellationToken) {
        loop {
            let next = tokio::select! {
                () = stop.cancelled() => return,
                next = due.recv() => match next {
                    Some(next) => next,
                    None => return,
                },
            };
            let work = match (next, &self.board) {
                (Due::Snapshot(snapshot, env_steps), Some(board)) => {
                    let opened = board.lock().is_ok_and(|mut b| b.open(&snapshot, env_steps));
                    if opened {
                        tracing::info!(env_steps, version = snapshot.version, "evaluation open for the actors");
                    } else {
                        tracing::debug!(env_steps, "evaluation skipped: the actors are still running the last one");
                    }
                    continue;
                }
                (next, _) => next,
            };
            let poisoned = || anyhow::anyhow!("evaluation history poisoned");
            let Ok(mut history) = self.evals.lock().map(|h| h.clone()) else {
                tracing::warn!(error = %poisoned(), "evaluation failed");
                return;
            };
            let (config, dir) = (self.config.clone(), self.run_dir.clone());
            // The curve and eval.csv first, then the history that EvalResults serves: a client that sees a
            // result finds it in the run folder too.
            let evaluated = tokio::task::spawn_blocking(move || {
                let result = match work {
                    Due::Snapshot(snapshot, env_steps) => {
                        evaluate_and_record(&config, &dir, &mut metrics, &mut history, &snapshot, env_steps)
                    }
                    Due::Reported(result) => record(&config, &dir, &mut metrics, &mut history, result),
                };
                (metrics, result)
            })
            .await;
            let result;
            (metrics, result) = match evaluated {
                Ok(done) => done,
                Err(e) => {
                    tracing::warn!(error = %e, "the evaluation's thread failed; evaluation stops");
                    return;
                }
            };
            match result {
                Ok(r) => match self.evals.lock() {
                    Ok(mut evals) => evals.push(r),
                    Err(_) => tracing::warn!(error = %poisoned(), "evaluation failed"),
                },
                Err(e) => tracing::warn!(error = %e, "evaluation failed"),
            }
        }
    }
}

/// A batch from replay, with the environment steps replay had taken in when it drew it.
struct Sampled {
    episodes: Vec<Arc<Episode>>,
    inserted_steps: u64,
}

async fn prefetch(
    endpoint: tonic::transport::Endpoint,
    batch: u32,
    limit: usize,
    out: std::sync::mpsc::SyncSender<Sampled>,
    stop: CancellationToken,
) -> Result<()> {
    let mut backoff = net::Backoff::default();
    let mut client: Option<ReplayClient<Channel>> = None;
    while !stop.is_cancelled() {
        let c = match &mut client {
            Some(c) => c,
            None => match endpoint.connect().await {
                Ok(ch) => client.insert(ReplayClient::new(ch).max_decoding_message_size(limit)),
                Err(e) => {
                    tracing::warn!(error = %e, "replay unreachable");
                    tokio::time::sleep(backoff.next_delay()).await;
                    continue;
                }
            },
        };
        match c.sample(SampleRequest { batch, timeout_ms: 1000 }).await {
            Ok(r) => {
                backoff.reset();
                let r = r.into_inner();
                let inserted_steps = r.inserted_steps;
                let episodes: Vec<Arc<Episode>> = r.episodes.into_iter().map(|e| Arc::new(Episode::from(e))).collect();
                // The replay validated every episode it stored; an invalid one here would be a server bug.
                if let Some(bad) = episodes.iter().find_map(|e| e.validate().err()) {
                    anyhow::bail!("replay sent an invalid episode: {bad}");
                }
                let mut pending = Some(Sampled { episodes, inserted_steps });
                while let Some(batch) = pending.take() {
                    match out.try_send(batch) {
                        Ok(()) => {}
                        Err(std::sync::mpsc::TrySendError::Full(b)) => {
                            if stop.is_cancelled() {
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
                tokio::time::sleep(backoff.next_delay()).await;
            }
        }
    }
    Ok(())
}

/// Prometheus metrics at `GET /metrics` ([`net::metrics::serve`]), until `stop`.
async fn serve_metrics(
    listener: TcpListener,
    stats: Arc<Mutex<Stats>>,
    evals: Arc<Mutex<Vec<EvalResult>>>,
    stop: CancellationToken,
) {
    let mut registry = prometheus_client::registry::Registry::with_prefix("hippo_learner");
    registry.register_collector(Box::new(LearnerMetrics { stats, evals }));
    net::metrics::serve(listener, registry, stop).await;
}

/// The learner's figures as Prometheus reads them, taken from the shared stats at each scrape.
#[derive(Debug)]
struct LearnerMetrics {
    stats: Arc<Mutex<Stats>>,
    evals: Arc<Mutex<Vec<EvalResult>>>,
}

impl prometheus_client::collector::Collector for LearnerMetrics {
    fn encode(&self, mut encoder: prometheus_client::encoding::DescriptorEncoder) -> Result<(), std::fmt::Error> {
        let s = self.stats.lock().map(|s| s.clone()).unwrap_or_default();
        // NaN until the first evaluation (a restarted learner reports its run folder's last one).
        let last_eval = self.evals.lock().ok().and_then(|e| e.last().map(|r| r.return_mean)).unwrap_or(f64::NAN);
        let counters = [
            ("updates", "Learner updates done.", s.updates),
            ("sampled_steps", "Environment steps in sampled batches.", s.sampled_steps),
        ];
        let gauges = [
            ("snapshot_version", "Newest published policy snapshot.", s.snapshot_version as f64),
            ("env_steps", "Environment steps replay had taken in at the newest batch.", s.env_steps as f64),
            ("critic_loss", "Critic loss of the last update.", s.critic_loss),
            ("actor_loss", "Actor loss of the last update.", s.actor_loss),
            ("updates_per_second", "Recent update rate.", s.updates_per_second),
            ("eval_return_mean", "Mean return of the newest evaluation.", last_eval),
        ];
        net::metrics::encode_values(&mut encoder, &counters, &gauges)
    }
}
