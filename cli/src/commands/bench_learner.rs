//! `hippo bench-learner`: learner updates per second ([`crate::bench`]).

use std::path::PathBuf;

use anyhow::{Context, Result};
use learner::config::TrainConfig;
use learner::device::{self, DeviceChoice};

use crate::bench;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Time this training config's update instead (its task's observation shape, episode length and
    /// agent; its run.batch_episodes unless --batch is given): e.g. a pixel preset, to choose its frame
    /// size and replay ratio from the learner's speed. --steps and --algorithm are then the config's.
    #[arg(long, conflicts_with_all = ["steps", "algorithm"])]
    pub config: Option<PathBuf>,
    /// Episodes per batch (default 16, or the config's).
    #[arg(long)]
    pub batch: Option<usize>,
    /// Steps per episode.
    #[arg(long, default_value_t = 200)]
    pub steps: usize,
    /// Timed updates (after 5 warm-up updates).
    #[arg(long, default_value_t = 50)]
    pub updates: usize,
    /// libtorch threads (0: libtorch's default). With 2 or more, the update is timed twice: every
    /// operation on all threads in turn, then the critic's and the actor's halves side by side on
    /// half the threads each (what `train` and `hippo-learner` do).
    #[arg(long, default_value_t = 0)]
    pub threads: i32,
    /// rdpg, rsvg0 or ddpg.
    #[arg(long, default_value = "rdpg")]
    pub algorithm: String,
    #[arg(long, value_enum, default_value_t = DeviceChoice::Cpu)]
    pub device: DeviceChoice,
}

pub fn run(args: Args) -> Result<()> {
    let Args { config, batch, steps, updates, threads, algorithm, device } = args;
    let device = device::select(device).map_err(anyhow::Error::msg)?;
    if threads > 0 {
        tch::set_num_threads(threads);
    }
    let (config, spec, batch) = match config {
        Some(path) => {
            let train = TrainConfig::load(&path)?;
            let spec = train.spec()?;
            println!("config {}: task {}, {} observations per step", path.display(), spec.name, spec.obs_dim);
            (train.agent, spec, batch.unwrap_or(train.run.batch_episodes))
        }
        None => {
            let config: learner::agent::AgentConfig =
                toml::from_str(&format!("algorithm = \"{algorithm}\"")).context("--algorithm")?;
            (config, bench::pendulum_shaped(steps), batch.unwrap_or(16))
        }
    };
    // The same update both ways, side by side: one pool of threads over each operation in turn,
    // and (with two or more threads, on the CPU) the critic's and the actor's halves at once.
    let serial = bench::learner(config.clone(), &spec, batch, updates, false, device)?;
    serial.print();
    if tch::get_num_threads() >= 2 && device == tch::Device::Cpu {
        println!();
        let split = bench::learner(config, &spec, batch, updates, true, device)?;
        split.print();
        let rate = |b: &bench::LearnerBench| b.updates as f64 / b.total_s;
        println!("\nhalves side by side / one after the other: {:.2}x", rate(&split) / rate(&serial));
    }
    Ok(())
}
