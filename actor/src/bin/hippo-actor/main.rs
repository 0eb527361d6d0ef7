//! `hippo-actor`: the task suite from the command line. This file parses and dispatches; each
//! subcommand is its module's.

mod bench;
mod demo;
mod run;
mod select;
mod trace;

use anyhow::Result;
use clap::{Parser, Subcommand};

#[derive(Debug, Parser)]
#[command(name = "hippo-actor", version, about = "hippo's task suite: list, demonstrate and benchmark the tasks")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// List the tasks with their observation and action sizes and horizons.
    Tasks,
    /// Run scripted controllers (on the full variant) and random actions on each task and print returns.
    Demo(demo::DemoArgs),
    /// Print one episode of a task as JSON lines, for checking another implementation against this one:
    /// first `{"seed": S, "obs": [...]}` (the reset), then per step `{"action": [...], "obs": [...],
    /// "reward": R, "terminated": B, "truncated": B}`. Actions are uniform in [-1, 1] from SplitMix64 of
    /// --action-seed, the same stream `demo`'s random policy uses.
    Trace(trace::TraceArgs),
    /// Run as a distributed actor: step the task with the learner's newest snapshot and stream every
    /// finished episode to the replay server (resending unacknowledged ones after reconnecting).
    Run(run::RunFlags),
    /// Steps per second of one actor thread — task steps plus the LSTM-64 policy step — with 1 and with
    /// many task instances batched, next to the bare task step rate, on one core.
    BenchActor(bench::BenchActorArgs),
    /// Microseconds per plain-Rust policy step (the actors' forward pass), per recurrent core.
    BenchPolicy(bench::BenchPolicyArgs),
    /// Environment steps per second with random actions, one core, next to the bare MuJoCo step rate.
    Bench(bench::BenchArgs),
}

fn main() -> Result<()> {
    net::init_tracing();
    match Cli::parse().command {
        Command::Run(flags) => run::main(flags),
        Command::Tasks => demo::tasks(),
        Command::Trace(args) => trace::main(args),
        Command::Demo(args) => demo::demo(args),
        Command::BenchPolicy(args) => bench::policy(args),
        Command::BenchActor(args) => bench::actor(args),
        Command::Bench(args) => bench::tasks(args),
    }
}
