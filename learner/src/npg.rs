//! The natural policy gradient step of mjrl's NPG/DAPG (algorithms §5), with the DAPG/SOIL
//! sample weights of §6.1 / §9.4 (see [`crate::demo_term`]).

use serde::{Deserialize, Serialize};
use soil_nn::{FisherOperator, GaussianPolicy};
use std::time::Instant;

use crate::cg;
use crate::demo_term::GradientWeights;
use crate::fisher::ShardedFisher;
use crate::gauss::{cpi_surrogate, mean_kl, Samples, Snapshot};

/// How θ moves along the natural direction x = (F + βI)⁻¹g.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StepRule {
    /// mjrl's normalised step θ + sqrt(δ/gᵀx)·x, no line search (§5.4; hand_dapg, default).
    #[default]
    Npg,
    /// The SOIL lineage's default (`soil-lineage.md` §1): x scaled to ½sᵀFs = `max_kl`, then
    /// up to `backtracks` halvings until the surrogate improves by more than `accept_ratio` ×
    /// its linear prediction and the realised KL is within `kl_tolerance` × `max_kl`; else no
    /// step. The surrogate is the one whose gradient g is: the policy samples' likelihood
    /// ratios weighted by w_i plus the demo samples' log-likelihoods weighted by w_d (§6.1), so
    /// a step the demo term asks for counts as an improvement.
    Trpo,
}

impl StepRule {
    fn is_npg(&self) -> bool {
        *self == StepRule::Npg
    }
}

/// The precision of the Fisher-vector products inside CG (issue 18). CG itself, g, the step
/// and every logged number stay in f64.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FisherPrecision {
    /// f64 products (default; the numerics of every run made before the key existed).
    #[default]
    F64,
    /// f32 products (`soil_nn::FisherOperatorF32`), summed in f64 per chunk of rows: mjrl's
    /// torch step is f32 throughout. F v is within 2·10⁻⁵ of the f64 products, relative
    /// (`nn/tests/policy.rs`).
    F32,
}

impl FisherPrecision {
    fn is_f64(&self) -> bool {
        *self == FisherPrecision::F64
    }
}

/// NPG constants (hand_dapg, §5.3–5.4 / §6.4) and the TRPO-style alternative.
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
    /// The step rule (default npg). The keys below apply to `trpo` only.
    #[serde(skip_serializing_if = "StepRule::is_npg")]
    pub step: StepRule,
    /// TRPO: ½sᵀFs of the full step (the lineage's 0.01).
    #[serde(skip_serializing_if = "is_default_max_kl")]
    pub max_kl: f64,
    /// TRPO: halvings tried (10).
    #[serde(skip_serializing_if = "is_default_backtracks")]
    pub backtracks: usize,
    /// TRPO: accepted improvement / linear prediction (0.1).
    #[serde(skip_serializing_if = "is_default_accept_ratio")]
    pub accept_ratio: f64,
    /// TRPO: accepted realised KL / max_kl (1.5).
    #[serde(skip_serializing_if = "is_default_kl_tolerance")]
    pub kl_tolerance: f64,
    /// Log `demo_share` with a demo term: one more CG solve (10 Fisher-vector products), on a
    /// second thread beside the step's own (off the critical path where a core is free).
    /// Default true; changes no number but the log.
    #[serde(skip_serializing_if = "is_true")]
    pub demo_share: bool,
    /// The policy samples' Fisher-vector products and gradient as this many row shards, each
    /// on its own thread (`crate::fisher`; default 1). Part of the numerics: 1 reproduces runs
    /// made before the key existed; 2 took a door-sized NPG update with its value fit from 490
    /// to 390 ms on the AVX-512 path (`bench_update -- --fvp-shards`).
    #[serde(skip_serializing_if = "is_one_shard")]
    pub fvp_shards: usize,
    /// The Fisher-vector products in f64 (default) or f32; the demo_share solve uses the same.
    #[serde(skip_serializing_if = "FisherPrecision::is_f64")]
    pub fisher_precision: FisherPrecision,
}

