//! The Kubernetes manifests (`deploy/k8s`), checked offline by `deploy/k8s/check.py`: the base and every
//! overlay rendered with `kubectl kustomize` and validated strictly against the Kubernetes 1.32 schema
//! (the PyPI package kubernetes-validate, installed into target/ once), and every flag and variable the
//! containers pass held against the binaries' `--help`. A copy with a misspelt flag and a misspelt
//! variable must be refused, naming both. No cluster is needed, and none is used.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const VALIDATOR: &str = "kubernetes-validate==1.37.0";

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("workspace root").to_path_buf()
}

/// Runs the checker on `manifests` against the debug binaries.
fn check(manifests: &Path) -> Output {
    let bins = [("replay", "hippo-replay"), ("replay", "hippo-health"), ("learner", "hippo-learner"), ("cli", "hippo")]
        .map(|(package, bin)| tests::binary(package, bin));
    tests::binary("actor", "hippo-actor");
    let bin_dir = bins[0].parent().expect("the binaries' folder");
    Command::new(std::env::var("PYTHON").unwrap_or_else(|_| "python3".into()))
        .arg(repo_root().join("deploy/k8s/check.py"))
        .arg("--bin-dir")
        .arg(bin_dir)
        .arg("--manifests")
        .arg(manifests)
        .env("PYTHONPATH", tests::python_package(VALIDATOR))
        .output()
        .expect("python3 runs")
}

fn text(out: &Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr))
}

#[test]
fn the_manifests_validate_and_agree_with_the_binaries() {
    let out = check(&repo_root().join("deploy/k8s"));
    let said = text(&out);
    println!("{said}");
    assert!(out.status.success(), "deploy/k8s/check.py failed:\n{said}");
    assert!(said.contains("every resource valid"), "{said}");
    if !said.contains("NOT rendered") {
        for layout in ["base", "overlays/cluster", "overlays/cluster-gpu"] {
            assert!(said.contains(&format!("check: {layout}: 7 resources")), "{layout} missing:\n{said}");
        }
    }
}

#[test]
fn a_misspelt_flag_or_variable_is_refused_by_name() {
    let dir = tests::temp_dir("k8s-check");
    let copy = dir.join("k8s");
    let status = Command::new("cp").arg("-r").arg(repo_root().join("deploy/k8s")).arg(&copy).status().unwrap();
    assert!(status.success());
    let replay = copy.join("base/replay.yaml");
    let text_in = std::fs::read_to_string(&replay).unwrap();
    let broken =
        text_in.replace("--min-episodes=10", "--min-episode=10").replace("name: RUST_LOG", "name: HIPPO_RUST_LOG");
    assert_ne!(broken, text_in);
    std::fs::write(&replay, broken).unwrap();
    let out = check(&copy);
    let said = text(&out);
    assert!(!out.status.success(), "the broken copy passed:\n{said}");
    assert!(said.contains("has no flag --min-episode"), "{said}");
    assert!(said.contains("HIPPO_RUST_LOG: none of"), "{said}");
    std::fs::remove_dir_all(&dir).unwrap();
}
