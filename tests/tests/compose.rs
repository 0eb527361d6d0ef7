//! The compose deployment against real containers: `deploy/build-images.sh` builds the four images (from
//! the debug binaries the test command already built and the project's Python package, FROM scratch: no
//! registry) and replay refuses the example token of `deploy/env.example`; then the stack starts from
//! `deploy/docker-compose.yml` with its own defaults (the rate limiter on) under a project name of its
//! own. The test waits for health and for episodes from all three kinds of actor (iceoryx2, gRPC, the
//! Python actor of a Gymnasium environment), sees the learner's step and the replay size rise, scales the
//! iceoryx2 actors from 1 to 3 and the Python actors from 1 to 2 and sees their ids in replay, kills an actor container and sees training go on, kills replay with SIGKILL and restarts it and
//! finds every episode it held and both transports delivering again, queries the learner from the host
//! with `hippo status`, waits for an evaluation well above the first, reads the Prometheus endpoint, and
//! tears the stack down (volumes too), also when an assertion fails.
//!
//! Docker is required: without it the test fails and says so. `HIPPO_SKIP_COMPOSE=1` skips it, loudly.

use std::collections::BTreeMap;
use std::process::Command;
use std::time::Duration;

use proto::v1::learner_client::LearnerClient;
use proto::v1::replay_client::ReplayClient;
use proto::v1::{InfoRequest, ReplayInfo};
use tests::docker::{build_images, free_port, http_get, lines, remove_images, repo_root, require_engine, run};
use tests::{binary, eventually, temp_dir};

const TOKEN: &str = "compose-test-token";
/// The tag the test builds and removes again (never the user's `local` images).
const IMAGE_TAG: &str = "compose-test";

/// `docker compose` (v2) where it exists, else `docker-compose` (v1).
fn compose_program() -> Vec<String> {
    let v2 = Command::new("docker").args(["compose", "version"]).output().is_ok_and(|o| o.status.success());
    if v2 { vec!["docker".into(), "compose".into()] } else { vec!["docker-compose".into()] }
}

/// A running stack; dropping it prints the services' last log lines (when failing) and removes
/// containers, networks and volumes.
struct Stack {
    program: Vec<String>,
    project: String,
    env: Vec<(String, String)>,
    ports: BTreeMap<&'static str, u16>,
}

impl Stack {
    fn compose(&self, args: &[&str]) -> Command {
        let mut cmd = Command::new(&self.program[0]);
        cmd.args(&self.program[1..])
            .args(["-p", &self.project, "-f"])
            .arg(repo_root().join("deploy/docker-compose.yml"))
            .args(args)
            .envs(self.env.iter().map(|(k, v)| (k.as_str(), v.as_str())));
        cmd
    }

    fn containers(&self, service: &str) -> Vec<String> {
        lines(&mut self.compose(&["ps", "-q", service]))
    }

    fn url(&self, port: &str) -> String {
        format!("http://127.0.0.1:{}", self.ports[port])
    }

    async fn replay_info(&self) -> Option<ReplayInfo> {
        tests::docker::replay_info(self.url("replay")).await
    }

    async fn next_seqs(&self, ids: &[u64]) -> Option<BTreeMap<u64, u64>> {
        tests::docker::next_seqs(self.url("replay"), ids).await
    }

    async fn learner_updates(&self) -> Option<u64> {
        tests::docker::learner_updates(self.url("learner")).await
    }

    async fn updates_rise(&self, what: &str) {
        let start = eventually(&format!("{what}: the learner answers"), Duration::from_secs(60), || async {
            self.learner_updates().await
        })
        .await;
        eventually(&format!("{what}: the learner's step rises past {start}"), Duration::from_secs(120), || async {
            self.learner_updates().await.filter(|&u| u > start)
        })
        .await;
    }
}

