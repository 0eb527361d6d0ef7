//! `hippo-actor bench`, `bench-actor` and `bench-policy`: task, actor and policy step rates.

use std::time::Duration;

use actor::bench;
use anyhow::{Result, bail};
use clap::Args;
use tasks::{self, TaskConfig};

use crate::select::Select;

/// The flags of `hippo-actor bench-actor`.
#[derive(Debug, Args)]
pub struct BenchActorArgs {
    /// Task name.
    #[arg(long, default_value = "pendulum")]
    task: String,
    /// Instance counts to measure.
    #[arg(long, value_delimiter = ',', default_value = "1,4,16,64")]
    envs: Vec<usize>,
    /// Seconds per row.
    #[arg(long, default_value_t = 2.0)]
    seconds: f64,
}

/// The flags of `hippo-actor bench-policy`.
#[derive(Debug, Args)]
pub struct BenchPolicyArgs {
    /// Seconds per row.
    #[arg(long, default_value_t = 1.0)]
    seconds: f64,
}

/// The flags of `hippo-actor bench`.
#[derive(Debug, Args)]
pub struct BenchArgs {
    #[command(flatten)]
    select: Select,
    /// Seconds to spend on each task.
    #[arg(long, default_value_t = 1.0)]
    seconds: f64,
}

/// Microseconds per plain-Rust policy step, per recurrent core and for the pixel encoder.
pub fn policy(args: BenchPolicyArgs) -> Result<()> {
    let BenchPolicyArgs { seconds } = args;
    use contract::{Architecture, ConvLayer, CoreKind, OutputKind};
    if !(seconds.is_finite() && seconds > 0.0) {
        bail!("--seconds must be a positive number, got {seconds}");
    }
    println!("machine: {}", policy::bench::machine());
    println!("one thread; pendulum-shaped actor (obs 2, act 1), embeddings 32/8, head 128x128");
    println!("{:<40} {:>12}", "network", "us/step");
    let base = Architecture {
        obs_dim: 2,
        act_dim: 1,
        frame: None,
        conv: vec![],
        obs_embed: 32,
        act_embed: 8,
        core: CoreKind::Lstm,
        hidden: 64,
        head: vec![128, 128],
        output: OutputKind::Deterministic,
        skip: false,
    };
    let budget = Duration::from_secs_f64(seconds);
    for (label, core) in [
        ("LSTM-64", CoreKind::Lstm),
        ("GRU-64", CoreKind::Gru),
        ("RNN-64 (tanh)", CoreKind::Rnn),
        ("MLP (DDPG)", CoreKind::None),
    ] {
        let act_embed = if core == CoreKind::None { 0 } else { 8 };
        let us = bench::policy_step(Architecture { core, act_embed, ..base.clone() }, budget)?;
        println!("{label:<40} {us:>12.2}");
    }
    let pixel = Architecture {
        obs_dim: 32 * 32,
        frame: Some(tasks::FrameShape { height: 32, width: 32 }),
        conv: vec![ConvLayer { channels: 16, kernel: 5, stride: 2 }, ConvLayer { channels: 32, kernel: 5, stride: 2 }],
        ..base.clone()
    };
    let us = bench::policy_step(pixel, budget)?;
    println!("{:<40} {us:>12.2}", "conv 32x32 + LSTM-64");
    Ok(())
}

/// One actor thread's steps per second with 1 and more task instances, beside the bare task.
pub fn actor(args: BenchActorArgs) -> Result<()> {
    let BenchActorArgs { task, envs, seconds } = args;
    if !(seconds.is_finite() && seconds > 0.0) {
        bail!("--seconds must be a positive number, got {seconds}");
    }
    if cfg!(debug_assertions) {
        eprintln!("warning: this is a debug build; run `./hippo bench-actor` for release figures");
    }
    let config = TaskConfig::new(task.parse()?);
    let budget = Duration::from_secs_f64(seconds);
    println!("machine: {}", policy::bench::machine());
    println!(
        "one thread; {task} with an LSTM-64 snapshot (embeddings 32/8, head 128x128), Gaussian noise, {seconds} s per row"
    );
    let bare = bench::task(&config, budget)?;
    println!("{:<36} {:>14} {:>12}", "", "steps/s", "vs bare task");
    println!("{:<36} {:>14.0} {:>12}", format!("bare {task} step (random actions)"), bare.steps_per_second(), "1.00");
    for n in envs {
        let row = bench::actor(&config, n, budget)?;
        println!(
            "{:<36} {:>14.0} {:>11.2}x",
            row.label,
            row.steps_per_second(),
            row.steps_per_second() / bare.steps_per_second()
        );
    }
    Ok(())
}

/// Random-action steps per second of each task, beside the bare MuJoCo step.
pub fn tasks(args: BenchArgs) -> Result<()> {
    let BenchArgs { select, seconds } = args;
    if !(seconds.is_finite() && seconds > 0.0) {
        bail!("--seconds must be a positive number, got {seconds}");
    }
    if cfg!(debug_assertions) {
        eprintln!("warning: this is a debug build; run `./hippo bench` for release figures");
    }
    let budget = Duration::from_secs_f64(seconds);
    println!("machine: {}", policy::bench::machine());
    println!("one thread, random actions, {seconds} s per row");
    let bare = bench::bare_mujoco_pendulum(budget)?;
    println!("{:<36} {:>14} {:>12}", "task", "steps/s", "vs bare");
    println!("{:<36} {:>14.0} {:>12}", bare.label, bare.steps_per_second(), "1.00");
    for config in select.configs()? {
        let row = bench::task(&config, budget)?;
        let ratio = bare.steps_per_second() / row.steps_per_second();
        let label = if config.full { format!("{} (full)", row.label) } else { row.label.clone() };
        println!("{:<36} {:>14.0} {:>11.2}x", label, row.steps_per_second(), ratio);
    }
    Ok(())
}
