//! Same-host episode ingest over iceoryx2 shared memory (request–response, zero copy on the request side).
//!
//! An actor on the replay server's host sends its episodes in requests of up to [`BATCH`] episodes
//! (fewer once a request holds [`REQUEST_BYTES`]), each payload `u16 token length | token bytes | u32
//! count | count × (u32 length | Episode::encode bytes)`, with up to [`WINDOW`] requests in flight. The
//! server answers each request with one answer per episode, in order: `u32 count | count × (u8 status |
//! u64 actor_id | u64 seq | u32 message length | UTF-8 message)`, status 0 = stored, 1 = duplicate,
//! 2 = refused, 3 = retry later, 4 = held back. It takes every request waiting when it looks, from every
//! actor, and stores all their episodes with one group commit (`ReplayService::answer_ipc`: the same
//! validation, log append + fsync and dedup as the gRPC path) before it answers, so an answer means
//! durable, exactly as a gRPC ack.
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
/// Requests one client keeps in flight.
pub const WINDOW: usize = 4;
/// Episodes one request carries at most.
pub const BATCH: usize = 64;
/// A request takes no further episode once it holds this many bytes (a larger episode goes alone). A
/// client's shared memory holds a few slots of its largest request, rounded up to a power of two: with
/// pendulum episodes (3.2 kB) a request of 64 takes 211 kB, a 256 kB slot; six 40-step 32×32 pixel
/// episodes (164 kB each) fill a 1 MiB slot.
pub const REQUEST_BYTES: usize = 1 << 20;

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

/// The request bytes for `episodes` with `token`.
pub fn encode_request(token: &str, episodes: &[&Episode]) -> Vec<u8> {
    let bytes: usize = episodes.iter().map(|e| 4 + e.encoded_len()).sum();
    let mut out = Vec::with_capacity(6 + token.len() + bytes);
    out.extend_from_slice(&(token.len() as u16).to_le_bytes());
    out.extend_from_slice(token.as_bytes());
    out.extend_from_slice(&(episodes.len() as u32).to_le_bytes());
    for e in episodes {
        let at = out.len();
        out.extend_from_slice(&[0; 4]);
        e.encode(&mut out);
        let len = (out.len() - at - 4) as u32;
        out[at..at + 4].copy_from_slice(&len.to_le_bytes());
    }
    out
}

/// Splits a request into its token and each episode's bytes (`None`: not a request this side wrote).
pub fn decode_request(bytes: &[u8]) -> Option<Read<'_>> {
    let n = u16::from_le_bytes(bytes.get(..2)?.try_into().ok()?) as usize;
    let token = bytes.get(2..2 + n)?;
    let mut pos = 2 + n;
    let count = u32::from_le_bytes(bytes.get(pos..pos + 4)?.try_into().ok()?) as usize;
    pos += 4;
    // Each episode takes at least its 4-byte length: a count past that is a lie, not an allocation.
    if count > (bytes.len() - pos) / 4 {
        return None;
    }
    let mut episodes = Vec::with_capacity(count);
    for _ in 0..count {
        let len = u32::from_le_bytes(bytes.get(pos..pos + 4)?.try_into().ok()?) as usize;
        episodes.push(bytes.get(pos + 4..(pos + 4).checked_add(len)?)?);
        pos += 4 + len;
    }
    (pos == bytes.len()).then_some((token, episodes))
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

/// The answer bytes of one request: `(answer, actor_id, seq)` per episode, in the request's order.
pub fn encode_answers(answers: &[(Answer, u64, u64)]) -> Vec<u8> {
    let mut out = Vec::with_capacity(4 + 21 * answers.len());
    out.extend_from_slice(&(answers.len() as u32).to_le_bytes());
    for (answer, actor_id, seq) in answers {
        let (status, msg) = match answer {
            Answer::Stored => (0u8, ""),
            Answer::Duplicate => (1, ""),
            Answer::Refused(m) => (2, m.as_str()),
            Answer::Retry(m) => (3, m.as_str()),
            Answer::HeldBack => (4, ""),
        };
        out.push(status);
        out.extend_from_slice(&actor_id.to_le_bytes());
        out.extend_from_slice(&seq.to_le_bytes());
        out.extend_from_slice(&(msg.len() as u32).to_le_bytes());
        out.extend_from_slice(msg.as_bytes());
    }
    out
}

