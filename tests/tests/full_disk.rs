//! Replay on a full disk, with real processes: its data folder sits on a 16 MiB tmpfs the test mounts,
//! and two actors (one over gRPC, one over iceoryx2) send to it. Once both are storing, a ballast file
//! takes all but half a MiB of the free space, and the actors fill the rest. Then inserts are refused
//! with RESOURCE_EXHAUSTED and a message that says the disk is full (a refused insert is never
//! acknowledged), sampling goes on, and the actors keep running. Once the ballast is deleted, both
//! actors' episodes flow again without a restart of anything; after `kill -9` and a restart replay holds
//! every episode it stored.
//!
//! Replay's capacity is set so that its live episodes take more than a third of the disk: a log that
//! grew until its evicted episodes outweighed the live ones would leave no room for the copy that
//! compacts it, and a failed copy left behind would hold the space that appends need. After the ballast
//! is deleted, the actors go on until they have stored more than 1.5 times the disk's size, which only a
//! log compacted while its copy still fits can take; no compaction's copy is ever left on the disk.
//!
//! Mounting needs root or CAP_SYS_ADMIN; where the mount fails, the test says so and passes.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use proto::v1::replay_client::ReplayClient;
use proto::v1::{Episode, SampleRequest};
use tests::replay::{self, client, next_seq, stored};
use tests::{Proc, binary, temp_dir};
use tonic::Code;
use tonic::transport::Channel;

const TOKEN: &str = "full-disk-token";

/// A tmpfs mounted on a folder, unmounted when dropped.
struct Tmpfs(PathBuf);

impl Tmpfs {
    fn mount(dir: &Path, size: &str) -> Result<Tmpfs, String> {
        std::fs::create_dir_all(dir).map_err(|e| e.to_string())?;
        let out = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(dir)
            .output()
            .map_err(|e| format!("mount: {e}"))?;
        if !out.status.success() {
            return Err(String::from_utf8_lossy(&out.stderr).trim().to_owned());
        }
        Ok(Tmpfs(dir.to_owned()))
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg("-l").arg(&self.0).status();
    }
}

/// The disk's size, and replay's capacity in steps: 1 875 pendulum episodes, about 6.1 MB of the disk's
/// 16.8 MB, so that a log compacted only once its evicted episodes outweigh the live ones (at 13.3 MB)
/// has no room left for the copy.
const DISK: &str = "16m";
const DISK_BYTES: u64 = 16 << 20;
const CAPACITY_STEPS: &str = "375000";

fn replay(data: &Path, ipc: &str) -> Proc {
    let data = data.to_str().unwrap();
    let args =
        ["--listen", "127.0.0.1:0", "--data-dir", data, "--min-episodes", "1", "--capacity-steps", CAPACITY_STEPS];
    Proc::start(
        &binary("replay", "hippo-replay"),
        &args,
        &[("HIPPO_TOKEN", TOKEN), ("HIPPO_IPC_SERVICE", ipc), ("RUST_LOG", "warn")],
    )
}

fn actor(id: &str, transport: &str, replay: &str, ipc: &str) -> Proc {
    // Nothing listens on port 9: without a learner, the actor acts at random (its warm-up) for ever.
    let args = ["run", "--task", "pendulum", "--actor-id", id, "--transport", transport, "--replay", replay];
    let args = [&args[..], &["--learner", "http://127.0.0.1:9", "--warmup-episodes", "1000000"]].concat();
    Proc::spawn(
        &binary("actor", "hippo-actor"),
        &args,
        &[("HIPPO_TOKEN", TOKEN), ("HIPPO_IPC_SERVICE", ipc), ("RUST_LOG", "warn")],
    )
}

/// A pendulum episode's shape and length (what the actors send, so replay takes it beside theirs).
fn episode(actor_id: u64, seq: u64) -> Episode {
    replay::episode(actor_id, seq, tasks::pendulum::HORIZON)
}

/// Free bytes on the filesystem that holds `dir`.
fn available_bytes(dir: &Path) -> usize {
    let out = Command::new("df").args(["-B1", "--output=avail"]).arg(dir).output().expect("df runs");
    let text = String::from_utf8_lossy(&out.stdout);
    text.lines().nth(1).and_then(|l| l.trim().parse().ok()).unwrap_or_else(|| panic!("df said {text:?}"))
}

/// Writes up to `bytes` into `path`, stopping early where the disk fills (the actors write meanwhile).
fn fill(path: &Path, bytes: usize) {
    use std::io::Write;
    let mut f = std::fs::File::create(path).expect("creating the ballast");
    let chunk = vec![1u8; 64 << 10];
    let mut left = bytes;
    while left > 0 {
        match f.write_all(&chunk[..left.min(chunk.len())]) {
            Ok(()) => left = left.saturating_sub(chunk.len()),
            Err(e) if e.kind() == std::io::ErrorKind::StorageFull => return,
            Err(e) => panic!("writing the ballast: {e}"),
        }
    }
}

/// Episodes inserted into replay so far (evicted ones included).
async fn inserted(c: &mut ReplayClient<Channel>) -> u64 {
    c.info(proto::v1::InfoRequest::default()).await.expect("info").into_inner().inserted_episodes
}

/// A compaction's copy on the disk (there is one only while a compaction writes it).
fn leftover_copy(data: &Path) -> bool {
    data.join("episodes.log.compact").exists()
}

