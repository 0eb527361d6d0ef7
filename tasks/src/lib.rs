//! hippo's task suite: the partially observed tasks of the paper (its Section 5 and Supplementary), behind one
//! Gymnasium-shaped interface.
//!
//! Every task:
//! - is built from a [`TaskConfig`] by [`make`], in a partially observed default or a `full` oracle variant
//!   that also shows what the default hides;
//! - is reset with a seed, and the same seed with the same actions gives a bit-identical episode;
//! - takes actions in `[-1, 1]` per dimension (finite values outside are clipped, NaN/inf and wrong lengths are
//!   refused) and scales them inside;
//! - reports `terminated` and `truncated` separately. None of the tasks has a terminal state: every episode
//!   ends by truncation at the task's horizon `T`, which a learner must bootstrap through.
//!
//! Observations are flat `f32` vectors. Pixel tasks put the grey-scale frame first (row-major, values in
//! `[0, 1]`, `frame.height * frame.width` entries) and any extra features after it.

pub mod cartpole;
pub mod gripper;
mod mj;
pub mod pendulum;
pub mod pixel_pendulum;
pub mod pixel_reacher;
pub mod raster;
pub mod reacher;
pub mod rng;
pub mod scene;
pub mod scripted;
pub mod watermaze;

use std::fmt;
use std::str::FromStr;

pub use contract::FrameShape;
use serde::{Deserialize, Serialize};

pub use cartpole::Cartpole;
pub use gripper::Gripper;
pub use pendulum::Pendulum;
pub use pixel_pendulum::PixelPendulum;
pub use pixel_reacher::PixelReacher;
pub use reacher::Reacher;
pub use watermaze::Watermaze;

/// The seven tasks. The string names are what configs and the CLI use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TaskName {
    Pendulum,
    Cartpole,
    Reacher,
    Gripper,
    Watermaze,
    PixelPendulum,
    PixelReacher,
    /// An environment hippo does not step itself (a Gymnasium environment behind the Python package's
    /// actor): it has a spec but no config names it, and [`make`] refuses it.
    External,
}

impl TaskName {
    pub const ALL: [TaskName; 7] = [
        TaskName::Pendulum,
        TaskName::Cartpole,
        TaskName::Reacher,
        TaskName::Gripper,
        TaskName::Watermaze,
        TaskName::PixelPendulum,
        TaskName::PixelReacher,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            TaskName::Pendulum => "pendulum",
            TaskName::Cartpole => "cartpole",
            TaskName::Reacher => "reacher",
            TaskName::Gripper => "gripper",
            TaskName::Watermaze => "watermaze",
            TaskName::PixelPendulum => "pixel-pendulum",
            TaskName::PixelReacher => "pixel-reacher",
            TaskName::External => "external",
        }
    }

    /// Whether the task renders frames (and so reads [`TaskConfig::frame_size`]).
    pub fn is_pixel(self) -> bool {
        matches!(self, TaskName::PixelPendulum | TaskName::PixelReacher)
    }

    fn known_list() -> String {
        TaskName::ALL.map(TaskName::as_str).join(", ")
    }
}

impl fmt::Display for TaskName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for TaskName {
    type Err = TaskError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        TaskName::ALL
            .into_iter()
            .find(|t| t.as_str() == s)
            .ok_or_else(|| TaskError::UnknownTask { name: s.to_owned(), known: TaskName::known_list() })
    }
}

/// Smallest and largest frame side accepted by the pixel tasks.
pub const FRAME_SIZE_RANGE: std::ops::RangeInclusive<u32> = 8..=256;

/// Which task to build and how. This is the `[task]` table of every config file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TaskConfig {
    /// Task name: one of `pendulum`, `cartpole`, `reacher`, `gripper`, `watermaze`, `pixel-pendulum`,
    /// `pixel-reacher`.
    pub name: String,
    /// The oracle variant that also observes the hidden state (velocities, targets, platform...).
    /// Default: `false`.
    #[serde(default)]
    pub full: bool,
    /// Side of the square grey-scale frame of pixel tasks, in pixels. Default: 32. Ignored by the others.
    #[serde(default = "default_frame_size")]
    pub frame_size: u32,
}

fn default_frame_size() -> u32 {
    32
}

impl TaskConfig {
    pub fn new(name: TaskName) -> Self {
        TaskConfig { name: name.as_str().to_owned(), full: false, frame_size: default_frame_size() }
    }

    pub fn full(mut self, full: bool) -> Self {
        self.full = full;
        self
    }

    /// Parses a `[task]` table from TOML text, with a message that names the offending field.
    pub fn from_toml(text: &str) -> Result<Self, TaskError> {
        let config: TaskConfig = toml::from_str(text).map_err(|e| TaskError::Config(e.to_string()))?;
        config.validate()?;
        Ok(config)
    }

    /// Checks the name and the frame size.
    pub fn validate(&self) -> Result<TaskName, TaskError> {
        let name: TaskName = self.name.parse()?;
        if name.is_pixel() && !FRAME_SIZE_RANGE.contains(&self.frame_size) {
            return Err(TaskError::Config(format!(
                "frame_size = {} is outside {}..={}",
                self.frame_size,
                FRAME_SIZE_RANGE.start(),
                FRAME_SIZE_RANGE.end()
            )));
        }
        Ok(name)
    }
}

