//! soil's policy JSON (`policy.json`, `best_policy.json`, the converted experts), through the
//! loader every command uses.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|bytes: &[u8]| {
    if let Ok(policy) = soil_deploy::data::policy_from_bytes(bytes, "fuzz.json") {
        let obs = vec![0.5; policy.obs_dim()];
        let mut act = vec![0.0; policy.act_dim()];
        policy.mean(&obs, &mut act);
        // What soil writes back must read again.
        let again = soil_nn::GaussianPolicy::from_json_str(&policy.to_json_string());
        assert!(
            again.is_ok(),
            "a policy soil accepted does not read back: {again:?}"
        );
    }
});
