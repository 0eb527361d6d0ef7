//! Checkpoints: every tensor of the agent (actor, critic, both targets, both optimisers' moments, and the
//! second critic's three with `twin_critics`) in one safetensors file, and the counters, RNG states and
//! the config in a JSON file beside it.
//!
//! A checkpoint is a directory `ckpt-<updates, 10 digits>` under the run's `checkpoints/`. It is written as
//! `<name>.tmp`, every file fsynced, then renamed into place (and the parent fsynced): a half-written
//! checkpoint never has the final name, so it is never loaded. The newest `keep` checkpoints are kept.
//!
//! **Damage.** The last file written into a checkpoint is `manifest.json`: the size and CRC32C of every
//! other file in it (the weights and optimiser moments, the counters and RNG states, and whatever the
//! writer added, such as the embedded trainer's replay buffer). Loading checks them first, so a flipped
//! byte is refused by name instead of loading as other weights. A resume (and `hippo eval`) takes the
//! newest checkpoint that passes ([`newest_sound`]); each newer one that fails is renamed
//! `<name>.damaged`, kept for inspection, with a warning that names it and what failed. A checkpoint
//! without a manifest (written before there was one) is loaded unchecked, as it always was.

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use tch::Tensor;

use crate::adam::Adam;
use crate::agent::{Agent, AgentConfig};

/// Bumped whenever the layout changes; older checkpoints are refused with a message.
pub const FORMAT_VERSION: u32 = 1;
const WEIGHTS: &str = "weights.safetensors";
const STATE: &str = "state.json";
const MANIFEST: &str = "manifest.json";
/// The suffix a checkpoint that failed its checks is renamed with.
pub const DAMAGED: &str = ".damaged";

#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error("checkpoint I/O at {path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("checkpoint {path}: {message}")]
    Invalid { path: PathBuf, message: String },
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> CheckpointError + '_ {
    move |source| CheckpointError::Io { path: path.to_owned(), source }
}

/// The run's own state, saved in every checkpoint beside the agent's: one layout for the embedded trainer
/// and the learner service, so `hippo eval` (and a resumed run) reads either mode's checkpoints alike. A
/// field a mode does not use keeps its default.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct RunState {
    /// Environment steps: what the embedded actors collected, or what replay had taken in when the
    /// learner service drew its newest batch.
    pub env_steps: u64,
    /// The newest published snapshot's version.
    pub snapshot_version: u64,
    /// Episodes the embedded actors collected.
    pub episodes: u64,
    /// Steps of every batch the learner service sampled, summed.
    pub sampled_steps: u64,
    /// The embedded trainer's sampling RNG state.
    pub sampler_rng: u64,
    /// Episodes each embedded actor has started (its next episode sequence number).
    pub actor_seqs: Vec<u64>,
    /// Environment steps at which the embedded trainer evaluates next.
    pub next_eval: u64,
    /// Environment steps at which the embedded trainer checkpoints next.
    pub next_checkpoint: u64,
    /// The embedded trainer's evaluations so far (the service keeps them in eval.csv).
    pub evals: Vec<crate::eval::EvalResult>,
}

/// Counters and RNG states of a run, saved beside the tensors.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct CheckpointState {
    pub format_version: u32,
    pub updates: u64,
    pub actor_opt_step: u64,
    pub critic_opt_step: u64,
    /// The second critic's optimiser step (`twin_critics`; 0 without).
    #[serde(default)]
    pub twin_opt_step: u64,
    /// SplitMix64 state of the agent's noise stream.
    pub noise_rng: u64,
    /// The agent config, compared on load: a checkpoint only resumes the same networks.
    pub agent: serde_json::Value,
    /// The run's state ([`RunState`]).
    #[serde(rename = "extra")]
    pub run: RunState,
}

impl Agent {
    /// Every network of the agent, and each one's target, with the prefix its tensors carry in the
    /// checkpoint (`actor.`, `target_actor.`, `critic.`, ...; the file holds them sorted by name).
    fn var_stores(&self) -> Vec<(String, &tch::nn::VarStore)> {
        let mut all = self.actor.stores().to_vec();
        for critic in &self.critics {
            all.extend(critic.stores());
        }
        all
    }

