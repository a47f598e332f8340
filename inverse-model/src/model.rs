//! h_φ(s_t, s_{t+1}) → a_t: K MLPs behind one input standardisation (algorithms spec §9.2).

use crate::buffer::ReplayBuffer;
use crate::config::{InputEncoding, InverseConfig};
use crate::InverseError;
use rand::Rng;
use serde::{Deserialize, Serialize};
use soil_nn::{Mlp, MlpWorkspace};

/// Rows per forward pass when predicting many pairs (bounds the workspace to a few MB).
pub const PREDICT_CHUNK: usize = 1024;

/// Per-dimension standardisation s̃ = (s − mean) / std (§9.2 "Input normalisation").
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Normalizer {
    mean: Vec<f64>,
    /// Already floored.
    std: Vec<f64>,
}

impl Normalizer {
    /// mean 0, std 1 (the state before the first fit).
    pub fn identity(obs_dim: usize) -> Self {
        Self {
            mean: vec![0.0; obs_dim],
            std: vec![1.0; obs_dim],
        }
    }

    /// From explicit statistics; `std` must be positive and both finite.
    pub fn new(mean: Vec<f64>, std: Vec<f64>) -> Result<Self, InverseError> {
        if mean.len() != std.len() {
            return Err(InverseError::Dims(format!(
                "normalizer mean has {} dims, std {}",
                mean.len(),
                std.len()
            )));
        }
        if !mean.iter().all(|x| x.is_finite()) || !std.iter().all(|s| s.is_finite() && *s > 0.0) {
            return Err(InverseError::Config(
                "normalizer needs finite means and positive finite stds".into(),
            ));
        }
        Ok(Self { mean, std })
    }

    /// Population mean and std over the buffer's states (each state row once, see
    /// [`ReplayBuffer::for_each_state`]), two passes in f64, std floored at `floor`.
    /// Identity for an empty buffer.
    pub fn fit(buffer: &ReplayBuffer, floor: f64) -> Self {
        let n = buffer.obs_dim();
        if buffer.is_empty() {
            return Self::identity(n);
        }
        let mut sum = vec![0.0f64; n];
        let mut count = 0usize;
        buffer.for_each_state(|row| {
            for (a, &x) in sum.iter_mut().zip(row) {
                *a += x as f64;
            }
            count += 1;
        });
        let mean: Vec<f64> = sum.iter().map(|s| s / count as f64).collect();
        let mut sq = vec![0.0f64; n];
        buffer.for_each_state(|row| {
            for ((a, &x), &mu) in sq.iter_mut().zip(row).zip(&mean) {
                let d = x as f64 - mu;
                *a += d * d;
            }
        });
        let std = sq
            .iter()
            .map(|v| (v / count as f64).sqrt().max(floor))
            .collect();
        Self { mean, std }
    }

    /// Per-dimension mean.
    pub fn mean(&self) -> &[f64] {
        &self.mean
    }
    /// Per-dimension std (floored).
    pub fn std(&self) -> &[f64] {
        &self.std
    }
    /// State dimension.
    pub fn dim(&self) -> usize {
        self.mean.len()
    }
}

/// Scratch space for batched prediction.
#[derive(Clone, Debug, Default)]
pub struct PredictWorkspace {
    pub(crate) mlp: MlpWorkspace,
    pub(crate) x: Vec<f64>,
}

impl PredictWorkspace {
    /// Empty workspace.
    pub fn new() -> Self {
        Self::default()
    }
}

/// The inverse dynamics model: K ≥ 1 networks on the encoded pair, prediction = their mean.
#[derive(Clone, Debug, PartialEq)]
pub struct InverseModel {
    pub(crate) obs_dim: usize,
    pub(crate) act_dim: usize,
    pub(crate) encoding: InputEncoding,
    pub(crate) members: Vec<Mlp>,
    pub(crate) normalizer: Normalizer,
}

impl InverseModel {
    /// K = `rngs.len()` independently initialised members (U(±1/√fan_in), §9.2 "Init"),
    /// member k drawn from `rngs[k]`; identity normalizer.
    pub fn new<R: Rng>(
        cfg: &InverseConfig,
        obs_dim: usize,
        act_dim: usize,
        rngs: &mut [R],
    ) -> Self {
        let sizes = cfg.layer_sizes(obs_dim, act_dim);
        let members = rngs
            .iter_mut()
            .map(|r| Mlp::new(&sizes, cfg.activation, r))
            .collect();
        Self {
            obs_dim,
            act_dim,
            encoding: cfg.input,
            members,
            normalizer: Normalizer::identity(obs_dim),
        }
    }

