//! The fuzz targets of `fuzz/` in CI: `scripts/fuzz.sh ci` builds them with coverage instrumentation,
//! replays every committed input (the seeds, the minimised corpora and the regressions of crashes
//! found), then fuzzes each target for a few seconds. Any crash, panic, failed check, leak past the
//! memory limit or hang fails the test with the target's log.

use std::path::Path;
use std::process::Command;

#[test]
fn every_fuzz_target_runs_its_corpus_and_fuzzes_without_a_crash() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let seconds = std::env::var("HIPPO_FUZZ_SECONDS").unwrap_or_else(|_| "15".into());
    let out = Command::new(root.join("scripts/fuzz.sh")).args(["ci", &seconds]).current_dir(&root).output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    println!("{stdout}");
    assert!(out.status.success(), "scripts/fuzz.sh ci failed:\n{stdout}\n{stderr}");
    let lines: Vec<&str> = stdout.lines().filter(|l| l.ends_with("\tok")).collect();
    assert_eq!(lines.len(), 7, "one line per target:\n{stdout}");
    for line in lines {
        let inputs: u64 = line.split('\t').nth(1).and_then(|n| n.parse().ok()).unwrap_or(0);
        assert!(inputs > 100, "a target that ran only {inputs} inputs: {line}");
    }
}
