//! The compose deployment against real containers: `deploy/build-images.sh` builds the three images (from
//! the debug binaries the test command already built, FROM scratch: no registry), then the stack starts
//! from `deploy/docker-compose.yml` under a project name of its own. The test waits for health, sees the
//! learner's step and the replay size rise, scales the iceoryx2 actors from 1 to 3 and sees their ids in
//! replay, kills an actor container and sees training go on, kills replay with SIGKILL and restarts it and
//! finds every episode it held, queries the learner from the host with `hippo status` and its Prometheus
//! endpoint, and tears the stack down (volumes too), also when an assertion fails.
//!
//! Docker is required: without it the test fails and says so. `HIPPO_SKIP_COMPOSE=1` skips it, loudly.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::Duration;

use proto::v1::learner_client::LearnerClient;
use proto::v1::replay_client::ReplayClient;
use proto::v1::{InfoRequest, ReplayInfo, StatusRequest};
use tests::{binary, eventually, temp_dir};

const TOKEN: &str = "compose-test-token";
/// The tag the test builds and removes again (never the user's `local` images).
const IMAGE_TAG: &str = "compose-test";

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("workspace root").to_path_buf()
}

fn run(cmd: &mut Command) -> Output {
    let out = cmd.output().unwrap_or_else(|e| panic!("cannot run {cmd:?}: {e}"));
    if !out.status.success() {
        panic!(
            "{cmd:?} failed ({}):\n{}\n{}",
            out.status,
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
    }
    out
}

/// `docker compose` (v2) where it exists, else `docker-compose` (v1).
fn compose_program() -> Vec<String> {
    let v2 = Command::new("docker").args(["compose", "version"]).output().is_ok_and(|o| o.status.success());
    if v2 { vec!["docker".into(), "compose".into()] } else { vec!["docker-compose".into()] }
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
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
        let out = run(&mut self.compose(&["ps", "-q", service]));
        String::from_utf8_lossy(&out.stdout).lines().map(str::to_owned).filter(|l| !l.is_empty()).collect()
    }

    fn url(&self, port: &str) -> String {
        format!("http://127.0.0.1:{}", self.ports[port])
    }

    async fn replay_info(&self) -> Option<ReplayInfo> {
        let mut c = ReplayClient::connect(self.url("replay")).await.ok()?;
        Some(c.info(InfoRequest::default()).await.ok()?.into_inner())
    }

    async fn learner_updates(&self) -> Option<u64> {
        let mut c = LearnerClient::connect(self.url("learner")).await.ok()?;
        Some(c.status(StatusRequest {}).await.ok()?.into_inner().updates)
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
        // The images are rebuilt by every run; leave no layers behind.
        let images = ["replay", "learner", "actor"].map(|r| format!("hippo/{r}:{IMAGE_TAG}"));
        let _ = Command::new("docker").arg("rmi").args(&images).output();
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn compose_stack_trains_scales_and_survives_restarts() {
    if std::env::var("HIPPO_SKIP_COMPOSE").is_ok_and(|v| v == "1") {
        eprintln!("\n{0}\n=== SKIPPED: the compose test did not run (HIPPO_SKIP_COMPOSE=1) ===\n{0}\n", "=".repeat(70));
        return;
    }
    let docker = Command::new("docker").arg("info").output();
    assert!(
        docker.as_ref().is_ok_and(|o| o.status.success()),
        "the compose test needs a running Docker Engine with Compose (docker info failed: {}); \
         set HIPPO_SKIP_COMPOSE=1 to skip it explicitly",
        docker.map(|o| String::from_utf8_lossy(&o.stderr).into_owned()).unwrap_or_else(|e| e.to_string())
    );
    let program = compose_program();
    assert!(
        Command::new(&program[0]).args(&program[1..]).arg("version").output().is_ok_and(|o| o.status.success()),
        "neither `docker compose` nor `docker-compose` works; set HIPPO_SKIP_COMPOSE=1 to skip explicitly"
    );
    // The test command built the debug binaries already; the images take them as they are.
    run(Command::new(repo_root().join("deploy/build-images.sh")).args(["--profile", "debug", "--tag", IMAGE_TAG]));

    let dir = temp_dir("compose");
    let env_file = dir.join("test.env");
    std::fs::write(&env_file, format!("HIPPO_TOKEN={TOKEN}\nRUST_LOG=info\n")).unwrap();
    let ports = BTreeMap::from([("replay", free_port()), ("learner", free_port()), ("metrics", free_port())]);
    let env = vec![
        ("HIPPO_TAG", IMAGE_TAG.to_owned()),
        ("HIPPO_ENV_FILE", env_file.display().to_string()),
        ("HIPPO_REPLAY_PORT", ports["replay"].to_string()),
        ("HIPPO_LEARNER_PORT", ports["learner"].to_string()),
        ("HIPPO_METRICS_PORT", ports["metrics"].to_string()),
        ("HIPPO_REPLAY_MIN_EPISODES", "2".to_owned()),
        ("HIPPO_REPLAY_CAPACITY_STEPS", "20000000".to_owned()),
        ("HIPPO_CHECKPOINT_EVERY_UPDATES", "20".to_owned()),
        ("HIPPO_EVAL_EVERY_UPDATES", "30".to_owned()),
        ("HIPPO_PUBLISH_EVERY_UPDATES", "5".to_owned()),
        ("HIPPO_TORCH_THREADS", "1".to_owned()),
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
    let first = eventually("replay fills from the first actors", Duration::from_secs(120), || async {
        stack.replay_info().await.filter(|i| i.episodes >= 4 && i.actor_ids.len() >= 2)
    })
    .await;
    stack.updates_rise("after start").await;

    // Scale the iceoryx2 actors 1 -> 3: replay sees their ids (plus the gRPC actor's).
    run(&mut stack.compose(&["up", "-d", "--no-recreate", "--scale", "actor=3"]));
    assert_eq!(stack.containers("actor").len(), 3, "three actor containers");
    let scaled = eventually("replay sees 3 iceoryx2 actors and the gRPC actor", Duration::from_secs(120), || async {
        stack.replay_info().await.filter(|i| i.actor_ids.len() >= first.actor_ids.len() + 2)
    })
    .await;
    assert!(scaled.actor_ids.len() >= 4, "actor ids {:?}", scaled.actor_ids);

    // Kill one actor container: training goes on.
    let victim = stack.containers("actor")[0].clone();
    run(Command::new("docker").args(["kill", &victim]));
    stack.updates_rise("after killing an actor").await;

    // Scale down, then SIGKILL replay and start it again: every episode it held is still there (each
    // stored episode was acknowledged only after its fsync), under every actor's numbering.
    run(&mut stack.compose(&["up", "-d", "--no-recreate", "--scale", "actor=1"]));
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
    let metrics = http_get(&format!("127.0.0.1:{}", stack.ports["metrics"]), "/metrics");
    assert!(metrics.contains("hippo_learner_updates_total"), "metrics: {metrics}");
    drop(stack);
    std::fs::remove_dir_all(&dir).ok();
}

/// A plain HTTP/1.1 GET (the metrics endpoint needs nothing more).
fn http_get(addr: &str, path: &str) -> String {
    use std::io::{Read, Write};
    let mut s = std::net::TcpStream::connect(addr).unwrap_or_else(|e| panic!("connect {addr}: {e}"));
    write!(s, "GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n").unwrap();
    let mut body = String::new();
    s.read_to_string(&mut body).unwrap();
    body
}
