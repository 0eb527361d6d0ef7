//! `watermaze`: the Morris water maze. Find an invisible platform, and after being moved away find it again,
//! faster, from memory. Plain Rust, no MuJoCo.
//!
//! Constants:
//! - Circular tank of radius `1` centred at the origin; a circular platform of radius `0.2` whose centre is
//!   drawn uniformly in the disc of radius `0.8` each episode (so it lies fully inside the tank).
//! - The agent is a point mass controlled by acceleration: action in `[-1, 1]^2`, acceleration `2 a` m/s^2,
//!   linear drag `0.5 /s`, step `dt = 0.1 s` (semi-implicit Euler:
//!   `v <- v + (2 a - 0.5 v) dt`, `p <- p + v dt`). At the wall it stops: the position is put back on the
//!   wall and the velocity is zeroed.
//! - Start: position uniform in the tank at least `0.4` from the platform's centre, at rest.
//! - Reward after the step: `+1` while on the platform (`|p - c| <= 0.2`), else `0`.
//! - After 5 steps on the platform (counted since the last relocation) the agent is moved, at the end of
//!   that 5th step, to a new random place drawn as at the start; the platform stays. That step's
//!   observation shows the new place, and it carries the event [`TaskEvent::Relocated`]; a step that lands
//!   on the platform for the first time since the last relocation carries [`TaskEvent::GoalReached`].
//! - Horizon `T = 200`.
//! - Observation: `[x, y, vx, vy, on_platform]`; `full` adds the platform centre `[cx, cy]`.
//! - Success: the platform was reached at least once.

use super::rng::SplitMix64;
use super::{Clock, StepOutcome, Task, TaskError, TaskEvent, TaskName, TaskSpec};

pub const HORIZON: usize = 200;
pub const TANK_RADIUS: f64 = 1.0;
pub const PLATFORM_RADIUS: f64 = 0.2;
pub const MAX_ACCEL: f64 = 2.0;
pub const DRAG: f64 = 0.5;
pub const DT: f64 = 0.1;
pub const STEPS_ON_PLATFORM: usize = 5;
/// Starts and relocations keep at least this distance from the platform's centre.
pub const MIN_START_DISTANCE: f64 = 0.4;

/// Where the platform of the episode started with `seed` lies (the first draw of the episode's
/// generator), for plots of trajectories on the partially observed task, which never shows it.
pub fn platform_for_seed(seed: u64) -> [f64; 2] {
    SplitMix64::new(seed).in_disc(TANK_RADIUS - PLATFORM_RADIUS)
}

#[derive(Debug)]
pub struct Watermaze {
    clock: Clock,
    rng: SplitMix64,
    pos: [f64; 2],
    vel: [f64; 2],
    platform: [f64; 2],
    steps_on_platform: usize,
    reached: bool,
}

impl Watermaze {
    pub fn new(full: bool) -> Self {
        let spec = TaskSpec {
            name: TaskName::Watermaze,
            full,
            obs_dim: if full { 7 } else { 5 },
            act_dim: 2,
            horizon: HORIZON,
            control_dt: DT,
            frame: None,
        };
        Watermaze {
            clock: Clock::new(spec),
            rng: SplitMix64::new(0),
            pos: [0.0; 2],
            vel: [0.0; 2],
            platform: [0.0; 2],
            steps_on_platform: 0,
            reached: false,
        }
    }

    pub fn platform(&self) -> [f64; 2] {
        self.platform
    }

    pub fn position(&self) -> [f64; 2] {
        self.pos
    }

    /// Puts the agent at `pos` with velocity `vel` (for tests and scripted checks).
    pub fn place(&mut self, pos: [f64; 2], vel: [f64; 2]) {
        self.pos = pos;
        self.vel = vel;
    }

    fn on_platform(&self) -> bool {
        (self.pos[0] - self.platform[0]).hypot(self.pos[1] - self.platform[1]) <= PLATFORM_RADIUS
    }

