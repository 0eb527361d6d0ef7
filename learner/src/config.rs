//! The training config: one TOML file with `[task]` (or `[episode]`), `[agent]` (with `[agent.actor]`,
//! `[agent.critic]`), `[run]`, `[embedded]` and `[noise]` tables. `[task]` names a built-in task, which the
//! learner can step itself; `[episode]` instead names only the shape of the episodes of an environment the
//! actors bring (a Gymnasium environment behind `hippo.Actor`), and the learner service then takes its
//! evaluations from the actors ([`crate::actor_eval`]). `[run]` is the run's lifecycle, which both modes read
//! (`crate::run`); `[embedded]` and `[noise]` are read only by the embedded trainer (its actor threads and
//! its in-process replay), whose counterparts in the distributed mode are the actor's and replay's own
//! settings. Every field has a documented default; per-task presets live in `configs/`. Unknown fields
//! are refused, so a typo is an error, not a silently ignored setting. A config written before `[embedded]`
//! existed, with those fields under `[run]`, still loads: they are read as `[embedded]`'s, with a warning.

use std::path::Path;

use contract::Sampling;
use policy::rollout::NoiseConfig;
use serde::{Deserialize, Serialize};
use tasks::{TaskConfig, TaskName, TaskSpec};

use crate::agent::AgentConfig;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// The built-in task (one of `[task]` and `[episode]`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub task: Option<TaskConfig>,
    /// The episodes of an environment only the actors step (one of `[task]` and `[episode]`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub episode: Option<EpisodeShape>,
    #[serde(default)]
    pub agent: AgentConfig,
    #[serde(default)]
    pub run: RunConfig,
    #[serde(default)]
    pub embedded: EmbeddedConfig,
    /// Exploration noise of deterministic policies. Default: Gaussian, sigma 0.1.
    #[serde(default)]
    pub noise: NoiseConfig,
}

/// The episodes a learner trains on when no built-in task makes them: their observation and action sizes
/// and the longest one. The learner builds its networks from these; replay and the actors refuse episodes
/// of other sizes, and the learner leaves out of its batches any episode longer than `horizon`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EpisodeShape {
    /// The environment's name in logs, plots and `hippo status` (e.g. `Pendulum-P`). Default `external`.
    #[serde(default = "default_episode_name")]
    pub name: String,
    /// Observation values per step.
    pub obs_dim: usize,
    /// Action values per step (the actor maps [-1, 1] onto the environment's bounds).
    pub act_dim: usize,
    /// The longest episode, in steps.
    pub horizon: usize,
}

fn default_episode_name() -> String {
    "external".into()
}

/// The run's lifecycle, the same in both modes: the seed, the batches, how often the learner publishes,
/// evaluates and checkpoints, and its threads.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunConfig {
    /// Seeds network init, training episodes and sampling. Default 0.
    pub seed: u64,
    /// Episodes per minibatch `N`. Default 32.
    pub batch_episodes: usize,
    /// Updates between policy snapshots published to the actors. Default 50.
    pub publish_every_updates: u64,
    /// Environment steps between evaluations (the embedded trainer also evaluates at the end; the learner
    /// service counts the steps replay has taken in); 0 turns them off. Default 5 000.
    pub eval_every_env_steps: u64,
    /// Episodes per evaluation. Default 100.
    pub eval_episodes: usize,
    /// Environment steps between checkpoints (and at the end, and in the service on the `Checkpoint`
    /// call). Default 10 000.
    pub checkpoint_every_env_steps: u64,
    /// Checkpoints kept; older ones are deleted. Default 3.
    pub keep_checkpoints: usize,
    /// libtorch intra-op threads (0: libtorch's default). Default 0.
    pub torch_threads: usize,
}

impl Default for RunConfig {
    fn default() -> Self {
        RunConfig {
            seed: 0,
            batch_episodes: 32,
            publish_every_updates: 50,
            eval_every_env_steps: 5_000,
            eval_episodes: 100,
            checkpoint_every_env_steps: 10_000,
            keep_checkpoints: 3,
            torch_threads: 0,
        }
    }
}

/// What only the embedded trainer (`hippo train`) reads: its actor threads, its in-process replay and how
/// long it trains. In the distributed mode these are the actors' and replay's own settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EmbeddedConfig {
    /// Environment steps to train for. Default 50 000.
    pub env_steps: u64,
    /// Actor threads stepping tasks. Default 1.
    pub actors: usize,
    /// Episodes with uniform random actions before the policy acts. Default 5.
    pub warmup_episodes: u64,
    /// Learner updates per environment step collected (the samples-per-insert ratio). Default 1.
    pub updates_per_env_step: f64,
    /// Replay capacity in steps; oldest episodes are evicted first. Default 1 000 000.
    pub replay_capacity_steps: usize,
    /// `uniform` or `length-proportional` episode sampling. Default `uniform`.
    pub sampling: Sampling,
    /// Save the replay buffer's contents in each checkpoint, so a resumed run keeps its data. Default true.
    pub checkpoint_replay: bool,
}

