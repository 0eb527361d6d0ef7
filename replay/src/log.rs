//! The replay server's durability: an append-only episode log.
//!
//! File `episodes.log` in the data directory: the 8 bytes `HIPPOLOG`, a `u32` version, then records, all
//! little-endian. In version 3 a record is `u32 SYNC | u32 length | u32 CRC32C(payload) | u64 actor_id |
//! u64 seq | u32 CRC32C(the 28 bytes before it) | payload`, the key being the episode's (`u64::MAX` twice
//! for marks), and a payload is a kind byte and its body: `0` and [`Episode::encode`]'s bytes, or `1` and
//! the **sequence marks**, `u32 n` then `n` pairs `u64 actor_id | u64 next_seq`.
//! Versions 1 (`u32 length | u32 CRC32C(payload) | payload`, episodes only, no kind byte) and 2 (the same
//! frame, with the kind byte) are still read, and rewritten as version 3 when they are opened.
//!
//! **Why a sync marker and a header checksum.** Lengths chain the records: once one is damaged, nothing
//! after it can be found by following them, so a log framed by lengths alone (version 2) loses every
//! record after the first bad byte. A version-3 frame can be found without the lengths: recovery that
//! meets a bad record searches forward for the next sync marker whose header checksum holds and whose
//! payload checksum holds, and goes on from there, so damage costs only the records it touches. The
//! header's own checksum means a damaged length is never followed, and it covers the episode's key, so a
//! record whose payload is damaged still says, verified, which episode was lost. (LevelDB resynchronises at fixed 32
//! KiB blocks instead, which pads each block's end and splits an episode larger than a block into
//! fragments; the marker, the key and the header checksum cost 24 bytes a record and keep each record
//! whole.) A
//! false match needs the 4-byte marker and two 32-bit checksums to hold by chance.
//!
//! **Damage and torn tails.** Bad bytes with a good record after them are damage: they are copied to a
//! side file next to the log, `episodes.log.damaged-<unix ms>-<offset>` (fsynced), and the log is then
//! rewritten without them; [`Recovery::damage`] says what they cost (records, bytes, and the keys of the
//! episodes in them whose headers still check out), and the actors' next sequence numbers are raised past
//! those keys. Bad
//! bytes with no good record after them are a torn tail (a crash mid-append, never acknowledged) and are
//! cut off, as a header cut short (a crash while the log was created) starts an empty log. A tail that
//! holds a whole frame whose header checks out may be an acknowledged record damaged since, so it is
//! saved to a side file as damage before it is cut. Versions 1 and 2 have no marker to search for: there
//! a bad record ends the read, as it always did. The tests cut a log at every byte and a compaction's
//! copy at every byte, flip every byte of a record, zero pages across record boundaries, and point a
//! length past the end of the file. Every actor's next sequence number is recovered from all the
//! episodes read and the marks, also for actors whose episodes were all evicted since.
//!
//! **Fsync policy.** An episode is appended and the file fsynced *before* its acknowledgement is sent:
//! what was acknowledged survives `kill -9` and power loss (to the extent the disk honours fsync).
//!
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
const VERSION: u32 = 3;
/// The first version: every payload an episode, with no kind byte.
const VERSION_1: u32 = 1;
/// Frames of `u32 length | u32 CRC32C | payload`, with the kind byte.
const VERSION_2: u32 = 2;
/// The first bytes of every version-3 record.
const SYNC: [u8; 4] = [0xE7, 0x1C, 0xA5, 0x3B];
/// A version-3 record's frame before its payload.
const FRAME: usize = 32;
/// The key a version-3 frame of sequence marks carries.
const NO_KEY: (u64, u64) = (u64::MAX, u64::MAX);
/// A version-3 episode record's bytes beyond the episode's own: the frame and the kind byte.
pub const RECORD_OVERHEAD: u64 = FRAME as u64 + 1;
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
    /// A version-1 or version-2 log was rewritten in the current format.
    pub upgraded: bool,
    /// Damaged bytes found, each span saved to a side file and taken out of the log.
    pub damage: Vec<Damage>,
}

/// A span of damaged bytes in a log: neither good records nor a torn tail.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct Damage {
    /// Where the span began in the log, and its length.
    pub offset: u64,
    pub bytes: u64,
    /// Records it held: the frames in it whose header checks out, and at least one.
    pub records: usize,
    /// The `(actor_id, seq)` of the episodes in those frames (the header's checksum covers the key).
    pub keys: Vec<(u64, u64)>,
    /// The side file that holds the span's bytes (`None` where the log was only read).
    pub saved_to: Option<PathBuf>,
}

