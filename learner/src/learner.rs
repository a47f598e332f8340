//! The learner role: one policy update per batch of trajectories, in mjrl's order
//! (algorithms §7.1 steps 3–6), plus BC pre-training and checkpoints.

use rand::SeedableRng;
use rand_pcg::Pcg64;
use serde::{Deserialize, Serialize};
use soil_nn::{Adam, GaussianPolicy};
use soil_protocol::demos::DemoSet;
use soil_protocol::seeds::{derive, Purpose};
use soil_protocol::Trajectory;
use std::time::Instant;

use crate::baseline::{features_into, BaselineConfig, MlpBaseline};
use crate::batch::SampleBatch;
use crate::bc::{bc_on_samples, bc_pretrain, BcConfig, BcStats, LogStd};
use crate::demo_term::{gradient_weights, DemoPairs};
use crate::gauss::Samples;
use crate::npg::{npg_step_with, DemoShare, NpgConfig, ShareSolve};
use crate::policy_state::PolicyState;
use crate::ppo::{ppo_update, PpoConfig, PpoDemo};
use crate::returns::{mean_std, normalize};
use crate::LearnerError;

/// The policy update rule. Whether demonstrations enter it is decided per update by whether
/// [`DemoPairs`] are passed and λ0 > 0 (§6.1).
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
    fn is_identity(&self) -> bool {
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

/// Reusable per-batch buffers (not part of the state).
#[derive(Clone, Debug, Default)]
struct Scratch {
    batch: SampleBatch,
    features: Vec<f64>,
    values: Vec<f64>,
    returns: Vec<f64>,
    adv: Vec<f64>,
}

/// The learner: policy, value baseline, optimiser states, the demo-weight counter k, the
/// running score and its RNG (policy/baseline init, minibatches). Serialises to bytes and
/// restores to an identical learner ([`Learner::to_bytes`] / [`Learner::from_bytes`]).
#[derive(Clone)]
pub struct Learner {
    cfg: LearnerConfig,
    obs_dim: usize,
    act_dim: usize,
    policy: GaussianPolicy,
    baseline: MlpBaseline,
    ppo_adam: Adam,
    /// Policy-side randomness: BC and PPO minibatches.
    rng: Pcg64,
    /// The baseline's minibatch permutations.
    vf_rng: Pcg64,
    k: u64,
    running_score: Option<f64>,
    updates: u64,
    scratch: Scratch,
    /// [`Learner::try_update_policy`] ran; [`Learner::fit_baseline`] has not yet.
    fit_pending: bool,
    /// The `demo_share` solve [`Learner::try_update_policy`] left to [`Learner::fit_baseline`].
    share_pending: Option<DemoShare>,
}

/// When the baseline fit of an update runs.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Fit {
    /// After the policy step, on this thread.
    After,
    /// Beside the policy step, on a second thread (`parallel_value_fit`).
    Beside,
    /// Later, in [`Learner::fit_baseline`].
    Deferred,
}

impl std::fmt::Debug for Learner {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Learner")
            .field("algorithm", &self.cfg.algorithm)
            .field("obs_dim", &self.obs_dim)
            .field("act_dim", &self.act_dim)
            .field("policy", &self.policy)
            .field("k", &self.k)
            .field("running_score", &self.running_score)
            .field("updates", &self.updates)
            .finish_non_exhaustive()
    }
}

/// The learner's state; `C` is how the configuration is encoded: [`ConfigJson`] from format 2
/// on, positional postcard in format 1.
#[derive(Serialize, Deserialize)]
struct StateOf<C> {
    cfg: C,
    obs_dim: usize,
    act_dim: usize,
    policy: PolicyState,
    baseline: MlpBaseline,
    ppo_adam: Adam,
    rng: Pcg64,
    vf_rng: Pcg64,
    k: u64,
    running_score: Option<f64>,
    updates: u64,
}

type LearnerState = StateOf<ConfigJson>;

