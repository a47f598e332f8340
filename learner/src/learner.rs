//! The learner role: one policy update per batch of trajectories, in mjrl's order
//! (algorithms §7.1 steps 3–6), plus BC pre-training. Its configuration is [`crate::config`],
//! what an update logs [`crate::metrics`], its checkpoint format `learner/state.rs`.

use rand::SeedableRng;
use rand_pcg::Pcg64;
use soil_nn::{Adam, GaussianPolicy};
use soil_protocol::demos::DemoSet;
use soil_protocol::seeds::{derive, Purpose};
use soil_protocol::Trajectory;
use std::time::Instant;

use crate::baseline::{features_into, MlpBaseline};
use crate::batch::SampleBatch;
use crate::bc::{bc_on_samples, bc_pretrain, BcStats, LogStd};
use crate::config::{Algorithm, InputTransform, LearnerConfig, DEMO_STATE_STD_FLOOR};
use crate::demo_term::{gradient_weights, DemoPairs};
use crate::gauss::Samples;
use crate::metrics::UpdateMetrics;
use crate::npg::{npg_step_with, DemoShare, ShareSolve};
use crate::policy_state::PolicyState;
use crate::ppo::{ppo_update, PpoDemo};
use crate::returns::{mean_std, normalize};
use crate::LearnerError;

mod state;
pub use state::CHECKPOINT_MAGIC;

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
}
