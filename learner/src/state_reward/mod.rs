//! State-only baseline reward models (algorithms spec §11): the policy is trained with the
//! plain NPG pipeline (§2–7, no BC, no demo gradient term) on a shaped reward
//! `r̃_t = r_t + β_k·u_t`, where u_t comes from the demonstration states only.
//!
//! * state matching (§11.1): `u_t = −c_t`, with c_t the Chamfer cost against the closest demo
//!   ([`chamfer::chamfer_costs`]), its nearest-neighbour variant ([`chamfer::nearest_costs`])
//!   or DTW ([`dtw::dtw_costs`]);
//! * density estimation (§11.2): `u_t = −log(1 − D_ψ(s_t) + 1e-8)` or the logit
//!   `log D − log(1 − D)`, with the discriminator [`discriminator::Discriminator`] trained on
//!   the current batch first (as in GAIL: update D, then reward the batch with the updated D).
//!
//! β_k = β0·λ1^k with k the policy-update counter (the trainer passes it).
//!
//! Features (§11.1): `φ(s) = (s_sel − μ)/σ`, with μ, σ the mean and population std of the demo
//! states over the selected dims, σ floored at [`StateRewardConfig::std_floor`].
//!
//! Which states: a trajectory of T steps has T+1 observation rows; the reward r_t follows the
//! action a_t taken in s_t, and the shaping uses **s_0..s_{T−1}** (the rows the spec's
//! `φ(s_t)` names, the same rows mjrl keeps and the learner's samples use; the demos also hold
//! s_0..s_{T_d−1}). The final state s_T is not used, so |τ| = T.

pub mod chamfer;
pub mod discriminator;
pub mod dtw;

use crate::LearnerError;
use discriminator::{sigmoid, Discriminator, TrainStats};
use serde::{Deserialize, Serialize};
use soil_protocol::demos::DemoSet;
use soil_protocol::Trajectory;

/// Which state-only reward (§11).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RewardKind {
    /// No shaping: r̃_t = r_t.
    #[default]
    None,
    /// Chamfer distance to the closest demo (§11.1; the paper's best matching variant).
    Chamfer,
    /// Nearest demo state over all demos, forward term only (§11.1 variant).
    Nearest,
    /// Dynamic time warping to the closest demo (§11.1 variant; definitions in [`dtw`]).
    Dtw,
    /// GAIL-style state discriminator (§11.2).
    Density,
}

/// Which observation dims enter φ (§11.1: "optionally restricted to hand + object dims").
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Features {
    /// Every observation dim.
    #[default]
    All,
    /// Hand and object dims only: the dims that depend on a goal re-drawn at every reset are
    /// dropped, since a demo's goal differs from the policy episode's ([`hand_object_dims`]).
    HandObject,
}

/// Form of the density reward u_t (§11.2).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DensityReward {
    /// `−log(1 − D + 1e-8)` ∈ [0, 18.42].
    #[default]
    NegLogOneMinusD,
    /// `log D − log(1 − D)`, i.e. the discriminator's logit (computed exactly as the logit).
    Logit,
}

/// Discriminator settings (§11.2, all [PROPOSAL]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DensityConfig {
    /// Hidden sizes, tanh (64, 64).
    pub hidden: Vec<usize>,
    /// Adam steps per iteration (50).
    pub steps: usize,
    /// Adam learning rate (3e-4).
    pub lr: f64,
    /// Balanced minibatch size, half demo and half policy states (256; even).
    pub batch_size: usize,
    /// Reward form.
    pub reward: DensityReward,
}

impl Default for DensityConfig {
    fn default() -> Self {
        Self {
            hidden: vec![64, 64],
            steps: 50,
            lr: 3e-4,
            batch_size: 256,
            reward: DensityReward::NegLogOneMinusD,
        }
    }
}

