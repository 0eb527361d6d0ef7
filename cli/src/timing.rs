//! `hippo time`: how long a run took to reach a bar, and where its time went.
//!
//! A run folder holds one evaluation per row of `eval.csv` and, in `metrics.jsonl`, a time record written
//! right after each evaluation ([`learner::metrics::TimeRecord`]). This joins the two by environment
//! steps and counts the wall-clock across processes: a resumed run's process starts its clock at zero, so
//! each earlier process adds the last time it recorded (its stop is evaluated and recorded too). Each
//! record names its process; in records from before they did, a clock that went back marks a new one.

use std::path::Path;

use anyhow::{Context, Result, bail};
use learner::eval::{self, EvalResult};
use learner::metrics::{self, TimeSplit};

/// One evaluation with the run's time at that point.
#[derive(Debug, Clone, PartialEq)]
pub struct TimedEval {
    pub eval: EvalResult,
    /// Seconds since the run's first process started, summed over its processes.
    pub wall_s: f64,
    /// The learner's split at that point, summed over processes the same way.
    pub split: TimeSplit,
}

/// What an evaluation must show to meet a bar; every condition given must hold.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Bar {
    pub min_return: Option<f64>,
    pub min_success: Option<f64>,
    /// Water maze: attempt 2 / attempt 1 over the same episodes (eval.csv's `paired2`) at most this.
    pub max_paired2: Option<f64>,
}

impl Bar {
    pub fn is_set(&self) -> bool {
        self.min_return.is_some() || self.min_success.is_some() || self.max_paired2.is_some()
    }

    pub fn met_by(&self, r: &EvalResult) -> bool {
        let ret = self.min_return.is_none_or(|m| r.return_mean >= m);
        let success = self.min_success.is_none_or(|m| r.success_rate.is_some_and(|s| s >= m));
        let paired = self.max_paired2.is_none_or(|m| r.attempt_paired_ratio.is_some_and(|p| p[0] <= m));
        ret && success && paired
    }

    /// The first evaluation from which the bar holds at `hold` evaluations in a row (itself and the
    /// `hold - 1` after it; `hold` 0 counts as 1). A noisy reading that meets the bar once, on a task whose
    /// evaluations swing, is told apart from a run that has learned it.
    pub fn first_met<'a>(&self, timed: &'a [TimedEval], hold: usize) -> Option<&'a TimedEval> {
        timed.windows(hold.max(1)).find(|w| w.iter().all(|t| self.met_by(&t.eval))).map(|w| &w[0])
    }

    /// The bar in words, e.g. `return >= -200 and success >= 0.9`.
    pub fn describe(&self) -> String {
        let mut parts = Vec::new();
        if let Some(m) = self.min_return {
            parts.push(format!("return >= {m}"));
        }
        if let Some(m) = self.min_success {
            parts.push(format!("success >= {m}"));
        }
        if let Some(m) = self.max_paired2 {
            parts.push(format!("attempt 2 / 1 (same episodes) <= {m}"));
        }
        parts.join(" and ")
    }
}

/// Joins evaluations with the time records written after them. The records are in the order written; a
/// record of another process than its predecessor's (or, without process marks, with a lower `wall_s`)
/// starts a new process, and every earlier process adds its last record. Where a resumed run repeated
/// steps, the latest record for those steps counts.
pub fn join(evals: &[EvalResult], records: &[metrics::TimeRecord]) -> Result<Vec<TimedEval>> {
    let mut cumulative = Vec::with_capacity(records.len());
    let (mut offset_s, mut offset_split) = (0.0, TimeSplit::default());
    let mut previous: Option<&metrics::TimeRecord> = None;
    for r in records {
        let new_process = |p: &metrics::TimeRecord| match (p.process, r.process) {
            (Some(a), Some(b)) => a != b,
            _ => r.wall_s < p.wall_s,
        };
        if let Some(p) = previous
            && new_process(p)
        {
            offset_s += p.wall_s;
            offset_split = offset_split + p.split;
        }
        cumulative.push((r.env_steps, offset_s + r.wall_s, offset_split + r.split));
        previous = Some(r);
    }
    evals
        .iter()
        .map(|e| {
            let (_, wall_s, split) =
                cumulative.iter().rev().find(|(steps, _, _)| *steps == e.env_steps).with_context(|| {
                    format!("no time record at {} env steps, where eval.csv has a row", e.env_steps)
                })?;
            Ok(TimedEval { eval: e.clone(), wall_s: *wall_s, split: *split })
        })
        .collect()
}

