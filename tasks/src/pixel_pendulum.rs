//! `pixel-pendulum`: the `pendulum` task (same dynamics, reward, start and horizon; see
//! [`super::pendulum`]) observed through one grey-scale frame and nothing else.
//!
//! Constants:
//! - The frame (default 32×32) shows the world square `[-1.2, 1.2]^2`: the rod of length 1 from the pivot
//!   at the centre, drawn as a segment of radius `0.08` and intensity `1.0`, `theta = 0` pointing up, and a
//!   pivot disc of radius `0.1` at intensity `0.5`. Background 0.
//! - Observation: the frame; `full` appends `[cos theta, sin theta, theta_dot]`.
//! - Success: as `pendulum`.

use super::pendulum::{HORIZON, PendulumCore};
use super::raster::Canvas;
use super::{Clock, FrameShape, StepOutcome, Task, TaskError, TaskName, TaskSpec};

pub const EXTENT: f64 = 1.2;

#[derive(Debug)]
pub struct PixelPendulum {
    core: PendulumCore,
    clock: Clock,
    size: usize,
}

impl PixelPendulum {
    pub fn new(full: bool, size: usize) -> Result<Self, TaskError> {
        let core = PendulumCore::new(TaskName::PixelPendulum)?;
        let spec = TaskSpec {
            name: TaskName::PixelPendulum,
            full,
            obs_dim: size * size + if full { 3 } else { 0 },
            act_dim: 1,
            horizon: HORIZON,
            control_dt: core.control_dt(),
            frame: Some(FrameShape { height: size, width: size }),
        };
        Ok(PixelPendulum { core, clock: Clock::new(spec), size })
    }

    /// The angle and angular speed of the underlying pendulum.
    pub fn state(&self) -> (f64, f64) {
        self.core.state()
    }

    fn observe(&self, obs: &mut [f32]) {
        let (theta, theta_dot) = self.core.state();
        let (frame, extra) = obs.split_at_mut(self.size * self.size);
        let mut canvas = Canvas::new(frame, self.size, EXTENT);
        canvas.segment([0.0, 0.0], [theta.sin(), theta.cos()], 0.08, 1.0);
        canvas.disc([0.0, 0.0], 0.1, 0.5);
        if self.clock.spec().full {
            extra[0] = theta.cos() as f32;
            extra[1] = theta.sin() as f32;
            extra[2] = theta_dot as f32;
        }
    }
}

impl Task for PixelPendulum {
    fn spec(&self) -> &TaskSpec {
        self.clock.spec()
    }

    fn reset(&mut self, seed: u64, obs: &mut [f32]) -> Result<(), TaskError> {
        self.clock.reset(obs)?;
        self.core.reset(seed);
        self.observe(obs);
        Ok(())
    }

    fn step(&mut self, action: &[f32], obs: &mut [f32]) -> Result<StepOutcome, TaskError> {
        let mut a = [0.0; 1];
        let a = self.clock.begin_step(action, obs, &mut a)?;
        let r = self.core.step(a[0]);
        self.observe(obs);
        Ok(self.clock.end_step(r, None))
    }

    fn success(&self) -> Option<bool> {
        Some(self.core.state().0.cos() > 0.95)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_frame_shows_where_the_rod_points() {
        let mut p = PixelPendulum::new(false, 32).unwrap();
        let mut obs = vec![0.0f32; 32 * 32];
        p.reset(0, &mut obs).unwrap();
        p.core.set_state(0.0, 0.0);
        p.observe(&mut obs);
        let upper: f32 = obs[..16 * 32].iter().sum();
        let lower: f32 = obs[16 * 32..].iter().sum();
        assert!(upper > 5.0 * lower, "upright rod: upper {upper}, lower {lower}");
        p.core.set_state(std::f64::consts::PI, 0.0);
        p.observe(&mut obs);
        let upper2: f32 = obs[..16 * 32].iter().sum();
        let lower2: f32 = obs[16 * 32..].iter().sum();
        assert!(lower2 > 5.0 * upper2, "hanging rod: upper {upper2}, lower {lower2}");
    }
}