    /// Every optimiser of the agent with its prefix in the checkpoint and its step in [`CheckpointState`].
    fn optimizers<'a>(&'a mut self, state: &CheckpointState) -> Vec<(String, &'a mut Adam, u64)> {
        let steps = [state.actor_opt_step, state.critic_opt_step, state.twin_opt_step];
        let trained = std::iter::once((self.actor.name, &mut self.actor.opt))
            .chain(self.critics.iter_mut().map(|c| (c.name, &mut c.opt)));
        trained.zip(steps).map(|((name, opt), step)| (format!("opt_{name}."), opt, step)).collect()
    }

    /// Writes a checkpoint for the current state into `dir` (atomically, see the module docs).
    pub fn save_checkpoint(&self, dir: &Path, run: &RunState) -> Result<PathBuf, CheckpointError> {
        self.save_checkpoint_with(dir, run, |_| Ok(()))
    }

    /// [`Agent::save_checkpoint`], letting `write_more` add files to the checkpoint directory before it is
    /// renamed into place (the trainer adds the replay buffer).
    pub fn save_checkpoint_with(
        &self,
        dir: &Path,
        run: &RunState,
        write_more: impl FnOnce(&Path) -> std::io::Result<()>,
    ) -> Result<PathBuf, CheckpointError> {
        let final_dir = dir.join(format!("ckpt-{:010}", self.updates));
        let tmp = dir.join(format!("ckpt-{:010}.tmp", self.updates));
        if tmp.exists() {
            fs::remove_dir_all(&tmp).map_err(io(&tmp))?;
        }
        fs::create_dir_all(&tmp).map_err(io(&tmp))?;
        let mut tensors: Vec<(String, Tensor)> = Vec::new();
        for (prefix, vs) in self.var_stores() {
            for (name, t) in vs.variables() {
                tensors.push((format!("{prefix}{name}"), t.detach().to_device(tch::Device::Cpu)));
            }
        }
        let opts =
            std::iter::once(&self.actor).map(|a| (a.name, &a.opt)).chain(self.critics.iter().map(|c| (c.name, &c.opt)));
        for (name, opt) in opts {
            let prefix = format!("opt_{name}.");
            for (name, t) in opt.state() {
                tensors.push((format!("{prefix}{name}"), t.to_device(tch::Device::Cpu)));
            }
        }
        tensors.sort_by(|a, b| a.0.cmp(&b.0));
        let weights = tmp.join(WEIGHTS);
        Tensor::write_safetensors(&tensors, &weights)
            .map_err(|e| CheckpointError::Invalid { path: weights.clone(), message: e.to_string() })?;
        let state = CheckpointState {
            format_version: FORMAT_VERSION,
            updates: self.updates,
            actor_opt_step: self.actor.opt.step,
            critic_opt_step: self.critics[0].opt.step,
            twin_opt_step: self.critics.get(1).map_or(0, |twin| twin.opt.step),
            noise_rng: self.noise_rng.state(),
            agent: serde_json::to_value(&self.config).unwrap_or_default(),
            run: run.clone(),
        };
        let state_path = tmp.join(STATE);
        let text = serde_json::to_string_pretty(&state).unwrap_or_default();
        let mut f = fs::File::create(&state_path).map_err(io(&state_path))?;
        f.write_all(text.as_bytes()).map_err(io(&state_path))?;
        f.sync_all().map_err(io(&state_path))?;
        fs::File::open(&weights).and_then(|f| f.sync_all()).map_err(io(&weights))?;
        write_more(&tmp).map_err(io(&tmp))?;
        write_manifest(&tmp)?;
        if final_dir.exists() {
            fs::remove_dir_all(&final_dir).map_err(io(&final_dir))?;
        }
        fs::rename(&tmp, &final_dir).map_err(io(&final_dir))?;
        fs::File::open(dir).and_then(|f| f.sync_all()).map_err(io(dir))?;
        Ok(final_dir)
    }

    /// Restores the state saved by [`Agent::save_checkpoint`] into this agent (built with the same config).
    pub fn load_checkpoint(&mut self, ckpt: &Path) -> Result<CheckpointState, CheckpointError> {
        verify(ckpt)?;
        let invalid = |message: String| CheckpointError::Invalid { path: ckpt.to_owned(), message };
        let state_path = ckpt.join(STATE);
        let text = fs::read_to_string(&state_path).map_err(io(&state_path))?;
        let state: CheckpointState =
            serde_json::from_str(&text).map_err(|e| invalid(format!("{STATE} is malformed: {e}")))?;
        if state.format_version != FORMAT_VERSION {
            return Err(invalid(format!(
                "format version {} is not this build's {FORMAT_VERSION}",
                state.format_version
            )));
        }
        // Compared as configs, not as JSON: a checkpoint written before a field existed holds its default.
        let saved: AgentConfig = serde_json::from_value(state.agent.clone())
            .map_err(|e| invalid(format!("{STATE} holds an agent config this build cannot read: {e}")))?;
        if saved != self.config {
            let ours = serde_json::to_value(&self.config).unwrap_or_default();
            let saved = serde_json::to_value(&saved).unwrap_or_default();
            let mut diffs = Vec::new();
            json_diff("", &saved, &ours, &mut diffs);
            return Err(invalid(format!("it was written with a different agent config: {}", diffs.join(", "))));
        }
        let weights = ckpt.join(WEIGHTS);
        let tensors =
            Tensor::read_safetensors(&weights).map_err(|e| invalid(format!("{WEIGHTS} cannot be read: {e}")))?;
        // A diverged run's weights or a damaged file: refused here, rather than training on (or failing to
        // publish) a policy of NaNs later.
        if let Some((name, _)) = tensors.iter().find(|(_, t)| !finite(t)) {
            return Err(invalid(format!("{WEIGHTS}: {name} holds a value that is not finite (NaN or infinity)")));
        }
        let find = |key: &str| tensors.iter().find(|(n, _)| n == key).map(|(_, t)| t);
        for (prefix, vs) in self.var_stores() {
            for (name, mut var) in vs.variables() {
                let key = format!("{prefix}{name}");
                let t = find(&key).ok_or_else(|| invalid(format!("{WEIGHTS} lacks {key}")))?;
                if t.size() != var.size() {
                    return Err(invalid(format!("{key} has shape {:?}, expected {:?}", t.size(), var.size())));
                }
                tch::no_grad(|| var.copy_(t));
            }
        }
        for (prefix, opt, step) in self.optimizers(&state) {
            let own: Vec<(String, Tensor)> = tensors
                .iter()
                .filter_map(|(n, t)| n.strip_prefix(prefix.as_str()).map(|rest| (rest.to_owned(), t.shallow_clone())))
                .collect();
            opt.load_state(step, &own).map_err(invalid)?;
        }
        self.noise_rng = tasks::rng::SplitMix64::new(state.noise_rng);
        self.updates = state.updates;
        Ok(state)
    }
}

