//! A run folder's metric files, written the same way by the embedded trainer and the learner service:
//! `metrics.jsonl` (one JSON record per update (every 10th), episode and evaluation), `eval.csv` (one row
//! per evaluation, [`eval::CSV_HEADER`]), TensorBoard event files (`losses/*`, `charts/*`, `eval/*`) and
//! `learning_curve.png`.

use std::fs;
use std::io::{BufWriter, Write};
use std::path::Path;

use anyhow::{Context, Result};
use contract::Episode;
use policy::rollout::EpisodeInfo;
use serde::{Deserialize, Serialize};

use crate::agent::UpdateStats;
use crate::config::TrainConfig;
use crate::eval::{self, EvalResult};
use crate::plot;
use crate::tensorboard::EventWriter;

/// The run folder's metric files.
#[derive(Debug)]
pub struct Metrics {
    jsonl: BufWriter<fs::File>,
    eval_csv: BufWriter<fs::File>,
    /// How many of [`eval::CSV_HEADER`]'s columns `eval.csv` has (older runs have fewer).
    eval_csv_columns: usize,
    tb: EventWriter,
    /// When this process opened the files (ms since the Unix epoch): it tells a resumed run's processes
    /// apart in the time records.
    process: u64,
}

impl Metrics {
    pub fn open(dir: &Path, append: bool) -> Result<Self> {
        let open = |name: &str| -> Result<fs::File> {
            let path = dir.join(name);
            let f = fs::OpenOptions::new().create(true).append(append).write(true).truncate(!append).open(&path);
            f.with_context(|| format!("opening {}", path.display()))
        };
        let csv_path = dir.join("eval.csv");
        // A resumed run keeps its file's layout (runs from before the `reached` columns have 12, from
        // before the `paired` ones 15); an empty file gets the header.
        let old_header = if append && csv_path.exists() {
            let text = fs::read_to_string(&csv_path).with_context(|| format!("reading {}", csv_path.display()))?;
            text.lines().next().map(str::to_owned)
        } else {
            None
        };
        let new_csv = old_header.is_none();
        let eval_csv_columns = old_header.map_or(eval::CSV_COLUMNS, |header| header.split(',').count());
        if !eval::CSV_LAYOUTS.contains(&eval_csv_columns) {
            anyhow::bail!(
                "{}: a header of {eval_csv_columns} columns is none of eval.csv's layouts",
                csv_path.display()
            );
        }
        let mut eval_csv = BufWriter::new(open("eval.csv")?);
        if new_csv {
            writeln!(eval_csv, "{}", eval::CSV_HEADER)?;
        }
        Ok(Metrics {
            jsonl: BufWriter::new(open("metrics.jsonl")?),
            eval_csv,
            eval_csv_columns,
            tb: EventWriter::create(dir)?,
            process: std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_millis() as u64),
        })
    }

    /// Where the run's time went by `env_steps`, `wall_s` seconds since this process started: one
    /// metrics.jsonl record (`"kind": "time"`) with `split`'s fields and the process's start, and
    /// TensorBoard scalars.
    pub fn time(&mut self, env_steps: u64, wall_s: f64, split: &TimeSplit) -> Result<()> {
        let fields = serde_json::to_value(split)?;
        if let Some(map) = fields.as_object() {
            for (name, v) in map {
                if let Some(v) = v.as_f64() {
                    self.tb.scalar(&format!("time/{name}"), env_steps, v)?;
                }
            }
        }
        self.tb.scalar("time/wall_s", env_steps, wall_s)?;
        let record = serde_json::json!({
            "kind": "time", "env_steps": env_steps, "wall_s": wall_s, "split": fields, "process": self.process,
        });
        writeln!(self.jsonl, "{record}")?;
        self.flush()
    }

    pub fn scalar(&mut self, tag: &str, step: u64, value: f64) -> Result<()> {
        Ok(self.tb.scalar(tag, step, value)?)
    }

    pub fn update(&mut self, updates: u64, env_steps: u64, s: &UpdateStats, sample_s: f64) -> Result<()> {
        if updates % 10 != 0 {
            return Ok(());
        }
        for (tag, v) in [
            ("losses/critic", s.critic_loss),
            ("losses/actor", s.actor_loss),
            ("losses/q_mean", s.q_mean),
            ("losses/critic_grad_norm", s.critic_grad_norm),
            ("losses/actor_grad_norm", s.actor_grad_norm),
            ("losses/lr_factor", s.lr_factor),
        ] {
            self.tb.scalar(tag, env_steps, v)?;
        }
        if let Some(v) = s.critic2_grad_norm {
            self.tb.scalar("losses/critic2_grad_norm", env_steps, v)?;
        }
        let record = serde_json::json!({
            "kind": "update", "updates": updates, "env_steps": env_steps, "critic_loss": s.critic_loss,
            "actor_loss": s.actor_loss, "q_mean": s.q_mean, "critic_grad_norm": s.critic_grad_norm,
            "actor_grad_norm": s.actor_grad_norm, "critic2_grad_norm": s.critic2_grad_norm,
            "lr_factor": s.lr_factor, "sample_s": sample_s, "forward_s": s.forward_s, "backward_s": s.backward_s,
            "optimizer_s": s.optimizer_s,
        });
        writeln!(self.jsonl, "{record}")?;
        Ok(())
    }

    pub fn episode(&mut self, env_steps: u64, e: &Episode, info: &EpisodeInfo) -> Result<()> {
        let ret = e.total_reward();
        self.tb.scalar("charts/episode_return", env_steps, ret)?;
        let record = serde_json::json!({
            "kind": "episode", "env_steps": env_steps, "actor_id": e.actor_id, "seq": e.seq,
            "policy_version": e.policy_version, "return": ret, "length": e.len(), "success": info.success,
        });
        writeln!(self.jsonl, "{record}")?;
        Ok(())
    }

    pub fn eval(&mut self, r: &EvalResult) -> Result<()> {
        self.tb.scalar("eval/return_mean", r.env_steps, r.return_mean)?;
        self.tb.scalar("eval/return_std", r.env_steps, r.return_std)?;
        if let Some(s) = r.success_rate {
            self.tb.scalar("eval/success_rate", r.env_steps, s)?;
        }
        writeln!(self.eval_csv, "{}", eval::csv_row(r, self.eval_csv_columns))?;
        writeln!(self.jsonl, "{}", serde_json::json!({"kind": "eval", "result": r}))?;
        self.flush()
    }

    pub fn flush(&mut self) -> Result<()> {
        self.jsonl.flush()?;
        self.eval_csv.flush()?;
        self.tb.flush()?;
        Ok(())
    }
}

