//! Any Gymnasium environment as a hippo actor: [`GymTask`] puts the environment behind [`tasks::Task`], so
//! that the actor process's own loop (`actor::process::run_tasks`: the learner's snapshots, the plain-Rust
//! policy and its exploration noise, the uploader with its resends and backoff) steps it unchanged.
//!
//! The Python side (`hippo.actor.Actor`) hands over one adapter object per instance with two methods, so
//! that everything Gymnasium-specific stays in Python:
//! - `reset(seed) -> obs` (float32, obs_dim values);
//! - `step(action) -> (obs, reward, terminated, truncated, success)`, the action in [-1, 1] (the adapter
//!   maps it onto the environment's bounds), `success` the episode's `info["is_success"]` or None.
//!
//! This side checks what comes back (shape, finiteness, types) and cuts every episode at the horizon, so
//! that a misbehaving environment ends the actor with a message instead of reaching replay.

use std::sync::Arc;
use std::time::Duration;

use numpy::{PyArray1, PyReadonlyArray1};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use tasks::{StepOutcome, Task, TaskError, TaskName, TaskSpec};

/// A Python environment adapter as a task.
#[derive(Debug)]
struct GymTask {
    adapter: Py<PyAny>,
    /// The environment's name in messages.
    label: String,
    spec: TaskSpec,
    /// Steps taken in this episode; `None` before the first reset or after the episode ended.
    t: Option<usize>,
    success: Option<bool>,
}

impl GymTask {
    fn fail(&self, what: impl std::fmt::Display) -> TaskError {
        TaskError::External(format!("{}: {what}", self.label))
    }

    /// Copies an observation the adapter returned into `obs`, refusing a wrong size or a non-finite value.
    fn copy_obs(&self, value: &Bound<'_, PyAny>, obs: &mut [f32]) -> Result<(), TaskError> {
        let array: PyReadonlyArray1<'_, f32> =
            value.extract().map_err(|e| self.fail(format!("the observation is not a float32 vector: {e}")))?;
        let values = array.as_slice().map_err(|e| self.fail(e))?;
        if values.len() != obs.len() {
            return Err(self.fail(format!("the observation has {} values, expected {}", values.len(), obs.len())));
        }
        if let Some((i, v)) = values.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(self.fail(format!("observation[{i}] = {v} is not finite")));
        }
        obs.copy_from_slice(values);
        Ok(())
    }
}

impl Task for GymTask {
    fn spec(&self) -> &TaskSpec {
        &self.spec
    }

    fn reset(&mut self, seed: u64, obs: &mut [f32]) -> Result<(), TaskError> {
        Python::attach(|py| {
            let out =
                self.adapter.bind(py).call_method1("reset", (seed,)).map_err(|e| self.fail(format!("reset: {e}")))?;
            self.copy_obs(&out, obs)
        })?;
        self.t = Some(0);
        self.success = None;
        Ok(())
    }

    fn step(&mut self, action: &[f32], obs: &mut [f32]) -> Result<StepOutcome, TaskError> {
        let task = TaskName::External;
        let Some(t) = self.t else { return Err(TaskError::NotReset { task }) };
        if action.len() != self.spec.act_dim {
            return Err(TaskError::ActionLength { task, expected: self.spec.act_dim, got: action.len() });
        }
        let clipped: Vec<f32> = action.iter().map(|a| a.clamp(-1.0, 1.0)).collect();
        let (reward, terminated, truncated, success) = Python::attach(|py| {
            let a = PyArray1::from_slice(py, &clipped);
            let out = self.adapter.bind(py).call_method1("step", (a,)).map_err(|e| self.fail(format!("step: {e}")))?;
            let (o, reward, terminated, truncated, success): (Bound<'_, PyAny>, f64, bool, bool, Option<bool>) =
                out.extract().map_err(|e| self.fail(format!("step returned {out}: {e}")))?;
            self.copy_obs(&o, obs)?;
            Ok::<_, TaskError>((reward, terminated, truncated, success))
        })?;
        if !reward.is_finite() {
            return Err(self.fail(format!("the reward {reward} is not finite")));
        }
        let t = t + 1;
        // The horizon cuts an episode that the environment would run on: a truncation, bootstrapped through.
        let truncated = !terminated && (truncated || t >= self.spec.horizon);
        self.t = if terminated || truncated { None } else { Some(t) };
        if terminated || truncated {
            self.success = success;
        }
        Ok(StepOutcome { reward: reward as f32, terminated, truncated, event: None })
    }

    fn success(&self) -> Option<bool> {
        self.success
    }
}

fn init_tracing() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(net::init_tracing);
}

