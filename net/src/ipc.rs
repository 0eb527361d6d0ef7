//! Same-host episode ingest over iceoryx2 shared memory (request–response, zero copy on the request side).
//!
//! An actor on the replay server's host sends each episode as one request whose payload is
//! `u16 token length | token bytes | Episode::encode bytes`; the server answers with
//! `u8 status | u64 actor_id | u64 seq | UTF-8 message`, status 0 = stored, 1 = duplicate, 2 = refused.
//! The server runs the same validation, log append + fsync and dedup as the gRPC path
//! (`ReplayService::insert_durable_all`, one group commit for the requests that wait together) before it answers, so an answer means durable, exactly as a gRPC ack.
//!
//! iceoryx2's defaults would drop data silently (2 publishers, tiny buffers, safe overflow on), so the
//! service is created with raised limits and overflow off on both sides: a slow server makes clients wait,
//! it never loses a request.

use std::time::{Duration, Instant};

use iceoryx2::prelude::*;

use contract::Episode;

/// Default service name.
pub const SERVICE: &str = "hippo/replay/insert";
/// How long after a request both sides keep polling finely (a burst of episodes is under way).
const BURST: Duration = Duration::from_millis(20);
/// Clients (actor processes) one replay server accepts over iceoryx2.
pub const MAX_CLIENTS: usize = 64;
/// Requests one client keeps in flight. (Each in-flight slot costs shared memory: about 21 MB per client
/// at 4, about 280 MB at 16.)
pub const WINDOW: usize = 4;

pub type InsertService =
    iceoryx2::service::port_factory::request_response::PortFactory<ipc::Service, [u8], (), [u8], ()>;

/// Opens (or creates) the insert service with the limits above. Both sides call this, so their settings
/// always agree.
pub fn open_service(node: &Node<ipc::Service>, name: &str) -> Result<InsertService, String> {
    let name: ServiceName = name.try_into().map_err(|e| format!("bad iceoryx2 service name {name:?}: {e:?}"))?;
    node.service_builder(&name)
        .request_response::<[u8], [u8]>()
        .enable_safe_overflow_for_requests(false)
        .enable_safe_overflow_for_responses(false)
        .max_clients(MAX_CLIENTS)
        .max_servers(2)
        .max_nodes(MAX_CLIENTS + 4)
        .max_active_requests_per_client(WINDOW)
        .max_response_buffer_size(4)
        .max_loaned_requests(4)
        .open_or_create()
        .map_err(|e| format!("opening iceoryx2 service {name}: {e:?}"))
}

/// The request bytes for `episode` with `token`.
pub fn encode_request(token: &str, episode: &Episode) -> Vec<u8> {
    let mut out = Vec::with_capacity(2 + token.len() + 64 + 4 * episode.observations.len());
    out.extend_from_slice(&(token.len() as u16).to_le_bytes());
    out.extend_from_slice(token.as_bytes());
    episode.encode(&mut out);
    out
}

/// Splits a request into its token and episode bytes.
pub fn decode_request(bytes: &[u8]) -> Option<(&[u8], &[u8])> {
    let n = u16::from_le_bytes(bytes.get(..2)?.try_into().ok()?) as usize;
    Some((bytes.get(2..2 + n)?, bytes.get(2 + n..)?))
}

/// What the server answered.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Answer {
    Stored,
    Duplicate,
    /// Never to be stored (bad token, invalid episode): the sender gives up.
    Refused(String),
    /// Not stored now (a full disk, a failing write): keep it and send it again later.
    Retry(String),
    /// The rate limiter held it for [`HOLD`] and has no room yet: send it again at once (the wait was
    /// the server's).
    HeldBack,
}

/// The longest the server holds a request back for the rate limiter before answering
/// [`Answer::HeldBack`]: well inside the 10 s after which an actor takes silence for a lost server.
pub const HOLD: Duration = Duration::from_secs(5);

pub fn encode_answer(answer: &Answer, actor_id: u64, seq: u64) -> Vec<u8> {
    let (status, msg) = match answer {
        Answer::Stored => (0u8, ""),
        Answer::Duplicate => (1, ""),
        Answer::Refused(m) => (2, m.as_str()),
        Answer::Retry(m) => (3, m.as_str()),
        Answer::HeldBack => (4, ""),
    };
    let mut out = vec![status];
    out.extend_from_slice(&actor_id.to_le_bytes());
    out.extend_from_slice(&seq.to_le_bytes());
    out.extend_from_slice(msg.as_bytes());
    out
}

