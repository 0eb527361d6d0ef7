//! `gripper`: grasp a payload from the table and bring it back to where the hand started. The payload is
//! always visible; the hand's start position is not, so it must be remembered from the first steps.
//!
//! Constants:
//! - MuJoCo, top-down planar: the arm moves in the table plane (no gravity). Base at the origin; links of
//!   `0.12`, `0.10` and `0.04 m` on hinges `j1..j3` (capsules of radius `0.01`, density `1000`), then a
//!   hand: a palm and two fingers on slide joints that open and close across the hand's axis. 5 actuated
//!   joints: torque motors on `j1..j3` (`0.3`, `0.2`, `0.1` N·m per unit action) and position servos on the
//!   two fingers (action `+1` = open, finger centre `0.0245 m` off the axis; `-1` = closed, `0.0025 m`).
//! - The payload is a sphere of radius `0.015 m` and mass `0.05 kg` sliding on the table on two slide
//!   joints, with viscous damping `0.3 N·s/m` standing in for table friction. It is grasped through real
//!   MuJoCo contacts (friction 1, elliptic-free default pyramid cone): the fingers, palm and links collide
//!   with it, and nothing else collides.
//! - An adhesion holds a grasp: from the first step at which both fingers touch the payload while both
//!   are commanded closed (action `< 0`), a MuJoCo `connect` constraint holds the payload's centre at the
//!   grip point, until both fingers are commanded open (action `>= 0`). One finger alone does not let go,
//!   so exploration noise that lifts one finger's command above zero does not drop a carried payload.
//!   Contact alone lets the payload creep out of the fingers under the carry's accelerations: the
//!   scripted controller of this file's tests grasps in 181 of 200 episodes and brings the payload home
//!   in 157 with the adhesion, in 68 without it (`cargo test -p tasks --lib scripted -- --nocapture`).
//! - Timestep `0.005 s`, 4 substeps: control step `0.02 s`. Horizon `T = 100`.
//! - Start: `j1 ~ U[-pi, pi]`, `j2 ~ U[-2, 2]`, `j3 ~ U[-1.5, 1.5]`, fingers open, at rest. The payload is
//!   drawn uniformly in the annulus `0.10 .. 0.24 m` around the base, at least `0.04 m` from every link and
//!   `0.06 m` from the hand's grip point, redrawn until it is. The *home* is the grip point at the start.
//! - Reward after the step: `-(0.5 |grip - payload| + |payload - home|) + 0.1 grasped`, where `grasped`
//!   means both fingers touch the payload.
//! - Observation (19): `cos j1..j3, sin j1..j3` (6), finger openings scaled to `[-1, 1]` (2), the five
//!   joint velocities (5), the grip point's `x, y` and the hand's `cos psi, sin psi` (4), the payload's
//!   `x, y` (2). `full` appends the home `x, y` (21).
//! - Success: the payload within `0.03 m` of home at the last step.

use std::f64::consts::PI;

use mujoco_rs::prelude::*;

use super::mj::Sim;
use super::rng::SplitMix64;
use super::scene::{Role, Scene, Shape};
use super::{Clock, StepOutcome, Task, TaskError, TaskName, TaskSpec};