fn is_one_shard(n: &usize) -> bool {
    *n == 1
}

fn is_true(b: &bool) -> bool {
    *b
}

const DEFAULT_MAX_KL: f64 = 0.01;
const DEFAULT_BACKTRACKS: usize = 10;
const DEFAULT_ACCEPT_RATIO: f64 = 0.1;
const DEFAULT_KL_TOLERANCE: f64 = 1.5;
fn is_default_max_kl(x: &f64) -> bool {
    *x == DEFAULT_MAX_KL
}
fn is_default_backtracks(x: &usize) -> bool {
    *x == DEFAULT_BACKTRACKS
}
fn is_default_accept_ratio(x: &f64) -> bool {
    *x == DEFAULT_ACCEPT_RATIO
}
fn is_default_kl_tolerance(x: &f64) -> bool {
    *x == DEFAULT_KL_TOLERANCE
}

impl Default for NpgConfig {
    fn default() -> Self {
        Self {
            delta: 0.05,
            cg_iters: 10,
            damping: 1e-4,
            cg_tol: 1e-10,
            step: StepRule::Npg,
            max_kl: DEFAULT_MAX_KL,
            backtracks: DEFAULT_BACKTRACKS,
            accept_ratio: DEFAULT_ACCEPT_RATIO,
            kl_tolerance: DEFAULT_KL_TOLERANCE,
            demo_share: true,
            fvp_shards: 1,
            fisher_precision: FisherPrecision::F64,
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
    /// TRPO: the halvings of the accepted step (0: the full step), None when none was
    /// accepted (θ unchanged); None under NPG.
    pub backtracks: Option<usize>,
    /// With a demo term: ‖x_demo‖_F / ‖x‖_F, the demo term's share of the natural step in
    /// the Fisher norm (x_demo = (F + βI)⁻¹ g_demo, one more CG solve); None without one.
    pub demo_share: Option<f64>,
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
    add_damping(beta, v, out);
}

/// `out += β v`.
fn add_damping(beta: f64, v: &[f64], out: &mut [f64]) {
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
/// policy-only Â used for the surrogate log. The `demo_share` log's solve runs beside the
/// step's own, on a second thread.
pub fn npg_step(
    policy: &mut GaussianPolicy,
    pol: Samples<'_>,
    adv_hat: &[f64],
    weights: &GradientWeights,
    demo: Option<Samples<'_>>,
    cfg: &NpgConfig,
) -> NpgStats {
    npg_step_with(policy, pol, adv_hat, weights, demo, cfg, ShareSolve::Beside).0
}

/// When the `demo_share` log's CG solve runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ShareSolve {
    /// Beside the step's own solve, on a second thread; `NpgStats::demo_share` is filled.
    Beside,
    /// Later, by [`DemoShare::solve`] (a distributed learner runs it after publishing the
    /// policy, off the critical path); `NpgStats::demo_share` is left None.
    Later,
}

/// What the `demo_share` solve needs once θ has moved: the policy at θ_old, the demo samples
/// with their weight and scale, and gᵀx of the step.
#[derive(Clone, Debug)]
pub struct DemoShare {
    policy_old: GaussianPolicy,
    demo_obs: Vec<f64>,
    demo_actions: Vec<f64>,
    w_demo: f64,
    scale: f64,
    gx: f64,
}

impl DemoShare {
    /// ‖x_d‖_F / ‖x‖_F on the policy samples `obs` at θ_old: the number [`npg_step`] logs,
    /// whichever thread runs it or when.
    pub fn solve(&self, obs: &[f64], cfg: &NpgConfig) -> f64 {
        let d = Samples::new(&self.demo_obs, &self.demo_actions);
        let gd_xd = demo_term_solve(&self.policy_old, obs, d, self.w_demo, self.scale, cfg);
        (gd_xd / (self.gx.abs() + 1e-300)).sqrt()
    }
}

/// g_dᵀx_d for the demo term's own gradient `g_d = scale · Σ_demo w_d ∇log π` and
/// `x_d = (F + βI)⁻¹ g_d`, F the policy samples' Fisher at `policy`'s θ (x_d's Fisher norm²).
fn demo_term_solve(
    policy: &GaussianPolicy,
    pol_obs: &[f64],
    d: Samples<'_>,
    w_demo: f64,
    scale: f64,
    cfg: &NpgConfig,
) -> f64 {
    let md = d.len(policy.act_dim());
    let mut gd = vec![0.0; policy.num_params()];
    policy.accumulate_grad_log_likelihood(d.obs, d.actions, &vec![w_demo; md], &mut gd);
    gd.iter_mut().for_each(|v| *v *= scale);
    let mut fisher = ShardedFisher::products_only(policy, pol_obs, cfg.fisher_precision);
    let (xd, _) = damped_solve(&mut fisher, &gd, cfg);
    cg::dot(&gd, &xd).abs()
}

/// x ≈ (F + βI)⁻¹ rhs by CG with the step's constants; returns x and the iterations run.
fn damped_solve(fisher: &mut ShardedFisher<'_>, rhs: &[f64], cfg: &NpgConfig) -> (Vec<f64>, usize) {
    cg::solve(
        |v, out| {
            fisher.apply(v, out);
            add_damping(cfg.damping, v, out);
        },
        rhs,
        cfg.cg_iters,
        cfg.cg_tol,
    )
}

/// [`npg_step`] with the `demo_share` solve run as `share` says; with [`ShareSolve::Later`]
/// and a demo term, the returned [`DemoShare`] computes it.
pub fn npg_step_with(
    policy: &mut GaussianPolicy,
    pol: Samples<'_>,
    adv_hat: &[f64],
    weights: &GradientWeights,
    demo: Option<Samples<'_>>,
    cfg: &NpgConfig,
    share: ShareSolve,
) -> (NpgStats, Option<DemoShare>) {
    let m = policy.act_dim();
    let n = pol.len(m);
    assert_eq!(weights.policy.len(), n, "one weight per policy sample");

    // One forward pass at θ_old serves the old-policy log, g and F (the Fisher operator caches
    // it); the numbers are those of `vanilla_gradient` and `natural_direction`.
    let t = Instant::now();
    let mut fisher = ShardedFisher::new(policy, pol.obs, cfg.fvp_shards, cfg.fisher_precision);
    let mut old = Snapshot::default();
    old.means.resize(n * m, 0.0);
    fisher.means_into(m, &mut old.means);
    old.fill_from_means(policy.log_std(), pol.actions);
    let surr_before = cpi_surrogate(&old, &old, adv_hat);
    let mut g = vec![0.0; policy.num_params()];
    fisher.accumulate_grad_log_likelihood(m, pol.actions, &weights.policy, &mut g);
    add_demo_term_and_scale(policy, n, weights, demo, &mut g);
    let time_vpg = t.elapsed().as_secs_f64();

    let t = Instant::now();
    // The demo term's share of the step: its own gradient through the same solve. Beside: on
    // a second thread with a Fisher operator of its own (same numbers), as the step's critical
    // path has the machine to itself (actors and inverse trainer wait for the next policy).
    // Later: kept, with θ_old, for `DemoShare::solve`.
    let share_of = match (weights.demo, demo) {
        (Some(w_demo), Some(d)) if cfg.demo_share => {
            Some((w_demo, d, weights.sample_coef / (n + d.len(m)) as f64))
        }
        _ => None,
    };
    let beside = share_of.filter(|_| share == ShareSolve::Beside);
    let ((x, cg_iters), gd_xd) = std::thread::scope(|scope| {
        // A second thread only when there is a second solve.
        let share = beside.map(|(w_demo, d, scale)| {
            let policy = &*policy;
            scope.spawn(move || demo_term_solve(policy, pol.obs, d, w_demo, scale, cfg))
        });
        let main = damped_solve(&mut fisher, &g, cfg);
        let gd_xd = share.map(|h| h.join().expect("the demo_share solve panicked"));
        (main, gd_xd)
    });
    let gx = cg::dot(&g, &x);
    let demo_share = gd_xd.map(|gdx| (gdx / (gx.abs() + 1e-300)).sqrt());
    drop(fisher);
    let later = match (share, share_of) {
        (ShareSolve::Later, Some((w_demo, d, scale))) => Some(DemoShare {
            policy_old: policy.clone(),
            demo_obs: d.obs.to_vec(),
            demo_actions: d.actions.to_vec(),
            w_demo,
            scale,
            gx,
        }),
        _ => None,
    };
    let time_npg = t.elapsed().as_secs_f64();

    let theta_old = policy.params().to_vec();
    let step_to = |policy: &mut GaussianPolicy, alpha: f64| {
        let theta: Vec<f64> = theta_old
            .iter()
            .zip(&x)
            .map(|(p, xi)| p + alpha * xi)
            .collect();
        policy.set_params(&theta); // clamps ℓ ≥ min_log_std (§1.6)
    };
    let (alpha, backtracks, new) = match cfg.step {
        StepRule::Npg => {
            let alpha = (cfg.delta / (gx + 1e-20)).abs().sqrt();
            step_to(policy, alpha);
            (alpha, None, Snapshot::take(policy, pol))
        }
        StepRule::Trpo => {
            // ½ α² xᵀFx = max_kl, with gᵀx standing for xᵀFx as in the NPG step.
            let full = (2.0 * cfg.max_kl / (gx.abs() + 1e-20)).sqrt();
            let objective = |policy: &GaussianPolicy, snap: &Snapshot| {
                surrogate(policy, snap, &old, weights, demo, n)
            };
            let before = objective(policy, &old);
            let mut accepted = None;
            for j in 0..cfg.backtracks.max(1) {
                let alpha = full * 0.5f64.powi(j as i32);
                step_to(policy, alpha);
                let snap = Snapshot::take(policy, pol);
                let improvement = objective(policy, &snap) - before;
                let expected = alpha * gx;
                let kl = mean_kl(&old, &snap);
                if improvement > 0.0
                    && improvement > cfg.accept_ratio * expected
                    && kl <= cfg.kl_tolerance * cfg.max_kl
                {
                    accepted = Some((alpha, j, snap));
                    break;
                }
            }
            match accepted {
                Some((alpha, j, snap)) => (alpha, Some(j), snap),
                None => {
                    policy.set_params(&theta_old);
                    (0.0, None, Snapshot::take(policy, pol))
                }
            }
        }
    };
    let stats = NpgStats {
        alpha,
        delta: cfg.delta,
        kl_dist: mean_kl(&old, &new),
        surr_improvement: cpi_surrogate(&old, &new, adv_hat) - surr_before,
        time_vpg,
        time_npg,
        cg_iters,
        backtracks,
        demo_share,
    };
    (stats, later)
}

/// The objective whose gradient at θ_old is [`vanilla_gradient`]'s g (§6.1):
/// `(1/N)[Σ_pol w_i π_θ(a_i|s_i)/π_old(a_i|s_i) + Σ_demo w_d log π_θ(a_j|s_j)]`, with `new`
/// the policy samples' snapshot at θ (the TRPO line search's improvement check).
fn surrogate(
    policy: &GaussianPolicy,
    new: &Snapshot,
    old: &Snapshot,
    weights: &GradientWeights,
    demo: Option<Samples<'_>>,
    n: usize,
) -> f64 {
    let pol: f64 = (old.log_lik.iter().zip(&new.log_lik).zip(&weights.policy))
        .map(|((lo, ln), w)| w * (ln - lo).exp())
        .sum();
    let dem = match (weights.demo, demo) {
        (Some(w_demo), Some(d)) => {
            w_demo * policy.log_likelihood(d.obs, d.actions).iter().sum::<f64>()
        }
        _ => 0.0,
    };
    // sample_coef/(N+M) = 1/N with demos, and 1/N (coef 1, no demos) without.
    let md = demo.map_or(0, |d| d.len(policy.act_dim()));
    let total = if weights.demo.is_some() { n + md } else { n };
    weights.sample_coef / total as f64 * (pol + dem)
}
