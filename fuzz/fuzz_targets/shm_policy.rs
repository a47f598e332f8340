//! A policy sample as actors take it out of shared memory: `PolicyHeader` bytes, then the
//! `[f64]` payload (θ and the transforms).
#![no_main]
use libfuzzer_sys::fuzz_target;
use soil_protocol::wire::{read_policy, PolicyHeader};

fuzz_target!(|bytes: &[u8]| {
    let Some((header, rest)) = soil_fuzz::split_header::<PolicyHeader>(bytes) else {
        return;
    };
    if let Ok(policy) = read_policy(&header, &soil_fuzz::f64s(rest)) {
        let obs = vec![0.5; policy.obs_dim()];
        let mut act = vec![0.0; policy.act_dim()];
        policy.mean(&obs, &mut act);
    }
});
