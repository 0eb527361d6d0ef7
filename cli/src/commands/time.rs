//! `hippo time`: when a run first met a bar, and where its time went ([`crate::timing`]).

use std::path::PathBuf;

use anyhow::{Result, bail};

use crate::timing;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The run folder (written by `hippo train`).
    pub run_dir: PathBuf,
    /// The bar: mean evaluation return at least this.
    #[arg(long, allow_hyphen_values = true)]
    pub min_return: Option<f64>,
    /// The bar: success rate (a fraction, 0 to 1) at least this.
    #[arg(long)]
    pub min_success: Option<f64>,
    /// The bar, water maze: attempt 2 / attempt 1 over the same episodes (eval.csv's paired2) at most
    /// this.
    #[arg(long)]
    pub max_paired2: Option<f64>,
    /// The bar counts as met at the first evaluation from which it holds at this many evaluations in
    /// a row (for tasks whose evaluations swing, such as the water maze's ratio early in training).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..))]
    pub hold: u32,
    /// Also write the joined rows to this CSV file.
    #[arg(long)]
    pub csv: Option<PathBuf>,
}

pub fn run(args: Args) -> Result<()> {
    let Args { run_dir, min_return, min_success, max_paired2, hold, csv } = args;
    let bar = timing::Bar { min_return, min_success, max_paired2 };
    if let Some(s) = min_success
        && !(0.0..=1.0).contains(&s)
    {
        bail!("--min-success is a fraction of episodes, 0 to 1; got {s}");
    }
    let timed = timing::read_run(&run_dir)?;
    if let Some(path) = &csv {
        timing::write_csv(path, &timed)?;
    }
    print!("{}", timing::report(&timed, &bar, hold as usize));
    Ok(())
}