/// One record of the log.
enum Record {
    Episode(Episode),
    Marks(Vec<(u64, u64)>),
}

impl EpisodeLog {
    /// Opens (or creates) the log in `dir` and replays it into `buffer`: a torn tail is cut off, damaged
    /// bytes between good records are saved to a side file and the log rewritten without them, and a log
    /// of an older version is rewritten in the current format (older binaries then refuse it). A record
    /// that passes its checksums but does not parse is refused, the file left as it was.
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
        let mut recovery = Recovery::default();
        let walk = walk(&bytes, version, &path, |record| {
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
            recovery.records += 1;
        })?;
        // Nothing has changed on disk up to here: a log refused above is left as it was.
        let mut spans = walk.damaged.clone();
        if version == VERSION && whole_frames(&bytes[walk.end..]) > 0 {
            spans.push((walk.end, bytes.len()));
        } else {
            recovery.discarded_bytes = (bytes.len() - walk.end) as u64;
        }
        for &(from, to) in &spans {
            let damage = save_damage(dir, &bytes, from, to)?;
            // An actor whose newest episodes were in the damage keeps its numbering past them.
            for &(actor_id, seq) in &damage.keys {
                mark(&mut recovery.next_seq, actor_id, seq.saturating_add(1));
            }
            recovery.damage.push(damage);
        }
        let cut = walk.end as u64;
        if cut < bytes.len() as u64 {
            file.set_len(cut)?;
            file.sync_all()?;
        }
        file.seek(SeekFrom::End(0))?;
        let mut log = EpisodeLog { dir: dir.to_owned(), file, len: cut };
        if version != VERSION || !walk.damaged.is_empty() {
            // Damage leaves the log only by this rewrite (the side files hold it already); where it
            // fails, the log keeps it, and the next start saves it again.
            log.rewrite(buffer, &recovery.next_seq).map_err(|e| {
                let saved: Vec<String> = recovery
                    .damage
                    .iter()
                    .filter_map(|d| d.saved_to.as_ref())
                    .map(|p| p.display().to_string())
                    .collect();
                std::io::Error::new(
                    e.kind(),
                    format!(
                        "rewriting {} without its damaged bytes (saved in {}): {e}",
                        path.display(),
                        saved.join(", ")
                    ),
                )
            })?;
            recovery.upgraded = version != VERSION;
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
        let mut rec = Vec::with_capacity(episodes.iter().map(|e| record_len(e) as usize).sum());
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

    /// Bytes an unprivileged writer can still use on the log's filesystem (`None` where it cannot be read).
    pub fn free_bytes(&self) -> Option<u64> {
        available_bytes(&self.file).ok()
    }

    /// Rewrites the log with `next_seq`'s marks and just `buffer`'s episodes when [`compaction_due`] says
    /// so for the disk's free space now. Returns what it found, and did.
    pub fn maybe_compact(
        &mut self,
        buffer: &EpisodeBuffer,
        next_seq: &BTreeMap<u64, u64>,
    ) -> std::io::Result<Compaction> {
        let live: u64 = buffer.iter().map(|e| record_len(e)).sum::<u64>()
            + HEADER
            + RECORD_OVERHEAD
            + 4
            + 16 * next_seq.len() as u64;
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
        push_record(&mut bytes, NO_KEY, &payload);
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
    /// Damaged spans between good records that a start has not yet taken out of the log.
    pub damage: Vec<Damage>,
    /// The damage that starts took out of the log, read back from the side files beside it.
    pub saved_damage: Vec<Damage>,
}

/// Reads the log in `dir` as [`EpisodeLog::open`] would, without recovering or changing it, and the side
/// files of the damage taken out of it.
pub fn read_contents(dir: &Path) -> std::io::Result<Contents> {
    let path = dir.join(FILE);
    let bytes = fs::read(&path)?;
    let mut contents = Contents { saved_damage: read_saved_damage(dir)?, ..Contents::default() };
    if bytes.len() < HEADER as usize && header(VERSION).starts_with(&bytes) {
        return Ok(contents);
    }
    let version = version_of(&bytes, &path)?;
    let mut first = true;
    let walk = walk(&bytes, version, &path, |record| {
        match record {
            Record::Episode(e) => contents.episodes.push((e.actor_id, e.seq)),
            Record::Marks(marks) => {
                contents.compacted |= first;
                for (actor_id, next) in marks {
                    mark(&mut contents.marks, actor_id, next);
                }
            }
        }
        first = false;
    })?;
    contents.unread_bytes = (bytes.len() - walk.end) as u64;
    contents.damage = walk.damaged.iter().map(|&(from, to)| damage_in(&bytes, from, to, None)).collect();
    Ok(contents)
}

/// The damage in the side files of `dir`, oldest first.
fn read_saved_damage(dir: &Path) -> std::io::Result<Vec<Damage>> {
    let prefix = format!("{FILE}.damaged-");
    let mut found = Vec::new();
    for entry in fs::read_dir(dir)? {
        let path = entry?.path();
        let name = path.file_name().and_then(|n| n.to_str()).unwrap_or_default();
        if let Some(rest) = name.strip_prefix(&prefix) {
            let offset = rest.rsplit('-').next().and_then(|o| o.parse().ok()).unwrap_or(0);
            let bytes = fs::read(&path)?;
            let mut damage = damage_in(&bytes, 0, bytes.len(), Some(path.clone()));
            damage.offset = offset;
            found.push((name.to_owned(), damage));
        }
    }
    found.sort_by(|a, b| a.0.cmp(&b.0));
    Ok(found.into_iter().map(|(_, d)| d).collect())
}

/// The version of the log `bytes` read from `path`, or why it is not a log.
fn version_of(bytes: &[u8], path: &Path) -> std::io::Result<u32> {
    (bytes.len() >= HEADER as usize && &bytes[..8] == MAGIC)
        .then(|| u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]))
        .filter(|v| matches!(*v, VERSION_1 | VERSION_2 | VERSION))
        .ok_or_else(|| {
            std::io::Error::new(
                std::io::ErrorKind::InvalidData,
                format!("{} is not a hippo episode log (version {VERSION_1} to {VERSION})", path.display()),
            )
        })
}

