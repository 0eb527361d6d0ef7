//! Checkpoint loading (`Agent::load_checkpoint`): the input is split (`hippo_fuzz::split`) into
//! `state.json` and `weights.safetensors`, written into a checkpoint folder, and loaded into a small
//! RDPG agent built with the config its seed checkpoints were saved with. Checks: loading answers with
//! a result, never a panic; a checkpoint that loads leaves an agent whose policy snapshot builds and
//! steps.
#![no_main]

use std::cell::RefCell;
use std::path::PathBuf;
use std::sync::LazyLock;

use learner::agent::Agent;
use libfuzzer_sys::fuzz_target;

static DIR: LazyLock<PathBuf> = LazyLock::new(|| hippo_fuzz::scratch("checkpoint").join("ckpt-0000000001"));

thread_local! {
    static AGENT: RefCell<Agent> = RefCell::new(hippo_fuzz::small_agent(1));
}

fuzz_target!(|data: &[u8]| {
    let parts = hippo_fuzz::split(data);
    let (state, weights) = (parts.first().copied().unwrap_or_default(), parts.get(1).copied().unwrap_or_default());
    let dir = &*DIR;
    std::fs::create_dir_all(dir).expect("creating the checkpoint folder");
    std::fs::write(dir.join("state.json"), state).expect("writing state.json");
    std::fs::write(dir.join("weights.safetensors"), weights).expect("writing the weights");
    AGENT.with_borrow_mut(|agent| {
        if agent.load_checkpoint(dir).is_ok() {
            let snapshot = agent.snapshot(1);
            let mut policy = policy::Policy::from_snapshot(&snapshot).expect("a loaded agent's snapshot builds");
            let mut state = policy.initial_state();
            let mut out = vec![0.0; snapshot.arch.out_dim()];
            policy
                .step(&mut state, &vec![0.0; snapshot.arch.obs_dim], &vec![0.0; snapshot.arch.act_dim], &mut out)
                .expect("and steps");
        }
    });
});
