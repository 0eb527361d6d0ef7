//! Writes the seed inputs of every fuzz target into `fuzz/corpus/<target>/seed-*` (or under
//! `$HIPPO_FUZZ_SEEDS`): valid examples of each format, made by the same code that writes them in the
//! product, so the fuzzer starts from inputs that reach past the first checks. `scripts/fuzz.sh seeds`
//! runs it; its output is committed. It is built with the targets, instrumented and linked with
//! libFuzzer's `main`, so it does its work in the fuzzer's initialisation and exits there.
#![no_main]
// The initialisation exits, so the rest of the generated LLVMFuzzerInitialize is unreachable.
#![allow(unreachable_code)]

use std::path::{Path, PathBuf};

use contract::Episode;
use learner::agent::{Agent, AgentConfig, Algorithm};
use learner::checkpoint::RunState;
use learner::nets::NetConfig;
use prost::Message;
use proto::v1;
use replay::EpisodeBuffer;
use replay::log::{Compaction, EpisodeLog};
use tasks::{TaskConfig, TaskName};

fn episode(actor_id: u64, seq: u64, steps: usize, obs_dim: usize, act_dim: usize, terminated: bool) -> Episode {
    let v = |n: usize, k: f32| (0..n).map(|i| ((i as f32) * k).sin()).collect::<Vec<_>>();
    Episode {
        actor_id,
        seq,
        policy_version: seq / 2,
        obs_dim,
        act_dim,
        observations: v((steps + 1) * obs_dim, 0.3),
        actions: v(steps * act_dim, 0.7),
        rewards: v(steps, 1.1),
        terminated,
        truncated: !terminated,
    }
}

fn episodes() -> Vec<Episode> {
    vec![episode(1, 0, 3, 2, 1, false), episode(2, 7, 5, 2, 1, true), episode(3, 1, 1, 2, 1, true)]
}

fn write(dir: &Path, name: &str, bytes: &[u8]) {
    std::fs::create_dir_all(dir).unwrap();
    std::fs::write(dir.join(format!("seed-{name}")), bytes).unwrap();
}

