//! The learner's own state (the `learner` field of a checkpoint) on its own, so that mutations
//! reach its decoder without first having to keep the outer checkpoint valid.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|bytes: &[u8]| {
    let _ = soil_learner::Learner::from_bytes(bytes);
});
