//! What the fuzz targets share: a scratch folder on tmpfs for the decoders that read files, the small
//! agent whose checkpoints the checkpoint target loads, and the framing that splits one input into
//! several parts.

use std::path::PathBuf;

use learner::agent::{Agent, AgentConfig, Algorithm};
use learner::nets::NetConfig;
use tasks::{TaskConfig, TaskName, TaskSpec};

/// An empty folder for this process's target `name`, on `/dev/shm` where there is one (so a file
/// written per input costs no disk I/O), else under the temporary folder.
pub fn scratch(name: &str) -> PathBuf {
    let base = if std::path::Path::new("/dev/shm").is_dir() { PathBuf::from("/dev/shm") } else { std::env::temp_dir() };
    let dir = base.join(format!("hippo-fuzz-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("creating the fuzz scratch folder");
    dir
}

/// The task the small agents act on: the angle-only pendulum's spec.
pub fn pendulum_spec() -> TaskSpec {
    let task = tasks::make(&TaskConfig::new(TaskName::Pendulum)).expect("the pendulum builds");
    task.spec().clone()
}

/// A small RDPG agent (LSTM of 8 units, a one-layer head): its checkpoint is a few kilobytes.
pub fn small_agent(seed: u64) -> Agent {
    let nets = NetConfig { hidden: 8, obs_embed: 8, act_embed: 4, head: vec![16], ..NetConfig::default() };
    let config =
        AgentConfig { algorithm: Algorithm::Rdpg, actor: nets.clone(), critic: nets, ..AgentConfig::default() };
    Agent::new(config, &pendulum_spec(), seed, tch::Device::Cpu).expect("the small agent's config is valid")
}

/// Splits `data` into parts, each `u32 length (LE) | bytes`; a last part that claims more than is left
/// takes what is left. The inverse of [`join`].
pub fn split(mut data: &[u8]) -> Vec<&[u8]> {
    let mut parts = Vec::new();
    while data.len() >= 4 {
        let n = u32::from_le_bytes([data[0], data[1], data[2], data[3]]) as usize;
        let rest = &data[4..];
        let n = n.min(rest.len());
        parts.push(&rest[..n]);
        data = &rest[n..];
    }
    parts
}

/// Frames `parts` as [`split`] reads them.
pub fn join(parts: &[&[u8]]) -> Vec<u8> {
    let mut out = Vec::new();
    for p in parts {
        out.extend_from_slice(&(p.len() as u32).to_le_bytes());
        out.extend_from_slice(p);
    }
    out
}
