//! `hippo._hippo`: the Rust half of the `hippo` Python package.
//!
//! - [`Task`]: one of hippo's tasks, stepped in Rust. `hippo.envs.HippoEnv` wraps it as a
//!   `gymnasium.Env` (a pyo3 class cannot subclass one).
//! - [`TaskBatch`]: N instances of one task stepped in one call with the GIL released, resetting each
//!   instance when its episode ends (Gymnasium's same-step autoreset). `hippo.vector.HippoVectorEnv` wraps
//!   it as a `gymnasium.vector.VectorEnv`.
//!
//! - [`gym_actor::run_actor`]: any Gymnasium environment stepped by the actor process's own loop, its
//!   episodes streamed to replay (`hippo.actor.Actor` wraps it).
//!
//! Every error at this boundary is a Python `ValueError` whose message names what was wrong (the task's
//! own `TaskError` text); nothing here panics on user input.

mod gym_actor;

use std::sync::Mutex;

use numpy::{PyArray1, PyArray2, PyArray3, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use tasks::rng::SplitMix64;
use tasks::{TaskConfig, TaskEvent, TaskName, TaskSpec};

fn value_error(e: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(e.to_string())
}

fn make(name: &str, full: bool, frame_size: u32) -> PyResult<Box<dyn tasks::Task>> {
    let config = TaskConfig { name: name.to_owned(), full, frame_size };
    tasks::make(&config).map_err(value_error)
}

fn event_name(event: Option<TaskEvent>) -> Option<&'static str> {
    event.map(|e| match e {
        TaskEvent::GoalReached => "goal_reached",
        TaskEvent::Relocated => "relocated",
    })
}

/// The task's spec as a dict: name, full, obs_dim, act_dim, horizon, control_dt, frame ((height, width) or
/// None).
fn spec_dict<'py>(py: Python<'py>, spec: &TaskSpec) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("name", spec.name.as_str())?;
    d.set_item("full", spec.full)?;
    d.set_item("obs_dim", spec.obs_dim)?;
    d.set_item("act_dim", spec.act_dim)?;
    d.set_item("horizon", spec.horizon)?;
    d.set_item("control_dt", spec.control_dt)?;
    d.set_item("frame", spec.frame.map(|f| (f.height, f.width)))?;
    Ok(d)
}

/// The names of hippo's tasks, as configs and `Task(name)` take them.
#[pyfunction]
fn task_names() -> Vec<&'static str> {
    TaskName::ALL.iter().map(|t| t.as_str()).collect()
}

/// A task and its observation buffer. The lock makes the class shareable between Python threads; a call
/// holds it for one reset or step.
struct Inner {
    task: Box<dyn tasks::Task>,
    obs: Vec<f32>,
}

/// One of hippo's tasks, stepped in Rust.
///
/// Task(name, full=False, frame_size=32). Actions are float32 arrays of length act_dim in [-1, 1]
/// (finite values outside are clipped); reset(seed) starts the episode that seed names, the same one on
/// every call and every machine.
#[pyclass(module = "hippo._hippo")]
struct Task {
    inner: Mutex<Inner>,
    spec: TaskSpec,
}

impl Task {
    fn lock(&self) -> PyResult<std::sync::MutexGuard<'_, Inner>> {
        self.inner.lock().map_err(|_| PyRuntimeError::new_err("the task was poisoned by a panic in another thread"))
    }
}

#[pymethods]
impl Task {
    #[new]
    #[pyo3(signature = (name, full = false, frame_size = 32))]
    fn new(name: &str, full: bool, frame_size: u32) -> PyResult<Self> {
        let task = make(name, full, frame_size)?;
        let spec = task.spec().clone();
        let obs = vec![0.0; spec.obs_dim];
        Ok(Task { inner: Mutex::new(Inner { task, obs }), spec })
    }