/// Configuration of the state-only baselines (§11, all [PROPOSAL]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StateRewardConfig {
    /// Reward model.
    pub kind: RewardKind,
    /// β0 (1.0; §11.1 suggests tuning over {0.1, 1, 10}).
    pub beta_0: f64,
    /// Annealing λ1 (0.99): β_k = β0·λ1^k.
    pub lam_1: f64,
    /// Observation dims in φ.
    pub features: Features,
    /// Floor of the demo-state std used to standardise (1e-3): constant dims would divide by 0.
    pub std_floor: f64,
    /// Worker threads for the matching costs (0 = all available cores). Results do not depend
    /// on it: every trajectory is computed on its own.
    pub threads: usize,
    /// Discriminator (kind = density).
    pub density: DensityConfig,
}

impl Default for StateRewardConfig {
    fn default() -> Self {
        Self {
            kind: RewardKind::None,
            beta_0: 1.0,
            lam_1: 0.99,
            features: Features::All,
            std_floor: 1e-3,
            threads: 0,
            density: DensityConfig::default(),
        }
    }
}

impl StateRewardConfig {
    /// Checks the values; the error names the offending key.
    pub fn validate(&self) -> Result<(), LearnerError> {
        let bad = |m: String| Err(LearnerError::Config(format!("state_reward: {m}")));
        if !self.beta_0.is_finite() || self.beta_0 < 0.0 {
            return bad(format!(
                "beta_0 must be finite and ≥ 0 (got {})",
                self.beta_0
            ));
        }
        if !self.lam_1.is_finite() || !(0.0..=1.0).contains(&self.lam_1) {
            return bad(format!("lam_1 must lie in [0, 1] (got {})", self.lam_1));
        }
        if !self.std_floor.is_finite() || self.std_floor <= 0.0 {
            return bad(format!(
                "std_floor must be finite and > 0 (got {})",
                self.std_floor
            ));
        }
        let d = &self.density;
        if d.hidden.is_empty() || d.hidden.contains(&0) {
            return bad(format!(
                "density.hidden must be non-empty positive sizes (got {:?})",
                d.hidden
            ));
        }
        if !d.lr.is_finite() || d.lr <= 0.0 {
            return bad(format!("density.lr must be finite and > 0 (got {})", d.lr));
        }
        if d.batch_size < 2 || !d.batch_size.is_multiple_of(2) {
            return bad(format!(
                "density.batch_size must be even and ≥ 2 for balanced minibatches (got {})",
                d.batch_size
            ));
        }
        Ok(())
    }

    /// β_k = β0·λ1^k (§11.1).
    pub fn beta(&self, k: u64) -> f64 {
        self.beta_0 * self.lam_1.powf(k as f64)
    }
}

/// The hand + object dims of a task's observation (adroit-tasks spec §2–5 tables), or `None`
/// for an unknown task or dimension.
///
/// Our reading of §11.1's "hand + object": drop the dims that depend on a goal re-drawn at every
/// reset (a demo was recorded for another goal), keep everything else.
/// * relocate (39): 0–32 = qpos[0:30] (arm + hand), P − O; drops P − T, O − T (target).
/// * pen (45): 0–35 = hand qpos, O, object qvel, u; 39–41 = O − E (E is fixed); drops v and
///   u − v (the target orientation).
/// * door (39), hammer (46): all dims (their randomisation moves the door / nail board, which
///   are the objects; no goal is observed separately).
pub fn hand_object_dims(task: &str, obs_dim: usize) -> Option<Vec<usize>> {
    match (task, obs_dim) {
        ("relocate", 39) => Some((0..33).collect()),
        ("pen", 45) => Some((0..36).chain(39..42).collect()),
        ("door", 39) | ("hammer", 46) => Some((0..obs_dim).collect()),
        _ => None,
    }
}

