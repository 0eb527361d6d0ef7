//! Hand-written controllers that read a task's `full` observation. They are not agents: they exist to show
//! that each task is solvable in principle and to give a yardstick next to random actions (`hippo-actor
//! demo` runs them; the task tests assert they score far above random).

use super::rng::SplitMix64;
use super::{Task, TaskError, TaskName, pendulum, reacher};

/// A scripted controller for `name`'s full observation, if there is an easy one.
pub fn controller(name: TaskName) -> Option<fn(&[f32], &mut [f32])> {
    match name {
        TaskName::Pendulum => Some(pendulum_swing_up),
        TaskName::PixelPendulum => Some(pixel_pendulum_swing_up),
        TaskName::Cartpole => Some(cartpole_swing_up),
        TaskName::Reacher => Some(reacher_jacobian_transpose),
        TaskName::Watermaze => Some(watermaze_go_to_platform),
        TaskName::Gripper | TaskName::PixelReacher | TaskName::External => None,
    }
}

/// Energy pumping until the rod is near upright, then a PD hold. Full obs `[cos, sin, theta_dot]`.
pub fn pendulum_swing_up(obs: &[f32], action: &mut [f32]) {
    let (c, s, w) = (f64::from(obs[0]), f64::from(obs[1]), f64::from(obs[2]));
    let theta = s.atan2(c);
    // E = I w^2 / 2 + m g l/2 (cos - 1): zero upright at rest; dE/dt = w * torque.
    let energy = w * w / 6.0 + 5.0 * (c - 1.0);
    let torque = if c > 0.85 {
        -(12.0 * theta + 2.5 * w)
    } else if energy < 0.0 {
        pendulum::MAX_TORQUE * w.signum()
    } else {
        -0.5 * w.signum()
    };
    action[0] = (torque / pendulum::MAX_TORQUE).clamp(-1.0, 1.0) as f32;
}

/// [`pendulum_swing_up`] on the features that `pixel-pendulum`'s full variant appends to the frame.
pub fn pixel_pendulum_swing_up(obs: &[f32], action: &mut [f32]) {
    pendulum_swing_up(&obs[obs.len() - 3..], action);
}

/// Energy pumping through the cart, then a linear balance controller near upright.
/// Full obs `[x, cos, sin, x_dot, theta_dot, L]`.
pub fn cartpole_swing_up(obs: &[f32], action: &mut [f32]) {
    let [x, c, s, v, w, l] = [0, 1, 2, 3, 4, 5].map(|i| f64::from(obs[i]));
    let theta = s.atan2(c);
    let a = if c > 0.8 {
        // Push the cart under the pole, and gently back to the centre.
        (2.0 * theta * 10.0 + 3.0 * w + 0.5 * x + 1.0 * v) / 10.0
    } else {
        // E = I w^2/2 + m g L/2 (cos - 1) per unit mass; accelerating the pivot by u changes it at
        // -(L/2) u w cos(theta).
        let energy = l * l * w * w / 6.0 + 9.81 * l / 2.0 * (c - 1.0);
        let pump = if energy < 0.0 { -(w * c).signum() } else { (w * c).signum() * 0.2 };
        pump - 0.3 * x - 0.1 * v
    };
    action[0] = a.clamp(-1.0, 1.0) as f32;
}

/// Jacobian-transpose control of the fingertip towards the target. Full obs as [`reacher`] documents.
pub fn reacher_jacobian_transpose(obs: &[f32], action: &mut [f32]) {
    let o = |i: usize| f64::from(obs[i]);
    let err = [o(11) - o(9), o(12) - o(10)];
    let mut phi = 0.0;
    let mut link_dirs = [[0.0; 2]; 3];
    for (j, dir) in link_dirs.iter_mut().enumerate() {
        phi += o(3 + j).atan2(o(j));
        *dir = [-phi.sin(), phi.cos()];
    }
    for j in 0..3 {
        // Column j of the Jacobian: sum over the links at and after joint j of l_i * d/dphi (cos, sin).
        let jt_err: f64 =
            (j..3).map(|i| reacher::LINKS[i] * (link_dirs[i][0] * err[0] + link_dirs[i][1] * err[1])).sum();
        action[j] = (60.0 * jt_err - 0.15 * o(6 + j)).clamp(-1.0, 1.0) as f32;
    }
}

