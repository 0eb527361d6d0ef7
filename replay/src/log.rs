//! The replay server's durability: an append-only episode log.
//!
//! File `episodes.log` in the data directory: the 8 bytes `HIPPOLOG`, a `u32` version, then records of
//! `u32 length | u32 CRC32C(payload) | payload`, the payload being [`Episode::encode`]'s bytes, all
//! little-endian.
//!
//! **Fsync policy.** An episode is appended and the file fsynced *before* its acknowledgement is sent:
//! what was acknowledged survives `kill -9` and power loss (to the extent the disk honours fsync).
//! **Recovery.** On start the log is read front to back; a torn or corrupt tail (a crash mid-append, never
//! acknowledged) is cut off at the last good record. **Compaction.** Evicted episodes stay in the log until
//! it is more than twice the live data (plus 1 MiB); then the live episodes are written to a new file,
//! fsynced, and renamed over the old one (the directory fsynced too), so a crash leaves one or the other.

use std::fs::{self, File, OpenOptions};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use crate::{Episode, EpisodeBuffer};

const MAGIC: &[u8; 8] = b"HIPPOLOG";
const VERSION: u32 = 1;
const HEADER: u64 = 12;
const FILE: &str = "episodes.log";

#[derive(Debug)]
pub struct EpisodeLog {
    dir: PathBuf,
    file: File,
    /// Bytes in the file.
    len: u64,
}

/// What recovery found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Recovery {
    pub records: usize,
    /// Bytes cut off the end (a torn append).
    pub discarded_bytes: u64,
}

impl EpisodeLog {
    /// Opens (or creates) the log in `dir`, replays it into `buffer`, and cuts off a torn tail.
    pub fn open(dir: &Path, buffer: &mut EpisodeBuffer) -> std::io::Result<(Self, Recovery)> {
        fs::create_dir_all(dir)?;
        let path = dir.join(FILE);
        let mut file = OpenOptions::new().read(true).write(true).create(true).truncate(false).open(&path)?;
        let mut bytes = Vec::new();
        file.read_to_end(&mut bytes)?;
        if bytes.is_empty() {
            file.write_all(MAGIC)?;
            file.write_all(&VERSION.to_le_bytes())?;
            file.sync_all()?;
            sync_dir(dir)?;
            return Ok((
                EpisodeLog { dir: dir.to_owned(), file, len: HEADER },
                Recovery { records: 0, discarded_bytes: 0 },
            ));
        }
        if bytes.len() < HEADER as usize || &bytes[..8] != MAGIC || bytes[8..12] != VERSION.to_le_bytes() {
            return Err(std::io::Error::new(
                std::io::ErrorKind::InvalidData,
                format!("{} is not a hippo episode log (version {VERSION})", path.display()),
            ));
        }
        let mut pos = HEADER as usize;
        let mut records = 0;
        while let Some((episode, used)) = read_record(&bytes[pos..]) {
            // Duplicates and evictions replay exactly as they happened.
            let _ = buffer.insert(episode);
            pos += used;
            records += 1;
        }
        let discarded_bytes = (bytes.len() - pos) as u64;
        if discarded_bytes > 0 {
            file.set_len(pos as u64)?;
            file.sync_all()?;
        }
        file.seek(SeekFrom::End(0))?;
        Ok((EpisodeLog { dir: dir.to_owned(), file, len: pos as u64 }, Recovery { records, discarded_bytes }))
    }

    /// Appends `episode` and (with `sync`) fsyncs: when this returns `Ok`, the episode is durable.
    pub fn append(&mut self, episode: &Episode, sync: bool) -> std::io::Result<()> {
        self.append_all(&[episode], sync)
    }

    /// Appends `episodes` in one write and (with `sync`) one fsync — a group commit: when this returns
    /// `Ok`, all of them are durable; on an error none of them is in the log.
    pub fn append_all(&mut self, episodes: &[&Episode], sync: bool) -> std::io::Result<()> {
        let mut rec = Vec::with_capacity(episodes.iter().map(|e| 8 + encoded_len(e) as usize).sum());
        let mut payload = Vec::new();
        for episode in episodes {
            payload.clear();
            episode.encode(&mut payload);
            rec.extend_from_slice(&(payload.len() as u32).to_le_bytes());
            rec.extend_from_slice(&crc32c(&payload).to_le_bytes());
            rec.extend_from_slice(&payload);
        }
        let written = self.file.write_all(&rec).and_then(|()| if sync { self.file.sync_data() } else { Ok(()) });
        if let Err(e) = written {
            // Leave no partial record behind for the next append to follow.
            let _ = self.file.set_len(self.len);
            let _ = self.file.seek(SeekFrom::Start(self.len));
            return Err(e);
        }
        self.len += rec.len() as u64;
        Ok(())
    }

    pub fn len_bytes(&self) -> u64 {
        self.len
    }

