//! The natural policy gradient step of mjrl's NPG/DAPG (algorithms §5), with the DAPG/SOIL
//! sample weights of §6.1 / §9.4 (see [`crate::demo_term`]).

use serde::{Deserialize, Serialize};
use soil_nn::{FisherOperator, GaussianPolicy};
use std::time::Instant;

use crate::cg;
use crate::demo_term::GradientWeights;
use crate::gauss::{cpi_surrogate, mean_kl, Samples, Snapshot};

/// NPG constants (hand_dapg, §5.3–5.4 / §6.4).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NpgConfig {
    /// Normalised step size δ (`rl_step_size` 0.05).
    pub delta: f64,
    /// CG iterations (`FIM_invert_args['iters']` 10).
    pub cg_iters: usize,
    /// Damping β of `F + βI` (1e-4).
    pub damping: f64,
    /// Absolute CG tolerance on rᵀr (1e-10).
    pub cg_tol: f64,
}

impl Default for NpgConfig {
    fn default() -> Self {
        Self {
            delta: 0.05,
            cg_iters: 10,
            damping: 1e-4,
            cg_tol: 1e-10,
        }
    }
}

/// What one NPG step logs (§5.5).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NpgStats {
    /// α = sqrt(|δ/(gᵀx + 1e-20)|).
    pub alpha: f64,
    /// δ.
    pub delta: f64,
    /// mean KL(old‖new) on the policy samples after the clamped update.
    pub kl_dist: f64,
    /// CPI surrogate (policy samples, Â) after minus before.
    pub surr_improvement: f64,
    /// Seconds for the vanilla gradient.
    pub time_vpg: f64,
    /// Seconds for the Fisher setup and CG.
    pub time_npg: f64,
    /// CG iterations run.
    pub cg_iters: usize,
}

/// Vanilla gradient of the CPI surrogate at θ_old (§5.1, §6.1): the policy and demo samples are
/// concatenated, `g = sample_coef · (1/(N+M)) Σ_{N+M} w ∇θ log π(a|s)`, i.e.
/// `(1/N)[Σ_pol w_i ∇log π_i + Σ_demo w_j ∇log π_j]`. Demo samples enter only when
/// `weights.demo` is set.
pub fn vanilla_gradient(
    policy: &GaussianPolicy,
    pol: Samples<'_>,
    weights: &GradientWeights,
    demo: Option<Samples<'_>>,
) -> Vec<f64> {
    let m = policy.act_dim();
    let n = pol.len(m);
    assert_eq!(weights.policy.len(), n, "one weight per policy sample");
    let mut g = vec![0.0; policy.num_params()];
    policy.accumulate_grad_log_likelihood(pol.obs, pol.actions, &weights.policy, &mut g);
    add_demo_term_and_scale(policy, n, weights, demo, &mut g);
    g
}

/// The rest of [`vanilla_gradient`] once `g` holds the policy samples' sum: adds the demo
/// samples' term (when `weights.demo` is set) and applies `sample_coef / (N + M)`.
fn add_demo_term_and_scale(
    policy: &GaussianPolicy,
    n: usize,
    weights: &GradientWeights,
    demo: Option<Samples<'_>>,
    g: &mut [f64],
) {
    let mut total = n;
    if let (Some(w_demo), Some(d)) = (weights.demo, demo) {
        let md = d.len(policy.act_dim());
        policy.accumulate_grad_log_likelihood(d.obs, d.actions, &vec![w_demo; md], g);
        total += md;
    }
    let scale = weights.sample_coef / total as f64;
    g.iter_mut().for_each(|x| *x *= scale);
}

/// `out = (F + βI) v` (§5.2): the analytic Fisher on the operator's samples plus damping β on
/// every component (ℓ included).
pub fn damped_fvp(fisher: &mut FisherOperator<'_>, beta: f64, v: &[f64], out: &mut [f64]) {
    fisher.apply(v, out);
    for (o, vi) in out.iter_mut().zip(v) {
        *o += beta * vi;
    }
}

/// x ≈ (F + βI)⁻¹ g by CG (§5.3), F the analytic Fisher (§5.2) on `obs` (policy samples only).
/// Returns x and the iterations run.
pub fn natural_direction(
    policy: &GaussianPolicy,
    obs: &[f64],
    g: &[f64],
    cfg: &NpgConfig,
) -> (Vec<f64>, usize) {
    let mut fisher = policy.fisher(obs);
    cg::solve(
        |v, out| damped_fvp(&mut fisher, cfg.damping, v, out),
        g,
        cfg.cg_iters,
        cfg.cg_tol,
    )
}

/// One NPG/DAPG/SOIL step (§5.4): g from `weights` (§6.1), x by CG on the policy samples,
/// `α = sqrt(|δ/(gᵀx + 1e-20)|)`, `θ ← θ + αx`, clamp ℓ (no line search). `adv_hat` is the
/// policy-only Â used for the surrogate log.
pub fn npg_step(
    policy: &mut GaussianPolicy,
    pol: Samples<'_>,
    adv_hat: &[f64],
    weights: &GradientWeights,
    demo: Option<Samples<'_>>,
    cfg: &NpgConfig,
) -> NpgStats {
    let m = policy.act_dim();
    let n = pol.len(m);
    assert_eq!(weights.policy.len(), n, "one weight per policy sample");

    // One forward pass at θ_old serves the old-policy log, g and F (the Fisher operator caches
    // it); the numbers are those of `vanilla_gradient` and `natural_direction`.
    let t = Instant::now();
    let mut fisher = policy.fisher(pol.obs);
    let mut old = Snapshot::default();
    old.means.resize(n * m, 0.0);
    fisher.means_into(&mut old.means);
    old.fill_from_means(policy.log_std(), pol.actions);
    let surr_before = cpi_surrogate(&old, &old, adv_hat);
    let mut g = vec![0.0; policy.num_params()];
    fisher.accumulate_grad_log_likelihood(pol.actions, &weights.policy, &mut g);
    add_demo_term_and_scale(policy, n, weights, demo, &mut g);
    let time_vpg = t.elapsed().as_secs_f64();

    let t = Instant::now();
    let (x, cg_iters) = cg::solve(
        |v, out| damped_fvp(&mut fisher, cfg.damping, v, out),
        &g,
        cfg.cg_iters,
        cfg.cg_tol,
    );
    drop(fisher);
    let alpha = (cfg.delta / (cg::dot(&g, &x) + 1e-20)).abs().sqrt();
    let time_npg = t.elapsed().as_secs_f64();

    let theta: Vec<f64> = policy
        .params()
        .iter()
        .zip(&x)
        .map(|(p, xi)| p + alpha * xi)
        .collect();
    policy.set_params(&theta); // clamps ℓ ≥ min_log_std (§1.6)

    let new = Snapshot::take(policy, pol);
    NpgStats {
        alpha,
        delta: cfg.delta,
        kl_dist: mean_kl(&old, &new),
        surr_improvement: cpi_surrogate(&old, &new, adv_hat) - surr_before,
        time_vpg,
        time_npg,
        cg_iters,
    }
}