/// What one [`StateReward::shape`] call did, for the metrics rows.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct StateRewardStats {
    /// β_k.
    pub beta: f64,
    /// Mean over all samples of r̃_t − r_t = β_k·u_t (negative for matching costs).
    pub mean_shaping: f64,
    /// Mean over trajectories of the shaped return Σ_t r̃_t.
    pub mean_shaped_return: f64,
    /// Mean over trajectories of the matching distance: CD(τ, d*) (chamfer), Σ_t c_t (nearest),
    /// DTW(τ, d*)/T (dtw); `None` for density and none.
    pub mean_distance: Option<f64>,
    /// d* per trajectory (chamfer, dtw); empty otherwise. Trajectories of length 0 get `usize::MAX`.
    pub closest_demo: Vec<usize>,
    /// Number of distinct d* in the batch (chamfer, dtw).
    pub distinct_closest: Option<usize>,
    /// Mean minibatch BCE over this iteration's Adam steps (density).
    pub disc_loss: Option<f64>,
    /// Balanced accuracy after training, on all demo states and all batch states:
    /// ½·(fraction of demo states with D > ½ + fraction of policy states with D < ½) (density).
    pub disc_acc: Option<f64>,
    /// Mean D over all demo states after training (density).
    pub disc_d_demo: Option<f64>,
    /// Mean D over the batch's states after training (density).
    pub disc_d_policy: Option<f64>,
}

impl StateRewardStats {
    /// `(key, value)` pairs for a metrics row; absent values are left out.
    /// Keys: `sr_beta`, `sr_shaping`, `sr_shaped_return`, `sr_distance`, `sr_distinct_closest`,
    /// `sr_disc_loss`, `sr_disc_acc`, `sr_disc_d_demo`, `sr_disc_d_policy`.
    pub fn metrics(&self) -> Vec<(&'static str, f64)> {
        let mut out = vec![
            ("sr_beta", self.beta),
            ("sr_shaping", self.mean_shaping),
            ("sr_shaped_return", self.mean_shaped_return),
        ];
        let opt = [
            ("sr_distance", self.mean_distance),
            (
                "sr_distinct_closest",
                self.distinct_closest.map(|n| n as f64),
            ),
            ("sr_disc_loss", self.disc_loss),
            ("sr_disc_acc", self.disc_acc),
            ("sr_disc_d_demo", self.disc_d_demo),
            ("sr_disc_d_policy", self.disc_d_policy),
        ];
        out.extend(opt.into_iter().filter_map(|(k, v)| v.map(|v| (k, v))));
        out
    }
}

/// Leading bytes of a serialised [`StateReward`].
pub const STATE_REWARD_MAGIC: &[u8; 8] = b"SOILSRW1";

/// A state-only reward model (§11) built from the demonstration states.
///
/// Holds the standardised demo features (computed once), and for kind = density the
/// discriminator with its Adam state and RNG. [`StateReward::to_bytes`] /
/// [`StateReward::from_bytes`] round-trip the whole state, so a restored model gives
/// bit-identical rewards from then on.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StateReward {
    cfg: StateRewardConfig,
    obs_dim: usize,
    /// Observation dims in φ, in order.
    dims: Vec<usize>,
    /// Demo-state mean over `dims`.
    mean: Vec<f64>,
    /// Demo-state std over `dims`, floored.
    std: Vec<f64>,
    /// All demo states as features, M × dims.len(), episodes back to back.
    demo_feats: Vec<f64>,
    /// Episode boundaries in rows: episode e is rows `demo_starts[e]..demo_starts[e + 1]`.
    demo_starts: Vec<usize>,
    disc: Option<Discriminator>,
}

