//! The MuJoCo side shared by the physics tasks: model loading and frame-skipped stepping.

use mujoco_rs::prelude::{MjData, MjModel};

use super::{TaskError, TaskName};

/// A MuJoCo model and its data, owned together so a task can be moved between threads.
#[derive(Debug)]
pub(crate) struct Sim {
    pub(crate) data: MjData<Box<MjModel>>,
    /// Physics steps per control step.
    substeps: usize,
}

impl Sim {
    /// Compiles the task's MJCF (written for this project, kept next to the task) and allocates its data.
    pub(crate) fn load(task: TaskName, xml: &str, substeps: usize) -> Result<Self, TaskError> {
        let model = MjModel::from_xml_string(xml).map_err(|e| TaskError::Model { task, message: e.to_string() })?;
        let data = MjData::try_new(Box::new(model)).map_err(|e| TaskError::Model { task, message: e.to_string() })?;
        Ok(Sim { data, substeps })
    }

    /// Seconds per control step.
    pub(crate) fn control_dt(&self) -> f64 {
        self.data.model_opt().timestep * self.substeps as f64
    }

    /// Puts the simulation at rest at `qpos0`, then sets the given positions and velocities.
    pub(crate) fn set_state(&mut self, qpos: &[f64], qvel: &[f64]) {
        self.data.reset();
        self.data.qpos_mut()[..qpos.len()].copy_from_slice(qpos);
        self.data.qvel_mut()[..qvel.len()].copy_from_slice(qvel);
        self.data.forward();
    }

    /// Applies `ctrl` (already in the actuators' ranges) for one control step.
    pub(crate) fn advance(&mut self, ctrl: &[f64]) {
        self.data.ctrl_mut()[..ctrl.len()].copy_from_slice(ctrl);
        for _ in 0..self.substeps {
            self.data.step();
        }
    }

    pub(crate) fn qpos(&self) -> &[f64] {
        self.data.qpos()
    }

    pub(crate) fn qvel(&self) -> &[f64] {
        self.data.qvel()
    }

    /// World position of site `id` (sites are numbered in MJCF order).
    pub(crate) fn site(&self, id: usize) -> [f64; 3] {
        self.data.site_xpos()[id]
    }
}
