//! `reacher`: bring a planar 3-joint arm's fingertip to a target that is shown only in the first
//! observation.
//!
//! Constants:
//! - MuJoCo arm in the horizontal plane (no gravity), base at the origin, links of `0.12`, `0.10` and
//!   `0.08 m` (reach `R = 0.30 m`), capsules of radius `0.01 m` and density `1000 kg/m^3`, joint damping
//!   `0.005 N·m·s/rad`, unlimited hinges, no contacts.
//! - Control step `0.02 s` = 2 MuJoCo steps of `0.01 s`. Action in `[-1, 1]^3`, joint torques
//!   `0.05 a` N·m.
//! - Start: joint angles `~ U[-pi, pi]` each, at rest. Target uniform over the reachable disc (radius `R`).
//! - Reward after the step: `-|fingertip - target|` (metres). Horizon `T = 80`.
//! - Observation (14): `cos q (3), sin q (3), q_dot (3), fingertip xy (2), target xy (2), visible (1)`.
//!   The target and the visibility flag are present in `o_1` only and zero afterwards; `full` shows them in
//!   every observation.
//! - Success: the fingertip within `0.02 m` of the target at the last step.

use std::f64::consts::PI;

use super::mj::Sim;
use super::rng::SplitMix64;
use super::scene::{Role, Scene, Shape, chain};
use super::{Clock, StepOutcome, Task, TaskError, TaskName, TaskSpec};

const MJCF: &str = r#"
<mujoco model="reacher">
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
      <geom fromto="0 0 0 0.12 0 0"/>
      <body name="link2" pos="0.12 0 0">
        <joint name="j2"/>
        <geom fromto="0 0 0 0.10 0 0"/>
        <body name="link3" pos="0.10 0 0">
          <joint name="j3"/>
          <geom fromto="0 0 0 0.08 0 0"/>
          <site name="fingertip" pos="0.08 0 0"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor joint="j1"/>
    <motor joint="j2"/>
    <motor joint="j3"/>
  </actuator>
</mujoco>
"#;

pub const HORIZON: usize = 80;
pub const LINKS: [f64; 3] = [0.12, 0.10, 0.08];
pub const REACH: f64 = 0.30;
pub const SUCCESS_DISTANCE: f64 = 0.02;
pub const OBS_DIM: usize = 14;
/// Where the fingertip's `x, y` start in the observation.
pub const FINGERTIP_OBS: usize = 9;
/// Where the target's `x, y` start in the observation (shown in `o_1` only, unless `full`).
pub const TARGET_OBS: usize = 11;

#[derive(Debug)]
pub struct Reacher {
    sim: Sim,
    clock: Clock,
    target: [f64; 2],
}

impl Reacher {
    pub fn new(full: bool) -> Result<Self, TaskError> {
        let sim = Sim::load(TaskName::Reacher, MJCF, 2)?;
        let spec = TaskSpec {
            name: TaskName::Reacher,
            full,
            obs_dim: OBS_DIM,
            act_dim: 3,
            horizon: HORIZON,
            control_dt: sim.control_dt(),
            frame: None,
        };
        Ok(Reacher { sim, clock: Clock::new(spec), target: [0.0; 2] })
    }

    pub fn target(&self) -> [f64; 2] {
        self.target
    }

    pub fn fingertip(&self) -> [f64; 2] {
        let p = self.sim.site(0);
        [p[0], p[1]]
    }

    fn distance(&self) -> f64 {
        let tip = self.fingertip();
        (tip[0] - self.target[0]).hypot(tip[1] - self.target[1])
    }

    fn observe(&self, obs: &mut [f32]) {
        let (q, v) = (self.sim.qpos(), self.sim.qvel());
        for j in 0..3 {
            obs[j] = q[j].cos() as f32;
            obs[3 + j] = q[j].sin() as f32;
            obs[6 + j] = v[j] as f32;
        }
        let tip = self.fingertip();
        obs[FINGERTIP_OBS] = tip[0] as f32;
        obs[FINGERTIP_OBS + 1] = tip[1] as f32;
        let visible = self.clock.spec().full || self.clock.t() == 0;
        let (tx, ty, flag) = if visible { (self.target[0], self.target[1], 1.0) } else { (0.0, 0.0, 0.0) };
        obs[TARGET_OBS] = tx as f32;
        obs[TARGET_OBS + 1] = ty as f32;
        obs[TARGET_OBS + 2] = flag as f32;
    }
}

impl Task for Reacher {
    fn spec(&self) -> &TaskSpec {
        self.clock.spec()
    }

