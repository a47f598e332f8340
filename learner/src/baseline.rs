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
        Self {
            hidden: vec![128, 128],
            lr: 1e-3,
            reg_coef: 1e-3,
            batch_size: 64,
            epochs: 2,
        }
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
    assert_eq!(
        obs.len(),
        total * obs_dim,
        "observations and path offsets disagree"
    );
    out.clear();
    out.resize(total * w, 0.0);
    for p in path_starts.windows(2) {
        for (t, i) in (p[0]..p[1]).enumerate() {
            feature_row(
                &obs[i * obs_dim..(i + 1) * obs_dim],
                t,
                &mut out[i * w..(i + 1) * w],
            );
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

/// Values below this magnitude are set to 0 by [`flush_tiny`].
pub const FLUSH_BELOW: f64 = 1e-100;

/// `x ← 0` where `|x| < 1e-100`; returns how many were changed.
pub fn flush_tiny(xs: &mut [f64]) -> usize {
    let mut n = 0;
    for x in xs {
        if x.abs() < FLUSH_BELOW && *x != 0.0 {
            *x = 0.0;
            n += 1;
        }
    }
    n
}

/// Adam's state field for field, to rebuild an [`Adam`] with flushed moments through its serde
/// form (the moments have no public setter).
#[derive(Serialize)]
struct AdamImage<'a> {
    lr: f64,
    beta1: f64,
    beta2: f64,
    eps: f64,
    weight_decay: f64,
    m: &'a [f64],
    v: &'a [f64],
    t: u64,
}

/// Numerical hygiene, not part of the algorithm. Under L2 weight decay the weights of a dead
/// ReLU unit (zero data gradient) shrink geometrically, and their Adam moments with them, into
/// the subnormal range; there every arithmetic operation costs ~100 cycles on x86 and a stuck
/// first moment never reaches 0 (0.9 · 4·2⁻¹⁰⁷⁴ rounds back to 4·2⁻¹⁰⁷⁴). Values below 1e-100
/// have no effect on any output or step (ε = 1e-8 dominates √v), so they are set to 0 — a
/// fixed point of the Adam update with zero gradient. Returns the number of values changed.
pub fn flush_tiny_state(net: &mut Mlp, opt: &mut Adam) -> usize {
    let mut n = flush_tiny(net.params_mut());
    let tiny = |v: &[f64]| v.iter().any(|x| x.abs() < FLUSH_BELOW && *x != 0.0);
    if tiny(opt.first_moment()) || tiny(opt.second_moment()) {
        let (mut m, mut v) = (opt.first_moment().to_vec(), opt.second_moment().to_vec());
        n += flush_tiny(&mut m) + flush_tiny(&mut v);
        let image = AdamImage {
            lr: opt.lr,
            beta1: opt.beta1,
            beta2: opt.beta2,
            eps: opt.eps,
            weight_decay: opt.weight_decay,
            m: &m,
            v: &v,
            t: opt.steps(),
        };
        let rebuilt = postcard::to_allocvec(&image)
            .ok()
            .and_then(|b| postcard::from_bytes::<Adam>(&b).ok());
        match rebuilt {
            // accept only an exact rebuild (guards against a change of Adam's serde layout)
            Some(a)
                if a.first_moment() == &m[..]
                    && a.second_moment() == &v[..]
                    && a.steps() == opt.steps()
                    && (a.lr, a.beta1, a.beta2, a.eps, a.weight_decay)
                        == (opt.lr, opt.beta1, opt.beta2, opt.eps, opt.weight_decay) =>
            {
                *opt = a
            }
            _ => tracing::warn!("cannot rebuild the Adam state to flush tiny moments; subnormals may slow the value fit"),
        }
    }
    n
}

/// `Σ(R − V)² / (ΣR² + 1e-8)` (§4, mjrl's VF_error).
pub fn vf_error(returns: &[f64], values: &[f64]) -> f64 {
    let num: f64 = returns
        .iter()
        .zip(values)
        .map(|(r, v)| (r - v) * (r - v))
        .sum();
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
        self.net == o.net
            && self.opt == o.opt
            && self.batch_size == o.batch_size
            && self.epochs == o.epochs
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
        Self {
            net,
            opt,
            batch_size: cfg.batch_size.max(1),
            epochs: cfg.epochs,
            ws: Workspace::default(),
        }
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
        paths
            .iter()
            .map(|p| self.predict(&path_features(p)))
            .collect()
    }

    /// Fit to the returns (§4); returns `(VF_error_before, VF_error_after)`.
    pub fn fit<R: Rng + ?Sized>(
        &mut self,
        features: &[f64],
        returns: &[f64],
        rng: &mut R,
    ) -> (f64, f64) {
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
        flush_tiny_state(&mut self.net, &mut self.opt);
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
                mse_step(
                    &mut self.net,
                    &mut self.opt,
                    &ws.xb,
                    &ws.yb,
                    MseReduction::MeanOverElements,
                    &mut ws.mse,
                );
            }
        }
        flush_tiny_state(&mut self.net, &mut self.opt);
        let mut after = std::mem::take(&mut self.ws.after);
        self.predict_into(features, &mut after);
        let err_after = vf_error(returns, &after);
        self.ws.after = after;
        (err_before, err_after)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_pcg::Pcg64;

    #[test]
    fn dead_weights_under_weight_decay_never_go_subnormal() {
        // A net whose weights get zero data gradient: only the L2 term acts, as on a dead ReLU
        // unit. Without the flush the weights and moments decay into the subnormal range.
        let mut rng = Pcg64::seed_from_u64(1);
        let net0 = Mlp::new(&[3, 4, 1], Activation::Relu, &mut rng);
        let zero = vec![0.0; net0.num_params()];
        let run = |flush: bool| {
            let mut net = net0.clone();
            let mut opt = Adam::new(net.num_params(), 1e-3).with_weight_decay(1e-3);
            let mut seen_subnormal = false;
            for step in 0..40_000 {
                opt.step(net.params_mut(), &zero);
                if flush && step % 1248 == 0 {
                    flush_tiny_state(&mut net, &mut opt);
                }
                let all = net
                    .params()
                    .iter()
                    .chain(opt.first_moment())
                    .chain(opt.second_moment());
                seen_subnormal |= all.clone().any(|x| x.is_subnormal());
            }
            (seen_subnormal, net, opt)
        };
        let (without, _, _) = run(false);
        assert!(
            without,
            "the scenario does reach subnormals without the flush"
        );
        let (with, net, opt) = run(true);
        assert!(!with, "no subnormal value with the flush");
        assert_eq!(
            opt.steps(),
            40_000,
            "the rebuilt optimiser keeps its step count"
        );
        assert!(net
            .params()
            .iter()
            .all(|&p| p == 0.0 || p.abs() >= FLUSH_BELOW));
    }

    #[test]
    fn flush_keeps_everything_else() {
        let mut rng = Pcg64::seed_from_u64(2);
        let mut net = Mlp::new(&[2, 3, 1], Activation::Relu, &mut rng);
        let mut opt = Adam::new(net.num_params(), 1e-3).with_weight_decay(1e-3);
        let g: Vec<f64> = (0..net.num_params())
            .map(|i| if i == 3 { 1e-200 } else { 0.1 * i as f64 })
            .collect();
        opt.step(net.params_mut(), &g);
        net.params_mut()[5] = 1e-150;
        let (p0, m0, v0) = (
            net.params().to_vec(),
            opt.first_moment().to_vec(),
            opt.second_moment().to_vec(),
        );
        assert!(flush_tiny_state(&mut net, &mut opt) >= 1);
        for i in 0..p0.len() {
            let want = |x: f64| if x.abs() < FLUSH_BELOW { 0.0 } else { x };
            assert_eq!(net.params()[i], want(p0[i]));
            assert_eq!(opt.first_moment()[i], want(m0[i]));
            assert_eq!(opt.second_moment()[i], want(v0[i]));
        }
        assert_eq!(net.params()[5], 0.0);
        assert_eq!((opt.steps(), opt.lr, opt.weight_decay), (1, 1e-3, 1e-3));
    }
}
