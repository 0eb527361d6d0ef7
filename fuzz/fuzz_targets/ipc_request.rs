//! The replay server's iceoryx2 ingest (`ReplayService::answer_ipc`): the input is split
//! (`hippo_fuzz::split`) into the payloads of requests that arrived together, each read by
//! `net::ipc::decode_request` as the server loop reads it (an unreadable one is left out, as the loop
//! refuses it whole), and their episodes answered by a replay server with a token, its log in a fresh
//! folder. Checks: every episode gets an answer, and a request's answers survive their encoding; every
//! episode answered stored or duplicate is in the log when it is recovered, and nothing else is.
#![no_main]

use std::collections::BTreeSet;
use std::path::PathBuf;
use std::sync::LazyLock;

use libfuzzer_sys::fuzz_target;
use net::ipc::{Answer, decode_answers, decode_request, encode_answers};
use replay::EpisodeBuffer;
use replay::log::EpisodeLog;
use replay::server::{ReplayConfig, ReplayService};

static DIR: LazyLock<PathBuf> = LazyLock::new(|| hippo_fuzz::scratch("ipc-request"));

pub const TOKEN: &str = "fuzz-token";

fuzz_target!(|data: &[u8]| {
    let dir = &*DIR;
    let _ = std::fs::remove_file(dir.join("episodes.log"));
    let config =
        ReplayConfig { data_dir: dir.clone(), token: Some(TOKEN.into()), ipc: false, ..ReplayConfig::default() };
    let service = ReplayService::open(config).expect("opening replay on an empty folder");
    let payloads = hippo_fuzz::split(data);
    let requests: Vec<(&[u8], &[u8])> = payloads
        .iter()
        .filter_map(|p| decode_request(p))
        .flat_map(|(token, episodes)| episodes.into_iter().map(move |e| (token, e)))
        .collect();
    let answers = service.answer_ipc(&requests);
    drop(service);
    assert_eq!(answers.len(), requests.len(), "one answer per episode (no rate limiter here)");
    let bytes = encode_answers(&answers);
    assert_eq!(decode_answers(&bytes).as_ref(), Some(&answers));
    let mut acknowledged = BTreeSet::new();
    for (answer, actor_id, seq) in &answers {
        match answer {
            Answer::Stored | Answer::Duplicate => {
                acknowledged.insert((*actor_id, *seq));
            }
            Answer::Retry(m) => panic!("a retry with the disk healthy and no limiter: {m}"),
            Answer::HeldBack => panic!("held back with no limiter"),
            Answer::Refused(_) => {}
        }
    }
    let mut buffer = EpisodeBuffer::new(1_000_000);
    EpisodeLog::open(dir, &mut buffer).expect("the log replay wrote opens");
    let stored: BTreeSet<_> = buffer.iter().map(|e| (e.actor_id, e.seq)).collect();
    assert_eq!(stored, acknowledged, "the log holds exactly the acknowledged episodes");
});
