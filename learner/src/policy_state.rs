//! A plain, format-agnostic image of a [`GaussianPolicy`] for checkpoints (the policy's own
//! serde form is the lenient expert JSON, which non-self-describing formats such as postcard
//! cannot read).

use serde::{Deserialize, Serialize};
use soil_nn::{GaussianPolicy, LayerJson, PolicyError, PolicyJson};

/// Everything that defines a policy: architecture, θ, the ℓ clamp and the fixed transforms.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PolicyState {
    /// Task name.
    pub task: String,
    /// Layer sizes, input first.
    pub layer_sizes: Vec<usize>,
    /// Hidden nonlinearity name (`tanh`).
    pub nonlinearity: String,
    /// θ = [W¹, b¹, …, ℓ] (spec §1.1 order).
    pub theta: Vec<f64>,
    /// Lower clamp of ℓ.
    pub min_log_std: f64,
    /// Input shift.
    pub in_shift: Vec<f64>,
    /// Input scale.
    pub in_scale: Vec<f64>,
    /// Output shift.
    pub out_shift: Vec<f64>,
    /// Output scale.
    pub out_scale: Vec<f64>,
}

impl PolicyState {
    /// Image of `p`.
    pub fn of(p: &GaussianPolicy) -> Self {
        Self {
            task: p.task().to_string(),
            layer_sizes: p.layer_sizes().to_vec(),
            nonlinearity: p.layout().activation().name().to_string(),
            theta: p.params().to_vec(),
            min_log_std: p.min_log_std(),
            in_shift: p.in_shift().to_vec(),
            in_scale: p.in_scale().to_vec(),
            out_shift: p.out_shift().to_vec(),
            out_scale: p.out_scale().to_vec(),
        }
    }

    /// Rebuild the policy (validated).
    pub fn build(&self) -> Result<GaussianPolicy, PolicyError> {
        let s = &self.layer_sizes;
        let mut layers = Vec::with_capacity(s.len().saturating_sub(1));
        let mut off = 0;
        for w in s.windows(2) {
            let (n_in, n_out) = (w[0], w[1]);
            let take = |off: usize, len: usize| {
                self.theta
                    .get(off..off + len)
                    .map(<[f64]>::to_vec)
                    .unwrap_or_default()
            };
            let weight = take(off, n_in * n_out)
                .chunks(n_in.max(1))
                .map(<[f64]>::to_vec)
                .collect();
            let bias = take(off + n_in * n_out, n_out);
            off += n_in * n_out + n_out;
            layers.push(LayerJson { weight, bias });
        }
        let act_dim = s.last().copied().unwrap_or(0);
        let log_std = self
            .theta
            .get(off..)
            .map(<[f64]>::to_vec)
            .unwrap_or_default();
        if log_std.len() != act_dim {
            return Err(PolicyError::VectorLen {
                field: "log_std",
                len: log_std.len(),
                expected: act_dim,
                what: "action dims",
            });
        }
        let j = PolicyJson {
            task: self.task.clone(),
            obs_dim: s.first().copied().unwrap_or(0),
            act_dim,
            layer_sizes: s.clone(),
            nonlinearity: self.nonlinearity.clone(),
            layers,
            log_std,
            min_log_std: self.min_log_std,
            in_shift: self.in_shift.clone(),
            in_scale: self.in_scale.clone(),
            out_shift: self.out_shift.clone(),
            out_scale: self.out_scale.clone(),
        };
        GaussianPolicy::from_json(&j)
    }

    /// The same policy with another ℓ clamp (ℓ itself is re-clamped by [`PolicyState::build`]).
    pub fn with_min_log_std(mut self, min_log_std: f64) -> Self {
        self.min_log_std = min_log_std;
        self
    }
}
