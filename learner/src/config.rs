//! The learner's configuration: the update rule, hand_dapg's constants as defaults (§6.4),
//! the \[PROPOSAL\] keys of SOIL (§9.4), and the checks an update needs.

use serde::{Deserialize, Serialize};

use crate::baseline::BaselineConfig;
use crate::bc::BcConfig;
use crate::npg::NpgConfig;
use crate::ppo::PpoConfig;
use crate::LearnerError;

/// The policy update rule. Whether demonstrations enter it is decided per update by whether
/// [`crate::DemoPairs`] are passed and λ0 > 0 (§6.1).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Algorithm {
    /// Natural policy gradient (§5), with the DAPG/SOIL term when demos are given (§6.1, §9.4).
    #[default]
    Npg,
    /// PPO-clip (§8), with the \[PROPOSAL\] demo term when demos are given.
    Ppo,
}

/// Learner configuration; `Default` is hand_dapg's (§6.4) with DAPG's λ (`dapg.txt`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LearnerConfig {
    /// Update rule.
    pub algorithm: Algorithm,
    /// Discount γ (`rl_gamma` 0.995).
    pub gamma: f64,
    /// GAE λ (`rl_gae` 0.97).
    pub gae_lambda: f64,
    /// Policy hidden sizes (`policy_size` (32, 32)).
    pub policy_hidden: Vec<usize>,
    /// Initial ℓ (0, σ = 1).
    pub init_log_std: f64,
    /// ℓ clamp (−3).
    pub min_log_std: f64,
    /// λ0 (`lam_0`: 0.01 in dapg.txt).
    pub lam_0: f64,
    /// λ1 (`lam_1`: 0.95 in dapg.txt; SOIL \[PROPOSAL\] 0.99).
    pub lam_1: f64,
    /// Treat time-limit path ends as terminal, `b_T = 0` (mjrl under gym's TimeLimit, §2).
    /// Otherwise only paths the task ended are terminal and the others repeat `b_{T−1}` (§3.3).
    pub time_limit_terminal: bool,
    /// Episode success: strictly more than this many goal steps (25; pen 20).
    pub success_threshold: usize,
    /// Fit the baseline on a second thread while the policy update runs. The results are
    /// bit-identical to the serial order (the fit reads only the returns and features, and
    /// draws from its own RNG stream); only the wall-clock time changes. Off by default.
    pub parallel_value_fit: bool,
    /// NPG step (δ 0.05, CG 10 iterations, damping 1e-4).
    pub npg: NpgConfig,
    /// Value baseline ((128, 128), lr 1e-3, reg 1e-3, batch 64, 2 epochs).
    pub baseline: BaselineConfig,
    /// PPO (ε 0.2, 10 epochs, batch 64, lr 3e-4).
    pub ppo: PpoConfig,
    /// BC pre-training (5 epochs, batch 32, lr 1e-3).
    pub bc: BcConfig,
    /// The policy's input transform when no BC pre-training sets it (§9.4 option (a)).
    #[serde(skip_serializing_if = "InputTransform::is_identity")]
    pub input_transform: InputTransform,
    /// \[PROPOSAL\] (§9.4 option (b)): the first update (the first `bc_warm_rounds`), given
    /// demo pairs (SOIL: the pairs labelled by the inverse model fitted on the batches so far)
    /// runs BC on them in place of the
    /// policy step: §6.2 as DAPG's warm start (transforms, MSE steps), except that ℓ stays at
    /// `init_log_std`, since the labels' spread is the inverse model's, not the demonstrator's.
    /// That batch was sampled by the policy BC replaces, so no gradient step is taken on it; the
    /// baseline is fitted on it as usual. Off by default (Algorithm 1 has no BC).
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub bc_warm_start: bool,
    /// \[PROPOSAL\] How many first updates are warm starts when `bc_warm_start` (1). Each
    /// round clones the labels of an inverse model that has now also seen the rollouts of the
    /// previous round's clone, which come closer to the demo states than the initial policy's;
    /// NPG with the demo term takes over after the last round.
    #[serde(skip_serializing_if = "is_one")]
    pub bc_warm_rounds: u64,
}

fn is_one(n: &u64) -> bool {
    *n == 1
}