impl StateReward {
    /// Model for the demos' states: `demos[e]` is episode e, T_e × `obs_dim` row-major
    /// (s_0..s_{T_e−1}). `task` names the task for [`Features::HandObject`] (ignored for
    /// [`Features::All`]). `seed` seeds the discriminator's init and minibatches (pass e.g.
    /// `derive(run_seed, Purpose::Learner, 0, 2)`); the matching kinds draw nothing.
    pub fn new(
        cfg: StateRewardConfig,
        demos: &[&[f64]],
        obs_dim: usize,
        task: &str,
        seed: u64,
    ) -> Result<Self, LearnerError> {
        cfg.validate()?;
        let bad = |m: String| LearnerError::BadDemos(m);
        if obs_dim == 0 {
            return Err(bad("observation dimension 0".into()));
        }
        let dims = match cfg.features {
            Features::All => (0..obs_dim).collect(),
            Features::HandObject => hand_object_dims(task, obs_dim).ok_or_else(|| {
                LearnerError::Config(format!(
                    "state_reward.features = hand_object: no hand/object dims known for task {task:?} with {obs_dim} observation dims"
                ))
            })?,
        };
        if cfg.kind != RewardKind::None {
            if demos.is_empty() {
                return Err(bad(
                    "the state-only rewards need at least one demonstration".into(),
                ));
            }
            for (e, d) in demos.iter().enumerate() {
                if d.is_empty() || d.len() % obs_dim != 0 {
                    return Err(bad(format!(
                        "episode {e}: {} values do not form T ≥ 1 rows of {obs_dim}",
                        d.len()
                    )));
                }
                if d.iter().any(|x| !x.is_finite()) {
                    return Err(bad(format!("episode {e} holds a NaN or infinite state")));
                }
            }
        }
        let f = dims.len();
        let m: usize = demos.iter().map(|d| d.len() / obs_dim).sum();
        // Mean and population std over all demo states (two passes; M is a few thousand).
        let mut mean = vec![0.0; f];
        let mut std = vec![cfg.std_floor; f];
        if m > 0 {
            for d in demos {
                for s in d.chunks_exact(obs_dim) {
                    for (mu, &i) in mean.iter_mut().zip(&dims) {
                        *mu += s[i];
                    }
                }
            }
            mean.iter_mut().for_each(|mu| *mu /= m as f64);
            let mut var = vec![0.0; f];
            for d in demos {
                for s in d.chunks_exact(obs_dim) {
                    for ((v, &i), mu) in var.iter_mut().zip(&dims).zip(&mean) {
                        *v += (s[i] - mu) * (s[i] - mu);
                    }
                }
            }
            for (sd, v) in std.iter_mut().zip(&var) {
                *sd = (v / m as f64).sqrt().max(cfg.std_floor);
            }
        }
        let mut this = Self {
            disc: None,
            obs_dim,
            demo_feats: Vec::with_capacity(m * f),
            demo_starts: Vec::with_capacity(demos.len() + 1),
            dims,
            mean,
            std,
            cfg,
        };
        this.demo_starts.push(0);
        let mut row = vec![0.0; f];
        for d in demos {
            for s in d.chunks_exact(obs_dim) {
                this.features_into(s, &mut row);
                this.demo_feats.extend_from_slice(&row);
            }
            this.demo_starts.push(this.demo_feats.len() / f);
        }
        if this.cfg.kind == RewardKind::Density {
            let c = &this.cfg.density;
            this.disc = Some(Discriminator::new(f, &c.hidden, c.lr, seed));
        }
        Ok(this)
    }

    /// As [`StateReward::new`] from a demo file's episodes (only their observations are read).
    pub fn from_demo_set(
        cfg: StateRewardConfig,
        demos: &DemoSet,
        seed: u64,
    ) -> Result<Self, LearnerError> {
        demos
            .validate()
            .map_err(|(e, m)| LearnerError::BadDemos(format!("episode {e}: {m}")))?;
        let eps: Vec<&[f64]> = demos
            .episodes
            .iter()
            .map(|e| e.observations.as_slice())
            .collect();
        Self::new(cfg, &eps, demos.header.obs_dim, &demos.header.task, seed)
    }

    /// Configuration.
    pub fn config(&self) -> &StateRewardConfig {
        &self.cfg
    }

    /// Observation dimension the model expects.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    /// Observation dims in φ.
    pub fn feature_dims(&self) -> &[usize] {
        &self.dims
    }

    /// Demo-state mean and floored std over the feature dims.
    pub fn standardisation(&self) -> (&[f64], &[f64]) {
        (&self.mean, &self.std)
    }

    /// The standardised demo states (M × feature dims) and the episode row boundaries.
    pub fn demo_features(&self) -> (&[f64], &[usize]) {
        (&self.demo_feats, &self.demo_starts)
    }

    /// The discriminator (kind = density).
    pub fn discriminator(&self) -> Option<&Discriminator> {
        self.disc.as_ref()
    }

    /// β_k (§11.1).
    pub fn beta(&self, k: u64) -> f64 {
        self.cfg.beta(k)
    }

    /// φ(s) of one full observation `s` (length obs_dim) into `out` (feature dims).
    pub fn features(&self, s: &[f64], out: &mut [f64]) {
        assert_eq!(s.len(), self.obs_dim, "observation length");
        self.features_into(s, out);
    }

