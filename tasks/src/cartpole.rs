//! `cartpole`: swing a pole up from hanging and balance it, seeing only the cart's place and the pole's
//! angle, with a pole whose length is drawn anew every episode.
//!
//! Constants:
//! - MuJoCo cart (1 kg) on a rail along x (soft limits at `x = ±2 m`), pole hinged on the cart (axis y),
//!   gravity `9.81 m/s^2`, no friction, no contacts.
//! - Pole: a uniform rod of linear density `0.1 kg/m`; its length `L ~ U[0.5, 1.5] m` is drawn per episode,
//!   so its mass is `0.1 L`, its centre of mass at `L / 2` and its inertia about the centre `m L^2 / 12`.
//! - `theta = 0` is upright; the episode starts hanging: `theta ~ pi + U[-0.1, 0.1]`, `x ~ U[-0.1, 0.1]`,
//!   both velocities `~ U[-0.05, 0.05]`.
//! - Control step `0.02 s` = 2 MuJoCo steps of `0.01 s`. Action `a in [-1, 1]`, cart force `10 a` N.
//! - Reward after the step, a smooth product in `[0, 1]`:
//!   `upright * centred * small_control * small_velocity` with
//!   `upright = (1 + cos theta) / 2`, `centred = (1 + exp(-x^2)) / 2`,
//!   `small_control = (4 + (1 - a^2)) / 5`, `small_velocity = (1 + exp(-(theta_dot / 5)^2)) / 2`.
//! - Horizon `T = 350` (7 s).
//! - Observation: `[x, cos theta, sin theta]`; `full` adds `[x_dot, theta_dot, L]`.
//! - Success: `cos theta > 0.95` and `|x| < 1` at the last step.

use std::f64::consts::PI;

use super::mj::Sim;
use super::rng::SplitMix64;
use super::scene::{Role, Scene, Shape};
use super::{Clock, StepOutcome, Task, TaskError, TaskName, TaskSpec};

const MJCF: &str = r#"
<mujoco model="cartpole">
  <compiler inertiafromgeom="false" angle="radian"/>
  <option timestep="0.01" gravity="0 0 -9.81" integrator="Euler">
    <flag contact="disable"/>
  </option>
  <worldbody>
    <body name="cart">
      <joint name="slider" type="slide" axis="1 0 0" limited="true" range="-2 2" solreflimit="0.02 1"/>
      <inertial pos="0 0 0" mass="1" diaginertia="0.01 0.01 0.01"/>
      <geom type="box" size="0.1 0.05 0.05"/>
      <body name="pole">
        <joint name="hinge" type="hinge" axis="0 1 0"/>
        <inertial pos="0 0 0.5" mass="0.1" diaginertia="0.008333333333333333 0.008333333333333333 1e-6"/>
        <geom type="capsule" fromto="0 0 0 0 0 1" size="0.02"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor joint="slider" gear="10" ctrlrange="-1 1" ctrllimited="true"/>
  </actuator>
</mujoco>
"#;

pub const HORIZON: usize = 350;
pub const POLE_LENGTH_RANGE: (f64, f64) = (0.5, 1.5);
pub const POLE_DENSITY: f64 = 0.1;
/// Body index of the pole in the compiled model (0 is the world, 1 the cart).
const POLE_BODY: usize = 2;

/// The reward of a state after a step with action `a` (see the module docs).
pub fn reward(x: f64, theta: f64, theta_dot: f64, a: f64) -> f64 {
    let upright = (1.0 + theta.cos()) / 2.0;
    let centred = (1.0 + (-x * x).exp()) / 2.0;
    let small_control = (4.0 + (1.0 - a * a)) / 5.0;
    let small_velocity = (1.0 + (-(theta_dot / 5.0).powi(2)).exp()) / 2.0;
    upright * centred * small_control * small_velocity
}

#[derive(Debug)]
pub struct Cartpole {
    sim: Sim,
    clock: Clock,
    pole_length: f64,
}

impl Cartpole {
    pub fn new(full: bool) -> Result<Self, TaskError> {
        let sim = Sim::load(TaskName::Cartpole, MJCF, 2)?;
        let spec = TaskSpec {
            name: TaskName::Cartpole,
            full,
            obs_dim: if full { 6 } else { 3 },
            act_dim: 1,
            horizon: HORIZON,
            control_dt: sim.control_dt(),
            frame: None,
        };
        Ok(Cartpole { sim, clock: Clock::new(spec), pole_length: 1.0 })
    }

    /// This episode's pole length in metres.
    pub fn pole_length(&self) -> f64 {
        self.pole_length
    }

    /// `[x, theta, x_dot, theta_dot]`.
    pub fn state(&self) -> [f64; 4] {
        let (q, v) = (self.sim.qpos(), self.sim.qvel());
        [q[0], q[1], v[0], v[1]]
    }

    /// Resets with `seed` for the initial state but a given pole length (tests compare lengths this way).
    pub fn reset_with_length(&mut self, seed: u64, length: f64, obs: &mut [f32]) -> Result<(), TaskError> {
        let (lo, hi) = POLE_LENGTH_RANGE;
        if !(lo..=hi).contains(&length) {
            return Err(TaskError::Config(format!("pole length {length} is outside [{lo}, {hi}]")));
        }
        self.clock.reset(obs)?;
        let mut rng = SplitMix64::new(seed);
        let _ = rng.uniform(lo, hi); // keep the initial-state draws the same as a plain reset
        self.start(&mut rng, length);
        self.observe(obs);
        Ok(())
    }