/// Runs the actor process's loop on Python environment adapters until `max_episodes` are acknowledged
/// (or forever with 0), Ctrl-C, or an error; returns its counters.
///
/// `config_json` is an `actor::process::ActorConfig` as JSON (the `task` field is not read). With an
/// `evaluator` adapter (an instance of its own) the actor also runs its share of the evaluations of a
/// learner whose config names an episode shape (`actor::evaluate`). The GIL is released while the actor
/// runs; every 100 ms the caller's thread checks for signals, and a KeyboardInterrupt stops the actor
/// at once (what replay has not acknowledged is not kept, as for a stopped hippo-actor), then is raised.
#[pyfunction]
#[pyo3(signature = (adapters, obs_dim, act_dim, horizon, label, config_json, evaluator=None))]
#[allow(clippy::too_many_arguments)]
pub fn run_actor<'py>(
    py: Python<'py>,
    adapters: Vec<Py<PyAny>>,
    obs_dim: usize,
    act_dim: usize,
    horizon: usize,
    label: String,
    config_json: &str,
    evaluator: Option<Py<PyAny>>,
) -> PyResult<Bound<'py, PyDict>> {
    if adapters.is_empty() || obs_dim == 0 || act_dim == 0 || horizon == 0 {
        return Err(PyValueError::new_err(format!(
            "an actor needs at least one environment and positive sizes (envs {}, obs_dim {obs_dim}, act_dim \
             {act_dim}, horizon {horizon})",
            adapters.len()
        )));
    }
    let config: actor::process::ActorConfig =
        serde_json::from_str(config_json).map_err(|e| PyValueError::new_err(format!("actor config: {e}")))?;
    let spec =
        TaskSpec { name: TaskName::External, full: false, obs_dim, act_dim, horizon, control_dt: 0.0, frame: None };
    let instance = |adapter| {
        Box::new(GymTask { adapter, label: label.clone(), spec: spec.clone(), t: None, success: None }) as Box<dyn Task>
    };
    let instances: Vec<Box<dyn Task>> = adapters.into_iter().map(instance).collect();
    let evaluator = evaluator.map(instance);
    init_tracing();
    let stop = net::CancellationToken::new();
    let mut interrupt: Option<PyErr> = None;
    let result: anyhow::Result<Arc<actor::process::ActorStats>> = py.detach(|| {
        let runtime = tokio::runtime::Runtime::new()?;
        runtime.block_on(async {
            let mut handle = tokio::spawn(actor::process::run_tasks(config, instances, evaluator, stop.clone()));
            loop {
                tokio::select! {
                    r = &mut handle => break r.map_err(|e| anyhow::anyhow!("the actor task failed: {e}"))?,
                    () = tokio::time::sleep(Duration::from_millis(100)) => {
                        if interrupt.is_none() && let Err(e) = Python::attach(|py| py.check_signals()) {
                            tracing::info!("interrupted: the actor stops; episodes replay has not acknowledged are not kept");
                            interrupt = Some(e);
                            stop.cancel();
                        }
                    }
                }
            }
        })
    });
    if let Some(e) = interrupt {
        return Err(e);
    }
    let stats = result.map_err(|e| PyRuntimeError::new_err(format!("{e:#}")))?;
    let d = PyDict::new(py);
    use std::sync::atomic::Ordering::Relaxed;
    d.set_item("steps", stats.steps.load(Relaxed))?;
    d.set_item("episodes", stats.episodes.load(Relaxed))?;
    d.set_item("acked", stats.acked.load(Relaxed))?;
    d.set_item("policy_version", stats.policy_version.load(Relaxed))?;
    Ok(d)
}