    fn features_into(&self, s: &[f64], out: &mut [f64]) {
        for ((o, &i), (mu, sd)) in out
            .iter_mut()
            .zip(&self.dims)
            .zip(self.mean.iter().zip(&self.std))
        {
            *o = (s[i] - mu) / sd;
        }
    }

    /// φ of s_0..s_{T−1} of every trajectory, stacked (N × f), and the row boundaries.
    fn policy_features(&self, trajs: &[Trajectory]) -> (Vec<f64>, Vec<usize>) {
        let f = self.dims.len();
        let n: usize = trajs.iter().map(|t| t.len()).sum();
        let mut feats = vec![0.0; n * f];
        let mut starts = Vec::with_capacity(trajs.len() + 1);
        starts.push(0);
        let mut r = 0;
        for tr in trajs {
            for t in 0..tr.len() {
                let s = tr.obs(t);
                let out = &mut feats[r * f..(r + 1) * f];
                for ((o, &i), (mu, sd)) in out
                    .iter_mut()
                    .zip(&self.dims)
                    .zip(self.mean.iter().zip(&self.std))
                {
                    *o = (s[i] as f64 - mu) / sd;
                }
                r += 1;
            }
            starts.push(r);
        }
        (feats, starts)
    }

    fn check(&self, trajs: &[Trajectory]) -> Result<(), LearnerError> {
        for (j, tr) in trajs.iter().enumerate() {
            if tr.obs_dim != self.obs_dim {
                return Err(LearnerError::BadTrajectory(format!(
                    "trajectory {j}: observation dim {} but the demos have {}",
                    tr.obs_dim, self.obs_dim
                )));
            }
            tr.validate().map_err(LearnerError::BadTrajectory)?;
            let used = &tr.observations[..tr.len() * tr.obs_dim];
            if used.iter().any(|x| !x.is_finite()) || tr.rewards.iter().any(|x| !x.is_finite()) {
                return Err(LearnerError::BadTrajectory(format!(
                    "trajectory {j} holds a NaN or infinite state or reward"
                )));
            }
        }
        Ok(())
    }

    /// The shaped rewards of one batch (§11): `out[j][t] = r_t + β_k·u_t` for trajectory j,
    /// t = 0..T_j−1, with β_k = β0·λ1^k (`k` = the policy-update counter, starting at 0).
    ///
    /// For kind = density this first trains the discriminator (`density.steps` Adam steps on
    /// this batch's states against the demo states), then rewards the batch with it, so call
    /// it exactly once per iteration, in iteration order, for the run to be reproducible.
    /// The matching kinds are pure functions of the batch.
    pub fn shape(
        &mut self,
        k: u64,
        trajs: &[Trajectory],
    ) -> Result<(Vec<Vec<f64>>, StateRewardStats), LearnerError> {
        self.check(trajs)?;
        let beta = self.beta(k);
        let mut stats = StateRewardStats {
            beta,
            ..StateRewardStats::default()
        };
        let terms = self.compute_terms(trajs, true, &mut stats);
        let n_total: usize = trajs.iter().map(|t| t.len()).sum();
        let mut shaped = Vec::with_capacity(trajs.len());
        let (mut sum_shaping, mut sum_return) = (0.0, 0.0);
        for (tr, u) in trajs.iter().zip(&terms) {
            let r: Vec<f64> = tr
                .rewards
                .iter()
                .zip(u)
                .map(|(&r, &ut)| r as f64 + beta * ut)
                .collect();
            sum_shaping += u.iter().map(|ut| beta * ut).sum::<f64>();
            sum_return += r.iter().sum::<f64>();
            shaped.push(r);
        }
        if n_total > 0 {
            stats.mean_shaping = sum_shaping / n_total as f64;
        }
        if !trajs.is_empty() {
            stats.mean_shaped_return = sum_return / trajs.len() as f64;
        }
        Ok((shaped, stats))
    }

