//! Shared helpers for the integration tests: building and starting the project's own binaries as real
//! processes, and reading the address they bound; a gRPC client of the replay server ([`replay`]).

use std::collections::VecDeque;
use std::io::{BufRead, BufReader, Write};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};

/// The replay server's side of a test: a client, episodes of the pendulum's shape, inserts and counts.
pub mod replay {
    use proto::v1::replay_client::ReplayClient;
    use proto::v1::{Episode, InfoRequest};
    use tonic::Request;
    use tonic::transport::Channel;

    /// An episode of `steps` steps with two observations and one action per step (the angle-only
    /// pendulum's shape, so replay takes it beside real actors' episodes).
    pub fn episode(actor_id: u64, seq: u64, steps: usize) -> Episode {
        Episode {
            actor_id,
            seq,
            policy_version: 1,
            obs_dim: 2,
            act_dim: 1,
            observations: (0..(steps + 1) * 2).map(|i| (i as f32 * 0.01).sin()).collect(),
            actions: vec![0.25; steps],
            rewards: vec![-1.0; steps],
            terminated: false,
            truncated: true,
        }
    }

    pub async fn client(p: &super::Proc) -> ReplayClient<Channel> {
        ReplayClient::connect(p.url())
            .await
            .expect("connect")
            .max_decoding_message_size(64 << 20)
            .max_encoding_message_size(64 << 20)
    }

    /// Streams `episodes` with `token`; returns the acks' duplicate flags, or the first error status.
    pub async fn insert(
        c: &mut ReplayClient<Channel>,
        episodes: Vec<Episode>,
        token: Option<&str>,
    ) -> Result<Vec<bool>, tonic::Status> {
        let mut req = Request::new(tokio_stream::iter(episodes));
        if let Some(t) = token {
            req.metadata_mut().insert("authorization", format!("Bearer {t}").parse().expect("a header-safe token"));
        }
        let mut acks = c.insert(req).await?.into_inner();
        let mut out = Vec::new();
        while let Some(ack) = acks.message().await? {
            out.push(ack.duplicate);
        }
        Ok(out)
    }

    /// Episodes replay holds.
    pub async fn stored(c: &mut ReplayClient<Channel>) -> u64 {
        c.info(InfoRequest::default()).await.expect("info").into_inner().episodes
    }

    /// One past the highest sequence number `actor_id` ever stored.
    pub async fn next_seq(c: &mut ReplayClient<Channel>, actor_id: u64) -> u64 {
        c.info(InfoRequest { actor_id: Some(actor_id) }).await.expect("info").into_inner().next_seq
    }
}

/// Returns the path of `bin` (of `package`) in the debug profile, building the workspace's binaries
/// once per test process if needed. `./hippo test` builds them before the tests run; building the whole
/// workspace (not just `package`) keeps cargo's feature resolution identical to `cargo test --workspace`,
/// so nothing is compiled twice.
pub fn binary(package: &str, bin: &str) -> PathBuf {
    static BUILT: Mutex<Vec<String>> = Mutex::new(Vec::new());
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let target = std::env::var_os("CARGO_TARGET_DIR").map(PathBuf::from).unwrap_or_else(|| root.join("target"));
    let mut built = BUILT.lock().unwrap_or_else(|e| e.into_inner());
    if !built.iter().any(|b| b == bin) {
        let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
        let status = Command::new(cargo)
            .args(["build", "--quiet", "--workspace", "--bins"])
            .current_dir(&root)
            .status()
            .expect("cargo runs");
        assert!(status.success(), "building the binaries failed (wanted {bin} of {package})");
        built.push(bin.to_owned());
    }
    target.join("debug").join(bin)
}

/// A Python path holding `requirement` (a pip requirement, e.g. `tensorboard==2.20.0`) and what it
/// depends on, installed from PyPI once into `target/test-python/` and reused by later runs; for tests
/// that check the project's files with the reader their users read them with.
pub fn python_package(requirement: &str) -> PathBuf {
    static LOCK: Mutex<()> = Mutex::new(());
    let _held = LOCK.lock().unwrap_or_else(|e| e.into_inner());
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let target = std::env::var_os("CARGO_TARGET_DIR").map(PathBuf::from).unwrap_or_else(|| root.join("target"));
    let dir = target.join("test-python").join(requirement.replace(['=', '<', '>', ' '], "_"));
    let stamp = dir.join(".installed");
    if !stamp.exists() {
        let python = std::env::var("PYTHON").unwrap_or_else(|_| "python3".into());
        let status = Command::new(&python)
            .args([
                "-m",
                "pip",
                "install",
                "--quiet",
                "--disable-pip-version-check",
                "--root-user-action=ignore",
                "--target",
            ])
            .arg(&dir)
            .arg(requirement)
            .status()
            .unwrap_or_else(|e| panic!("{python} -m pip: {e}"));
        assert!(status.success(), "pip could not install {requirement} into {}", dir.display());
        std::fs::write(&stamp, requirement).expect("writing the install stamp");
    }
    dir
}

