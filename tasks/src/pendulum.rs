//! `pendulum`: swing a torque-limited rod up and hold it, seeing only its angle.
//!
//! Constants (fixed; results are only comparable while they stay so):
//! - MuJoCo hinge about the y axis, uniform rod of length `l = 1 m` and mass `m = 1 kg` (inertia about its
//!   centre `m l^2 / 12`), gravity `g = 10 m/s^2`, no damping, friction or contacts.
//! - `theta = 0` is upright. The dynamics are `theta'' = 3 g / (2 l) sin(theta) + 3 u / (m l^2)`.
//! - Control step `dt = 0.05 s` = one MuJoCo step with the semi-implicit Euler integrator, the same update as
//!   Gymnasium's `Pendulum-v1`; the angular speed is clipped to `8 rad/s` after every step.
//! - Action `a in [-1, 1]`, torque `u = 2 a` N·m.
//! - Reward of a step, from the state *before* it (as Gymnasium): `-(theta^2 + 0.1 theta_dot^2 + 0.001 u^2)`
//!   with `theta` wrapped to `[-pi, pi)`. Per-step reward lies in `[-16.27, 0]`.
//! - Start: `theta ~ U[-pi, pi]`, `theta_dot ~ U[-1, 1]`. Horizon `T = 200`.
//! - Observation: `[cos theta, sin theta]`; `full` adds `theta_dot`.
//! - Success: `cos theta > 0.95` (within about 18 degrees of upright) at the last step.

use std::f64::consts::PI;

use super::mj::Sim;
use super::rng::SplitMix64;
use super::scene::{Role, Scene, Shape};
use super::{Clock, FrameShape, StepOutcome, Task, TaskError, TaskName, TaskSpec, wrap_angle};

pub const MJCF: &str = r#"
<mujoco model="pendulum">
  <compiler inertiafromgeom="false" angle="radian"/>
  <option timestep="0.05" gravity="0 0 -10" integrator="Euler">
    <flag contact="disable"/>
  </option>
  <worldbody>
    <body name="rod">
      <joint name="hinge" type="hinge" axis="0 1 0" damping="0" armature="0"/>
      <inertial pos="0 0 0.5" mass="1" diaginertia="0.08333333333333333 0.08333333333333333 1e-6"/>
      <geom type="capsule" fromto="0 0 0 0 0 1" size="0.03"/>
    </body>
  </worldbody>
  <actuator>
    <motor joint="hinge" gear="2" ctrlrange="-1 1" ctrllimited="true"/>
  </actuator>
</mujoco>
"#;

pub const HORIZON: usize = 200;
pub const MAX_SPEED: f64 = 8.0;
pub const MAX_TORQUE: f64 = 2.0;

/// Gymnasium's pendulum cost as a reward, for a wrapped angle, a speed and a torque.
pub fn reward(theta: f64, theta_dot: f64, torque: f64) -> f64 {
    let th = wrap_angle(theta);
    -(th * th + 0.1 * theta_dot * theta_dot + 0.001 * torque * torque)
}

/// The pendulum's physics, shared with `pixel-pendulum`.
#[derive(Debug)]
pub(crate) struct PendulumCore {
    sim: Sim,
}

impl PendulumCore {
    pub(crate) fn new(task: TaskName) -> Result<Self, TaskError> {
        Ok(PendulumCore { sim: Sim::load(task, MJCF, 1)? })
    }

    pub(crate) fn control_dt(&self) -> f64 {
        self.sim.control_dt()
    }

    pub(crate) fn reset(&mut self, seed: u64) {
        let mut rng = SplitMix64::new(seed);
        let theta = rng.uniform(-PI, PI);
        let theta_dot = rng.uniform(-1.0, 1.0);
        self.set_state(theta, theta_dot);
    }

    pub(crate) fn set_state(&mut self, theta: f64, theta_dot: f64) {
        self.sim.set_state(&[theta], &[theta_dot]);
    }

    /// Angle (unwrapped, as MuJoCo integrates it) and angular speed.
    pub(crate) fn state(&self) -> (f64, f64) {
        (self.sim.qpos()[0], self.sim.qvel()[0])
    }

    /// One control step with the clipped action `a`; returns the reward of the state before it.
    pub(crate) fn step(&mut self, a: f64) -> f64 {
        let (theta, theta_dot) = self.state();
        let r = reward(theta, theta_dot, MAX_TORQUE * a);
        self.sim.advance(&[a]);
        let v = &mut self.sim.data.qvel_mut()[0];
        *v = v.clamp(-MAX_SPEED, MAX_SPEED);
        r
    }
}

/// What a pendulum task shows of the pendulum: the one thing `pendulum` and `pixel-pendulum` differ in.
pub trait View: Send + std::fmt::Debug {
    /// Writes the observation of the angle `theta` and speed `theta_dot` into `obs` (the `full` variant's
    /// when `full`).
    fn observe(&self, theta: f64, theta_dot: f64, full: bool, obs: &mut [f32]);
}

/// A pendulum task: the pendulum's dynamics, reward, start, horizon and success (the module docs), seen
/// through a [`View`].
#[derive(Debug)]
pub struct PendulumTask<V> {
    pub(crate) core: PendulumCore,
    clock: Clock,
    pub(crate) view: V,
}

