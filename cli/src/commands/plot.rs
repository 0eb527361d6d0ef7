//! `hippo plot`: several runs' evaluation curves on one chart, runs under one label averaged.

use std::path::{Path, PathBuf};

use anyhow::{Result, bail};
use learner::{eval, plot};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Run folders (each with eval.csv) or CSV files in its layout (`hippo eval --csv`); a label can be
    /// given as LABEL=DIR or LABEL=FILE.csv.
    pub runs: Vec<String>,
    /// Output PNG.
    #[arg(long, default_value = "learning_curves.png")]
    pub out: PathBuf,
    /// Chart title (default: "evaluation" and the metric).
    #[arg(long)]
    pub title: Option<String>,
    /// What to plot from each eval.csv (evaluations where it is undefined, e.g. no episode reached a
    /// second attempt, are left out).
    #[arg(long, value_enum, default_value_t = Metric::Return)]
    pub metric: Metric,
    /// The horizontal axis: environment steps, or learner updates (to set runs with different
    /// embedded.updates_per_env_step side by side). Runs grouped under one label are averaged where
    /// they share a value of it.
    #[arg(long, value_enum, default_value_t = XAxis::EnvSteps)]
    pub x: XAxis,
    /// The band of a curve of several runs: +-1 std across them, or their range (min to max).
    #[arg(long, value_enum, default_value_t = Band::Std)]
    pub band: Band,
    /// Draw the curve of this label dashed (an oracle, say); may be given more than once.
    #[arg(long, value_name = "LABEL")]
    pub dashed: Vec<String>,
}

/// The band around a curve of several runs in `hippo plot`.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum Band {
    /// +-1 standard deviation across the runs.
    Std,
    /// From the lowest run to the highest.
    Range,
}

/// The horizontal axis of `hippo plot`.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum XAxis {
    EnvSteps,
    Updates,
}

/// A column of eval.csv to plot.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum Metric {
    /// Mean evaluation return, with its std over evaluation episodes as the band.
    Return,
    /// Fraction of evaluation episodes meeting the task's success criterion.
    Success,
    /// Water maze: steps to the platform on attempt 2 divided by attempt 1, mean over episodes.
    Attempt2Ratio,
    /// Water maze: the same for attempt 3.
    Attempt3Ratio,
    /// Water maze: mean steps of attempt 2 (over the episodes that completed it) divided by the mean
    /// steps of attempt 1. Unlike the mean of per-episode ratios it is not dominated by the episodes
    /// whose first attempt was short.
    Attempt2OfMeans,
    /// Water maze: the same for attempt 3.
    Attempt3OfMeans,
    /// Water maze: mean steps of attempt 2 divided by the mean steps of attempt 1, both over the
    /// episodes that completed attempt 2 (a searcher without memory scores about 1).
    Attempt2Paired,
    /// Water maze: the same for attempt 3.
    Attempt3Paired,
}

impl Metric {
    /// The metric's value and band of one evaluation, if it is defined there.
    fn of(self, r: &eval::EvalResult) -> Option<(f64, f64)> {
        let v = match self {
            Metric::Return => return Some((r.return_mean, r.return_std)),
            Metric::Success => r.success_rate?,
            Metric::Attempt2Ratio => r.attempt_ratio?[0],
            Metric::Attempt3Ratio => r.attempt_ratio?[1],
            Metric::Attempt2OfMeans => r.attempt_steps?[1] / r.attempt_steps?[0],
            Metric::Attempt3OfMeans => r.attempt_steps?[2] / r.attempt_steps?[0],
            Metric::Attempt2Paired => r.attempt_paired_ratio?[0],
            Metric::Attempt3Paired => r.attempt_paired_ratio?[1],
        };
        v.is_finite().then_some((v, 0.0))
    }

    fn axis(self) -> &'static str {
        match self {
            Metric::Return => "return",
            Metric::Success => "success rate",
            Metric::Attempt2Ratio => "attempt 2 / attempt 1 steps",
            Metric::Attempt3Ratio => "attempt 3 / attempt 1 steps",
            Metric::Attempt2OfMeans => "mean attempt 2 / mean attempt 1 steps",
            Metric::Attempt3OfMeans => "mean attempt 3 / mean attempt 1 steps",
            Metric::Attempt2Paired => "attempt 2 / 1 mean steps, same episodes",
            Metric::Attempt3Paired => "attempt 3 / 1 mean steps, same episodes",
        }
    }
}

