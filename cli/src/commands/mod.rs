//! The `hippo` subcommands, one module each: its arguments (`Args`, whose doc comments are its `--help`)
//! and `run`, which does what the command does. The binary (`src/main.rs`) parses the command line and
//! calls the `run` of the command it names.

pub mod bench_learner;
pub mod eval;
pub mod plot;
pub mod plot_attempts;
pub mod plot_trajectories;
pub mod status;
pub mod time;
pub mod train;

use learner::eval::EvalResult;

/// Prints an evaluation (what `hippo train` ends with and `hippo eval` prints per checkpoint).
fn print_eval(e: &EvalResult) {
    println!(
        "evaluation over {} episodes at {} env steps: return {:.1} +- {:.1}",
        e.episodes, e.env_steps, e.return_mean, e.return_std
    );
    if let Some(s) = e.success_rate {
        println!("  success rate {:.2}", s);
    }
    if let (Some(a), Some(r)) = (e.attempt_steps, e.attempt_ratio) {
        println!("  steps to the platform: attempt 1 {:.1}, 2 {:.1}, 3 {:.1}", a[0], a[1], a[2]);
        println!("  attempt 2 / 1, 3 / 1: mean of per-episode ratios     {:.2}, {:.2}", r[0], r[1]);
        println!("                        ratio of the mean steps         {:.2}, {:.2}", a[1] / a[0], a[2] / a[0]);
    }
    if let Some(p) = e.attempt_paired_ratio {
        println!("                        the same over the same episodes {:.2}, {:.2}", p[0], p[1]);
    }
    if let Some(n) = e.attempt_reached {
        println!("  episodes that reached attempt 1: {}, 2: {}, 3: {}", n[0], n[1], n[2]);
    }
}