/// A child process that is killed (SIGKILL) when dropped, so a failing test leaves nothing behind. Its
/// stderr passes through to the test's own; when a test fails, each of its processes says whether it was
/// still running and repeats its last stderr lines in the test's captured output, beside the failure.
#[derive(Debug)]
pub struct Proc {
    pub child: Child,
    /// The address from the `listening on ADDR` line (empty for clients).
    pub addr: String,
    /// The further `<what> on ADDR` lines that were asked for.
    pub lines: Vec<String>,
    name: String,
    stderr_tail: StderrTail,
    /// The thread that copies stderr; it ends when the child's stderr closes.
    stderr_copier: Option<std::thread::JoinHandle<()>>,
}

/// Stderr lines a [`Proc`] keeps for a failing test's report.
const STDERR_TAIL: usize = 12;

/// The last [`STDERR_TAIL`] stderr lines of a child, kept by the thread that copies them.
type StderrTail = Arc<Mutex<VecDeque<String>>>;

impl Proc {
    /// Starts `bin` with `args` and waits for its first stdout line `listening on ADDR`.
    pub fn start(bin: &PathBuf, args: &[&str], envs: &[(&str, &str)]) -> Proc {
        Self::start_reading(bin, args, envs, 1)
    }

    /// Like [`Proc::start`], keeping the first `lines` stdout lines.
    pub fn start_reading(bin: &PathBuf, args: &[&str], envs: &[(&str, &str)], lines: usize) -> Proc {
        let mut child = command(bin, args, envs)
            .stdout(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("starting {}: {e}", bin.display()));
        let (stderr_tail, stderr_copier) = pass_stderr_through(&mut child);
        let stdout = child.stdout.take().expect("piped stdout");
        let mut reader = BufReader::new(stdout);
        let mut got = Vec::new();
        for _ in 0..lines {
            let mut line = String::new();
            reader.read_line(&mut line).expect("reading a stdout line");
            got.push(line.trim().to_owned());
        }
        let Some(addr) = got[0].strip_prefix("listening on ").map(str::to_owned) else {
            // Most often the child exited (an empty line is end of file): say how, and what it last said.
            let first = got[0].clone();
            let mut early =
                Proc { child, addr: String::new(), lines: got, name: describe(bin, args), stderr_tail, stderr_copier };
            let report = early.report();
            let message = format!("{}: expected `listening on ADDR` first, got {first:?}; it {report}", early.name);
            drop(early);
            panic!("{message}");
        };
        // Keep draining stdout so the child never blocks on a full pipe.
        std::thread::spawn(move || {
            let mut sink = String::new();
            while reader.read_line(&mut sink).map(|n| n > 0).unwrap_or(false) {
                sink.clear();
            }
        });
        Proc { child, addr, lines: got, name: describe(bin, args), stderr_tail, stderr_copier }
    }

    /// Starts a client process (no address to read).
    pub fn spawn(bin: &PathBuf, args: &[&str], envs: &[(&str, &str)]) -> Proc {
        let mut child = command(bin, args, envs)
            .stdout(Stdio::null())
            .spawn()
            .unwrap_or_else(|e| panic!("starting {}: {e}", bin.display()));
        let (stderr_tail, stderr_copier) = pass_stderr_through(&mut child);
        Proc { child, addr: String::new(), lines: Vec::new(), name: describe(bin, args), stderr_tail, stderr_copier }
    }

    pub fn url(&self) -> String {
        format!("http://{}", self.addr)
    }

    /// SIGTERM, then waits up to `timeout` for the process to exit; its status, or `None` if it is still
    /// running (then it is killed when dropped).
    pub fn terminate(&mut self, timeout: std::time::Duration) -> Option<std::process::ExitStatus> {
        let _ = Command::new("kill").args(["-TERM", &self.child.id().to_string()]).status();
        let start = std::time::Instant::now();
        while start.elapsed() < timeout {
            if let Ok(Some(status)) = self.child.try_wait() {
                return Some(status);
            }
            std::thread::sleep(std::time::Duration::from_millis(50));
        }
        None
    }