/// One run's curve: (x, the metric, its band's half-width) per evaluation where the metric is defined.
type Points = Vec<(f64, f64, f64)>;

pub fn run(args: Args) -> Result<()> {
    let Args { runs, out, title, metric, x, band, dashed } = args;
    if runs.is_empty() {
        bail!("give at least one run folder");
    }
    let groups = read_groups(&runs, metric, x)?;
    if let Some(missing) = dashed.iter().find(|d| !groups.iter().any(|(l, _)| l == *d)) {
        bail!("--dashed {missing}: no run has that label");
    }
    let series: Vec<plot::Series> = groups
        .into_iter()
        .map(|(label, runs)| {
            let dashed = dashed.contains(&label);
            curve(label, runs, band, dashed)
        })
        .collect();
    let title = title.unwrap_or_else(|| format!("evaluation {}", metric.axis()));
    let xlabel = match x {
        XAxis::EnvSteps => "environment steps",
        XAxis::Updates => "learner updates",
    };
    plot::curves(&out, &title, xlabel, metric.axis(), &series)?;
    println!("wrote {}", out.display());
    Ok(())
}

/// Each run's points, grouped by label in the order the labels first appear.
fn read_groups(runs: &[String], metric: Metric, x: XAxis) -> Result<Vec<(String, Vec<Points>)>> {
    let mut groups: Vec<(String, Vec<Points>)> = Vec::new();
    for run in runs {
        let (label, dir) = label_and_path(run);
        let csv = if dir.is_file() { dir } else { dir.join("eval.csv") };
        let points: Points = eval::read_csv(&csv)?
            .iter()
            .filter_map(|r| {
                let at = match x {
                    XAxis::EnvSteps => r.env_steps,
                    XAxis::Updates => r.updates,
                };
                metric.of(r).map(|(v, band)| (at as f64, v, band))
            })
            .collect();
        match groups.iter_mut().find(|(l, _)| *l == label) {
            Some((_, runs)) => runs.push(points),
            None => groups.push((label, vec![points])),
        }
    }
    Ok(groups)
}

/// A run argument's label and its folder or file: LABEL=PATH, or the path's name.
fn label_and_path(run: &str) -> (String, PathBuf) {
    match run.split_once('=') {
        Some((l, d)) => (l.to_owned(), PathBuf::from(d)),
        None => {
            let p = Path::new(run);
            let name = if p.is_file() { p.file_stem() } else { p.file_name() };
            let name = name.map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
            // results/*/NAME.eval.csv and NAME.checkpoints.csv are labelled NAME.
            let name = name.trim_end_matches(".eval").trim_end_matches(".checkpoints").to_owned();
            (name, p.to_path_buf())
        }
    }
}

/// One label's curve: a single run's points with their own band, or the mean of several runs at the
/// evaluations they all have, with `band` across them.
fn curve(label: String, runs: Vec<Points>, band: Band, dashed: bool) -> plot::Series {
    if runs.len() == 1 {
        let points = runs.into_iter().next().unwrap_or_default();
        let points = points.into_iter().map(|(x, m, sd)| (x, m, m - sd, m + sd)).collect();
        return plot::Series { label, points, dashed };
    }
    // The evaluations every run of the group has (a metric can be undefined in some).
    let points = runs[0]
        .iter()
        .filter_map(|&(step, _, _)| {
            let xs: Option<Vec<f64>> = runs.iter().map(|r| r.iter().find(|p| p.0 == step).map(|p| p.1)).collect();
            let xs = xs?;
            let m = xs.iter().sum::<f64>() / xs.len() as f64;
            let (lo, hi) = match band {
                Band::Std => {
                    let sd = (xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / xs.len() as f64).sqrt();
                    (m - sd, m + sd)
                }
                Band::Range => {
                    (xs.iter().copied().fold(f64::MAX, f64::min), xs.iter().copied().fold(f64::MIN, f64::max))
                }
            };
            Some((step, m, lo, hi))
        })
        .collect();
    plot::Series { label: format!("{label} ({} seeds)", runs.len()), points, dashed }
}
