//! Every committed learning-curve figure is drawn from committed CSVs by `scripts/figures.sh` (what
//! `./hippo figures` runs): redrawn into a temporary folder, each one is there and is a PNG. (The
//! reacher's and gripper's frame strips, and the water-maze trajectories whose paths are not committed as
//! CSV, need checkpoints and are not among them.)

use std::path::{Path, PathBuf};

fn pngs(dir: &Path, prefix: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).unwrap().filter_map(Result::ok) {
        let path = entry.path();
        if path.is_dir() {
            out.extend(pngs(&path, prefix));
        } else if path.extension().is_some_and(|e| e == "png") {
            out.push(path.strip_prefix(prefix).unwrap().to_path_buf());
        }
    }
    out.sort();
    out
}

#[test]
fn every_committed_curve_is_redrawn_from_the_committed_csvs() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let results = root.join("results");
    let out = tests::temp_dir("figures");
    let hippo = tests::binary("cli", "hippo");
    let status = std::process::Command::new(root.join("scripts/figures.sh"))
        .arg(&hippo)
        .arg(&out)
        .stdout(std::process::Stdio::null())
        .status()
        .expect("scripts/figures.sh runs");
    assert!(status.success(), "scripts/figures.sh failed");
    let committed: Vec<PathBuf> = pngs(&results, &results)
        .into_iter()
        .filter(|p| {
            let name = p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
            // Trajectories are redrawn where their paths are committed as CSV; frame strips never.
            let redrawable = results.join(p).with_extension("csv").is_file();
            (redrawable || !name.starts_with("trajectories-")) && !name.starts_with("frames-")
        })
        .collect();
    let drawn = pngs(&out, &out);
    assert_eq!(committed, drawn, "committed curves against those scripts/figures.sh draws");
    for p in &drawn {
        let bytes = std::fs::read(out.join(p)).unwrap();
        assert!(bytes.starts_with(b"\x89PNG\r\n\x1a\n"), "{} is not a PNG", p.display());
    }
    std::fs::remove_dir_all(&out).unwrap();
}