/// One file of a checkpoint, as its manifest records it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
struct FileSum {
    bytes: u64,
    crc32c: u32,
}

/// Writes `manifest.json` into the checkpoint folder `dir`: every other file's size and CRC32C (fsynced).
fn write_manifest(dir: &Path) -> Result<(), CheckpointError> {
    let mut files = std::collections::BTreeMap::new();
    for entry in fs::read_dir(dir).map_err(io(dir))? {
        let path = entry.map_err(io(dir))?.path();
        let name = path.file_name().and_then(|n| n.to_str()).unwrap_or_default().to_owned();
        if path.is_file() && name != MANIFEST {
            let bytes = fs::read(&path).map_err(io(&path))?;
            files.insert(name, FileSum { bytes: bytes.len() as u64, crc32c: crc32c::crc32c(&bytes) });
        }
    }
    let path = dir.join(MANIFEST);
    let text = serde_json::to_string_pretty(&serde_json::json!({ "files": files })).unwrap_or_default();
    let mut f = fs::File::create(&path).map_err(io(&path))?;
    f.write_all(text.as_bytes()).and_then(|()| f.sync_all()).map_err(io(&path))
}

/// Checks the checkpoint `ckpt` against its manifest: every file it lists is there, of its size and
/// checksum, and so are the weights and the state. A checkpoint without a manifest passes unchecked.
pub fn verify(ckpt: &Path) -> Result<(), CheckpointError> {
    let invalid = |message: String| CheckpointError::Invalid { path: ckpt.to_owned(), message };
    let path = ckpt.join(MANIFEST);
    let text = match fs::read_to_string(&path) {
        Ok(text) => text,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(io(&path)(e)),
    };
    #[derive(Deserialize)]
    struct Manifest {
        files: std::collections::BTreeMap<String, FileSum>,
    }
    let manifest: Manifest =
        serde_json::from_str(&text).map_err(|e| invalid(format!("{MANIFEST} is malformed: {e}")))?;
    for needed in [WEIGHTS, STATE] {
        if !manifest.files.contains_key(needed) {
            return Err(invalid(format!("{MANIFEST} does not list {needed}")));
        }
    }
    for (name, want) in &manifest.files {
        let file = ckpt.join(name);
        let bytes = fs::read(&file).map_err(|e| invalid(format!("{name} cannot be read: {e}")))?;
        let got = FileSum { bytes: bytes.len() as u64, crc32c: crc32c::crc32c(&bytes) };
        if got.bytes != want.bytes {
            return Err(invalid(format!("{name} holds {} bytes, its manifest {}", got.bytes, want.bytes)));
        }
        if got.crc32c != want.crc32c {
            return Err(invalid(format!(
                "{name} fails its checksum (CRC32C {:08x}, its manifest {:08x}): the file is damaged",
                got.crc32c, want.crc32c
            )));
        }
    }
    Ok(())
}