/// The configuration as a JSON string inside the postcard checkpoint: JSON names its fields, so
/// a key added to [`LearnerConfig`] later (with its `serde(default)`) leaves older checkpoints
/// readable, which postcard's positional encoding cannot do.
struct ConfigJson(LearnerConfig);

impl Serialize for ConfigJson {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&serde_json::to_string(&self.0).map_err(serde::ser::Error::custom)?)
    }
}

impl<'de> Deserialize<'de> for ConfigJson {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let text = String::deserialize(d)?;
        serde_json::from_str(&text)
            .map(ConfigJson)
            .map_err(serde::de::Error::custom)
    }
}

/// [`LearnerConfig`] as format 1 encoded it (before `input_transform`).
#[derive(Deserialize)]
#[cfg_attr(test, derive(Serialize))]
struct ConfigV1 {
    algorithm: Algorithm,
    gamma: f64,
    gae_lambda: f64,
    policy_hidden: Vec<usize>,
    init_log_std: f64,
    min_log_std: f64,
    lam_0: f64,
    lam_1: f64,
    time_limit_terminal: bool,
    success_threshold: usize,
    parallel_value_fit: bool,
    npg: NpgConfigV1,
    baseline: BaselineConfig,
    ppo: PpoConfig,
    bc: BcConfig,
}

/// [`NpgConfig`] as format 1 encoded it (before the TRPO step).
#[derive(Deserialize)]
#[cfg_attr(test, derive(Serialize))]
struct NpgConfigV1 {
    delta: f64,
    cg_iters: usize,
    damping: f64,
    cg_tol: f64,
}

impl From<NpgConfigV1> for NpgConfig {
    fn from(c: NpgConfigV1) -> Self {
        NpgConfig {
            delta: c.delta,
            cg_iters: c.cg_iters,
            damping: c.damping,
            cg_tol: c.cg_tol,
            ..NpgConfig::default()
        }
    }
}

impl<C> StateOf<C> {
    fn map_cfg<D>(self, f: impl FnOnce(C) -> D) -> StateOf<D> {
        let StateOf {
            cfg,
            obs_dim,
            act_dim,
            policy,
            baseline,
            ppo_adam,
            rng,
            vf_rng,
            k,
            running_score,
            updates,
        } = self;
        StateOf {
            cfg: f(cfg),
            obs_dim,
            act_dim,
            policy,
            baseline,
            ppo_adam,
            rng,
            vf_rng,
            k,
            running_score,
            updates,
        }
    }
}

impl From<ConfigV1> for LearnerConfig {
    fn from(c: ConfigV1) -> Self {
        let ConfigV1 {
            algorithm,
            gamma,
            gae_lambda,
            policy_hidden,
            init_log_std,
            min_log_std,
            lam_0,
            lam_1,
            time_limit_terminal,
            success_threshold,
            parallel_value_fit,
            npg,
            baseline,
            ppo,
            bc,
        } = c;
        LearnerConfig {
            algorithm,
            gamma,
            gae_lambda,
            policy_hidden,
            init_log_std,
            min_log_std,
            lam_0,
            lam_1,
            time_limit_terminal,
            success_threshold,
            parallel_value_fit,
            npg: npg.into(),
            baseline,
            ppo,
            bc,
            input_transform: InputTransform::Identity,
            bc_warm_start: false,
            bc_warm_rounds: 1,
        }
    }
}

/// Leading bytes of a learner checkpoint (format 2; [`CHECKPOINT_MAGIC_V1`] is still read).
pub const CHECKPOINT_MAGIC: &[u8; 8] = b"SOILLRN2";
/// Format 1: the configuration in positional postcard.
pub const CHECKPOINT_MAGIC_V1: &[u8; 8] = b"SOILLRN1";

