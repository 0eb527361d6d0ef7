//! A policy snapshot as `WatchPolicy` delivers it to the actors: protobuf bytes
//! (`hippo.v1.PolicySnapshot`) decoded by prost, converted into `contract::PolicySnapshot` and made
//! runnable by `policy::Policy::from_snapshot`, which checks every tensor against the architecture.
//! Checks: a snapshot that builds steps a batch of two episodes with output of the right size, and
//! converts back to the same wire message.
#![no_main]

use contract::PolicySnapshot;
use libfuzzer_sys::fuzz_target;
use prost::Message;
use proto::v1;

fuzz_target!(|data: &[u8]| {
    let Ok(wire) = v1::PolicySnapshot::decode(data) else { return };
    let Ok(snapshot) = PolicySnapshot::try_from(wire) else { return };
    let Ok(mut policy) = policy::Policy::from_snapshot(&snapshot) else { return };
    let a = &snapshot.arch;
    let mut state = policy.initial_states(2);
    let mut out = vec![0.0; 2 * a.out_dim()];
    policy
        .step_batch(&mut state, &vec![0.1; 2 * a.obs_dim], &vec![0.0; 2 * a.act_dim], &mut out)
        .expect("a built policy steps");
    // Compared as bytes: a NaN weight is not equal to itself.
    let bytes = v1::PolicySnapshot::from(&snapshot).encode_to_vec();
    let again = PolicySnapshot::try_from(v1::PolicySnapshot::decode(&bytes[..]).expect("decodes")).expect("converts");
    assert_eq!(v1::PolicySnapshot::from(&again).encode_to_vec(), bytes, "converts back to the same message");
});
