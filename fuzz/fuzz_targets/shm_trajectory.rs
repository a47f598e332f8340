//! A trajectory sample as the learner and the inverse trainer take it out of shared memory:
//! `TrajHeader` bytes, then the `[f32]` payload.
#![no_main]
use libfuzzer_sys::fuzz_target;
use soil_protocol::wire::{read_trajectory, Episode, TrajHeader};

fuzz_target!(|bytes: &[u8]| {
    let Some((header, rest)) = soil_fuzz::split_header::<TrajHeader>(bytes) else {
        return;
    };
    if let Ok(Episode::Done(t)) = read_trajectory(&header, &soil_fuzz::f32s(rest)) {
        assert!(
            t.validate().is_ok(),
            "read_trajectory accepted an invalid trajectory"
        );
        let _ = (t.total_reward(), t.goal_steps());
    }
});
