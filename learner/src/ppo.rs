//! PPO-clip as in mjrl (algorithms §8), and the \[PROPOSAL\] SOIL/DAPG-PPO variant with a demo
//! log-likelihood term.

use rand::Rng;
use serde::{Deserialize, Serialize};
use soil_nn::{Adam, GaussianPolicy};
use std::time::Instant;

use crate::gauss::{cpi_surrogate, mean_kl, Samples, Snapshot};
use crate::policy_state::PolicyState;

/// PPO constants (mjrl `ppo_clip.py` defaults, §8).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PpoConfig {
    /// Clip ε (0.2).
    pub clip: f64,
    /// Epochs per update (10).
    pub epochs: usize,
    /// Policy minibatch (64); `floor(N/64)` minibatches per epoch, drawn with replacement.
    pub batch_size: usize,
    /// Adam learning rate (3e-4), persistent across updates.
    pub lr: f64,
    /// \[PROPOSAL\] demo minibatch drawn alongside each policy minibatch (64).
    pub demo_batch_size: usize,
}

impl Default for PpoConfig {
    fn default() -> Self {
        Self {
            clip: 0.2,
            epochs: 10,
            batch_size: 64,
            lr: 3e-4,
            demo_batch_size: 64,
        }
    }
}

/// What one PPO update logs (§7.2: `t_opt` instead of alpha/delta/time_vpg/time_npg).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PpoStats {
    /// mean KL(old‖new) on the policy samples after the clamped write.
    pub kl_dist: f64,
    /// CPI surrogate after minus before.
    pub surr_improvement: f64,
    /// Clipped surrogate `mean[min(LR·Â, clip(LR)·Â)]` on all policy samples after the update
    /// (before it, LR = 1 and it equals mean(Â)).
    pub clipped_surr_improvement: f64,
    /// Seconds in the optimisation epochs.
    pub t_opt: f64,
    /// Adam steps taken.
    pub steps: usize,
}

/// The demo term of the \[PROPOSAL\] SOIL-PPO loss: samples and their weight
/// `λ0·λ1^k·(M/N)` on `mean_demo-mb[log π(a′|s)]`.
#[derive(Clone, Copy, Debug)]
pub struct PpoDemo<'a> {
    /// Demo pairs.
    pub samples: Samples<'a>,
    /// λ0·λ1^k·(M/N).
    pub weight: f64,
}

/// `min(LR·Â, clip(LR, 1−ε, 1+ε)·Â)`.
#[inline]
pub fn clipped_objective(lr: f64, adv: f64, eps: f64) -> f64 {
    (lr * adv).min(lr.clamp(1.0 - eps, 1.0 + eps) * adv)
}

/// mean over samples of [`clipped_objective`] with `LR = exp(log π_new − log π_old)`.
pub fn clipped_surrogate(old: &Snapshot, new: &Snapshot, adv: &[f64], eps: f64) -> f64 {
    if adv.is_empty() {
        return 0.0;
    }
    let s: f64 = old
        .log_lik
        .iter()
        .zip(&new.log_lik)
        .zip(adv)
        .map(|((lo, ln), &a)| clipped_objective((ln - lo).exp(), a, eps))
        .sum();
    s / adv.len() as f64
}