fn agent(core: &str, algorithm: Algorithm, spec: &tasks::TaskSpec) -> Agent {
    let core = serde_json::from_value(serde_json::Value::String(core.into())).unwrap();
    let nets = NetConfig { core, hidden: 8, obs_embed: 8, act_embed: 4, head: vec![16], ..NetConfig::default() };
    let nets = if spec.frame.is_some() {
        let conv = serde_json::from_str(r#"[{"channels": 4, "kernel": 5, "stride": 2}]"#).unwrap();
        NetConfig { conv, ..nets }
    } else {
        nets
    };
    let config = AgentConfig { algorithm, actor: nets.clone(), critic: nets, ..AgentConfig::default() };
    Agent::new(config, spec, 1, tch::Device::Cpu).unwrap()
}

libfuzzer_sys::fuzz_target!(
    init: {
        write_seeds();
        std::process::exit(0);
    },
    |_data: &[u8]| {}
);

fn write_seeds() {
    let corpus = PathBuf::from(std::env::var("HIPPO_FUZZ_SEEDS").unwrap_or_else(|_| "fuzz/corpus".into()));
    let scratch = hippo_fuzz::scratch("seeds");

    // The binary encoding, one episode and a replay file of all.
    let mut file_buffer = EpisodeBuffer::new(10_000);
    for (i, e) in episodes().iter().enumerate() {
        let mut bytes = Vec::new();
        e.encode(&mut bytes);
        write(&corpus.join("episode"), &format!("episode-{i}"), &bytes);
        write(&corpus.join("wire_episode"), &format!("episode-{i}"), &v1::Episode::from(e).encode_to_vec());
        file_buffer.insert(e.clone()).unwrap();
    }
    // Another shape (a replay buffer holds one).
    // Another shape (a replay buffer holds one), and no steps at all.
    for (name, e) in [("wide", episode(4, 2, 4, 5, 2, false)), ("empty", episode(5, 0, 0, 2, 1, true))] {
        let mut bytes = Vec::new();
        e.encode(&mut bytes);
        write(&corpus.join("episode"), name, &bytes);
        write(&corpus.join("wire_episode"), name, &v1::Episode::from(&e).encode_to_vec());
    }
    let mut file = Vec::new();
    file_buffer.write_to(&mut file).unwrap();
    write(&corpus.join("episode"), "replay-file", &file);

    // Logs as the server writes them: appends, a duplicate, and one compacted (its sequence marks).
    let log_dir = scratch.join("log");
    let mut buffer = EpisodeBuffer::new(12);
    let (mut log, _) = EpisodeLog::open(&log_dir, &mut buffer).unwrap();
    for e in episodes() {
        log.append(&e, true).unwrap();
        let _ = buffer.insert(e);
    }
    log.append(&episodes()[0], true).unwrap();
    drop(log);
    let bytes = std::fs::read(log_dir.join("episodes.log")).unwrap();
    write(&corpus.join("replay_log"), "appends", &[[1].as_slice(), &bytes].concat());
    write(&corpus.join("replay_log"), "appends-raw", &[[0].as_slice(), &bytes].concat());
    let (mut log, recovery) = EpisodeLog::open(&log_dir, &mut EpisodeBuffer::new(12)).unwrap();
    let mut live = EpisodeBuffer::new(12);
    live.insert(episodes()[1].clone()).unwrap();
    for _ in 0..(1 << 20) / 64 {
        log.append(&episodes()[0], false).unwrap();
    }
    assert_eq!(log.maybe_compact(&live, &recovery.next_seq).unwrap(), Compaction::Done);
    drop(log);
    let bytes = std::fs::read(log_dir.join("episodes.log")).unwrap();
    write(&corpus.join("replay_log"), "compacted", &[[1].as_slice(), &bytes].concat());

    // A checkpoint of the agent the checkpoint target loads into.
    let small = hippo_fuzz::small_agent(1);
    let ckpt = small.save_checkpoint(&scratch.join("checkpoints"), &RunState::default()).unwrap();
    let state = std::fs::read(ckpt.join("state.json")).unwrap();
    let weights = std::fs::read(ckpt.join("weights.safetensors")).unwrap();
    write(&corpus.join("checkpoint"), "small-rdpg", &hippo_fuzz::join(&[&state, &weights]));

    // Policy snapshots of every core, a feed-forward policy, a Gaussian one and a pixel one.
    let pendulum = hippo_fuzz::pendulum_spec();
    let pixels = tasks::make(&TaskConfig::new(TaskName::PixelPendulum)).unwrap().spec().clone();
    for (name, core, algorithm, spec) in [
        ("lstm", "lstm", Algorithm::Rdpg, &pendulum),
        ("gru", "gru", Algorithm::Rdpg, &pendulum),
        ("rnn", "rnn", Algorithm::Rdpg, &pendulum),
        ("feed-forward", "none", Algorithm::Ddpg, &pendulum),
        ("gaussian", "lstm", Algorithm::Rsvg0, &pendulum),
        ("pixels", "lstm", Algorithm::Rdpg, &pixels),
    ] {
        let snapshot = agent(core, algorithm, spec).snapshot(3);
        write(&corpus.join("snapshot"), name, &v1::PolicySnapshot::from(&snapshot).encode_to_vec());
    }

    // iceoryx2 requests that arrive together: good ones, one of several episodes, a duplicate, a wrong
    // token.
    let token = "fuzz-token";
    let all = episodes();
    let good: Vec<Vec<u8>> = all.iter().map(|e| net::ipc::encode_request(token, &[e])).collect();
    let several = net::ipc::encode_request(token, &all.iter().collect::<Vec<_>>());
    let wrong = net::ipc::encode_request("not-the-token", &[&all[0]]);
    let parts: Vec<&[u8]> =
        good.iter().map(Vec::as_slice).chain([several.as_slice(), good[0].as_slice(), wrong.as_slice()]).collect();
    write(&corpus.join("ipc_request"), "group", &hippo_fuzz::join(&parts));
    write(&corpus.join("ipc_request"), "one", &hippo_fuzz::join(&[&good[1]]));

    // The committed training configs, one with overrides, and replay settings files.
    let configs = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs");
    let mut names: Vec<_> = std::fs::read_dir(&configs).unwrap().map(|e| e.unwrap().path()).collect();
    names.sort();
    for path in names.iter().filter(|p| p.extension().is_some_and(|x| x == "toml")) {
        let stem = path.file_stem().unwrap().to_string_lossy();
        write(&corpus.join("config"), &stem, &std::fs::read(path).unwrap());
    }
    let pendulum_config = std::fs::read_to_string(configs.join("pendulum-rdpg.toml")).unwrap();
    let with_sets = format!("{pendulum_config}\n#--set\nrun.seed=3\nagent.actor.core=\"gru\"\nnoise.sigma=0.2\n");
    write(&corpus.join("config"), "overrides", with_sets.as_bytes());
    let replay_settings = "listen = \"127.0.0.1:50051\"\ndata_dir = \"replay-data\"\ncapacity_steps = 200000\n\
                           samples_per_insert = 8.0\nspi_tolerance = 64.0\nallow_unauthenticated = true\n";
    write(&corpus.join("config"), "replay-settings", replay_settings.as_bytes());
    std::fs::remove_dir_all(&scratch).unwrap();
    println!("seeds written under {}", corpus.display());
}