fn damaged(path: &Path, pos: usize, what: &str) -> std::io::Error {
    std::io::Error::new(
        std::io::ErrorKind::InvalidData,
        format!(
            "{}: the record at byte {pos} passes its checksums but holds {what}; it was written by other code or \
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

/// Appends a version-3 record of `payload` with `key` to `out`.
fn push_record(out: &mut Vec<u8>, key: (u64, u64), payload: &[u8]) {
    let start = out.len();
    out.extend_from_slice(&SYNC);
    out.extend_from_slice(&(payload.len() as u32).to_le_bytes());
    out.extend_from_slice(&crc32c::crc32c(payload).to_le_bytes());
    out.extend_from_slice(&key.0.to_le_bytes());
    out.extend_from_slice(&key.1.to_le_bytes());
    let header_crc = crc32c::crc32c(&out[start..]);
    out.extend_from_slice(&header_crc.to_le_bytes());
    out.extend_from_slice(payload);
}

/// The bytes `episode`'s record takes in the log.
pub fn record_len(episode: &Episode) -> u64 {
    RECORD_OVERHEAD + episode.encoded_len() as u64
}

/// Appends `episode`'s record to `out`, encoding it in `scratch`.
fn push_episode(out: &mut Vec<u8>, scratch: &mut Vec<u8>, episode: &Episode) {
    scratch.clear();
    scratch.push(KIND_EPISODE);
    episode.encode(scratch);
    push_record(out, (episode.actor_id, episode.seq), scratch);
}

fn u32_at(bytes: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([bytes[at], bytes[at + 1], bytes[at + 2], bytes[at + 3]])
}

fn u64_at(bytes: &[u8], at: usize) -> u64 {
    u64::from_le_bytes(bytes[at..at + 8].try_into().unwrap_or([0; 8]))
}

/// How the front of some bytes reads.
enum Next {
    /// A good record, and the bytes it took.
    Record(Record, usize),
    /// Nothing left.
    End,
    /// Not a good record: torn, or damaged.
    Bad,
}

/// A version-3 frame whose header checks out, at the front of some bytes.
struct Frame {
    /// The payload's range (which may run past the bytes).
    payload: std::ops::Range<usize>,
    crc: u32,
    key: (u64, u64),
}

fn frame_at(bytes: &[u8]) -> Option<Frame> {
    let h = bytes.get(..FRAME)?;
    (h[..4] == SYNC && crc32c::crc32c(&h[..FRAME - 4]) == u32_at(h, FRAME - 4)).then(|| Frame {
        payload: FRAME..FRAME + u32_at(h, 4) as usize,
        crc: u32_at(h, 8),
        key: (u64_at(h, 12), u64_at(h, 20)),
    })
}

/// One record from the front of `bytes` in a log of `version`; an error for a record whose checksums hold
/// but whose content does not parse (written by other code; skipping it would hide that).
fn read_record(bytes: &[u8], version: u32) -> Result<Next, String> {
    if bytes.is_empty() {
        return Ok(Next::End);
    }
    let mut key = None;
    let (payload, used) = if version == VERSION {
        let Some(frame) = frame_at(bytes) else { return Ok(Next::Bad) };
        key = Some(frame.key);
        match bytes.get(frame.payload.clone()) {
            Some(p) if !p.is_empty() && crc32c::crc32c(p) == frame.crc => (p, frame.payload.end),
            _ => return Ok(Next::Bad),
        }
    } else {
        let Some(h) = bytes.get(..8) else { return Ok(Next::Bad) };
        let (len, crc) = (u32_at(h, 0) as usize, u32_at(h, 4));
        let Some(payload) = bytes.get(8..8 + len) else { return Ok(Next::Bad) };
        // No record is empty; zeros are what a crash can leave past the last write (the file's length on
        // disk before its data), and they pass the checksum (CRC32C of nothing is 0).
        if len == 0 || crc32c::crc32c(payload) != crc {
            return Ok(Next::Bad);
        }
        (payload, 8 + len)
    };
    // (`len > 0` here, so a payload of version 2 or 3 has its kind byte.)
    let (kind, body) = if version == VERSION_1 { (KIND_EPISODE, payload) } else { (payload[0], &payload[1..]) };
    let record = match kind {
        KIND_EPISODE => match Episode::decode(body) {
            Ok((episode, used)) if used == body.len() => Record::Episode(episode),
            Ok((_, used)) => return Err(format!("an episode of {used} bytes in a record of {}", body.len())),
            Err(e) => return Err(format!("an undecodable episode ({e})")),
        },
        KIND_MARKS => {
            let n = body.get(..4).map(|b| u32_at(b, 0) as usize);
            let pairs = &body[body.len().min(4)..];
            if n.is_none_or(|n| pairs.len() != 16 * n) {
                return Err(format!("sequence marks of {} bytes", body.len()));
            }
            Record::Marks(pairs.chunks_exact(16).map(|c| (u64_at(c, 0), u64_at(c, 8))).collect())
        }
        other => return Err(format!("a record of unknown kind {other}")),
    };
    let own_key = match &record {
        Record::Episode(e) => (e.actor_id, e.seq),
        Record::Marks(_) => NO_KEY,
    };
    if let Some(key) = key.filter(|&k| k != own_key) {
        return Err(format!("the key {key:?} in its header and {own_key:?} in its payload"));
    }
    Ok(Next::Record(record, used))
}

/// Where a read of a log ended.
struct Walk {
    /// The end of the last good record: what follows is a torn tail.
    end: usize,
    /// Damaged spans `(from, to)`: bad bytes with a good record at `to`.
    damaged: Vec<(usize, usize)>,
}

/// Reads the records of the log `bytes` (of `version`, read from `path`) in order, handing each to
/// `each`, past damage where the version allows.
fn walk(bytes: &[u8], version: u32, path: &Path, mut each: impl FnMut(Record)) -> std::io::Result<Walk> {
    let mut pos = HEADER as usize;
    let mut walk = Walk { end: pos, damaged: Vec::new() };
    let refused = |pos: usize, what: String| damaged(path, pos, &what);
    loop {
        match read_record(&bytes[pos..], version).map_err(|e| refused(pos, e))? {
            Next::Record(record, used) => {
                each(record);
                pos += used;
                walk.end = pos;
            }
            Next::End => return Ok(walk),
            // Versions 1 and 2 have no marker to find the next record by.
            Next::Bad if version != VERSION => return Ok(walk),
            Next::Bad => {
                let mut next = None;
                for at in sync_positions(bytes, pos + 1) {
                    if let Next::Record(..) = read_record(&bytes[at..], version).map_err(|e| refused(at, e))? {
                        next = Some(at);
                        break;
                    }
                }
                let Some(next) = next else { return Ok(walk) };
                walk.damaged.push((pos, next));
                pos = next;
            }
        }
    }
}

/// Where the sync marker occurs in `bytes` from `from` on.
fn sync_positions(bytes: &[u8], from: usize) -> impl Iterator<Item = usize> + '_ {
    let tail = bytes.get(from..).unwrap_or_default();
    tail.windows(SYNC.len()).enumerate().filter(|(_, w)| *w == SYNC).map(move |(i, _)| from + i)
}

/// Frames in `bytes` whose header checks out and whose payload fits in `bytes`.
fn whole_frames(bytes: &[u8]) -> usize {
    sync_positions(bytes, 0)
        .filter(|&at| frame_at(&bytes[at..]).is_some_and(|f| at + f.payload.end <= bytes.len()))
        .count()
}

/// What the damaged span `from..to` of the log `bytes` held: its frames whose header checks out, and the
/// episodes' keys in them.
fn damage_in(bytes: &[u8], from: usize, to: usize, saved_to: Option<PathBuf>) -> Damage {
    let span = &bytes[from..to];
    let mut records = 0;
    let mut keys = Vec::new();
    for frame in sync_positions(span, 0).filter_map(|at| frame_at(&span[at..])) {
        records += 1;
        if frame.key != NO_KEY {
            keys.push(frame.key);
        }
    }
    Damage { offset: from as u64, bytes: span.len() as u64, records: records.max(1), keys, saved_to }
}

/// Copies the damaged span `from..to` of the log `bytes` to a side file in `dir` (fsynced, and the
/// directory too), and says what it held.
fn save_damage(dir: &Path, bytes: &[u8], from: usize, to: usize) -> std::io::Result<Damage> {
    let ms = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_millis());
    let side = dir.join(format!("{FILE}.damaged-{ms}-{from}"));
    let mut out = OpenOptions::new().write(true).create_new(true).open(&side)?;
    out.write_all(&bytes[from..to])?;
    out.sync_all()?;
    sync_dir(dir)?;
    Ok(damage_in(bytes, from, to, Some(side)))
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

    /// A record framed as versions 1 and 2 frame them: `u32 length | u32 CRC32C | payload`.
    fn push_old_record(out: &mut Vec<u8>, payload: &[u8]) {
        out.extend_from_slice(&(payload.len() as u32).to_le_bytes());
        out.extend_from_slice(&crc32c::crc32c(payload).to_le_bytes());
        out.extend_from_slice(payload);
    }

    #[test]
    fn a_version_2_log_is_read_and_rewritten_in_the_current_format_and_still_ends_at_damage() {
        let d = dir("v2");
        fs::create_dir_all(&d).unwrap();
        let mut bytes = header(VERSION_2).to_vec();
        for seq in 0..4 {
            let mut payload = vec![KIND_EPISODE];
            episode(5, seq, 5).encode(&mut payload);
            push_old_record(&mut bytes, &payload);
        }
        let mut marks = vec![KIND_MARKS];
        marks.extend_from_slice(&1u32.to_le_bytes());
        marks.extend_from_slice(&5u64.to_le_bytes());
        marks.extend_from_slice(&9u64.to_le_bytes());
        push_old_record(&mut bytes, &marks);
        fs::write(d.join(FILE), &bytes).unwrap();
        let mut b = EpisodeBuffer::new(1000);
        let (log, rec) = EpisodeLog::open(&d, &mut b).unwrap();
        assert!(rec.upgraded);
        assert_eq!((rec.records, b.len(), rec.next_seq.get(&5)), (5, 4, Some(&9)));
        assert_eq!(fs::read(d.join(FILE)).unwrap()[..HEADER as usize], header(VERSION));
        drop(log);
        let mut again = EpisodeBuffer::new(1000);
        let (_, rec) = EpisodeLog::open(&d, &mut again).unwrap();
        assert!(!rec.upgraded && rec.damage.is_empty());
        assert_eq!((keys(&again), rec.next_seq.get(&5)), ((0..4).map(|s| (5, s)).collect(), Some(&9)));
        // A version-2 log has no marker to resynchronise by: a bad record ends it, as it always did.
        let record = 8 + 1 + episode(5, 0, 5).encoded_len();
        bytes[HEADER as usize + record + 20] ^= 0xFF;
        fs::write(d.join(FILE), &bytes).unwrap();
        let mut b = EpisodeBuffer::new(1000);
        let (_, rec) = EpisodeLog::open(&d, &mut b).unwrap();
        assert_eq!((keys(&b), rec.damage.len()), (vec![(5, 0)], 0));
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
            push_old_record(&mut bytes, &payload);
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
        push_record(&mut bytes, NO_KEY, &[9, 1, 2, 3]);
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
            ends.push(ends.last().unwrap() + record_len(e) as usize);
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

    /// A log of `n` episodes of actors 1 and 2 in turn (lengths 3 to 9 steps), in `d`: the bytes, and
    /// where each record begins and ends.
    fn many(d: &Path, n: u64) -> (Vec<u8>, Vec<(usize, usize)>, Vec<(u64, u64)>) {
        let _ = fs::remove_dir_all(d);
        let (mut log, _) = EpisodeLog::open(d, &mut EpisodeBuffer::new(1 << 20)).unwrap();
        let mut spans = Vec::new();
        let mut keys = Vec::new();
        for i in 0..n {
            let e = episode(1 + i % 2, i / 2, 3 + (i % 7) as usize);
            let from = log.len_bytes() as usize;
            log.append(&e, false).unwrap();
            spans.push((from, log.len_bytes() as usize));
            keys.push((e.actor_id, e.seq));
        }
        drop(log);
        (fs::read(d.join(FILE)).unwrap(), spans, keys)
    }

    /// Opens the log `bytes` in `d` (written afresh, side files removed): the recovered keys, the recovery,
    /// and the bytes of the side files it wrote, in order.
    fn recover(d: &Path, bytes: &[u8]) -> (Vec<(u64, u64)>, Recovery, Vec<Vec<u8>>) {
        let _ = fs::remove_dir_all(d);
        fs::create_dir_all(d).unwrap();
        fs::write(d.join(FILE), bytes).unwrap();
        let mut b = EpisodeBuffer::new(1 << 20);
        let (log, rec) = EpisodeLog::open(d, &mut b).unwrap_or_else(|e| panic!("open: {e}"));
        drop(log);
        let saved = rec.damage.iter().map(|d| fs::read(d.saved_to.as_ref().unwrap()).unwrap()).collect();
        // Opened again: everything recovered stays, and the damage is gone from the log.
        let mut again = EpisodeBuffer::new(1 << 20);
        let (_, second) = EpisodeLog::open(d, &mut again).unwrap();
        assert_eq!(keys(&again), keys(&b), "a second open holds what the first recovered");
        assert!(second.damage.is_empty() && second.discarded_bytes == 0, "{second:?}");
        (keys(&b), rec, saved)
    }

    /// The keys of the records that `from..to` does not touch.
    fn untouched(spans: &[(usize, usize)], keys: &[(u64, u64)], from: usize, to: usize) -> Vec<(u64, u64)> {
        spans.iter().zip(keys).filter(|((a, b), _)| *b <= from || *a >= to).map(|(_, k)| *k).collect()
    }

    #[test]
    fn flipping_any_byte_of_a_record_in_the_middle_loses_only_that_record() {
        let d = dir("flip-every-byte");
        let (bytes, spans, all) = many(&d, 60);
        let victim = 30;
        let (from, to) = spans[victim];
        for at in from..to {
            let mut damaged = bytes.clone();
            damaged[at] ^= 0xFF;
            let (got, rec, saved) = recover(&d, &damaged);
            let want: Vec<_> = all.iter().enumerate().filter(|(i, _)| *i != victim).map(|(_, k)| *k).collect();
            assert_eq!(got, want, "byte {at} flipped");
            assert_eq!(rec.damage.len(), 1, "byte {at}: {:?}", rec.damage);
            let damage = &rec.damage[0];
            assert_eq!(
                (damage.offset, damage.bytes, damage.records),
                (from as u64, (to - from) as u64, 1),
                "byte {at}"
            );
            assert_eq!(saved[0], damaged[from..to], "byte {at}: the side file holds the damaged bytes");
            // Wherever the flip, the actors' numbering holds: the victim's actor has later episodes.
            assert_eq!(rec.next_seq, BTreeMap::from([(1, 30), (2, 30)]), "byte {at}");
            // With its header whole, the damaged record still names its key; with the header damaged, nothing.
            let want = if at < from + FRAME { vec![] } else { vec![all[victim]] };
            assert_eq!(damage.keys, want, "byte {at}");
        }
        fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn a_zeroed_page_loses_only_the_records_it_touches() {
        let d = dir("zero-page");
        let (bytes, spans, all) = many(&d, 400);
        assert!(bytes.len() > 8 * 4096, "{} bytes", bytes.len());
        // Pages at a spread of offsets, most of them across record boundaries, and one at the header's end.
        // (The tail is another case: bad bytes with no good record after them.)
        let offsets = (HEADER as usize..spans.last().unwrap().0 - 4096).step_by(2789);
        for at in offsets {
            let mut damaged = bytes.clone();
            damaged[at..at + 4096].fill(0);
            let (got, rec, _) = recover(&d, &damaged);
            assert_eq!(got, untouched(&spans, &all, at, at + 4096), "page at {at}");
            let lost: u64 = rec.damage.iter().map(|d| d.bytes).sum();
            assert!(lost >= 4096 && rec.damage.len() == 1, "page at {at}: {:?}", rec.damage);
            assert_eq!(rec.discarded_bytes, 0, "page at {at}");
        }
        fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn a_length_that_points_past_the_end_loses_only_its_record() {
        let d = dir("long-length");
        let (bytes, spans, all) = many(&d, 50);
        let (from, _) = spans[20];
        let mut damaged = bytes.clone();
        damaged[from + 4..from + 8].copy_from_slice(&(bytes.len() as u32 * 2).to_le_bytes());
        let (got, rec, _) = recover(&d, &damaged);
        let want: Vec<_> = all.iter().enumerate().filter(|(i, _)| *i != 20).map(|(_, k)| *k).collect();
        assert_eq!(got, want);
        assert_eq!((rec.damage.len(), rec.damage[0].offset), (1, from as u64));
        // The length checked out too (the header's checksum set right): still only that record.
        let mut frame = damaged[from..from + FRAME - 4].to_vec();
        let crc = crc32c::crc32c(&frame);
        frame.extend_from_slice(&crc.to_le_bytes());
        damaged[from..from + FRAME].copy_from_slice(&frame);
        let (got, rec, _) = recover(&d, &damaged);
        assert_eq!(got, want);
        assert_eq!(rec.damage.len(), 1);
        fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn a_damaged_last_record_is_saved_not_just_cut_and_keeps_its_actors_numbering() {
        let d = dir("damaged-last");
        let (bytes, spans, all) = many(&d, 6);
        // The last record, actor 2's seq 2, with a byte of its payload flipped: no good record after it.
        let (from, to) = spans[5];
        let mut damaged = bytes.clone();
        damaged[to - 3] ^= 0x10;
        let (got, rec, saved) = recover(&d, &damaged);
        assert_eq!(got, all[..5]);
        assert_eq!((rec.discarded_bytes, rec.damage.len(), rec.damage[0].keys.clone()), (0, 1, vec![(2, 2)]));
        assert_eq!(saved[0], damaged[from..to]);
        assert_eq!(rec.next_seq, BTreeMap::from([(1, 3), (2, 3)]), "actor 2 numbers on past its damaged episode");
        // read_contents reports saved damage from the side file.
        let c = read_contents(&d).unwrap();
        assert_eq!((c.saved_damage.len(), c.saved_damage[0].keys.clone()), (1, vec![(2, 2)]));
        assert_eq!(c.saved_damage[0].offset, from as u64);
        fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn read_contents_reports_damage_in_the_log_without_changing_it() {
        let d = dir("contents-damage");
        let (mut bytes, spans, all) = many(&d, 10);
        bytes[spans[4].0 + FRAME + 8] ^= 1;
        fs::write(d.join(FILE), &bytes).unwrap();
        let c = read_contents(&d).unwrap();
        let want: Vec<_> = all.iter().enumerate().filter(|(i, _)| *i != 4).map(|(_, k)| *k).collect();
        assert_eq!(c.episodes, want);
        assert_eq!((c.damage.len(), c.damage[0].keys.clone(), c.damage[0].saved_to.clone()), (1, vec![all[4]], None));
        assert_eq!(fs::read(d.join(FILE)).unwrap(), bytes, "the log is left as it was");
        fs::remove_dir_all(&d).unwrap();
    }
}