    /// The unscaled terms u_t of every trajectory (r̃_t = r_t + β_k·u_t) with the model as it
    /// is: no discriminator training, no state change. For diagnostics (e.g. on evaluation
    /// episodes) and tests.
    pub fn terms(&mut self, trajs: &[Trajectory]) -> Result<Vec<Vec<f64>>, LearnerError> {
        self.check(trajs)?;
        Ok(self.compute_terms(trajs, false, &mut StateRewardStats::default()))
    }

    /// u_t per trajectory, the sign folded in (−c_t for matching). With `train`, the
    /// discriminator is first trained on this batch (§11.2) and its statistics recorded.
    fn compute_terms(
        &mut self,
        trajs: &[Trajectory],
        train: bool,
        stats: &mut StateRewardStats,
    ) -> Vec<Vec<f64>> {
        let mut terms: Vec<Vec<f64>> = trajs.iter().map(|t| vec![0.0; t.len()]).collect();
        let n_total: usize = trajs.iter().map(|t| t.len()).sum();
        if self.cfg.kind == RewardKind::None || n_total == 0 {
            return terms;
        }
        let (feats, starts) = self.policy_features(trajs);
        match self.cfg.kind {
            RewardKind::None => {}
            RewardKind::Chamfer | RewardKind::Nearest | RewardKind::Dtw => {
                self.matching(&feats, &starts, &mut terms, stats);
            }
            RewardKind::Density => {
                let disc = self
                    .disc
                    .as_mut()
                    .expect("kind density has a discriminator");
                let c = &self.cfg.density;
                if train {
                    let TrainStats { loss_mean, .. } =
                        disc.train(&self.demo_feats, &feats, c.steps, c.batch_size);
                    stats.disc_loss = Some(loss_mean);
                }
                let z_pol = disc.logits_vec(&feats);
                if train {
                    let z_demo = disc.logits_vec(&self.demo_feats);
                    let (m, n) = (z_demo.len() as f64, z_pol.len() as f64);
                    // D > ½ ⇔ logit > 0.
                    let acc_demo = z_demo.iter().filter(|&&z| z > 0.0).count() as f64 / m;
                    let acc_pol = z_pol.iter().filter(|&&z| z < 0.0).count() as f64 / n;
                    stats.disc_acc = Some(0.5 * (acc_demo + acc_pol));
                    stats.disc_d_demo = Some(z_demo.iter().map(|&z| sigmoid(z)).sum::<f64>() / m);
                    stats.disc_d_policy = Some(z_pol.iter().map(|&z| sigmoid(z)).sum::<f64>() / n);
                }
                for (j, u) in terms.iter_mut().enumerate() {
                    for (ut, &z) in u.iter_mut().zip(&z_pol[starts[j]..starts[j + 1]]) {
                        *ut = match c.reward {
                            // 1 − D = σ(−z), without the cancellation of 1 − σ(z).
                            DensityReward::NegLogOneMinusD => -(sigmoid(-z) + 1e-8).ln(),
                            DensityReward::Logit => z,
                        };
                    }
                }
            }
        }
        terms
    }