impl Learner {
    /// New learner for a task with `obs_dim`/`act_dim`: policy per §1.2 (PyTorch init, last
    /// layer ×0.01, ℓ = init_log_std, identity transforms), then the baseline (§4), both from
    /// one `Pcg64::seed_from_u64(seed)` (pass e.g. `derive(run_seed, Purpose::Learner, 0, 0)`);
    /// that stream then draws the BC and PPO minibatches. The baseline's permutations come
    /// from a second stream, `derive(seed, Purpose::Learner, 0, 1)`.
    ///
    /// Panics on an invalid configuration or a zero dimension; [`Learner::try_new`] returns
    /// the error instead.
    pub fn new(cfg: LearnerConfig, obs_dim: usize, act_dim: usize, seed: u64) -> Self {
        Self::try_new(cfg, obs_dim, act_dim, seed).unwrap_or_else(|e| panic!("{e}"))
    }

    /// As [`Learner::new`], returning configuration errors.
    pub fn try_new(
        cfg: LearnerConfig,
        obs_dim: usize,
        act_dim: usize,
        seed: u64,
    ) -> Result<Self, LearnerError> {
        cfg.validate()?;
        if obs_dim == 0 || act_dim == 0 {
            return Err(LearnerError::Config(format!(
                "dimensions must be positive (obs {obs_dim}, act {act_dim})"
            )));
        }
        let mut rng = Pcg64::seed_from_u64(seed);
        let mut policy = GaussianPolicy::new(
            obs_dim,
            act_dim,
            &cfg.policy_hidden,
            cfg.init_log_std,
            &mut rng,
        );
        if cfg.min_log_std != policy.min_log_std() {
            policy = PolicyState::of(&policy)
                .with_min_log_std(cfg.min_log_std)
                .build()
                .map_err(|e| LearnerError::Config(e.to_string()))?;
            policy.set_log_std(&vec![cfg.init_log_std; act_dim]);
        }
        let baseline = MlpBaseline::new(obs_dim, &cfg.baseline, &mut rng);
        let vf_rng = Pcg64::seed_from_u64(derive(seed, Purpose::Learner, 0, 1));
        let ppo_adam = Adam::new(policy.num_params(), cfg.ppo.lr);
        Ok(Self {
            obs_dim,
            act_dim,
            policy,
            baseline,
            ppo_adam,
            rng,
            vf_rng,
            k: 0,
            running_score: None,
            updates: 0,
            scratch: Scratch {
                batch: SampleBatch::new(obs_dim, act_dim),
                ..Scratch::default()
            },
            fit_pending: false,
            share_pending: None,
            cfg,
        })
    }

    /// Configuration.
    pub fn config(&self) -> &LearnerConfig {
        &self.cfg
    }
    /// Observation dimension.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }
    /// Action dimension.
    pub fn act_dim(&self) -> usize {
        self.act_dim
    }
    /// The current policy (what actors sample with).
    pub fn policy(&self) -> &GaussianPolicy {
        &self.policy
    }
    /// The value baseline.
    pub fn baseline(&self) -> &MlpBaseline {
        &self.baseline
    }
    /// The demo-weight counter k (updates that used the demo term).
    pub fn k(&self) -> u64 {
        self.k
    }
    /// Running score (None before the first update).
    pub fn running_score(&self) -> Option<f64> {
        self.running_score
    }
    /// Number of updates done.
    pub fn updates(&self) -> u64 {
        self.updates
    }

    /// Set the task's success threshold (strictly more goal steps than this, §0).
    pub fn set_success_threshold(&mut self, threshold: usize) {
        self.cfg.success_threshold = threshold;
    }

    /// Replace the policy (e.g. one read from JSON); its dimensions must match.
    pub fn set_policy(&mut self, policy: GaussianPolicy) -> Result<(), LearnerError> {
        if policy.obs_dim() != self.obs_dim || policy.act_dim() != self.act_dim {
            return Err(LearnerError::Dims {
                what: "policy".into(),
                expected: (self.obs_dim, self.act_dim),
                got: (policy.obs_dim(), policy.act_dim()),
            });
        }
        if policy.num_params() != self.ppo_adam.num_params() {
            self.ppo_adam = Adam::new(policy.num_params(), self.cfg.ppo.lr);
        }
        self.policy = policy;
        Ok(())
    }