    /// name, full, obs_dim, act_dim, horizon, control_dt and frame ((height, width) for pixel tasks, else
    /// None).
    #[getter]
    fn spec<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        spec_dict(py, &self.spec)
    }

    /// Starts the episode of `seed` and returns its first observation (a new float32 array).
    fn reset<'py>(&self, py: Python<'py>, seed: u64) -> PyResult<Bound<'py, PyArray1<f32>>> {
        let mut guard = self.lock()?;
        let Inner { task, obs } = &mut *guard;
        task.reset(seed, obs).map_err(value_error)?;
        Ok(PyArray1::from_slice(py, obs))
    }

    /// Applies `action` (float32, length act_dim) and returns (observation, reward, terminated, truncated,
    /// event), where event is None, "goal_reached" or "relocated" (the water maze).
    #[allow(clippy::type_complexity)]
    fn step<'py>(
        &self,
        py: Python<'py>,
        action: PyReadonlyArray1<'py, f32>,
    ) -> PyResult<(Bound<'py, PyArray1<f32>>, f32, bool, bool, Option<&'static str>)> {
        let action = action.as_slice().map_err(value_error)?;
        let mut guard = self.lock()?;
        let Inner { task, obs } = &mut *guard;
        let out = task.step(action, obs).map_err(value_error)?;
        Ok((PyArray1::from_slice(py, obs), out.reward, out.terminated, out.truncated, event_name(out.event)))
    }

    /// Whether the episode so far meets the task's success rule (read it at the episode's end); None for
    /// tasks judged by return alone.
    fn success(&self) -> PyResult<Option<bool>> {
        Ok(self.lock()?.task.success())
    }

    /// The present state as a (size, size, 3) uint8 RGB image: the scene's shapes for the MuJoCo tasks, the
    /// observed frame (grey, scaled up to the nearest multiple of its side) for the pixel tasks; None for the
    /// water maze, which has no picture of a single moment.
    fn render<'py>(&self, py: Python<'py>, size: usize) -> PyResult<Option<Bound<'py, PyArray3<u8>>>> {
        if !(8..=2048).contains(&size) {
            return Err(PyValueError::new_err(format!("render size {size} is outside 8..=2048")));
        }
        let guard = self.lock()?;
        let (image, side) = if let Some(frame) = self.spec.frame {
            let (h, w) = (frame.height, frame.width);
            let k = (size / h.max(w)).max(1);
            let mut image = vec![0u8; h * k * w * k * 3];
            for row in 0..h * k {
                for col in 0..w * k {
                    let v = (guard.obs[(row / k) * w + col / k].clamp(0.0, 1.0) * 255.0).round() as u8;
                    image[(row * w * k + col) * 3..][..3].fill(v);
                }
            }
            (image, [h * k, w * k])
        } else if let Some(scene) = guard.task.scene() {
            (scene.rgb(size), [size, size])
        } else {
            return Ok(None);
        };
        drop(guard);
        let array = PyArray1::from_vec(py, image).reshape([side[0], side[1], 3])?;
        Ok(Some(array))
    }

    fn __repr__(&self) -> String {
        format!(
            "Task(name={:?}, full={}, obs_dim={}, act_dim={}, horizon={})",
            self.spec.name.as_str(),
            if self.spec.full { "True" } else { "False" },
            self.spec.obs_dim,
            self.spec.act_dim,
            self.spec.horizon
        )
    }
}

/// One instance of a batch: its task and where its seeds come from.
struct Instance {
    task: Box<dyn tasks::Task>,
    /// Draws the seed of each episode after the first.
    seeds: SplitMix64,
}

/// What one batched step gives back, written in Rust with the GIL released.
struct BatchStep {
    obs: Vec<f32>,
    rewards: Vec<f32>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
    /// The last observation of each instance whose episode ended in this step (its row in `obs` holds the
    /// next episode's first observation).
    final_obs: Vec<(usize, Vec<f32>)>,
    /// The success of each ended episode, for tasks that have a success rule.
    success: Vec<(usize, Option<bool>)>,
}

/// N instances of one task, stepped in one call with the GIL released.
///
/// TaskBatch(name, n, full=False, frame_size=32). reset(seeds) starts instance i on seeds[i]; an instance
/// whose episode ends in step() is reset in the same call, on a seed drawn from its own stream (SplitMix64
/// of its first seed), so that a batch reset with the same seeds repeats every later episode too.
#[pyclass(module = "hippo._hippo")]
struct TaskBatch {
    instances: Mutex<Vec<Instance>>,
    spec: TaskSpec,
    /// Set by reset: step before reset is refused.
    ready: Mutex<bool>,
}

#[pymethods]
impl TaskBatch {
    #[new]
    #[pyo3(signature = (name, n, full = false, frame_size = 32))]
    fn new(name: &str, n: usize, full: bool, frame_size: u32) -> PyResult<Self> {
        if n == 0 {
            return Err(PyValueError::new_err("a batch needs at least one instance (n = 0)"));
        }
        let mut instances = Vec::with_capacity(n);
        for _ in 0..n {
            instances.push(Instance { task: make(name, full, frame_size)?, seeds: SplitMix64::new(0) });
        }
        let spec = instances[0].task.spec().clone();
        Ok(TaskBatch { instances: Mutex::new(instances), spec, ready: Mutex::new(false) })
    }