/// The newest checkpoint under `dir` that passes [`verify`]. Each newer one that fails is renamed with
/// [`DAMAGED`] (so no later resume tries it again) and named in a warning with what failed.
pub fn newest_sound(dir: &Path) -> Option<PathBuf> {
    for ckpt in list(dir).into_iter().rev() {
        match verify(&ckpt) {
            Ok(()) => return Some(ckpt),
            Err(e) => {
                let aside = ckpt.with_file_name(format!(
                    "{}{DAMAGED}",
                    ckpt.file_name().and_then(|n| n.to_str()).unwrap_or("ckpt")
                ));
                let moved = fs::rename(&ckpt, &aside);
                tracing::warn!(
                    checkpoint = %ckpt.display(),
                    set_aside_as = %aside.display(),
                    moved = moved.is_ok(),
                    error = %e,
                    "a checkpoint fails its checks; resuming from the newest one before it that passes"
                );
            }
        }
    }
    None
}

/// Whether every element of `t` is finite (tensors of other kinds than floats are).
fn finite(t: &Tensor) -> bool {
    !t.is_floating_point() || t.f_isfinite().and_then(|f| f.f_all()).map(|a| a.int64_value(&[]) != 0).unwrap_or(false)
}

/// The newest complete checkpoint under `dir` (directories named `ckpt-<digits>`; `.tmp` ones ignored).
pub fn latest(dir: &Path) -> Option<PathBuf> {
    list(dir).pop()
}

/// Complete checkpoints under `dir`, oldest first.
pub fn list(dir: &Path) -> Vec<PathBuf> {
    let Ok(entries) = fs::read_dir(dir) else { return Vec::new() };
    let mut found: Vec<(u64, PathBuf)> = entries
        .filter_map(Result::ok)
        .filter_map(|e| {
            let name = e.file_name().into_string().ok()?;
            let n = name.strip_prefix("ckpt-")?.parse::<u64>().ok()?;
            e.path().join(STATE).is_file().then(|| (n, e.path()))
        })
        .collect();
    found.sort();
    found.into_iter().map(|(_, p)| p).collect()
}

/// Deletes all but the newest `keep` checkpoints (and stale `.tmp` directories; those set aside as
/// damaged stay).
pub fn prune(dir: &Path, keep: usize) -> Result<(), CheckpointError> {
    let all = list(dir);
    let excess = all.len().saturating_sub(keep.max(1));
    for old in &all[..excess] {
        fs::remove_dir_all(old).map_err(io(old))?;
    }
    if let Ok(entries) = fs::read_dir(dir) {
        for e in entries.filter_map(Result::ok) {
            if e.file_name().to_string_lossy().ends_with(".tmp") {
                let _ = fs::remove_dir_all(e.path());
            }
        }
    }
    Ok(())
}

/// The paths where two JSON values differ, each as `path: saved X, this run Y`.
fn json_diff(path: &str, saved: &serde_json::Value, ours: &serde_json::Value, out: &mut Vec<String>) {
    use serde_json::Value;
    match (saved, ours) {
        (Value::Object(a), Value::Object(b)) => {
            let mut keys: Vec<&String> = a.keys().chain(b.keys()).collect();
            keys.sort();
            keys.dedup();
            for k in keys {
                let sub = if path.is_empty() { k.clone() } else { format!("{path}.{k}") };
                json_diff(&sub, a.get(k).unwrap_or(&Value::Null), b.get(k).unwrap_or(&Value::Null), out);
            }
        }
        (a, b) if a != b => out.push(format!("{path}: saved {a}, this run {b}")),
        _ => {}
    }
}
