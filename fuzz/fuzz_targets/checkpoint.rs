//! A run's `checkpoint.bin` as `--resume` reads it: the outer format, then the learner's state,
//! a state-only baseline's, and the inverse trainer's (with its replay buffer) inside it.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|bytes: &[u8]| {
    let Ok(c) = soil_learner::checkpoint::Checkpoint::from_bytes(bytes, "checkpoint.bin") else {
        return;
    };
    let _ = soil_learner::Learner::from_bytes(&c.learner);
    if let Some(s) = &c.state_reward {
        let _ = soil_learner::state_reward::StateReward::from_bytes(s);
    }
    if let Some(inv) = &c.inverse {
        let _ = soil_inverse::InverseTrainer::from_bytes(inv);
    }
    if let Some(j) = &c.best_policy_json {
        let _ = soil_nn::GaussianPolicy::from_json_str(j);
    }
});
