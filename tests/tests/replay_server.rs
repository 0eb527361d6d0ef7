//! The replay server as a real process on loopback: ingest with acknowledgements, deduplication,
//! durability across `kill -9`, refusals of bad input with the right status, health and reflection.

use proto::v1::replay_client::ReplayClient;
use proto::v1::{Episode, InfoRequest, SampleRequest};
use tests::replay::{client, episode, insert, stored};
use tests::{Proc, binary, temp_dir};
use tonic::transport::Channel;
use tonic::{Code, Request};

const TOKEN: &str = "s3cret-token";

fn server(data: &std::path::Path, extra: &[&str]) -> Proc {
    let bin = binary("replay", "hippo-replay");
    let mut args = vec!["--listen", "127.0.0.1:0", "--data-dir", data.to_str().unwrap()];
    args.extend_from_slice(extra);
    Proc::start(&bin, &args, &[("HIPPO_TOKEN", TOKEN), ("RUST_LOG", "warn")])
}

/// A server that also serves /metrics, and the metrics address.
fn server_with_metrics(data: &std::path::Path, extra: &[&str]) -> (Proc, String) {
    let mut args =
        vec!["--listen", "127.0.0.1:0", "--metrics-listen", "127.0.0.1:0", "--data-dir", data.to_str().unwrap()];
    args.extend_from_slice(extra);
    let p = Proc::start_reading(
        &binary("replay", "hippo-replay"),
        &args,
        &[("HIPPO_TOKEN", TOKEN), ("RUST_LOG", "warn")],
        2,
    );
    let metrics = p.lines[1].strip_prefix("metrics on ").expect("the metrics line").to_owned();
    (p, metrics)
}

/// The value of one series (`name`, with its labels) that replay's /metrics at `addr` gives now.
fn metric(addr: &str, name: &str) -> f64 {
    let text = tests::docker::http_get(addr, "/metrics");
    let line = text.lines().find(|l| l.rsplit_once(' ').is_some_and(|(n, _)| n == name));
    let line = line.unwrap_or_else(|| panic!("/metrics lacks {name}:\n{text}"));
    line.rsplit_once(' ').unwrap().1.parse().unwrap_or_else(|e| panic!("{line}: {e}"))
}

#[tokio::test]
async fn inserts_are_acknowledged_deduplicated_and_sampled() {
    let data = temp_dir("replay-basic");
    let p = server(&data, &[]);
    let mut c = client(&p).await;
    let acks = insert(&mut c, (0..5).map(|s| episode(3, s, 20)).collect(), Some(TOKEN)).await.unwrap();
    assert_eq!(acks, vec![false; 5]);
    let again =
        insert(&mut c, vec![episode(3, 1, 20), episode(3, 4, 20), episode(4, 0, 20)], Some(TOKEN)).await.unwrap();
    assert_eq!(again, vec![true, true, false], "resends are acknowledged as duplicates");
    let info = c.info(InfoRequest::default()).await.unwrap().into_inner();
    assert_eq!((info.episodes, info.steps, info.actor_ids), (6, 120, vec![3, 4]));
    let next = |id| InfoRequest { actor_id: Some(id) };
    assert_eq!(c.info(next(3)).await.unwrap().into_inner().next_seq, 5, "actor 3 continues after seq 4");
    assert_eq!(c.info(next(4)).await.unwrap().into_inner().next_seq, 1);
    assert_eq!(c.info(next(9)).await.unwrap().into_inner().next_seq, 0, "an unseen actor starts at 0");
    let batch = c.sample(SampleRequest { batch: 16, timeout_ms: 1000 }).await.unwrap().into_inner();
    assert_eq!(batch.episodes.len(), 16);
    assert!(batch.episodes.iter().all(|e| e.rewards.len() == 20 && e.observations.len() == 42));
    // Reads need no token: Info and Sample above had none.
    std::fs::remove_dir_all(&data).ok();
}

