//! The replay server's recovery of its episode log (`replay::log::EpisodeLog::open`): the input is
//! written as `episodes.log` into an empty folder and opened. The first byte picks how: odd, the
//! records' sync markers and checksums are set right first (version 3's frames), so that the parsing
//! behind the checksums is reached; even, the bytes are written as they are. Checks: a log that opens
//! takes the next append and opens again with that episode, every episode recovered before, no bytes cut
//! and no damage found; a log that is refused is left exactly as it was.
#![no_main]

use std::path::PathBuf;
use std::sync::LazyLock;

use contract::Episode;
use libfuzzer_sys::fuzz_target;
use replay::EpisodeBuffer;
use replay::log::EpisodeLog;

static DIR: LazyLock<PathBuf> = LazyLock::new(|| hippo_fuzz::scratch("replay-log"));

/// Sets each whole record's sync marker and checksums right (`u32 sync | u32 length | u32 crc | u64
/// actor_id | u64 seq | u32 header crc | payload` after the 12-byte header).
fn fix_checksums(bytes: &mut [u8]) {
    const SYNC: [u8; 4] = [0xE7, 0x1C, 0xA5, 0x3B];
    let mut pos = 12;
    while pos + 32 <= bytes.len() {
        let len = u32::from_le_bytes(bytes[pos + 4..pos + 8].try_into().unwrap()) as usize;
        let Some(end) = (pos + 32).checked_add(len).filter(|&e| e <= bytes.len()) else { break };
        bytes[pos..pos + 4].copy_from_slice(&SYNC);
        let crc = crc32c::crc32c(&bytes[pos + 32..end]);
        bytes[pos + 8..pos + 12].copy_from_slice(&crc.to_le_bytes());
        let header = crc32c::crc32c(&bytes[pos..pos + 28]);
        bytes[pos + 28..pos + 32].copy_from_slice(&header.to_le_bytes());
        pos = end;
    }
}

fuzz_target!(|data: &[u8]| {
    let Some((&mode, rest)) = data.split_first() else { return };
    let mut bytes = rest.to_vec();
    if mode & 1 == 1 {
        fix_checksums(&mut bytes);
    }
    let dir = &*DIR;
    let file = dir.join("episodes.log");
    // The last input's files: its log, an unfinished compaction's copy, the side files of its damage.
    for entry in std::fs::read_dir(dir).expect("listing the scratch folder").flatten() {
        let _ = std::fs::remove_file(entry.path());
    }
    std::fs::write(&file, &bytes).expect("writing the log");
    let mut buffer = EpisodeBuffer::new(5_000);
    match EpisodeLog::open(dir, &mut buffer) {
        Err(_) => {
            let after = std::fs::read(&file).expect("reading the log back");
            assert!(after == bytes, "a refused log is left as it was");
        }
        Ok((mut log, recovery)) => {
            assert!(recovery.records as u64 <= bytes.len() as u64 / 9, "more records than bytes allow");
            // Of the shape the buffer holds, as the server checks before it appends.
            let (obs_dim, act_dim) = buffer.iter().next().map_or((2, 1), |e| (e.obs_dim, e.act_dim));
            let next = Episode {
                actor_id: u64::MAX,
                seq: 0,
                policy_version: 0,
                obs_dim,
                act_dim,
                observations: vec![0.5; 2 * obs_dim],
                actions: vec![1.0; act_dim],
                rewards: vec![-1.0],
                terminated: true,
                truncated: false,
            };
            log.append(&next, true).expect("the next append after recovery");
            drop(log);
            let mut again = EpisodeBuffer::new(5_000);
            let (_, second) = EpisodeLog::open(dir, &mut again).expect("a recovered log opens again");
            assert_eq!(second.discarded_bytes, 0, "nothing to cut the second time");
            assert!(second.damage.is_empty(), "no damage the second time: {:?}", second.damage);
            let _ = buffer.insert(next.clone());
            let ours: Vec<_> = buffer.iter().map(|e| (e.actor_id, e.seq)).collect();
            let theirs: Vec<_> = again.iter().map(|e| (e.actor_id, e.seq)).collect();
            assert_eq!(ours, theirs, "the reopened log holds what the first recovery held, and the append");
            assert!(again.contains(u64::MAX, 0));
        }
    }
});
