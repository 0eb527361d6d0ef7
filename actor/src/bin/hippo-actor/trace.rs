//! `hippo-actor trace`: one episode as JSON lines.

use anyhow::Result;
use clap::Args;
use tasks::rng::SplitMix64;
use tasks::scripted::random_action;
use tasks::{self, TaskConfig};

/// The flags of `hippo-actor trace`.
#[derive(Debug, Args)]
pub struct TraceArgs {
    /// Task name.
    #[arg(long)]
    task: String,
    /// The `full` oracle variant.
    #[arg(long)]
    full: bool,
    /// Side of the pixel tasks' frame.
    #[arg(long, default_value_t = 32)]
    frame_size: u32,
    /// The episode's seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// The seed of the random actions.
    #[arg(long, default_value_t = 0)]
    action_seed: u64,
}

pub fn main(args: TraceArgs) -> Result<()> {
    let TraceArgs { task, full, frame_size, seed, action_seed } = args;
    trace(&TaskConfig { name: task, full, frame_size }, seed, action_seed)
}

/// `hippo-actor trace`: one episode as JSON lines on stdout (Rust's float formatting is the shortest text
/// that reads back to the same f32).
fn trace(config: &TaskConfig, seed: u64, action_seed: u64) -> Result<()> {
    use std::io::Write;
    fn list(v: &[f32]) -> String {
        let items: Vec<String> = v.iter().map(|x| format!("{x:?}")).collect();
        format!("[{}]", items.join(","))
    }
    let mut task = tasks::make(config)?;
    let spec = task.spec().clone();
    let mut out = std::io::BufWriter::new(std::io::stdout().lock());
    let mut obs = vec![0.0; spec.obs_dim];
    task.reset(seed, &mut obs)?;
    writeln!(out, "{{\"seed\":{seed},\"obs\":{}}}", list(&obs))?;
    let mut rng = SplitMix64::new(action_seed);
    let mut action = vec![0.0; spec.act_dim];
    loop {
        random_action(&mut rng, &mut action);
        let step = task.step(&action, &mut obs)?;
        writeln!(
            out,
            "{{\"action\":{},\"obs\":{},\"reward\":{:?},\"terminated\":{},\"truncated\":{}}}",
            list(&action),
            list(&obs),
            step.reward,
            step.terminated,
            step.truncated
        )?;
        if step.terminated || step.truncated {
            break;
        }
    }
    out.flush()?;
    Ok(())
}
