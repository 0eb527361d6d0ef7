//! `hippo train`: the embedded mode ([`crate::train`]) on a training config.

use std::path::PathBuf;

use anyhow::Result;
use learner::config::TrainConfig;
use learner::device::{self, DeviceChoice};

use super::print_eval;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// A training config (TOML). Presets are in configs/.
    #[arg(long, default_value = "configs/pendulum-rdpg.toml")]
    pub config: PathBuf,
    /// Override a config value, e.g. --set embedded.env_steps=20000 --set agent.actor.core=\"gru\".
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
    /// The run folder (default: runs/<task>-<algorithm>-seed<seed>).
    #[arg(long)]
    pub run_dir: Option<PathBuf>,
    /// Continue the run in --run-dir from its newest checkpoint.
    #[arg(long)]
    pub resume: bool,
    /// Where the learner runs.
    #[arg(long, value_enum, default_value_t = DeviceChoice::Auto)]
    pub device: DeviceChoice,
}

pub fn run(args: Args) -> Result<()> {
    let Args { config, overrides, run_dir, resume, device } = args;
    let config = TrainConfig::load(&config)?.with_overrides(&overrides)?;
    let run_dir = run_dir.unwrap_or_else(|| {
        PathBuf::from(
            format!("runs/{}-{:?}-seed{}", config.env_name(), config.agent.algorithm, config.run.seed).to_lowercase(),
        )
    });
    let device = device::select(device).map_err(anyhow::Error::msg)?;
    tracing::info!(run_dir = %run_dir.display(), ?device, task = %config.env_name(), algorithm = ?config.agent.algorithm, "training");
    let summary = crate::train::train_until(&config, &run_dir, resume, device, &stop_requested())?;
    println!(
        "trained {} env steps, {} updates, {} episodes in {:.0} s; run folder {}",
        summary.env_steps,
        summary.updates,
        summary.episodes,
        summary.seconds,
        summary.run_dir.display()
    );
    println!("time: {}", summary.time);
    if let Some(e) = summary.final_eval {
        print_eval(&e);
    }
    println!("learning curve: {}", summary.run_dir.join("learning_curve.png").display());
    Ok(())
}

/// A token that a background thread cancels on the first Ctrl-C or SIGTERM (what `docker stop` and a
/// scheduler's kill send), so training can checkpoint and stop; a second one exits at once.
fn stop_requested() -> net::CancellationToken {
    let token = net::CancellationToken::new();
    let cancel = token.clone();
    std::thread::spawn(move || {
        let Ok(runtime) = tokio::runtime::Builder::new_current_thread().enable_all().build() else { return };
        runtime.block_on(async {
            net::stop_signal().await;
            cancel.cancel();
            eprintln!("hippo: stopping after the next episode (evaluation and checkpoint); again to quit now");
            net::stop_signal().await;
            std::process::exit(130);
        });
    });
    token
}