const MJCF: &str = r#"
<mujoco model="gripper">
  <compiler angle="radian"/>
  <option timestep="0.005" gravity="0 0 0" integrator="implicitfast"/>
  <default>
    <joint type="hinge" axis="0 0 1" damping="0.02"/>
    <geom contype="1" conaffinity="2" friction="1 0.005 0.0001" density="1000"/>
  </default>
  <worldbody>
    <body name="link1">
      <joint name="j1"/>
      <geom type="capsule" size="0.01" fromto="0 0 0 0.12 0 0"/>
      <body name="link2" pos="0.12 0 0">
        <joint name="j2"/>
        <site name="elbow"/>
        <geom type="capsule" size="0.01" fromto="0 0 0 0.10 0 0"/>
        <body name="link3" pos="0.10 0 0">
          <joint name="j3"/>
          <site name="wrist"/>
          <geom type="capsule" size="0.01" fromto="0 0 0 0.04 0 0"/>
          <body name="hand" pos="0.04 0 0">
            <site name="palm"/>
            <site name="grip" pos="0.03 0 0"/>
            <geom name="palm" type="box" size="0.005 0.035 0.01" pos="0.005 0 0"/>
            <body name="finger_l" pos="0.03 0.0135 0">
              <joint name="fl" type="slide" axis="0 1 0" range="-0.011 0.011" limited="true" damping="0.5"/>
              <geom name="finger_l" type="box" size="0.02 0.004 0.01" mass="0.05"/>
            </body>
            <body name="finger_r" pos="0.03 -0.0135 0">
              <joint name="fr" type="slide" axis="0 -1 0" range="-0.011 0.011" limited="true" damping="0.5"/>
              <geom name="finger_r" type="box" size="0.02 0.004 0.01" mass="0.05"/>
            </body>
          </body>
        </body>
      </body>
    </body>
    <body name="payload">
      <joint name="px" type="slide" axis="1 0 0" damping="0.3"/>
      <joint name="py" type="slide" axis="0 1 0" damping="0.3"/>
      <geom name="payload" type="sphere" size="0.015" mass="0.05" contype="2" conaffinity="1"/>
      <site name="payload"/>
    </body>
  </worldbody>
  <equality>
    <connect name="adhesion" site1="payload" site2="grip" active="false"/>
  </equality>
  <actuator>
    <motor joint="j1" gear="0.3" ctrlrange="-1 1" ctrllimited="true"/>
    <motor joint="j2" gear="0.2" ctrlrange="-1 1" ctrllimited="true"/>
    <motor joint="j3" gear="0.1" ctrlrange="-1 1" ctrllimited="true"/>
    <position joint="fl" kp="0.03" gear="90.9090909" ctrlrange="-1 1" ctrllimited="true"/>
    <position joint="fr" kp="0.03" gear="90.9090909" ctrlrange="-1 1" ctrllimited="true"/>
  </actuator>
</mujoco>
"#;

pub const HORIZON: usize = 100;
pub const OBS_DIM: usize = 19;
/// Where the grip point's `x, y` start in the observation; in `o_1` they are the home.
pub const GRIP_OBS: usize = 13;
pub const FINGER_RANGE: f64 = 0.011;
pub const SUCCESS_DISTANCE: f64 = 0.03;
// Site order in the model above.
const ELBOW: usize = 0;
const WRIST: usize = 1;
const PALM: usize = 2;
const GRIP: usize = 3;
// Equality constraint order in the model above.
const ADHESION: usize = 0;
// qpos layout: j1, j2, j3, fl, fr, px, py.
const PAYLOAD_Q: usize = 5;

#[derive(Debug)]
pub struct Gripper {
    sim: Sim,
    clock: Clock,
    home: [f64; 2],
    finger_geoms: [i32; 2],
    payload_geom: i32,
    /// Always on in the task; the tests turn it off to measure contact alone.
    adhesion: bool,
}

impl Gripper {
    pub fn new(full: bool) -> Result<Self, TaskError> {
        let sim = Sim::load(TaskName::Gripper, MJCF, 4)?;
        let geom =
            |name: &str| {
                sim.data.model().name_to_id(MjtObjBase::mjOBJ_GEOM, name).map(|id| id as i32).ok_or_else(|| {
                    TaskError::Model { task: TaskName::Gripper, message: format!("no geom named {name}") }
                })
            };
        let finger_geoms = [geom("finger_l")?, geom("finger_r")?];
        let payload_geom = geom("payload")?;
        let spec = TaskSpec {
            name: TaskName::Gripper,
            full,
            obs_dim: OBS_DIM + if full { 2 } else { 0 },
            act_dim: 5,
            horizon: HORIZON,
            control_dt: sim.control_dt(),
            frame: None,
        };
        Ok(Gripper { sim, clock: Clock::new(spec), home: [0.0; 2], finger_geoms, payload_geom, adhesion: true })
    }

    /// Where the grip point was at the start of the episode.
    pub fn home(&self) -> [f64; 2] {
        self.home
    }

    pub fn grip(&self) -> [f64; 2] {
        let p = self.sim.site(GRIP);
        [p[0], p[1]]
    }