    fn relocate(&mut self) {
        loop {
            let p = self.rng.in_disc(TANK_RADIUS);
            if (p[0] - self.platform[0]).hypot(p[1] - self.platform[1]) >= MIN_START_DISTANCE {
                self.pos = p;
                self.vel = [0.0; 2];
                return;
            }
        }
    }

    fn observe(&self, obs: &mut [f32]) {
        obs[0] = self.pos[0] as f32;
        obs[1] = self.pos[1] as f32;
        obs[2] = self.vel[0] as f32;
        obs[3] = self.vel[1] as f32;
        obs[4] = if self.on_platform() { 1.0 } else { 0.0 };
        if self.clock.spec().full {
            obs[5] = self.platform[0] as f32;
            obs[6] = self.platform[1] as f32;
        }
    }
}

impl Task for Watermaze {
    fn spec(&self) -> &TaskSpec {
        self.clock.spec()
    }

    fn reset(&mut self, seed: u64, obs: &mut [f32]) -> Result<(), TaskError> {
        self.clock.reset(obs)?;
        self.rng = SplitMix64::new(seed);
        self.platform = self.rng.in_disc(TANK_RADIUS - PLATFORM_RADIUS);
        self.steps_on_platform = 0;
        self.reached = false;
        self.relocate();
        self.observe(obs);
        Ok(())
    }

    fn step(&mut self, action: &[f32], obs: &mut [f32]) -> Result<StepOutcome, TaskError> {
        let mut a = [0.0; 2];
        let a = self.clock.begin_step(action, obs, &mut a)?;
        for i in 0..2 {
            self.vel[i] += (MAX_ACCEL * a[i] - DRAG * self.vel[i]) * DT;
            self.pos[i] += self.vel[i] * DT;
        }
        let r = self.pos[0].hypot(self.pos[1]);
        if r > TANK_RADIUS {
            self.pos = [self.pos[0] * TANK_RADIUS / r, self.pos[1] * TANK_RADIUS / r];
            self.vel = [0.0; 2];
        }
        let mut event = None;
        let mut reward = 0.0;
        if self.on_platform() {
            reward = 1.0;
            if self.steps_on_platform == 0 {
                event = Some(TaskEvent::GoalReached);
                self.reached = true;
            }
            self.steps_on_platform += 1;
            if self.steps_on_platform >= STEPS_ON_PLATFORM {
                self.steps_on_platform = 0;
                self.relocate();
                event = Some(TaskEvent::Relocated);
            }
        }
        self.observe(obs);
        Ok(self.clock.end_step(reward, event))
    }

    fn success(&self) -> Option<bool> {
        Some(self.reached)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dynamics_and_wall_follow_the_documented_update() {
        let mut w = Watermaze::new(true);
        let mut obs = [0.0f32; 7];
        w.reset(1, &mut obs).unwrap();
        w.place([0.0, 0.0], [0.1, -0.2]);
        w.step(&[0.5, 1.0], &mut obs).unwrap();
        let vx = 0.1 + (2.0 * 0.5 - 0.5 * 0.1) * 0.1;
        let vy = -0.2 + (2.0 * 1.0 + 0.5 * 0.2) * 0.1;
        assert!((w.vel[0] - vx).abs() < 1e-12 && (w.vel[1] - vy).abs() < 1e-12);
        assert!((w.pos[0] - vx * 0.1).abs() < 1e-12 && (w.pos[1] - vy * 0.1).abs() < 1e-12);
        // Driving into the wall stops the agent on it.
        w.place([0.99, 0.0], [1.0, 0.0]);
        w.step(&[1.0, 0.0], &mut obs).unwrap();
        assert_eq!(w.vel, [0.0, 0.0]);
        assert!((w.pos[0].hypot(w.pos[1]) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn the_platform_of_a_seed_is_the_one_the_full_variant_shows() {
        let mut w = Watermaze::new(true);
        let mut obs = [0.0f32; 7];
        for seed in [0, 7, 123_456] {
            w.reset(seed, &mut obs).unwrap();
            let c = platform_for_seed(seed);
            assert_eq!([obs[5], obs[6]], [c[0] as f32, c[1] as f32]);
        }
        assert_ne!(platform_for_seed(1), platform_for_seed(2));
    }
}
