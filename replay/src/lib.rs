//! hippo's episode replay.
//!
//! - [`Episode`]: one whole episode as an actor recorded it, keyed `(actor_id, seq)`.
//! - [`EpisodeBuffer`]: the in-memory store: capacity counted in steps, oldest episodes evicted first,
//!   resends of a stored key ignored, uniform or length-proportional sampling of whole episodes.
//!
//! The embedded mode uses the buffer directly; the replay server wraps the same buffer.

pub mod ipc;
pub mod log;
pub mod net;
pub mod server;

use std::collections::{HashSet, VecDeque};
use std::sync::Arc;

use serde::{Deserialize, Serialize};

/// One whole episode: `o_1 .. o_{T+1}`, `a_1 .. a_T`, `r_1 .. r_T`, and how it ended.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Episode {
    /// Which actor recorded it; with `seq` the key that makes a resend harmless.
    pub actor_id: u64,
    /// The actor's episode counter.
    pub seq: u64,
    /// The snapshot version that acted (for staleness statistics).
    pub policy_version: u64,
    pub obs_dim: usize,
    pub act_dim: usize,
    /// `(len + 1) * obs_dim` values: every observation including the one after the last step.
    pub observations: Vec<f32>,
    /// `len * act_dim` values, as applied (after noise).
    pub actions: Vec<f32>,
    /// `len` values.
    pub rewards: Vec<f32>,
    /// The last step reached a terminal state (no bootstrap).
    pub terminated: bool,
    /// The last step hit the time limit (bootstrap).
    pub truncated: bool,
}

/// The largest observation width, action width and episode length stored (and read back from the log).
pub const MAX_OBS_DIM: usize = 1 << 24;
pub const MAX_ACT_DIM: usize = 1 << 16;
pub const MAX_STEPS: usize = 1 << 24;

/// Why an episode was refused. Nothing is stored when any of these is returned.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EpisodeError {
    #[error("episode has no steps")]
    Empty,
    #[error("obs_dim and act_dim must be positive (got {obs_dim} and {act_dim})")]
    ZeroDim { obs_dim: usize, act_dim: usize },
    #[error(
        "obs_dim {obs_dim}, act_dim {act_dim} or {steps} steps exceeds the largest episode stored \
         ({MAX_OBS_DIM}, {MAX_ACT_DIM}, {MAX_STEPS})"
    )]
    TooLarge { obs_dim: usize, act_dim: usize, steps: usize },
    #[error("seq must be below {}", u64::MAX)]
    LastSeq,
    #[error("{field} has {got} values, expected {expected} for {steps} steps")]
    Length { field: &'static str, got: usize, expected: usize, steps: usize },
    #[error("{field}[{index}] = {value} is not finite")]
    NonFinite { field: &'static str, index: usize, value: f32 },
    #[error("an episode must end terminated or truncated (or both unset for a partial episode), not both")]
    BothEnds,
    #[error("episode of {steps} steps exceeds the buffer capacity of {capacity} steps")]
    TooLong { steps: usize, capacity: usize },
    #[error("episode has obs_dim {got_obs}, act_dim {got_act}; this buffer holds {want_obs}, {want_act}")]
    Shape { got_obs: usize, got_act: usize, want_obs: usize, want_act: usize },
}

impl Episode {
    /// Number of steps `T`.
    pub fn len(&self) -> usize {
        self.rewards.len()
    }

    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }

    /// Observation `o_{t+1}` (0-based `t`: `obs(0)` is `o_1`).
    pub fn obs(&self, t: usize) -> &[f32] {
        &self.observations[t * self.obs_dim..(t + 1) * self.obs_dim]
    }

    pub fn action(&self, t: usize) -> &[f32] {
        &self.actions[t * self.act_dim..(t + 1) * self.act_dim]
    }

    pub fn total_reward(&self) -> f64 {
        self.rewards.iter().map(|&r| f64::from(r)).sum()
    }

    /// Checks sizes, finiteness and the end flags.
    pub fn validate(&self) -> Result<(), EpisodeError> {
        let steps = self.len();
        if steps == 0 {
            return Err(EpisodeError::Empty);
        }
        if self.obs_dim == 0 || self.act_dim == 0 {
            return Err(EpisodeError::ZeroDim { obs_dim: self.obs_dim, act_dim: self.act_dim });
        }
        // What the log's decoder reads back: an episode stored beyond these could not be recovered.
        if self.obs_dim > MAX_OBS_DIM || self.act_dim > MAX_ACT_DIM || steps > MAX_STEPS {
            return Err(EpisodeError::TooLarge { obs_dim: self.obs_dim, act_dim: self.act_dim, steps });
        }
        // The next sequence number after it must exist.
        if self.seq == u64::MAX {
            return Err(EpisodeError::LastSeq);
        }
        let check_len = |field, got, expected| {
            if got == expected { Ok(()) } else { Err(EpisodeError::Length { field, got, expected, steps }) }
        };
        check_len("observations", self.observations.len(), (steps + 1) * self.obs_dim)?;
        check_len("actions", self.actions.len(), steps * self.act_dim)?;
        for (field, values) in
            [("observations", &self.observations), ("actions", &self.actions), ("rewards", &self.rewards)]
        {
            if let Some((index, &value)) = values.iter().enumerate().find(|(_, v)| !v.is_finite()) {
                return Err(EpisodeError::NonFinite { field, index, value });
            }
        }
        if self.terminated && self.truncated {
            return Err(EpisodeError::BothEnds);
        }
        Ok(())
    }
}

