//! The distributed service end to end, as real processes on loopback: a replay server, a learner and two
//! actors, one sending over iceoryx2 and one over gRPC. Replay fills, the learner's step and snapshot version rise, actors pick up new versions; a
//! `kill -9` of an actor leaves no partial episode; a restarted learner resumes from its checkpoint.

use std::time::Duration;

use proto::v1::learner_client::LearnerClient;
use proto::v1::replay_client::ReplayClient;
use proto::v1::{InfoRequest, LearnerStatus, SampleRequest, StatusRequest};
use tests::{Proc, binary, eventually, temp_dir};
use tonic::transport::Channel;

const TOKEN: &str = "e2e-token";
const ENV: [(&str, &str); 2] = [("HIPPO_TOKEN", TOKEN), ("RUST_LOG", "warn")];

const RUN: &str = r#"
[run]
batch_episodes = 4
publish_every_updates = 5
torch_threads = 1
eval_every_env_steps = 1000
checkpoint_every_env_steps = 800
"#;

fn learner(dir: &std::path::Path, replay: &str) -> Proc {
    let bin = binary("learner", "hippo-learner");
    let cfg = dir.join("learner.toml");
    std::fs::write(&cfg, format!("{}{RUN}", tests::TINY_PENDULUM_AGENT)).unwrap();
    let run_dir = dir.join("run");
    // The process's own settings partly from its options file, partly from flags (which win).
    let options = dir.join("learner-options.toml");
    let file = format!("listen = \"127.0.0.1:50052\"\nrun_dir = {:?}\n", run_dir.display().to_string());
    std::fs::write(&options, file).unwrap();
    let args = [
        "--config",
        cfg.to_str().unwrap(),
        "--options",
        options.to_str().unwrap(),
        "--replay",
        replay,
        "--listen",
        "127.0.0.1:0",
        "--metrics-listen",
        "127.0.0.1:0",
        "--device",
        "cpu",
    ];
    Proc::start_reading(&bin, &args, &ENV, 2)
}

fn ipc_service() -> String {
    format!("hippo/test/e2e-{}", std::process::id())
}

fn actor(id: &str, transport: &str, replay: &str, learner: &str, envs: &str) -> Proc {
    let bin = binary("actor", "hippo-actor");
    let ipc = ipc_service();
    let args = [
        "run",
        "--task",
        "pendulum",
        "--actor-id",
        id,
        "--transport",
        transport,
        "--replay",
        replay,
        "--learner",
        learner,
        "--warmup-episodes",
        "1",
    ];
    Proc::spawn(&bin, &args, &[ENV[0], ENV[1], ("HIPPO_IPC_SERVICE", &ipc), ("HIPPO_ENVS", envs)])
}

async fn status(url: &str) -> Option<LearnerStatus> {
    let mut c = LearnerClient::connect(url.to_owned()).await.ok()?;
    Some(c.status(StatusRequest {}).await.ok()?.into_inner())
}