/// Reads [`encode_answers`]' bytes. A status byte this side does not know is a refusal, never a success.
pub fn decode_answers(bytes: &[u8]) -> Option<Vec<(Answer, u64, u64)>> {
    let count = u32::from_le_bytes(bytes.get(..4)?.try_into().ok()?) as usize;
    if count > bytes.len() / 21 {
        return None;
    }
    let mut pos = 4;
    let mut out = Vec::with_capacity(count);
    for _ in 0..count {
        let status = *bytes.get(pos)?;
        let actor_id = u64::from_le_bytes(bytes.get(pos + 1..pos + 9)?.try_into().ok()?);
        let seq = u64::from_le_bytes(bytes.get(pos + 9..pos + 17)?.try_into().ok()?);
        let len = u32::from_le_bytes(bytes.get(pos + 17..pos + 21)?.try_into().ok()?) as usize;
        let msg = String::from_utf8_lossy(bytes.get(pos + 21..(pos + 21).checked_add(len)?)?).into_owned();
        pos += 21 + len;
        let answer = match status {
            0 => Answer::Stored,
            1 => Answer::Duplicate,
            3 => Answer::Retry(msg),
            4 => Answer::HeldBack,
            _ => Answer::Refused(msg),
        };
        out.push((answer, actor_id, seq));
    }
    (pos == bytes.len()).then_some(out)
}

