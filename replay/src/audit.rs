//! Checks a replay log against the actors' own records of what was acknowledged (`hippo-actor run
//! --ack-log`): every acknowledged `(actor_id, seq)` must be in the log or have been evicted by the FIFO,
//! and no episode may be in the log twice. `hippo-replay audit` prints the result.
//!
//! Eviction: the log keeps evicted episodes until it is compacted, so before a first compaction every
//! acknowledged episode is in it. After one, an acknowledged episode that is missing counts as evicted
//! only if the FIFO could have dropped it: an actor's episodes are stored in its sequence order, so an
//! evicted one is older than every episode of that actor still kept, and the compaction's marks show the
//! actor's numbering got past it. A missing episode newer than a kept one of the same actor is lost.
//!
//! Damage: an acknowledged episode whose key is readable in damaged bytes (in the log, or in the side
//! files that replay's recovery moved them to) is reported apart, as lost to that damage: the bytes that
//! held it are known, and nothing else was lost with them.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use crate::log::Contents;

/// The audit's findings.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct Audit {
    /// Distinct `(actor_id, seq)` the actors recorded as acknowledged.
    pub acknowledged: usize,
    /// Actors among them.
    pub actors: usize,
    /// Episode records in the log, and distinct keys among them.
    pub logged_records: usize,
    pub logged_episodes: usize,
    /// Acknowledged and in the log.
    pub acknowledged_logged: usize,
    /// Acknowledged, not in the log, and consistent with FIFO eviction before a compaction.
    pub evicted: usize,
    /// Acknowledged and neither in the log nor evicted: the promise broken.
    pub lost: Vec<(u64, u64)>,
    /// Keys written to the log more than once, with their count.
    pub duplicates: Vec<(u64, u64, usize)>,
    /// The log was compacted.
    pub compacted: bool,
    /// Spans of damaged bytes found (in the log and in its side files), their records and bytes.
    pub damaged_spans: usize,
    pub damaged_records: usize,
    pub damaged_bytes: u64,
    /// Acknowledged, not in the log, and readable in damaged bytes: lost to that damage, each reported.
    pub lost_to_damage: Vec<(u64, u64)>,
}

impl Audit {
    /// Nothing acknowledged is lost, but for what damaged bytes held, and nothing is stored twice.
    pub fn clean(&self) -> bool {
        self.lost.is_empty() && self.duplicates.is_empty()
    }
}

/// Audits `log` against the acknowledged keys `acked`.
pub fn audit(log: &Contents, acked: &BTreeSet<(u64, u64)>) -> Audit {
    let mut counts: BTreeMap<(u64, u64), usize> = BTreeMap::new();
    for key in &log.episodes {
        *counts.entry(*key).or_insert(0) += 1;
    }
    // Per actor, the oldest sequence number still in the log.
    let mut oldest_kept: BTreeMap<u64, u64> = BTreeMap::new();
    for &(actor, seq) in counts.keys() {
        oldest_kept.entry(actor).or_insert(seq);
    }
    let mut a = Audit {
        acknowledged: acked.len(),
        actors: acked.iter().map(|(actor, _)| actor).collect::<BTreeSet<_>>().len(),
        logged_records: log.episodes.len(),
        logged_episodes: counts.len(),
        compacted: log.compacted,
        duplicates: counts.iter().filter(|(_, n)| **n > 1).map(|(&(actor, seq), &n)| (actor, seq, n)).collect(),
        ..Audit::default()
    };
    let damage: Vec<_> = log.damage.iter().chain(&log.saved_damage).collect();
    a.damaged_spans = damage.len();
    a.damaged_records = damage.iter().map(|d| d.records).sum();
    a.damaged_bytes = damage.iter().map(|d| d.bytes).sum();
    let damaged_keys: BTreeSet<(u64, u64)> = damage.iter().flat_map(|d| d.keys.iter().copied()).collect();
    for &(actor, seq) in acked {
        if counts.contains_key(&(actor, seq)) {
            a.acknowledged_logged += 1;
        } else if damaged_keys.contains(&(actor, seq)) {
            a.lost_to_damage.push((actor, seq));
        } else if log.compacted
            && oldest_kept.get(&actor).is_none_or(|&oldest| seq < oldest)
            && log.marks.get(&actor).is_some_and(|&next| seq < next)
        {
            a.evicted += 1;
        } else {
            a.lost.push((actor, seq));
        }
    }
    a
}

