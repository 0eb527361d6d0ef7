//! The gRPC plumbing every hippo server and client shares: health and reflection beside each service,
//! TCP_NODELAY on accepted connections, and TLS — a server given a certificate and key (PEM) serves
//! `https`, and a client reaching an `https://` URL checks the server against a CA certificate (PEM; the
//! system bundle for a certificate from a public CA, the self-signed certificate itself for a private one);
//! [`Backoff`] for reconnecting clients; shutdown by one [`CancellationToken`] per process, which
//! [`cancel_on_signal`] cancels on Ctrl-C or SIGTERM and every loop selects on.
//!
//! [`settings`] is how every binary layers its settings: defaults, a TOML file, the environment, flags.
//!
//! [`metrics`] serves a Prometheus registry at `GET /metrics`; [`flags`] holds the TLS flags of every
//! binary.
//!
//! [`ipc`] is the same-host path: the iceoryx2 insert protocol that actors speak and the replay server
//! answers, and its client.

pub mod flags;
pub mod ipc;
pub mod metrics;
pub mod settings;

pub use tokio_util::sync::CancellationToken;

/// The log setup of every hippo binary: tracing's text lines on stderr, at `RUST_LOG`'s levels (`info`
/// when it is unset or unreadable), in colour only when stderr is a terminal.
pub fn init_tracing() {
    use tracing_subscriber::EnvFilter;
    tracing_subscriber::fmt()
        .with_env_filter(EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info")))
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
}

use std::path::Path;
use std::time::Duration;

use tokio::net::TcpListener;
use tokio_stream::Stream;
use tokio_stream::wrappers::TcpListenerStream;
use tonic::transport::{Certificate, ClientTlsConfig, Endpoint, Identity, Server, ServerTlsConfig};

/// A server builder, with TLS when `tls` names a certificate and its key (PEM files).
pub fn server(tls: Option<(&Path, &Path)>) -> Result<Server, String> {
    let builder = Server::builder();
    let Some((cert, key)) = tls else {
        return Ok(builder);
    };
    let read =
        |p: &Path, what: &str| std::fs::read(p).map_err(|e| format!("reading the TLS {what} {}: {e}", p.display()));
    let identity = Identity::from_pem(read(cert, "certificate")?, read(key, "key")?);
    builder.tls_config(ServerTlsConfig::new().identity(identity)).map_err(|e| format!("TLS config: {e}"))
}

/// Both halves of a server's TLS settings, or neither: one without the other is a config error.
pub fn tls_pair<'a>(cert: Option<&'a Path>, key: Option<&'a Path>) -> Result<Option<(&'a Path, &'a Path)>, String> {
    match (cert, key) {
        (Some(c), Some(k)) => Ok(Some((c, k))),
        (None, None) => Ok(None),
        _ => Err("TLS needs both a certificate and its key (tls_cert and tls_key)".into()),
    }
}

/// An endpoint for `url`: `http://` in plain text, `https://` checked against the CA certificate `ca`.
pub fn endpoint(url: &str, ca: Option<&Path>) -> Result<Endpoint, String> {
    let endpoint = Endpoint::from_shared(url.to_owned())
        .map_err(|e| format!("bad URL {url:?}: {e}"))?
        .connect_timeout(Duration::from_secs(5))
        // HTTP/2 pings notice a peer that vanished without closing the connection (a killed container, a
        // dropped route); without them a stream waits for an answer forever.
        .http2_keep_alive_interval(Duration::from_secs(10))
        .keep_alive_timeout(Duration::from_secs(20))
        .keep_alive_while_idle(true);
    if !url.starts_with("https://") {
        return Ok(endpoint);
    }
    let ca = ca.ok_or_else(|| format!("{url} uses TLS: give the CA certificate (--tls-ca or HIPPO_TLS_CA)"))?;
    let pem = std::fs::read(ca).map_err(|e| format!("reading the TLS CA certificate {}: {e}", ca.display()))?;
    endpoint
        .tls_config(ClientTlsConfig::new().ca_certificate(Certificate::from_pem(pem)))
        .map_err(|e| format!("TLS config for {url}: {e}"))
}

/// Adds what every hippo gRPC server serves beside its own service: gRPC health (reporting `S` and the
/// whole server as serving) and reflection, both v1 and v1alpha (grpcurl 1.8 and older clients ask
/// v1alpha), listing only `S` and health.
pub async fn with_health_and_reflection<S: tonic::server::NamedService>(
    builder: &mut Server,
) -> Result<tonic::transport::server::Router, String> {
    let (health, health_service) = tonic_health::server::health_reporter();
    health.set_serving::<S>().await;
    let reflection = || {
        tonic_reflection::server::Builder::configure()
            .register_encoded_file_descriptor_set(proto::v1::FILE_DESCRIPTOR_SET)
            .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
            .with_service_name(S::NAME)
            .with_service_name("grpc.health.v1.Health")
    };
    let v1 = reflection().build_v1().map_err(|e| format!("reflection: {e}"))?;
    let v1alpha = reflection().build_v1alpha().map_err(|e| format!("reflection: {e}"))?;
    Ok(builder.add_service(health_service).add_service(v1).add_service(v1alpha))
}

