//! The state discriminator D_ψ(s) of the density-estimation baseline (algorithms spec §11.2).
//!
//! D_ψ(s) = σ(f_ψ(φ(s))) with f_ψ a soil-nn [`Mlp`] (hidden (64, 64) tanh, one linear output:
//! the logit). Trained with Adam on the binary cross-entropy of balanced minibatches, demo
//! states labelled 1 and current-batch policy states labelled 0. All randomness (init and
//! minibatch draws) comes from one Pcg64 held in the struct, so training is a deterministic
//! function of the seed and the data, and a serialised discriminator continues bit for bit.

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;
use serde::{Deserialize, Serialize};
use soil_nn::{Activation, Adam, Mlp, MlpWorkspace};

/// Numerically stable log(1 + e^z).
#[inline]
pub fn softplus(z: f64) -> f64 {
    z.max(0.0) + (-z.abs()).exp().ln_1p()
}

/// σ(z).
#[inline]
pub fn sigmoid(z: f64) -> f64 {
    if z >= 0.0 {
        1.0 / (1.0 + (-z).exp())
    } else {
        let e = z.exp();
        e / (1.0 + e)
    }
}

/// BCE of one logit z against label y ∈ {0, 1}: −y·log σ(z) − (1−y)·log(1 − σ(z))
/// = softplus(z) − y·z, which never takes the log of a rounded-to-zero probability.
#[inline]
pub fn bce_with_logit(z: f64, y: f64) -> f64 {
    softplus(z) - y * z
}

/// Results of one round of training.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct TrainStats {
    /// Minibatch BCE of the first step (before its update).
    pub loss_first: f64,
    /// Minibatch BCE averaged over all steps.
    pub loss_mean: f64,
    /// Minibatch BCE of the last step (before its update).
    pub loss_last: f64,
}

/// The discriminator of §11.2 with its optimiser and RNG.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Discriminator {
    net: Mlp,
    adam: Adam,
    rng: Pcg64,
    #[serde(skip)]
    scratch: Scratch,
}

/// Buffers reused across steps (not part of the state).
#[derive(Clone, Debug, Default)]
struct Scratch {
    ws: MlpWorkspace,
    grad: Vec<f64>,
    dout: Vec<f64>,
}

impl PartialEq for Discriminator {
    fn eq(&self, o: &Self) -> bool {
        self.net == o.net && self.adam == o.adam && self.rng == o.rng
    }
}

impl Discriminator {
    /// Network `input_dim → hidden… → 1` with tanh hidden layers and PyTorch-default init
    /// (soil-nn's), Adam at `lr`; init and minibatches from `Pcg64::seed_from_u64(seed)`.
    pub fn new(input_dim: usize, hidden: &[usize], lr: f64, seed: u64) -> Self {
        let mut rng = Pcg64::seed_from_u64(seed);
        let mut sizes = Vec::with_capacity(hidden.len() + 2);
        sizes.push(input_dim);
        sizes.extend_from_slice(hidden);
        sizes.push(1);
        let net = Mlp::new(&sizes, Activation::Tanh, &mut rng);
        let adam = Adam::new(net.num_params(), lr);
        Self {
            net,
            adam,
            rng,
            scratch: Scratch::default(),
        }
    }

    /// Input width.
    pub fn input_dim(&self) -> usize {
        self.net.input_dim()
    }

    /// The network (for inspection).
    pub fn net(&self) -> &Mlp {
        &self.net
    }

    /// Adam steps taken so far.
    pub fn steps_taken(&self) -> u64 {
        self.adam.steps()
    }

    /// `steps` Adam steps on balanced minibatches of `batch_size` rows (§11.2): the first
    /// `batch_size/2` drawn uniformly with replacement from `demo` (label 1), the rest from
    /// `policy` (label 0). Loss: mean BCE over the minibatch. Both inputs are standardised
    /// features, row-major with `input_dim` columns, non-empty.
    pub fn train(
        &mut self,
        demo: &[f64],
        policy: &[f64],
        steps: usize,
        batch_size: usize,
    ) -> TrainStats {
        let n = self.input_dim();
        let (m_demo, m_pol) = (demo.len() / n, policy.len() / n);
        assert!(
            m_demo > 0 && m_pol > 0,
            "discriminator training needs demo and policy states"
        );
        assert!(batch_size >= 2, "batch size");
        let n_demo = batch_size / 2;
        let mut stats = TrainStats::default();
        let Scratch { ws, grad, dout } = &mut self.scratch;
        grad.resize(self.net.num_params(), 0.0);
        dout.resize(batch_size, 0.0);
        let inv_b = 1.0 / batch_size as f64;
        for step in 0..steps {
            let input = ws.input_mut(self.net.layout(), batch_size);
            for (r, row) in input.chunks_exact_mut(n).enumerate() {
                let src = if r < n_demo {
                    let i = self.rng.random_range(0..m_demo);
                    &demo[i * n..(i + 1) * n]
                } else {
                    let i = self.rng.random_range(0..m_pol);
                    &policy[i * n..(i + 1) * n]
                };
                row.copy_from_slice(src);
            }
            let logits = self.net.layout().forward_prepared(self.net.params(), ws);
            let mut loss = 0.0;
            for (r, (&z, g)) in logits.iter().zip(dout.iter_mut()).enumerate() {
                let y = if r < n_demo { 1.0 } else { 0.0 };
                loss += bce_with_logit(z, y);
                // d/dz [softplus(z) − y·z] = σ(z) − y, averaged over the minibatch.
                *g = (sigmoid(z) - y) * inv_b;
            }
            loss *= inv_b;
            self.net.backward_overwrite(ws, dout, grad, None);
            self.adam.step(self.net.params_mut(), grad);
            if step == 0 {
                stats.loss_first = loss;
            }
            stats.loss_last = loss;
            stats.loss_mean += loss;
        }
        if steps > 0 {
            stats.loss_mean /= steps as f64;
        }
        stats
    }

    /// Logits f_ψ(φ(s)) of every row of `x` (batch × input_dim) into `out` (length batch).
    pub fn logits(&mut self, x: &[f64], out: &mut [f64]) {
        self.net.predict(x, out, &mut self.scratch.ws);
    }

    /// Logits of every row of `x`, allocated.
    pub fn logits_vec(&mut self, x: &[f64]) -> Vec<f64> {
        let mut out = vec![0.0; x.len() / self.input_dim()];
        self.logits(x, &mut out);
        out
    }
}