/// Builds a task from its config.
pub fn make(config: &TaskConfig) -> Result<Box<dyn Task>, TaskError> {
    let name = config.validate()?;
    let full = config.full;
    let size = config.frame_size as usize;
    Ok(match name {
        TaskName::Pendulum => Box::new(Pendulum::new(full)?),
        TaskName::Cartpole => Box::new(Cartpole::new(full)?),
        TaskName::Reacher => Box::new(Reacher::new(full)?),
        TaskName::Gripper => Box::new(Gripper::new(full)?),
        TaskName::Watermaze => Box::new(Watermaze::new(full)),
        TaskName::PixelPendulum => Box::new(PixelPendulum::new(full, size)?),
        TaskName::PixelReacher => Box::new(PixelReacher::new(full, size)?),
        // `validate` parses only the names of `TaskName::ALL`; this arm keeps the match total.
        TaskName::External => {
            return Err(TaskError::Config(
                "an external environment is stepped by its own actor (the hippo Python package), not built here".into(),
            ));
        }
    })
}

/// What a learner needs to know about a task to build networks for it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TaskSpec {
    pub name: TaskName,
    pub full: bool,
    /// Length of the flat observation vector (frame pixels included).
    pub obs_dim: usize,
    pub act_dim: usize,
    /// Episode length `T`: the step with index `T` (1-based) is truncated.
    pub horizon: usize,
    /// Seconds of simulated time per environment step.
    pub control_dt: f64,
    /// Present for pixel tasks: the first `height * width` observation entries are the frame.
    pub frame: Option<FrameShape>,
}

/// What one environment step returns besides the observation (which is written into the caller's buffer).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepOutcome {
    pub reward: f32,
    /// The episode reached a terminal state: do not bootstrap. No task here terminates.
    pub terminated: bool,
    /// The episode hit its time limit `T`: bootstrap through it.
    pub truncated: bool,
    /// Something the evaluation counts (for example, reaching the water-maze platform).
    pub event: Option<TaskEvent>,
}

/// Task events that evaluation statistics are built from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TaskEvent {
    /// The agent arrived on the goal in this step (the water-maze platform), starting an attempt's end.
    GoalReached,
    /// The agent was put at a new random place (the water maze after enough steps on the platform).
    Relocated,
}

/// One transition in Gymnasium's shape, for callers that prefer owned vectors.
#[derive(Debug, Clone, PartialEq)]
pub struct Transition {
    pub observation: Vec<f32>,
    pub reward: f32,
    pub terminated: bool,
    pub truncated: bool,
    pub event: Option<TaskEvent>,
}

/// Errors at the task boundary. Every message names what was wrong.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TaskError {
    #[error("unknown task {name:?}; known tasks: {known}")]
    UnknownTask { name: String, known: String },
    #[error("invalid task config: {0}")]
    Config(String),
    #[error("{task}: action has {got} values, expected {expected}")]
    ActionLength { task: TaskName, expected: usize, got: usize },
    #[error("{task}: action[{index}] = {value} is not finite")]
    NonFiniteAction { task: TaskName, index: usize, value: f32 },
    #[error("{task}: observation buffer has {got} slots, expected {expected}")]
    ObservationBuffer { task: TaskName, expected: usize, got: usize },
    #[error("{task}: step called before reset")]
    NotReset { task: TaskName },
    #[error("{task}: step called after the episode ended (horizon {horizon}); call reset")]
    EpisodeOver { task: TaskName, horizon: usize },
    #[error("{task}: the MuJoCo model failed to load: {message}")]
    Model { task: TaskName, message: String },
    /// An external environment misbehaved; the message names it and what it did.
    #[error("{0}")]
    External(String),
}

/// A seedable, partially observed control task.
pub trait Task: Send + std::fmt::Debug {
    fn spec(&self) -> &TaskSpec;

    /// Starts a new episode from `seed` and writes the first observation `o_1` into `obs`.
    fn reset(&mut self, seed: u64, obs: &mut [f32]) -> Result<(), TaskError>;

    /// Applies `action`, advances one control step and writes the next observation into `obs`.
    fn step(&mut self, action: &[f32], obs: &mut [f32]) -> Result<StepOutcome, TaskError>;

    /// Whether the episode so far meets the task's success criterion (read it at the episode's end);
    /// `None` for tasks judged by return alone.
    fn success(&self) -> Option<bool>;

    /// The present state as plane geometry, for pictures of episodes; `None` for tasks that have none
    /// (the pixel tasks show their frames, the water maze its trajectories).
    fn scene(&self) -> Option<scene::Scene> {
        None
    }

    /// [`Task::reset`] returning an owned observation.
    fn reset_vec(&mut self, seed: u64) -> Result<Vec<f32>, TaskError> {
        let mut obs = vec![0.0; self.spec().obs_dim];
        self.reset(seed, &mut obs)?;
        Ok(obs)
    }

