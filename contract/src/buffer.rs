//! [`EpisodeBuffer`]: whole episodes in memory, capacity counted in steps, the oldest evicted first,
//! resends of a stored `(actor_id, seq)` ignored, uniform or length-proportional sampling, and its binary
//! encoding for checkpoints. The replay server keeps one behind its log; the embedded trainer uses one
//! directly.

use std::collections::{HashSet, VecDeque};
use std::sync::Arc;

use crate::{DecodeError, Episode, EpisodeError, Sampling};

/// How an insert went.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Inserted {
    /// Stored; `evicted` older episodes were dropped to make room.
    Stored { evicted: usize },
    /// An episode with the same `(actor_id, seq)` is already stored (a resend): nothing changed.
    Duplicate,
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
    use crate::MAX_ACT_DIM;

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
