//! What one update logs (algorithms §7.2).

use serde::{Deserialize, Serialize};

/// What one update logs: the mjrl keys of §7.2 the learner knows (`time_sampling` and `eval_*`
/// are the caller's), plus the demo weight and k. NPG-only keys are `None` under PPO and
/// `t_opt` is `None` under NPG.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct UpdateMetrics {
    /// 0-based index of this update.
    pub iteration: u64,
    /// Mean undiscounted return of the batch's (stochastic) paths.
    pub stoc_pol_mean: f64,
    /// Their population std.
    pub stoc_pol_std: f64,
    /// Their maximum.
    pub stoc_pol_max: f64,
    /// Their minimum.
    pub stoc_pol_min: f64,
    /// Percentage of successful paths (same number as `success_rate`).
    pub rollout_success: f64,
    /// NPG step α.
    pub alpha: Option<f64>,
    /// NPG δ.
    pub delta: Option<f64>,
    /// Seconds for the vanilla gradient.
    pub time_vpg: Option<f64>,
    /// Seconds for FVP + CG.
    pub time_npg: Option<f64>,
    /// Seconds in PPO's epochs.
    pub t_opt: Option<f64>,
    /// mean KL(old‖new) on the policy samples.
    pub kl_dist: f64,
    /// CPI surrogate after − before.
    pub surr_improvement: f64,
    /// `0.9·prev + 0.1·stoc_pol_mean`, initialised to the first mean return.
    pub running_score: f64,
    /// Percentage of successful paths.
    pub success_rate: f64,
    /// N.
    pub num_samples: usize,
    /// Seconds for the baseline fit.
    #[serde(rename = "time_VF")]
    pub time_vf: f64,
    /// VF error before the fit.
    #[serde(rename = "VF_error_before")]
    pub vf_error_before: f64,
    /// VF error after the fit.
    #[serde(rename = "VF_error_after")]
    pub vf_error_after: f64,
    /// λ0·λ1^k used (0 when no demo term).
    pub demo_weight: f64,
    /// The k of `demo_weight` (the counter before this update's increment).
    pub k: u64,
    /// M (0 when no demo term).
    pub num_demo_samples: usize,
    /// CG iterations run (NPG).
    pub cg_iters: Option<usize>,
    /// The TRPO line search's halvings of the accepted step (None: NPG, or no step taken).
    pub backtracks: Option<usize>,
    /// The demo term's share of the natural step (Fisher norm; None without a demo term).
    pub demo_share: Option<f64>,
    /// Seconds for conversion, features, baseline predictions, returns, GAE, normalisation.
    pub time_advantages: f64,
    /// Seconds for the whole update.
    pub time_update: f64,
    /// Mean over the action dimensions of the policy's log σ after the update: how much the
    /// stochastic rollouts explore around the deterministic evaluation. Old rows lack it.
    #[serde(default)]
    pub policy_log_std: f64,
}

impl UpdateMetrics {
    /// Zero every wall-clock field (to compare runs for determinism).
    pub fn without_timings(mut self) -> Self {
        for t in [&mut self.time_vpg, &mut self.time_npg, &mut self.t_opt]
            .into_iter()
            .flatten()
        {
            *t = 0.0;
        }
        self.time_vf = 0.0;
        self.time_advantages = 0.0;
        self.time_update = 0.0;
        self
    }
}