    fn reset(&mut self, seed: u64, obs: &mut [f32]) -> Result<(), TaskError> {
        self.clock.reset(obs)?;
        let mut rng = SplitMix64::new(seed);
        let q = [rng.uniform(-PI, PI), rng.uniform(-PI, PI), rng.uniform(-PI, PI)];
        self.target = rng.in_disc(REACH);
        self.sim.set_state(&q, &[0.0; 3]);
        self.observe(obs);
        Ok(())
    }

    fn step(&mut self, action: &[f32], obs: &mut [f32]) -> Result<StepOutcome, TaskError> {
        let mut a = [0.0; 3];
        let a = self.clock.begin_step(action, obs, &mut a)?;
        self.sim.advance(a);
        let r = -self.distance();
        let out = self.clock.end_step(r, None);
        self.observe(obs);
        Ok(out)
    }

    fn success(&self) -> Option<bool> {
        Some(self.distance() < SUCCESS_DISTANCE)
    }

    /// The target as a disc of the success radius (unseen after the first observation), the links, and
    /// the fingertip.
    fn scene(&self) -> Option<Scene> {
        let seen = self.clock.spec().full || self.clock.t() == 0;
        let target = Shape::disc(self.target, SUCCESS_DISTANCE, if seen { Role::Goal } else { Role::GoalUnseen });
        let joints = chain(&LINKS, &self.sim.qpos()[..3]);
        let links = joints.windows(2).map(|w| Shape::capsule(w[0], w[1], 0.01, Role::Body));
        let tip = Shape::disc(joints[3], 0.012, Role::Effector);
        let shapes = std::iter::once(target)
            .chain([Shape::disc([0.0, 0.0], 0.016, Role::Body)])
            .chain(links)
            .chain([tip])
            .collect();
        Some(Scene { extent: REACH + 0.03, shapes })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fingertip_follows_the_link_lengths() {
        let mut r = Reacher::new(true).unwrap();
        let mut obs = [0.0f32; OBS_DIM];
        r.reset(0, &mut obs).unwrap();
        let q = [0.4, -1.1, 2.0];
        r.sim.set_state(&q, &[0.0; 3]);
        let (mut x, mut y, mut phi) = (0.0, 0.0, 0.0);
        for (l, qi) in LINKS.iter().zip(q) {
            phi += qi;
            x += l * f64::cos(phi);
            y += l * f64::sin(phi);
        }
        let tip = r.fingertip();
        assert!((tip[0] - x).abs() < 1e-9 && (tip[1] - y).abs() < 1e-9, "{tip:?} vs {x},{y}");
    }

    #[test]
    fn reward_is_minus_the_distance_after_the_step() {
        let mut r = Reacher::new(false).unwrap();
        let mut obs = [0.0f32; OBS_DIM];
        r.reset(5, &mut obs).unwrap();
        let out = r.step(&[0.3, -0.2, 1.0], &mut obs).unwrap();
        let tip = r.fingertip();
        let t = r.target();
        let d = (tip[0] - t[0]).hypot(tip[1] - t[1]);
        assert!((f64::from(out.reward) + d).abs() < 1e-6);
        assert_eq!([obs[9], obs[10]], [tip[0] as f32, tip[1] as f32]);
    }

    #[test]
    fn the_scene_draws_the_arm_to_the_fingertip_and_hides_the_target_after_the_first_step() {
        let mut r = Reacher::new(false).unwrap();
        let mut obs = [0.0f32; OBS_DIM];
        r.reset(3, &mut obs).unwrap();
        let scene = r.scene().unwrap();
        let target = scene.shapes[0];
        assert_eq!((target.a, target.role), (r.target(), Role::Goal));
        let last_link = scene.shapes.iter().filter(|s| s.role == Role::Body).last().unwrap();
        let tip = r.fingertip();
        assert!((last_link.b[0] - tip[0]).abs() < 1e-9 && (last_link.b[1] - tip[1]).abs() < 1e-9);
        r.step(&[0.0; 3], &mut obs).unwrap();
        assert_eq!(r.scene().unwrap().shapes[0].role, Role::GoalUnseen);
        let mut full = Reacher::new(true).unwrap();
        full.reset(3, &mut obs).unwrap();
        full.step(&[0.0; 3], &mut obs).unwrap();
        assert_eq!(full.scene().unwrap().shapes[0].role, Role::Goal);
    }

    #[test]
    fn targets_cover_the_reachable_disc() {
        let mut r = Reacher::new(false).unwrap();
        let mut obs = [0.0f32; OBS_DIM];
        let mut far = 0;
        for seed in 0..500 {
            r.reset(seed, &mut obs).unwrap();
            let d = r.target()[0].hypot(r.target()[1]);
            assert!(d <= REACH);
            far += usize::from(d > REACH / 2.0);
        }
        // Three quarters of a uniform disc lie outside half its radius.
        assert!((330..420).contains(&far), "{far}");
    }
}