/// Inserts one episode; whether replay already had it, or the refusal.
async fn insert(c: &mut ReplayClient<Channel>, e: Episode) -> Result<bool, tonic::Status> {
    let acks = replay::insert(c, vec![e], Some(TOKEN)).await?;
    acks.first().copied().ok_or_else(|| tonic::Status::unknown("no ack"))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_full_disk_refuses_inserts_clearly_loses_nothing_and_ingest_resumes_when_space_is_freed() {
    let dir = temp_dir("full-disk");
    let disk = match Tmpfs::mount(&dir.join("disk"), DISK) {
        Ok(m) => m,
        Err(e) => {
            eprintln!("SKIPPED: cannot mount a tmpfs here (needs root or CAP_SYS_ADMIN): {e}");
            return;
        }
    };
    let data = disk.0.join("replay");
    let ipc = format!("hippo/test/full-disk-{}", std::process::id());
    let mut server = replay(&data, &ipc);
    let mut c = client(&server).await;
    let mut actors = [actor("101", "grpc", &server.url(), &ipc), actor("102", "ipc", &server.url(), &ipc)];
    // Once both actors are storing, a ballast takes all but half a MiB of what is left.
    let start = Instant::now();
    while next_seq(&mut c, 101).await < 3 || next_seq(&mut c, 102).await < 3 {
        assert!(start.elapsed() < Duration::from_secs(120), "the actors did not start storing");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let ballast = disk.0.join("ballast");
    fill(&ballast, available_bytes(&disk.0).saturating_sub(1 << 19));

    // Fill the disk: until one of the test's own inserts is refused (those before it are stored).
    let start = Instant::now();
    let mut probe = 0;
    let refusal = loop {
        assert!(start.elapsed() < Duration::from_secs(180), "the disk never filled: {} stored", stored(&mut c).await);
        match insert(&mut c, episode(77, probe)).await {
            Ok(duplicate) => {
                assert!(!duplicate);
                probe += 1;
            }
            Err(s) if s.code() == Code::ResourceExhausted => break s,
            Err(s) => panic!("expected RESOURCE_EXHAUSTED on a full disk, got {s:?}"),
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    };
    assert!(refusal.message().contains("disk is full") && refusal.message().contains("send it again"), "{refusal:?}");
    let full = stored(&mut c).await;
    let (grpc_seq, ipc_seq) = (next_seq(&mut c, 101).await, next_seq(&mut c, 102).await);
    assert!(full >= 40 && grpc_seq > 0 && ipc_seq > 0, "{full} stored, actors at {grpc_seq} and {ipc_seq}");

    // Full: the same insert is refused again (a smaller group may still fit in what a refused larger
    // one left free), sampling goes on, and the actors keep running, and retrying.
    tokio::time::sleep(Duration::from_secs(3)).await;
    let again = insert(&mut c, episode(77, probe)).await.expect_err("the probe was stored on a full disk");
    assert_eq!(again.code(), Code::ResourceExhausted, "{again:?}");
    let batch = c.sample(SampleRequest { batch: 8, timeout_ms: 2000 }).await.expect("sampling on a full disk");
    assert_eq!(batch.into_inner().episodes.len(), 8);
    for a in &mut actors {
        assert!(a.child.try_wait().unwrap().is_none(), "an actor exited on a full disk");
    }
    assert!(!leftover_copy(&data), "a compaction's copy holds space on the full disk");

    // Space freed: both actors' episodes are stored again, with no restart.
    std::fs::remove_file(&ballast).unwrap();
    let start = Instant::now();
    while next_seq(&mut c, 101).await <= grpc_seq + 5 || next_seq(&mut c, 102).await <= ipc_seq + 5 {
        assert!(start.elapsed() < Duration::from_secs(60), "ingest did not resume within 60 s of freeing space");
        tokio::time::sleep(Duration::from_millis(250)).await;
    }
    assert!(!insert(&mut c, episode(77, probe)).await.expect("the refused probe is stored once space is free"));
    assert_eq!(next_seq(&mut c, 77).await, probe + 1);

    // And ingest goes on past 1.5 times the disk's size: the log is compacted while its copy fits.
    let episode_bytes = ::replay::log::record_len(&contract::Episode::from(episode(0, 0)));
    let (freed_at, goal) = (inserted(&mut c).await, 3 * DISK_BYTES / 2 / episode_bytes);
    let start = Instant::now();
    let mut last = (freed_at, Instant::now());
    while inserted(&mut c).await < freed_at + goal {
        let now = inserted(&mut c).await;
        if now > last.0 {
            last = (now, Instant::now());
        }
        assert!(
            last.1.elapsed() < Duration::from_secs(30),
            "ingest stopped for 30 s at {} of {goal} episodes past the freed disk ({} MiB of log, copy left: {})",
            now - freed_at,
            std::fs::metadata(data.join("episodes.log")).map_or(0, |m| m.len() >> 20),
            leftover_copy(&data)
        );
        assert!(start.elapsed() < Duration::from_secs(300), "{} of {goal} episodes in 300 s", now - freed_at);
        tokio::time::sleep(Duration::from_millis(250)).await;
    }
    assert!(!insert(&mut c, episode(77, probe + 1)).await.expect("an insert after the disk's size was written"));

    // Nothing stored is lost: stop the actors, kill -9 replay, restart it on the same folder.
    for a in &mut actors {
        a.kill9();
    }
    let before = stored(&mut c).await;
    server.kill9();
    let server = replay(&data, &ipc);
    let mut c = client(&server).await;
    assert_eq!(stored(&mut c).await, before, "episodes lost over kill -9 after the disk was full");
    assert_eq!(next_seq(&mut c, 77).await, probe + 2);
    let last = insert(&mut c, episode(77, probe + 1)).await.unwrap();
    assert!(last, "the last probe is still there: its resend is a duplicate");
    drop(server);
    drop(disk);
    std::fs::remove_dir_all(&dir).ok();
}
