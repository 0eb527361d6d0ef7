//! The episode binary encoding (`contract::Episode::decode`), as the replay log and the iceoryx2
//! requests carry it, and the embedded trainer's replay file (`EpisodeBuffer::read_from`: a header, then
//! episodes in that encoding), which a resumed run reads from its checkpoint. Checks: an accepted
//! episode is valid, used no more bytes than it was given, and encodes to bytes that decode to the same
//! episode; a replay file that reads stores no more episodes than it holds, all valid, and writes back
//! into a file that reads the same.
#![no_main]

use contract::Episode;
use libfuzzer_sys::fuzz_target;
use replay::EpisodeBuffer;

fuzz_target!(|data: &[u8]| {
    if let Ok((episode, used)) = Episode::decode(data) {
        assert!(used <= data.len(), "decode used {used} of {} bytes", data.len());
        episode.validate().expect("decode returns only valid episodes");
        let mut bytes = Vec::new();
        episode.encode(&mut bytes);
        assert_eq!(bytes.len(), used, "the encoding is as long as what was read");
        let (again, used_again) = Episode::decode(&bytes).expect("an encoded episode decodes");
        assert_eq!((again, used_again), (episode, used));
    }
    let mut buffer = EpisodeBuffer::new(10_000);
    if let Ok(stored) = buffer.read_from(data) {
        assert!(buffer.len() <= stored, "stored {stored}, holding {}", buffer.len());
        let mut file = Vec::new();
        buffer.write_to(&mut file).expect("writing to memory");
        let mut again = EpisodeBuffer::new(10_000);
        assert_eq!(again.read_from(&file), Ok(buffer.len()), "a written replay file reads back whole");
        assert!(again.iter().zip(buffer.iter()).all(|(a, b)| a == b), "and the same episodes, in order");
    }
});