    /// Matching costs of every trajectory, each on its own (threads over trajectories). The demo
    /// norms are computed once per call and each worker reuses one set of buffers.
    fn matching(
        &self,
        feats: &[f64],
        starts: &[usize],
        terms: &mut [Vec<f64>],
        stats: &mut StateRewardStats,
    ) {
        let f = self.dims.len();
        let kind = self.cfg.kind;
        let demos: Vec<&[f64]> = self
            .demo_starts
            .windows(2)
            .map(|w| &self.demo_feats[w[0] * f..w[1] * f])
            .collect();
        let demos = chamfer::DemoStates::new(&demos, f);
        // (costs, closest demo, distance) of trajectory j; empty trajectories cost nothing.
        let one = |s: &mut chamfer::Scratch, j: usize| -> (Vec<f64>, usize, f64) {
            let x = &feats[starts[j] * f..starts[j + 1] * f];
            let t_len = starts[j + 1] - starts[j];
            let mut c = vec![0.0; t_len];
            if t_len == 0 {
                return (c, usize::MAX, f64::NAN);
            }
            match kind {
                RewardKind::Chamfer => {
                    let b = demos.chamfer_costs(x, &mut c, s);
                    (c, b.demo, b.distance)
                }
                RewardKind::Dtw => {
                    let b = demos.dtw_costs(x, &mut c, s);
                    (c, b.demo, b.distance / t_len as f64)
                }
                _ => {
                    let total = demos.nearest_costs(x, &mut c, s);
                    (c, usize::MAX, total)
                }
            }
        };
        let results = par_map(terms.len(), self.cfg.threads, chamfer::Scratch::new, one);
        let (mut sum_d, mut n_d) = (0.0, 0usize);
        let mut closest = Vec::with_capacity(results.len());
        for (u, (c, d_star, dist)) in terms.iter_mut().zip(results) {
            for (ut, ct) in u.iter_mut().zip(&c) {
                *ut = -ct;
            }
            if !c.is_empty() {
                sum_d += dist;
                n_d += 1;
            }
            closest.push(d_star);
        }
        stats.mean_distance = (n_d > 0).then(|| sum_d / n_d as f64);
        if kind != RewardKind::Nearest {
            let mut distinct: Vec<usize> = closest
                .iter()
                .copied()
                .filter(|&d| d != usize::MAX)
                .collect();
            distinct.sort_unstable();
            distinct.dedup();
            stats.distinct_closest = Some(distinct.len());
            stats.closest_demo = closest;
        }
    }

    /// The whole state as bytes (`SOILSRW1` + postcard): configuration, standardisation, demo
    /// features and the discriminator (network, Adam, RNG).
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut out = STATE_REWARD_MAGIC.to_vec();
        out.extend(
            postcard::to_allocvec(self).expect("postcard encoding of plain data cannot fail"),
        );
        out
    }

    /// Restores a model written by [`StateReward::to_bytes`].
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, LearnerError> {
        let bad = |m: String| LearnerError::Checkpoint(m);
        if bytes.len() < STATE_REWARD_MAGIC.len()
            || &bytes[..STATE_REWARD_MAGIC.len()] != STATE_REWARD_MAGIC
        {
            return Err(bad(
                "not a state-reward checkpoint (no SOILSRW1 header)".into()
            ));
        }
        let (s, rest): (StateReward, _) =
            postcard::take_from_bytes(&bytes[STATE_REWARD_MAGIC.len()..])
                .map_err(|e| bad(format!("corrupt state-reward checkpoint: {e}")))?;
        if !rest.is_empty() {
            return Err(bad(format!(
                "corrupt state-reward checkpoint: {} trailing bytes",
                rest.len()
            )));
        }
        s.cfg.validate()?;
        let f = s.dims.len();
        let consistent = s.dims.iter().all(|&i| i < s.obs_dim)
            && s.mean.len() == f
            && s.std.len() == f
            && f > 0
            && s.demo_feats.len() == s.demo_starts.last().copied().unwrap_or(0) * f
            && s.demo_starts.first() == Some(&0)
            && s.demo_starts.windows(2).all(|w| w[0] <= w[1])
            && (s.cfg.kind == RewardKind::Density) == s.disc.is_some()
            && s.disc.as_ref().is_none_or(|d| d.input_dim() == f);
        if !consistent {
            return Err(bad(
                "corrupt state-reward checkpoint: inconsistent sizes".into()
            ));
        }
        Ok(s)
    }
}

/// Overwrites each trajectory's f32 rewards with its shaped rewards (for a learner that reads
/// `Trajectory::rewards`; keep a copy of the originals for the return statistics of §7.2).
pub fn write_rewards(trajs: &mut [Trajectory], shaped: &[Vec<f64>]) {
    assert_eq!(trajs.len(), shaped.len(), "one reward row per trajectory");
    for (tr, r) in trajs.iter_mut().zip(shaped) {
        assert_eq!(tr.rewards.len(), r.len(), "reward row length");
        for (dst, &x) in tr.rewards.iter_mut().zip(r) {
            *dst = x as f32;
        }
    }
}

