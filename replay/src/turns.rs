//! Turns at the samples-per-insert limiter: which actor's insert goes first when the limiter lets one
//! through.
//!
//! While the sampler lags, the limiter admits an insert only as often as sampling allows (at 800 samples
//! per insert, a learner drawing 300 episodes a second admits one insert every few seconds). Without turns,
//! whichever thread takes the lock first after a sample wins: an insert already waiting is woken inside
//! the lock and wins nearly every time, so an actor whose requests come in anew (an iceoryx2 request
//! after "held back", a gRPC resend after a backoff) can store nearly nothing. With turns, actors are
//! served in the order they began to wait: an insert passes only when no actor ahead of it is still
//! waiting, and its actor then goes to the back of the line.
//!
//! An actor keeps its place while it is away briefly (between an iceoryx2 answer "held back" and its
//! resend, or in a gRPC actor's backoff) but does not hold up the others meanwhile: only actors seen
//! waiting within [`ACTIVE`] count as ahead. One not seen for [`KEPT`] (stopped, or killed) loses its place.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

/// An actor seen waiting within this long is waiting now: the actors behind it let it go first.
pub const ACTIVE: Duration = Duration::from_secs(1);
/// An actor not seen waiting for this long loses its place in line.
pub const KEPT: Duration = Duration::from_secs(30);

/// The actors waiting at the limiter, in the order they began to wait, each with when it was last seen.
#[derive(Debug, Default)]
pub struct Turns {
    line: VecDeque<(u64, Instant)>,
}

impl Turns {
    /// Whether `actor`'s insert may pass now, were the limiter open: no actor ahead of it in line is
    /// waiting. Notes `actor` as waiting (at the back of the line if it was not in it) when it may not.
    pub fn may_go(&mut self, actor: u64, now: Instant) -> bool {
        self.line.retain(|&(_, seen)| now.saturating_duration_since(seen) < KEPT);
        let ahead = self.line.iter().take_while(|&&(a, _)| a != actor);
        let blocked = ahead.clone().any(|&(_, seen)| now.saturating_duration_since(seen) < ACTIVE);
        if blocked {
            self.waits(actor, now);
        }
        !blocked
    }

    /// Notes `actor` as waiting: at the back of the line if it was not in it, keeping its place if it was.
    pub fn waits(&mut self, actor: u64, now: Instant) {
        match self.line.iter_mut().find(|(a, _)| *a == actor) {
            Some(entry) => entry.1 = now,
            None => self.line.push_back((actor, now)),
        }
    }

    /// `actor`'s insert passed: it leaves the line (and joins it again at the back when it next waits).
    pub fn went(&mut self, actor: u64) {
        self.line.retain(|&(a, _)| a != actor);
    }

    /// The actors in line, first first.
    pub fn waiting(&self) -> impl Iterator<Item = u64> + '_ {
        self.line.iter().map(|&(a, _)| a)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn actors_go_in_the_order_they_began_to_wait_and_then_join_the_back_of_the_line() {
        let t0 = Instant::now();
        let mut turns = Turns::default();
        for a in [7, 3, 9] {
            turns.waits(a, t0);
        }
        // Only the first may go; the others keep their places.
        assert!(!turns.may_go(3, t0) && !turns.may_go(9, t0));
        assert!(turns.may_go(7, t0));
        turns.went(7);
        turns.waits(7, t0);
        assert_eq!(turns.waiting().collect::<Vec<_>>(), [3, 9, 7]);
        assert!(!turns.may_go(7, t0) && turns.may_go(3, t0));
    }

    #[test]
    fn a_newcomer_waits_behind_an_actor_already_waiting_and_goes_at_once_into_an_empty_line() {
        let t0 = Instant::now();
        let mut turns = Turns::default();
        assert!(turns.may_go(1, t0), "nobody waits: the limiter alone decides");
        turns.waits(1, t0);
        assert!(!turns.may_go(2, t0));
        assert_eq!(turns.waiting().collect::<Vec<_>>(), [1, 2]);
    }

    #[test]
    fn an_actor_away_briefly_keeps_its_place_without_holding_up_the_others_and_one_away_long_loses_it() {
        let t0 = Instant::now();
        let mut turns = Turns::default();
        turns.waits(1, t0);
        turns.waits(2, t0);
        // Actor 1 is in a backoff: 2 s later, 2 may go, and 1 is still first in line.
        let later = t0 + Duration::from_secs(2);
        turns.waits(2, later);
        assert!(turns.may_go(2, later));
        turns.went(2);
        turns.waits(2, later);
        assert_eq!(turns.waiting().collect::<Vec<_>>(), [1, 2]);
        // Back, 1 goes first again.
        let back = t0 + Duration::from_secs(5);
        turns.waits(1, back);
        turns.waits(2, back);
        assert!(turns.may_go(1, back) && !turns.may_go(2, back));
        // Gone for good: after KEPT it no longer holds a place.
        let gone = back + KEPT;
        turns.waits(2, gone);
        assert!(turns.may_go(2, gone));
        assert_eq!(turns.waiting().collect::<Vec<_>>(), [2]);
    }
}