    /// BC pre-training (§6.2) on demos with actions; returns the MSE on all demo samples after
    /// training. Refuses state-only demos.
    pub fn bc_pretrain(&mut self, demos: &DemoSet) -> Result<f64, LearnerError> {
        self.bc_pretrain_stats(demos).map(|s| s.loss_after)
    }

    /// Sets the policy's input transform from demonstration states (§9.4 (a)): in_shift = their
    /// mean, in_scale = their std floored at [`DEMO_STATE_STD_FLOOR`]; the output transform and
    /// θ are unchanged. Uses only the states, so it is legitimate for state-only methods.
    pub fn set_input_transform_from_demos(&mut self, demos: &DemoSet) -> Result<(), LearnerError> {
        let n = self.obs_dim;
        demos
            .validate()
            .map_err(|(i, e)| LearnerError::BadDemos(format!("episode {i}: {e}")))?;
        let obs: Vec<f64> = demos
            .episodes
            .iter()
            .flat_map(|ep| ep.observations.iter().copied())
            .collect();
        if obs.is_empty() || !obs.len().is_multiple_of(n) {
            return Err(LearnerError::BadDemos(format!(
                "{} demo state values for {n}-dim observations",
                obs.len()
            )));
        }
        let (shift, std) = crate::bc::column_mean_std(&obs, n);
        let scale: Vec<f64> = std.iter().map(|s| s.max(DEMO_STATE_STD_FLOOR)).collect();
        let (out_shift, out_scale) = (
            self.policy.out_shift().to_vec(),
            self.policy.out_scale().to_vec(),
        );
        self.policy
            .set_transforms(&shift, &scale, &out_shift, &out_scale)
            .map_err(|e| LearnerError::Config(e.to_string()))
    }

    /// The start from the demonstrations before iteration 0, shared by the serial trainer and
    /// the learner process: DAPG's BC pre-training (§6.2) where `bc_pretrain`, otherwise the
    /// `demo_states` input transform (§9.4 (a)) where the config asks for it, otherwise nothing.
    pub fn start_from_demos(
        &mut self,
        bc_pretrain: bool,
        demos: Option<&DemoSet>,
    ) -> Result<(), LearnerError> {
        let needs =
            |what: &str| LearnerError::Config(format!("{what} needs demonstrations (--demos)"));
        if bc_pretrain {
            let set = demos.ok_or_else(|| needs("BC pre-training"))?;
            let loss = self.bc_pretrain(set)?;
            tracing::info!(
                "learner: BC pre-training on {} demo steps: final MSE {loss:.4}",
                set.total_steps()
            );
        } else if self.cfg.input_transform == InputTransform::DemoStates {
            let set = demos.ok_or_else(|| needs("learner.input_transform = \"demo_states\""))?;
            self.set_input_transform_from_demos(set)?;
            tracing::info!(
                "learner: policy input transform from {} demo states",
                set.total_steps()
            );
        }
        Ok(())
    }

    /// As [`Learner::bc_pretrain`], with the full report.
    pub fn bc_pretrain_stats(&mut self, demos: &DemoSet) -> Result<BcStats, LearnerError> {
        bc_pretrain(&mut self.policy, demos, &self.cfg.bc, &mut self.rng)
    }

    /// One iteration's learning (§7.1 steps 3–6 / §9.5 steps 5–7) on `batch`: returns + GAE with
    /// the current baseline, Â over all N samples, the NPG (plain, DAPG or SOIL weighting) or
    /// PPO update, then the baseline fit on the same batch. `demos`: the DAPG/SOIL pairs, used
    /// when given and λ0 > 0 (§6.1).
    ///
    /// Panics on malformed input (empty batch, wrong dimensions, inconsistent or non-finite
    /// arrays); [`Learner::try_update`] returns the error instead, with the learner unchanged.
    pub fn update(&mut self, batch: &[Trajectory], demos: Option<&DemoPairs>) -> UpdateMetrics {
        self.try_update(batch, demos)
            .unwrap_or_else(|e| panic!("learner update: {e}"))
    }

