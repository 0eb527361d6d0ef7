//! The crates are siblings, not a tower: each role links what it needs and nothing of the others.
//! `cargo tree` reads the dependency graph from the workspace's own manifests and lock file.

use std::collections::BTreeSet;
use std::process::Command;

/// Every package `package` links in a normal (non-dev, non-build) build.
fn linked(package: &str) -> BTreeSet<String> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let out = Command::new(cargo)
        .args(["tree", "--offline", "--locked", "-e", "normal", "--prefix", "none", "-p", package])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("cargo tree runs");
    assert!(out.status.success(), "cargo tree -p {package}: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter_map(|l| l.split_whitespace().next())
        .map(str::to_owned)
        .collect()
}

fn assert_absent(package: &str, forbidden: &[&str]) {
    let deps = linked(package);
    assert!(deps.contains(package), "cargo tree -p {package} lists {deps:?}");
    let found: Vec<_> = forbidden.iter().filter(|f| deps.contains(**f)).collect();
    assert!(found.is_empty(), "{package} links {found:?}");
}

#[test]
fn the_actor_links_no_libtorch_and_no_replay_server() {
    assert_absent("actor", &["tch", "torch-sys", "replay", "learner", "cli"]);
}

#[test]
fn the_replay_server_links_no_mujoco_and_no_libtorch() {
    assert_absent("replay", &["mujoco-rs", "tasks", "policy", "tch", "torch-sys", "actor", "learner", "cli"]);
}

#[test]
fn the_learner_links_neither_the_actor_nor_the_replay_server() {
    assert_absent("learner", &["actor", "replay", "cli"]);
}

#[test]
fn the_embedded_front_door_links_no_replay_server() {
    // The embedded trainer's replay is `contract::EpisodeBuffer`; the server stays out of `hippo`.
    assert_absent("cli", &["replay", "actor"]);
}

#[test]
fn the_contract_links_no_engine_and_no_wire_format() {
    assert_absent("contract", &["mujoco-rs", "tch", "torch-sys", "prost", "tonic", "iceoryx2"]);
}

#[test]
fn the_python_package_links_no_libtorch_and_no_server() {
    // `pip install` builds it against MuJoCo alone; it reaches the service only as a client.
    assert_absent("hippo-python", &["tch", "torch-sys", "replay", "learner", "cli"]);
}

/// The `.rs` files at or under `path` (from the workspace root) that contain `needle`, as paths from the
/// workspace root.
fn sources_containing(path: &str, needle: &str) -> Vec<String> {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let mut found = Vec::new();
    let mut stack = vec![root.join(path)];
    while let Some(p) = stack.pop() {
        if p.is_dir() {
            stack.extend(
                std::fs::read_dir(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display())).map(|e| e.unwrap().path()),
            );
        } else if p.extension().is_some_and(|e| e == "rs") && std::fs::read_to_string(&p).unwrap().contains(needle) {
            found.push(p.strip_prefix(&root).unwrap().display().to_string());
        }
    }
    found.sort();
    found
}

#[test]
fn one_run_lifecycle_serves_both_modes() {
    // Saving and pruning checkpoints, resuming a run folder and the evaluation both modes record are
    // written once, in `learner::run`; the embedded trainer and the learner service each hold a `Run`.
    for (needle, home) in [
        ("save_checkpoint_with(", vec!["learner/src/checkpoint.rs", "learner/src/run.rs"]),
        ("checkpoint::prune(", vec!["learner/src/run.rs"]),
        ("record_eval(", vec!["learner/src/metrics.rs", "learner/src/run.rs"]),
    ] {
        let mut found = sources_containing("learner/src", needle);
        found.extend(sources_containing("cli/src/train.rs", needle));
        assert_eq!(found, home, "{needle} outside the run lifecycle");
    }
    assert_eq!(sources_containing("cli/src", "Run::open("), ["cli/src/train.rs"]);
    assert_eq!(sources_containing("learner/src/service.rs", "Run::open("), ["learner/src/service.rs"]);
}

#[test]
fn each_network_travels_with_its_target_and_optimiser() {
    // Only `learner::trained::Trained` builds an optimiser or moves a target network: the update and the
    // checkpoints see each network, its target and its Adam as one value, the twin critic as a second.
    for (needle, home) in [
        ("Adam::new(", vec!["learner/src/adam.rs", "learner/src/trained.rs"]),
        ("soft_update(", vec!["learner/src/adam.rs", "learner/src/trained.rs"]),
        ("TwinCritic", vec![]),
    ] {
        let found = sources_containing("learner/src", needle);
        assert_eq!(found, home, "{needle} outside learner/src/trained.rs");
    }
}

#[test]
fn the_evaluation_protocol_is_apart_from_hippo_eval_s_reports() {
    // learner::eval is what both modes record; the files only `hippo eval` writes are learner::reports'.
    for (needle, home) in [
        ("fn greedy_episodes(", "learner/src/eval.rs"),
        ("fn csv_row(", "learner/src/eval.rs"),
        ("fn watermaze_trajectories(", "learner/src/reports.rs"),
        ("fn steps_csv_rows(", "learner/src/reports.rs"),
        ("fn episode_scenes(", "learner/src/reports.rs"),
    ] {
        assert_eq!(sources_containing("learner/src", needle), [home], "{needle}");
    }
}

#[test]
fn the_front_doors_only_parse_and_dispatch() {
    // hippo-actor's main.rs holds the argument types' enum and one call per subcommand; the work is in
    // the subcommands' modules.
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let main = std::fs::read_to_string(root.join("actor/src/bin/hippo-actor/main.rs")).unwrap();
    let body = &main[main.find("fn main()").expect("fn main")..];
    assert!(body.lines().count() <= 15, "hippo-actor's main is {} lines:\n{body}", body.lines().count());
    for module in ["run", "demo", "trace", "bench", "select"] {
        assert!(main.contains(&format!("mod {module};")), "hippo-actor lacks its {module} module");
    }
}
