//! Checkpoints and the embedded training loop, end to end on a tiny budget.

use std::path::PathBuf;
use std::sync::Arc;

use contract::Episode;
use learner::agent::{Agent, AgentConfig, Algorithm};
use learner::batch::Batch;
use learner::checkpoint::{self, RunState};
use learner::config::TrainConfig;
use learner::nets::NetConfig;
use tasks::rng::SplitMix64;
use tasks::{TaskName, TaskSpec};
use tch::Device;

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("hippo-test-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn small_nets() -> NetConfig {
    NetConfig { hidden: 8, obs_embed: 8, act_embed: 4, head: vec![16], ..NetConfig::default() }
}

fn batches(n: usize) -> Vec<Batch> {
    let mut rng = SplitMix64::new(5);
    (0..n)
        .map(|b| {
            let eps: Vec<_> = (0..3)
                .map(|i| {
                    let steps = 10 + i;
                    let mut v = |k: usize| (0..k).map(|_| rng.uniform(-1.0, 1.0) as f32).collect::<Vec<_>>();
                    Arc::new(Episode {
                        actor_id: 0,
                        seq: (b * 3 + i) as u64,
                        policy_version: 0,
                        obs_dim: 2,
                        act_dim: 1,
                        observations: v((steps + 1) * 2),
                        actions: v(steps),
                        rewards: v(steps),
                        terminated: i == 2,
                        truncated: i != 2,
                    })
                })
                .collect();
            Batch::new(&eps, Device::Cpu)
        })
        .collect()
}

fn agent(seed: u64, hidden: usize) -> Agent {
    agent_with(seed, hidden, true, false)
}

fn agent_with(seed: u64, hidden: usize, skip: bool, twin_critics: bool) -> Agent {
    let spec = TaskSpec {
        name: TaskName::Pendulum,
        full: false,
        obs_dim: 2,
        act_dim: 1,
        horizon: 200,
        control_dt: 0.05,
        frame: None,
    };
    // The resume and checkpoint tests use `skip` (the heads also read the observation embedding); the
    // embedded run below trains without.
    let nets = NetConfig { hidden, skip, ..small_nets() };
    let config = AgentConfig {
        algorithm: Algorithm::Rsvg0,
        twin_critics,
        actor: nets.clone(),
        critic: nets,
        ..AgentConfig::default()
    };
    Agent::new(config, &spec, seed, Device::Cpu).unwrap()
}

#[test]
fn resuming_from_a_checkpoint_continues_exactly_like_the_uninterrupted_run() {
    resume_matches_the_uninterrupted_run(false);
}

#[test]
fn resuming_twin_critics_continues_exactly_like_the_uninterrupted_run() {
    // The second critic, its target and its Adam state travel in the checkpoint too.
    resume_matches_the_uninterrupted_run(true);
}