impl<V: View> PendulumTask<V> {
    /// A task named `name` whose observations `view` writes (`obs_dim` values, and a frame of `frame`'s
    /// shape first where it has one).
    pub(crate) fn with_view(
        name: TaskName,
        full: bool,
        view: V,
        obs_dim: usize,
        frame: Option<FrameShape>,
    ) -> Result<Self, TaskError> {
        let core = PendulumCore::new(name)?;
        let spec = TaskSpec { name, full, obs_dim, act_dim: 1, horizon: HORIZON, control_dt: core.control_dt(), frame };
        Ok(PendulumTask { core, clock: Clock::new(spec), view })
    }

    /// The angle and angular speed, for tests and scripted controllers.
    pub fn state(&self) -> (f64, f64) {
        self.core.state()
    }

    /// Puts the pendulum at an exact state (for tests); the episode clock restarts.
    pub fn set_state(&mut self, theta: f64, theta_dot: f64, obs: &mut [f32]) -> Result<(), TaskError> {
        self.clock.reset(obs)?;
        self.core.set_state(theta, theta_dot);
        self.observe(obs);
        Ok(())
    }

    pub(crate) fn observe(&self, obs: &mut [f32]) {
        let (theta, theta_dot) = self.core.state();
        self.view.observe(theta, theta_dot, self.clock.spec().full, obs);
    }
}

impl<V: View> Task for PendulumTask<V> {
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

    /// The rod from its pivot, `theta = 0` pointing up (a view with a frame shows that instead).
    fn scene(&self) -> Option<Scene> {
        if self.clock.spec().frame.is_some() {
            return None;
        }
        let theta = self.core.state().0;
        let tip = [theta.sin(), theta.cos()];
        let shapes = vec![
            Shape::capsule([0.0, 0.0], tip, 0.04, Role::Body),
            Shape::disc([0.0, 0.0], 0.06, Role::Body),
            Shape::disc(tip, 0.06, Role::Effector),
        ];
        Some(Scene { extent: 1.2, shapes })
    }
}

/// `pendulum`'s view: `[cos theta, sin theta]`, and `theta_dot` in the `full` variant.
#[derive(Debug, Clone, Copy)]
pub struct Angle;

impl View for Angle {
    fn observe(&self, theta: f64, theta_dot: f64, full: bool, obs: &mut [f32]) {
        obs[0] = theta.cos() as f32;
        obs[1] = theta.sin() as f32;
        if full {
            obs[2] = theta_dot as f32;
        }
    }
}

/// The angle-only pendulum (see the module docs for every constant).
pub type Pendulum = PendulumTask<Angle>;

impl Pendulum {
    pub fn new(full: bool) -> Result<Self, TaskError> {
        Self::with_view(TaskName::Pendulum, full, Angle, if full { 3 } else { 2 }, None)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_step_matches_the_closed_form_dynamics_and_reward() {
        let mut p = Pendulum::new(true).unwrap();
        let mut obs = [0.0f32; 3];
        let (theta, theta_dot, a) = (0.3, -0.5, 0.7);
        p.set_state(theta, theta_dot, &mut obs).unwrap();
        let out = p.step(&[a as f32], &mut obs).unwrap();
        let u = 2.0 * f64::from(a as f32);
        let dt = 0.05;
        let new_dot = theta_dot + (15.0 * f64::sin(theta) + 3.0 * u) * dt;
        let new_theta = theta + new_dot * dt;
        let (th, thd) = p.state();
        assert!((thd - new_dot).abs() < 1e-9, "{thd} vs {new_dot}");
        assert!((th - new_theta).abs() < 1e-9, "{th} vs {new_theta}");
        let expected = -(theta * theta + 0.1 * theta_dot * theta_dot + 0.001 * u * u);
        assert!((f64::from(out.reward) - expected).abs() < 1e-6);
        assert_eq!(obs, [new_theta.cos() as f32, new_theta.sin() as f32, new_dot as f32]);
    }

    #[test]
    fn reward_wraps_the_angle_and_speed_is_clipped() {
        assert!((reward(2.0 * PI + 0.1, 0.0, 0.0) + 0.01).abs() < 1e-12);
        assert!((reward(PI, 8.0, 2.0) + (PI * PI + 6.4 + 0.004)).abs() < 1e-9);
        let mut p = Pendulum::new(false).unwrap();
        let mut obs = [0.0f32; 2];
        p.set_state(PI / 2.0, 7.9, &mut obs).unwrap();
        p.step(&[1.0], &mut obs).unwrap();
        assert_eq!(p.state().1, MAX_SPEED);
    }

    #[test]
    fn upright_is_an_unstable_equilibrium() {
        let mut p = Pendulum::new(false).unwrap();
        let mut obs = [0.0f32; 2];
        p.set_state(0.0, 0.0, &mut obs).unwrap();
        for _ in 0..50 {
            p.step(&[0.0], &mut obs).unwrap();
        }
        assert_eq!(p.state(), (0.0, 0.0));
        p.set_state(1e-3, 0.0, &mut obs).unwrap();
        for _ in 0..50 {
            p.step(&[0.0], &mut obs).unwrap();
        }
        assert!(p.state().0.cos() < 0.0, "a small tilt must fall over: {:?}", p.state());
    }
}