/// How an insert went.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Inserted {
    /// Stored; `evicted` older episodes were dropped to make room.
    Stored { evicted: usize },
    /// An episode with the same `(actor_id, seq)` is already stored (a resend): nothing changed.
    Duplicate,
}

/// How episodes are drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Sampling {
    /// Every stored episode equally likely.
    #[default]
    Uniform,
    /// Episodes drawn with probability proportional to their length (every step equally likely).
    LengthProportional,
}

/// Whole episodes in memory, capacity in steps, FIFO eviction.
#[derive(Debug, Clone)]
pub struct EpisodeBuffer {
    capacity_steps: usize,
    episodes: VecDeque<Arc<Episode>>,
    keys: HashSet<(u64, u64)>,
    steps: usize,
    /// Episodes and steps ever stored (evicted ones included): the rate limiter counts these.
    inserted_episodes: u64,
    inserted_steps: u64,
    /// The shape every stored episode has (set by the first insert).
    shape: Option<(usize, usize)>,
}

impl EpisodeBuffer {
    pub fn new(capacity_steps: usize) -> Self {
        EpisodeBuffer {
            capacity_steps,
            episodes: VecDeque::new(),
            keys: HashSet::new(),
            steps: 0,
            inserted_episodes: 0,
            inserted_steps: 0,
            shape: None,
        }
    }

    /// Whether `episode` would be accepted (valid, fits, has this buffer's shape), without storing it.
    pub fn check(&self, episode: &Episode) -> Result<(), EpisodeError> {
        episode.validate()?;
        if episode.len() > self.capacity_steps {
            return Err(EpisodeError::TooLong { steps: episode.len(), capacity: self.capacity_steps });
        }
        if let Some((want_obs, want_act)) = self.shape
            && (episode.obs_dim, episode.act_dim) != (want_obs, want_act)
        {
            return Err(EpisodeError::Shape { got_obs: episode.obs_dim, got_act: episode.act_dim, want_obs, want_act });
        }
        Ok(())
    }

