//! `hippo-actor run`: a distributed actor.

use std::path::PathBuf;

use anyhow::{Context, Result};
use tasks::TaskName;

/// The flags of `hippo-actor run`; with their `HIPPO_*` variables they override the --config file.
#[derive(Debug, clap::Args, serde::Serialize)]
pub struct RunFlags {
    /// A TOML actor config (task, actor_id, replay, learner, token, noise, seed, ...).
    #[arg(long)]
    #[serde(skip)]
    config: Option<PathBuf>,
    /// Task name when no config file is given (HIPPO_TASK).
    #[arg(long, env = "HIPPO_TASK")]
    #[serde(skip)]
    task: Option<String>,
    /// Use the full oracle variant (HIPPO_FULL).
    #[arg(long, env = "HIPPO_FULL")]
    #[serde(skip)]
    full: bool,
    /// This actor's id (HIPPO_ACTOR_ID). Without one, a random id per process start; with one, the
    /// actor asks replay where that id's numbering stopped.
    #[arg(long, env = "HIPPO_ACTOR_ID")]
    #[serde(skip_serializing_if = "Option::is_none")]
    actor_id: Option<u64>,
    /// Replay server URL (HIPPO_REPLAY_URL).
    #[arg(long, env = "HIPPO_REPLAY_URL")]
    #[serde(skip_serializing_if = "Option::is_none")]
    replay: Option<String>,
    /// Episode transport: grpc (any host) or ipc (iceoryx2, same host as replay).
    #[arg(long, value_enum, env = "HIPPO_TRANSPORT")]
    #[serde(skip_serializing_if = "Option::is_none")]
    transport: Option<actor::process::Transport>,
    /// The iceoryx2 service name for --transport ipc (HIPPO_IPC_SERVICE).
    #[arg(long, env = "HIPPO_IPC_SERVICE")]
    #[serde(skip_serializing_if = "Option::is_none")]
    ipc_service: Option<String>,
    /// Learner URL for policy snapshots (HIPPO_LEARNER_URL).
    #[arg(long, env = "HIPPO_LEARNER_URL")]
    #[serde(skip_serializing_if = "Option::is_none")]
    learner: Option<String>,
    /// The shared write token (HIPPO_TOKEN).
    #[arg(long, env = "HIPPO_TOKEN", hide_env_values = true)]
    #[serde(skip_serializing_if = "Option::is_none")]
    token: Option<String>,
    /// Seed of the episodes and the noise.
    #[arg(long)]
    #[serde(skip_serializing_if = "Option::is_none")]
    seed: Option<u64>,
    /// Random-action episodes before the policy acts.
    #[arg(long)]
    #[serde(skip_serializing_if = "Option::is_none")]
    warmup_episodes: Option<u64>,
    /// Stop after this many episodes (0: run until stopped; with --envs, rounded up to whole batches).
    #[arg(long)]
    #[serde(skip_serializing_if = "Option::is_none")]
    max_episodes: Option<u64>,
    #[command(flatten)]
    #[serde(flatten)]
    tls: net::flags::ClientTls,
    /// Append every acknowledgement to this file as a line `actor_id seq`, or, if it is a directory, to
    /// `acks-<actor_id>.log` in it (HIPPO_ACK_LOG); `hippo-replay audit` checks replay's log against them.
    #[arg(long, env = "HIPPO_ACK_LOG")]
    #[serde(skip_serializing_if = "Option::is_none")]
    ack_log: Option<PathBuf>,
    /// Task instances stepped side by side with one batched policy forward pass (HIPPO_ENVS).
    #[arg(long, env = "HIPPO_ENVS")]
    #[serde(skip_serializing_if = "Option::is_none")]
    envs: Option<usize>,
}

/// Resolves the actor's config from the file, the flags and their variables, and runs until stopped.
pub fn main(flags: RunFlags) -> Result<()> {
    if flags.config.is_none() && flags.task.is_none() {
        anyhow::bail!("give --task or --config");
    }
    let mut layer = toml::Table::try_from(&flags).context("reading the flags")?;
    if let Some(name) = &flags.task {
        let name: TaskName = name.parse()?;
        layer.insert("task".into(), toml::toml! { name = (name.to_string()) full = (flags.full) }.into());
    } else if flags.full {
        layer.insert("task".into(), toml::toml! { full = true }.into());
    }
    let cfg: actor::process::ActorConfig =
        net::settings::layered(flags.config.as_deref(), &layer).map_err(anyhow::Error::msg)?;
    cfg.task.validate()?;
    let runtime = tokio::runtime::Runtime::new()?;
    runtime.block_on(async move {
        let stop = net::CancellationToken::new();
        net::cancel_on_signal(&stop, "the actor stops; episodes replay has not acknowledged are not kept");
        actor::process::run(cfg, stop).await.map(|_| ())
    })?;
    Ok(())
}