    /// As [`Learner::update`], returning input errors (then nothing has changed).
    pub fn try_update(
        &mut self,
        batch: &[Trajectory],
        demos: Option<&DemoPairs>,
    ) -> Result<UpdateMetrics, LearnerError> {
        self.update_impl(
            batch,
            demos,
            if self.cfg.parallel_value_fit {
                Fit::Beside
            } else {
                Fit::After
            },
        )
    }

    /// The policy half of [`Learner::try_update`]: everything but the baseline fit, which
    /// [`Learner::fit_baseline`] must run before the next update or checkpoint. The policy is
    /// final when this returns, so a distributed learner can publish it and let the actors
    /// sample while the baseline fits (§4: V is first needed by the next iteration's GAE).
    /// The two calls give exactly what `try_update` gives.
    pub fn try_update_policy(
        &mut self,
        batch: &[Trajectory],
        demos: Option<&DemoPairs>,
    ) -> Result<UpdateMetrics, LearnerError> {
        self.update_impl(batch, demos, Fit::Deferred)
    }

    /// The baseline fit deferred by [`Learner::try_update_policy`] (nothing if none is
    /// pending): fills `m`'s `time_vf`, `VF_error_before/after` and adds to `time_update`.
    pub fn fit_baseline(&mut self, m: &mut UpdateMetrics) {
        if !std::mem::take(&mut self.fit_pending) {
            return;
        }
        // The demo term's share of the step just published, off the critical path (the same
        // number `try_update` logs: θ_old's Fisher on this batch's samples).
        if let Some(share) = self.share_pending.take() {
            m.demo_share = Some(share.solve(&self.scratch.batch.obs, &self.cfg.npg));
        }
        let t = Instant::now();
        let sc = &self.scratch;
        let (before, after) = self.baseline.fit_with_predictions(
            &sc.features,
            &sc.returns,
            &sc.values,
            &mut self.vf_rng,
        );
        m.time_vf = t.elapsed().as_secs_f64();
        m.vf_error_before = before;
        m.vf_error_after = after;
        m.time_update += m.time_vf;
    }

