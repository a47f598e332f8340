//! The MLP value baseline of mjrl (algorithms §4).
//!
//! Features `clip(s, −10, 10)/10 ⊕ [t/1000, (t/1000)², (t/1000)³, (t/1000)⁴]` (t = 0-based step
//! in the path), Linear(n+4 → 128)–ReLU–Linear(128 → 128)–ReLU–Linear(128 → 1), PyTorch default
//! init, MSE to the Monte-Carlo returns, Adam lr 1e-3 with L2 weight decay 1e-3 (biases
//! included), 2 epochs of `floor(N/64) − 1` minibatches of 64 from a fresh permutation.

use rand::seq::SliceRandom;
use rand::Rng;
use serde::{Deserialize, Serialize};
use soil_nn::{mse_step, Activation, Adam, Mlp, MlpWorkspace, MseReduction, MseWorkspace};
use soil_protocol::Trajectory;

/// Baseline hyperparameters (mjrl defaults, §4 / §6.4).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BaselineConfig {
    /// Hidden sizes (128, 128).
    pub hidden: Vec<usize>,
    /// Adam learning rate (`vf_learn_rate` 1e-3).
    pub lr: f64,
    /// L2 weight decay (`reg_coef` 1e-3).
    pub reg_coef: f64,
    /// Minibatch size (`vf_batch_size` 64).
    pub batch_size: usize,
    /// Epochs per fit (`vf_epochs` 2).
    pub epochs: usize,
}

impl Default for BaselineConfig {
    fn default() -> Self {
        Self { hidden: vec![128, 128], lr: 1e-3, reg_coef: 1e-3, batch_size: 64, epochs: 2 }
    }
}

/// Number of time features appended to the observation.
pub const TIME_FEATURES: usize = 4;

/// The baseline input of one sample (§4) into `out` (length n + 4).
#[inline]
pub fn feature_row(s: &[f64], t: usize, out: &mut [f64]) {
    let n = s.len();
    for (o, &x) in out[..n].iter_mut().zip(s) {
        *o = x.clamp(-10.0, 10.0) / 10.0;
    }
    let tt = t as f64 / 1000.0;
    out[n] = tt;
    out[n + 1] = tt * tt;
    out[n + 2] = tt * tt * tt;
    out[n + 3] = tt * tt * tt * tt;
}

/// Features of a batch: `obs` (N × n) split into paths by `path_starts` (P + 1 offsets); the
/// result is N × (n + 4), written into `out`.
pub fn features_into(obs: &[f64], obs_dim: usize, path_starts: &[usize], out: &mut Vec<f64>) {
    let w = obs_dim + TIME_FEATURES;
    let total = *path_starts.last().unwrap_or(&0);
    assert_eq!(obs.len(), total * obs_dim, "observations and path offsets disagree");
    out.clear();
    out.resize(total * w, 0.0);
    for p in path_starts.windows(2) {
        for (t, i) in (p[0]..p[1]).enumerate() {
            feature_row(&obs[i * obs_dim..(i + 1) * obs_dim], t, &mut out[i * w..(i + 1) * w]);
        }
    }
}

/// Features of one trajectory's steps 0..T−1 (T × (n + 4)).
pub fn path_features(path: &Trajectory) -> Vec<f64> {
    let n = path.obs_dim;
    let w = n + TIME_FEATURES;
    let mut out = vec![0.0; path.len() * w];
    let mut s = vec![0.0; n];
    for t in 0..path.len() {
        for (d, &x) in s.iter_mut().zip(path.obs(t)) {
            *d = x as f64;
        }
        feature_row(&s, t, &mut out[t * w..(t + 1) * w]);
    }
    out
}

/// `Σ(R − V)² / (ΣR² + 1e-8)` (§4, mjrl's VF_error).
pub fn vf_error(returns: &[f64], values: &[f64]) -> f64 {
    let num: f64 = returns.iter().zip(values).map(|(r, v)| (r - v) * (r - v)).sum();
    let den: f64 = returns.iter().map(|r| r * r).sum();
    num / (den + 1e-8)
}

#[derive(Clone, Debug, Default)]
struct Workspace {
    mse: MseWorkspace,
    predict: MlpWorkspace,
    perm: Vec<usize>,
    xb: Vec<f64>,
    yb: Vec<f64>,
    after: Vec<f64>,
}

/// Rows per forward call in [`MlpBaseline::predict_into`] (activations of 512 rows of the
/// 128-wide network ≈ 1.2 MB stay in L2; one 40 000-row call streams ≈ 96 MB).
const PREDICT_ROWS: usize = 512;

/// The value function V(s, t) and its persistent Adam state.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct MlpBaseline {
    net: Mlp,
    opt: Adam,
    batch_size: usize,
    epochs: usize,
    #[serde(skip)]
    ws: Workspace,
}

