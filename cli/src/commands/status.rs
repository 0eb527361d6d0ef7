//! `hippo status`: a read-only gRPC client of a running learner and replay server.

use std::path::Path;

use anyhow::{Context, Result};
use proto::v1::{EvalResult, LearnerStatus, ReplayInfo};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The learner's gRPC URL (HIPPO_LEARNER_URL).
    #[arg(long, env = "HIPPO_LEARNER_URL", default_value = "http://127.0.0.1:50052")]
    pub learner: String,
    /// The replay server's gRPC URL; "" skips it (HIPPO_REPLAY_URL).
    #[arg(long, env = "HIPPO_REPLAY_URL", default_value = "http://127.0.0.1:50051")]
    pub replay: String,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub tls: net::flags::ClientTls,
}

pub fn run(args: Args) -> Result<()> {
    let Args { learner, replay, json, tls } = args;
    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
    runtime.block_on(status(&learner, &replay, json, tls.ca()))
}

async fn status(learner: &str, replay: &str, json: bool, tls_ca: Option<&Path>) -> Result<()> {
    use proto::v1::learner_client::LearnerClient;
    use proto::v1::replay_client::ReplayClient;
    use proto::v1::{EvalResultsRequest, InfoRequest, PolicyRequest, StatusRequest};
    let connect = |url: &str| {
        let url = url.to_owned();
        async move {
            net::endpoint(&url, tls_ca)
                .map_err(anyhow::Error::msg)?
                .connect()
                .await
                .with_context(|| format!("cannot reach {url}"))
        }
    };
    let mut lc = LearnerClient::new(connect(learner).await?).max_decoding_message_size(256 << 20);
    let st = lc.status(StatusRequest {}).await.context("learner Status")?.into_inner();
    let policy = lc.get_policy(PolicyRequest { min_version: 0 }).await.context("learner GetPolicy")?.into_inner();
    let evals = lc.eval_results(EvalResultsRequest {}).await.context("learner EvalResults")?.into_inner().results;
    let params: usize = policy.tensors.iter().map(|t| t.data.len()).sum();
    let info = if replay.is_empty() {
        None
    } else {
        let mut rc = ReplayClient::new(connect(replay).await?);
        Some(rc.info(InfoRequest::default()).await.context("replay Info")?.into_inner())
    };
    if json {
        print_json(&st, params, &evals, info.as_ref());
    } else {
        print_text(learner, replay, &st, params, &evals, info.as_ref());
    }
    Ok(())
}

/// The learner's status and the replay server's info as one JSON object.
fn print_json(st: &LearnerStatus, params: usize, evals: &[EvalResult], info: Option<&ReplayInfo>) {
    let last = evals.last();
    let value = serde_json::json!({
        "learner": {
            "algorithm": st.algorithm, "task": st.task, "updates": st.updates,
            "snapshot_version": st.snapshot_version, "sampled_steps": st.sampled_steps,
            "critic_loss": st.critic_loss, "actor_loss": st.actor_loss,
            "updates_per_second": st.updates_per_second, "last_checkpoint_updates": st.last_checkpoint_updates,
            "policy_parameters": params, "evaluations": evals.len(),
            "last_eval": last.map(|e| serde_json::json!({
                "updates": e.updates, "env_steps": e.env_steps, "return_mean": e.return_mean,
                "return_std": e.return_std, "success_rate": e.success_rate,
            })),
        },
        "replay": info.map(|i| serde_json::json!({
            "episodes": i.episodes, "steps": i.steps, "capacity_steps": i.capacity_steps,
            "inserted_episodes": i.inserted_episodes, "inserted_steps": i.inserted_steps,
            "sampled_batches": i.sampled_batches, "actor_ids": i.actor_ids,
            "damaged_records": i.damaged_records, "damaged_bytes": i.damaged_bytes,
            "resends_stored_once": i.resends_stored_once,
            "refused": { "shape": i.refused_shape, "values": i.refused_values, "token": i.refused_token,
                         "size": i.refused_size },
            "damaged_keys": i.damaged_keys.iter().map(|k| [k.actor_id, k.seq]).collect::<Vec<_>>(),
        })),
    });
    println!("{value}");
}

/// The learner's status and the replay server's info as text.
fn print_text(
    learner: &str,
    replay: &str,
    st: &LearnerStatus,
    params: usize,
    evals: &[EvalResult],
    info: Option<&ReplayInfo>,
) {
    println!("learner   {learner}");
    println!(
        "  {} on {}: {} updates ({:.1}/s), snapshot v{} ({params} parameters), last checkpoint at {} updates",
        st.algorithm, st.task, st.updates, st.updates_per_second, st.snapshot_version, st.last_checkpoint_updates
    );
    println!("  losses: critic {:.4}, actor {:.4}; {} steps sampled", st.critic_loss, st.actor_loss, st.sampled_steps);
    match evals.last() {
        Some(e) => println!(
            "  newest of {} evaluations: return {:.1} +- {:.1} over {} episodes at {} updates, {} env steps",
            evals.len(),
            e.return_mean,
            e.return_std,
            e.episodes,
            e.updates,
            e.env_steps
        ),
        None => println!("  no evaluation yet"),
    }
    if let Some(i) = info {
        println!("replay    {replay}");
        println!(
            "  {} episodes, {} / {} steps; {} episodes inserted, {} batches sampled; {} actors",
            i.episodes,
            i.steps,
            i.capacity_steps,
            i.inserted_episodes,
            i.sampled_batches,
            i.actor_ids.len()
        );
        println!(
            "  {} resends stored once; refused: {} for their shape, {} for values, {} for the token, {} for size",
            i.resends_stored_once, i.refused_shape, i.refused_values, i.refused_token, i.refused_size
        );
        if i.damaged_records > 0 {
            let keys: Vec<String> = i.damaged_keys.iter().map(|k| format!("{}/{}", k.actor_id, k.seq)).collect();
            println!(
                "  its start found {} damaged records ({} bytes) in the log, moved to side files; episodes lost: {}",
                i.damaged_records,
                i.damaged_bytes,
                if keys.is_empty() { "none readable".to_owned() } else { keys.join(" ") }
            );
        }
    }
}