    #[getter]
    fn spec<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        spec_dict(py, &self.spec)
    }

    #[getter]
    fn n(&self) -> PyResult<usize> {
        Ok(self.lock()?.len())
    }

    /// Starts instance i on seeds[i] and returns the first observations, shape (n, obs_dim).
    fn reset<'py>(&self, py: Python<'py>, seeds: Vec<u64>) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let dim = self.spec.obs_dim;
        let obs = py.detach(|| -> PyResult<Vec<f32>> {
            let mut instances = self.lock()?;
            if seeds.len() != instances.len() {
                return Err(PyValueError::new_err(format!(
                    "reset got {} seeds for a batch of {} instances",
                    seeds.len(),
                    instances.len()
                )));
            }
            let mut obs = vec![0.0; instances.len() * dim];
            for ((inst, &seed), row) in instances.iter_mut().zip(&seeds).zip(obs.chunks_exact_mut(dim)) {
                inst.seeds = SplitMix64::new(seed);
                inst.task.reset(seed, row).map_err(value_error)?;
            }
            Ok(obs)
        })?;
        *self.ready.lock().map_err(|_| PyRuntimeError::new_err("poisoned"))? = true;
        let n = obs.len() / dim;
        PyArray1::from_vec(py, obs).reshape([n, dim])
    }

    /// Applies actions (float32, shape (n, act_dim)) and returns (observations, rewards, terminated,
    /// truncated, final), where final is a dict {"obs": {i: last observation}, "success": {i: bool or
    /// None}} for the instances whose episode ended in this step (their row of observations already holds
    /// the next episode's first observation).
    #[allow(clippy::type_complexity)]
    fn step<'py>(
        &self,
        py: Python<'py>,
        actions: PyReadonlyArray2<'py, f32>,
    ) -> PyResult<(
        Bound<'py, PyArray2<f32>>,
        Bound<'py, PyArray1<f32>>,
        Bound<'py, PyArray1<bool>>,
        Bound<'py, PyArray1<bool>>,
        Bound<'py, PyDict>,
    )> {
        if !*self.ready.lock().map_err(|_| PyRuntimeError::new_err("poisoned"))? {
            return Err(PyValueError::new_err(format!("{}: step called before reset", self.spec.name)));
        }
        let (dim, act_dim) = (self.spec.obs_dim, self.spec.act_dim);
        let shape = actions.shape().to_vec();
        let actions = actions.as_slice().map_err(value_error)?;
        let out = py.detach(|| -> PyResult<BatchStep> {
            let mut instances = self.lock()?;
            let n = instances.len();
            if shape != [n, act_dim] {
                return Err(PyValueError::new_err(format!(
                    "{}: actions have shape {shape:?}, expected [{n}, {act_dim}]",
                    self.spec.name
                )));
            }
            let mut out = BatchStep {
                obs: vec![0.0; n * dim],
                rewards: Vec::with_capacity(n),
                terminated: Vec::with_capacity(n),
                truncated: Vec::with_capacity(n),
                final_obs: Vec::new(),
                success: Vec::new(),
            };
            for (i, ((inst, action), row)) in
                instances.iter_mut().zip(actions.chunks_exact(act_dim)).zip(out.obs.chunks_exact_mut(dim)).enumerate()
            {
                let step = inst.task.step(action, row).map_err(value_error)?;
                out.rewards.push(step.reward);
                out.terminated.push(step.terminated);
                out.truncated.push(step.truncated);
                if step.terminated || step.truncated {
                    out.final_obs.push((i, row.to_vec()));
                    out.success.push((i, inst.task.success()));
                    let seed = inst.seeds.next_u64();
                    inst.task.reset(seed, row).map_err(value_error)?;
                }
            }
            Ok(out)
        })?;
        let n = out.rewards.len();
        let fin = PyDict::new(py);
        let final_obs = PyDict::new(py);
        for (i, o) in out.final_obs {
            final_obs.set_item(i, PyArray1::from_vec(py, o))?;
        }
        let success = PyDict::new(py);
        for (i, s) in out.success {
            success.set_item(i, s)?;
        }
        fin.set_item("obs", final_obs)?;
        fin.set_item("success", success)?;
        Ok((
            PyArray1::from_vec(py, out.obs).reshape([n, dim])?,
            PyArray1::from_vec(py, out.rewards),
            PyArray1::from_vec(py, out.terminated),
            PyArray1::from_vec(py, out.truncated),
            fin,
        ))
    }
}

impl TaskBatch {
    fn lock(&self) -> PyResult<std::sync::MutexGuard<'_, Vec<Instance>>> {
        self.instances
            .lock()
            .map_err(|_| PyRuntimeError::new_err("the batch was poisoned by a panic in another thread"))
    }
}

/// The Rust half of the `hippo` package: `Task`, `TaskBatch`, `task_names` and `run_actor`.
#[pymodule]
fn _hippo(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Task>()?;
    m.add_class::<TaskBatch>()?;
    m.add_function(wrap_pyfunction!(task_names, m)?)?;
    m.add_function(wrap_pyfunction!(gym_actor::run_actor, m)?)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    // The seed sets of every evaluation: training evaluations, and the held-out test set.
    m.add("EVAL_SEED_BASE", policy::rollout::EVAL_SEED_BASE)?;
    m.add("TEST_SEED_BASE", policy::rollout::TEST_SEED_BASE)?;
    Ok(())
}
