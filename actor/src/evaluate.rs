//! An actor's share of the evaluations of a learner that cannot step its environment (its config names an
//! `[episode]` shape; `learner::actor_eval` is the other side): take a few evaluation seeds and the
//! snapshot they are for (`TakeEvaluation`), run them greedily on an instance of the environment kept for
//! it, report each episode's return (`ReportEvaluation`), and ask again.
//!
//! It runs beside the actor's training episodes, on its own instance, so neither disturbs the other's
//! episode. A learner that evaluates its built-in task itself answers that it needs no help, and this
//! part of the actor stops; a learner that is away is asked again after a backoff.

use std::sync::Arc;
use std::time::Duration;

use contract::PolicySnapshot;
use net::{Backoff, CancellationToken};
use policy::rollout::{Mode, NoiseConfig, Runner};
use proto::v1::learner_client::LearnerClient;
use proto::v1::{self, EvaluationReport, TakeEvaluationRequest};
use tonic::Request;
use tonic::transport::Channel;

use crate::process::ActorConfig;

/// Seeds asked for at a time: a few, so that several actors share an evaluation.
const CHUNK: u32 = 5;

/// How long to wait before asking again when no evaluation is waiting.
const IDLE: Duration = Duration::from_secs(1);

/// Evaluates for the learner until `stop` is cancelled or the learner says it evaluates itself; returns
/// the episodes it reported. A refused token or a report the learner finds invalid ends it with an error.
pub async fn serve(
    config: ActorConfig,
    actor_id: u64,
    task: Box<dyn tasks::Task>,
    stop: CancellationToken,
) -> anyhow::Result<u64> {
    let Some(url) = config.learner.clone() else { return Ok(0) };
    let endpoint = net::endpoint(&url, config.tls_ca.as_deref()).map_err(anyhow::Error::msg)?;
    let mut runner = Some(Runner::new(task, NoiseConfig::None, actor_id, 0));
    let mut backoff = Backoff::default();
    let mut reported = 0u64;
    let mut client: Option<LearnerClient<Channel>> = None;
    while !stop.is_cancelled() {
        let c = match &mut client {
            Some(c) => c,
            None => match until(&stop, endpoint.connect()).await {
                None => break,
                Some(Ok(ch)) => client.insert(
                    LearnerClient::new(ch)
                        .max_decoding_message_size(config.max_message_bytes)
                        .max_encoding_message_size(config.max_message_bytes),
                ),
                Some(Err(e)) => {
                    tracing::debug!(error = %e, "learner unreachable for evaluation work");
                    pause(&stop, backoff.next_delay()).await;
                    continue;
                }
            },
        };
        let take = authorized(TakeEvaluationRequest { actor_id, max_episodes: CHUNK }, config.token.as_deref())?;
        let Some(answer) = until(&stop, c.take_evaluation(take)).await else { break };
        let work = match answer {
            Ok(w) => w.into_inner(),
            Err(s) if s.code() == tonic::Code::FailedPrecondition => {
                tracing::info!(reason = s.message(), "the learner takes no evaluations from actors");
                return Ok(reported);
            }
            Err(s) if s.code() == tonic::Code::Unauthenticated => {
                anyhow::bail!("the learner refused the token for evaluation work: {}", s.message())
            }
            Err(s) => {
                tracing::debug!(status = %s, "asking for evaluation work failed; reconnecting");
                client = None;
                pause(&stop, backoff.next_delay()).await;
                continue;
            }
        };
        backoff.reset();
        let Some(wire) = work.snapshot else {
            pause(&stop, IDLE).await;
            continue;
        };
        let snapshot = Arc::new(PolicySnapshot::try_from(wire)?);
        let seeds = work.seeds;
        let mut r = runner.take().expect("the runner is back after every evaluation");
        // The environment steps on a thread of its own: a Python environment holds the GIL while it steps.
        let (back, episodes) = tokio::task::spawn_blocking(move || {
            let episodes = run_greedy(&mut r, &snapshot, &seeds);
            (r, episodes)
        })
        .await?;
        runner = Some(back);
        let episodes = episodes?;
        let n = episodes.len() as u64;
        let report = EvaluationReport { actor_id, evaluation: work.evaluation, episodes };
        let Some(answer) = until(&stop, c.report_evaluation(authorized(report, config.token.as_deref())?)).await else {
            break;
        };
        match answer {
            Ok(reply) => {
                let reply = reply.into_inner();
                reported += n;
                tracing::debug!(
                    evaluation = work.evaluation,
                    accepted = reply.accepted,
                    outstanding = reply.outstanding,
                    "evaluation episodes reported"
                );
            }
            // Completed by other actors, or forgotten by a restarted learner: the next one comes.
            Err(s) if s.code() == tonic::Code::FailedPrecondition => {
                tracing::debug!(reason = s.message(), "evaluation report not needed");
            }
            Err(s) if s.code() == tonic::Code::InvalidArgument => {
                anyhow::bail!("the learner refused this actor's evaluation episodes: {}", s.message())
            }
            Err(s) => {
                tracing::debug!(status = %s, "reporting evaluation episodes failed; the seeds go to another try");
                client = None;
            }
        }
    }
    Ok(reported)
}

/// Greedy episodes of `snapshot` from each seed, as the learner's evaluation runs a built-in task's.
fn run_greedy(
    runner: &mut Runner,
    snapshot: &Arc<PolicySnapshot>,
    seeds: &[u64],
) -> anyhow::Result<Vec<v1::EvaluatedEpisode>> {
    runner.set_policy(snapshot)?;
    seeds
        .iter()
        .map(|&seed| {
            let (episode, info) = runner.run_episode(seed, Mode::Greedy)?;
            Ok(v1::EvaluatedEpisode {
                seed,
                r#return: episode.total_reward(),
                steps: episode.len() as u32,
                success: info.success,
                terminated: episode.terminated,
            })
        })
        .collect()
}

fn authorized<T>(message: T, token: Option<&str>) -> anyhow::Result<Request<T>> {
    let mut req = Request::new(message);
    if let Some(t) = token {
        let value = format!("Bearer {t}")
            .parse()
            .map_err(|_| anyhow::anyhow!("the token contains characters not allowed in a header"))?;
        req.metadata_mut().insert("authorization", value);
    }
    Ok(req)
}

/// `future`'s output, or `None` once `stop` is cancelled first.
async fn until<T>(stop: &CancellationToken, future: impl std::future::Future<Output = T>) -> Option<T> {
    tokio::select! {
        () = stop.cancelled() => None,
        out = future => Some(out),
    }
}

async fn pause(stop: &CancellationToken, wait: Duration) {
    tokio::select! {
        () = stop.cancelled() => {}
        _ = tokio::time::sleep(wait) => {}
    }
}