    /// Validates and stores `episode`, evicting the oldest episodes until it fits.
    pub fn insert(&mut self, episode: Episode) -> Result<Inserted, EpisodeError> {
        self.check(&episode)?;
        let key = (episode.actor_id, episode.seq);
        if self.keys.contains(&key) {
            return Ok(Inserted::Duplicate);
        }
        self.shape = Some((episode.obs_dim, episode.act_dim));
        let mut evicted = 0;
        while self.steps + episode.len() > self.capacity_steps {
            let Some(old) = self.episodes.pop_front() else { break };
            self.steps -= old.len();
            self.keys.remove(&(old.actor_id, old.seq));
            evicted += 1;
        }
        self.steps += episode.len();
        self.inserted_episodes += 1;
        self.inserted_steps += episode.len() as u64;
        self.keys.insert(key);
        self.episodes.push_back(Arc::new(episode));
        Ok(Inserted::Stored { evicted })
    }

    pub fn len(&self) -> usize {
        self.episodes.len()
    }

    pub fn is_empty(&self) -> bool {
        self.episodes.is_empty()
    }

    /// Steps currently stored.
    pub fn steps(&self) -> usize {
        self.steps
    }

    pub fn capacity_steps(&self) -> usize {
        self.capacity_steps
    }

    pub fn inserted_episodes(&self) -> u64 {
        self.inserted_episodes
    }

    pub fn inserted_steps(&self) -> u64 {
        self.inserted_steps
    }

    pub fn contains(&self, actor_id: u64, seq: u64) -> bool {
        self.keys.contains(&(actor_id, seq))
    }

    /// Stored episodes, oldest first.
    pub fn iter(&self) -> impl Iterator<Item = &Arc<Episode>> {
        self.episodes.iter()
    }

    /// Draws `n` episodes with replacement. `uniform(k)` must return a uniform integer in `0..k`; the
    /// caller owns the randomness so that its state can be checkpointed. Empty when the buffer is.
    pub fn sample(&self, n: usize, how: Sampling, mut uniform: impl FnMut(u64) -> u64) -> Vec<Arc<Episode>> {
        if self.episodes.is_empty() {
            return Vec::new();
        }
        (0..n)
            .map(|_| match how {
                Sampling::Uniform => {
                    let i = uniform(self.episodes.len() as u64) as usize;
                    Arc::clone(&self.episodes[i.min(self.episodes.len() - 1)])
                }
                Sampling::LengthProportional => {
                    let mut step = uniform(self.steps as u64) as usize;
                    let mut chosen = self.episodes.back();
                    for e in &self.episodes {
                        if step < e.len() {
                            chosen = Some(e);
                            break;
                        }
                        step -= e.len();
                    }
                    // `chosen` is Some: the buffer is not empty (checked above).
                    Arc::clone(chosen.unwrap_or(&self.episodes[0]))
                }
            })
            .collect()
    }
}

/// Magic bytes and version of the binary episode encoding of [`EpisodeBuffer::write_to`].
const MAGIC: &[u8; 8] = b"HIPPOREP";
const VERSION: u32 = 1;