    /// Rewrites the log with just `buffer`'s episodes when it has grown past twice their size (+1 MiB).
    /// Returns whether it compacted.
    pub fn maybe_compact(&mut self, buffer: &EpisodeBuffer) -> std::io::Result<bool> {
        let live: u64 = buffer.iter().map(|e| 8 + encoded_len(e)).sum();
        if self.len <= 2 * live + (1 << 20) {
            return Ok(false);
        }
        let tmp = self.dir.join(format!("{FILE}.compact"));
        let mut out = File::create(&tmp)?;
        let mut bytes = Vec::with_capacity(live as usize + HEADER as usize);
        bytes.extend_from_slice(MAGIC);
        bytes.extend_from_slice(&VERSION.to_le_bytes());
        for e in buffer.iter() {
            let mut payload = Vec::new();
            e.encode(&mut payload);
            bytes.extend_from_slice(&(payload.len() as u32).to_le_bytes());
            bytes.extend_from_slice(&crc32c(&payload).to_le_bytes());
            bytes.extend_from_slice(&payload);
        }
        out.write_all(&bytes)?;
        out.sync_all()?;
        fs::rename(&tmp, self.dir.join(FILE))?;
        sync_dir(&self.dir)?;
        self.file = OpenOptions::new().read(true).write(true).open(self.dir.join(FILE))?;
        self.file.seek(SeekFrom::End(0))?;
        self.len = bytes.len() as u64;
        Ok(true)
    }
}

fn encoded_len(e: &Episode) -> u64 {
    (6 * 8 + 1 + 4 * (e.observations.len() + e.actions.len() + e.rewards.len())) as u64
}

/// One record from the front of `bytes`, or `None` at the end or at a torn/corrupt record.
fn read_record(bytes: &[u8]) -> Option<(Episode, usize)> {
    let len = u32::from_le_bytes(bytes.get(..4)?.try_into().ok()?) as usize;
    let crc = u32::from_le_bytes(bytes.get(4..8)?.try_into().ok()?);
    let payload = bytes.get(8..8 + len)?;
    if crc32c(payload) != crc {
        return None;
    }
    let (episode, used) = Episode::decode(payload).ok()?;
    (used == len).then_some((episode, 8 + len))
}

fn sync_dir(dir: &Path) -> std::io::Result<()> {
    File::open(dir)?.sync_all()
}

/// CRC32C (Castagnoli), table-driven.
pub fn crc32c(data: &[u8]) -> u32 {
    static TABLE: std::sync::LazyLock<[u32; 256]> = std::sync::LazyLock::new(|| {
        let mut t = [0u32; 256];
        for (i, slot) in t.iter_mut().enumerate() {
            let mut c = i as u32;
            for _ in 0..8 {
                c = if c & 1 != 0 { (c >> 1) ^ 0x82F6_3B78 } else { c >> 1 };
            }
            *slot = c;
        }
        t
    });
    let mut crc = !0u32;
    for &b in data {
        crc = TABLE[((crc ^ u32::from(b)) & 0xFF) as usize] ^ (crc >> 8);
    }
    !crc
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tests::episode;

    fn dir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("hippo-log-{name}-{}", std::process::id()));
        let _ = fs::remove_dir_all(&d);
        d
    }

    #[test]
    fn crc32c_check_value() {
        assert_eq!(crc32c(b"123456789"), 0xE306_9283);
    }

    #[test]
    fn appended_episodes_come_back_and_a_torn_tail_is_cut() {
        let d = dir("torn");
        let mut b = EpisodeBuffer::new(1000);
        let (mut log, rec) = EpisodeLog::open(&d, &mut b).unwrap();
        assert_eq!(rec.records, 0);
        for seq in 0..3 {
            log.append(&episode(1, seq, 5), true).unwrap();
        }
        let good = log.len_bytes();
        drop(log);
        // A crash in the middle of a fourth append.
        let mut f = OpenOptions::new().append(true).open(d.join(FILE)).unwrap();
        f.write_all(&[42, 0, 0, 0, 1, 2]).unwrap();
        drop(f);
        let mut b = EpisodeBuffer::new(1000);
        let (log, rec) = EpisodeLog::open(&d, &mut b).unwrap();
        assert_eq!(rec, Recovery { records: 3, discarded_bytes: 6 });
        assert_eq!(log.len_bytes(), good);
        assert_eq!(b.len(), 3);
        assert!(b.contains(1, 2));
        fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn compaction_keeps_exactly_the_live_episodes() {
        let d = dir("compact");
        let mut b = EpisodeBuffer::new(60);
        let (mut log, _) = EpisodeLog::open(&d, &mut b).unwrap();
        for seq in 0..2000 {
            let e = episode(2, seq, 30);
            log.append(&e, false).unwrap();
            b.insert(e).unwrap();
        }
        assert!(log.maybe_compact(&b).unwrap());
        assert!(!log.maybe_compact(&b).unwrap());
        log.append(&episode(2, 5000, 30), true).unwrap();
        drop(log);
        let mut again = EpisodeBuffer::new(60);
        let (_, rec) = EpisodeLog::open(&d, &mut again).unwrap();
        assert_eq!(rec.records, 3);
        assert_eq!(again.len(), 2);
        assert!(again.contains(2, 1999) && again.contains(2, 5000));
        fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn a_foreign_file_is_refused() {
        let d = dir("foreign");
        fs::create_dir_all(&d).unwrap();
        fs::write(d.join(FILE), b"not a log at all").unwrap();
        let err = EpisodeLog::open(&d, &mut EpisodeBuffer::new(10)).unwrap_err();
        assert!(err.to_string().contains("not a hippo episode log"), "{err}");
        fs::remove_dir_all(&d).unwrap();
    }
}
