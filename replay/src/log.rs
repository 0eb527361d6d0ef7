//! The replay server's durability: an append-only episode log.
//!
//! File `episodes.log` in the data directory: the 8 bytes `HIPPOLOG`, a `u32` version, then records of
//! `u32 length | u32 CRC32C(payload) | payload`, all little-endian. In version 2 a payload is a kind byte
//! and its body: `0` and [`Episode::encode`]'s bytes, or `1` and the **sequence marks**, `u32 n` then `n`
//! pairs `u64 actor_id | u64 next_seq`. Version 1 (episodes only, no kind byte) is still read, and
//! rewritten as version 2 when it is opened.
//!
//! **Fsync policy.** An episode is appended and the file fsynced *before* its acknowledgement is sent:
//! what was acknowledged survives `kill -9` and power loss (to the extent the disk honours fsync).
//! **Recovery.** On start the log is read front to back; a torn or corrupt tail (a crash mid-append, never
//! acknowledged) is cut off at the last good record, and a header cut short (a crash while the log was
//! created) starts an empty log. The tests cut a log at every byte and a compaction's copy at every byte. Every actor's next sequence number is recovered
//! from all the episodes read and the marks, also for actors whose episodes were all evicted since.
//! **Compaction.** Evicted episodes stay in the log until they outweigh the live data (plus 1 MiB), or
//! until the disk's free space falls below what a copy of the live data needs plus a quarter of it and 1
//! MiB of headroom (with at least [`MIN_RECLAIM`] evicted bytes to win back); then the sequence marks
//! and the live episodes are written to a new file, fsynced, and renamed over the old one (the directory
//! fsynced too), so a crash leaves one or the other. The free-space rule is what lets a disk that holds
//! less than three times the live data run for ever: without it the log grows until the disk is full,
//! and the copy that would shrink it has no room left. A copy that fails (the disk filled meanwhile) is
//! deleted at once, so it holds no space that appends need; a copy that cannot fit is not begun.

use std::collections::BTreeMap;
use std::fs::{self, File, OpenOptions};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use crate::{Episode, EpisodeBuffer};

const MAGIC: &[u8; 8] = b"HIPPOLOG";
const VERSION: u32 = 2;
/// The first version: every payload an episode, with no kind byte.
const VERSION_1: u32 = 1;
const KIND_EPISODE: u8 = 0;
const KIND_MARKS: u8 = 1;
const HEADER: u64 = 12;
const FILE: &str = "episodes.log";
/// Evicted bytes below which a low disk is not worth a rewrite of the live data.
pub const MIN_RECLAIM: u64 = 1 << 20;

#[derive(Debug)]
pub struct EpisodeLog {
    dir: PathBuf,
    file: File,
    /// Bytes in the file.
    len: u64,
}

/// What recovery found.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Recovery {
    /// Records read: episodes and sequence marks.
    pub records: usize,
    /// Bytes cut off the end (a torn append).
    pub discarded_bytes: u64,
    /// Per actor id, one past the highest sequence number it ever stored (evicted episodes included).
    pub next_seq: BTreeMap<u64, u64>,
    /// A version-1 log was rewritten in the current format.
    pub upgraded: bool,
}

/// One record of the log.
enum Record {
    Episode(Episode),
    Marks(Vec<(u64, u64)>),
}