/// Reads ack logs (lines `actor_id seq`): each path a file, or a directory whose `*.log` files are read.
pub fn read_acks(paths: &[impl AsRef<Path>]) -> Result<BTreeSet<(u64, u64)>, String> {
    let mut files = Vec::new();
    for path in paths {
        let path = path.as_ref();
        if path.is_dir() {
            let entries = std::fs::read_dir(path).map_err(|e| format!("cannot list {}: {e}", path.display()))?;
            for entry in entries {
                let p = entry.map_err(|e| format!("cannot list {}: {e}", path.display()))?.path();
                if p.extension().is_some_and(|x| x == "log") {
                    files.push(p);
                }
            }
        } else {
            files.push(path.to_owned());
        }
    }
    files.sort();
    let mut acked = BTreeSet::new();
    for file in &files {
        let text = std::fs::read_to_string(file).map_err(|e| format!("cannot read {}: {e}", file.display()))?;
        // The last line may be cut short by a crash mid-write; it never finished, so it promises nothing.
        let whole = text.rfind('\n').map_or("", |end| &text[..end]);
        for (i, line) in whole.lines().enumerate() {
            let mut words = line.split_ascii_whitespace().map(str::parse::<u64>);
            match (words.next(), words.next(), words.next()) {
                (Some(Ok(actor)), Some(Ok(seq)), None) => {
                    acked.insert((actor, seq));
                }
                _ => return Err(format!("{}:{}: expected `actor_id seq`, got {line:?}", file.display(), i + 1)),
            }
        }
    }
    Ok(acked)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn contents(episodes: &[(u64, u64)], marks: &[(u64, u64)]) -> Contents {
        Contents {
            episodes: episodes.to_vec(),
            marks: marks.iter().copied().collect(),
            compacted: !marks.is_empty(),
            ..Contents::default()
        }
    }

    fn keys(k: &[(u64, u64)]) -> BTreeSet<(u64, u64)> {
        k.iter().copied().collect()
    }

    #[test]
    fn everything_acknowledged_in_the_log_once_is_clean() {
        let a = audit(&contents(&[(1, 0), (2, 0), (1, 1)], &[]), &keys(&[(1, 0), (1, 1), (2, 0)]));
        assert!(a.clean());
        assert_eq!((a.acknowledged, a.actors, a.acknowledged_logged, a.logged_episodes), (3, 2, 3, 3));
    }

    #[test]
    fn a_missing_acknowledged_episode_is_lost_unless_a_compaction_could_have_evicted_it() {
        // Uncompacted: every evicted episode is still in the log, so a missing one is lost.
        let a = audit(&contents(&[(1, 1)], &[]), &keys(&[(1, 0), (1, 1)]));
        assert_eq!(a.lost, vec![(1, 0)]);
        // Compacted, older than the actor's oldest kept episode and below its mark: evicted.
        let a = audit(&contents(&[(1, 5)], &[(1, 6)]), &keys(&[(1, 4), (1, 5)]));
        assert_eq!((a.evicted, a.lost.len()), (1, 0));
        // Compacted, but newer than a kept episode of the same actor: the FIFO cannot have dropped it.
        let a = audit(&contents(&[(1, 5)], &[(1, 8)]), &keys(&[(1, 5), (1, 7)]));
        assert_eq!(a.lost, vec![(1, 7)]);
        // Compacted, every episode of the actor gone: evicted only below the actor's mark.
        let a = audit(&contents(&[], &[(3, 2)]), &keys(&[(3, 1), (3, 2)]));
        assert_eq!((a.evicted, a.lost.clone()), (1, vec![(3, 2)]));
    }

    #[test]
    fn an_acknowledged_episode_readable_in_damaged_bytes_is_lost_to_them_and_reported_apart() {
        let mut log = contents(&[(1, 0), (1, 2)], &[]);
        log.saved_damage.push(crate::log::Damage {
            offset: 40,
            bytes: 90,
            records: 1,
            keys: vec![(1, 1)],
            saved_to: None,
        });
        let a = audit(&log, &keys(&[(1, 0), (1, 1), (1, 2)]));
        assert_eq!((a.lost_to_damage.clone(), a.lost.clone()), (vec![(1, 1)], vec![]));
        assert_eq!((a.damaged_spans, a.damaged_records, a.damaged_bytes), (1, 1, 90));
        assert!(a.clean());
        // Missing and in no damaged bytes: lost.
        let a = audit(&log, &keys(&[(1, 3), (1, 2)]));
        assert_eq!(a.lost, vec![(1, 3)]);
    }

    #[test]
    fn an_episode_logged_twice_is_a_duplicate() {
        let a = audit(&contents(&[(1, 0), (1, 0)], &[]), &keys(&[(1, 0)]));
        assert_eq!(a.duplicates, vec![(1, 0, 2)]);
        assert!(!a.clean());
    }

    #[test]
    fn ack_logs_are_read_from_files_and_folders_and_a_cut_last_line_is_ignored() {
        let d = std::env::temp_dir().join(format!("hippo-acks-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        std::fs::write(d.join("acks-1.log"), "1 0\n1 1\n1 2").unwrap();
        std::fs::write(d.join("acks-2.log"), "2 0\n2 0\n").unwrap();
        std::fs::write(d.join("notes.txt"), "not an ack log").unwrap();
        assert_eq!(read_acks(&[&d]).unwrap(), keys(&[(1, 0), (1, 1), (2, 0)]));
        std::fs::write(d.join("acks-3.log"), "3 x\n").unwrap();
        let err = read_acks(&[&d]).unwrap_err();
        assert!(err.contains("acks-3.log:1") && err.contains("actor_id seq"), "{err}");
        std::fs::remove_dir_all(&d).unwrap();
    }
}