#[tokio::test]
async fn replay_learner_and_two_actors_train_together_and_survive_kills() {
    let dir = temp_dir("e2e");
    let replay_bin = binary("replay", "hippo-replay");
    let data = dir.join("replay");
    let ipc = ipc_service();
    let replay = Proc::start(
        &replay_bin,
        &[
            "--listen",
            "127.0.0.1:0",
            "--data-dir",
            data.to_str().unwrap(),
            "--min-episodes",
            "2",
            "--ipc-service",
            &ipc,
        ],
        &ENV,
    );
    let replay_url = replay.url();
    let mut learner_proc = learner(&dir, &replay_url);
    let learner_url = learner_proc.url();
    let metrics_addr = learner_proc.lines[1].strip_prefix("metrics on ").unwrap().to_owned();
    // One actor over iceoryx2 (same host), one over gRPC stepping three task instances batched.
    let mut a1 = actor("1", "ipc", &replay_url, &learner_url, "1");
    let mut a2 = actor("2", "grpc", &replay_url, &learner_url, "3");

    let mut rc = ReplayClient::connect(replay_url.clone()).await.unwrap();
    // Replay fills from both actors; the learner updates and publishes.
    let seen = eventually("both actors' episodes in replay", Duration::from_secs(120), || {
        let mut rc = rc.clone();
        async move {
            let info = rc.info(InfoRequest::default()).await.ok()?.into_inner();
            (info.actor_ids == vec![1, 2] && info.episodes >= 6).then_some(info)
        }
    })
    .await;
    assert!(seen.steps >= 6 * 200);
    let st = eventually("learner progress", Duration::from_secs(120), || async {
        let s = status(&learner_url).await?;
        (s.updates >= 30 && s.snapshot_version >= 4).then_some(s)
    })
    .await;
    assert_eq!((st.task.as_str(), st.algorithm.as_str()), ("pendulum", "rdpg"));
    // Actors act with newer snapshots than the first.
    eventually("an episode from a newer policy", Duration::from_secs(120), || {
        let mut rc = rc.clone();
        async move {
            let batch = rc.sample(SampleRequest { batch: 64, timeout_ms: 1000 }).await.ok()?.into_inner();
            batch.episodes.iter().any(|e| e.policy_version >= 2).then_some(())
        }
    })
    .await;
    // Prometheus metrics over HTTP, also when the request arrives in pieces (as through a proxy).
    let http = |parts: &'static [&'static [u8]]| {
        let addr = metrics_addr.clone();
        async move {
            use tokio::io::{AsyncReadExt, AsyncWriteExt};
            let mut s = tokio::net::TcpStream::connect(&addr).await.unwrap();
            s.set_nodelay(true).unwrap();
            for part in parts {
                s.write_all(part).await.unwrap();
                tokio::time::sleep(Duration::from_millis(50)).await;
            }
            let mut out = String::new();
            s.read_to_string(&mut out).await.unwrap();
            out
        }
    };
    let body = http(&[b"GET ", b"/metrics", b" HTTP/1.1\r\nHost: x\r\n", b"Connection: close\r\n\r\n"]).await;
    assert!(body.starts_with("HTTP/1.1 200") && body.contains("hippo_learner_updates_total "), "{body}");
    for family in
        ["# TYPE hippo_learner_updates counter", "hippo_learner_eval_return_mean ", "hippo_learner_env_steps "]
    {
        assert!(body.contains(family), "no {family:?} in {body}");
    }
    assert!(body.trim_end().ends_with("# EOF"), "an OpenMetrics exposition ends with # EOF: {body}");
    let other = http(&[b"GET /other HTTP/1.1\r\nConnection: close\r\n\r\n"]).await;
    assert!(other.starts_with("HTTP/1.1 404"), "{other}");
    let post = http(&[b"POST /metrics HTTP/1.1\r\nContent-Length: 0\r\nConnection: close\r\n\r\n"]).await;
    assert!(post.starts_with("HTTP/1.1 405"), "{post}");
    // The learner evaluates its newest policy, serves the history and writes the run folder's curve.
    let evals = eventually("an evaluation", Duration::from_secs(120), || async {
        let mut c = LearnerClient::connect(learner_url.clone()).await.ok()?;
        let r = c.eval_results(proto::v1::EvalResultsRequest {}).await.ok()?.into_inner().results;
        (!r.is_empty()).then_some(r)
    })
    .await;
    assert!(evals[0].episodes > 0 && evals[0].return_mean.is_finite() && evals[0].updates > 0, "{evals:?}");
    assert!(evals[0].env_steps >= 1000, "due by run.eval_every_env_steps, counted in replay's inserted steps");
    let run_dir = dir.join("run");
    let csv = learner::eval::read_csv(&run_dir.join("eval.csv")).unwrap();
    assert_eq!(csv[0].return_mean, evals[0].return_mean, "eval.csv holds what EvalResults serves");
    assert!(run_dir.join("learning_curve.png").exists());

    // kill -9 one actor in the middle of whatever episode it is stepping: replay holds only whole ones.
    a1.kill9();
    let ask = |id| InfoRequest { actor_id: Some(id) };
    // Actor 2's own numbering, not the episodes held: at the actors' pace the buffer is full within
    // seconds, and from then on every new episode evicts an old one.
    let before = rc.info(ask(2)).await.unwrap().into_inner().next_seq;
    let batch = rc.sample(SampleRequest { batch: 256, timeout_ms: 1000 }).await.unwrap().into_inner();
    assert!(batch.episodes.iter().all(|e| e.rewards.len() == 200 && e.observations.len() == 201 * 2));
    eventually("the other actor to keep going", Duration::from_secs(120), || {
        if let Ok(Some(status)) = a2.child.try_wait() {
            panic!("the gRPC actor exited ({status}) instead of going on");
        }
        let mut rc = rc.clone();
        async move { (rc.info(ask(2)).await.ok()?.into_inner().next_seq > before).then_some(()) }
    })
    .await;
    // The same actor id started again continues its numbering where replay says it stopped: its new
    // episodes are stored, not taken for resends of the old ones.
    let stopped_at = rc.info(ask(1)).await.unwrap().into_inner().next_seq;
    assert!(stopped_at > 0);
    let mut a1_again = actor("1", "ipc", &replay_url, &learner_url, "1");
    eventually("the restarted actor 1 adds new episodes", Duration::from_secs(60), || {
        let mut rc = rc.clone();
        async move { (rc.info(ask(1)).await.ok()?.into_inner().next_seq > stopped_at).then_some(()) }
    })
    .await;

    // Restart the learner: it resumes from its last checkpoint (step and version do not go back).
    let last = eventually("a learner checkpoint", Duration::from_secs(120), || async {
        let s = status(&learner_url).await?;
        (s.last_checkpoint_updates >= 20).then_some(s)
    })
    .await;
    learner_proc.kill9();
    // Its checkpoints carry the run state the embedded trainer's do: the environment steps replay had
    // taken in when the learner drew its batch, which `hippo eval` reads.
    let newest = learner::checkpoint::latest(&dir.join("run").join("checkpoints")).expect("a learner checkpoint");
    let state: learner::checkpoint::CheckpointState =
        serde_json::from_str(&std::fs::read_to_string(newest.join("state.json")).unwrap()).unwrap();
    assert!(state.run.env_steps >= 200 && state.run.snapshot_version > 1, "{:?}", state.run);
    let restarted = learner(&dir, &replay_url);
    let restarted_url = restarted.url();
    let resumed = eventually("the restarted learner", Duration::from_secs(60), || status(&restarted_url)).await;
    assert!(
        resumed.updates >= last.last_checkpoint_updates,
        "resumed at {} < checkpoint {}",
        resumed.updates,
        last.last_checkpoint_updates
    );
    assert!(resumed.snapshot_version > 1, "snapshot version restored: {}", resumed.snapshot_version);
    let mut lc: LearnerClient<Channel> = LearnerClient::connect(restarted.url()).await.unwrap();
    let p = lc.get_policy(proto::v1::PolicyRequest { min_version: 0 }).await.unwrap().into_inner();
    assert_eq!(p.version, resumed.snapshot_version.max(p.version));
    // An unauthenticated admin call is refused.
    let denied = lc.checkpoint(proto::v1::CheckpointRequest {}).await.unwrap_err();
    assert_eq!(denied.code(), tonic::Code::Unauthenticated);
    // SIGTERM stops every process promptly (iceoryx2 must not swallow the signal), the actor first.
    let status = a1_again.terminate(Duration::from_secs(15)).expect("the iceoryx2 actor exits on SIGTERM");
    assert!(status.success(), "actor exit status {status}");
    let mut replay = replay;
    let status = replay.terminate(Duration::from_secs(15)).expect("replay exits on SIGTERM");
    assert!(status.success(), "replay exit status {status}");
    std::fs::remove_dir_all(&dir).ok();
    let _ = &mut rc;
}