    fn update_impl(
        &mut self,
        batch: &[Trajectory],
        demos: Option<&DemoPairs>,
        when: Fit,
    ) -> Result<UpdateMetrics, LearnerError> {
        assert!(
            !self.fit_pending,
            "Learner: fit_baseline must follow try_update_policy before the next update"
        );
        let t_all = Instant::now();
        let (n_dim, m_dim) = (self.obs_dim, self.act_dim);
        let num_demo = demos.map(|d| d.check(n_dim, m_dim)).transpose()?;
        let cfg = &self.cfg;
        let sc = &mut self.scratch;

        // §3: f64 samples, MC returns, GAE with the current (previous-iteration) baseline, Â.
        let t = Instant::now();
        sc.batch
            .fill(batch, cfg.time_limit_terminal, cfg.success_threshold)?;
        let b = &sc.batch;
        let n = b.len();
        features_into(&b.obs, n_dim, &b.path_starts, &mut sc.features);
        self.baseline.predict_into(&sc.features, &mut sc.values);
        b.returns_and_gae(
            &sc.values,
            cfg.gamma,
            cfg.gae_lambda,
            &mut sc.returns,
            &mut sc.adv,
        );
        normalize(&mut sc.adv);
        let time_advantages = t.elapsed().as_secs_f64();

        let pol = Samples::new(&b.obs, &b.actions);
        let demo_samples = demos.map(|d| Samples::new(&d.obs, &d.actions));
        // §9.4 (b): BC on the demo pairs replaces the first `bc_warm_rounds` policy steps.
        let warm_start = demos.filter(|_| cfg.bc_warm_start && self.updates < cfg.bc_warm_rounds);
        let mut m = UpdateMetrics {
            iteration: self.updates,
            stoc_pol_mean: 0.0,
            stoc_pol_std: 0.0,
            stoc_pol_max: 0.0,
            stoc_pol_min: 0.0,
            rollout_success: 0.0,
            alpha: None,
            delta: None,
            time_vpg: None,
            time_npg: None,
            t_opt: None,
            kl_dist: 0.0,
            surr_improvement: 0.0,
            running_score: 0.0,
            success_rate: 0.0,
            num_samples: n,
            time_vf: 0.0,
            vf_error_before: 0.0,
            vf_error_after: 0.0,
            demo_weight: 0.0,
            k: self.k,
            num_demo_samples: 0,
            cg_iters: None,
            backtracks: None,
            demo_share: None,
            time_advantages,
            time_update: 0.0,
            policy_log_std: 0.0,
        };

        // Policy update (§5–6 or §8), then (§4 / §13.2) the baseline fit on the same batch. The
        // fit reads only the features, returns and old predictions, so it may overlap the
        // policy update on a second thread with identical results.
        let Self {
            policy,
            baseline,
            ppo_adam,
            rng,
            vf_rng,
            k,
            running_score,
            updates,
            share_pending,
            ..
        } = self;
        let (features, returns, values, adv) = (&sc.features, &sc.returns, &sc.values, &sc.adv);
        let mut fit = move || {
            let t = Instant::now();
            let (before, after) = baseline.fit_with_predictions(features, returns, values, vf_rng);
            (before, after, t.elapsed().as_secs_f64())
        };
        let mut policy_update = |m: &mut UpdateMetrics| match (warm_start, cfg.algorithm) {
            (Some(pairs), _) => {
                let s = bc_on_samples(
                    policy,
                    &pairs.obs,
                    &pairs.actions,
                    LogStd::Keep,
                    &cfg.bc,
                    rng,
                );
                tracing::info!(
                    loss_before = s.loss_before,
                    loss_after = s.loss_after,
                    pairs = s.num_samples,
                    "BC warm start on the demo pairs (§9.4 (b))"
                );
                m.num_demo_samples = s.num_samples;
            }
            (None, Algorithm::Npg) => {
                let w = gradient_weights(adv, num_demo, cfg.lam_0, cfg.lam_1, k);
                // Deferred: the demo_share log's solve waits for `fit_baseline`, after the
                // policy is published.
                let share = if when == Fit::Deferred {
                    ShareSolve::Later
                } else {
                    ShareSolve::Beside
                };
                let (s, later) = npg_step_with(policy, pol, adv, &w, demo_samples, &cfg.npg, share);
                *share_pending = later;
                m.alpha = Some(s.alpha);
                m.delta = Some(s.delta);
                m.time_vpg = Some(s.time_vpg);
                m.time_npg = Some(s.time_npg);
                m.cg_iters = Some(s.cg_iters);
                m.backtracks = s.backtracks;
                m.demo_share = s.demo_share;
                m.kl_dist = s.kl_dist;
                m.surr_improvement = s.surr_improvement;
                m.demo_weight = w.demo_weight;
                m.k = w.k;
                m.num_demo_samples = if w.demo.is_some() {
                    num_demo.unwrap_or(0)
                } else {
                    0
                };
            }
            (None, Algorithm::Ppo) => {
                // [PROPOSAL] demo weight λ0·λ1^k·(M/N) on the demo mean log-likelihood; k as in DAPG.
                let demo = match (num_demo, demo_samples) {
                    (Some(md), Some(samples)) if cfg.lam_0 > 0.0 => {
                        let dw = cfg.lam_0 * cfg.lam_1.powf(*k as f64);
                        m.demo_weight = dw;
                        m.k = *k;
                        m.num_demo_samples = md;
                        *k += 1;
                        Some(PpoDemo {
                            samples,
                            weight: dw * md as f64 / n as f64,
                        })
                    }
                    _ => None,
                };
                let s = ppo_update(policy, ppo_adam, pol, adv, demo, &cfg.ppo, rng);
                m.t_opt = Some(s.t_opt);
                m.kl_dist = s.kl_dist;
                m.surr_improvement = s.surr_improvement;
            }
        };
        match when {
            Fit::Beside => {
                let (before, after, time_vf) = std::thread::scope(|scope| {
                    let handle = scope.spawn(fit);
                    policy_update(&mut m);
                    handle.join().expect("baseline fit thread panicked")
                });
                (m.time_vf, m.vf_error_before, m.vf_error_after) = (time_vf, before, after);
            }
            Fit::After => {
                policy_update(&mut m);
                let (before, after, time_vf) = fit();
                (m.time_vf, m.vf_error_before, m.vf_error_after) = (time_vf, before, after);
            }
            Fit::Deferred => {
                policy_update(&mut m);
                self.fit_pending = true;
            }
        }

        // Rollout statistics (§5.5).
        let (mean, std) = mean_std(&b.path_returns);
        m.stoc_pol_mean = mean;
        m.stoc_pol_std = std;
        m.stoc_pol_max = b
            .path_returns
            .iter()
            .copied()
            .fold(f64::NEG_INFINITY, f64::max);
        m.stoc_pol_min = b.path_returns.iter().copied().fold(f64::INFINITY, f64::min);
        m.success_rate = 100.0 * b.successes as f64 / b.num_paths() as f64;
        m.rollout_success = m.success_rate;
        let rs = match *running_score {
            None => mean,
            Some(prev) => 0.9 * prev + 0.1 * mean,
        };
        *running_score = Some(rs);
        m.running_score = rs;
        m.policy_log_std = mean_std(policy.log_std()).0;
        *updates += 1;
        m.time_update = t_all.elapsed().as_secs_f64();
        if !policy.params().iter().all(|x| x.is_finite()) {
            tracing::warn!(
                iteration = m.iteration,
                "policy parameters are not finite after the update"
            );
        }
        Ok(m)
    }

