//! How demonstrations enter the policy gradient: mjrl's DAPG weighting (algorithms §6.1), used
//! unchanged for SOIL with inverse-model labels a′ in place of the demo actions (§9.4).

use serde::{Deserialize, Serialize};
use soil_protocol::demos::DemoSet;

use crate::returns::mean_std;
use crate::LearnerError;

/// Demonstration state–action pairs for the augmented gradient. DAPG: the true demo actions;
/// SOIL: the inverse model's labels a′ (§9.3). The learner does not care which.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct DemoPairs {
    /// M × n, row-major.
    pub obs: Vec<f64>,
    /// M × m, row-major.
    pub actions: Vec<f64>,
}

impl DemoPairs {
    /// All (s_t, a_t) of a demo set with actions (DAPG, M = total steps, e.g. 6 729 for door).
    pub fn from_demo_set(demos: &DemoSet) -> Result<Self, LearnerError> {
        let mut pairs = DemoPairs::default();
        for (i, ep) in demos.episodes.iter().enumerate() {
            let a = ep
                .actions
                .as_ref()
                .ok_or(LearnerError::DemosWithoutActions { episode: i })?;
            pairs.obs.extend_from_slice(&ep.observations);
            pairs.actions.extend_from_slice(a);
        }
        pairs.check(demos.header.obs_dim, demos.header.act_dim)?;
        Ok(pairs)
    }

    /// Number of pairs M (for action dimension `act_dim`).
    pub fn len(&self, act_dim: usize) -> usize {
        self.actions.len() / act_dim.max(1)
    }

    /// Whether there are no pairs.
    pub fn is_empty(&self) -> bool {
        self.actions.is_empty()
    }

    /// Check the shapes (M × n and M × m) and that every value is finite; returns M.
    pub fn check(&self, obs_dim: usize, act_dim: usize) -> Result<usize, LearnerError> {
        let m_pairs = self.obs.len() / obs_dim.max(1);
        if self.obs.len() != m_pairs * obs_dim || self.actions.len() != m_pairs * act_dim {
            return Err(LearnerError::DemoShape {
                obs_len: self.obs.len(),
                act_len: self.actions.len(),
                obs_dim,
                act_dim,
            });
        }
        if !self.obs.iter().chain(&self.actions).all(|x| x.is_finite()) {
            return Err(LearnerError::NonFiniteDemos);
        }
        Ok(m_pairs)
    }
}

/// Sample weights of the surrogate gradient `g = sample_coef · mean_{N+M}(w · ∇log π)` (§6.1).
#[derive(Clone, Debug, PartialEq)]
pub struct GradientWeights {
    /// w_i for the N policy samples.
    pub policy: Vec<f64>,
    /// The common w_j of every demo sample (`0.01·λ0·λ1^k`), or None in the plain branch.
    pub demo: Option<f64>,
    /// `(N + M)/N` (1 in the plain branch).
    pub sample_coef: f64,
    /// λ0·λ1^k used (0 in the plain branch).
    pub demo_weight: f64,
    /// The k used (the counter before this update's increment).
    pub k: u64,
}

/// The §6.1 weights. With demos (`num_demo` = Some(M)) and λ0 > 0:
/// `w_i = 0.01·Â_i/(std(Â) + 1e-8)`, `w_j = 0.01·λ0·λ1^k`, `sample_coef = (N+M)/N`, and `k` is
/// incremented after use. Otherwise the plain branch: `w_i = Â_i`, k unchanged.
pub fn gradient_weights(
    adv_hat: &[f64],
    num_demo: Option<usize>,
    lam0: f64,
    lam1: f64,
    k: &mut u64,
) -> GradientWeights {
    let n = adv_hat.len();
    match num_demo {
        Some(m) if lam0 > 0.0 => {
            let (_, std) = mean_std(adv_hat);
            let policy = adv_hat.iter().map(|a| 1e-2 * a / (std + 1e-8)).collect();
            let demo_weight = lam0 * lam1.powf(*k as f64);
            let used = *k;
            *k += 1;
            GradientWeights {
                policy,
                demo: Some(1e-2 * demo_weight),
                sample_coef: (n + m) as f64 / n as f64,
                demo_weight,
                k: used,
            }
        }
        _ => GradientWeights {
            policy: adv_hat.to_vec(),
            demo: None,
            sample_coef: 1.0,
            demo_weight: 0.0,
            k: *k,
        },
    }
}
