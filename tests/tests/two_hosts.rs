//! Two hosts, simulated with real network namespaces: replay and the learner in one ("host A"), two actors
//! in the other ("host B"), joined by a veth pair that the test makes and removes, and nothing else shared
//! between them but the file system the binaries come from. The actors reach replay and the learner over
//! gRPC with TLS (a certificate for host A's address, checked against it as the CA) and the write token.
//!
//! Once both actors' episodes are stored and the learner trains on them, the link is cut (`ip link set
//! down`) for longer than the HTTP/2 keepalive (10 s pings, 20 s timeout), then brought back. Checked: the
//! learner goes on training while the link is down; the actors' memory stays bounded while their
//! episodes cannot leave; after the link is back both actors' episodes flow again, from a newer policy
//! than before the cut; and in replay's log, every episode of each actor is stored exactly once and the
//! stored sequence numbers have no gap (what an actor had sent but not seen acknowledged was resent and,
//! where replay already held it, deduplicated).
//!
//! Making namespaces and links needs root (CAP_NET_ADMIN and CAP_SYS_ADMIN); where `ip netns add` fails,
//! the test says so and passes.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use proto::v1::learner_client::LearnerClient;
use proto::v1::replay_client::ReplayClient;
use proto::v1::{InfoRequest, LearnerStatus, SampleRequest, StatusRequest};
use tests::{Proc, binary, eventually, temp_dir};

const TOKEN: &str = "two-hosts-token";
const SUBNET: &str = "10.213.77";
const ACTORS: [u64; 2] = [31, 32];

fn ip(args: &[&str]) -> Result<(), String> {
    let out = Command::new("ip").args(args).output().map_err(|e| format!("ip: {e}"))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!("ip {}: {}", args.join(" "), String::from_utf8_lossy(&out.stderr).trim()))
    }
}

/// Two namespaces joined by a veth pair, each end with its address; removed when dropped (deleting a
/// namespace removes its end of the pair, and with it the other).
struct Hosts {
    a: String,
    b: String,
    /// Host A's end of the link.
    link_a: String,
}

impl Hosts {
    fn make() -> Result<Hosts, String> {
        let id = std::process::id() % 100_000;
        let hosts = Hosts { a: format!("hippo-a-{id}"), b: format!("hippo-b-{id}"), link_a: format!("hva{id}") };
        let link_b = format!("hvb{id}");
        ip(&["netns", "add", &hosts.a])?;
        ip(&["netns", "add", &hosts.b])?;
        ip(&["link", "add", &hosts.link_a, "type", "veth", "peer", "name", &link_b])?;
        ip(&["link", "set", &hosts.link_a, "netns", &hosts.a])?;
        ip(&["link", "set", &link_b, "netns", &hosts.b])?;
        for (ns, link, host) in [(&hosts.a, &hosts.link_a, 1), (&hosts.b, &link_b, 2)] {
            ip(&["-n", ns, "addr", "add", &format!("{SUBNET}.{host}/24"), "dev", link])?;
            ip(&["-n", ns, "link", "set", "lo", "up"])?;
            ip(&["-n", ns, "link", "set", link, "up"])?;
        }
        Ok(hosts)
    }

    fn set_link(&self, up: bool) {
        ip(&["-n", &self.a, "link", "set", &self.link_a, if up { "up" } else { "down" }]).unwrap();
    }

    /// Starts `bin` with `args` inside namespace `ns`, waiting for its `listening on` line when `server`.
    fn start(ns: &str, bin: &Path, args: &[&str], lines: usize, server: bool) -> Proc {
        let mut all = vec!["netns", "exec", ns, bin.to_str().unwrap()];
        all.extend_from_slice(args);
        let env = [("HIPPO_TOKEN", TOKEN), ("RUST_LOG", "warn")];
        let ip = PathBuf::from("ip");
        if server { Proc::start_reading(&ip, &all, &env, lines) } else { Proc::spawn(&ip, &all, &env) }
    }
}

impl Drop for Hosts {
    fn drop(&mut self) {
        let _ = ip(&["netns", "del", &self.a]);
        let _ = ip(&["netns", "del", &self.b]);
    }
}

/// Moves the calling thread into network namespace `ns`: its sockets are then host A's.
fn enter(ns: &str) {
    let f = std::fs::File::open(format!("/var/run/netns/{ns}")).expect("the namespace's file");
    // SAFETY: setns with a valid namespace fd only changes the calling thread's network namespace.
    let rc = unsafe { libc::setns(std::os::fd::AsRawFd::as_raw_fd(&f), libc::CLONE_NEWNET) };
    assert_eq!(rc, 0, "setns into {ns}: {}", std::io::Error::last_os_error());
}

