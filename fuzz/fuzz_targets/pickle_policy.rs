//! mjrl policy pickles (hand_dapg's `policies/<task>-v0.pickle`): the pickle VM with the legacy
//! torch storages, then soil's conversion into a Gaussian policy.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|bytes: &[u8]| {
    let _ = soil_pickle::torch_legacy::load_from_bytes(bytes, &soil_pickle::Limits::default());
    if let Ok(policy) = soil_deploy::data::policy_from_bytes(bytes, "fuzz.pickle") {
        // An accepted policy must act without panicking.
        let obs = vec![0.5; policy.obs_dim()];
        let mut act = vec![0.0; policy.act_dim()];
        policy.mean(&obs, &mut act);
    }
});
