//! Behaviour-cloning pre-training of DAPG/BCRL (algorithms §6.2, transforms §1.3).

use rand::Rng;
use serde::{Deserialize, Serialize};
use soil_nn::{Adam, GaussianPolicy};
use soil_protocol::demos::DemoSet;

use crate::LearnerError;

/// BC constants (hand_dapg: `bc_epochs` 5, `bc_batch_size` 32, `bc_learn_rate` 1e-3).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BcConfig {
    /// Epochs.
    pub epochs: usize,
    /// Minibatch size.
    pub batch_size: usize,
    /// Adam learning rate.
    pub lr: f64,
}

impl Default for BcConfig {
    fn default() -> Self {
        Self {
            epochs: 5,
            batch_size: 32,
            lr: 1e-3,
        }
    }
}

/// What BC reports.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BcStats {
    /// MSE on all demo samples after the transforms are set, before training.
    pub loss_before: f64,
    /// MSE on all demo samples after training.
    pub loss_after: f64,
    /// Adam steps taken (epochs · floor(M/32)).
    pub steps: usize,
    /// Number of demo samples M.
    pub num_samples: usize,
}

/// Per-dimension mean and population std (ddof 0) of a row-major (rows × d) matrix.
pub fn column_mean_std(x: &[f64], d: usize) -> (Vec<f64>, Vec<f64>) {
    let rows = x.len() / d;
    let mut mean = vec![0.0; d];
    for r in x.chunks_exact(d) {
        for (m, v) in mean.iter_mut().zip(r) {
            *m += v;
        }
    }
    mean.iter_mut().for_each(|m| *m /= rows.max(1) as f64);
    let mut var = vec![0.0; d];
    for r in x.chunks_exact(d) {
        for ((s, v), m) in var.iter_mut().zip(r).zip(&mean) {
            *s += (v - m) * (v - m);
        }
    }
    (
        mean,
        var.iter()
            .map(|s| (s / rows.max(1) as f64).sqrt())
            .collect(),
    )
}

/// BC pre-training (§6.2): transforms from all demo samples (§1.3; population std), then
/// `ℓ ← log(std(actions) + 1e-12)` (clamped), then `epochs · floor(M/32)` Adam steps on the
/// MSE of the mean action, each minibatch drawn with replacement. Refuses state-only demos.
pub fn bc_pretrain<R: Rng + ?Sized>(
    policy: &mut GaussianPolicy,
    demos: &DemoSet,
    cfg: &BcConfig,
    rng: &mut R,
) -> Result<BcStats, LearnerError> {
    let (n, m) = (policy.obs_dim(), policy.act_dim());
    let h = &demos.header;
    if h.obs_dim != n || h.act_dim != m {
        return Err(LearnerError::Dims {
            what: "demo set".into(),
            expected: (n, m),
            got: (h.obs_dim, h.act_dim),
        });
    }
    if !h.has_actions {
        return Err(LearnerError::DemosWithoutActions { episode: 0 });
    }
    demos
        .validate()
        .map_err(|(i, e)| LearnerError::BadDemos(format!("episode {i}: {e}")))?;
    let mut obs = Vec::with_capacity(demos.total_steps() * n);
    let mut act = Vec::with_capacity(demos.total_steps() * m);
    for (i, ep) in demos.episodes.iter().enumerate() {
        let a = ep
            .actions
            .as_ref()
            .ok_or(LearnerError::DemosWithoutActions { episode: i })?;
        obs.extend_from_slice(&ep.observations);
        act.extend_from_slice(a);
    }
    if act.is_empty() {
        return Err(LearnerError::BadDemos("no demo samples".into()));
    }
    Ok(bc_on_samples(
        policy,
        &obs,
        &act,
        LogStd::FromActions,
        cfg,
        rng,
    ))
}

/// What BC does with the policy's ℓ.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LogStd {
    /// ℓ = log(std(a) + 1e-12) (§6.2: DAPG, whose actions are the demonstrator's).
    FromActions,
    /// ℓ as it is: labels' spread is the inverse model's, not the demonstrator's noise.
    Keep,
}

/// The training half of [`bc_pretrain`] on row-major samples (`obs` M × n, `act` M × m, M > 0,
/// dimensions checked by the caller): also SOIL's warm start on labelled pairs (§9.4 (b)).
pub fn bc_on_samples<R: Rng + ?Sized>(
    policy: &mut GaussianPolicy,
    obs: &[f64],
    act: &[f64],
    log_std: LogStd,
    cfg: &BcConfig,
    rng: &mut R,
) -> BcStats {
    let (n, m) = (policy.obs_dim(), policy.act_dim());
    let num = act.len() / m;
    debug_assert!(num > 0 && obs.len() == num * n);

    // §1.3: transforms from the demos, then (DAPG) ℓ = log(std(a) + 1e-12), clamped at −3.
    let (in_shift, in_scale) = column_mean_std(obs, n);
    let (out_shift, out_scale) = column_mean_std(act, m);
    policy
        .set_transforms(&in_shift, &in_scale, &out_shift, &out_scale)
        .expect("dimensions checked");
    if log_std == LogStd::FromActions {
        let l: Vec<f64> = out_scale.iter().map(|s| (s + 1e-12).ln()).collect();
        policy.set_log_std(&l);
    }

    let loss_before = policy.grad_mse(obs, act).0;
    let bsz = cfg.batch_size.max(1);
    let steps_per_epoch = num / bsz;
    let mut opt = Adam::new(policy.num_params(), cfg.lr);
    let mut theta = policy.params().to_vec();
    let mut grad = vec![0.0; policy.num_params()];
    let (mut xb, mut yb) = (vec![0.0; bsz * n], vec![0.0; bsz * m]);
    for _ in 0..cfg.epochs {
        for _ in 0..steps_per_epoch {
            for r in 0..bsz {
                let i = rng.random_range(0..num);
                xb[r * n..(r + 1) * n].copy_from_slice(&obs[i * n..(i + 1) * n]);
                yb[r * m..(r + 1) * m].copy_from_slice(&act[i * m..(i + 1) * m]);
            }
            grad.fill(0.0);
            policy.accumulate_grad_mse(&xb, &yb, &mut grad); // ℓ block is zero under MSE
            opt.step(&mut theta, &grad);
            policy.set_params(&theta);
        }
    }
    let loss_after = policy.grad_mse(obs, act).0;
    BcStats {
        loss_before,
        loss_after,
        steps: cfg.epochs * steps_per_epoch,
        num_samples: num,
    }
}