/// Accepted connections with Nagle's algorithm off: small gRPC responses would otherwise wait for
/// delayed ACKs (tens of milliseconds per call).
pub fn nodelay(listener: TcpListener) -> impl Stream<Item = std::io::Result<tokio::net::TcpStream>> {
    use tokio_stream::StreamExt;
    TcpListenerStream::new(listener).map(|s| {
        let s = s?;
        s.set_nodelay(true)?;
        Ok(s)
    })
}

/// Exponential reconnect backoff shared by every client loop: 100 ms, doubling, at most 10 s; back to the
/// start after a success.
#[derive(Debug, Clone)]
pub struct Backoff {
    next: Duration,
}

impl Default for Backoff {
    fn default() -> Self {
        Backoff { next: Backoff::FIRST }
    }
}

impl Backoff {
    pub const FIRST: Duration = Duration::from_millis(100);
    pub const MAX: Duration = Duration::from_secs(10);

    /// The delay to wait now; the one after it is twice as long (up to [`Backoff::MAX`]).
    pub fn next_delay(&mut self) -> Duration {
        let now = self.next;
        self.next = (self.next * 2).min(Backoff::MAX);
        now
    }

    /// After a success: the next failure waits [`Backoff::FIRST`] again.
    pub fn reset(&mut self) {
        self.next = Backoff::FIRST;
    }
}

/// Runs `work` until it returns `Ok` or `stop` is cancelled, starting it again after each error with a
/// [`Backoff`] (which starts over once a run has lasted a minute). Each error is logged, naming `what`.
/// Returns how many times `work` ran.
pub fn restarting(what: &str, stop: &CancellationToken, mut work: impl FnMut() -> Result<(), String>) -> usize {
    let mut backoff = Backoff::default();
    let mut runs = 0;
    while !stop.is_cancelled() {
        let started = std::time::Instant::now();
        runs += 1;
        let Err(e) = work() else { break };
        if started.elapsed() >= Duration::from_secs(60) {
            backoff.reset();
        }
        let delay = backoff.next_delay();
        tracing::error!(error = %e, retry_in_ms = delay.as_millis() as u64, "{what} stopped; starting it again");
        let until = std::time::Instant::now() + delay;
        while !stop.is_cancelled() && std::time::Instant::now() < until {
            std::thread::sleep(Duration::from_millis(10));
        }
    }
    runs
}

/// The token of `deploy/env.example`, which every reader of the repository knows.
pub const EXAMPLE_TOKEN: &str = "change-me-to-a-long-random-string";

/// Refuses a write token that protects nothing: the example one.
pub fn check_token(token: &str) -> Result<(), String> {
    if token.trim() == EXAMPLE_TOKEN {
        return Err(format!(
            "the write token is still the example from deploy/env.example ({EXAMPLE_TOKEN:?}), which anyone \
             can read: put a long random string of your own in HIPPO_TOKEN (deploy/.env), e.g. the output of \
             `openssl rand -hex 24`"
        ));
    }
    Ok(())
}

/// Resolves when the process is asked to stop: Ctrl-C or SIGTERM (what `docker stop` sends). Every hippo
/// process waits on this before its orderly shutdown.
pub async fn stop_signal() {
    let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()).ok();
    tokio::select! {
        _ = tokio::signal::ctrl_c() => {}
        _ = async {
            match term.as_mut() {
                Some(t) => {
                    t.recv().await;
                }
                None => std::future::pending().await,
            }
        } => {}
    }
}

/// Cancels `token` on the first Ctrl-C or SIGTERM ([`stop_signal`]); a task on the current runtime.
pub fn cancel_on_signal(token: &CancellationToken, what: &'static str) {
    let token = token.clone();
    tokio::spawn(async move {
        stop_signal().await;
        tracing::info!("stopping: {what}");
        token.cancel();
    });
}

#[cfg(test)]
mod backoff_tests {
    use super::*;

    #[test]
    fn doubles_up_to_the_cap_and_resets() {
        let mut b = Backoff::default();
        let waits: Vec<u128> = (0..9).map(|_| b.next_delay().as_millis()).collect();
        assert_eq!(waits, [100, 200, 400, 800, 1600, 3200, 6400, 10_000, 10_000]);
        b.reset();
        assert_eq!(b.next_delay(), Backoff::FIRST);
    }

    #[test]
    fn a_failing_worker_is_started_again_after_the_backoff_until_it_ends_well_or_is_stopped() {
        let stop = CancellationToken::new();
        let mut left = 2;
        let t = std::time::Instant::now();
        let runs = restarting("worker", &stop, || {
            if left == 0 {
                return Ok(());
            }
            left -= 1;
            Err("failed".into())
        });
        assert_eq!(runs, 3);
        assert!(t.elapsed() >= Duration::from_millis(300), "waited 100 + 200 ms: {:?}", t.elapsed());
        // Stopped during a wait, it returns without running again.
        let (stopper, t) = (stop.clone(), std::time::Instant::now());
        let runs = restarting("worker", &stop, || {
            stopper.cancel();
            Err("failed".into())
        });
        assert_eq!(runs, 1);
        assert!(t.elapsed() < Backoff::FIRST, "{:?}", t.elapsed());
    }
}