impl Default for EmbeddedConfig {
    fn default() -> Self {
        EmbeddedConfig {
            env_steps: 50_000,
            actors: 1,
            warmup_episodes: 5,
            updates_per_env_step: 1.0,
            replay_capacity_steps: 1_000_000,
            sampling: Sampling::Uniform,
            checkpoint_replay: true,
        }
    }
}

/// `[embedded]`'s fields, which configs written before that table existed hold under `[run]`.
const EMBEDDED_KEYS: [&str; 7] = [
    "env_steps",
    "actors",
    "warmup_episodes",
    "updates_per_env_step",
    "replay_capacity_steps",
    "sampling",
    "checkpoint_replay",
];

/// Moves `[embedded]`'s fields found under `[run]` to `[embedded]` (over what is there: an override
/// `run.env_steps=...` of a loaded config wins, as it did when the field lived in `[run]`).
fn move_embedded_fields(doc: &mut toml::Table) {
    let Some(toml::Value::Table(run)) = doc.get_mut("run") else { return };
    let moved: Vec<(String, toml::Value)> =
        EMBEDDED_KEYS.iter().filter_map(|k| run.remove(*k).map(|v| ((*k).to_owned(), v))).collect();
    if moved.is_empty() {
        return;
    }
    let names: Vec<&str> = moved.iter().map(|(k, _)| k.as_str()).collect();
    tracing::warn!(
        fields = names.join(", "),
        "config: these [run] fields are the embedded trainer's and are read as [embedded]'s; write them there \
         (run.X becomes embedded.X)"
    );
    let embedded = doc.entry("embedded").or_insert_with(|| toml::Value::Table(toml::Table::new()));
    if let toml::Value::Table(e) = embedded {
        e.extend(moved);
    }
}

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read config {path}: {source}")]
    Read { path: String, source: std::io::Error },
    #[error("config {path}: {message}")]
    Parse { path: String, message: String },
    #[error("invalid config: {0}")]
    Invalid(String),
}