    /// [`Task::step`] returning an owned [`Transition`].
    fn step_vec(&mut self, action: &[f32]) -> Result<Transition, TaskError> {
        let mut observation = vec![0.0; self.spec().obs_dim];
        let out = self.step(action, &mut observation)?;
        Ok(Transition {
            observation,
            reward: out.reward,
            terminated: out.terminated,
            truncated: out.truncated,
            event: out.event,
        })
    }
}

/// Episode bookkeeping shared by all tasks: the step counter and the argument checks of `reset`/`step`.
#[derive(Debug, Clone)]
pub(crate) struct Clock {
    spec: TaskSpec,
    /// Steps taken in the current episode; `None` before the first reset.
    t: Option<usize>,
}

impl Clock {
    pub(crate) fn new(spec: TaskSpec) -> Self {
        Clock { spec, t: None }
    }

    pub(crate) fn spec(&self) -> &TaskSpec {
        &self.spec
    }

    /// Steps taken so far in this episode (0 right after reset).
    pub(crate) fn t(&self) -> usize {
        self.t.unwrap_or(0)
    }

    pub(crate) fn check_obs(&self, obs: &[f32]) -> Result<(), TaskError> {
        if obs.len() != self.spec.obs_dim {
            return Err(TaskError::ObservationBuffer {
                task: self.spec.name,
                expected: self.spec.obs_dim,
                got: obs.len(),
            });
        }
        Ok(())
    }

    pub(crate) fn reset(&mut self, obs: &[f32]) -> Result<(), TaskError> {
        self.check_obs(obs)?;
        self.t = Some(0);
        Ok(())
    }

    /// Validates a step's arguments and returns the action clipped to `[-1, 1]` in `clipped`.
    pub(crate) fn begin_step<'a>(
        &self,
        action: &[f32],
        obs: &[f32],
        clipped: &'a mut [f64],
    ) -> Result<&'a [f64], TaskError> {
        let task = self.spec.name;
        let Some(t) = self.t else { return Err(TaskError::NotReset { task }) };
        if t >= self.spec.horizon {
            return Err(TaskError::EpisodeOver { task, horizon: self.spec.horizon });
        }
        if action.len() != self.spec.act_dim {
            return Err(TaskError::ActionLength { task, expected: self.spec.act_dim, got: action.len() });
        }
        self.check_obs(obs)?;
        for (index, (&a, c)) in action.iter().zip(clipped.iter_mut()).enumerate() {
            if !a.is_finite() {
                return Err(TaskError::NonFiniteAction { task, index, value: a });
            }
            *c = f64::from(a.clamp(-1.0, 1.0));
        }
        Ok(&clipped[..action.len()])
    }

    /// Advances the counter after a successful step and builds the outcome.
    pub(crate) fn end_step(&mut self, reward: f64, event: Option<TaskEvent>) -> StepOutcome {
        let t = self.t() + 1;
        self.t = Some(t);
        StepOutcome { reward: reward as f32, terminated: false, truncated: t >= self.spec.horizon, event }
    }
}

/// Wraps an angle into `[-pi, pi)`.
pub fn wrap_angle(theta: f64) -> f64 {
    use std::f64::consts::{PI, TAU};
    (theta + PI).rem_euclid(TAU) - PI
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unknown_task_lists_known_ones() {
        let err = make(&TaskConfig { name: "pendulm".into(), full: false, frame_size: 32 }).err();
        let msg = err.expect("unknown name must fail").to_string();
        assert!(msg.contains("pendulm"), "{msg}");
        for t in TaskName::ALL {
            assert!(msg.contains(t.as_str()), "{msg} should list {t}");
        }
    }

    #[test]
    fn malformed_configs_are_refused_with_the_field_named() {
        let unknown_field = TaskConfig::from_toml("name = \"pendulum\"\nfulll = true\n").unwrap_err();
        assert!(unknown_field.to_string().contains("fulll"), "{unknown_field}");
        let wrong_type = TaskConfig::from_toml("name = \"pendulum\"\nfull = \"yes\"\n").unwrap_err();
        assert!(wrong_type.to_string().contains("full"), "{wrong_type}");
        let missing = TaskConfig::from_toml("full = true\n").unwrap_err();
        assert!(missing.to_string().contains("name"), "{missing}");
        let bad_size = TaskConfig::from_toml("name = \"pixel-pendulum\"\nframe_size = 4\n").unwrap_err();
        assert!(bad_size.to_string().contains("frame_size = 4"), "{bad_size}");
        let ok = TaskConfig::from_toml("name = \"pixel-reacher\"\nfull = true\nframe_size = 48\n").unwrap();
        assert_eq!(ok, TaskConfig { name: "pixel-reacher".into(), full: true, frame_size: 48 });
    }

    #[test]
    fn wrap_angle_stays_in_range() {
        use std::f64::consts::PI;
        for k in -20..=20 {
            let theta = f64::from(k) * 0.7;
            let w = wrap_angle(theta);
            assert!((-PI..PI).contains(&w));
            assert!(((theta - w) / (2.0 * PI) - ((theta - w) / (2.0 * PI)).round()).abs() < 1e-9);
        }
    }
}