impl EpisodeLog {
    /// Opens (or creates) the log in `dir`, replays it into `buffer`, and cuts off a torn tail. A version-1
    /// log is rewritten in the current format (older binaries then refuse it). A record that passes its
    /// checksum but does not parse is refused, the file left as it was.
    pub fn open(dir: &Path, buffer: &mut EpisodeBuffer) -> std::io::Result<(Self, Recovery)> {
        fs::create_dir_all(dir)?;
        // A rewrite that a crash interrupted leaves its unfinished copy; nothing reads it.
        let _ = fs::remove_file(dir.join(format!("{FILE}.compact")));
        let path = dir.join(FILE);
        let mut file = OpenOptions::new().read(true).write(true).create(true).truncate(false).open(&path)?;
        let mut bytes = Vec::new();
        file.read_to_end(&mut bytes)?;
        // Empty, or a header that a crash cut short while the log was being created: no record was ever
        // written, so the log starts afresh.
        if bytes.len() < HEADER as usize && header(VERSION).starts_with(&bytes) {
            file.set_len(0)?;
            file.seek(SeekFrom::Start(0))?;
            file.write_all(&header(VERSION))?;
            file.sync_all()?;
            sync_dir(dir)?;
            return Ok((EpisodeLog { dir: dir.to_owned(), file, len: HEADER }, Recovery::default()));
        }
        let version = version_of(&bytes, &path)?;
        let mut pos = HEADER as usize;
        let mut recovery = Recovery::default();
        let damaged = |pos: usize, what: String| damaged(&path, pos, &what);
        while let Some((record, used)) = read_record(&bytes[pos..], version).map_err(|e| damaged(pos, e))? {
            match record {
                Record::Episode(episode) => {
                    mark(&mut recovery.next_seq, episode.actor_id, episode.seq.saturating_add(1));
                    // Duplicates and evictions replay exactly as they happened.
                    let _ = buffer.insert(episode);
                }
                Record::Marks(marks) => {
                    for (actor_id, next) in marks {
                        mark(&mut recovery.next_seq, actor_id, next);
                    }
                }
            }
            pos += used;
            recovery.records += 1;
        }
        recovery.discarded_bytes = (bytes.len() - pos) as u64;
        if recovery.discarded_bytes > 0 {
            file.set_len(pos as u64)?;
            file.sync_all()?;
        }
        file.seek(SeekFrom::End(0))?;
        let mut log = EpisodeLog { dir: dir.to_owned(), file, len: pos as u64 };
        if version == VERSION_1 {
            log.rewrite(buffer, &recovery.next_seq)?;
            recovery.upgraded = true;
        }
        Ok((log, recovery))
    }

    /// Appends `episode` and (with `sync`) fsyncs: when this returns `Ok`, the episode is durable.
    pub fn append(&mut self, episode: &Episode, sync: bool) -> std::io::Result<()> {
        self.append_all(&[episode], sync)
    }