    fn state(&self) -> LearnerState {
        assert!(
            !self.fit_pending,
            "Learner: checkpoint between try_update_policy and fit_baseline"
        );
        LearnerState {
            cfg: ConfigJson(self.cfg.clone()),
            obs_dim: self.obs_dim,
            act_dim: self.act_dim,
            policy: PolicyState::of(&self.policy),
            baseline: self.baseline.clone(),
            ppo_adam: self.ppo_adam.clone(),
            rng: self.rng.clone(),
            vf_rng: self.vf_rng.clone(),
            k: self.k,
            running_score: self.running_score,
            updates: self.updates,
        }
    }

    fn from_state(s: LearnerState) -> Result<Self, LearnerError> {
        let s = s.map_cfg(|c| c.0);
        let bad = |m: String| LearnerError::Checkpoint(m);
        s.cfg.validate()?;
        let policy = s.policy.build().map_err(|e| bad(format!("policy: {e}")))?;
        if policy.obs_dim() != s.obs_dim
            || policy.act_dim() != s.act_dim
            || s.baseline.input_dim() != s.obs_dim + crate::baseline::TIME_FEATURES
            || s.ppo_adam.num_params() != policy.num_params()
            || s.baseline.optimizer().num_params() != s.baseline.net().num_params()
        {
            return Err(bad("inconsistent dimensions in learner checkpoint".into()));
        }
        Ok(Self {
            obs_dim: s.obs_dim,
            act_dim: s.act_dim,
            policy,
            baseline: s.baseline,
            ppo_adam: s.ppo_adam,
            rng: s.rng,
            vf_rng: s.vf_rng,
            k: s.k,
            running_score: s.running_score,
            updates: s.updates,
            scratch: Scratch {
                batch: SampleBatch::new(s.obs_dim, s.act_dim),
                ..Scratch::default()
            },
            fit_pending: false,
            share_pending: None,
            cfg: s.cfg,
        })
    }