pub fn decode_answer(bytes: &[u8]) -> Option<(Answer, u64, u64)> {
    let status = *bytes.first()?;
    let actor_id = u64::from_le_bytes(bytes.get(1..9)?.try_into().ok()?);
    let seq = u64::from_le_bytes(bytes.get(9..17)?.try_into().ok()?);
    let msg = String::from_utf8_lossy(&bytes[17..]).into_owned();
    let answer = match status {
        0 => Answer::Stored,
        1 => Answer::Duplicate,
        3 => Answer::Retry(msg),
        4 => Answer::HeldBack,
        _ => Answer::Refused(msg),
    };
    Some((answer, actor_id, seq))
}

/// An actor's side: sends episodes, several in flight, and waits for their answers.
pub struct IpcClient {
    node: Node<ipc::Service>,
    client: iceoryx2::port::client::Client<ipc::Service, [u8], (), [u8], ()>,
    token: String,
}

impl std::fmt::Debug for IpcClient {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("IpcClient").finish_non_exhaustive()
    }
}

impl IpcClient {
    pub fn connect(service: &str, token: &str) -> Result<Self, String> {
        let node = node_builder().create::<ipc::Service>().map_err(|e| format!("iceoryx2 node: {e:?}"))?;
        let factory = open_service(&node, service)?;
        let client = factory
            .client_builder()
            .initial_max_slice_len(64 * 1024)
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .create()
            .map_err(|e| format!("iceoryx2 client: {e:?}"))?;
        Ok(IpcClient { node, client, token: token.to_owned() })
    }

    /// Sends `episode` and waits up to `timeout` for the server's answer (`None`: no answer in time, for
    /// example no server is running; the caller resends later).
    pub fn insert(&self, episode: &Episode, timeout: Duration) -> Result<Option<Answer>, String> {
        Ok(self.insert_all(std::slice::from_ref(episode), timeout)?.pop().flatten())
    }

    /// Sends `episodes` with up to [`WINDOW`] requests in flight (the server stores those that wait
    /// together as one group commit) and returns each one's answer, in order; `None` for one that got no
    /// answer within `timeout` of being sent (the caller resends it later).
    pub fn insert_all(&self, episodes: &[Episode], timeout: Duration) -> Result<Vec<Option<Answer>>, String> {
        type Pending = iceoryx2::pending_response::PendingResponse<ipc::Service, [u8], (), [u8], ()>;
        let mut answers: Vec<Option<Answer>> = vec![None; episodes.len()];
        let mut in_flight: std::collections::VecDeque<(usize, Pending, Instant)> = Default::default();
        let mut next = 0;
        let mut last_answer = Instant::now();
        loop {
            while in_flight.len() < WINDOW && next < episodes.len() {
                let bytes = encode_request(&self.token, &episodes[next]);
                let request =
                    self.client.loan_slice_uninit(bytes.len()).map_err(|e| format!("iceoryx2 loan: {e:?}"))?;
                let pending = request.write_from_slice(&bytes).send().map_err(|e| format!("iceoryx2 send: {e:?}"))?;
                in_flight.push_back((next, pending, Instant::now()));
                next += 1;
            }
            if in_flight.is_empty() {
                return Ok(answers);
            }
            let mut answered = false;
            let mut failure = None;
            in_flight.retain(|(i, pending, sent)| match pending.receive() {
                Ok(Some(response)) => {
                    answers[*i] = decode_answer(response.payload()).map(|(a, _, _)| a);
                    answered = true;
                    false
                }
                Ok(None) => sent.elapsed() < timeout,
                Err(e) => {
                    failure = Some(format!("iceoryx2 receive: {e:?}"));
                    false
                }
            });
            if let Some(e) = failure {
                return Err(e);
            }
            if answered {
                last_answer = Instant::now();
                continue;
            }
            // Answers usually come within tens of microseconds: poll finely at first, coarser later.
            let pause =
                if last_answer.elapsed() < BURST { Duration::from_micros(10) } else { Duration::from_micros(500) };
            if self.node.wait(pause).is_err() {
                return Err("interrupted".into());
            }
        }
    }
}

/// A node that leaves SIGINT and SIGTERM to the process (iceoryx2's default handler would swallow them,
/// and a server or actor would then ignore `docker stop`). iceoryx2's own log says only errors unless
/// `IOX2_LOG_LEVEL` asks for more (its warning that no config file exists is expected here).
fn node_builder() -> NodeBuilder {
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    NodeBuilder::new().signal_handling_mode(iceoryx2::prelude::SignalHandlingMode::Disabled)
}

/// Requests answered together at most (one group commit in the replay server).
const MAX_GROUP: usize = 64;