    /// Appends `episodes` in one write and (with `sync`) one fsync — a group commit: when this returns
    /// `Ok`, all of them are durable; on an error none of them is in the log.
    pub fn append_all(&mut self, episodes: &[&Episode], sync: bool) -> std::io::Result<()> {
        let mut rec = Vec::with_capacity(episodes.iter().map(|e| 9 + e.encoded_len()).sum());
        let mut payload = Vec::new();
        for episode in episodes {
            push_episode(&mut rec, &mut payload, episode);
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

    /// Rewrites the log with `next_seq`'s marks and just `buffer`'s episodes when [`compaction_due`] says
    /// so for the disk's free space now. Returns what it found, and did.
    pub fn maybe_compact(
        &mut self,
        buffer: &EpisodeBuffer,
        next_seq: &BTreeMap<u64, u64>,
    ) -> std::io::Result<Compaction> {
        let live: u64 =
            buffer.iter().map(|e| 9 + e.encoded_len() as u64).sum::<u64>() + HEADER + 13 + 16 * next_seq.len() as u64;
        // The free space is asked only where it can matter: with enough evicted bytes to win back.
        let free = if self.len >= live + MIN_RECLAIM { Some(available_bytes(&self.file)?) } else { None };
        let due = compaction_due(self.len, live, free);
        if due == Compaction::Done {
            self.rewrite(buffer, next_seq)?;
        }
        Ok(due)
    }

    /// Writes the marks and `buffer`'s episodes to a new file in the current format, fsyncs it and renames
    /// it over the log. A copy that fails is deleted, so that it holds no disk space.
    fn rewrite(&mut self, buffer: &EpisodeBuffer, next_seq: &BTreeMap<u64, u64>) -> std::io::Result<()> {
        let tmp = self.dir.join(format!("{FILE}.compact"));
        self.write_copy(&tmp, buffer, next_seq).inspect_err(|_| {
            let _ = fs::remove_file(&tmp);
        })?;
        // The directory's fsync: the rename is made durable (appends already go to the new file).
        sync_dir(&self.dir)
    }

    /// [`Self::rewrite`] up to the directory's fsync.
    fn write_copy(&mut self, tmp: &Path, buffer: &EpisodeBuffer, next_seq: &BTreeMap<u64, u64>) -> std::io::Result<()> {
        let mut out = OpenOptions::new().read(true).write(true).create(true).truncate(true).open(tmp)?;
        let mut bytes = header(VERSION).to_vec();
        let mut payload = vec![KIND_MARKS];
        payload.extend_from_slice(&(next_seq.len() as u32).to_le_bytes());
        for (actor_id, next) in next_seq {
            payload.extend_from_slice(&actor_id.to_le_bytes());
            payload.extend_from_slice(&next.to_le_bytes());
        }
        push_record(&mut bytes, &payload);
        for e in buffer.iter() {
            push_episode(&mut bytes, &mut payload, e);
        }
        out.write_all(&bytes)?;
        out.sync_all()?;
        fs::rename(tmp, self.dir.join(FILE))?;
        // From the rename on, appends must go to the new file: keep its handle (`out`, at its end) even
        // if the directory's fsync fails after this.
        self.file = out;
        self.len = bytes.len() as u64;
        Ok(())
    }
}

/// What [`EpisodeLog::maybe_compact`] found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Compaction {
    /// Not due: the evicted bytes are few, or the disk has room to spare.
    NotDue,
    /// The log was rewritten with the live data only.
    Done,
    /// Due, but the disk's free space cannot hold the copy of the live data: `free` bytes free, `needed`
    /// for the copy. Appends go on until the disk is full; then inserts are refused until space is freed
    /// (or the capacity lowered).
    NoRoom { free: u64, needed: u64 },
}

/// Whether a log of `len` bytes, of which `live` are what a rewrite would write, is due for one with `free`
/// bytes free on its disk (`None`: not asked, as there is too little to win back): when the evicted bytes
/// outweigh the live ones by 1 MiB, or when at least [`MIN_RECLAIM`] evicted bytes sit on a disk whose free
/// space is under the copy's size plus a quarter of it and 1 MiB. A copy that would not fit is not begun.
pub fn compaction_due(len: u64, live: u64, free: Option<u64>) -> Compaction {
    let dead = len.saturating_sub(live);
    let Some(free) = free else { return Compaction::NotDue };
    let low_disk = dead >= MIN_RECLAIM && free < live + live / 4 + (1 << 20);
    if dead <= live + (1 << 20) && !low_disk {
        return Compaction::NotDue;
    }
    // The copy and the directory entry's block, with a little slack for the filesystem's own accounting.
    let needed = live + (64 << 10);
    if free < needed { Compaction::NoRoom { free, needed } } else { Compaction::Done }
}

/// Bytes that an unprivileged writer can still use on the filesystem that holds `file`.
fn available_bytes(file: &File) -> std::io::Result<u64> {
    use std::os::fd::AsRawFd;
    // SAFETY: `statvfs` is plain data, for which all zeros is a valid value.
    let mut st: libc::statvfs = unsafe { std::mem::zeroed() };
    // SAFETY: the descriptor is open for the whole call (borrowed from `file`), and `st` is a valid,
    // writable `statvfs` that the call only writes.
    if unsafe { libc::fstatvfs(file.as_raw_fd(), &mut st) } != 0 {
        return Err(std::io::Error::last_os_error());
    }
    Ok(st.f_bavail.saturating_mul(st.f_frsize))
}

/// What a log in `dir` holds, read without changing it (`hippo-replay audit`; a running server may be
/// appending to it meanwhile).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Contents {
    /// `(actor_id, seq)` of every episode record, in the order written.
    pub episodes: Vec<(u64, u64)>,
    /// The sequence marks: what a compaction recorded of every actor's numbering.
    pub marks: BTreeMap<u64, u64>,
    /// The log was compacted at least once (it opens with sequence marks): episodes evicted before that
    /// are no longer in it.
    pub compacted: bool,
    /// Bytes past the last whole record (an append in progress, or a torn tail recovery would cut).
    pub unread_bytes: u64,
}

