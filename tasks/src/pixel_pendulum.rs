//! `pixel-pendulum`: the `pendulum` task (same dynamics, reward, start and horizon; see
//! [`super::pendulum`]) observed through one grey-scale frame and nothing else.
//!
//! Constants:
//! - The frame (default 32×32) shows the world square `[-1.2, 1.2]^2`: the rod of length 1 from the pivot
//!   at the centre, drawn as a segment of radius `0.08` and intensity `1.0`, `theta = 0` pointing up, and a
//!   pivot disc of radius `0.1` at intensity `0.5`. Background 0.
//! - Observation: the frame; `full` appends `[cos theta, sin theta, theta_dot]`.
//! - Success: as `pendulum`.

use super::pendulum::{PendulumTask, View};
use super::raster::Canvas;
use super::{FrameShape, TaskError, TaskName};

pub const EXTENT: f64 = 1.2;

/// `pixel-pendulum`'s view: the frame (`size`×`size`), and `[cos theta, sin theta, theta_dot]` after it in
/// the `full` variant.
#[derive(Debug, Clone, Copy)]
pub struct Frame {
    size: usize,
}

impl View for Frame {
    fn observe(&self, theta: f64, theta_dot: f64, full: bool, obs: &mut [f32]) {
        let (frame, extra) = obs.split_at_mut(self.size * self.size);
        let mut canvas = Canvas::new(frame, self.size, EXTENT);
        canvas.segment([0.0, 0.0], [theta.sin(), theta.cos()], 0.08, 1.0);
        canvas.disc([0.0, 0.0], 0.1, 0.5);
        if full {
            extra[0] = theta.cos() as f32;
            extra[1] = theta.sin() as f32;
            extra[2] = theta_dot as f32;
        }
    }
}

/// The pendulum seen through its frame (see the module docs).
pub type PixelPendulum = PendulumTask<Frame>;

impl PixelPendulum {
    pub fn new(full: bool, size: usize) -> Result<Self, TaskError> {
        let obs_dim = size * size + if full { 3 } else { 0 };
        let frame = Some(FrameShape { height: size, width: size });
        Self::with_view(TaskName::PixelPendulum, full, Frame { size }, obs_dim, frame)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Task;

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