/// Steers straight at the platform and brakes on it. Full obs `[x, y, vx, vy, on, cx, cy]`.
pub fn watermaze_go_to_platform(obs: &[f32], action: &mut [f32]) {
    watermaze_go_to([f64::from(obs[5]), f64::from(obs[6])], obs, action);
}

/// A PD step towards `goal` from the water maze's `[x, y, vx, vy, ..]`.
fn watermaze_go_to(goal: [f64; 2], obs: &[f32], action: &mut [f32]) {
    for i in 0..2 {
        let to_goal = goal[i] - f64::from(obs[i]);
        action[i] = (3.0 * to_goal - 1.5 * f64::from(obs[2 + i])).clamp(-1.0, 1.0) as f32;
    }
}

/// Uniform random actions in `[-1, 1]`, from a seeded stream.
pub fn random_action(rng: &mut SplitMix64, action: &mut [f32]) {
    for a in action {
        *a = rng.uniform(-1.0, 1.0) as f32;
    }
}

/// Return of one episode of `task` from `seed` under `policy(obs, action)`.
pub fn episode_return(
    task: &mut dyn Task,
    seed: u64,
    mut policy: impl FnMut(&[f32], &mut [f32]),
) -> Result<f64, TaskError> {
    let spec = task.spec().clone();
    let mut obs = vec![0.0f32; spec.obs_dim];
    let mut action = vec![0.0f32; spec.act_dim];
    task.reset(seed, &mut obs)?;
    let mut total = 0.0;
    loop {
        policy(&obs, &mut action);
        let out = task.step(&action, &mut obs)?;
        total += f64::from(out.reward);
        if out.terminated || out.truncated {
            return Ok(total);
        }
    }
}

/// A yardstick for the water maze's attempt statistics (the paper's figure 3b), not an agent: from the partial
/// observation `[x, y, vx, vy, on_platform]` it sweeps an outward spiral (radius 0.1 to 0.85, 0.3 between
/// turns) until it stands on the platform. With `remember` it then heads back to the place where it first
/// stood on it after every relocation; without, it starts the spiral again. What an agent's attempt
/// ratios mean is set by these two: memory makes attempts 2 and 3 a fraction of attempt 1, a memoryless
/// search gives ratios of 1 or more (a mean of ratios exceeds 1 when attempt 1 is sometimes short).
#[derive(Debug, Clone)]
pub struct WatermazeSearcher {
    remember: bool,
    memory: Option<[f64; 2]>,
    /// Spiral parameter; `None` while still heading to the spiral's start.
    angle: Option<f64>,
    last: Option<[f64; 2]>,
}

impl WatermazeSearcher {
    const PITCH: f64 = 0.3;

    pub fn new(remember: bool) -> Self {
        WatermazeSearcher { remember, memory: None, angle: None, last: None }
    }

    /// Call at every episode start.
    pub fn reset(&mut self) {
        *self = WatermazeSearcher::new(self.remember);
    }

    fn radius(s: f64) -> f64 {
        0.1 + Self::PITCH * s / std::f64::consts::TAU
    }

    fn spiral(s: f64) -> [f64; 2] {
        let r = Self::radius(s);
        [r * s.cos(), r * s.sin()]
    }