/// Resident memory of process `pid`, bytes.
fn rss(pid: u32) -> u64 {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap_or_default();
    let kb = status.lines().find_map(|l| l.strip_prefix("VmRSS:")).and_then(|v| v.split_whitespace().next());
    kb.and_then(|k| k.parse::<u64>().ok()).unwrap_or(0) * 1024
}

/// How many times each `(actor_id, seq)` was written to replay's episode log in `dir`, read as
/// `hippo-replay audit` reads it (`replay::log::read_contents`): every byte a whole record, none damaged.
fn logged(dir: &Path) -> BTreeMap<(u64, u64), usize> {
    let contents = replay::log::read_contents(dir).expect("replay's log reads");
    assert_eq!(contents.unread_bytes, 0, "the log ends at a record's end");
    assert!(contents.damage.is_empty(), "damage in the log: {:?}", contents.damage);
    let mut counts = BTreeMap::new();
    for key in contents.episodes {
        *counts.entry(key).or_insert(0) += 1;
    }
    counts
}

#[test]
fn actors_on_another_host_resend_across_a_cut_link_and_replay_stores_each_episode_once() {
    let hosts = match Hosts::make() {
        Ok(h) => h,
        Err(e) => {
            eprintln!("skipped: network namespaces cannot be made here ({e})");
            return;
        }
    };
    // The test's own thread joins host A, to ask replay and the learner what they hold.
    let a = hosts.a.clone();
    let body = std::thread::spawn(move || {
        enter(&a);
        tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap().block_on(run(&hosts))
    });
    if let Err(panic) = body.join() {
        std::panic::resume_unwind(panic);
    }
}

