//! `pixel-reacher`: a planar 2-joint arm must reach one of two fixed target places, chosen per episode and
//! shown only in the first five frames; the arm does not move during those five steps.
//!
//! Constants:
//! - MuJoCo arm in the horizontal plane (no gravity), base at the origin, two links of `0.1 m` (capsules,
//!   radius `0.01 m`, density `1000 kg/m^3`), joint damping `0.005 N·m·s/rad`, no contacts.
//! - Control step `0.02 s` = 2 MuJoCo steps of `0.01 s`; action in `[-1, 1]^2`, torques `0.05 a` N·m.
//!   In steps 1–5 the action is ignored (zero torque is applied).
//! - Targets: `(-0.1, 0.1)` or `(0.1, 0.1)`, each with probability 1/2. The arm starts pointing down,
//!   `q1 = -pi/2 + U[-0.1, 0.1]`, `q2 = U[-0.1, 0.1]`, at rest: both targets are about equally far away.
//! - Frame (default 32×32) of the world square `[-0.25, 0.25]^2`: links as segments of radius `0.012` at
//!   intensity `1.0`, the target as a disc of radius `0.025` at intensity `0.6`, drawn in frames 1–5 only
//!   (`o_1 .. o_5`). Background 0.
//! - Reward after the step: `-|fingertip - target|`. Horizon `T = 40`.
//! - Observation: the frame; `full` draws the target in every frame and appends its `[x, y]`.
//! - Success: the fingertip within `0.03 m` of the target at the last step.

use std::f64::consts::FRAC_PI_2;

use super::mj::Sim;
use super::raster::Canvas;
use super::rng::SplitMix64;
use super::{Clock, FrameShape, StepOutcome, Task, TaskError, TaskName, TaskSpec};

const MJCF: &str = r#"
<mujoco model="pixel-reacher">
  <compiler angle="radian"/>
  <option timestep="0.01" gravity="0 0 0" integrator="Euler">
    <flag contact="disable"/>
  </option>
  <default>
    <joint type="hinge" axis="0 0 1" damping="0.005"/>
    <geom type="capsule" size="0.01" density="1000"/>
    <motor gear="0.05" ctrlrange="-1 1" ctrllimited="true"/>
  </default>
  <worldbody>
    <body name="link1">
      <joint name="j1"/>
      <geom fromto="0 0 0 0.1 0 0"/>
      <site name="elbow" pos="0.1 0 0"/>
      <body name="link2" pos="0.1 0 0">
        <joint name="j2"/>
        <geom fromto="0 0 0 0.1 0 0"/>
        <site name="fingertip" pos="0.1 0 0"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor joint="j1"/>
    <motor joint="j2"/>
  </actuator>
</mujoco>
"#;

pub const HORIZON: usize = 40;
pub const TARGETS: [[f64; 2]; 2] = [[-0.1, 0.1], [0.1, 0.1]];
/// Frames `o_1 .. o_5` show the target, and actions of steps `1 .. 5` are ignored.
pub const CUE_STEPS: usize = 5;
pub const EXTENT: f64 = 0.25;
pub const SUCCESS_DISTANCE: f64 = 0.03;

#[derive(Debug)]
pub struct PixelReacher {
    sim: Sim,
    clock: Clock,
    size: usize,
    target: usize,
}

impl PixelReacher {
    pub fn new(full: bool, size: usize) -> Result<Self, TaskError> {
        let sim = Sim::load(TaskName::PixelReacher, MJCF, 2)?;
        let spec = TaskSpec {
            name: TaskName::PixelReacher,
            full,
            obs_dim: size * size + if full { 2 } else { 0 },
            act_dim: 2,
            horizon: HORIZON,
            control_dt: sim.control_dt(),
            frame: Some(FrameShape { height: size, width: size }),
        };
        Ok(PixelReacher { sim, clock: Clock::new(spec), size, target: 0 })
    }

    /// Which of [`TARGETS`] this episode uses.
    pub fn target_index(&self) -> usize {
        self.target
    }

    pub fn joint_angles(&self) -> [f64; 2] {
        let q = self.sim.qpos();
        [q[0], q[1]]
    }

    pub fn fingertip(&self) -> [f64; 2] {
        let p = self.sim.site(1);
        [p[0], p[1]]
    }

    fn distance(&self) -> f64 {
        let (tip, t) = (self.fingertip(), TARGETS[self.target]);
        (tip[0] - t[0]).hypot(tip[1] - t[1])
    }

    fn observe(&self, obs: &mut [f32]) {
        let (frame, extra) = obs.split_at_mut(self.size * self.size);
        let mut canvas = Canvas::new(frame, self.size, EXTENT);
        let target = TARGETS[self.target];
        let full = self.clock.spec().full;
        // `o_{t+1}` is written after `t` steps: frames 1..=CUE_STEPS are t = 0..CUE_STEPS-1.
        if full || self.clock.t() < CUE_STEPS {
            canvas.disc(target, 0.025, 0.6);
        }
        let elbow = self.sim.site(0);
        let tip = self.fingertip();
        canvas.segment([0.0, 0.0], [elbow[0], elbow[1]], 0.012, 1.0);
        canvas.segment([elbow[0], elbow[1]], tip, 0.012, 1.0);
        if full {
            extra[0] = target[0] as f32;
            extra[1] = target[1] as f32;
        }
    }
}

impl Task for PixelReacher {
    fn spec(&self) -> &TaskSpec {
        self.clock.spec()
    }

    fn reset(&mut self, seed: u64, obs: &mut [f32]) -> Result<(), TaskError> {
        self.clock.reset(obs)?;
        let mut rng = SplitMix64::new(seed);
        self.target = usize::from(rng.coin());
        let q = [-FRAC_PI_2 + rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1)];
        self.sim.set_state(&q, &[0.0; 2]);
        self.observe(obs);
        Ok(())
    }

    fn step(&mut self, action: &[f32], obs: &mut [f32]) -> Result<StepOutcome, TaskError> {
        let mut a = [0.0; 2];
        let a = self.clock.begin_step(action, obs, &mut a)?;
        // Steps 1..=CUE_STEPS are the ones taken with t = 0..CUE_STEPS-1 before this step.
        let ctrl = if self.clock.t() < CUE_STEPS { [0.0; 2] } else { [a[0], a[1]] };
        self.sim.advance(&ctrl);
        let r = -self.distance();
        let out = self.clock.end_step(r, None);
        self.observe(obs);
        Ok(out)
    }

    fn success(&self) -> Option<bool> {
        Some(self.distance() < SUCCESS_DISTANCE)
    }
}