#[tokio::test]
async fn kill_9_and_restart_keeps_every_acknowledged_episode() {
    let data = temp_dir("replay-kill");
    let mut p = server(&data, &[]);
    let mut c = client(&p).await;
    let acked = insert(&mut c, (0..25).map(|s| episode(1, s, 50)).collect(), Some(TOKEN)).await.unwrap();
    assert_eq!(acked.len(), 25);
    p.kill9();
    let p = server(&data, &[]);
    let mut c = client(&p).await;
    assert_eq!(stored(&mut c).await, 25, "every acknowledged episode survives kill -9");
    let resent = insert(&mut c, (0..25).map(|s| episode(1, s, 50)).collect(), Some(TOKEN)).await.unwrap();
    assert!(resent.iter().all(|&d| d), "after the restart every resend is a duplicate");
    assert_eq!(stored(&mut c).await, 25, "no duplicates after actors resend");
    std::fs::remove_dir_all(&data).ok();
}

#[tokio::test]
async fn a_byte_flipped_in_the_middle_of_the_log_loses_only_its_episode_and_says_which() {
    // 200 episodes acknowledged, replay stopped, one byte flipped in the payload of the 101st record.
    let data = temp_dir("replay-flip");
    let mut p = server(&data, &[]);
    let mut c = client(&p).await;
    for s in 0..200 {
        insert(&mut c, vec![episode(1, s, 50)], Some(TOKEN)).await.unwrap();
    }
    p.kill9();
    let log = data.join("episodes.log");
    let mut bytes = std::fs::read(&log).unwrap();
    let record = (bytes.len() - 12) / 200;
    bytes[12 + 100 * record + record / 2] ^= 0x08;
    std::fs::write(&log, &bytes).unwrap();
    let (p, metrics) = server_with_metrics(&data, &[]);
    let mut c = client(&p).await;
    let info = c.info(InfoRequest { actor_id: Some(1) }).await.unwrap().into_inner();
    assert_eq!((info.episodes, info.next_seq), (199, 200), "every other episode kept, the numbering too");
    assert_eq!((info.damaged_records, info.damaged_bytes), (1, record as u64));
    let damaged = (metric(&metrics, "hippo_replay_damaged_records"), metric(&metrics, "hippo_replay_damaged_bytes"));
    assert_eq!(damaged, (1.0, record as f64), "/metrics reports the damage as Info does");
    assert_eq!(info.damaged_keys.iter().map(|k| (k.actor_id, k.seq)).collect::<Vec<_>>(), vec![(1, 100)]);
    // The damaged bytes sit in a side file, and the log holds all the rest.
    let side: Vec<_> = std::fs::read_dir(&data)
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.file_name().unwrap().to_string_lossy().starts_with("episodes.log.damaged-"))
        .collect();
    assert_eq!(side.len(), 1, "{side:?}");
    assert_eq!(std::fs::read(&side[0]).unwrap(), bytes[12 + 100 * record..12 + 101 * record]);
    assert!(insert(&mut c, vec![episode(1, 101, 50)], Some(TOKEN)).await.unwrap()[0], "a later one is still stored");
    assert!(!insert(&mut c, vec![episode(1, 100, 50)], Some(TOKEN)).await.unwrap()[0], "the lost one is taken again");
    drop(p);
    // The audit names the acknowledged episode the damage took, apart from anything lost.
    let acks = data.join("acks-1.log");
    std::fs::write(&acks, (0..200).map(|s| format!("1 {s}\n")).collect::<String>()).unwrap();
    let out = std::process::Command::new(binary("replay", "hippo-replay"))
        .args(["audit", "--data-dir", data.to_str().unwrap(), "--json", "--acks", acks.to_str().unwrap()])
        .output()
        .unwrap();
    let audit: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(out.status.success(), "{audit}");
    assert_eq!((audit["lost"].as_array().unwrap().len(), audit["damaged_records"].as_u64()), (0, Some(1)), "{audit}");
    std::fs::remove_dir_all(&data).ok();
}