impl Episode {
    /// Appends the binary encoding of this episode (little-endian; see [`EpisodeBuffer::write_to`]).
    pub fn encode(&self, out: &mut Vec<u8>) {
        for v in
            [self.actor_id, self.seq, self.policy_version, self.obs_dim as u64, self.act_dim as u64, self.len() as u64]
        {
            out.extend_from_slice(&v.to_le_bytes());
        }
        out.push(u8::from(self.terminated) | (u8::from(self.truncated) << 1));
        for v in self.observations.iter().chain(&self.actions).chain(&self.rewards) {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }

    /// Decodes one episode from the front of `bytes`; returns it and the bytes it used. The result is
    /// validated like any inserted episode.
    pub fn decode(bytes: &[u8]) -> Result<(Episode, usize), DecodeError> {
        let mut pos = 0;
        let u64_at = |pos: &mut usize| -> Result<u64, DecodeError> {
            let b = bytes.get(*pos..*pos + 8).ok_or(DecodeError::Truncated)?;
            *pos += 8;
            Ok(u64::from_le_bytes(b.try_into().map_err(|_| DecodeError::Truncated)?))
        };
        let [actor_id, seq, policy_version, obs_dim, act_dim, len] = [(); 6].map(|_| u64_at(&mut pos));
        let (obs_dim, act_dim, len) = (obs_dim? as usize, act_dim? as usize, len? as usize);
        if obs_dim > MAX_OBS_DIM || act_dim > MAX_ACT_DIM || len > MAX_STEPS {
            return Err(DecodeError::Implausible { obs_dim, act_dim, len });
        }
        let flags = *bytes.get(pos).ok_or(DecodeError::Truncated)?;
        pos += 1;
        let mut floats = |n: usize| -> Result<Vec<f32>, DecodeError> {
            let b = bytes.get(pos..pos + 4 * n).ok_or(DecodeError::Truncated)?;
            pos += 4 * n;
            Ok(b.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect())
        };
        let observations = floats((len + 1) * obs_dim)?;
        let actions = floats(len * act_dim)?;
        let rewards = floats(len)?;
        let e = Episode {
            actor_id: actor_id?,
            seq: seq?,
            policy_version: policy_version?,
            obs_dim,
            act_dim,
            observations,
            actions,
            rewards,
            terminated: flags & 1 != 0,
            truncated: flags & 2 != 0,
        };
        e.validate().map_err(DecodeError::Invalid)?;
        Ok((e, pos))
    }
}

/// Why bytes could not be read back as episodes.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DecodeError {
    #[error("the data ends in the middle of an episode")]
    Truncated,
    #[error("not a hippo replay file (bad magic or version)")]
    Header,
    #[error("implausible episode sizes (obs_dim {obs_dim}, act_dim {act_dim}, {len} steps)")]
    Implausible { obs_dim: usize, act_dim: usize, len: usize },
    #[error("stored episode is invalid: {0}")]
    Invalid(EpisodeError),
}

impl EpisodeBuffer {
    /// Writes every stored episode, oldest first: `HIPPOREP`, a `u32` version, a `u64` count, then each
    /// episode as [`Episode::encode`] lays it out.
    pub fn write_to(&self, out: &mut impl std::io::Write) -> std::io::Result<()> {
        let mut buf = Vec::with_capacity(16 + self.steps * 16);
        buf.extend_from_slice(MAGIC);
        buf.extend_from_slice(&VERSION.to_le_bytes());
        buf.extend_from_slice(&(self.episodes.len() as u64).to_le_bytes());
        for e in &self.episodes {
            e.encode(&mut buf);
        }
        out.write_all(&buf)
    }