    pub fn payload(&self) -> [f64; 2] {
        let q = self.sim.qpos();
        [q[PAYLOAD_Q], q[PAYLOAD_Q + 1]]
    }

    /// The adhesion holds the payload at the grip point.
    pub fn attached(&self) -> bool {
        self.sim.data.eq_active()[ADHESION]
    }

    /// Both fingers are in contact with the payload.
    pub fn grasped(&self) -> bool {
        let mut touching = [false; 2];
        for c in self.sim.data.contact() {
            let [g1, g2] = c.geom;
            let other = if g1 == self.payload_geom {
                g2
            } else if g2 == self.payload_geom {
                g1
            } else {
                continue;
            };
            for (t, &f) in touching.iter_mut().zip(&self.finger_geoms) {
                *t |= other == f;
            }
        }
        touching == [true, true]
    }

    fn payload_clear_of_arm(&self, p: [f64; 2]) -> bool {
        let pt = |i: usize| {
            let s = self.sim.site(i);
            [s[0], s[1]]
        };
        let segments = [([0.0, 0.0], pt(ELBOW)), (pt(ELBOW), pt(WRIST)), (pt(WRIST), pt(PALM))];
        let grip = pt(GRIP);
        segments.iter().all(|&(a, b)| segment_distance(p, a, b) >= 0.04)
            && (p[0] - grip[0]).hypot(p[1] - grip[1]) >= 0.06
    }

    fn reward(&self) -> f64 {
        let (g, p, h) = (self.grip(), self.payload(), self.home);
        let reach = (g[0] - p[0]).hypot(g[1] - p[1]);
        let carry = (p[0] - h[0]).hypot(p[1] - h[1]);
        -(0.5 * reach + carry) + if self.grasped() { 0.1 } else { 0.0 }
    }

    fn observe(&self, obs: &mut [f32]) {
        let (q, v) = (self.sim.qpos(), self.sim.qvel());
        for j in 0..3 {
            obs[j] = q[j].cos() as f32;
            obs[3 + j] = q[j].sin() as f32;
        }
        obs[6] = (q[3] / FINGER_RANGE) as f32;
        obs[7] = (q[4] / FINGER_RANGE) as f32;
        for j in 0..5 {
            obs[8 + j] = v[j] as f32;
        }
        let g = self.grip();
        let psi = q[0] + q[1] + q[2];
        obs[GRIP_OBS] = g[0] as f32;
        obs[GRIP_OBS + 1] = g[1] as f32;
        obs[15] = psi.cos() as f32;
        obs[16] = psi.sin() as f32;
        let p = self.payload();
        obs[17] = p[0] as f32;
        obs[18] = p[1] as f32;
        if self.clock.spec().full {
            obs[19] = self.home[0] as f32;
            obs[20] = self.home[1] as f32;
        }
    }
}

