//! The Docker Swarm deployment against a real single-node swarm: the test initialises a swarm when the
//! engine is in none (and leaves it again at the end, only then), builds the images from the debug
//! binaries, and deploys `deploy/stack.yml` as a stack of its own. It waits for replay and the learner to
//! answer through the published ports, for the learner's step to rise and for the iceoryx2 actor and the
//! gRPC actor each to store episodes. It scales the iceoryx2 actors to 3 (tasks started at once, each in
//! a PID namespace of its own, all on replay's shared memory) and sees each new one store episodes, kills
//! one actor task's container and sees the swarm replace it while replay's inserts keep rising, kills
//! replay with SIGKILL and finds every episode it held under every actor's numbering once the swarm has
//! restarted it, sees both transports deliver again, queries the learner and replay with `hippo status`
//! and replay's /metrics, and removes the stack, its volumes and the images, also when an assertion
//! fails.
//!
//! Docker is required: without it the test fails and says so. `HIPPO_SKIP_SWARM=1` skips it, loudly.

use std::collections::{BTreeMap, BTreeSet};
use std::process::Command;
use std::time::Duration;

use proto::v1::ReplayInfo;
use tests::docker::{build_images, free_port, lines, remove_images, repo_root, require_engine, run};
use tests::{binary, eventually, temp_dir};

const TOKEN: &str = "swarm-test-token";
/// The tag the test builds and removes again (never the user's `local` images).
const IMAGE_TAG: &str = "swarm-test";

fn swarm_state() -> String {
    lines(Command::new("docker").args(["info", "--format", "{{.Swarm.LocalNodeState}}"])).concat()
}

/// The engine's swarm membership for the test: joined here if it was in none, left again on drop.
struct Swarm {
    created: bool,
}

impl Swarm {
    fn join() -> Swarm {
        if swarm_state() == "active" {
            return Swarm { created: false };
        }
        // A single-node swarm on the loopback address: nothing leaves this host.
        let init = Command::new("docker").args(["swarm", "init", "--advertise-addr", "127.0.0.1"]).output().unwrap();
        assert!(init.status.success(), "docker swarm init failed: {}", String::from_utf8_lossy(&init.stderr));
        Swarm { created: true }
    }
}

impl Drop for Swarm {
    fn drop(&mut self) {
        if self.created {
            let _ = Command::new("docker").args(["swarm", "leave", "--force"]).output();
        }
    }
}

/// A deployed stack; dropping it prints its services' last log lines (when failing), removes the stack
/// and its volumes, and the images.
struct Stack {
    name: String,
    env: Vec<(String, String)>,
    ports: BTreeMap<&'static str, u16>,
}

impl Stack {
    fn service(&self, s: &str) -> String {
        format!("{}_{s}", self.name)
    }

    fn docker(&self, args: &[&str]) -> Command {
        let mut cmd = Command::new("docker");
        cmd.args(args).current_dir(repo_root()).envs(self.env.iter().map(|(k, v)| (k.as_str(), v.as_str())));
        cmd
    }

    /// The running containers of a service's tasks.
    fn containers(&self, s: &str) -> Vec<String> {
        lines(&mut self.docker(&[
            "ps",
            "-q",
            "--filter",
            &format!("label=com.docker.swarm.service.name={}", self.service(s)),
            "--filter",
            "status=running",
        ]))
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

    /// The actor ids a service's tasks started with (from their "actor starting" log lines).
    fn actor_ids(&self, s: &str) -> BTreeSet<u64> {
        let out = self.docker(&["service", "logs", "--raw", "--no-trunc", &self.service(s)]).output();
        let Ok(out) = out else { return BTreeSet::new() };
        let text = String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr);
        text.lines()
            .filter(|l| l.contains("actor starting"))
            .filter_map(|l| l.split_whitespace().find_map(|w| w.strip_prefix("actor_id=")?.parse().ok()))
            .collect()
    }

    /// Waits until actors of `service` (at least `count` of them, none of `not`) have stored episodes
    /// past `since`'s numbering; returns their ids.
    async fn deliver(
        &self,
        what: &str,
        service: &str,
        count: usize,
        since: &BTreeMap<u64, u64>,
        not: &BTreeSet<u64>,
    ) -> BTreeSet<u64> {
        eventually(what, Duration::from_secs(240), || async {
            let ids: Vec<u64> = self.actor_ids(service).difference(not).copied().collect();
            let now = self.next_seqs(&ids).await?;
            let rose: BTreeSet<u64> =
                now.iter().filter(|(id, n)| **n > since.get(*id).copied().unwrap_or(0)).map(|(id, _)| *id).collect();
            (rose.len() >= count).then_some(rose)
        })
        .await
    }