#[test]
fn a_bad_learner_options_file_is_refused_with_the_field_named() {
    let dir = temp_dir("learner-options");
    let options = dir.join("bad.toml");
    // A learner started on `text` as its options file: whether it failed, and what it said.
    let start_with = |text: &str| {
        std::fs::write(&options, text).unwrap();
        let out = std::process::Command::new(binary("learner", "hippo-learner"))
            .args([
                "--options",
                options.to_str().unwrap(),
                "--listen",
                "127.0.0.1:0",
                "--metrics-listen",
                "127.0.0.1:0",
            ])
            .env("RUST_LOG", "warn")
            .output()
            .unwrap();
        (!out.status.success(), String::from_utf8_lossy(&out.stderr).into_owned())
    };
    let (failed, stderr) = start_with("checkpoint_every_updatez = 5\n");
    assert!(failed, "a misspelt option must not start a learner");
    assert!(stderr.contains("checkpoint_every_updatez") && stderr.contains("bad.toml"), "{stderr}");
    // The cadence in updates that the learner once had is refused with the setting that replaced it.
    let (failed, stderr) = start_with("eval_every_updates = 500\n");
    assert!(failed && stderr.contains("--set run.eval_every_env_steps="), "{stderr}");
    std::fs::remove_dir_all(&dir).ok();
}