fn resume_matches_the_uninterrupted_run(twin: bool) {
    let dir = temp_dir(if twin { "resume-twin" } else { "resume" });
    let b = batches(6);
    let mut original = agent_with(1, 8, true, twin);
    for batch in &b[..3] {
        original.update(batch);
    }
    let run = RunState { env_steps: 1234, snapshot_version: 7, actor_seqs: vec![3, 4], ..RunState::default() };
    let ckpt = original.save_checkpoint(&dir, &run).unwrap();
    let continued: Vec<(f64, f64)> =
        b[3..].iter().map(|batch| original.update(batch)).map(|s| (s.critic_loss, s.actor_loss)).collect();

    // A fresh agent with another seed: everything that matters must come from the checkpoint
    // (weights, targets, Adam moments and step, the RSVG(0) noise stream, the update counter).
    let mut resumed = agent_with(99, 8, true, twin);
    let state = resumed.load_checkpoint(&ckpt).unwrap();
    assert_eq!((state.updates, resumed.updates), (3, 3));
    assert_eq!(state.run, run);
    let replayed: Vec<(f64, f64)> =
        b[3..].iter().map(|batch| resumed.update(batch)).map(|s| (s.critic_loss, s.actor_loss)).collect();
    assert_eq!(continued, replayed);
    assert_eq!(original.snapshot(1).tensors, resumed.snapshot(1).tensors);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn bad_checkpoints_are_refused_and_half_written_ones_never_loaded() {
    let dir = temp_dir("badckpt");
    let a = agent(1, 8);
    let ckpt = a.save_checkpoint(&dir, &RunState::default()).unwrap();
    // Another architecture.
    let mut other = agent(1, 6);
    let err = other.load_checkpoint(&ckpt).unwrap_err().to_string();
    assert!(err.contains("different agent config"), "{err}");
    assert!(err.contains("actor.hidden: saved 8, this run 6") && err.contains("critic.hidden"), "{err}");
    // A checkpoint written before a config field existed (here `skip`) resumes with its default.
    let plain = agent_with(1, 8, false, false).save_checkpoint(&dir.join("plain"), &RunState::default()).unwrap();
    let older = dir.join("ckpt-0000000041");
    std::fs::create_dir_all(&older).unwrap();
    std::fs::copy(plain.join("weights.safetensors"), older.join("weights.safetensors")).unwrap();
    let mut state: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(plain.join("state.json")).unwrap()).unwrap();
    for net in ["actor", "critic"] {
        assert!(state["agent"][net].as_object_mut().unwrap().remove("skip").is_some());
    }
    std::fs::write(older.join("state.json"), state.to_string()).unwrap();
    agent_with(1, 8, false, false).load_checkpoint(&older).unwrap();
    let err = agent(1, 8).load_checkpoint(&older).unwrap_err().to_string();
    assert!(err.contains("actor.skip: saved false, this run true"), "{err}");
    std::fs::remove_dir_all(&older).unwrap();
    std::fs::remove_dir_all(dir.join("plain")).unwrap();
    // A corrupted state file.
    let broken = dir.join("ckpt-0000000042");
    std::fs::create_dir_all(&broken).unwrap();
    std::fs::write(broken.join("state.json"), "{not json").unwrap();
    let mut b = agent(1, 8);
    let err = b.load_checkpoint(&broken).unwrap_err().to_string();
    assert!(err.contains("malformed"), "{err}");
    // A truncated weights file.
    let cut = dir.join("ckpt-0000000043");
    std::fs::create_dir_all(&cut).unwrap();
    std::fs::copy(ckpt.join("state.json"), cut.join("state.json")).unwrap();
    let weights = std::fs::read(ckpt.join("weights.safetensors")).unwrap();
    std::fs::write(cut.join("weights.safetensors"), &weights[..weights.len() / 2]).unwrap();
    let err = b.load_checkpoint(&cut).unwrap_err().to_string();
    assert!(err.contains("weights.safetensors"), "{err}");
    // Weights of a diverged run (a NaN in the actor's core; found by the checkpoint fuzz target): refused
    // with the tensor named, not loaded into an agent whose policy cannot be built.
    let nan = dir.join("ckpt-0000000044");
    std::fs::create_dir_all(&nan).unwrap();
    std::fs::copy(ckpt.join("state.json"), nan.join("state.json")).unwrap();
    let mut tensors = tch::Tensor::read_safetensors(ckpt.join("weights.safetensors")).unwrap();
    let (name, t) = tensors.iter_mut().find(|(n, _)| n.ends_with("core.weight_ih_l0")).unwrap();
    let name = name.clone();
    let _ = t.get(0).get(0).fill_(f64::NAN);
    tch::Tensor::write_safetensors(&tensors, nan.join("weights.safetensors")).unwrap();
    let err = b.load_checkpoint(&nan).unwrap_err().to_string();
    assert!(err.contains(&name) && err.contains("not finite"), "{err}");
    std::fs::remove_dir_all(&nan).unwrap();
    // A half-written checkpoint (still named .tmp) is never picked.
    std::fs::remove_dir_all(&broken).unwrap();
    std::fs::remove_dir_all(&cut).unwrap();
    let tmp = dir.join("ckpt-0000000099.tmp");
    std::fs::create_dir_all(&tmp).unwrap();
    std::fs::write(tmp.join("state.json"), "{}").unwrap();
    assert_eq!(checkpoint::latest(&dir), Some(ckpt.clone()));
    checkpoint::prune(&dir, 1).unwrap();
    assert!(!tmp.exists());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_short_embedded_run_trains_writes_its_run_folder_and_resumes() {
    let dir = temp_dir("train");
    let run = r#"
[run]
batch_episodes = 2
publish_every_updates = 20
eval_every_env_steps = 600
eval_episodes = 3
checkpoint_every_env_steps = 600
keep_checkpoints = 2
[embedded]
env_steps = 1200
actors = 2
warmup_episodes = 2
updates_per_env_step = 0.25
"#;
    let config = TrainConfig::parse(&format!("{}{run}", tests::TINY_PENDULUM_AGENT)).unwrap();
    let first = cli::train::train(&config, &dir, false, Device::Cpu).unwrap();
    assert!(first.env_steps >= 1200);
    assert!(first.updates >= 250, "updates: {}", first.updates);
    for f in ["config.toml", "metrics.jsonl", "eval.csv", "learning_curve.png"] {
        assert!(dir.join(f).is_file(), "run folder lacks {f}");
    }
    tensorboard_reads_what_the_run_recorded(&dir);
    let png = std::fs::read(dir.join("learning_curve.png")).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    let eval = std::fs::read_to_string(dir.join("eval.csv")).unwrap();
    assert_eq!(eval.lines().count(), 3, "header and two evaluations:\n{eval}");
    let metrics = std::fs::read_to_string(dir.join("metrics.jsonl")).unwrap();
    let records: Vec<serde_json::Value> = metrics.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    let updates: Vec<&serde_json::Value> = records.iter().filter(|v| v["kind"] == "update").collect();
    assert!(!updates.is_empty(), "metrics.jsonl holds no update record");
    for u in &updates {
        for field in ["critic_loss", "critic_grad_norm", "actor_grad_norm"] {
            let v = u[field].as_f64().unwrap_or_else(|| panic!("update record without a number in {field}: {u}"));
            assert!(v.is_finite() && v >= 0.0, "{field} = {v} in {u}");
        }
        assert_eq!(u["lr_factor"].as_f64(), Some(1.0), "no lr_decay in this config: {u}");
        // One critic in this config: the second critic's norm is written, as null.
        assert!(u.get("critic2_grad_norm").is_some_and(|v| v.is_null()), "critic2_grad_norm in {u}");
    }
    assert!(updates.iter().any(|u| u["critic_grad_norm"].as_f64().unwrap() > 0.0), "every critic gradient was zero");
    let episodes: Vec<&serde_json::Value> = records.iter().filter(|v| v["kind"] == "episode").collect();
    let actors: std::collections::BTreeSet<u64> = episodes.iter().map(|e| e["actor_id"].as_u64().unwrap()).collect();
    assert_eq!(actors.len(), 2, "both actor threads contributed");
    assert!(episodes.iter().any(|e| e["policy_version"].as_u64().unwrap() > 1), "actors picked up new snapshots");
    let ckpts = checkpoint::list(&dir.join("checkpoints"));
    assert_eq!(ckpts.len(), 2);
    // At each evaluation, where the time went: the parts within the wall-clock, updating the largest of
    // them at this replay ratio; the summary's split is the last one's or later.
    let times: Vec<&serde_json::Value> = records.iter().filter(|v| v["kind"] == "time").collect();
    assert_eq!(times.len(), 2, "one time record per evaluation");
    for t in &times {
        let part = |k: &str| t["split"][k].as_f64().unwrap_or_else(|| panic!("no {k} in {t}"));
        let parts = ["updating_s", "waiting_for_episodes_s", "evaluating_s", "checkpointing_s"].map(part);
        assert!(parts.iter().all(|p| *p >= 0.0) && parts.iter().sum::<f64>() <= t["wall_s"].as_f64().unwrap(), "{t}");
        assert!(parts[0] > 0.0, "{t}");
    }
    assert!(
        first.time.updating_s >= times[1]["split"]["updating_s"].as_f64().unwrap()
            && first.time.updating_s < first.seconds
    );

    // The trained policy differs from a fresh one with the same seed.
    let spec = tasks::make(config.task.as_ref().unwrap()).unwrap().spec().clone();
    let fresh = Agent::new(config.agent.clone(), &spec, config.run.seed, Device::Cpu).unwrap();
    let mut trained = Agent::new(config.agent.clone(), &spec, config.run.seed, Device::Cpu).unwrap();
    trained.load_checkpoint(ckpts.last().unwrap()).unwrap();
    assert_ne!(fresh.snapshot(0).tensors, trained.snapshot(0).tensors);

    // Starting again without --resume is refused; with it, the run continues where it stopped.
    let again = cli::train::train(&config, &dir, false, Device::Cpu).unwrap_err().to_string();
    assert!(again.contains("--resume"), "{again}");
    let longer = config.with_overrides(&["embedded.env_steps=1600".into()]).unwrap();
    let second = cli::train::train(&longer, &dir, true, Device::Cpu).unwrap();
    assert!(second.env_steps >= 1600 && second.updates > first.updates, "{first:?} then {second:?}");
    let eval = std::fs::read_to_string(dir.join("eval.csv")).unwrap();
    assert_eq!(eval.lines().count(), 4, "the resumed run appends its evaluation:\n{eval}");

    // `hippo time` counts both processes: the resumed one's clock starts again at zero, and its
    // evaluation comes after the whole of the first process's time.
    let records = learner::metrics::read_time_records(&dir.join("metrics.jsonl")).unwrap();
    assert_eq!(records.len(), 3);
    assert!(records[0].process.is_some() && records[0].process == records[1].process);
    assert_ne!(records[1].process, records[2].process, "each process marks its time records");
    let timed = cli::timing::read_run(&dir).unwrap();
    assert_eq!(timed.len(), 3);
    assert!((timed[2].wall_s - (records[1].wall_s + records[2].wall_s)).abs() < 1e-9, "{timed:?}");
    let out = std::process::Command::new(tests::binary("cli", "hippo"))
        .args(["time", "--min-return", "-1e9", "--csv"])
        .args([&dir.join("time.csv"), &dir])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let first_eval = &timed[0].eval;
    let expected = format!("first met at {} env steps, {} updates", first_eval.env_steps, first_eval.updates);
    assert!(stdout.contains(&expected), "{stdout}");
    let csv = std::fs::read_to_string(dir.join("time.csv")).unwrap();
    assert_eq!(csv.lines().count(), 4, "{csv}");
    // A bar held at more evaluations in a row than the run has is never met; a hold of 0 is refused.
    let time_held = |hold: &str| {
        std::process::Command::new(tests::binary("cli", "hippo"))
            .args(["time", "--min-return", "-1e9", "--hold", hold])
            .arg(&dir)
            .output()
            .unwrap()
    };
    let held = time_held("4");
    let stdout = String::from_utf8_lossy(&held.stdout);
    assert!(stdout.contains("held at 4 evaluations in a row): not met at any of the 3 evaluations"), "{stdout}");
    let zero = time_held("0");
    assert!(!zero.status.success() && String::from_utf8_lossy(&zero.stderr).contains("--hold"));

    // `hippo eval --all-checkpoints --csv` evaluates each kept checkpoint into eval.csv's layout, which
    // `hippo plot` reads; an unknown checkpoint is refused by name.
    let hippo = tests::binary("cli", "hippo");
    let csv = dir.join("all.csv");
    let per_episode = dir.join("episodes.csv");
    let out = std::process::Command::new(&hippo)
        .args(["eval", "--all-checkpoints", "--episodes", "2", "--csv"])
        .args([&csv, &dir])
        .arg("--episodes-csv")
        .arg(&per_episode)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let rows = learner::eval::read_csv(&csv).unwrap();
    let ckpts = checkpoint::list(&dir.join("checkpoints"));
    assert_eq!(rows.len(), ckpts.len());
    assert!(rows.windows(2).all(|w| w[0].env_steps < w[1].env_steps && w[1].env_steps <= second.env_steps));
    assert!(rows.iter().all(|r| r.episodes == 2 && r.return_mean.is_finite()));
    // --episodes-csv: the newest checkpoint's episodes, one row each, whose returns average to its row.
    let text = std::fs::read_to_string(&per_episode).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), 3, "{text}");
    assert_eq!(lines[0], learner::reports::EPISODES_CSV_HEADER);
    let returns: Vec<f64> = lines[1..].iter().map(|l| l.split(',').nth(3).unwrap().parse().unwrap()).collect();
    let newest = rows.last().unwrap().return_mean;
    assert!((returns.iter().sum::<f64>() / 2.0 - newest).abs() < 1e-9, "{returns:?} against {newest}");
    let name = ckpts[0].file_name().unwrap();
    let one = std::process::Command::new(&hippo)
        .args(["eval", "--episodes", "2", "--checkpoint"])
        .args([name, dir.as_os_str()])
        .output()
        .unwrap();
    assert!(one.status.success(), "{}", String::from_utf8_lossy(&one.stderr));
    assert!(String::from_utf8_lossy(&one.stdout).contains(&format!("at {} env steps", rows[0].env_steps)));
    let bad =
        std::process::Command::new(&hippo).args(["eval", "--checkpoint", "ckpt-nope"]).arg(&dir).output().unwrap();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("ckpt-nope"), "{}", String::from_utf8_lossy(&bad.stderr));
    let png = dir.join("all.png");
    let plot = std::process::Command::new(&hippo)
        .arg("plot")
        .arg(format!("all={}", csv.display()))
        .arg("--out")
        .arg(&png)
        .output()
        .unwrap();
    assert!(plot.status.success(), "{}", String::from_utf8_lossy(&plot.stderr));
    assert_eq!(&std::fs::read(&png).unwrap()[..8], b"\x89PNG\r\n\x1a\n");
    // A reader that has gone away (`hippo plot ... | head -c0`) ends hippo as it ends other tools: by
    // SIGPIPE, not by a panic in `println!`.
    let mut gone = std::process::Command::new(&hippo)
        .arg("plot")
        .arg(format!("all={}", csv.display()))
        .arg("--out")
        .arg(&png)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    drop(gone.stdout.take());
    let gone = gone.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&gone.stderr);
    assert!(!err.contains("panicked"), "{err}");
    assert_eq!(std::os::unix::process::ExitStatusExt::signal(&gone.status), Some(libc::SIGPIPE), "{err}");
    // The attempt bars and the trajectories are the water maze's: a pendulum file is refused by name.
    let bars = std::process::Command::new(&hippo)
        .arg("plot-attempts")
        .arg(format!("pendulum={}", csv.display()))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&bars.stderr);
    assert!(!bars.status.success() && err.contains("all.csv") && err.contains("water-maze"), "{err}");
    let paths = std::process::Command::new(&hippo).arg("plot-trajectories").arg(&csv).output().unwrap();
    let err = String::from_utf8_lossy(&paths.stderr);
    assert!(!paths.status.success() && err.contains("not a trajectories CSV"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn hippo_train_stopped_by_sigterm_evaluates_checkpoints_and_exits_cleanly() {
    let dir = temp_dir("sigterm");
    let config = dir.join("config.toml");
    let run = "[run]\nbatch_episodes = 2\neval_every_env_steps = 100000000\neval_episodes = 2\n\
               checkpoint_every_env_steps = 100000000\n[embedded]\nenv_steps = 100000000\nwarmup_episodes = 2\n\
               updates_per_env_step = 0.05\n";
    std::fs::write(&config, format!("{}{run}", tests::TINY_PENDULUM_AGENT)).unwrap();
    let run_dir = dir.join("run");
    let mut child = std::process::Command::new(tests::binary("cli", "hippo"))
        .arg("train")
        .arg("--config")
        .arg(&config)
        .arg("--run-dir")
        .arg(&run_dir)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    // The run folder's config is written after the signal thread has started; give it a moment to listen.
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(120);
    while !run_dir.join("config.toml").is_file() {
        assert!(std::time::Instant::now() < deadline, "the run did not start");
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    std::thread::sleep(std::time::Duration::from_secs(1));
    let kill = std::process::Command::new("kill").args(["-TERM", &child.id().to_string()]).status().unwrap();
    assert!(kill.success());
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        if std::time::Instant::now() > deadline {
            child.kill().unwrap();
            panic!("hippo train did not stop within 120 s of SIGTERM");
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    };
    let mut stdout = String::new();
    std::io::Read::read_to_string(&mut child.stdout.take().unwrap(), &mut stdout).unwrap();
    assert!(status.success(), "{status}: {stdout}");
    assert!(stdout.contains("trained"), "{stdout}");
    // Long before its budget it evaluated once and wrote a checkpoint that --resume continues from.
    let evals = learner::eval::read_csv(&run_dir.join("eval.csv")).unwrap();
    assert_eq!(evals.len(), 1);
    assert!(evals[0].env_steps > 0 && evals[0].env_steps < 100_000_000);
    assert!(checkpoint::latest(&run_dir.join("checkpoints")).is_some());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn every_checked_in_preset_is_a_valid_config() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs");
    let mut seen = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "toml") {
            let config = TrainConfig::load(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            tasks::make(config.task.as_ref().unwrap()).unwrap();
            seen += 1;
        }
    }
    assert!(seen >= 8, "only {seen} presets found in {}", dir.display());
}

/// TensorBoard's own reader (the `tensorboard` package from PyPI, which checks every record's CRC32C)
/// reads the run's event file: the scalar tags the trainer writes are there, and the evaluation returns
/// are eval.csv's.
fn tensorboard_reads_what_the_run_recorded(dir: &std::path::Path) {
    let events: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| p.file_name().is_some_and(|n| n.to_string_lossy().starts_with("events.out.tfevents.")))
        .collect();
    assert_eq!(events.len(), 1, "one event file in {}: {events:?}", dir.display());
    let script = r#"
import json, sys
from tensorboard.backend.event_processing import event_accumulator as ea
acc = ea.EventAccumulator(sys.argv[1], size_guidance={ea.SCALARS: 0})
acc.Reload()
tags = acc.Tags()["scalars"]
print(json.dumps({"tags": tags, "eval": [[s.step, s.value] for s in acc.Scalars("eval/return_mean")]}))
"#;
    let out = std::process::Command::new(std::env::var("PYTHON").unwrap_or_else(|_| "python3".into()))
        .args(["-c", script])
        .arg(&events[0])
        .env("PYTHONPATH", tests::python_package("tensorboard==2.20.0"))
        .output()
        .expect("python3 runs");
    assert!(out.status.success(), "tensorboard's reader failed: {}", String::from_utf8_lossy(&out.stderr));
    let read: serde_json::Value = serde_json::from_slice(&out.stdout).expect("the reader prints JSON");
    let tags: Vec<&str> = read["tags"].as_array().unwrap().iter().filter_map(|t| t.as_str()).collect();
    for tag in ["losses/critic", "losses/actor", "losses/q_mean", "charts/episode_return", "eval/return_mean"] {
        assert!(tags.contains(&tag), "tensorboard reads no {tag} in {tags:?}");
    }
    let csv = learner::eval::read_csv(&dir.join("eval.csv")).unwrap();
    let evals = read["eval"].as_array().unwrap();
    assert_eq!(evals.len(), csv.len(), "eval/return_mean {evals:?} against eval.csv's {} rows", csv.len());
    for (e, row) in evals.iter().zip(&csv) {
        assert_eq!(e[0].as_u64(), Some(row.env_steps));
        let v = e[1].as_f64().unwrap();
        assert!(
            (v - row.return_mean).abs() <= 1e-4 * row.return_mean.abs().max(1.0),
            "{v} against {}",
            row.return_mean
        );
    }
}

/// Flips one byte of `file`, at `at` (counted from the end where negative).
fn flip(file: &std::path::Path, at: i64) {
    let mut bytes = std::fs::read(file).unwrap();
    let i = if at < 0 { bytes.len() as i64 + at } else { at } as usize;
    bytes[i] ^= 0x40;
    std::fs::write(file, bytes).unwrap();
}

/// Where the first tensor whose name starts with `prefix` lies in a safetensors file.
fn tensor_offset(file: &std::path::Path, prefix: &str) -> i64 {
    let bytes = std::fs::read(file).unwrap();
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    let (_, t) = header.as_object().unwrap().iter().find(|(k, _)| k.starts_with(prefix)).unwrap();
    (8 + n as u64 + t["data_offsets"][0].as_u64().unwrap()) as i64 + 2
}

#[test]
fn a_damaged_newest_checkpoint_is_set_aside_and_the_run_resumes_from_the_one_before() {
    let dir = temp_dir("damaged-ckpt");
    let run = r#"
[run]
batch_episodes = 2
eval_every_env_steps = 900
eval_episodes = 1
checkpoint_every_env_steps = 300
keep_checkpoints = 3
[embedded]
env_steps = 900
actors = 1
warmup_episodes = 1
updates_per_env_step = 0.05
"#;
    let config = TrainConfig::parse(&format!("{}{run}", tests::TINY_PENDULUM_AGENT)).unwrap();
    cli::train::train(&config, &dir, false, Device::Cpu).unwrap();
    let ckpts = checkpoint::list(&dir.join("checkpoints"));
    assert_eq!(ckpts.len(), 3);
    let name = |p: &std::path::Path| p.file_name().unwrap().to_string_lossy().into_owned();
    let (second, newest) = (name(&ckpts[1]), name(&ckpts[2]));
    let weights = ckpts[2].join("weights.safetensors");
    // Each of the newest checkpoint's files in turn: the weights, the optimiser's moments (in the same
    // file), the counters and RNG states, and the embedded trainer's replay buffer.
    let damage: [(&str, &str, i64); 4] = [
        ("weights", "weights.safetensors", tensor_offset(&weights, "actor.")),
        ("optimiser state", "weights.safetensors", tensor_offset(&weights, "opt_critic.")),
        ("RNG and run state", "state.json", -3),
        ("replay buffer", "replay.bin", -9),
    ];
    for (what, file, at) in damage {
        let copy = temp_dir(&format!("damaged-ckpt-{}", what.replace(' ', "-")));
        let out = std::process::Command::new("cp").arg("-a").arg(dir.join(".")).arg(&copy).status().unwrap();
        assert!(out.success());
        let ckpt_dir = copy.join("checkpoints");
        flip(&ckpt_dir.join(&newest).join(file), at);
        let mut agent = Agent::new(
            config.agent.clone(),
            &tasks::make(config.task.as_ref().unwrap()).unwrap().spec().clone(),
            0,
            Device::Cpu,
        )
        .unwrap();
        let err = agent.load_checkpoint(&ckpt_dir.join(&newest)).unwrap_err().to_string();
        assert!(err.contains(file) && err.contains(&newest), "{what}: {err}");
        assert_eq!(checkpoint::newest_sound(&ckpt_dir).map(|p| name(&p)), Some(second.clone()), "{what}");
        assert!(ckpt_dir.join(format!("{newest}{}", checkpoint::DAMAGED)).is_dir(), "{what}: set aside");
        assert!(!ckpt_dir.join(&newest).exists(), "{what}");
        std::fs::remove_dir_all(&copy).unwrap();
    }
    // The embedded trainer resumes past a damaged replay buffer from the second checkpoint, and trains
    // the last 300 steps again.
    flip(&ckpts[2].join("replay.bin"), -9);
    let again = cli::train::train(&config, &dir, true, Device::Cpu).unwrap();
    assert!(again.env_steps >= 900);
    let ckpt_dir = dir.join("checkpoints");
    assert!(ckpt_dir.join(format!("{newest}{}", checkpoint::DAMAGED)).is_dir());
    let sound: Vec<String> = checkpoint::list(&ckpt_dir).iter().map(|p| name(p)).collect();
    assert!(sound.contains(&second) && sound.len() >= 2, "{sound:?}");
    std::fs::remove_dir_all(&dir).unwrap();
}