    async fn learner_updates(&self) -> Option<u64> {
        tests::docker::learner_updates(self.url("learner")).await
    }

    async fn updates_rise(&self, what: &str) {
        let start = eventually(&format!("{what}: the learner answers"), Duration::from_secs(180), || async {
            self.learner_updates().await
        })
        .await;
        eventually(&format!("{what}: the learner's step rises past {start}"), Duration::from_secs(180), || async {
            self.learner_updates().await.filter(|&u| u > start)
        })
        .await;
    }
}

impl Drop for Stack {
    fn drop(&mut self) {
        if std::thread::panicking() {
            for s in ["replay", "learner", "actor", "actor-grpc"] {
                if let Ok(out) =
                    self.docker(&["service", "logs", "--no-trunc", "--tail", "30", &self.service(s)]).output()
                {
                    eprintln!(
                        "--- {s} ---\n{}{}",
                        String::from_utf8_lossy(&out.stdout),
                        String::from_utf8_lossy(&out.stderr)
                    );
                }
            }
            if let Ok(ps) = self.docker(&["stack", "ps", "--no-trunc", &self.name]).output() {
                eprintln!("--- tasks ---\n{}", String::from_utf8_lossy(&ps.stdout));
            }
        }
        let _ = self.docker(&["stack", "rm", &self.name]).output();
        // The stack's containers go away asynchronously; its volumes can be removed once they have.
        let label = format!("label=com.docker.stack.namespace={}", self.name);
        for _ in 0..60 {
            let left = self.docker(&["ps", "-aq", "--filter", &label]).output().map(|o| o.stdout.len()).unwrap_or(0);
            if left == 0 {
                break;
            }
            std::thread::sleep(Duration::from_secs(1));
        }
        if let Ok(out) = self.docker(&["volume", "ls", "-q", "--filter", &label]).output() {
            let volumes: Vec<String> = String::from_utf8_lossy(&out.stdout).lines().map(str::to_owned).collect();
            if !volumes.is_empty() {
                let _ = self.docker(&["volume", "rm", "-f"]).args(&volumes).output();
            }
        }
        remove_images(IMAGE_TAG);
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn swarm_stack_deploys_scales_replaces_a_killed_actor_and_keeps_what_replay_stored() {
    if std::env::var("HIPPO_SKIP_SWARM").is_ok_and(|v| v == "1") {
        eprintln!("\n{0}\n=== SKIPPED: the swarm test did not run (HIPPO_SKIP_SWARM=1) ===\n{0}\n", "=".repeat(70));
        return;
    }
    require_engine("HIPPO_SKIP_SWARM");
    let _swarm = Swarm::join();
    build_images(IMAGE_TAG);

    let dir = temp_dir("swarm");
    let env_file = dir.join("test.env");
    std::fs::write(&env_file, format!("HIPPO_TOKEN={TOKEN}\nRUST_LOG=info\n")).unwrap();
    let ports = BTreeMap::from([
        ("replay", free_port()),
        ("learner", free_port()),
        ("metrics", free_port()),
        ("replay-metrics", free_port()),
    ]);
    let env = [
        ("HIPPO_TAG", IMAGE_TAG.to_owned()),
        ("HIPPO_ENV_FILE", env_file.display().to_string()),
        ("HIPPO_REPLAY_PORT", ports["replay"].to_string()),
        ("HIPPO_LEARNER_PORT", ports["learner"].to_string()),
        ("HIPPO_METRICS_PORT", ports["metrics"].to_string()),
        ("HIPPO_REPLAY_METRICS_PORT", ports["replay-metrics"].to_string()),
        ("HIPPO_CHECKPOINT_EVERY_ENV_STEPS", "400".to_owned()),
        ("HIPPO_PUBLISH_EVERY_UPDATES", "10".to_owned()),
        ("HIPPO_ACTOR_CPUS", "0.25".to_owned()),
    ];
    let stack = Stack {
        name: format!("hippo-swarm-{}", std::process::id()),
        env: env.into_iter().map(|(k, v)| (k.to_owned(), v)).collect(),
        ports,
    };
    run(&mut stack.docker(&["stack", "deploy", "-c", "deploy/stack.yml", &stack.name]));

    // Health: replay and the learner answer through the published ports, and both transports deliver.
    let none = BTreeMap::new();
    let nobody = BTreeSet::new();
    let ipc = stack.deliver("the iceoryx2 actor stores episodes", "actor", 1, &none, &nobody).await;
    stack.deliver("the gRPC actor stores episodes", "actor-grpc", 1, &none, &nobody).await;
    stack.updates_rise("after the deploy").await;

    // Scale the iceoryx2 actors to 3, two tasks started at once: each makes its iceoryx2 node and stores.
    run(&mut stack.docker(&["service", "scale", "--detach", &format!("{}=3", stack.service("actor"))]));
    stack.deliver("the 2 new iceoryx2 actors store episodes", "actor", 2, &none, &ipc).await;
    let scaled = stack.replay_info().await.expect("replay answers");

    // Kill one actor task's container: the swarm starts a new task in its place, and inserts go on.
    let before_kill: BTreeSet<String> = stack.containers("actor").into_iter().collect();
    assert_eq!(before_kill.len(), 3, "three actor tasks run: {before_kill:?}");
    let victim = before_kill.iter().next().unwrap().clone();
    run(Command::new("docker").args(["kill", "--signal", "KILL", &victim]));
    eventually("the swarm replaces the killed actor task", Duration::from_secs(120), || async {
        let now: BTreeSet<String> = stack.containers("actor").into_iter().collect();
        (now.len() == 3 && !now.contains(&victim)).then_some(())
    })
    .await;
    eventually("replay's inserts rise after the kill", Duration::from_secs(180), || async {
        stack.replay_info().await.filter(|i| i.inserted_episodes > scaled.inserted_episodes + 2)
    })
    .await;

    // SIGKILL replay: the swarm restarts it on the same node and volume, with every episode it held.
    let before = stack.replay_info().await.expect("replay info before the kill");
    let seqs = stack.next_seqs(&before.actor_ids).await.expect("replay answers");
    let replay = stack.containers("replay");
    assert_eq!(replay.len(), 1, "one replay task runs");
    run(Command::new("docker").args(["kill", "--signal", "KILL", &replay[0]]));
    let after = eventually("replay is back in a new task", Duration::from_secs(180), || async {
        let fresh = stack.containers("replay").first().is_some_and(|c| *c != replay[0]);
        if fresh { stack.replay_info().await } else { None }
    })
    .await;
    assert!(
        after.episodes >= before.episodes,
        "replay lost episodes over a kill -9: {} before, {} after",
        before.episodes,
        after.episodes
    );
    let now = stack.next_seqs(&before.actor_ids).await.expect("replay answers");
    for (id, next) in &seqs {
        assert!(
            now[id] >= *next,
            "actor {id}: episodes up to seq {next} were stored before the kill, {} after",
            now[id]
        );
    }
    stack.updates_rise("after the replay restart").await;
    // Both transports deliver again: the iceoryx2 actors (on replay's shared memory, which outlives the
    // restart) and the gRPC actor.
    let restarted = stack.next_seqs(&after.actor_ids).await.expect("replay answers");
    stack.deliver("an iceoryx2 actor stores after the replay restart", "actor", 1, &restarted, &nobody).await;
    stack.deliver("the gRPC actor stores after the replay restart", "actor-grpc", 1, &restarted, &nobody).await;

    // Query the learner and replay from the host through the published ports.
    let out = run(Command::new(binary("cli", "hippo")).args([
        "status",
        "--json",
        "--learner",
        &stack.url("learner"),
        "--replay",
        &stack.url("replay"),
    ]));
    let status: serde_json::Value = serde_json::from_slice(&out.stdout).expect("hippo status --json prints JSON");
    assert_eq!(status["learner"]["task"], "pendulum", "{status}");
    assert!(status["learner"]["updates"].as_u64().unwrap() > 0, "{status}");
    assert!(status["replay"]["episodes"].as_u64().unwrap() >= after.episodes, "{status}");
    let metrics = tests::docker::http_get(&format!("127.0.0.1:{}", stack.ports["replay-metrics"]), "/metrics");
    assert!(metrics.contains("hippo_replay_inserted_episodes_total"), "replay's metrics: {metrics}");
    println!(
        "swarm: {} actor ids, {} episodes stored ({} before the replay kill), learner at update {}",
        status["replay"]["actor_ids"].as_array().map_or(0, Vec::len),
        status["replay"]["episodes"],
        before.episodes,
        status["learner"]["updates"]
    );
    drop(stack);
    std::fs::remove_dir_all(&dir).ok();
}