async fn run(hosts: &Hosts) {
    let dir = temp_dir("two-hosts");
    let (cert, key) = tests::self_signed_certificate(&dir, &format!("IP:{SUBNET}.1"));
    let (cert_s, key_s) = (cert.to_str().unwrap(), key.to_str().unwrap());
    let data = dir.join("replay");
    let replay_url = format!("https://{SUBNET}.1:50051");
    let learner_url = format!("https://{SUBNET}.1:50052");
    let replay_listen = format!("{SUBNET}.1:50051");
    let learner_listen = format!("{SUBNET}.1:50052");
    let mut replay = Hosts::start(
        &hosts.a,
        &binary("replay", "hippo-replay"),
        &[
            "--listen",
            &replay_listen,
            "--data-dir",
            data.to_str().unwrap(),
            "--min-episodes",
            "2",
            // Far above what two actors send in the test, so nothing is evicted and the log is never
            // compacted: every acknowledged episode must then be in it.
            "--capacity-steps",
            "1000000000",
            "--tls-cert",
            cert_s,
            "--tls-key",
            key_s,
            "--no-ipc",
        ],
        1,
        true,
    );
    let cfg = dir.join("learner.toml");
    let run = "[run]\nbatch_episodes = 4\npublish_every_updates = 5\ntorch_threads = 1\n";
    std::fs::write(&cfg, format!("{}{run}", tests::TINY_PENDULUM_AGENT)).unwrap();
    let run_dir = dir.join("run");
    let mut learner = Hosts::start(
        &hosts.a,
        &binary("learner", "hippo-learner"),
        &[
            "--config",
            cfg.to_str().unwrap(),
            "--run-dir",
            run_dir.to_str().unwrap(),
            "--replay",
            &replay_url,
            "--tls-ca",
            cert_s,
            "--listen",
            &learner_listen,
            "--tls-cert",
            cert_s,
            "--tls-key",
            key_s,
            "--metrics-listen",
            "127.0.0.1:0",
            "--device",
            "cpu",
        ],
        2,
        true,
    );
    let actor_bin = binary("actor", "hippo-actor");
    let mut actors: Vec<Proc> = ACTORS
        .iter()
        .map(|id| {
            let id = id.to_string();
            let args = [
                "run",
                "--task",
                "pendulum",
                "--actor-id",
                &id,
                "--transport",
                "grpc",
                "--replay",
                &replay_url,
                "--learner",
                &learner_url,
                "--tls-ca",
                cert_s,
                "--warmup-episodes",
                "1",
            ];
            Hosts::start(&hosts.b, &actor_bin, &args, 0, false)
        })
        .collect();

    let channel = net::endpoint(&replay_url, Some(&cert)).unwrap().connect().await.expect("TLS to replay");
    let rc = ReplayClient::new(channel).max_decoding_message_size(64 << 20);
    let next_seq = |actor_id: u64| {
        let mut rc = rc.clone();
        async move { rc.info(InfoRequest { actor_id: Some(actor_id) }).await.ok().map(|r| r.into_inner().next_seq) }
    };
    let status = || async {
        let channel = net::endpoint(&learner_url, Some(&cert)).ok()?.connect().await.ok()?;
        Some(LearnerClient::new(channel).status(StatusRequest {}).await.ok()?.into_inner())
    };
    let both_sending = |at_least: [u64; 2]| async move {
        let mut now = [0; 2];
        for (i, id) in ACTORS.iter().enumerate() {
            now[i] = next_seq(*id).await?;
        }
        (now[0] >= at_least[0] && now[1] >= at_least[1]).then_some(now)
    };
    eventually("both actors' episodes in replay, over TLS across the link", Duration::from_secs(180), || {
        both_sending([3, 3])
    })
    .await;
    let before: LearnerStatus = eventually("the learner training on them", Duration::from_secs(180), || async {
        status().await.filter(|s| s.updates >= 10 && s.snapshot_version >= 2)
    })
    .await;
    let rss_before: Vec<u64> = actors.iter().map(|p| rss(p.child.id())).collect();

    // Cut the link for longer than the keepalive gives a silent peer.
    hosts.set_link(false);
    let cut = Instant::now();
    let at_cut = both_sending([0, 0]).await.unwrap();
    let mut rss_max = rss_before.clone();
    while cut.elapsed() < Duration::from_secs(45) {
        for (i, p) in actors.iter_mut().enumerate() {
            assert!(p.child.try_wait().unwrap().is_none(), "actor {} exited while the link was down", ACTORS[i]);
            rss_max[i] = rss_max[i].max(rss(p.child.id()));
        }
        tokio::time::sleep(Duration::from_millis(500)).await;
    }
    let during = both_sending([0, 0]).await.unwrap();
    let trained = status().await.expect("the learner answers on its own host");
    assert!(trained.updates > before.updates, "the learner trains on while the actors are cut off");
    for i in 0..2 {
        // In flight when the link went down, at most: what the stream had sent and replay had stored.
        assert!(during[i] <= at_cut[i] + 64, "actor {}: {} -> {} with the link down", ACTORS[i], at_cut[i], during[i]);
        let grown = rss_max[i].saturating_sub(rss_before[i]);
        assert!(
            grown < 96 << 20,
            "actor {}'s memory grew by {} MiB while its episodes could not leave",
            ACTORS[i],
            grown >> 20
        );
    }

    // The link is back: the actors reconnect, resend what was not acknowledged, and act on newer policies.
    hosts.set_link(true);
    let newer = trained.snapshot_version;
    eventually("both actors' episodes flowing again", Duration::from_secs(120), || {
        both_sending([during[0] + 5, during[1] + 5])
    })
    .await;
    eventually("episodes from a policy newer than the one before the cut", Duration::from_secs(120), || {
        let mut rc = rc.clone();
        async move {
            let batch = rc.sample(SampleRequest { batch: 64, timeout_ms: 1000 }).await.ok()?.into_inner();
            batch.episodes.iter().any(|e| ACTORS.contains(&e.actor_id) && e.policy_version > newer).then_some(())
        }
    })
    .await;
    let last = both_sending([0, 0]).await.unwrap();

    for p in &mut actors {
        p.terminate(Duration::from_secs(10));
    }
    learner.terminate(Duration::from_secs(10));
    replay.terminate(Duration::from_secs(10));
    let counts = logged(&data);
    let twice: Vec<_> = counts.iter().filter(|(_, n)| **n > 1).collect();
    assert!(twice.is_empty(), "episodes written to the log more than once: {twice:?}");
    for (i, id) in ACTORS.iter().enumerate() {
        let seqs: Vec<u64> = counts.keys().filter(|(a, _)| a == id).map(|(_, s)| *s).collect();
        assert!(seqs.len() as u64 >= last[i], "actor {id}: {} stored, next_seq was {}", seqs.len(), last[i]);
        let expected: Vec<u64> = (0..seqs.len() as u64).collect();
        assert_eq!(seqs, expected, "actor {id}'s stored episodes are 0..n with no gap");
    }
    println!(
        "two hosts: actors {ACTORS:?} stored {:?} episodes ({} at the cut, {} after 45 s down); actor RSS before \
         {:?} MiB, highest while cut off {:?} MiB",
        last,
        at_cut.iter().sum::<u64>(),
        during.iter().sum::<u64>(),
        rss_before.iter().map(|r| r >> 20).collect::<Vec<_>>(),
        rss_max.iter().map(|r| r >> 20).collect::<Vec<_>>()
    );
    std::fs::remove_dir_all(&dir).ok();
}