impl PartialEq for MlpBaseline {
    fn eq(&self, o: &Self) -> bool {
        self.net == o.net && self.opt == o.opt && self.batch_size == o.batch_size && self.epochs == o.epochs
    }
}

impl MlpBaseline {
    /// New baseline for observations of dimension `obs_dim`, PyTorch default init from `rng`.
    pub fn new<R: Rng + ?Sized>(obs_dim: usize, cfg: &BaselineConfig, rng: &mut R) -> Self {
        let mut sizes = vec![obs_dim + TIME_FEATURES];
        sizes.extend_from_slice(&cfg.hidden);
        sizes.push(1);
        let net = Mlp::new(&sizes, Activation::Relu, rng);
        let opt = Adam::new(net.num_params(), cfg.lr).with_weight_decay(cfg.reg_coef);
        Self { net, opt, batch_size: cfg.batch_size.max(1), epochs: cfg.epochs, ws: Workspace::default() }
    }

    /// The network (input n + 4, output 1).
    pub fn net(&self) -> &Mlp {
        &self.net
    }

    /// The Adam state (its step count tells how many minibatch steps were run).
    pub fn optimizer(&self) -> &Adam {
        &self.opt
    }

    /// Input width n + 4.
    pub fn input_dim(&self) -> usize {
        self.net.input_dim()
    }

    /// Minibatch steps per epoch for N samples: `floor(N/64) − 1` (§4, one fewer than a pass).
    pub fn steps_per_epoch(&self, n: usize) -> usize {
        (n / self.batch_size).saturating_sub(1)
    }

    /// V for a feature batch (N × (n + 4)) into `out` (resized to N).
    pub fn predict_into(&mut self, features: &[f64], out: &mut Vec<f64>) {
        let w = self.input_dim();
        assert_eq!(features.len() % w, 0, "features: N × (n + 4)");
        out.clear();
        // Blocks of PREDICT_ROWS rows keep the forward pass's activations in cache.
        for block in features.chunks(PREDICT_ROWS * w) {
            out.extend_from_slice(self.net.forward(block, &mut self.ws.predict));
        }
    }

    /// V for a feature batch (N × (n + 4)).
    pub fn predict(&mut self, features: &[f64]) -> Vec<f64> {
        let mut out = Vec::new();
        self.predict_into(features, &mut out);
        out
    }

    /// V(s_t, t) for t = 0..T−1 of every path.
    pub fn predict_paths(&mut self, paths: &[Trajectory]) -> Vec<Vec<f64>> {
        paths.iter().map(|p| self.predict(&path_features(p))).collect()
    }

    /// Fit to the returns (§4); returns `(VF_error_before, VF_error_after)`.
    pub fn fit<R: Rng + ?Sized>(&mut self, features: &[f64], returns: &[f64], rng: &mut R) -> (f64, f64) {
        let before = self.predict(features);
        self.fit_with_predictions(features, returns, &before, rng)
    }

    /// As [`MlpBaseline::fit`], with the predictions of the current network on `features`
    /// already at hand (the learner computed them for GAE, §7.1 step 3).
    pub fn fit_with_predictions<R: Rng + ?Sized>(
        &mut self,
        features: &[f64],
        returns: &[f64],
        before: &[f64],
        rng: &mut R,
    ) -> (f64, f64) {
        let w = self.input_dim();
        let n = returns.len();
        assert_eq!(features.len(), n * w, "features: N × (n + 4)");
        assert_eq!(before.len(), n, "one prediction per sample");
        let err_before = vf_error(returns, before);
        let bsz = self.batch_size;
        let steps = self.steps_per_epoch(n);
        let ws = &mut self.ws;
        ws.xb.resize(bsz * w, 0.0);
        ws.yb.resize(bsz, 0.0);
        for _ in 0..self.epochs {
            ws.perm.clear();
            ws.perm.extend(0..n);
            ws.perm.shuffle(rng);
            for mb in 0..steps {
                let idx = &ws.perm[mb * bsz..(mb + 1) * bsz];
                for (r, &i) in idx.iter().enumerate() {
                    ws.xb[r * w..(r + 1) * w].copy_from_slice(&features[i * w..(i + 1) * w]);
                    ws.yb[r] = returns[i];
                }
                mse_step(&mut self.net, &mut self.opt, &ws.xb, &ws.yb, MseReduction::MeanOverElements, &mut ws.mse);
            }
        }
        let mut after = std::mem::take(&mut self.ws.after);
        self.predict_into(features, &mut after);
        let err_after = vf_error(returns, &after);
        self.ws.after = after;
        (err_before, err_after)
    }
}