/// Writes the newest evaluation of `history` to the run folder: a row of eval.csv and TensorBoard, and the
/// learning curve over all of them (the embedded trainer and the learner service both record this way).
pub fn record_eval(run_dir: &Path, config: &TrainConfig, metrics: &mut Metrics, history: &[EvalResult]) -> Result<()> {
    let Some(newest) = history.last() else { return Ok(()) };
    metrics.eval(newest)?;
    let algorithm = format!("{:?}", config.agent.algorithm);
    plot::learning_curve(&run_dir.join("learning_curve.png"), config.env_name(), &algorithm, history)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn eval_csv_holds_the_reached_counts_and_a_resumed_older_run_keeps_its_layout() {
        let dir = std::env::temp_dir().join(format!("hippo-metrics-test-{}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        fs::create_dir_all(&dir).unwrap();
        let r = EvalResult {
            env_steps: 10_000,
            updates: 2_500,
            policy_version: 50,
            episodes: 100,
            return_mean: 9.5,
            return_std: 3.0,
            success_rate: Some(0.9),
            attempt_steps: Some([50.0, 20.0, f64::NAN]),
            attempt_ratio: Some([0.5, f64::NAN]),
            attempt_reached: Some([90, 40, 0]),
            attempt_paired_ratio: Some([0.4, f64::NAN]),
        };
        let csv = dir.join("eval.csv");
        Metrics::open(&dir, false).unwrap().eval(&r).unwrap();
        let back = eval::read_csv(&csv).unwrap();
        assert_eq!(
            (back.len(), back[0].attempt_reached, back[0].attempt_ratio.unwrap()[0]),
            (1, Some([90, 40, 0]), 0.5)
        );
        assert_eq!(back[0].attempt_paired_ratio.unwrap()[0], 0.4);
        assert!(back[0].attempt_paired_ratio.unwrap()[1].is_nan());

        // Run folders from before the reached columns (12) and before the paired ones (15): appending keeps
        // the file's layout, and it reads back.
        for (columns, row, reached) in [
            (12, "1,1,1,1,0,0,,3,NaN,NaN,NaN,NaN", None),
            (15, "1,1,1,1,0,0,,3,NaN,NaN,NaN,NaN,1,0,0", Some([90, 40, 0])),
        ] {
            let old_header = eval::CSV_HEADER.split(',').take(columns).collect::<Vec<_>>();
            fs::write(&csv, format!("{}\n{row}\n", old_header.join(","))).unwrap();
            Metrics::open(&dir, true).unwrap().eval(&r).unwrap();
            let text = fs::read_to_string(&csv).unwrap();
            assert!(text.lines().all(|l| l.split(',').count() == columns), "{text}");
            let back = eval::read_csv(&csv).unwrap();
            assert_eq!((back.len(), back[1].attempt_reached, back[1].return_mean), (2, reached, 9.5));
            assert_eq!(back[1].attempt_paired_ratio, None);
        }
        fs::remove_dir_all(&dir).unwrap();
    }
}

/// Where the learner's thread spent a run's wall-clock seconds (this process's: a resumed run starts at
/// zero). The actor threads step the tasks meanwhile; the learner waits for their episodes when it is
/// ahead of its `embedded.updates_per_env_step`, so `waiting_for_episodes_s` is the time acting held it up.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct TimeSplit {
    /// Making batches and running updates.
    pub updating_s: f64,
    /// Waiting for the actor threads' next episode.
    pub waiting_for_episodes_s: f64,
    /// The evaluations' greedy episodes.
    pub evaluating_s: f64,
    /// Writing checkpoints.
    pub checkpointing_s: f64,
}

/// Two splits summed part by part (a resumed run's processes, say).
impl std::ops::Add for TimeSplit {
    type Output = TimeSplit;

    fn add(self, o: TimeSplit) -> TimeSplit {
        TimeSplit {
            updating_s: self.updating_s + o.updating_s,
            waiting_for_episodes_s: self.waiting_for_episodes_s + o.waiting_for_episodes_s,
            evaluating_s: self.evaluating_s + o.evaluating_s,
            checkpointing_s: self.checkpointing_s + o.checkpointing_s,
        }
    }
}

impl std::fmt::Display for TimeSplit {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "updating {:.0} s, waiting for episodes {:.0} s, evaluating {:.0} s, checkpointing {:.0} s",
            self.updating_s, self.waiting_for_episodes_s, self.evaluating_s, self.checkpointing_s
        )
    }
}

/// One `"kind": "time"` record of a run's `metrics.jsonl`: where the learner's time had gone by
/// `env_steps`, `wall_s` seconds after its process started.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
pub struct TimeRecord {
    pub env_steps: u64,
    pub wall_s: f64,
    pub split: TimeSplit,
    /// The writing process's start (ms since the Unix epoch); absent in records written before it was.
    #[serde(default)]
    pub process: Option<u64>,
}

/// The time records of a run's `metrics.jsonl`, in the order they were written (a resumed run's
/// process starts again at `wall_s` 0). Other records are skipped; a time record that does not parse
/// is an error naming its line.
pub fn read_time_records(path: &Path) -> Result<Vec<TimeRecord>> {
    let text = fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut records = Vec::new();
    for (i, line) in text.lines().enumerate() {
        // Only time records carry this field, and serde_json writes it without spaces.
        if !line.contains(r#""kind":"time""#) {
            continue;
        }
        let record = serde_json::from_str(line)
            .with_context(|| format!("{}:{}: not a time record (env_steps, wall_s, split)", path.display(), i + 1))?;
        records.push(record);
    }
    Ok(records)
}