/// One PPO update (§8): `epochs × floor(N/B)` Adam steps on
/// `−mean_mb[min(LR·Â, clip(LR)·Â)]` (minus the demo term if given), θ_old frozen, ℓ not
/// clamped during the epochs; then θ is written with the clamp. `adam` persists across updates.
pub fn ppo_update<R: Rng + ?Sized>(
    policy: &mut GaussianPolicy,
    adam: &mut Adam,
    pol: Samples<'_>,
    adv_hat: &[f64],
    demo: Option<PpoDemo<'_>>,
    cfg: &PpoConfig,
    rng: &mut R,
) -> PpoStats {
    let (n_dim, m) = (policy.obs_dim(), policy.act_dim());
    let n = pol.len(m);
    assert_eq!(adv_hat.len(), n, "one advantage per sample");
    let old = Snapshot::take(policy, pol);

    // Working copy without the ℓ clamp (§1.6: PPO's inner epochs do not clamp).
    let mut work = PolicyState::of(policy)
        .with_min_log_std(f64::MIN)
        .build()
        .expect("a valid policy rebuilds");
    let mut theta = work.params().to_vec();
    let mut grad = vec![0.0; theta.len()];

    let bsz = cfg.batch_size.max(1);
    let steps_per_epoch = n / bsz;
    let demo = demo.filter(|d| d.samples.len(m) > 0 && d.weight != 0.0);
    // One buffer for the policy minibatch (rows 0..B) followed by the demo minibatch (rows
    // B..B+B_d), so that one forward/backward pass gives the whole gradient.
    let dbsz = if demo.is_some() {
        cfg.demo_batch_size.max(1)
    } else {
        0
    };
    let rows = bsz + dbsz;
    let (mut xb, mut ab, mut wb, mut llb) = (
        vec![0.0; rows * n_dim],
        vec![0.0; rows * m],
        vec![0.0; rows],
        vec![0.0; bsz],
    );
    if let Some(d) = demo {
        wb[bsz..].fill(-d.weight / dbsz as f64); // [PROPOSAL] −λ0·λ1^k·(M/N)·mean_demo-mb[log π(a′|s)]
    }
    let mut idx = vec![0usize; bsz];

    let t = Instant::now();
    let mut steps = 0;
    for _ in 0..cfg.epochs {
        for _ in 0..steps_per_epoch {
            for (r, slot) in idx.iter_mut().enumerate() {
                let i = rng.random_range(0..n);
                *slot = i;
                xb[r * n_dim..(r + 1) * n_dim]
                    .copy_from_slice(&pol.obs[i * n_dim..(i + 1) * n_dim]);
                ab[r * m..(r + 1) * m].copy_from_slice(&pol.actions[i * m..(i + 1) * m]);
            }
            if let Some(d) = demo {
                let md = d.samples.len(m);
                for r in bsz..rows {
                    let j = rng.random_range(0..md);
                    xb[r * n_dim..(r + 1) * n_dim]
                        .copy_from_slice(&d.samples.obs[j * n_dim..(j + 1) * n_dim]);
                    ab[r * m..(r + 1) * m].copy_from_slice(&d.samples.actions[j * m..(j + 1) * m]);
                }
            }
            // d/dθ of −(1/B) Σ min(LR·Â, clip(LR)·Â): −(1/B) Â·LR·∇log π where the unclipped
            // term is the minimum (the clipped one is constant in θ outside [1−ε, 1+ε]).
            work.log_likelihood_into(&xb[..bsz * n_dim], &ab[..bsz * m], &mut llb);
            for r in 0..bsz {
                let i = idx[r];
                let lr = (llb[r] - old.log_lik[i]).exp();
                let a = adv_hat[i];
                let unclipped = lr * a <= lr.clamp(1.0 - cfg.clip, 1.0 + cfg.clip) * a;
                wb[r] = if unclipped { -a * lr / bsz as f64 } else { 0.0 };
            }
            grad.fill(0.0);
            work.accumulate_grad_log_likelihood(&xb, &ab, &wb, &mut grad);
            adam.step(&mut theta, &grad);
            work.set_params(&theta);
            steps += 1;
        }
    }
    let t_opt = t.elapsed().as_secs_f64();

    policy.set_params(&theta); // the clamp happens once, here (§1.6)
    let new = Snapshot::take(policy, pol);
    PpoStats {
        kl_dist: mean_kl(&old, &new),
        surr_improvement: cpi_surrogate(&old, &new, adv_hat) - cpi_surrogate(&old, &old, adv_hat),
        clipped_surr_improvement: clipped_surrogate(&old, &new, adv_hat, cfg.clip)
            - clipped_surrogate(&old, &old, adv_hat, cfg.clip),
        t_opt,
        steps,
    }
}