/// The keys a serialized [`LearnerConfig`] leaves out at their default (so that the saved
/// configs of runs made before the key existed still match), with that default as TOML reads.
pub const OMITTED_AT_DEFAULT: &[(&str, &str)] = &[
    ("input_transform", "identity"),
    ("bc_warm_start", "false"),
    ("bc_warm_rounds", "1"),
    ("npg.step", "npg"),
    ("npg.fisher_precision", "f64"),
];

/// Where the policy's fixed input transform (§1.3) comes from when BC does not set it.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum InputTransform {
    /// in_shift 0, in_scale 1 (NPG from scratch; the SOIL default).
    #[default]
    Identity,
    /// \[PROPOSAL\] (§9.4 (a)): per-dimension mean and std of the demonstration states, a
    /// state-only statistic; stds floored at [`DEMO_STATE_STD_FLOOR`].
    DemoStates,
}

impl InputTransform {
    pub(crate) fn is_identity(&self) -> bool {
        *self == InputTransform::Identity
    }
}

/// Floor of the demo-state stds used as in_scale: near-constant dimensions would otherwise
/// multiply small departures from the demos by up to 1e8 (the same floor as the inverse
/// model's input standardisation, §9.2).
pub const DEMO_STATE_STD_FLOOR: f64 = 1e-3;

impl Default for LearnerConfig {
    fn default() -> Self {
        Self {
            algorithm: Algorithm::Npg,
            gamma: 0.995,
            gae_lambda: 0.97,
            policy_hidden: vec![32, 32],
            init_log_std: 0.0,
            min_log_std: -3.0,
            lam_0: 0.01,
            lam_1: 0.95,
            time_limit_terminal: true,
            success_threshold: 25,
            parallel_value_fit: false,
            npg: NpgConfig::default(),
            baseline: BaselineConfig::default(),
            ppo: PpoConfig::default(),
            bc: BcConfig::default(),
            input_transform: InputTransform::Identity,
            bc_warm_start: false,
            bc_warm_rounds: 1,
        }
    }
}

impl LearnerConfig {
    /// Reject settings the update cannot run with.
    pub fn validate(&self) -> Result<(), LearnerError> {
        let bad = |m: &str| Err(LearnerError::Config(m.to_string()));
        if self.policy_hidden.contains(&0) || self.baseline.hidden.contains(&0) {
            return bad("hidden layer sizes must be positive");
        }
        if !(0.0..=1.0).contains(&self.gamma) || !(0.0..=1.0).contains(&self.gae_lambda) {
            return bad("gamma and gae_lambda must lie in [0, 1]");
        }
        if self.npg.delta.is_nan()
            || self.npg.delta <= 0.0
            || self.npg.damping.is_nan()
            || self.npg.damping < 0.0
        {
            return bad("npg.delta must be positive and npg.damping non-negative");
        }
        if self.bc_warm_rounds == 0 {
            return bad("bc_warm_rounds must be at least 1 (bc_warm_start = false turns it off)");
        }
        if self.npg.fvp_shards == 0 {
            return bad("npg.fvp_shards must be at least 1");
        }
        if self.baseline.batch_size == 0
            || self.ppo.batch_size == 0
            || self.ppo.demo_batch_size == 0
            || self.bc.batch_size == 0
        {
            return bad("batch sizes must be positive");
        }
        if !self.min_log_std.is_finite()
            || !self.init_log_std.is_finite()
            || !self.lam_0.is_finite()
            || !self.lam_1.is_finite()
        {
            return bad("min_log_std, init_log_std, lam_0 and lam_1 must be finite");
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn omitted_at_default_lists_each_key_the_default_config_leaves_out() {
        let all: toml::Table =
            toml::from_str(&toml::to_string(&LearnerConfig::default()).unwrap()).unwrap();
        for (key, value) in OMITTED_AT_DEFAULT {
            assert!(
                !all.contains_key(*key),
                "{key} is serialized at its default"
            );
            let set: toml::Table = toml::from_str(&format!(
                "{key} = {}",
                if *value == "false" || value.parse::<f64>().is_ok() {
                    value.to_string()
                } else {
                    format!("{value:?}")
                }
            ))
            .unwrap();
            let parsed: LearnerConfig = set.try_into().unwrap();
            assert_eq!(
                parsed,
                LearnerConfig::default(),
                "{key} = {value} is not the default"
            );
        }
    }
}