impl TrainConfig {
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let p = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read { path: p.clone(), source })?;
        Self::parse(&text).map_err(|e| match e {
            ConfigError::Parse { message, .. } => ConfigError::Parse { path: p, message },
            other => other,
        })
    }

    pub fn parse(text: &str) -> Result<Self, ConfigError> {
        let parse = |message: String| ConfigError::Parse { path: "<text>".into(), message };
        let mut doc: toml::Table = toml::from_str(text).map_err(|e| parse(e.to_string()))?;
        move_embedded_fields(&mut doc);
        let config: TrainConfig =
            toml::Value::Table(doc).try_into().map_err(|e: toml::de::Error| parse(e.to_string()))?;
        config.validate()?;
        Ok(config)
    }

    /// Applies `key=value` overrides with TOML values, e.g. `embedded.env_steps=2000` or `agent.actor.core="gru"`
    /// (`net::settings::set`, as every binary's settings), then validates the result.
    pub fn with_overrides(&self, overrides: &[String]) -> Result<Self, ConfigError> {
        let mut doc = toml::Table::try_from(self).map_err(|e| ConfigError::Invalid(e.to_string()))?;
        for o in overrides {
            net::settings::set(&mut doc, o).map_err(ConfigError::Invalid)?;
        }
        let text = toml::to_string(&doc).map_err(|e| ConfigError::Invalid(e.to_string()))?;
        Self::parse(&text).map_err(|e| match e {
            ConfigError::Parse { message, .. } => ConfigError::Invalid(format!("after overrides: {message}")),
            other => other,
        })
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        match (&self.task, &self.episode) {
            (Some(task), None) => {
                task.validate().map_err(|e| ConfigError::Invalid(e.to_string()))?;
            }
            (None, Some(e)) => {
                if e.obs_dim == 0 || e.act_dim == 0 || e.horizon == 0 {
                    return Err(ConfigError::Invalid(format!(
                        "[episode] obs_dim, act_dim and horizon must be positive (got {}, {}, {})",
                        e.obs_dim, e.act_dim, e.horizon
                    )));
                }
                if e.name.is_empty() || e.name.len() > 64 || e.name.chars().any(|c| c.is_control()) {
                    return Err(ConfigError::Invalid("[episode] name must be 1 to 64 printable characters".into()));
                }
            }
            (Some(_), Some(_)) => {
                return Err(ConfigError::Invalid(
                    "a config names either a built-in [task] or an [episode] shape, not both".into(),
                ));
            }
            (None, None) => {
                return Err(ConfigError::Invalid(
                    "missing [task] (a built-in task: name = \"pendulum\", ...) or [episode] (the shape of an \
                     environment's episodes: obs_dim, act_dim, horizon)"
                        .into(),
                ));
            }
        }
        self.agent.validate().map_err(|e| ConfigError::Invalid(format!("[agent] {e}")))?;
        self.noise.validate().map_err(|e| ConfigError::Invalid(format!("[noise] {e}")))?;
        let (r, e) = (&self.run, &self.embedded);
        let bad = |table: &str, m: &str| Err(ConfigError::Invalid(format!("[{table}] {m}")));
        if r.batch_episodes == 0 {
            return bad("run", "batch_episodes must be positive");
        }
        if r.checkpoint_every_env_steps == 0 || r.publish_every_updates == 0 {
            return bad("run", "checkpoint_every_env_steps and publish_every_updates must be positive");
        }
        if r.eval_episodes == 0 {
            return bad("run", "eval_episodes must be positive");
        }
        if e.actors == 0 || e.actors > 256 {
            return bad("embedded", "actors must be in 1..=256");
        }
        if !(e.updates_per_env_step.is_finite() && e.updates_per_env_step > 0.0) {
            return bad("embedded", "updates_per_env_step must be positive");
        }
        if e.replay_capacity_steps == 0 {
            return bad("embedded", "replay_capacity_steps must be positive");
        }
        Ok(())
    }

    /// The built-in task, for what steps it (the embedded trainer, `hippo eval`); a config with an
    /// `[episode]` shape is refused with a message that names `what`.
    pub fn task(&self, what: &str) -> Result<&TaskConfig, ConfigError> {
        match (&self.task, &self.episode) {
            (Some(task), _) => Ok(task),
            (None, Some(e)) => Err(ConfigError::Invalid(format!(
                "{what} steps a built-in task, and this config names only the shape of an environment's \
                 episodes ([episode] {}: obs_dim {}, act_dim {}); train it with hippo-learner and actors that \
                 step the environment (hippo.Actor)",
                e.name, e.obs_dim, e.act_dim
            ))),
            (None, None) => Err(ConfigError::Invalid("the config names no [task]".into())),
        }
    }

    /// The sizes of the episodes this config trains on: the built-in task's, or the `[episode]` shape's
    /// (as an external task: no frame, no control interval).
    pub fn spec(&self) -> Result<TaskSpec, ConfigError> {
        match (&self.task, &self.episode) {
            (Some(task), _) => Ok(tasks::make(task).map_err(|e| ConfigError::Invalid(e.to_string()))?.spec().clone()),
            (None, Some(e)) => Ok(TaskSpec {
                name: TaskName::External,
                full: false,
                obs_dim: e.obs_dim,
                act_dim: e.act_dim,
                horizon: e.horizon,
                control_dt: 0.0,
                frame: None,
            }),
            (None, None) => Err(ConfigError::Invalid("the config names no [task]".into())),
        }
    }

    /// What the run trains on, for logs, plots and `hippo status`: the task's name or the `[episode]`'s.
    pub fn env_name(&self) -> &str {
        match (&self.task, &self.episode) {
            (Some(task), _) => &task.name,
            (None, Some(e)) => &e.name,
            (None, None) => "none",
        }
    }

    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).unwrap_or_default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn minimal_config_gets_the_defaults_and_typos_are_refused() {
        let c = TrainConfig::parse("[task]\nname = \"pendulum\"\n").unwrap();
        assert_eq!((&c.run, &c.embedded), (&RunConfig::default(), &EmbeddedConfig::default()));
        let typo = TrainConfig::parse("[task]\nname = \"pendulum\"\n[run]\nenv_stepz = 3\n").unwrap_err();
        assert!(typo.to_string().contains("env_stepz"), "{typo}");
        let bad = TrainConfig::parse("[task]\nname = \"pendulum\"\n[agent]\ngamma = 1.5\n").unwrap_err();
        assert!(bad.to_string().contains("gamma"), "{bad}");
        let unknown = TrainConfig::parse("[task]\nname = \"pendulumm\"\n").unwrap_err();
        assert!(unknown.to_string().contains("known tasks"), "{unknown}");
    }

    #[test]
    fn overrides_set_nested_fields_and_are_validated() {
        let c = TrainConfig::parse("[task]\nname = \"pendulum\"\n").unwrap();
        let o = c
            .with_overrides(&[
                "embedded.env_steps=1234".into(),
                "agent.actor.core=gru".into(),
                "noise.sigma=0.3".into(),
            ])
            .unwrap();
        assert_eq!(o.embedded.env_steps, 1234);
        assert_eq!(o.agent.actor.core, contract::CoreKind::Gru);
        assert_eq!(o.noise, NoiseConfig::Gaussian { sigma: 0.3 });
        assert!(c.with_overrides(&["embedded.actors=0".into()]).unwrap_err().to_string().contains("[embedded] actors"));
        assert!(c.with_overrides(&["run.nope=1".into()]).unwrap_err().to_string().contains("nope"));
        let skip = c.with_overrides(&["agent.actor.skip=true".into()]).unwrap();
        assert!(skip.agent.actor.skip && !skip.agent.critic.skip);
        let decay = c.with_overrides(&["agent.lr_decay={ from = 10, to = 20, final_factor = 0.5 }".into()]).unwrap();
        assert_eq!(decay.agent.lr_factor(15), 0.75);
        assert!(c.with_overrides(&["agent.lr_decay={ from = 10 }".into()]).unwrap_err().to_string().contains("to"));
        let ff = c.with_overrides(&["agent.critic.core=none".into(), "agent.critic.skip=true".into()]).unwrap_err();
        assert!(ff.to_string().contains("critic: skip applies to a recurrent core"), "{ff}");
    }

    #[test]
    fn a_config_names_a_task_or_an_episode_shape() {
        let shape =
            TrainConfig::parse("[episode]\nname = \"Pendulum-P\"\nobs_dim = 2\nact_dim = 1\nhorizon = 200\n").unwrap();
        let spec = shape.spec().unwrap();
        assert_eq!((spec.name, spec.obs_dim, spec.act_dim, spec.horizon), (TaskName::External, 2, 1, 200));
        assert_eq!(shape.env_name(), "Pendulum-P");
        let refused = shape.task("hippo train").unwrap_err().to_string();
        assert!(refused.contains("hippo train steps a built-in task") && refused.contains("obs_dim 2"), "{refused}");
        assert_eq!(TrainConfig::parse(&shape.to_toml()).unwrap(), shape, "written back as read");
        let both = "[task]\nname = \"pendulum\"\n[episode]\nobs_dim = 2\nact_dim = 1\nhorizon = 200\n";
        assert!(TrainConfig::parse(both).unwrap_err().to_string().contains("not both"));
        let neither = TrainConfig::parse("[run]\nseed = 1\n").unwrap_err().to_string();
        assert!(neither.contains("missing [task]") && neither.contains("[episode]"), "{neither}");
        let zero = TrainConfig::parse("[episode]\nobs_dim = 0\nact_dim = 1\nhorizon = 200\n").unwrap_err();
        assert!(zero.to_string().contains("must be positive"), "{zero}");
        let missing = TrainConfig::parse("[episode]\nobs_dim = 2\nact_dim = 1\n").unwrap_err();
        assert!(missing.to_string().contains("horizon"), "{missing}");
    }

    #[test]
    fn a_config_with_the_embedded_fields_under_run_still_loads() {
        let old = "[task]\nname = \"pendulum\"\n[run]\nseed = 4\nenv_steps = 700\nactors = 2\nsampling = \"length-proportional\"\n";
        let c = TrainConfig::parse(old).unwrap();
        assert_eq!((c.run.seed, c.embedded.env_steps, c.embedded.actors), (4, 700, 2));
        assert_eq!(c.embedded.sampling, Sampling::LengthProportional);
        // An override in the old place wins over the loaded value, as it did.
        assert_eq!(c.with_overrides(&["run.env_steps=900".into()]).unwrap().embedded.env_steps, 900);
        // What is written back is the new layout, and reads the same.
        assert!(!c.to_toml().contains("[run]\nenv_steps") && c.to_toml().contains("[embedded]"));
        assert_eq!(TrainConfig::parse(&c.to_toml()).unwrap(), c);
    }

    #[test]
    fn every_checked_in_preset_loads() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs");
        let mut names = Vec::new();
        for dir in [root.clone(), root.join("gym")] {
            for entry in std::fs::read_dir(&dir).unwrap() {
                let path = entry.unwrap().path();
                if path.extension().is_some_and(|e| e == "toml") {
                    let config = TrainConfig::load(&path).unwrap_or_else(|e| panic!("{e}"));
                    // The presets of Gymnasium environments name a shape, hippo's own a task.
                    assert_eq!(config.episode.is_some(), dir.ends_with("gym"), "{}", path.display());
                    names.push(path.file_name().unwrap().to_string_lossy().into_owned());
                }
            }
        }
        assert!(names.iter().any(|n| n == "pendulum-rdpg.toml"), "presets found: {names:?}");
        assert!(names.iter().any(|n| n == "pendulum-p-rdpg.toml"), "presets found: {names:?}");
    }
}