/// Reads the log in `dir` as [`EpisodeLog::open`] would, without recovering or changing it.
pub fn read_contents(dir: &Path) -> std::io::Result<Contents> {
    let path = dir.join(FILE);
    let bytes = fs::read(&path)?;
    let mut contents = Contents::default();
    if bytes.len() < HEADER as usize && header(VERSION).starts_with(&bytes) {
        return Ok(contents);
    }
    let version = version_of(&bytes, &path)?;
    let mut pos = HEADER as usize;
    while let Some((record, used)) = read_record(&bytes[pos..], version).map_err(|e| damaged(&path, pos, &e))? {
        match record {
            Record::Episode(e) => contents.episodes.push((e.actor_id, e.seq)),
            Record::Marks(marks) => {
                contents.compacted |= pos == HEADER as usize;
                for (actor_id, next) in marks {
                    mark(&mut contents.marks, actor_id, next);
                }
            }
        }
        pos += used;
    }
    contents.unread_bytes = (bytes.len() - pos) as u64;
    Ok(contents)
}

/// The version of the log `bytes` read from `path`, or why it is not a log.
fn version_of(bytes: &[u8], path: &Path) -> std::io::Result<u32> {
    (bytes.len() >= HEADER as usize && &bytes[..8] == MAGIC)
        .then(|| u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]))
        .filter(|v| *v == VERSION || *v == VERSION_1)
        .ok_or_else(|| {
            std::io::Error::new(
                std::io::ErrorKind::InvalidData,
                format!("{} is not a hippo episode log (version {VERSION_1} or {VERSION})", path.display()),
            )
        })
}

fn damaged(path: &Path, pos: usize, what: &str) -> std::io::Error {
    std::io::Error::new(
        std::io::ErrorKind::InvalidData,
        format!(
            "{}: the record at byte {pos} passes its checksum but holds {what}; it was written by other code or \
             damaged. Nothing was changed; to keep the episodes before it, cut the file there (truncate -s {pos})",
            path.display()
        ),
    )
}

fn header(version: u32) -> [u8; HEADER as usize] {
    let mut h = [0; HEADER as usize];
    h[..8].copy_from_slice(MAGIC);
    h[8..].copy_from_slice(&version.to_le_bytes());
    h
}

/// Raises `actor_id`'s next sequence number to `next`.
pub(crate) fn mark(next_seq: &mut BTreeMap<u64, u64>, actor_id: u64, next: u64) {
    let slot = next_seq.entry(actor_id).or_insert(0);
    *slot = (*slot).max(next);
}

fn push_record(out: &mut Vec<u8>, payload: &[u8]) {
    out.extend_from_slice(&(payload.len() as u32).to_le_bytes());
    out.extend_from_slice(&crc32c::crc32c(payload).to_le_bytes());
    out.extend_from_slice(payload);
}

/// Appends `episode`'s record to `out`, encoding it in `scratch`.
fn push_episode(out: &mut Vec<u8>, scratch: &mut Vec<u8>, episode: &Episode) {
    scratch.clear();
    scratch.push(KIND_EPISODE);
    episode.encode(scratch);
    push_record(out, scratch);
}