/// `(0..n).map(f)` on up to `threads` scoped threads (0 = all cores), contiguous chunks, in
/// order; each thread passes its own `init()` state (scratch buffers) to every call. The output
/// does not depend on the thread count as long as `f` does not depend on the state's history.
fn par_map<S, T: Send>(
    n: usize,
    threads: usize,
    init: impl Fn() -> S + Sync,
    f: impl Fn(&mut S, usize) -> T + Sync,
) -> Vec<T> {
    let threads = if threads == 0 {
        std::thread::available_parallelism().map_or(1, |p| p.get())
    } else {
        threads
    };
    let threads = threads.min(n).max(1);
    if threads == 1 {
        let mut s = init();
        return (0..n).map(|j| f(&mut s, j)).collect();
    }
    let chunk = n.div_ceil(threads);
    let (f, init) = (&f, &init);
    std::thread::scope(|sc| {
        let handles: Vec<_> = (0..n)
            .step_by(chunk)
            .map(|lo| {
                sc.spawn(move || {
                    let mut s = init();
                    (lo..(lo + chunk).min(n))
                        .map(|j| f(&mut s, j))
                        .collect::<Vec<T>>()
                })
            })
            .collect();
        handles
            .into_iter()
            .flat_map(|h| h.join().expect("state-reward worker panicked"))
            .collect()
    })
}

/// One iteration of a state-only baseline as both trainers run it (serial and distributed):
/// the learner updates on a copy of τ_i with shaped rewards (§11); the returned row entries are
/// the baseline's statistics. k = the iteration index (β_k = β0·λ1^k).
pub fn shaped_batch(
    sr: &mut StateReward,
    k: u64,
    batch: &[Trajectory],
) -> Result<(Vec<Trajectory>, Vec<(&'static str, f64)>), LearnerError> {
    let (shaped, stats) = sr.shape(k, batch)?;
    let mut copy = batch.to_vec();
    write_rewards(&mut copy, &shaped);
    Ok((copy, stats.metrics()))
}

/// Both trainers' step for a §11 baseline, before the learner update: the shaped copy of
/// τ_i for the learner (None without a baseline) and the baseline's `sr_*` row entries.
pub fn shape_into_row(
    sr: Option<&mut StateReward>,
    k: u64,
    batch: &[Trajectory],
    row: &mut serde_json::Map<String, serde_json::Value>,
) -> Result<Option<Vec<Trajectory>>, LearnerError> {
    let Some(sr) = sr else { return Ok(None) };
    let (copy, stats) = shaped_batch(sr, k, batch)?;
    row.extend(
        stats
            .into_iter()
            .map(|(key, v)| (key.to_string(), serde_json::json!(v))),
    );
    Ok(Some(copy))
}

/// After the update on shaped rewards: the learner's return statistics become
/// `shaped_pol_mean`, and `stoc_pol_*` report the task's own return ([`true_return_stats`]).
pub fn report_true_returns(
    row: &mut serde_json::Map<String, serde_json::Value>,
    shaped_mean: f64,
    batch: &[Trajectory],
) {
    row.insert("shaped_pol_mean".into(), serde_json::json!(shaped_mean));
    row.extend(
        true_return_stats(batch)
            .into_iter()
            .map(|(key, v)| (key.to_string(), serde_json::json!(v))),
    );
}

/// The rollout statistics of §5.5 on the **true** rewards (the learner saw shaped ones):
/// `stoc_pol_mean/std/max/min`, which replace the learner's in the metrics row, so that every
/// method's curves report the task's own return.
pub fn true_return_stats(batch: &[Trajectory]) -> [(&'static str, f64); 4] {
    let rets: Vec<f64> = batch
        .iter()
        .map(|t| t.rewards.iter().map(|&r| r as f64).sum())
        .collect();
    let n = rets.len().max(1) as f64;
    let mean = rets.iter().sum::<f64>() / n;
    let std = (rets.iter().map(|r| (r - mean) * (r - mean)).sum::<f64>() / n).sqrt();
    let max = rets.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let min = rets.iter().copied().fold(f64::INFINITY, f64::min);
    [
        ("stoc_pol_mean", mean),
        ("stoc_pol_std", std),
        ("stoc_pol_max", max),
        ("stoc_pol_min", min),
    ]
}
