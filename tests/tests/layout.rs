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

/// The longest a function outside tests may be, in lines, unless its doc comment says why it is longer
/// (a line that starts with "Long:").
const MAX_FUNCTION_LINES: usize = 105;

/// The functions of one Rust source longer than [`MAX_FUNCTION_LINES`] without a "Long:" reason, as
/// `(name, first line, lines)`. Everything from the first `#[cfg(test)]` on is a test module and is not
/// read. Comments, strings and character literals are skipped, so their braces do not count.
fn long_functions(text: &str) -> Vec<(String, usize, usize)> {
    let text = &text[..text.find("#[cfg(test)]").unwrap_or(text.len())];
    let source_lines: Vec<&str> = text.lines().collect();
    // What the scanner keeps: `(line, token)` for identifiers and the punctuation that shapes items.
    let mut tokens: Vec<(usize, String)> = Vec::new();
    let chars: Vec<char> = text.chars().collect();
    let (mut i, mut line) = (0, 1);
    while i < chars.len() {
        let c = chars[i];
        let next = chars.get(i + 1).copied();
        if c == '\n' {
            line += 1;
            i += 1;
        } else if c == '/' && next == Some('/') {
            while i < chars.len() && chars[i] != '\n' {
                i += 1;
            }
        } else if c == '/' && next == Some('*') {
            i += 2;
            while i + 1 < chars.len() && !(chars[i] == '*' && chars[i + 1] == '/') {
                line += usize::from(chars[i] == '\n');
                i += 1;
            }
            i += 2;
        } else if c == '"' || (c == 'r' && matches!(next, Some('"' | '#')) && raw_start(&chars[i..])) {
            // A string, plain or raw (r"..", r#".."#): skipped to its end.
            let hashes = if c == 'r' {
                i += 1;
                let h = chars[i..].iter().take_while(|&&h| h == '#').count();
                i += h;
                Some(h)
            } else {
                None
            };
            i += 1;
            while i < chars.len() {
                match (chars[i], hashes) {
                    ('\\', None) => i += 1,
                    ('"', None) => break,
                    ('"', Some(h)) if chars[i + 1..].iter().take(h).filter(|&&x| x == '#').count() == h => {
                        i += h;
                        break;
                    }
                    ('\n', _) => line += 1,
                    _ => {}
                }
                i += 1;
            }
            i += 1;
        } else if c == '\'' && (chars.get(i + 2) == Some(&'\'') || next == Some('\\')) {
            // A character literal ('{', '\n', '\u{7b}'); a lifetime has no closing quote.
            i += 1;
            while i < chars.len() && chars[i] != '\'' {
                i += if chars[i] == '\\' { 2 } else { 1 };
            }
            i += 1;
        } else if c.is_alphanumeric() || c == '_' {
            let start = i;
            while i < chars.len() && (chars[i].is_alphanumeric() || chars[i] == '_') {
                i += 1;
            }
            tokens.push((line, chars[start..i].iter().collect()));
        } else {
            if "{}()[];".contains(c) {
                tokens.push((line, c.to_string()));
            }
            i += 1;
        }
    }
    let mut long = Vec::new();
    for (k, (fn_line, token)) in tokens.iter().enumerate() {
        if token != "fn" {
            continue;
        }
        // `fn` in a function-pointer type (`fn(u8) -> u8`) names nothing.
        let Some((_, name)) = tokens.get(k + 1).filter(|(_, n)| n.chars().all(|c| c.is_alphanumeric() || c == '_'))
        else {
            continue;
        };
        // The body: the first `{` outside the signature's brackets (a `;` there first: no body).
        let (mut nesting, mut body) = (0i64, None);
        for (j, (_, t)) in tokens.iter().enumerate().skip(k + 2) {
            match t.as_str() {
                "(" | "[" => nesting += 1,
                ")" | "]" => nesting -= 1,
                ";" if nesting == 0 => break,
                "{" if nesting == 0 => {
                    body = Some(j);
                    break;
                }
                _ => {}
            }
        }
        let Some(open) = body else { continue };
        let mut depth = 0i64;
        let Some((end_line, _)) = tokens[open..].iter().find(|(_, t)| {
            depth += match t.as_str() {
                "{" => 1,
                "}" => -1,
                _ => 0,
            };
            depth == 0
        }) else {
            continue;
        };
        let lines = end_line - fn_line + 1;
        // Its doc comment: the comment lines right above it (attributes may sit between).
        let above = source_lines[..fn_line - 1]
            .iter()
            .rev()
            .take_while(|l| l.trim_start().starts_with("//") || l.trim_start().starts_with("#["));
        let reason =
            above.into_iter().any(|l| l.trim_start().trim_start_matches('/').trim_start().starts_with("Long:"));
        if lines > MAX_FUNCTION_LINES && !reason {
            long.push((name.clone(), *fn_line, lines));
        }
    }
    long
}