/// The server's side: answers requests until `stop` is cancelled. Every request waiting when the server looks
/// (up to 64) goes to `handle` at once as `(token, episode_bytes)` pairs; it answers them in order, all
/// or a first part (at least one), and the rest is offered to it again after those answers are sent.
pub fn serve(
    service: &str,
    stop: &tokio_util::sync::CancellationToken,
    mut handle: impl FnMut(&[(&[u8], &[u8])]) -> Vec<(Answer, u64, u64)>,
) -> Result<(), String> {
    let node = node_builder().create::<ipc::Service>().map_err(|e| format!("iceoryx2 node: {e:?}"))?;
    let factory = open_service(&node, service)?;
    let server = factory
        .server_builder()
        .initial_max_slice_len(256)
        .allocation_strategy(AllocationStrategy::PowerOfTwo)
        .create()
        .map_err(|e| format!("iceoryx2 server: {e:?}"))?;
    let mut last_request = Instant::now();
    let mut group = Vec::with_capacity(MAX_GROUP);
    while !stop.is_cancelled() {
        while group.len() < MAX_GROUP
            && let Some(active) = server.receive().map_err(|e| format!("iceoryx2 receive: {e:?}"))?
        {
            group.push(active);
        }
        if group.is_empty() {
            // Poll finely during a burst of requests, coarsely (1 ms) when idle.
            let pause =
                if last_request.elapsed() < BURST { Duration::from_micros(20) } else { Duration::from_millis(1) };
            if node.wait(pause).is_err() {
                break;
            }
            continue;
        }
        last_request = Instant::now();
        const MALFORMED: (&[u8], &[u8]) = (&[], &[]);
        let requests: Vec<(&[u8], &[u8])> =
            group.iter().map(|active| decode_request(active.payload()).unwrap_or(MALFORMED)).collect();
        let mut answers = handle(&requests);
        drop(requests);
        let n = if answers.is_empty() { group.len() } else { answers.len().min(group.len()) };
        answers.resize(n, (Answer::Refused("no answer from the server".into()), 0, 0));
        for (active, (answer, actor_id, seq)) in group.drain(..n).zip(answers) {
            let bytes = encode_answer(&answer, actor_id, seq);
            match active.loan_slice_uninit(bytes.len()) {
                Ok(r) => {
                    if let Err(e) = r.write_from_slice(&bytes).send() {
                        tracing::warn!(error = ?e, "iceoryx2 answer not delivered");
                    }
                }
                Err(e) => tracing::warn!(error = ?e, "iceoryx2 answer could not be loaned"),
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_answer_survives_its_encoding() {
        for answer in [
            Answer::Stored,
            Answer::Duplicate,
            Answer::Refused("bad".into()),
            Answer::Retry("full".into()),
            Answer::HeldBack,
        ] {
            assert_eq!(decode_answer(&encode_answer(&answer, 7, 9)), Some((answer, 7, 9)));
        }
        // A status byte this side does not know is a refusal, never a success.
        let mut unknown = encode_answer(&Answer::Stored, 1, 2);
        unknown[0] = 200;
        assert!(matches!(decode_answer(&unknown), Some((Answer::Refused(_), 1, 2))));
    }

    #[test]
    fn a_request_gets_its_answer() {
        let name = format!("hippo/test/ipc-unit-{}", std::process::id());
        let stop = tokio_util::sync::CancellationToken::new();
        let (n2, s2) = (name.clone(), stop.clone());
        let server = std::thread::spawn(move || {
            serve(&n2, &s2, |requests| {
                requests
                    .iter()
                    .map(|(token, bytes)| {
                        let (e, _) = Episode::decode(bytes).expect("decodes");
                        let answer = if *token == b"tok" { Answer::Stored } else { Answer::Refused("token".into()) };
                        (answer, e.actor_id, e.seq)
                    })
                    .collect()
            })
        });
        let client = IpcClient::connect(&name, "tok").unwrap();
        let e = Episode {
            actor_id: 4,
            seq: 9,
            policy_version: 0,
            obs_dim: 2,
            act_dim: 1,
            observations: (0..201 * 2).map(|i| i as f32).collect(),
            actions: vec![0.5; 200],
            rewards: vec![-1.0; 200],
            terminated: false,
            truncated: true,
        };
        let mut answer = None;
        for _ in 0..50 {
            answer = client.insert(&e, Duration::from_millis(100)).unwrap();
            if answer.is_some() {
                break;
            }
        }
        assert_eq!(answer, Some(Answer::Stored));
        let wrong = IpcClient::connect(&name, "nope").unwrap();
        assert_eq!(wrong.insert(&e, Duration::from_secs(2)).unwrap(), Some(Answer::Refused("token".into())));
        stop.cancel();
        server.join().unwrap().unwrap();
    }
}