    /// The full learner state as bytes (`SOILLRN2` + postcard): configuration (as JSON), policy (θ,
    /// transforms, clamp), baseline and its Adam state, PPO's Adam state, both RNG states, k,
    /// the running score and the update count.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut out = CHECKPOINT_MAGIC.to_vec();
        out.extend(
            postcard::to_allocvec(&self.state())
                .expect("postcard encoding of plain data cannot fail"),
        );
        out
    }

    /// Restore a learner written by [`Learner::to_bytes`]; the next update of the restored
    /// learner is bit-identical to the original's.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, LearnerError> {
        let bad = |m: String| LearnerError::Checkpoint(m);
        fn read<'a, T: Deserialize<'a>>(body: &'a [u8]) -> Result<T, LearnerError> {
            let (s, rest): (T, _) = postcard::take_from_bytes(body).map_err(|e| {
                LearnerError::Checkpoint(format!("corrupt learner checkpoint: {e}"))
            })?;
            if !rest.is_empty() {
                return Err(LearnerError::Checkpoint(format!(
                    "corrupt learner checkpoint: {} trailing bytes",
                    rest.len()
                )));
            }
            Ok(s)
        }
        let (magic, body) = bytes.split_at(CHECKPOINT_MAGIC.len().min(bytes.len()));
        if magic == CHECKPOINT_MAGIC {
            Self::from_state(read::<LearnerState>(body)?)
        } else if magic == CHECKPOINT_MAGIC_V1 {
            let s = read::<StateOf<ConfigV1>>(body)?;
            Self::from_state(s.map_cfg(|c| ConfigJson(c.into())))
        } else {
            Err(bad(
                "not a learner checkpoint (no SOILLRN2 or SOILLRN1 header)".into(),
            ))
        }
    }
}

/// The same state as [`Learner::to_bytes`], for embedding a learner in a larger serde structure.
impl Serialize for Learner {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        self.state().serialize(s)
    }
}

impl<'de> Deserialize<'de> for Learner {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        Learner::from_state(LearnerState::deserialize(d)?).map_err(serde::de::Error::custom)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A format-1 checkpoint (what every run before `input_transform` wrote) still restores.
    #[test]
    fn format_1_checkpoints_are_read() {
        let mut cfg = LearnerConfig::default();
        cfg.lam_0 = 0.1;
        let learner = Learner::new(cfg, 5, 3, 9);
        let v1 = learner.state().map_cfg(|c| {
            let LearnerConfig {
                algorithm,
                gamma,
                gae_lambda,
                policy_hidden,
                init_log_std,
                min_log_std,
                lam_0,
                lam_1,
                time_limit_terminal,
                success_threshold,
                parallel_value_fit,
                npg,
                baseline,
                ppo,
                bc,
                ..
            } = c.0;
            ConfigV1 {
                algorithm,
                gamma,
                gae_lambda,
                policy_hidden,
                init_log_std,
                min_log_std,
                lam_0,
                lam_1,
                time_limit_terminal,
                success_threshold,
                parallel_value_fit,
                npg: NpgConfigV1 {
                    delta: npg.delta,
                    cg_iters: npg.cg_iters,
                    damping: npg.damping,
                    cg_tol: npg.cg_tol,
                },
                baseline,
                ppo,
                bc,
            }
        });
        let mut bytes = CHECKPOINT_MAGIC_V1.to_vec();
        bytes.extend(postcard::to_allocvec(&v1).unwrap());
        let restored = Learner::from_bytes(&bytes).unwrap();
        assert_eq!(restored.to_bytes(), learner.to_bytes());
        assert_eq!(restored.config().lam_0, 0.1);
        let err = Learner::from_bytes(b"SOILLRN9....")
            .unwrap_err()
            .to_string();
        assert!(err.contains("not a learner checkpoint"), "{err}");
    }

    #[test]
    fn the_input_transform_round_trips_through_a_checkpoint() {
        let cfg = LearnerConfig {
            input_transform: InputTransform::DemoStates,
            ..LearnerConfig::default()
        };
        let learner = Learner::new(cfg, 5, 3, 9);
        let restored = Learner::from_bytes(&learner.to_bytes()).unwrap();
        assert_eq!(
            restored.config().input_transform,
            InputTransform::DemoStates
        );
        // TOML (the run's config.toml) omits the default and names the other
        let text = |t| {
            toml::to_string(&LearnerConfig {
                input_transform: t,
                ..LearnerConfig::default()
            })
            .unwrap()
        };
        assert!(!text(InputTransform::Identity).contains("input_transform"));
        assert!(text(InputTransform::DemoStates).contains("input_transform = \"demo_states\""));
    }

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