    /// `kill -9`.
    pub fn kill9(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    /// Whether the process is still running (or how it ended), and its last stderr lines. A process that
    /// just exited may still be flushing: it is given up to a second to be seen as exited.
    fn report(&mut self) -> String {
        let mut state = Ok(None);
        for _ in 0..20 {
            state = self.child.try_wait();
            if !matches!(state, Ok(None)) {
                break;
            }
            std::thread::sleep(std::time::Duration::from_millis(50));
        }
        if matches!(state, Ok(Some(_))) {
            // Let the copier read what the child wrote last.
            for _ in 0..20 {
                if self.stderr_copier.as_ref().is_none_or(|c| c.is_finished()) {
                    break;
                }
                std::thread::sleep(std::time::Duration::from_millis(50));
            }
        }
        let state = match state {
            Ok(Some(status)) => format!("had exited ({status})"),
            Ok(None) => "was still running".to_owned(),
            Err(e) => format!("could not be asked ({e})"),
        };
        let tail = self.stderr_tail.lock().map(|t| t.iter().cloned().collect::<Vec<_>>()).unwrap_or_default();
        let mut out = format!("{state}; its last stderr lines:");
        for line in tail {
            out.push_str("\n   ");
            out.push_str(&line);
        }
        out
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if std::thread::panicking() {
            // Captured by the test harness and printed with the failure.
            let report = self.report();
            eprintln!("-- {} (pid {}) {report}", self.name, self.child.id());
        }
        self.kill9();
    }
}

/// `bin` and its first arguments, to name a process in a failing test's report.
fn describe(bin: &std::path::Path, args: &[&str]) -> String {
    let name = bin.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let mut words = vec![name];
    words.extend(args.iter().take(6).map(|a| a.to_string()));
    words.join(" ")
}

/// Copies the child's stderr to this process's stderr (past the test harness's capture, as an inherited
/// stderr would be) and keeps its last [`STDERR_TAIL`] lines.
fn pass_stderr_through(child: &mut Child) -> (StderrTail, Option<std::thread::JoinHandle<()>>) {
    let tail = Arc::new(Mutex::new(VecDeque::with_capacity(STDERR_TAIL)));
    let Some(stderr) = child.stderr.take() else { return (tail, None) };
    let keep = Arc::clone(&tail);
    let copier = std::thread::spawn(move || {
        let mut reader = BufReader::new(stderr);
        let mut line = Vec::new();
        // Bytes, not `read_line`: a line that is not UTF-8 must not stop the draining.
        while reader.read_until(b'\n', &mut line).map(|n| n > 0).unwrap_or(false) {
            let _ = std::io::stderr().write_all(&line);
            if let Ok(mut t) = keep.lock() {
                if t.len() == STDERR_TAIL {
                    t.pop_front();
                }
                t.push_back(String::from_utf8_lossy(&line).trim_end().to_owned());
            }
            line.clear();
        }
    });
    (tail, Some(copier))
}

fn command(bin: &PathBuf, args: &[&str], envs: &[(&str, &str)]) -> Command {
    let mut cmd = Command::new(bin);
    cmd.args(args).stderr(Stdio::piped()).current_dir(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(".."));
    for (k, v) in envs {
        cmd.env(k, v);
    }
    cmd
}

/// Polls `check` every 50 ms until it returns `Some` or `timeout` passes.
pub async fn eventually<T, F, Fut>(what: &str, timeout: std::time::Duration, mut check: F) -> T
where
    F: FnMut() -> Fut,
    Fut: std::future::Future<Output = Option<T>>,
{
    let deadline = std::time::Instant::now() + timeout;
    loop {
        if let Some(v) = check().await {
            return v;
        }
        assert!(std::time::Instant::now() < deadline, "timed out waiting for {what}");
        tokio::time::sleep(std::time::Duration::from_millis(50)).await;
    }
}

/// The `[task]` and `[agent]` tables of a tiny RDPG agent on `pendulum` (8-unit LSTMs, 16-unit heads) for
/// runs that must finish in seconds; tests append their own `[run]` table.
pub const TINY_PENDULUM_AGENT: &str = r#"
[task]
name = "pendulum"
[agent]
algorithm = "rdpg"
gamma = 0.9
[agent.actor]
hidden = 8
obs_embed = 8
act_embed = 4
head = [16]
[agent.critic]
hidden = 8
obs_embed = 8
act_embed = 4
head = [16]
"#;

/// A self-signed server certificate and its key (`cert.pem`, `key.pem` in `dir`) for the subject
/// alternative names `san` (e.g. `DNS:localhost,IP:127.0.0.1`), made with the openssl command; the
/// certificate is its own CA for the clients.
pub fn self_signed_certificate(dir: &std::path::Path, san: &str) -> (PathBuf, PathBuf) {
    let (cert, key) = (dir.join("cert.pem"), dir.join("key.pem"));
    let made = Command::new("openssl")
        .args(["req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "2", "-subj", "/CN=hippo-test"])
        .args(["-addext", &format!("subjectAltName={san}")])
        .args(["-addext", "basicConstraints=critical,CA:FALSE", "-keyout"])
        .arg(&key)
        .arg("-out")
        .arg(&cert)
        .output()
        .expect("the TLS tests make their certificate with the openssl command");
    assert!(made.status.success(), "openssl: {}", String::from_utf8_lossy(&made.stderr));
    (cert, key)
}

/// What the container tests share: the engine's checks, the images, commands that must succeed.
pub mod docker {
    use std::path::{Path, PathBuf};
    use std::process::{Command, Output};

    pub fn repo_root() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("workspace root").to_path_buf()
    }

    /// Runs `cmd`, panicking with its output unless it succeeds.
    pub fn run(cmd: &mut Command) -> Output {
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

    /// The lines of `cmd`'s standard output (it must succeed).
    pub fn lines(cmd: &mut Command) -> Vec<String> {
        String::from_utf8_lossy(&run(cmd).stdout).lines().filter(|l| !l.is_empty()).map(str::to_owned).collect()
    }

    /// Panics, saying how to skip, unless a Docker Engine answers.
    pub fn require_engine(skip_variable: &str) {
        let docker = Command::new("docker").arg("info").output();
        assert!(
            docker.as_ref().is_ok_and(|o| o.status.success()),
            "this test needs a running Docker Engine (docker info failed: {}); set {skip_variable}=1 to skip it \
             explicitly",
            docker.map(|o| String::from_utf8_lossy(&o.stderr).into_owned()).unwrap_or_else(|e| e.to_string())
        );
    }

    /// Builds `hippo/{replay,learner,actor}:tag` from the debug binaries the test command already built.
    pub fn build_images(tag: &str) {
        run(Command::new(repo_root().join("deploy/build-images.sh")).args(["--profile", "debug", "--tag", tag]));
    }

    /// Removes the images [`build_images`] made (each test rebuilds them; no layers are left behind).
    pub fn remove_images(tag: &str) {
        let images = ["replay", "learner", "actor", "python-actor"].map(|r| format!("hippo/{r}:{tag}"));
        let _ = Command::new("docker").arg("rmi").args(&images).output();
    }

    /// Replay's `Info` at `url`, or `None` while it does not answer.
    pub async fn replay_info(url: String) -> Option<proto::v1::ReplayInfo> {
        let mut c = proto::v1::replay_client::ReplayClient::connect(url).await.ok()?;
        Some(c.info(proto::v1::InfoRequest::default()).await.ok()?.into_inner())
    }

    /// Replay's next sequence number for each of `ids`.
    pub async fn next_seqs(url: String, ids: &[u64]) -> Option<std::collections::BTreeMap<u64, u64>> {
        let mut c = proto::v1::replay_client::ReplayClient::connect(url).await.ok()?;
        let mut seqs = std::collections::BTreeMap::new();
        for &id in ids {
            let info = c.info(proto::v1::InfoRequest { actor_id: Some(id) }).await.ok()?.into_inner();
            seqs.insert(id, info.next_seq);
        }
        Some(seqs)
    }

    /// The learner's update count at `url`.
    pub async fn learner_updates(url: String) -> Option<u64> {
        let mut c = proto::v1::learner_client::LearnerClient::connect(url).await.ok()?;
        Some(c.status(proto::v1::StatusRequest {}).await.ok()?.into_inner().updates)
    }

    pub fn free_port() -> u16 {
        std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
    }

    /// A plain HTTP/1.1 GET (a metrics endpoint needs nothing more).
    pub fn http_get(addr: &str, path: &str) -> String {
        use std::io::{Read, Write};
        let mut s = std::net::TcpStream::connect(addr).unwrap_or_else(|e| panic!("connect {addr}: {e}"));
        write!(s, "GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n").unwrap();
        let mut body = String::new();
        s.read_to_string(&mut body).unwrap();
        body
    }
}

/// A fresh directory under the system temp dir.
pub fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("hippo-it-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_process_that_dies_before_listening_is_reported_with_its_exit_and_stderr() {
        let sh = PathBuf::from("sh");
        let args = ["-c", "echo 'error: --data-dir is not writable' >&2; exit 3"];
        let panic = std::panic::catch_unwind(|| Proc::start(&sh, &args, &[])).expect_err("start must fail");
        let message = panic.downcast_ref::<String>().expect("a formatted panic message");
        assert!(message.contains("expected `listening on ADDR` first"), "{message}");
        assert!(message.contains("had exited") && message.contains('3'), "{message}");
        assert!(message.contains("error: --data-dir is not writable"), "{message}");
    }
}