    pub fn act(&mut self, obs: &[f32], action: &mut [f32]) {
        let p = [f64::from(obs[0]), f64::from(obs[1])];
        let v = [f64::from(obs[2]), f64::from(obs[3])];
        // A relocation puts the agent elsewhere at rest, away from the wall (where it also stops).
        let jumped = self.last.is_some_and(|l| (p[0] - l[0]).hypot(p[1] - l[1]) > 0.1);
        if jumped && v == [0.0, 0.0] && p[0].hypot(p[1]) < 0.999 {
            self.angle = None;
        }
        self.last = Some(p);
        if obs[4] > 0.5 && self.memory.is_none() {
            self.memory = Some(p);
        }
        let goal = match (self.remember, self.memory) {
            (true, Some(m)) => m,
            _ => match self.angle {
                None => {
                    let start = Self::spiral(0.0);
                    if (p[0] - start[0]).hypot(p[1] - start[1]) < 0.15 {
                        self.angle = Some(0.0);
                    }
                    start
                }
                Some(s) => {
                    let next = s + 0.12 / Self::radius(s).max(0.1);
                    self.angle = Some(if Self::radius(next) > 0.85 { 0.0 } else { next });
                    Self::spiral(s)
                }
            },
        };
        watermaze_go_to(goal, obs, action);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{TaskEvent, watermaze::Watermaze};

    /// Counted as the evaluation counts them: the mean over episodes of attempt 2 / attempt 1, the
    /// episodes it is taken over, the ratio of the mean attempt steps as `hippo eval` prints them
    /// (attempt 2 over the episodes that completed it, attempt 1 over those that completed attempt 1),
    /// and the same ratio with both means over the episodes that completed attempt 2.
    fn attempt2_ratio(remember: bool, episodes: u64) -> (f64, usize, f64, f64) {
        let mut task = Watermaze::new(false);
        let mut searcher = WatermazeSearcher::new(remember);
        let (mut obs, mut action) = ([0.0f32; 5], [0.0f32; 2]);
        let (mut ratios, mut first, mut second, mut paired_first) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for seed in 0..episodes {
            task.reset(1000 + seed, &mut obs).unwrap();
            searcher.reset();
            let (mut t, mut start, mut attempts) = (0, 0, Vec::new());
            loop {
                searcher.act(&obs, &mut action);
                let out = task.step(&action, &mut obs).unwrap();
                t += 1;
                match out.event {
                    Some(TaskEvent::GoalReached) => attempts.push(t - start),
                    Some(TaskEvent::Relocated) => start = t,
                    None => {}
                }
                if out.truncated || out.terminated {
                    break;
                }
            }
            first.extend(attempts.first().map(|&a| a as f64));
            if attempts.len() >= 2 {
                ratios.push(attempts[1] as f64 / attempts[0] as f64);
                second.push(attempts[1] as f64);
                paired_first.push(attempts[0] as f64);
            }
        }
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        (mean(&ratios), ratios.len(), mean(&second) / mean(&first), mean(&second) / mean(&paired_first))
    }

    #[test]
    fn the_water_maze_attempt_ratio_tells_memory_from_search() {
        let (with, n_with, of_means_with, paired_with) = attempt2_ratio(true, 300);
        let (without, n_without, of_means_without, paired_without) = attempt2_ratio(false, 300);
        println!(
            "spiral searcher, attempt 2 / attempt 1: {with:.2} remembering ({n_with} episodes), \
             {without:.2} searching again ({n_without} episodes); ratio of the mean steps: \
             {of_means_with:.2} remembering, {of_means_without:.2} searching again; over the same episodes: \
             {paired_with:.2} remembering, {paired_without:.2} searching again"
        );
        assert!(of_means_with < of_means_without, "{of_means_with} vs {of_means_without}");
        assert!(paired_with < 0.6 && (0.85..1.15).contains(&paired_without), "{paired_with} vs {paired_without}");
        assert!(n_with > 150 && n_without > 150, "the spiral finds the platform in most episodes");
        assert!(with < 0.6, "remembering: {with}");
        assert!(without > 1.0, "searching again: {without}");
    }
}