/// Whether `chars` (at an `r`) starts a raw string: `r"` or `r#..#"`.
fn raw_start(chars: &[char]) -> bool {
    let hashes = chars[1..].iter().take_while(|&&h| h == '#').count();
    chars.get(1 + hashes) == Some(&'"')
}

#[test]
fn the_length_check_sees_through_strings_comments_and_signatures() {
    let body = "    let x = 1;\n".repeat(MAX_FUNCTION_LINES);
    let long =
        format!("/// Doc.\npub fn long(a: [u8; 4]) -> Vec<u8> {{\n{body}}}\nfn short() {{ let s = \"}}}}\"; }}\n");
    assert_eq!(long_functions(&long), [("long".to_string(), 2, MAX_FUNCTION_LINES + 2)]);
    let braces = format!("fn f() {{\n    let c = '{{';\n    // }}\n    let s = r#\"}}\"#;\n{body}}}\n");
    assert_eq!(long_functions(&braces).len(), 1, "braces in literals and comments counted");
    let reasoned = format!("/// Long: one match over every message kind.\n#[inline]\nfn long() {{\n{body}}}\n");
    assert!(long_functions(&reasoned).is_empty());
    let declared = format!("trait T {{ fn f(&self); }}\nfn g(cb: fn(u8) -> u8) {{\n{body}}}\n");
    assert_eq!(long_functions(&declared), [("g".to_string(), 2, MAX_FUNCTION_LINES + 2)]);
    let tested = format!("fn a() {{}}\n#[cfg(test)]\nmod tests {{\n    fn long() {{\n{body}    }}\n}}\n");
    assert!(long_functions(&tested).is_empty());
}

#[test]
fn no_function_outside_tests_runs_past_about_a_hundred_lines() {
    // Every crate's sources (not its tests/ or benches, not build output): a function longer than
    // MAX_FUNCTION_LINES says in its doc comment why, on a line that starts with "Long:".
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let skip = ["target", ".deps", "tests", "benches", ".git", "node_modules"];
    let mut found = Vec::new();
    let mut stack = vec![root.clone()];
    while let Some(p) = stack.pop() {
        let name = p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        if p.is_dir() {
            if p != root && (skip.contains(&name.as_str()) || name.starts_with('.')) {
                continue;
            }
            stack.extend(std::fs::read_dir(&p).unwrap().map(|e| e.unwrap().path()));
        } else if name.ends_with(".rs") {
            let text = std::fs::read_to_string(&p).unwrap();
            for (f, line, lines) in long_functions(&text) {
                found.push(format!("{}:{line} fn {f}: {lines} lines", p.strip_prefix(&root).unwrap().display()));
            }
        }
    }
    assert!(
        found.is_empty(),
        "functions over {MAX_FUNCTION_LINES} lines with no \"Long:\" reason:\n{}",
        found.join("\n")
    );
}