    fn start(&mut self, rng: &mut SplitMix64, length: f64) {
        self.set_pole_length(length);
        let theta = PI + rng.uniform(-0.1, 0.1);
        let x = rng.uniform(-0.1, 0.1);
        let v = [rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05)];
        self.sim.set_state(&[x, theta], &v);
    }

    fn set_pole_length(&mut self, length: f64) {
        self.pole_length = length;
        let mass = POLE_DENSITY * length;
        let transverse = mass * length * length / 12.0;
        // SAFETY: only the values of existing per-body arrays change (no sizes), and `set_const` below
        // recomputes the constants that depend on them, as MuJoCo's docs ask after model edits.
        let model = unsafe { self.sim.data.model_mut() };
        model.body_mass_mut()[POLE_BODY] = mass;
        model.body_ipos_mut()[POLE_BODY] = [0.0, 0.0, length / 2.0];
        model.body_inertia_mut()[POLE_BODY] = [transverse, transverse, 1e-6];
        self.sim.data.set_const();
    }

    fn observe(&self, obs: &mut [f32]) {
        let [x, theta, x_dot, theta_dot] = self.state();
        obs[0] = x as f32;
        obs[1] = theta.cos() as f32;
        obs[2] = theta.sin() as f32;
        if self.clock.spec().full {
            obs[3] = x_dot as f32;
            obs[4] = theta_dot as f32;
            obs[5] = self.pole_length as f32;
        }
    }
}

impl Task for Cartpole {
    fn spec(&self) -> &TaskSpec {
        self.clock.spec()
    }

    fn reset(&mut self, seed: u64, obs: &mut [f32]) -> Result<(), TaskError> {
        self.clock.reset(obs)?;
        let mut rng = SplitMix64::new(seed);
        let (lo, hi) = POLE_LENGTH_RANGE;
        let length = rng.uniform(lo, hi);
        self.start(&mut rng, length);
        self.observe(obs);
        Ok(())
    }

    fn step(&mut self, action: &[f32], obs: &mut [f32]) -> Result<StepOutcome, TaskError> {
        let mut a = [0.0; 1];
        let a = self.clock.begin_step(action, obs, &mut a)?[0];
        self.sim.advance(&[a]);
        let [x, theta, _, theta_dot] = self.state();
        self.observe(obs);
        Ok(self.clock.end_step(reward(x, theta, theta_dot, a), None))
    }

    fn success(&self) -> Option<bool> {
        let [x, theta, ..] = self.state();
        Some(theta.cos() > 0.95 && x.abs() < 1.0)
    }

    /// The rail between its limits, the cart on it and the pole of this episode's length, `theta = 0`
    /// pointing up.
    fn scene(&self) -> Option<Scene> {
        let [x, theta, ..] = self.state();
        let top = [x + self.pole_length * theta.sin(), self.pole_length * theta.cos()];
        let shapes = vec![
            Shape::capsule([-2.0, 0.0], [2.0, 0.0], 0.01, Role::Body),
            Shape::capsule([x - 0.1, 0.0], [x + 0.1, 0.0], 0.06, Role::Effector),
            Shape::capsule([x, 0.0], top, 0.025, Role::Body),
        ];
        Some(Scene { extent: 2.2, shapes })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reward_matches_its_formula_on_hand_computed_states() {
        // Upright, centred, still, no control: every factor is 1.
        assert!((reward(0.0, 0.0, 0.0, 0.0) - 1.0).abs() < 1e-12);
        // Hanging: upright = 0.
        assert!(reward(0.0, PI, 0.0, 0.0).abs() < 1e-12);
        // x = 1, theta = pi/2, theta_dot = 5, a = 1:
        // 0.5 * (1 + e^-1)/2 * 4/5 * (1 + e^-1)/2.
        let e = (-1.0f64).exp();
        let expected = 0.5 * (1.0 + e) / 2.0 * 0.8 * (1.0 + e) / 2.0;
        assert!((reward(1.0, PI / 2.0, 5.0, 1.0) - expected).abs() < 1e-12);
    }

    #[test]
    fn pole_length_changes_the_dynamics() {
        // From the same tilted start, a short pole falls faster than a long one (frequency ~ 1/sqrt(L)).
        let fall = |length: f64| {
            let mut c = Cartpole::new(true).unwrap();
            let mut obs = [0.0f32; 6];
            c.reset_with_length(3, length, &mut obs).unwrap();
            c.sim.set_state(&[0.0, 0.3], &[0.0, 0.0]);
            for _ in 0..10 {
                c.step(&[0.0], &mut obs).unwrap();
            }
            assert_eq!(f64::from(obs[5]), f64::from(length as f32));
            c.state()[1]
        };
        let (short, long) = (fall(0.5), fall(1.5));
        assert!(short > long + 0.05, "short pole angle {short}, long pole angle {long}");
    }
}