/// One record from the front of `bytes` in a log of `version`: `Ok(None)` at the end or at a torn or
/// corrupt record (its checksum fails), an error for a record whose checksum holds but whose content does
/// not parse (written by other code; cutting it off would drop what follows it).
fn read_record(bytes: &[u8], version: u32) -> Result<Option<(Record, usize)>, String> {
    let (Some(len), Some(crc)) = (bytes.get(..4), bytes.get(4..8)) else { return Ok(None) };
    let len = u32::from_le_bytes([len[0], len[1], len[2], len[3]]) as usize;
    let crc = u32::from_le_bytes([crc[0], crc[1], crc[2], crc[3]]);
    let Some(payload) = bytes.get(8..8 + len) else { return Ok(None) };
    // No record is empty; zeros are what a crash can leave past the last write (the file's length on
    // disk before its data), and they pass the checksum (CRC32C of nothing is 0).
    if len == 0 || crc32c::crc32c(payload) != crc {
        return Ok(None);
    }
    // (`len > 0` here, so a version-2 payload has its kind byte.)
    let (kind, body) = if version == VERSION_1 { (KIND_EPISODE, payload) } else { (payload[0], &payload[1..]) };
    let record = match kind {
        KIND_EPISODE => match Episode::decode(body) {
            Ok((episode, used)) if used == body.len() => Record::Episode(episode),
            Ok((_, used)) => return Err(format!("an episode of {used} bytes in a record of {}", body.len())),
            Err(e) => return Err(format!("an undecodable episode ({e})")),
        },
        KIND_MARKS => {
            let n = body.get(..4).map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize);
            let pairs = &body[body.len().min(4)..];
            if n.is_none_or(|n| pairs.len() != 16 * n) {
                return Err(format!("sequence marks of {} bytes", body.len()));
            }
            let u64_at = |c: &[u8]| u64::from_le_bytes(c.try_into().unwrap_or([0; 8]));
            Record::Marks(pairs.chunks_exact(16).map(|c| (u64_at(&c[..8]), u64_at(&c[8..]))).collect())
        }
        other => return Err(format!("a record of unknown kind {other}")),
    };
    Ok(Some((record, 8 + len)))
}

