//! `hippo`: train, evaluate and plot memory-based control agents.
//!
//! This file parses the command line and dispatches: each subcommand's arguments and what it does are
//! in the library's `cli::commands` (one module per command).

use anyhow::Result;
use clap::{Parser, Subcommand};
use cli::commands;

#[derive(Debug, Parser)]
#[command(name = "hippo", version, about = "Memory-based control: RDPG, RSVG(0) and DDPG on partially observed tasks")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Train an agent in one process (actor threads, in-memory replay, libtorch learner).
    ///
    /// Writes a run folder with the resolved config, metrics.jsonl, eval.csv, TensorBoard event files,
    /// learning_curve.png and checkpoints/. Without --config it trains RDPG on pendulum
    /// (configs/pendulum-rdpg.toml).
    Train(commands::train::Args),
    /// Evaluate a run's newest checkpoint (deterministic policy, seeds disjoint from training).
    ///
    /// With --all-checkpoints it evaluates every kept checkpoint, oldest first; with --csv it also writes
    /// the results in eval.csv's layout, which `hippo plot LABEL=FILE.csv` reads.
    Eval(commands::eval::Args),
    /// Learner updates per second on synthetic pendulum-shaped episodes, with the time split into sampling,
    /// forward, backward and optimizer (CPU unless --device says otherwise).
    BenchLearner(commands::bench_learner::Args),
    /// Ask a running service how training goes: the learner's updates, snapshot version, losses and
    /// newest evaluation, and the replay server's size and actors (gRPC, read-only, no token).
    Status(commands::status::Args),
    /// Plot several runs' evaluation curves on one chart.
    ///
    /// Runs given the same LABEL are one curve: the mean over runs of their metric (default: the mean
    /// evaluation return), with a band of +-1 std across runs or, with --band range, from the lowest run
    /// to the highest (a single run's return band is its std over evaluation episodes).
    Plot(commands::plot::Args),
    /// How long a run took to reach a bar, and where its time went: every evaluation of eval.csv with the
    /// run's wall-clock at that point (summed over a resumed run's processes), the updates per second so
    /// far and the learner's split (updating, waiting for episodes, evaluating, checkpointing), then the
    /// first evaluation that meets the bar. Reads the run folder only.
    Time(commands::time::Args),
    /// Water maze: the paper's figure 3b. Per agent, bars of the steps to the platform on attempts 1, 2
    /// and 3 relative to attempt 1 over the same episodes (eval.csv's paired2 and paired3), the mean over
    /// seeds with a whisker from the lowest seed to the highest.
    PlotAttempts(commands::plot_attempts::Args),
    /// Water maze: redraw the episodes of a `hippo eval --trajectories-csv` file, attempt by attempt, with
    /// the hidden platform (the paper's figure 3c-e).
    PlotTrajectories(commands::plot_trajectories::Args),
}

/// A closed stdout (`hippo eval ... | head`) ends the process quietly, as it ends other command-line tools,
/// instead of a panic in `println!` (Rust starts programs with SIGPIPE ignored). A socket whose peer has
/// gone raises the signal too, so the one command with connections (`status`) keeps it ignored.
fn end_on_closed_stdout() {
    // SAFETY: restores the default disposition of one signal before any thread starts.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}

fn main() -> Result<()> {
    learner::alloc::keep_freed_memory();
    net::init_tracing();
    let cli = Cli::parse();
    if !matches!(cli.command, Command::Status(_)) {
        end_on_closed_stdout();
    }
    match cli.command {
        Command::Train(args) => commands::train::run(args),
        Command::Eval(args) => commands::eval::run(args),
        Command::BenchLearner(args) => commands::bench_learner::run(args),
        Command::Status(args) => commands::status::run(args),
        Command::Plot(args) => commands::plot::run(args),
        Command::Time(args) => commands::time::run(args),
        Command::PlotAttempts(args) => commands::plot_attempts::run(args),
        Command::PlotTrajectories(args) => commands::plot_trajectories::run(args),
    }
}