    /// State dimension n.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }
    /// Action dimension m.
    pub fn act_dim(&self) -> usize {
        self.act_dim
    }
    /// Network input width: 2n, or 3n for [`InputEncoding::HistoryDelta`].
    pub fn input_dim(&self) -> usize {
        self.encoding.states() * self.obs_dim
    }
    /// Input encoding.
    pub fn encoding(&self) -> InputEncoding {
        self.encoding
    }
    /// The K networks.
    pub fn members(&self) -> &[Mlp] {
        &self.members
    }
    /// The input standardisation in use.
    pub fn normalizer(&self) -> &Normalizer {
        &self.normalizer
    }
    /// Replace the input standardisation (dimension must match).
    pub fn set_normalizer(&mut self, normalizer: Normalizer) -> Result<(), InverseError> {
        if normalizer.dim() != self.obs_dim {
            return Err(InverseError::Dims(format!(
                "normalizer has {} dims, model {}",
                normalizer.dim(),
                self.obs_dim
            )));
        }
        self.normalizer = normalizer;
        Ok(())
    }

    /// Writes the network input for one transition (length [`InverseModel::input_dim`]) into
    /// `out`; `s_prev` is read only by [`InputEncoding::HistoryDelta`].
    #[inline]
    pub fn encode<T: Copy + Into<f64>>(
        &self,
        s_prev: &[T],
        s: &[T],
        s_next: &[T],
        out: &mut [f64],
    ) {
        let n = self.obs_dim;
        assert!(
            s.len() == n && s_next.len() == n && out.len() == self.input_dim(),
            "encode: lengths"
        );
        let (mean, std) = (&self.normalizer.mean, &self.normalizer.std);
        let z = |x: T, i: usize| (x.into() - mean[i]) / std[i];
        let (lo, rest) = out.split_at_mut(n);
        for i in 0..n {
            let a = z(s[i], i);
            let b = z(s_next[i], i);
            lo[i] = a;
            rest[i] = match self.encoding {
                InputEncoding::ConcatDelta | InputEncoding::HistoryDelta => b - a,
                InputEncoding::Concat => b,
            };
        }
        if self.encoding == InputEncoding::HistoryDelta {
            assert_eq!(s_prev.len(), n, "encode: s_prev length");
            for i in 0..n {
                rest[n + i] = lo[i] - z(s_prev[i], i);
            }
        }
    }

    /// Mean prediction for already encoded inputs `x` (rows × input_dim) into `out` (rows × m).
    pub fn predict_encoded(&self, x: &[f64], out: &mut [f64], ws: &mut MlpWorkspace) {
        let (d, m) = (self.input_dim(), self.act_dim);
        assert_eq!(x.len() % d, 0, "input length");
        let rows = x.len() / d;
        assert_eq!(out.len(), rows * m, "output length");
        let k = self.members.len();
        for (xc, oc) in x
            .chunks(PREDICT_CHUNK * d)
            .zip(out.chunks_mut(PREDICT_CHUNK * m))
        {
            for (j, net) in self.members.iter().enumerate() {
                let y = net.forward(xc, ws);
                if j == 0 {
                    oc.copy_from_slice(y);
                } else {
                    for (o, &v) in oc.iter_mut().zip(y) {
                        *o += v;
                    }
                }
            }
            if k > 1 {
                let kf = k as f64;
                for o in oc.iter_mut() {
                    *o /= kf;
                }
            }
        }
    }

    /// Predicted actions for pairs (s_t row i of `s`, s_{t+1} row i of `s_next`), rows × n each,
    /// into `out` (rows × m): the mean over the members.
    pub fn predict_with(
        &self,
        s: &[f64],
        s_next: &[f64],
        out: &mut [f64],
        ws: &mut PredictWorkspace,
    ) {
        self.predict_impl(None, s, s_next, out, ws);
    }

    /// [`InverseModel::predict_with`] with a fresh workspace.
    pub fn predict(&self, s: &[f64], s_next: &[f64], out: &mut [f64]) {
        self.predict_with(s, s_next, out, &mut PredictWorkspace::new());
    }

    /// Prediction of member `k` alone.
    pub fn predict_member(&self, k: usize, s: &[f64], s_next: &[f64], out: &mut [f64]) {
        self.predict_impl(Some(k), s, s_next, out, &mut PredictWorkspace::new());
    }

    fn predict_impl(
        &self,
        member: Option<usize>,
        s: &[f64],
        s_next: &[f64],
        out: &mut [f64],
        ws: &mut PredictWorkspace,
    ) {
        let (n, m) = (self.obs_dim, self.act_dim);
        assert_eq!(s.len(), s_next.len(), "s and s_next rows");
        assert_eq!(s.len() % n, 0, "state length");
        let rows = s.len() / n;
        assert_eq!(out.len(), rows * m, "output length");
        let d = self.input_dim();
        ws.x.resize(rows * d, 0.0);
        for i in 0..rows {
            let (si, sn) = (&s[i * n..(i + 1) * n], &s_next[i * n..(i + 1) * n]);
            self.encode(si, si, sn, &mut ws.x[i * d..(i + 1) * d]);
        }
        match member {
            None => self.predict_encoded(&ws.x, out, &mut ws.mlp),
            Some(k) => {
                for (xc, oc) in
                    ws.x.chunks(PREDICT_CHUNK * d)
                        .zip(out.chunks_mut(PREDICT_CHUNK * m))
                {
                    oc.copy_from_slice(self.members[k].forward(xc, &mut ws.mlp));
                }
            }
        }
    }
}