fn sync_dir(dir: &Path) -> std::io::Result<()> {
    File::open(dir)?.sync_all()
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
        assert_eq!(crc32c::crc32c(b"123456789"), 0xE306_9283);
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
        assert_eq!((rec.records, rec.discarded_bytes, rec.next_seq.get(&1)), (3, 6, Some(&3)));
        assert_eq!(log.len_bytes(), good);
        assert_eq!(b.len(), 3);
        assert!(b.contains(1, 2));
        drop(log);
        // Zeros past the last record (a crash after the file grew, before its data reached the disk) pass
        // the checksum of an empty record: cut off as a torn tail too.
        let mut f = OpenOptions::new().append(true).open(d.join(FILE)).unwrap();
        f.write_all(&[0; 64]).unwrap();
        drop(f);
        let (log, rec) = EpisodeLog::open(&d, &mut EpisodeBuffer::new(1000)).unwrap();
        assert_eq!((rec.records, rec.discarded_bytes, log.len_bytes()), (3, 64, good));
        fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn read_contents_lists_every_record_in_order_and_changes_nothing() {
        let d = dir("contents");
        let mut b = EpisodeBuffer::new(60);
        let (mut log, _) = EpisodeLog::open(&d, &mut b).unwrap();
        for (actor, seq) in [(1, 0), (2, 0), (1, 0)] {
            log.append(&episode(actor, seq, 30), true).unwrap();
        }
        drop(log);
        let mut f = OpenOptions::new().append(true).open(d.join(FILE)).unwrap();
        f.write_all(&[9, 0, 0, 0, 1]).unwrap();
        drop(f);
        let before = fs::read(d.join(FILE)).unwrap();
        let c = read_contents(&d).unwrap();
        assert_eq!((c.episodes, c.compacted, c.unread_bytes), (vec![(1, 0), (2, 0), (1, 0)], false, 5));
        assert_eq!(fs::read(d.join(FILE)).unwrap(), before, "the log is left as it was");
        // After a compaction the log opens with the marks and holds the live episodes only.
        let mut b = EpisodeBuffer::new(60);
        let (mut log, _) = EpisodeLog::open(&d, &mut b).unwrap();
        for seq in 1..2500 {
            let e = episode(1, seq, 30);
            log.append(&e, false).unwrap();
            b.insert(e).unwrap();
        }
        assert_eq!(log.maybe_compact(&b, &BTreeMap::from([(1, 2500), (2, 1)])).unwrap(), Compaction::Done);
        let c = read_contents(&d).unwrap();
        assert!(c.compacted);
        assert_eq!(c.marks, BTreeMap::from([(1, 2500), (2, 1)]));
        assert_eq!(c.episodes, vec![(1, 2498), (1, 2499)]);
        fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn compaction_is_due_before_the_disk_is_too_full_for_its_copy_and_never_begun_without_room() {
        const MIB: u64 = 1 << 20;
        let live = 12 * MIB;
        // Plenty of room: due only once the evicted bytes outweigh the live ones (+1 MiB).
        assert_eq!(compaction_due(live + 13 * MIB, live, Some(1000 * MIB)), Compaction::NotDue);
        assert_eq!(compaction_due(2 * live + 2 * MIB, live, Some(1000 * MIB)), Compaction::Done);
        // Too little evicted to win back: not even asked about the disk.
        assert_eq!(compaction_due(live + MIB / 2, live, None), Compaction::NotDue);
        // A low disk: due with a copy's room and a quarter more still free, before the copy stops fitting.
        assert_eq!(compaction_due(live + 2 * MIB, live, Some(live + live / 4 + 2 * MIB)), Compaction::NotDue);
        assert_eq!(compaction_due(live + 2 * MIB, live, Some(live + live / 4)), Compaction::Done);
        assert_eq!(compaction_due(live + 2 * MIB, live, Some(live + MIB)), Compaction::Done);
        // Too late for a copy: none is begun, and the answer says what it needs.
        let free = live - MIB;
        assert_eq!(
            compaction_due(live + 5 * MIB, live, Some(free)),
            Compaction::NoRoom { free, needed: live + (64 << 10) }
        );
        assert_eq!(compaction_due(3 * live, live, Some(free)), Compaction::NoRoom { free, needed: live + (64 << 10) });
    }

    #[test]
    fn the_free_space_of_the_logs_disk_is_read() {
        let d = dir("free");
        let (log, _) = EpisodeLog::open(&d, &mut EpisodeBuffer::new(10)).unwrap();
        let free = available_bytes(&log.file).unwrap();
        assert!(free > 0 && free < 1 << 60, "{free}");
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
        let marks = BTreeMap::from([(2, 2000)]);
        assert_eq!(log.maybe_compact(&b, &marks).unwrap(), Compaction::Done);
        assert_eq!(log.maybe_compact(&b, &marks).unwrap(), Compaction::NotDue);
        log.append(&episode(2, 5000, 30), true).unwrap();
        drop(log);
        // What a crash in the middle of a rewrite leaves: removed when the log is next opened.
        let leftover = d.join(format!("{FILE}.compact"));
        fs::write(&leftover, b"half a copy").unwrap();
        let mut again = EpisodeBuffer::new(60);
        let (_, rec) = EpisodeLog::open(&d, &mut again).unwrap();
        assert!(!leftover.exists(), "an interrupted rewrite's copy is removed on open");
        assert_eq!(rec.records, 4, "the marks, the two live episodes and the one appended after");
        assert_eq!(again.len(), 2);
        assert!(again.contains(2, 1999) && again.contains(2, 5000));
        fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn an_actor_whose_episodes_were_all_evicted_keeps_its_next_seq_over_compaction_and_restart() {
        let d = dir("marks");
        let mut b = EpisodeBuffer::new(60);
        let (mut log, _) = EpisodeLog::open(&d, &mut b).unwrap();
        let mut next_seq = BTreeMap::new();
        // Actor 7 stores five episodes, then actor 8's evict all of them.
        for (actor, seqs) in [(7, 0..5), (8, 0..2000)] {
            for seq in seqs {
                let e = episode(actor, seq, 30);
                log.append(&e, false).unwrap();
                b.insert(e).unwrap();
                mark(&mut next_seq, actor, seq + 1);
            }
        }
        assert!(!b.iter().any(|e| e.actor_id == 7));
        // Read back before any compaction: the evicted episodes are still in the log.
        drop(log);
        let (mut log, rec) = EpisodeLog::open(&d, &mut EpisodeBuffer::new(60)).unwrap();
        assert_eq!(rec.next_seq, BTreeMap::from([(7, 5), (8, 2000)]));
        assert_eq!(log.maybe_compact(&b, &next_seq).unwrap(), Compaction::Done);
        drop(log);
        let mut again = EpisodeBuffer::new(60);
        let (_, rec) = EpisodeLog::open(&d, &mut again).unwrap();
        assert_eq!(rec.next_seq, BTreeMap::from([(7, 5), (8, 2000)]), "from the marks, after compaction");
        assert_eq!(again.len(), 2);
        fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn a_version_1_log_is_read_and_rewritten_in_the_current_format() {
        let d = dir("v1");
        fs::create_dir_all(&d).unwrap();
        let mut bytes = header(VERSION_1).to_vec();
        for seq in 0..3 {
            let mut payload = Vec::new();
            episode(4, seq, 5).encode(&mut payload);
            push_record(&mut bytes, &payload);
        }
        fs::write(d.join(FILE), &bytes).unwrap();
        let mut b = EpisodeBuffer::new(1000);
        let (mut log, rec) = EpisodeLog::open(&d, &mut b).unwrap();
        assert!(rec.upgraded);
        assert_eq!((rec.records, b.len(), rec.next_seq.get(&4)), (3, 3, Some(&3)));
        assert_eq!(fs::read(d.join(FILE)).unwrap()[..HEADER as usize], header(VERSION));
        log.append(&episode(4, 3, 5), true).unwrap();
        drop(log);
        let mut again = EpisodeBuffer::new(1000);
        let (_, rec) = EpisodeLog::open(&d, &mut again).unwrap();
        assert!(!rec.upgraded);
        assert_eq!((again.len(), rec.next_seq.get(&4)), (4, Some(&4)));
        fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn a_record_that_passes_its_checksum_but_does_not_parse_is_refused_not_cut_off() {
        let d = dir("unknown-kind");
        let mut b = EpisodeBuffer::new(1000);
        let (mut log, _) = EpisodeLog::open(&d, &mut b).unwrap();
        log.append(&episode(1, 0, 5), true).unwrap();
        let at = log.len_bytes();
        drop(log);
        let mut bytes = fs::read(d.join(FILE)).unwrap();
        push_record(&mut bytes, &[9, 1, 2, 3]);
        fs::write(d.join(FILE), &bytes).unwrap();
        let err = EpisodeLog::open(&d, &mut EpisodeBuffer::new(1000)).unwrap_err();
        assert!(
            err.to_string().contains(&format!("record at byte {at}")) && err.to_string().contains("kind 9"),
            "{err}"
        );
        assert_eq!(fs::read(d.join(FILE)).unwrap(), bytes, "the file is left as it was");
        fs::remove_dir_all(&d).unwrap();
    }

    /// The episodes `buffer` holds, in order, as `(actor_id, seq)`.
    fn keys(buffer: &EpisodeBuffer) -> Vec<(u64, u64)> {
        buffer.iter().map(|e| (e.actor_id, e.seq)).collect()
    }

    #[test]
    fn a_log_cut_at_every_byte_keeps_exactly_the_whole_records_before_the_cut() {
        // Two group commits: what a crash at any byte leaves, opened again.
        let d = dir("every-byte");
        let mut b = EpisodeBuffer::new(10_000);
        let (mut log, _) = EpisodeLog::open(&d, &mut b).unwrap();
        let first: Vec<Episode> = (0..2).map(|seq| episode(3, seq, 4)).collect();
        let last: Vec<Episode> = (2..5).map(|seq| episode(3, seq, 4 + seq as usize)).collect();
        log.append_all(&first.iter().collect::<Vec<_>>(), true).unwrap();
        let acked = log.len_bytes();
        log.append_all(&last.iter().collect::<Vec<_>>(), true).unwrap();
        drop(log);
        let bytes = fs::read(d.join(FILE)).unwrap();
        // Where each record ends, so the whole records before any cut are known.
        let mut ends = vec![HEADER as usize];
        for e in first.iter().chain(&last) {
            ends.push(ends.last().unwrap() + 9 + e.encoded_len());
        }
        assert_eq!((ends[2], *ends.last().unwrap()), (acked as usize, bytes.len()));
        let all: Vec<(u64, u64)> = first.iter().chain(&last).map(|e| (e.actor_id, e.seq)).collect();
        let cut_dir = dir("every-byte-cut");
        for cut in 0..=bytes.len() {
            fs::create_dir_all(&cut_dir).unwrap();
            fs::write(cut_dir.join(FILE), &bytes[..cut]).unwrap();
            let mut b = EpisodeBuffer::new(10_000);
            let (mut log, rec) = EpisodeLog::open(&cut_dir, &mut b).unwrap_or_else(|e| panic!("cut at {cut}: {e}"));
            let whole = ends.iter().filter(|&&end| end <= cut).count().saturating_sub(1);
            assert_eq!(keys(&b), all[..whole], "cut at {cut}");
            let kept = if cut < HEADER as usize { HEADER as usize } else { ends[whole] };
            assert_eq!((rec.records, log.len_bytes()), (whole, kept as u64), "cut at {cut}");
            if cut >= acked as usize {
                assert!(whole >= 2, "cut at {cut} lost an acknowledged episode");
            }
            for (got, want) in b.iter().zip(first.iter().chain(&last)) {
                assert_eq!(**got, *want, "cut at {cut}: an episode came back changed");
            }
            // The next insert works, and survives the next restart with everything before it.
            let next = episode(3, 100, 6);
            log.append(&next, true).unwrap();
            drop(log);
            let mut again = EpisodeBuffer::new(10_000);
            EpisodeLog::open(&cut_dir, &mut again).unwrap();
            let mut want = all[..whole].to_vec();
            want.push((3, 100));
            assert_eq!(keys(&again), want, "cut at {cut}, then an insert");
            fs::remove_dir_all(&cut_dir).unwrap();
        }
        fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn a_compaction_cut_at_every_byte_leaves_the_log_it_would_have_replaced() {
        let d = dir("compact-every-byte");
        let mut b = EpisodeBuffer::new(40);
        let (mut log, _) = EpisodeLog::open(&d, &mut b).unwrap();
        let mut next_seq = BTreeMap::new();
        for seq in 0..12 {
            let e = episode(6, seq, 9);
            log.append(&e, true).unwrap();
            b.insert(e).unwrap();
            mark(&mut next_seq, 6, seq + 1);
        }
        drop(log);
        let old = fs::read(d.join(FILE)).unwrap();
        // The copy a finished compaction writes, from a second directory.
        let full = dir("compact-every-byte-full");
        fs::create_dir_all(&full).unwrap();
        fs::write(full.join(FILE), &old).unwrap();
        let (mut log, _) = EpisodeLog::open(&full, &mut EpisodeBuffer::new(40)).unwrap();
        log.rewrite(&b, &next_seq).unwrap();
        drop(log);
        let copy = fs::read(full.join(FILE)).unwrap();
        assert!(copy.len() < old.len());
        let live = keys(&b);
        for cut in 0..=copy.len() {
            // A crash while the copy was written (before the rename): the old log is whole beside it.
            fs::write(d.join(FILE), &old).unwrap();
            fs::write(d.join(format!("{FILE}.compact")), &copy[..cut]).unwrap();
            let mut again = EpisodeBuffer::new(40);
            let (_, rec) = EpisodeLog::open(&d, &mut again).unwrap_or_else(|e| panic!("cut at {cut}: {e}"));
            assert_eq!((keys(&again), rec.next_seq.get(&6)), (live.clone(), Some(&12)), "cut at {cut}");
            assert!(!d.join(format!("{FILE}.compact")).exists());
        }
        // After the rename: the copy alone gives the same episodes and marks.
        let mut again = EpisodeBuffer::new(40);
        let (_, rec) = EpisodeLog::open(&full, &mut again).unwrap();
        assert_eq!((keys(&again), rec.next_seq.get(&6)), (live, Some(&12)));
        fs::remove_dir_all(&d).unwrap();
        fs::remove_dir_all(&full).unwrap();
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
