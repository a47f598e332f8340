//! The inverse trainer's checkpoint (`inverse.bin`; config, replay buffer, ensemble, Adam,
//! normaliser, RNGs). Its last 8 bytes are a checksum: the target re-seals each mutated body,
//! so that the decoder behind the check is what gets fuzzed (a plain corruption is caught by
//! the checksum, which the regression tests cover).
#![no_main]
use libfuzzer_sys::fuzz_target;
use soil_inverse::{checkpoint::checksum, InverseTrainer};

fuzz_target!(|bytes: &[u8]| {
    let _ = InverseTrainer::from_bytes(bytes);
    if bytes.len() >= 8 {
        let body = &bytes[..bytes.len() - 8];
        let mut sealed = body.to_vec();
        sealed.extend_from_slice(&checksum(body).to_le_bytes());
        if let Ok(t) = InverseTrainer::from_bytes(&sealed) {
            // What a restored trainer writes reads back to itself. Not the input's bytes: one
            // state has several accepted spellings (the config's JSON text, formats 1 and 2).
            let out = t.to_bytes();
            let again = InverseTrainer::from_bytes(&out).expect("a written checkpoint reads back");
            assert_eq!(again.to_bytes(), out, "checkpoint does not round-trip");
        }
    }
});
