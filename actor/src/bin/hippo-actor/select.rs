//! Which tasks a command runs (`demo`, `bench`).

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use tasks::{TaskConfig, TaskName};

/// Which tasks to run: all by default, or one by name or from a config file's `[task]` table.
#[derive(Debug, Args)]
pub struct Select {
    /// A task name (pendulum, cartpole, reacher, gripper, watermaze, pixel-pendulum, pixel-reacher).
    #[arg(long, conflicts_with = "config")]
    task: Option<String>,
    /// A TOML file with the task config (fields: name, full, frame_size).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Use the `full` oracle variant (where the command lets you choose).
    #[arg(long)]
    full: bool,
}

impl Select {
    pub fn configs(&self) -> Result<Vec<TaskConfig>> {
        if let Some(path) = &self.config {
            let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
            let config = TaskConfig::from_toml(&text).with_context(|| format!("in {}", path.display()))?;
            return Ok(vec![config]);
        }
        if let Some(name) = &self.task {
            let name: TaskName = name.parse()?;
            return Ok(vec![TaskConfig::new(name).full(self.full)]);
        }
        Ok(TaskName::ALL.iter().map(|&n| TaskConfig::new(n).full(self.full)).collect())
    }
}