/// The requests `episodes` go in, in order: ranges of up to [`BATCH`] episodes, closed once they hold
/// [`REQUEST_BYTES`].
fn requests_of(episodes: &[Episode]) -> Vec<std::ops::Range<usize>> {
    let mut out = Vec::new();
    let (mut start, mut bytes) = (0, 0);
    for (i, e) in episodes.iter().enumerate() {
        let size = 4 + e.encoded_len();
        if i > start && (i - start == BATCH || bytes + size > REQUEST_BYTES) {
            out.push(start..i);
            (start, bytes) = (i, 0);
        }
        bytes += size;
    }
    if start < episodes.len() {
        out.push(start..episodes.len());
    }
    out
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
        let node = create_node()?;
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

    /// Sends `episodes` in requests of up to [`BATCH`], with up to [`WINDOW`] requests in flight (the
    /// server stores all that wait together as one group commit), and returns each episode's answer, in
    /// order; `None` for one whose request got no answer within `timeout` of being sent (the caller
    /// resends it later).
    pub fn insert_all(&self, episodes: &[Episode], timeout: Duration) -> Result<Vec<Option<Answer>>, String> {
        type Pending = iceoryx2::pending_response::PendingResponse<ipc::Service, [u8], (), [u8], ()>;
        let mut answers: Vec<Option<Answer>> = vec![None; episodes.len()];
        let requests = requests_of(episodes);
        let mut in_flight: std::collections::VecDeque<(std::ops::Range<usize>, Pending, Instant)> = Default::default();
        let mut next = 0;
        let mut last_answer = Instant::now();
        loop {
            while in_flight.len() < WINDOW && next < requests.len() {
                let range = requests[next].clone();
                let batch: Vec<&Episode> = episodes[range.clone()].iter().collect();
                let bytes = encode_request(&self.token, &batch);
                let request =
                    self.client.loan_slice_uninit(bytes.len()).map_err(|e| format!("iceoryx2 loan: {e:?}"))?;
                let pending = request.write_from_slice(&bytes).send().map_err(|e| format!("iceoryx2 send: {e:?}"))?;
                in_flight.push_back((range, pending, Instant::now()));
                next += 1;
            }
            if in_flight.is_empty() {
                return Ok(answers);
            }
            let mut answered = false;
            let mut failure = None;
            in_flight.retain(|(range, pending, sent)| match pending.receive() {
                Ok(Some(response)) => {
                    match decode_answers(response.payload()) {
                        Some(got) if got.len() == range.len() => {
                            for (slot, (answer, _, _)) in answers[range.clone()].iter_mut().zip(got) {
                                *slot = Some(answer);
                            }
                        }
                        // One answer for the whole request: the server could not read it.
                        Some(mut got) if got.len() == 1 => {
                            let (answer, _, _) = got.remove(0);
                            answers[range.clone()].fill(Some(answer));
                        }
                        _ => {
                            failure =
                                Some(format!("iceoryx2: an answer that does not fit its {} episodes", range.len()))
                        }
                    }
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

/// This process's iceoryx2 node. A node's id is the host's process id, the time, and a counter in a
/// management segment that every node of the host shares in `/dev/shm`: ids stay unique across
/// containers whose processes have the same id in PID namespaces of their own, as long as they share
/// that `/dev/shm`. When the segment can be neither opened nor created (most often a `/dev/shm` that this
/// user may not write), iceoryx2 says `UnableToGenerateUniqueNodeId`; the error says where to look.
fn create_node() -> Result<Node<ipc::Service>, String> {
    node_builder().create::<ipc::Service>().map_err(|e| match e {
        iceoryx2::node::NodeCreationFailure::UnableToGenerateUniqueNodeId => format!(
            "iceoryx2 node: {e:?}: its management segment in /dev/shm could not be opened or created; \
             /dev/shm must be writable for this user (uid {}) and shared with replay (with Docker, a tmpfs volume \
             mounted with nocopy, as deploy/docker-compose.yml does); IOX2_LOG_LEVEL=Debug says more",
            // SAFETY: getuid has no preconditions and cannot fail.
            unsafe { libc::getuid() }
        ),
        e => format!("iceoryx2 node: {e:?}"),
    })
}

/// A request the server holds until it answers it.
type Active = iceoryx2::active_request::ActiveRequest<ipc::Service, [u8], (), [u8], ()>;

type Server = iceoryx2::port::server::Server<ipc::Service, [u8], (), [u8], ()>;
/// A request's token and episodes, read from its payload ([`decode_request`]).
type Read<'a> = (&'a [u8], Vec<&'a [u8]>);

/// Requests answered together at most (their episodes are one group commit in the replay server).
const MAX_GROUP: usize = 64;

/// The server's side: answers requests until `stop` is cancelled, in two stages that overlap. On this
/// thread, the episodes of every request waiting when the server looks (up to 64 requests) go to `prepare`
/// at once as `(token, episode_bytes)` pairs, in order (it decodes and checks them); on a second thread,
/// `commit` stores what `prepare` made and answers each pair, and each request gets its episodes'
/// answers. While one group is being committed (written and fsynced), the next is received and prepared.
/// A request that cannot be read is refused whole; a pair `commit` leaves unanswered is answered
/// [`Answer::Retry`].
pub fn serve<P: Send>(
    service: &str,
    stop: &tokio_util::sync::CancellationToken,
    mut prepare: impl FnMut(&[(&[u8], &[u8])]) -> P,
    mut commit: impl FnMut(P) -> Vec<(Answer, u64, u64)> + Send,
) -> Result<(), String> {
    let node = create_node()?;
    let factory = open_service(&node, service)?;
    let server = factory
        .server_builder()
        .initial_max_slice_len(4096)
        .allocation_strategy(AllocationStrategy::PowerOfTwo)
        .create()
        .map_err(|e| format!("iceoryx2 server: {e:?}"))?;
    std::thread::scope(|scope| {
        let (to_commit, prepared) = std::sync::mpsc::channel::<P>();
        let (answered, answers) = std::sync::mpsc::channel::<Vec<(Answer, u64, u64)>>();
        std::thread::Builder::new()
            .name("ipc-commit".into())
            .spawn_scoped(scope, move || {
                for group in prepared {
                    if answered.send(commit(group)).is_err() {
                        break;
                    }
                }
            })
            .map_err(|e| format!("starting the iceoryx2 commit thread: {e}"))?;
        // A group: its requests, and per request the number of episodes it carries (`None`: unreadable).
        let mut committing: Option<(Vec<Active>, Vec<Option<usize>>)> = None;
        let mut ready: Option<(Vec<Active>, Vec<Option<usize>>, P)> = None;
        let mut last_request = Instant::now();
        while !stop.is_cancelled() {
            let mut progress = false;
            if committing.is_some() {
                match answers.try_recv() {
                    Ok(mine) => {
                        if let Some((group, shape)) = committing.take() {
                            reply(group, &shape, mine);
                        }
                        progress = true;
                    }
                    Err(std::sync::mpsc::TryRecvError::Empty) => {}
                    Err(std::sync::mpsc::TryRecvError::Disconnected) => {
                        return Err("the iceoryx2 commit thread ended".to_string());
                    }
                }
            }
            if committing.is_none()
                && let Some((group, shape, work)) = ready.take()
            {
                to_commit.send(work).map_err(|_| "the iceoryx2 commit thread ended".to_string())?;
                committing = Some((group, shape));
                progress = true;
            }
            if ready.is_none()
                && let Some(taken) = take_group(&server, &mut prepare)?
            {
                ready = Some(taken);
                last_request = Instant::now();
                progress = true;
            }
            if !progress && ready.is_some() {
                // Both stages are full: nothing to do until the commit answers.
                if let Ok(mine) = answers.recv_timeout(Duration::from_millis(1))
                    && let Some((group, shape)) = committing.take()
                {
                    reply(group, &shape, mine);
                }
            } else if !progress {
                // Poll finely during a burst of requests or a commit, coarsely (1 ms) when idle.
                let busy = last_request.elapsed() < BURST || committing.is_some();
                let pause = if busy { Duration::from_micros(20) } else { Duration::from_millis(1) };
                if node.wait(pause).is_err() {
                    break;
                }
            }
        }
        Ok(())
    })
}

/// The requests waiting on `server` (up to [`MAX_GROUP`]), decoded and handed to `prepare` as one
/// group: the requests, per request the number of episodes it carries (`None`: unreadable), and what
/// `prepare` made of their `(token, episode bytes)` pairs. `None`: no request waits.
fn take_group<P>(
    server: &Server,
    prepare: &mut impl FnMut(&[(&[u8], &[u8])]) -> P,
) -> Result<Option<(Vec<Active>, Vec<Option<usize>>, P)>, String> {
    let mut group = Vec::new();
    while group.len() < MAX_GROUP {
        match server.receive() {
            Ok(Some(active)) => group.push(active),
            Ok(None) => break,
            // Every client's window of requests is held here, waiting for its commit: take no more until
            // those are answered.
            Err(iceoryx2::port::ReceiveError::ExceedsMaxBorrows) => break,
            Err(e) => return Err(format!("iceoryx2 receive: {e:?}")),
        }
    }
    if group.is_empty() {
        return Ok(None);
    }
    let (shape, work) = {
        let decoded: Vec<Option<Read>> = group.iter().map(|active| decode_request(active.payload())).collect();
        let pairs: Vec<(&[u8], &[u8])> =
            decoded.iter().flatten().flat_map(|(token, episodes)| episodes.iter().map(move |e| (*token, *e))).collect();
        let shape = decoded.iter().map(|d| d.as_ref().map(|(_, e)| e.len())).collect();
        (shape, prepare(&pairs))
    };
    Ok(Some((group, shape, work)))
}

/// Sends each request of `group` its episodes' answers from `answers`, in order.
fn reply(group: Vec<Active>, shape: &[Option<usize>], answers: Vec<(Answer, u64, u64)>) {
    let mut answers = answers.into_iter();
    for (active, carried) in group.into_iter().zip(shape) {
        let bytes = match carried {
            None => encode_answers(&[(Answer::Refused("malformed iceoryx2 request".into()), 0, 0)]),
            Some(n) => {
                let mine: Vec<(Answer, u64, u64)> = (0..*n)
                    .map(|_| {
                        answers.next().unwrap_or_else(|| (Answer::Retry("the server gave no answer".into()), 0, 0))
                    })
                    .collect();
                encode_answers(&mine)
            }
        };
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

#[cfg(test)]
mod tests {
    use super::*;

    fn episode(actor_id: u64, seq: u64, steps: usize) -> Episode {
        Episode {
            actor_id,
            seq,
            policy_version: 0,
            obs_dim: 2,
            act_dim: 1,
            observations: (0..(steps + 1) * 2).map(|i| i as f32).collect(),
            actions: vec![0.5; steps],
            rewards: vec![-1.0; steps],
            terminated: false,
            truncated: true,
        }
    }

    #[test]
    fn every_answer_survives_its_encoding() {
        let answers: Vec<(Answer, u64, u64)> = [
            Answer::Stored,
            Answer::Duplicate,
            Answer::Refused("bad".into()),
            Answer::Retry("full".into()),
            Answer::HeldBack,
        ]
        .into_iter()
        .enumerate()
        .map(|(i, a)| (a, 7, i as u64))
        .collect();
        assert_eq!(decode_answers(&encode_answers(&answers)), Some(answers.clone()));
        assert_eq!(decode_answers(&encode_answers(&[])), Some(vec![]));
        // A status byte this side does not know is a refusal, never a success.
        let mut unknown = encode_answers(&answers[..1]);
        unknown[4] = 200;
        assert!(matches!(decode_answers(&unknown).unwrap()[..], [(Answer::Refused(_), 7, 0)]));
        // Cut short, or with bytes left over, it is no answer at all.
        let bytes = encode_answers(&answers);
        assert_eq!(decode_answers(&bytes[..bytes.len() - 1]), None);
        assert_eq!(decode_answers(&[bytes.as_slice(), &[0]].concat()), None);
    }

    #[test]
    fn a_request_carries_its_episodes_in_order_and_a_damaged_one_reads_as_none() {
        let (a, b) = (episode(1, 2, 3), episode(1, 3, 1));
        let bytes = encode_request("tok", &[&a, &b]);
        let (token, parts) = decode_request(&bytes).unwrap();
        assert_eq!(token, b"tok");
        let back: Vec<Episode> = parts.iter().map(|p| Episode::decode(p).unwrap().0).collect();
        // Each episode's bytes are as long as Episode::encoded_len says (what requests_of sizes by).
        let lens: Vec<usize> = parts.iter().map(|p| p.len()).collect();
        assert_eq!(lens, vec![a.encoded_len(), b.encoded_len()]);
        assert_eq!(bytes.len(), 2 + 3 + 4 + 4 + a.encoded_len() + 4 + b.encoded_len());
        assert_eq!(back, vec![a.clone(), b]);
        assert_eq!(decode_request(&bytes[..bytes.len() - 1]), None);
        assert_eq!(decode_request(&[bytes.as_slice(), &[0]].concat()), None);
        // A count far past what the bytes can hold is refused before anything is allocated for it.
        let mut lying = encode_request("t", &[&a]);
        lying[3..7].copy_from_slice(&u32::MAX.to_le_bytes());
        assert_eq!(decode_request(&lying), None);
    }

    #[test]
    fn episodes_go_in_requests_of_at_most_a_batch_or_the_request_bytes() {
        let small: Vec<Episode> = (0..150).map(|s| episode(1, s, 200)).collect();
        assert_eq!(requests_of(&small), vec![0..64, 64..128, 128..150]);
        // 40-step 32x32 frames: 164 kB each, so six fill a request.
        let pixels = Episode { obs_dim: 1024, observations: vec![0.0; 41 * 1024], ..episode(1, 0, 40) };
        assert_eq!(requests_of(&vec![pixels.clone(); 13]), vec![0..6, 6..12, 12..13]);
        // One larger than a request's bytes goes alone.
        let large = Episode { obs_dim: 4096, observations: vec![0.0; 401 * 4096], ..episode(1, 0, 400) };
        assert_eq!(requests_of(&[pixels.clone(), large, pixels]), vec![0..1, 1..2, 2..3]);
        assert!(requests_of(&[]).is_empty());
    }

    #[test]
    fn a_request_gets_its_answer() {
        let name = format!("hippo/test/ipc-unit-{}", std::process::id());
        let stop = tokio_util::sync::CancellationToken::new();
        let (n2, s2) = (name.clone(), stop.clone());
        let widest = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
        let seen = widest.clone();
        let server = std::thread::spawn(move || {
            let owned = |requests: &[(&[u8], &[u8])]| -> Vec<(Vec<u8>, Vec<u8>)> {
                requests.iter().map(|(t, e)| (t.to_vec(), e.to_vec())).collect()
            };
            serve(&n2, &s2, owned, |requests| {
                seen.fetch_max(requests.len(), std::sync::atomic::Ordering::Relaxed);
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
        let e = episode(4, 9, 200);
        let mut answer = None;
        for _ in 0..50 {
            answer = client.insert(&e, Duration::from_millis(100)).unwrap();
            if answer.is_some() {
                break;
            }
        }
        assert_eq!(answer, Some(Answer::Stored));
        // Many at once go in requests of several episodes, each answered episode by episode.
        let many: Vec<Episode> = (0..150).map(|s| episode(4, 100 + s, 200)).collect();
        let answers = client.insert_all(&many, Duration::from_secs(5)).unwrap();
        assert!(answers.iter().all(|a| *a == Some(Answer::Stored)), "{answers:?}");
        assert!(widest.load(std::sync::atomic::Ordering::Relaxed) > 1);
        let wrong = IpcClient::connect(&name, "nope").unwrap();
        assert_eq!(wrong.insert(&e, Duration::from_secs(2)).unwrap(), Some(Answer::Refused("token".into())));
        stop.cancel();
        server.join().unwrap().unwrap();
    }

    #[test]
    fn a_slow_commit_holding_a_clients_whole_window_holds_the_server_back_and_does_not_stop_it() {
        let name = format!("hippo/test/ipc-window-{}", std::process::id());
        let stop = tokio_util::sync::CancellationToken::new();
        let (n2, s2) = (name.clone(), stop.clone());
        let commits = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
        let counted = commits.clone();
        let server = std::thread::spawn(move || {
            let owned =
                |requests: &[(&[u8], &[u8])]| -> Vec<Vec<u8>> { requests.iter().map(|(_, e)| e.to_vec()).collect() };
            serve(&n2, &s2, owned, |requests| {
                // Slow enough that the client's whole window is received while the first group commits.
                std::thread::sleep(Duration::from_millis(300));
                counted.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                requests
                    .iter()
                    .map(|bytes| {
                        let (e, _) = Episode::decode(bytes).expect("decodes");
                        (Answer::Stored, e.actor_id, e.seq)
                    })
                    .collect()
            })
        });
        let client = IpcClient::connect(&name, "tok").unwrap();
        // Requests sent before the server's port exists go unanswered: wait for it to answer one first.
        let probe = episode(5, 1_000_000, 20);
        let up = (0..50).any(|_| client.insert(&probe, Duration::from_millis(500)).unwrap().is_some());
        assert!(up, "the server never answered");
        let many: Vec<Episode> = (0..(WINDOW as u64 + 2) * BATCH as u64).map(|s| episode(5, s, 20)).collect();
        let answers = client.insert_all(&many, Duration::from_secs(20)).unwrap();
        assert!(answers.iter().all(|a| *a == Some(Answer::Stored)), "{answers:?}");
        assert!(commits.load(std::sync::atomic::Ordering::Relaxed) >= 3, "the probe, then at least two groups");
        assert!(!server.is_finished(), "the server stopped");
        stop.cancel();
        server.join().unwrap().unwrap();
    }
}