impl Drop for Stack {
    fn drop(&mut self) {
        if std::thread::panicking()
            && let Ok(out) = self.compose(&["logs", "--no-color", "--tail", "40"]).output()
        {
            eprintln!("--- compose logs ---\n{}", String::from_utf8_lossy(&out.stdout));
            if let Ok(ps) = self.compose(&["ps", "-a"]).output() {
                eprintln!("--- containers (exit codes) ---\n{}", String::from_utf8_lossy(&ps.stdout));
            }
        }
        let _ = self.compose(&["down", "-v", "--remove-orphans", "-t", "5"]).output();
        remove_images(IMAGE_TAG);
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn compose_stack_trains_scales_and_survives_restarts() {
    if std::env::var("HIPPO_SKIP_COMPOSE").is_ok_and(|v| v == "1") {
        eprintln!("\n{0}\n=== SKIPPED: the compose test did not run (HIPPO_SKIP_COMPOSE=1) ===\n{0}\n", "=".repeat(70));
        return;
    }
    require_engine("HIPPO_SKIP_COMPOSE");
    let program = compose_program();
    assert!(
        Command::new(&program[0]).args(&program[1..]).arg("version").output().is_ok_and(|o| o.status.success()),
        "neither `docker compose` nor `docker-compose` works; set HIPPO_SKIP_COMPOSE=1 to skip explicitly"
    );
    // The test command built the debug binaries already; the images take them as they are.
    build_images(IMAGE_TAG);

    // The example token left in place: replay refuses to start, and says why.
    let example = Command::new("docker")
        .args(["run", "--rm", "-e", &format!("HIPPO_TOKEN={}", net::EXAMPLE_TOKEN)])
        .arg(format!("hippo/replay:{IMAGE_TAG}"))
        .output()
        .expect("docker run");
    let said = String::from_utf8_lossy(&example.stderr);
    assert!(!example.status.success() && said.contains("deploy/env.example"), "replay with the example token: {said}");

    let dir = temp_dir("compose");
    let env_file = dir.join("test.env");
    std::fs::write(&env_file, format!("HIPPO_TOKEN={TOKEN}\nRUST_LOG=info\n")).unwrap();
    let ports = BTreeMap::from([
        ("replay", free_port()),
        ("learner", free_port()),
        ("metrics", free_port()),
        ("replay-metrics", free_port()),
    ]);
    let env = vec![
        ("HIPPO_TAG", IMAGE_TAG.to_owned()),
        ("HIPPO_ENV_FILE", env_file.display().to_string()),
        ("HIPPO_REPLAY_PORT", ports["replay"].to_string()),
        ("HIPPO_LEARNER_PORT", ports["learner"].to_string()),
        ("HIPPO_METRICS_PORT", ports["metrics"].to_string()),
        ("HIPPO_REPLAY_METRICS_PORT", ports["replay-metrics"].to_string()),
        // The stack's own defaults otherwise: the rate limiter at the pendulum preset's replay ratio.
        ("HIPPO_CHECKPOINT_EVERY_ENV_STEPS", "400".to_owned()),
        ("HIPPO_EVAL_EVERY_ENV_STEPS", "2000".to_owned()),
        ("HIPPO_PUBLISH_EVERY_UPDATES", "10".to_owned()),
        ("HIPPO_ACTOR_CPUS", "0.25".to_owned()),
    ];
    let stack = Stack {
        program,
        project: format!("hippo-test-{}", std::process::id()),
        env: env.into_iter().map(|(k, v)| (k.to_owned(), v)).collect(),
        ports,
    };

    // Start: health checks gate the learner on replay and the actors on both.
    run(&mut stack.compose(&["up", "-d"]));
    // Once the first actor's episodes are in, the rate limiter admits one episode per 50 updates (the
    // preset's 0.25 per step): on a slow host the second actor's first episode can wait minutes.
    // Three actors, one of each kind (iceoryx2, gRPC, the Python actor of a Gymnasium environment), each
    // storing under an id of its own: three ids from three containers that never restarted.
    let first = eventually("replay fills from the first actors", Duration::from_secs(300), || async {
        stack.replay_info().await.filter(|i| i.episodes >= 4 && i.actor_ids.len() >= 3)
    })
    .await;
    for service in ["actor", "actor-grpc", "actor-python"] {
        for container in stack.containers(service) {
            let state =
                run(Command::new("docker").args(["inspect", "-f", "{{.RestartCount}} {{.State.Running}}", &container]));
            assert_eq!(String::from_utf8_lossy(&state.stdout).trim(), "0 true", "{service} container {container}");
        }
    }
    stack.updates_rise("after start").await;

    // Scale the iceoryx2 actors 1 -> 3 and the Python actors 1 -> 2: replay sees their ids (plus the gRPC
    // actor's).
    run(&mut stack.compose(&["up", "-d", "--no-recreate", "--scale", "actor=3", "--scale", "actor-python=2"]));
    assert_eq!(stack.containers("actor").len(), 3, "three actor containers");
    assert_eq!(stack.containers("actor-python").len(), 2, "two Python actor containers");
    let scaled = eventually(
        "replay sees 3 iceoryx2 actors, 2 Python actors and the gRPC actor",
        Duration::from_secs(300),
        || async { stack.replay_info().await.filter(|i| i.actor_ids.len() >= first.actor_ids.len() + 3) },
    )
    .await;
    assert!(scaled.actor_ids.len() >= 6, "actor ids {:?}", scaled.actor_ids);

    // Kill one actor container: training goes on.
    let victim = stack.containers("actor")[0].clone();
    run(Command::new("docker").args(["kill", &victim]));
    stack.updates_rise("after killing an actor").await;

    // Scale down, then SIGKILL replay and start it again: every episode it held is still there (each
    // stored episode was acknowledged only after its fsync), under every actor's numbering.
    run(&mut stack.compose(&["up", "-d", "--no-recreate", "--scale", "actor=1", "--scale", "actor-python=1"]));
    let replay = stack.containers("replay");
    let before = stack.replay_info().await.expect("replay info before the restart");
    let mut next_before = BTreeMap::new();
    for &id in &before.actor_ids {
        let mut c = ReplayClient::connect(stack.url("replay")).await.unwrap();
        next_before.insert(id, c.info(InfoRequest { actor_id: Some(id) }).await.unwrap().into_inner().next_seq);
    }
    run(Command::new("docker").args(["kill", "--signal", "KILL", &replay[0]]));
    run(&mut stack.compose(&["up", "-d", "--no-recreate", "replay"]));
    let after = eventually("replay is back", Duration::from_secs(90), || async { stack.replay_info().await }).await;
    assert!(
        after.episodes >= before.episodes,
        "replay lost episodes over a kill -9: {} before, {} after",
        before.episodes,
        after.episodes
    );
    for (id, next) in next_before {
        let mut c = ReplayClient::connect(stack.url("replay")).await.unwrap();
        let now = c.info(InfoRequest { actor_id: Some(id) }).await.unwrap().into_inner().next_seq;
        assert!(now >= next, "actor {id}: episodes up to seq {next} were stored before the kill, {now} after");
    }
    stack.updates_rise("after the replay restart").await;
    // Both transports deliver again: the iceoryx2 actor (it shares replay's /dev/shm volume, which
    // outlives the restart) and the gRPC actor.
    // (An actor restarted around the kill stores under a new id: every id replay knows counts.)
    let restarted = stack.next_seqs(&after.actor_ids).await.expect("replay answers");
    eventually(
        "the iceoryx2 and the gRPC actor both store episodes after the restart",
        Duration::from_secs(180),
        || async {
            let ids = stack.replay_info().await?.actor_ids;
            let now = stack.next_seqs(&ids).await?;
            let rose = now.iter().filter(|(id, n)| **n > restarted.get(*id).copied().unwrap_or(0)).count();
            (rose >= 2).then_some(())
        },
    )
    .await;

    // Query from the host: the project's CLI, and Prometheus.
    let out = run(Command::new(binary("cli", "hippo")).args([
        "status",
        "--json",
        "--learner",
        &stack.url("learner"),
        "--replay",
        &stack.url("replay"),
    ]));
    let status: serde_json::Value = serde_json::from_slice(&out.stdout).expect("hippo status --json prints JSON");
    assert!(status["learner"]["updates"].as_u64().unwrap() > 0, "{status}");
    assert!(status["learner"]["snapshot_version"].as_u64().unwrap() > 1, "{status}");
    assert_eq!(status["learner"]["task"], "pendulum");
    assert!(status["replay"]["episodes"].as_u64().unwrap() >= after.episodes, "{status}");
    eventually("the learner has evaluated its policy", Duration::from_secs(120), || async {
        let mut c = LearnerClient::connect(stack.url("learner")).await.ok()?;
        let evals = c.eval_results(proto::v1::EvalResultsRequest {}).await.ok()?.into_inner().results;
        evals.first().filter(|e| e.episodes > 0 && e.return_mean.is_finite()).cloned()
    })
    .await;
    // The stack learns as it stands: a later evaluation beats the first by a clear margin (a random
    // pendulum policy scores about -1 250; the preset reaches -720 by 2 500 updates).
    let learned = eventually("an evaluation 300 above the first", Duration::from_secs(1200), || async {
        let mut c = LearnerClient::connect(stack.url("learner")).await.ok()?;
        let evals = c.eval_results(proto::v1::EvalResultsRequest {}).await.ok()?.into_inner().results;
        let first = evals.first()?.return_mean;
        evals.iter().find(|e| e.return_mean >= first + 300.0).map(|e| (first, e.clone()))
    })
    .await;
    println!(
        "compose: evaluation return {:.0} at the first evaluation, {:.0} at update {}",
        learned.0, learned.1.return_mean, learned.1.updates
    );
    let metrics = http_get(&format!("127.0.0.1:{}", stack.ports["metrics"]), "/metrics");
    assert!(metrics.contains("hippo_learner_updates_total"), "metrics: {metrics}");
    let metrics = http_get(&format!("127.0.0.1:{}", stack.ports["replay-metrics"]), "/metrics");
    assert!(
        metrics.contains("hippo_replay_inserted_episodes_total")
            && metrics.contains("hippo_replay_refused_episodes_total"),
        "replay's metrics: {metrics}"
    );
    drop(stack);
    std::fs::remove_dir_all(&dir).ok();
}
