//! `hippo plot-attempts`: the water maze's attempt bars (the paper's figure 3b) from eval.csv files.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use learner::{eval, plot};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// LABEL=FILE.csv, one per seed (eval.csv's layout, `hippo eval --csv`); each file's last row is
    /// read (or its row at --at). Files given the same LABEL are one agent's seeds.
    pub runs: Vec<String>,
    /// Read each file's evaluation at this many environment steps instead of its last.
    #[arg(long, value_name = "ENV_STEPS")]
    pub at: Option<u64>,
    /// Output PNG.
    #[arg(long, default_value = "attempts.png")]
    pub out: PathBuf,
    /// Chart title.
    #[arg(long, default_value = "water maze: steps to the platform, relative to attempt 1")]
    pub title: String,
}

pub fn run(args: Args) -> Result<()> {
    let Args { runs, at, out, title } = args;
    if runs.is_empty() {
        bail!("give at least one LABEL=FILE.csv");
    }
    let mut agents: Vec<(String, Vec<[f64; 2]>)> = Vec::new();
    for run in &runs {
        let Some((label, file)) = run.split_once('=') else {
            bail!("{run}: give each file as LABEL=FILE.csv");
        };
        let rows = eval::read_csv(Path::new(file))?;
        let last = match at {
            Some(steps) => rows.iter().find(|r| r.env_steps == steps),
            None => rows.last(),
        };
        let last = last.with_context(|| match at {
            Some(steps) => format!("{file}: no evaluation at {steps} env steps"),
            None => format!("{file}: no evaluation in it"),
        })?;
        let paired = last.attempt_paired_ratio.with_context(|| {
            format!("{file}: its last row has no attempt 2 / 1 over the same episodes (not a water-maze run?)")
        })?;
        match agents.iter_mut().find(|(l, _)| l == label) {
            Some((_, seeds)) => seeds.push(paired),
            None => agents.push((label.to_owned(), vec![paired])),
        }
    }
    plot::attempt_bars(&out, &title, &agents)?;
    for (label, seeds) in &agents {
        let show = |j: usize| seeds.iter().map(|s| format!("{:.2}", s[j])).collect::<Vec<_>>().join(" ");
        println!("{label}: attempt 2 / 1 {}; attempt 3 / 1 {}", show(0), show(1));
    }
    println!("wrote {}", out.display());
    Ok(())
}