#[tokio::test]
async fn bad_input_is_refused_with_the_matching_status_and_nothing_is_stored() {
    let data = temp_dir("replay-bad");
    let (p, metrics) = server_with_metrics(&data, &["--max-message-bytes", "1048576"]);
    let mut c = client(&p).await;
    insert(&mut c, vec![episode(1, 0, 10)], Some(TOKEN)).await.unwrap();

    let expect = |r: Result<Vec<bool>, tonic::Status>, code: Code, words: &str| {
        let s = r.expect_err("must be refused");
        assert_eq!(s.code(), code, "{s:?}");
        assert!(s.message().contains(words), "{:?} should mention {words:?}", s.message());
    };
    expect(insert(&mut c, vec![episode(1, 1, 10)], None).await, Code::Unauthenticated, "token");
    expect(insert(&mut c, vec![episode(1, 1, 10)], Some("wrong")).await, Code::Unauthenticated, "token");
    let mut short = episode(1, 2, 10);
    short.observations.truncate(5);
    expect(insert(&mut c, vec![short], Some(TOKEN)).await, Code::InvalidArgument, "observations has 5 values");
    let mut nan = episode(1, 3, 10);
    nan.actions[2] = f32::NAN;
    expect(insert(&mut c, vec![nan], Some(TOKEN)).await, Code::InvalidArgument, "actions[2] = NaN is not finite");
    let mut both = episode(1, 4, 10);
    both.terminated = true;
    expect(insert(&mut c, vec![both], Some(TOKEN)).await, Code::InvalidArgument, "not both");
    let mut other_shape = episode(1, 5, 10);
    other_shape.obs_dim = 3;
    other_shape.observations = vec![0.0; 33];
    expect(insert(&mut c, vec![other_shape], Some(TOKEN)).await, Code::FailedPrecondition, "obs_dim 3");
    let empty = Episode { observations: vec![0.0; 2], actions: vec![], rewards: vec![], ..episode(1, 6, 1) };
    expect(insert(&mut c, vec![empty], Some(TOKEN)).await, Code::InvalidArgument, "no steps");
    // 2 MiB of observations against a 1 MiB limit.
    let huge = episode(1, 7, 200_000);
    let s = insert(&mut c, vec![huge], Some(TOKEN)).await.expect_err("oversized");
    assert!(matches!(s.code(), Code::ResourceExhausted | Code::OutOfRange | Code::InvalidArgument), "{s:?}");
    let bad_batch = c.sample(SampleRequest { batch: 0, timeout_ms: 10 }).await.expect_err("batch 0");
    assert_eq!(bad_batch.code(), Code::InvalidArgument);

    // A garbage byte stream on the socket does not take the server down.
    {
        use tokio::io::AsyncWriteExt;
        let mut raw = tokio::net::TcpStream::connect(&p.addr).await.unwrap();
        raw.write_all(b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n\xff\xff\xff\xff garbage \x00\x01\x02").await.unwrap();
        raw.write_all(&[0xAB; 4096]).await.unwrap();
    }
    assert_eq!(stored(&mut c).await, 1, "nothing refused was stored");
    let fresh = client(&p).await.info(InfoRequest::default()).await.unwrap().into_inner();
    assert_eq!(fresh.episodes, 1);
    // Each refusal counted by its reason: two token, four shape (a length, both ends, the shape, no
    // steps), one value, one size; and the first episode's resend stored once.
    assert!(insert(&mut c, vec![episode(1, 0, 10)], Some(TOKEN)).await.unwrap()[0]);
    let info = c.info(InfoRequest::default()).await.unwrap().into_inner();
    let counts = (info.refused_token, info.refused_shape, info.refused_values, info.refused_size);
    assert_eq!((counts, info.resends_stored_once), ((2, 4, 1, 1), 1), "{info:?}");
    // /metrics says the same, in Prometheus' text format.
    let by_reason = ["token", "shape", "values", "size"]
        .map(|r| metric(&metrics, &format!("hippo_replay_refused_episodes_total{{reason=\"{r}\"}}")));
    assert_eq!(by_reason, [2.0, 4.0, 1.0, 1.0]);
    assert_eq!(metric(&metrics, "hippo_replay_resends_stored_once_total"), 1.0);
    assert_eq!(metric(&metrics, "hippo_replay_episodes"), 1.0);
    std::fs::remove_dir_all(&data).ok();
}

#[tokio::test]
async fn sampling_waits_for_the_minimum_size_and_times_out_with_a_message() {
    let data = temp_dir("replay-gate");
    let p = server(&data, &["--min-episodes", "3"]);
    let mut c = client(&p).await;
    insert(&mut c, vec![episode(1, 0, 5), episode(1, 1, 5)], Some(TOKEN)).await.unwrap();
    let s = c.sample(SampleRequest { batch: 2, timeout_ms: 200 }).await.expect_err("gated");
    assert_eq!(s.code(), Code::DeadlineExceeded);
    assert!(s.message().contains("2 episodes stored, 3 needed"), "{}", s.message());
    // A waiting sampler is released by the insert that reaches the minimum.
    let mut sampler = c.clone();
    let waiting = tokio::spawn(async move { sampler.sample(SampleRequest { batch: 2, timeout_ms: 5000 }).await });
    tokio::time::sleep(std::time::Duration::from_millis(100)).await;
    insert(&mut c, vec![episode(1, 2, 5)], Some(TOKEN)).await.unwrap();
    let got = waiting.await.unwrap().expect("released by the insert").into_inner();
    assert_eq!(got.episodes.len(), 2);
    std::fs::remove_dir_all(&data).ok();
}

#[tokio::test]
async fn health_and_reflection_answer() {
    use tonic_health::pb::health_client::HealthClient;
    use tonic_health::pb::{HealthCheckRequest, health_check_response::ServingStatus};
    use tonic_reflection::pb::v1::ServerReflectionRequest;
    use tonic_reflection::pb::v1::server_reflection_client::ServerReflectionClient;
    use tonic_reflection::pb::v1::server_reflection_request::MessageRequest;
    use tonic_reflection::pb::v1::server_reflection_response::MessageResponse;

    let data = temp_dir("replay-health");
    let p = server(&data, &[]);
    let channel = Channel::from_shared(p.url()).unwrap().connect().await.unwrap();
    let mut health = HealthClient::new(channel.clone());
    let status = health.check(HealthCheckRequest { service: "hippo.v1.Replay".into() }).await.unwrap().into_inner();
    assert_eq!(status.status, ServingStatus::Serving as i32);
    let mut refl = ServerReflectionClient::new(channel);
    let req = ServerReflectionRequest {
        host: String::new(),
        message_request: Some(MessageRequest::ListServices(String::new())),
    };
    let mut resp = refl.server_reflection_info(tokio_stream::iter(vec![req])).await.unwrap().into_inner();
    let msg = resp.message().await.unwrap().unwrap();
    let Some(MessageResponse::ListServicesResponse(list)) = msg.message_response else { panic!("{msg:?}") };
    let names: Vec<String> = list.service.into_iter().map(|s| s.name).collect();
    assert!(names.iter().any(|n| n == "hippo.v1.Replay"), "{names:?}");
    assert!(names.iter().any(|n| n == "grpc.health.v1.Health"), "{names:?}");
    std::fs::remove_dir_all(&data).ok();
}

/// An actor's `Insert` stream of the episodes sent into `rx`, with the write token.
fn token_stream(rx: tokio::sync::mpsc::Receiver<Episode>) -> Request<tokio_stream::wrappers::ReceiverStream<Episode>> {
    let mut req = Request::new(tokio_stream::wrappers::ReceiverStream::new(rx));
    req.metadata_mut().insert("authorization", format!("Bearer {TOKEN}").parse().unwrap());
    req
}

#[tokio::test]
async fn the_samples_per_insert_ratio_holds_inserts_back_until_the_learner_samples() {
    let data = temp_dir("replay-spi");
    let p = server(&data, &["--min-episodes", "1", "--samples-per-insert", "1", "--spi-tolerance", "2"]);
    let mut c = client(&p).await;
    let (tx, rx) = tokio::sync::mpsc::channel(8);
    let req = token_stream(rx);
    for seq in 0..3 {
        tx.send(episode(5, seq, 10)).await.unwrap();
    }
    let mut acks = c.insert(req).await.unwrap().into_inner();
    // The first episode fills the minimum and the second fits the tolerance (2 inserted x 1 - 0 sampled
    // <= 2); the third would put the sampler 3 behind, so it waits.
    for seq in 0..2 {
        assert_eq!(acks.message().await.unwrap().unwrap().seq, seq);
    }
    let held = tokio::time::timeout(std::time::Duration::from_millis(700), acks.message()).await;
    assert!(held.is_err(), "the third insert should wait for the sampler, got {held:?}");
    assert_eq!(stored(&mut c).await, 2, "a held-back episode is not stored");
    // The learner samples one episode: the ratio lets the third in.
    c.sample(SampleRequest { batch: 1, timeout_ms: 1000 }).await.unwrap();
    let ack = tokio::time::timeout(std::time::Duration::from_secs(5), acks.message()).await;
    assert_eq!(ack.expect("released").unwrap().unwrap().seq, 2);
    assert_eq!(stored(&mut c).await, 3);
    drop(tx);
    std::fs::remove_dir_all(&data).ok();
}

#[tokio::test]
async fn in_steps_the_ratio_counts_each_episode_by_its_length() {
    // 0.1 sampled episodes per inserted step, 2 episodes' tolerance: what episodes of 10 and 30 steps owe
    // is 4 sampled episodes, so the third waits; counted in episodes (0.2 owed) it never would.
    let data = temp_dir("replay-spi-steps");
    let flags =
        ["--min-episodes", "1", "--samples-per-insert", "0.1", "--insert-unit", "steps", "--spi-tolerance", "2"];
    let p = server(&data, &flags);
    let mut c = client(&p).await;
    let (tx, rx) = tokio::sync::mpsc::channel(8);
    let req = token_stream(rx);
    for (seq, len) in [(0, 10), (1, 30), (2, 10)] {
        tx.send(episode(5, seq, len)).await.unwrap();
    }
    let mut acks = c.insert(req).await.unwrap().into_inner();
    for seq in 0..2 {
        assert_eq!(acks.message().await.unwrap().unwrap().seq, seq);
    }
    let held = tokio::time::timeout(std::time::Duration::from_millis(700), acks.message()).await;
    assert!(held.is_err(), "the third insert should wait for the sampler, got {held:?}");
    assert_eq!(stored(&mut c).await, 2, "a held-back episode is not stored");
    // One sample of one episode is not enough (3 owed > 2); a second makes it 2, within the tolerance.
    c.sample(SampleRequest { batch: 1, timeout_ms: 1000 }).await.unwrap();
    let still = tokio::time::timeout(std::time::Duration::from_millis(500), acks.message()).await;
    assert!(still.is_err(), "one sampled episode should not release it, got {still:?}");
    c.sample(SampleRequest { batch: 1, timeout_ms: 1000 }).await.unwrap();
    let ack = tokio::time::timeout(std::time::Duration::from_secs(5), acks.message()).await;
    assert_eq!(ack.expect("released").unwrap().unwrap().seq, 2);
    assert_eq!(stored(&mut c).await, 3);
    drop(tx);
    std::fs::remove_dir_all(&data).ok();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tls_serves_https_checked_against_the_ca_and_refuses_plain_text() {
    let dir = temp_dir("replay-tls");
    let (cert, key) = tests::self_signed_certificate(&dir, "DNS:localhost,IP:127.0.0.1");
    let data = dir.join("data");
    let p = server(&data, &["--tls-cert", cert.to_str().unwrap(), "--tls-key", key.to_str().unwrap(), "--no-ipc"]);
    let url = format!("https://{}", p.addr);
    let channel = net::endpoint(&url, Some(&cert)).unwrap().connect().await.expect("TLS handshake");
    let mut c = ReplayClient::new(channel);
    // An actor's stream: episodes go in, each acknowledgement comes back while the stream stays open.
    let (tx, rx) = tokio::sync::mpsc::channel(4);
    let req = token_stream(rx);
    tx.send(episode(1, 0, 5)).await.unwrap();
    let mut acks = c.insert(req).await.unwrap().into_inner();
    let ack = tokio::time::timeout(std::time::Duration::from_secs(5), acks.message()).await;
    assert_eq!(ack.expect("an acknowledgement over TLS").unwrap().unwrap().seq, 0);
    assert_eq!(stored(&mut c).await, 1);
    drop(tx);
    // Plain text to the TLS port gets nowhere; an https URL without a CA is refused before connecting.
    let plain = async { ReplayClient::connect(p.url()).await.ok()?.info(InfoRequest::default()).await.ok() };
    let plain = tokio::time::timeout(std::time::Duration::from_secs(3), plain).await.ok().flatten();
    assert!(plain.is_none(), "a plain-text client must not be served");
    let err = net::endpoint(&url, None).unwrap_err();
    assert!(err.contains("CA certificate"), "{err}");
    // The health probe speaks TLS too.
    let probe = std::process::Command::new(binary("replay", "hippo-health"))
        .args([&url, "--tls-ca", cert.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(probe.status.success(), "hippo-health over TLS: {}", String::from_utf8_lossy(&probe.stderr));
    drop(p);
    std::fs::remove_dir_all(&dir).ok();
}
