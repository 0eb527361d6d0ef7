//! An episode as gRPC `Insert` carries it: protobuf bytes (`hippo.v1.Episode`) decoded by prost and
//! converted into `contract::Episode`, then validated as the replay server does before storing it.
//! Checks: a valid episode converts back to the same wire message and survives the binary encoding.
#![no_main]

use contract::Episode;
use libfuzzer_sys::fuzz_target;
use prost::Message;
use proto::v1;

fuzz_target!(|data: &[u8]| {
    let Ok(wire) = v1::Episode::decode(data) else { return };
    let episode = Episode::from(wire.clone());
    if episode.validate().is_err() {
        return;
    }
    let back = v1::Episode::from(&episode);
    assert_eq!(Episode::from(back), episode, "wire -> episode -> wire -> episode is the identity");
    let mut bytes = Vec::new();
    episode.encode(&mut bytes);
    let (again, used) = Episode::decode(&bytes).expect("a valid episode survives the binary encoding");
    assert_eq!((again, used), (episode, bytes.len()));
});