/// Distance from `p` to the segment `a`–`b`.
fn segment_distance(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let len2 = dx * dx + dy * dy;
    let t = if len2 > 0.0 { (((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / len2).clamp(0.0, 1.0) } else { 0.0 };
    (p[0] - a[0] - t * dx).hypot(p[1] - a[1] - t * dy)
}

impl Task for Gripper {
    fn spec(&self) -> &TaskSpec {
        self.clock.spec()
    }

    fn reset(&mut self, seed: u64, obs: &mut [f32]) -> Result<(), TaskError> {
        self.clock.reset(obs)?;
        let mut rng = SplitMix64::new(seed);
        let arm = [rng.uniform(-PI, PI), rng.uniform(-2.0, 2.0), rng.uniform(-1.5, 1.5)];
        let mut qpos = [arm[0], arm[1], arm[2], FINGER_RANGE, FINGER_RANGE, 0.0, 0.0];
        // Park the payload far away while the arm's geometry is computed.
        qpos[PAYLOAD_Q] = 10.0;
        self.sim.set_state(&qpos, &[0.0; 7]);
        self.home = self.grip();
        let payload = loop {
            let r = (rng.uniform(0.10f64.powi(2), 0.24f64.powi(2))).sqrt();
            let phi = rng.uniform(-PI, PI);
            let p = [r * phi.cos(), r * phi.sin()];
            if self.payload_clear_of_arm(p) {
                break p;
            }
        };
        qpos[PAYLOAD_Q] = payload[0];
        qpos[PAYLOAD_Q + 1] = payload[1];
        self.sim.set_state(&qpos, &[0.0; 7]);
        self.sim.data.eq_active_mut()[ADHESION] = false;
        // The servos hold the fingers open until the first action arrives.
        self.sim.data.ctrl_mut().copy_from_slice(&[0.0, 0.0, 0.0, 1.0, 1.0]);
        self.observe(obs);
        Ok(())
    }

    fn step(&mut self, action: &[f32], obs: &mut [f32]) -> Result<StepOutcome, TaskError> {
        let mut a = [0.0; 5];
        let a = self.clock.begin_step(action, obs, &mut a)?;
        // The adhesion takes hold at the first step both fingers are commanded closed while they both touch
        // the payload, and lets go only when both are commanded open.
        let closing = a[3] < 0.0 && a[4] < 0.0;
        let opening = a[3] >= 0.0 && a[4] >= 0.0;
        let attached = self.adhesion && ((self.attached() && !opening) || (closing && self.grasped()));
        self.sim.data.eq_active_mut()[ADHESION] = attached;
        self.sim.advance(a);
        let r = self.reward();
        self.observe(obs);
        Ok(self.clock.end_step(r, None))
    }

    fn success(&self) -> Option<bool> {
        let (p, h) = (self.payload(), self.home);
        Some((p[0] - h[0]).hypot(p[1] - h[1]) < SUCCESS_DISTANCE)
    }

    /// The home as a disc of the success radius (unseen unless `full`), the payload, the links, and the
    /// palm and fingers at their present opening.
    fn scene(&self) -> Option<Scene> {
        let pt = |i: usize| {
            let s = self.sim.site(i);
            [s[0], s[1]]
        };
        let q = self.sim.qpos();
        let psi = q[0] + q[1] + q[2];
        let (u, n) = ([psi.cos(), psi.sin()], [-psi.sin(), psi.cos()]);
        let palm = pt(PALM);
        // A point of the hand's frame: `along` its axis and `across` it from the palm site.
        let at =
            |along: f64, across: f64| [palm[0] + along * u[0] + across * n[0], palm[1] + along * u[1] + across * n[1]];
        let home = if self.clock.spec().full { Role::Goal } else { Role::GoalUnseen };
        let mut shapes = vec![
            Shape::disc(self.home, SUCCESS_DISTANCE, home),
            Shape::disc(self.payload(), 0.015, Role::Object),
            Shape::disc([0.0, 0.0], 0.016, Role::Body),
        ];
        let joints = [[0.0, 0.0], pt(ELBOW), pt(WRIST), palm];
        shapes.extend(joints.windows(2).map(|w| Shape::capsule(w[0], w[1], 0.01, Role::Body)));
        shapes.push(Shape::capsule(at(0.005, -0.035), at(0.005, 0.035), 0.005, Role::Effector));
        // The fingers' boxes (0.04 by 0.008 m) as capsules, at 0.0135 m plus their joints' openings.
        for side in [(1.0, q[3]), (-1.0, q[4])] {
            let across = side.0 * (0.0135 + side.1);
            shapes.push(Shape::capsule(at(0.014, across), at(0.046, across), 0.004, Role::Effector));
        }
        Some(Scene { extent: 0.34, shapes })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_scene_puts_the_open_fingers_either_side_of_the_grip_point() {
        let mut g = Gripper::new(false).unwrap();
        let mut obs = [0.0f32; OBS_DIM];
        g.reset(7, &mut obs).unwrap();
        let scene = g.scene().unwrap();
        assert_eq!((scene.shapes[0].a, scene.shapes[0].role), (g.home(), Role::GoalUnseen));
        assert_eq!((scene.shapes[1].a, scene.shapes[1].role), (g.payload(), Role::Object));
        let fingers: Vec<_> = scene.shapes.iter().filter(|s| s.role == Role::Effector).skip(1).collect();
        assert_eq!(fingers.len(), 2);
        let centre = |s: &Shape| [(s.a[0] + s.b[0]) / 2.0, (s.a[1] + s.b[1]) / 2.0];
        let (l, r) = (centre(fingers[0]), centre(fingers[1]));
        let grip = g.grip();
        assert!(((l[0] + r[0]) / 2.0 - grip[0]).abs() < 1e-9 && ((l[1] + r[1]) / 2.0 - grip[1]).abs() < 1e-9);
        let open = (l[0] - r[0]).hypot(l[1] - r[1]);
        assert!((open - 2.0 * (0.0135 + FINGER_RANGE)).abs() < 1e-9, "{open}");
        assert!(scene.shapes.iter().all(|s| [s.a, s.b].iter().all(|p| p[0].abs().max(p[1].abs()) < scene.extent)));
    }

    #[test]
    fn start_is_clear_and_home_is_the_first_grip_point() {
        let mut g = Gripper::new(true).unwrap();
        let mut obs = [0.0f32; 21];
        for seed in 0..50 {
            g.reset(seed, &mut obs).unwrap();
            assert!(!g.grasped());
            assert_eq!([obs[13], obs[14]], [obs[19], obs[20]], "home is where the grip starts");
            let p = g.payload();
            let r = p[0].hypot(p[1]);
            assert!((0.10..=0.24).contains(&r), "payload at radius {r}");
        }
    }

    #[test]
    fn closing_the_fingers_on_the_payload_grasps_it_by_contact() {
        // Put the payload between the open fingers, close them, and check both touch it and it moves
        // with the hand when the arm turns.
        let mut g = Gripper::new(false).unwrap();
        let mut obs = [0.0f32; OBS_DIM];
        g.reset(0, &mut obs).unwrap();
        let mut qpos = g.sim.qpos().to_vec();
        qpos[..5].copy_from_slice(&[0.0, 0.0, 0.0, FINGER_RANGE, FINGER_RANGE]);
        g.sim.set_state(&qpos, &[0.0; 7]);
        let grip = g.grip();
        qpos[PAYLOAD_Q] = grip[0];
        qpos[PAYLOAD_Q + 1] = grip[1];
        g.sim.set_state(&qpos, &[0.0; 7]);
        for _ in 0..15 {
            g.step(&[0.0, 0.0, 0.0, -1.0, -1.0], &mut obs).unwrap();
        }
        assert!(g.grasped(), "both fingers should touch the payload");
        let before = g.payload();
        for _ in 0..20 {
            g.step(&[0.6, 0.0, 0.0, -1.0, -1.0], &mut obs).unwrap();
        }
        let after = g.payload();
        let moved = (after[0] - before[0]).hypot(after[1] - before[1]);
        let grip = g.grip();
        assert!(moved > 0.05, "payload moved only {moved}");
        assert!((after[0] - grip[0]).hypot(after[1] - grip[1]) < 0.02, "payload left the hand");
        assert!(g.grasped());
        assert!(g.attached(), "the closed hand touching the payload holds it by the adhesion");
        g.step(&[0.0, 0.0, 0.0, 1.0, -1.0], &mut obs).unwrap();
        assert!(g.attached(), "opening one finger keeps hold");
        g.step(&[0.0, 0.0, 0.0, -1.0, 0.5], &mut obs).unwrap();
        assert!(g.attached(), "opening the other finger alone keeps hold");
        g.step(&[0.0, 0.0, 0.0, 0.0, 1.0], &mut obs).unwrap();
        assert!(!g.attached(), "opening both fingers lets go");
        g.reset(1, &mut obs).unwrap();
        g.step(&[0.0, 0.0, 0.0, -1.0, -1.0], &mut obs).unwrap();
        assert!(!g.attached(), "closing on nothing holds nothing");
    }
}

#[cfg(test)]
mod scripted {
    //! A scripted grasp-and-return controller with full knowledge of the simulation (the payload, the
    //! home, the arm's mass matrix): it shows the task can be solved through its contacts within the
    //! horizon, and what return such a policy earns. Approach a stand-off behind the payload along the
    //! hand's axis, move in, close, and carry it back to the arm's start configuration, each target
    //! tracked by computed torque.

    use super::*;

    /// Links from the base to the wrist, and from the wrist to the grip point.
    const L1: f64 = 0.12;
    const L2: f64 = 0.10;
    const L3: f64 = 0.07;
    const GEARS: [f64; 3] = [0.3, 0.2, 0.1];
    /// How far behind the payload, along the hand's axis, the approach stops before moving in.
    const STANDOFF: f64 = 0.065;
    /// Joint-space gains (per unit of inertia) of the approach and of the carry.
    const KP: f64 = 150.0;
    const KP_CARRY: f64 = 300.0;

    fn wrap(a: f64) -> f64 {
        (a + PI).rem_euclid(2.0 * PI) - PI
    }

    fn distance(a: [f64; 2], b: [f64; 2]) -> f64 {
        (a[0] - b[0]).hypot(a[1] - b[1])
    }

    fn standoff(payload: [f64; 2], psi: f64) -> [f64; 2] {
        [payload[0] - STANDOFF * psi.cos(), payload[1] - STANDOFF * psi.sin()]
    }

    /// The elbow's cosine that puts the grip point at `p` with the hand at angle `psi`.
    fn elbow_cos(p: [f64; 2], psi: f64) -> f64 {
        let w = [p[0] - L3 * psi.cos(), p[1] - L3 * psi.sin()];
        (w[0] * w[0] + w[1] * w[1] - L1 * L1 - L2 * L2) / (2.0 * L1 * L2)
    }

    /// Joint angles that put the grip point at `p` with the hand at angle `psi`, on the elbow branch
    /// nearer `q`, or `None` out of reach.
    fn ik(p: [f64; 2], psi: f64, q: &[f64]) -> Option<[f64; 3]> {
        let c2 = elbow_cos(p, psi);
        if !(-1.0..=1.0).contains(&c2) {
            return None;
        }
        let w = [p[0] - L3 * psi.cos(), p[1] - L3 * psi.sin()];
        let branch = |q2: f64| {
            let q1 = w[1].atan2(w[0]) - (L2 * q2.sin()).atan2(L1 + L2 * q2.cos());
            [q1, q2, psi - q1 - q2]
        };
        let (a, b) = (branch(c2.acos()), branch(-c2.acos()));
        let cost = |s: &[f64; 3]| (0..3).map(|j| wrap(s[j] - q[j]).abs()).sum::<f64>();
        Some(if cost(&a) <= cost(&b) { a } else { b })
    }

    /// Of the hand angles around the radial one, the one whose stand-off and grasp are both in reach
    /// (off the arm's straight and folded limits) and nearest the arm's configuration.
    fn choose_psi(payload: [f64; 2], q: &[f64]) -> Option<f64> {
        let phi = payload[1].atan2(payload[0]);
        (-8..=8)
            .map(|k| phi + f64::from(k) * PI / 8.0)
            .filter(|&psi| elbow_cos(standoff(payload, psi), psi).abs() < 0.97 && elbow_cos(payload, psi).abs() < 0.97)
            .filter_map(|psi| {
                let s = ik(standoff(payload, psi), psi, q)?;
                let cost: f64 = (0..3).map(|j| wrap(s[j] - q[j]).abs()).sum();
                Some((cost + 0.2 * wrap(psi - phi).abs(), psi))
            })
            .min_by(|a, b| a.0.total_cmp(&b.0))
            .map(|(_, psi)| psi)
    }

    #[derive(Debug, Clone, Copy, PartialEq)]
    enum Phase {
        Approach,
        Enter,
        Close(usize),
        Carry,
    }

    struct Script {
        phase: Phase,
        start: [f64; 3],
        /// The hand's angle for the approach, chosen again whenever it goes out of reach.
        psi: Option<f64>,
    }

    impl Script {
        fn new(g: &Gripper) -> Self {
            let q = g.sim.qpos();
            Script { phase: Phase::Approach, start: [q[0], q[1], q[2]], psi: None }
        }

        fn act(&mut self, g: &mut Gripper) -> [f32; 5] {
            let (grip, payload) = (g.grip(), g.payload());
            let q = g.sim.qpos()[..3].to_vec();
            let v = g.sim.qvel()[..3].to_vec();
            let speed = v.iter().fold(0.0f64, |m, x| m.max(x.abs()));
            if matches!(self.phase, Phase::Approach | Phase::Enter) {
                let reachable = self
                    .psi
                    .is_some_and(|psi| ik(standoff(payload, psi), psi, &q).is_some() && ik(payload, psi, &q).is_some());
                if !reachable {
                    self.psi = choose_psi(payload, &q);
                }
            }
            let psi = self.psi.unwrap_or_else(|| payload[1].atan2(payload[0]));
            let standoff = standoff(payload, psi);
            self.phase = match self.phase {
                Phase::Approach if distance(grip, standoff) < 0.015 && speed < 2.0 => Phase::Enter,
                Phase::Enter if distance(grip, payload) < 0.008 => Phase::Close(0),
                Phase::Close(_) if g.attached() => Phase::Carry,
                Phase::Close(n) if !g.adhesion && n >= 6 => Phase::Carry,
                Phase::Close(n) if n >= 10 => Phase::Approach,
                Phase::Close(n) => Phase::Close(n + 1),
                p => p,
            };
            let (target, fingers, kp) = match self.phase {
                Phase::Approach => (ik(standoff, psi, &q), 1.0, KP),
                Phase::Enter => (ik(payload, psi, &q), 1.0, KP),
                Phase::Close(_) => (ik(payload, psi, &q), -1.0, KP),
                Phase::Carry => (Some(self.start), -1.0, KP_CARRY),
            };
            let target = target.unwrap_or([q[0], q[1], q[2]]);
            // Computed torque on the arm's joints, critically damped: M (kp e - kd v) + bias - passive.
            let kd = 2.0 * kp.sqrt();
            g.sim.data.forward();
            let nv = g.sim.qvel().len();
            let mut m = vec![0.0; nv * nv];
            g.sim.data.full_m(&mut m).unwrap();
            let (bias, passive) = (g.sim.data.qfrc_bias(), g.sim.data.qfrc_passive());
            let acc: Vec<f64> = (0..3).map(|j| kp * wrap(target[j] - q[j]) - kd * v[j]).collect();
            let mut a = [fingers as f32; 5];
            for j in 0..3 {
                let tau: f64 = (0..3).map(|k| m[j * nv + k] * acc[k]).sum::<f64>() + bias[j] - passive[j];
                a[j] = (tau / GEARS[j]).clamp(-1.0, 1.0) as f32;
            }
            a
        }
    }

    /// Runs the controller on `episodes` seeds from `base`: (successes, episodes with a grasp, mean return).
    fn run(base: u64, episodes: u64, adhesion: bool) -> (u64, u64, f64) {
        let mut g = Gripper::new(false).unwrap();
        g.adhesion = adhesion;
        let mut obs = [0.0f32; OBS_DIM];
        let (mut successes, mut grasps, mut total) = (0, 0, 0.0);
        for seed in base..base + episodes {
            g.reset(seed, &mut obs).unwrap();
            let mut script = Script::new(&g);
            let mut grasped = false;
            loop {
                let a = script.act(&mut g);
                let out = g.step(&a, &mut obs).unwrap();
                total += f64::from(out.reward);
                grasped |= g.grasped();
                if out.terminated || out.truncated {
                    break;
                }
            }
            successes += u64::from(g.success() == Some(true));
            grasps += u64::from(grasped);
        }
        (successes, grasps, total / episodes as f64)
    }

    #[test]
    fn a_scripted_controller_brings_the_payload_home_and_the_adhesion_keeps_hold_of_it() {
        let episodes = 200;
        let (home, grasps, mean) = run(10_000, episodes, true);
        eprintln!("scripted gripper: {home}/{episodes} brought home, {grasps} grasped, mean return {mean:.2}");
        let (home_contact, grasps_contact, mean_contact) = run(10_000, episodes, false);
        eprintln!(
            "contact alone: {home_contact}/{episodes} brought home, {grasps_contact} grasped, mean return {mean_contact:.2}"
        );
        assert!(home * 10 >= episodes * 7, "{home} of {episodes} brought home");
        assert!(mean > -26.0, "mean return {mean:.2}");
        assert!(home_contact * 3 < home * 2, "contact alone brought {home_contact} home, the adhesion {home}");
    }
}