/// The run folder's evaluations with their times.
pub fn read_run(run_dir: &Path) -> Result<Vec<TimedEval>> {
    let evals = eval::read_csv(&run_dir.join("eval.csv"))?;
    let records = metrics::read_time_records(&run_dir.join("metrics.jsonl"))?;
    if records.is_empty() {
        bail!(
            "{}/metrics.jsonl has no time records: they are written by `hippo train` (the embedded mode) at every \
             evaluation",
            run_dir.display()
        );
    }
    join(&evals, &records)
}

pub const CSV_HEADER: &str = "env_steps,updates,return_mean,return_std,success_rate,wall_s,updating_s,\
                              waiting_for_episodes_s,evaluating_s,checkpointing_s";

/// Writes the rows to `path` under [`CSV_HEADER`].
pub fn write_csv(path: &Path, timed: &[TimedEval]) -> Result<()> {
    let rows: Vec<String> = timed.iter().map(csv_row).collect();
    let text = format!("{CSV_HEADER}\n{}\n", rows.join("\n"));
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

pub fn csv_row(t: &TimedEval) -> String {
    let e = &t.eval;
    let s = &t.split;
    format!(
        "{},{},{},{},{},{:.1},{:.1},{:.1},{:.1},{:.1}",
        e.env_steps,
        e.updates,
        e.return_mean,
        e.return_std,
        e.success_rate.map(|v| v.to_string()).unwrap_or_default(),
        t.wall_s,
        s.updating_s,
        s.waiting_for_episodes_s,
        s.evaluating_s,
        s.checkpointing_s
    )
}

/// `split`'s parts as percentages of `wall_s`, in words.
pub fn describe_split(split: &TimeSplit, wall_s: f64) -> String {
    let pct = |v: f64| if wall_s > 0.0 { 100.0 * v / wall_s } else { 0.0 };
    format!(
        "updating {:.1} %, waiting for episodes {:.1} %, evaluating {:.1} %, checkpointing {:.1} %",
        pct(split.updating_s),
        pct(split.waiting_for_episodes_s),
        pct(split.evaluating_s),
        pct(split.checkpointing_s)
    )
}

/// The table `hippo time` prints: one line per evaluation (steps, updates, return, success, wall-clock,
/// updates per second so far, the split), the whole run, and where the bar was first met, at `hold`
/// evaluations in a row ([`Bar::first_met`]), if one is set.
pub fn report(timed: &[TimedEval], bar: &Bar, hold: usize) -> String {
    use std::fmt::Write;
    let per_s = |t: &TimedEval| t.eval.updates as f64 / t.wall_s.max(1e-9);
    let mut out = format!(
        "{:>10} {:>8} {:>22} {:>8} {:>9} {:>9}  split\n",
        "env_steps", "updates", "return", "success", "wall_s", "updates/s"
    );
    for t in timed {
        let e = &t.eval;
        let _ = writeln!(
            out,
            "{:>10} {:>8} {:>22} {:>8} {:>9.1} {:>9.1}  {}",
            e.env_steps,
            e.updates,
            format!("{:.1} ± {:.1}", e.return_mean, e.return_std),
            e.success_rate.map(|s| format!("{:.0} %", 100.0 * s)).unwrap_or_default(),
            t.wall_s,
            per_s(t),
            describe_split(&t.split, t.wall_s)
        );
    }
    if let Some(last) = timed.last() {
        let _ = writeln!(
            out,
            "whole run: {:.1} s, {} env steps, {} updates; {}",
            last.wall_s,
            last.eval.env_steps,
            last.eval.updates,
            describe_split(&last.split, last.wall_s)
        );
    }
    if bar.is_set() {
        let held = if hold > 1 { format!(", held at {hold} evaluations in a row") } else { String::new() };
        let _ = match bar.first_met(timed, hold) {
            Some(t) => writeln!(
                out,
                "bar ({}{held}): first met at {} env steps, {} updates, {:.1} s ({:.1} updates/s)",
                bar.describe(),
                t.eval.env_steps,
                t.eval.updates,
                t.wall_s,
                per_s(t)
            ),
            None => writeln!(out, "bar ({}{held}): not met at any of the {} evaluations", bar.describe(), timed.len()),
        };
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use learner::metrics::TimeRecord;

    fn eval_at(env_steps: u64, updates: u64, return_mean: f64) -> EvalResult {
        EvalResult {
            env_steps,
            updates,
            policy_version: updates,
            episodes: 10,
            return_mean,
            return_std: 1.0,
            success_rate: Some(if return_mean > -200.0 { 0.9 } else { 0.1 }),
            attempt_steps: None,
            attempt_ratio: None,
            attempt_reached: None,
            attempt_paired_ratio: None,
        }
    }

    fn record(env_steps: u64, wall_s: f64) -> TimeRecord {
        let split = TimeSplit { updating_s: wall_s * 0.9, evaluating_s: wall_s * 0.1, ..Default::default() };
        TimeRecord { env_steps, wall_s, split, process: None }
    }

    #[test]
    fn a_resumed_run_adds_each_earlier_process_and_counts_the_latest_record() {
        let evals = [eval_at(10, 1, -900.0), eval_at(20, 2, -300.0), eval_at(30, 3, -150.0)];
        // The first process evaluated at 10 and 20, then stopped at 20; the second resumed from the
        // checkpoint at 10, recorded 20 again and went on to 30.
        let records = [record(10, 100.0), record(20, 200.0), record(20, 90.0), record(30, 180.0)];
        let timed = join(&evals, &records).unwrap();
        let walls: Vec<f64> = timed.iter().map(|t| t.wall_s).collect();
        assert_eq!(walls, [100.0, 290.0, 380.0]);
        assert!((timed[2].split.updating_s - 0.9 * 380.0).abs() < 1e-9);
        let bar = Bar { min_return: Some(-200.0), ..Default::default() };
        let first = timed.iter().find(|t| bar.met_by(&t.eval)).unwrap();
        assert_eq!((first.eval.env_steps, first.wall_s), (30, 380.0));
        let report = report(&timed, &bar, 1);
        assert!(report.contains("bar (return >= -200): first met at 30 env steps, 3 updates, 380.0 s"), "{report}");
        assert!(report.contains("whole run: 380.0 s, 30 env steps, 3 updates; updating 90.0 %"), "{report}");
        let unmet = Bar { min_return: Some(0.0), ..Default::default() };
        assert!(super::report(&timed, &unmet, 1).contains("not met at any of the 3 evaluations"));
    }

    #[test]
    fn a_process_mark_separates_processes_whose_clocks_do_not_go_back() {
        // The first process ran 50 s; the second's first record comes 80 s after its own start.
        let mark = |r: TimeRecord, p: u64| TimeRecord { process: Some(p), ..r };
        let records = [mark(record(10, 50.0), 1), mark(record(20, 80.0), 2)];
        let timed = join(&[eval_at(10, 1, 0.0), eval_at(20, 2, 0.0)], &records).unwrap();
        assert_eq!(timed.iter().map(|t| t.wall_s).collect::<Vec<_>>(), [50.0, 130.0]);
    }

    #[test]
    fn an_evaluation_without_its_time_record_is_an_error() {
        let err = join(&[eval_at(10, 1, 0.0)], &[record(20, 1.0)]).unwrap_err();
        assert!(err.to_string().contains("no time record at 10 env steps"), "{err}");
    }

    #[test]
    fn a_held_bar_starts_at_the_first_of_enough_evaluations_in_a_row() {
        // Met once by a swing at 20, then from 40 on.
        let returns = [-900.0, -150.0, -300.0, -190.0, -180.0, -170.0];
        let evals: Vec<EvalResult> =
            returns.iter().enumerate().map(|(i, &r)| eval_at(10 * (i as u64 + 1), i as u64, r)).collect();
        let records: Vec<TimeRecord> = evals.iter().map(|e| record(e.env_steps, e.env_steps as f64)).collect();
        let timed = join(&evals, &records).unwrap();
        let bar = Bar { min_return: Some(-200.0), ..Default::default() };
        let steps = |hold| bar.first_met(&timed, hold).map(|t| t.eval.env_steps);
        assert_eq!((steps(0), steps(1), steps(2), steps(3), steps(4)), (Some(20), Some(20), Some(40), Some(40), None));
        let held = report(&timed, &bar, 3);
        assert!(held.contains("held at 3 evaluations in a row): first met at 40 env steps"), "{held}");
        assert!(report(&timed, &bar, 4).contains("not met at any of the 6 evaluations"));
    }

    #[test]
    fn every_condition_of_a_bar_must_hold() {
        let r = eval_at(10, 1, -150.0);
        assert!(Bar { min_return: Some(-200.0), min_success: Some(0.9), max_paired2: None }.met_by(&r));
        assert!(!Bar { min_return: Some(-200.0), min_success: Some(0.95), max_paired2: None }.met_by(&r));
        // A bar on the water maze's ratio is not met by a task that has none.
        assert!(!Bar { max_paired2: Some(0.6), ..Default::default() }.met_by(&r));
    }
}