    /// Inserts the episodes that [`EpisodeBuffer::write_to`] wrote; returns how many were stored.
    pub fn read_from(&mut self, bytes: &[u8]) -> Result<usize, DecodeError> {
        if bytes.len() < 20 || &bytes[..8] != MAGIC || bytes[8..12] != VERSION.to_le_bytes() {
            return Err(DecodeError::Header);
        }
        let count = u64::from_le_bytes(bytes[12..20].try_into().map_err(|_| DecodeError::Header)?);
        let mut pos = 20;
        let mut episodes = Vec::new();
        for _ in 0..count {
            let (e, used) = Episode::decode(&bytes[pos..])?;
            pos += used;
            episodes.push(e);
        }
        let mut stored = 0;
        for e in episodes {
            if matches!(self.insert(e), Ok(Inserted::Stored { .. })) {
                stored += 1;
            }
        }
        Ok(stored)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(crate) fn episode(actor_id: u64, seq: u64, steps: usize) -> Episode {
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
    fn capacity_is_in_steps_and_eviction_is_fifo() {
        let mut b = EpisodeBuffer::new(100);
        for seq in 0..5 {
            assert_eq!(b.insert(episode(1, seq, 30)).unwrap(), Inserted::Stored { evicted: usize::from(seq >= 3) });
        }
        assert_eq!((b.len(), b.steps()), (3, 90));
        assert!(!b.contains(1, 1) && b.contains(1, 2) && b.contains(1, 4));
        assert_eq!(b.inserted_steps(), 150);
    }

    #[test]
    fn resends_are_stored_once() {
        let mut b = EpisodeBuffer::new(100);
        b.insert(episode(7, 0, 10)).unwrap();
        assert_eq!(b.insert(episode(7, 0, 10)).unwrap(), Inserted::Duplicate);
        assert_eq!(b.insert(episode(8, 0, 10)).unwrap(), Inserted::Stored { evicted: 0 });
        assert_eq!((b.len(), b.steps(), b.inserted_episodes()), (2, 20, 2));
    }

    #[test]
    fn bad_episodes_are_refused_and_nothing_is_stored() {
        let mut b = EpisodeBuffer::new(100);
        let mut short = episode(1, 0, 10);
        short.observations.pop();
        assert!(matches!(b.insert(short), Err(EpisodeError::Length { field: "observations", .. })));
        let mut nan = episode(1, 1, 10);
        nan.rewards[3] = f32::NAN;
        let err = b.insert(nan).unwrap_err();
        assert_eq!(err.to_string(), "rewards[3] = NaN is not finite");
        assert!(matches!(b.insert(episode(1, 2, 101)), Err(EpisodeError::TooLong { .. })));
        let mut both = episode(1, 3, 5);
        both.terminated = true;
        assert_eq!(b.insert(both), Err(EpisodeError::BothEnds));
        // Wider than the log could read back (one step, so it fits the capacity).
        let mut wide = episode(1, 6, 1);
        wide.act_dim = MAX_ACT_DIM + 1;
        wide.actions = vec![0.0; MAX_ACT_DIM + 1];
        assert!(matches!(b.insert(wide), Err(EpisodeError::TooLarge { .. })));
        assert_eq!(b.insert(episode(1, u64::MAX, 5)), Err(EpisodeError::LastSeq));
        assert!(b.is_empty());
        b.insert(episode(1, 4, 5)).unwrap();
        let mut other = episode(1, 5, 5);
        other.obs_dim = 1;
        other.observations.truncate(6);
        assert!(matches!(b.insert(other), Err(EpisodeError::Shape { .. })));
        assert_eq!(b.len(), 1);
    }

    #[test]
    fn the_binary_encoding_round_trips_and_refuses_damage() {
        let mut b = EpisodeBuffer::new(1000);
        b.insert(episode(1, 0, 10)).unwrap();
        let mut term = episode(2, 5, 7);
        (term.terminated, term.truncated) = (true, false);
        b.insert(term).unwrap();
        let mut bytes = Vec::new();
        b.write_to(&mut bytes).unwrap();
        let mut c = EpisodeBuffer::new(1000);
        assert_eq!(c.read_from(&bytes).unwrap(), 2);
        let (x, y): (Vec<_>, Vec<_>) = (b.iter().collect(), c.iter().collect());
        assert_eq!(x, y);
        assert_eq!(EpisodeBuffer::new(10).read_from(&bytes[..bytes.len() - 3]), Err(DecodeError::Truncated));
        assert_eq!(EpisodeBuffer::new(10).read_from(b"garbage garbage garbage"), Err(DecodeError::Header));
    }

    #[test]
    fn length_proportional_sampling_favours_long_episodes() {
        let mut b = EpisodeBuffer::new(1000);
        b.insert(episode(1, 0, 10)).unwrap();
        b.insert(episode(1, 1, 90)).unwrap();
        let mut state = 1u64;
        let mut lcg = |k: u64| {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (state >> 33) % k
        };
        let long = b.sample(2000, Sampling::LengthProportional, &mut lcg).iter().filter(|e| e.len() == 90).count();
        assert!((1700..1900).contains(&long), "{long}");
        let long_uniform = b.sample(2000, Sampling::Uniform, &mut lcg).iter().filter(|e| e.len() == 90).count();
        assert!((900..1100).contains(&long_uniform), "{long_uniform}");
    }
}
