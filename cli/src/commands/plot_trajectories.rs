//! `hippo plot-trajectories`: water-maze episodes redrawn from a `hippo eval --trajectories-csv` file.

use std::path::PathBuf;

use anyhow::{Result, bail};
use learner::{plot, reports};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The CSV file.
    pub csv: PathBuf,
    /// Output PNG.
    #[arg(long, default_value = "trajectories.png")]
    pub out: PathBuf,
    /// Chart title (default: the file's name).
    #[arg(long)]
    pub title: Option<String>,
}

pub fn run(args: Args) -> Result<()> {
    let Args { csv, out, title } = args;
    let paths = reports::read_trajectories_csv(&csv)?;
    if paths.is_empty() {
        bail!("{}: no episode in it", csv.display());
    }
    let title = title.unwrap_or_else(|| csv.display().to_string());
    plot::maze_trajectories(&out, &title, &paths[..6.min(paths.len())])?;
    println!("wrote {}", out.display());
    Ok(())
}
