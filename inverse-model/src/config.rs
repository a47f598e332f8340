//! Inverse-model configuration: the [PROPOSAL] defaults of algorithms spec §9.2, and the
//! §10 ablations (replay buffer vs none, ensemble K = 5).

use crate::InverseError;
use serde::{Deserialize, Serialize};
use soil_nn::Activation;

/// How a pair of states is fed to the network (§9.2 "Input"). s̃ = standardised state.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum InputEncoding {
    /// `[s̃_t, s̃_{t+1} − s̃_t]` (default).
    ConcatDelta,
    /// `[s̃_t, s̃_{t+1}]`.
    Concat,
    /// `[s̃_t, s̃_{t+1} − s̃_t, s̃_t − s̃_{t−1}]` (s_{−1} = s_0) — our extension, not the
    /// paper's: for observations without joint velocities (door), one (s, s′) pair leaves the
    /// action ambiguous, and the last difference stands in for the velocity.
    HistoryDelta,
}

impl InputEncoding {
    /// States per input: 2, or 3 with the previous state.
    pub fn states(self) -> usize {
        match self {
            InputEncoding::ConcatDelta | InputEncoding::Concat => 2,
            InputEncoding::HistoryDelta => 3,
        }
    }
}

/// Regression target (§9.2 "Target").
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TargetMode {
    /// `clip(a_t, −1, 1)`: the action the environment executed (default).
    Clip,
    /// The unclipped policy sample a_t, as mjrl stores it.
    Raw,
}

/// Replay buffer policy (§9.2 "Replay buffer", §10 "Replay buffer vs none").
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BufferKind {
    /// At most `buffer_capacity` transitions; the oldest transitions are evicted (default).
    Fifo,
    /// Keeps everything: the literal `R ← R ∪ τ_i` of Algorithm 1.
    Unbounded,
    /// Ablation: only the latest batch τ_i (each batch replaces the content).
    None,
}

/// Inverse-model hyperparameters (all [PROPOSAL], §9.2). Unknown keys are rejected.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct InverseConfig {
    /// Hidden layer widths (default [256, 256]; empty = a linear model).
    pub hidden_sizes: Vec<usize>,
    /// Hidden nonlinearity (default relu).
    pub activation: Activation,
    /// Input encoding (default concat_delta).
    pub input: InputEncoding,
    /// Floor on the per-dimension state std of the input standardisation (default 1e-3).
    pub std_floor: f64,
    /// Regression target (default clip).
    pub target: TargetMode,
    /// Adam learning rate (default 1e-3; betas (0.9, 0.999), no weight decay).
    pub lr: f64,
    /// Minibatch size (default 256).
    pub batch_size: usize,
    /// Adam steps per iteration N_inv (default 500).
    pub n_inv: usize,
    /// Buffer policy (default fifo).
    pub buffer: BufferKind,
    /// Capacity in transitions for `fifo` (default 1 000 000; ignored otherwise).
    pub buffer_capacity: usize,
    /// Ensemble size K (default 1; ablation 5). Prediction = mean of the members.
    pub ensemble: usize,
    /// Clip the demo labels a′ to [−1, 1] (§9.3's option; default true: on door the unclipped
    /// labels of an untrained model on out-of-distribution demo states blow NPG steps far past
    /// δ — KL 7.2 instead of 0.025 at iteration 1, docs/results.md).
    pub label_clip: bool,
    /// The minibatch gradient is computed as this many row shards, each on its own thread,
    /// combined in a fixed order (default 2: the inverse trainer runs while the actors wait,
    /// so a second core is free). Part of the numerics: 1 reproduces runs made before it.
    pub grad_shards: usize,
}

impl Default for InverseConfig {
    fn default() -> Self {
        Self {
            hidden_sizes: vec![256, 256],
            activation: Activation::Relu,
            input: InputEncoding::ConcatDelta,
            std_floor: 1e-3,
            target: TargetMode::Clip,
            lr: 1e-3,
            batch_size: 256,
            n_inv: 500,
            buffer: BufferKind::Fifo,
            buffer_capacity: 1_000_000,
            ensemble: 1,
            label_clip: true,
            grad_shards: 2,
        }
    }
}

impl InverseConfig {
    /// Checks every value's range.
    pub fn validate(&self) -> Result<(), InverseError> {
        let bad = |m: String| Err(InverseError::Config(m));
        if self.hidden_sizes.contains(&0) {
            return bad(format!(
                "hidden_sizes {:?} contains a zero width",
                self.hidden_sizes
            ));
        }
        if !(self.std_floor.is_finite() && self.std_floor > 0.0) {
            return bad(format!(
                "std_floor {} must be positive and finite",
                self.std_floor
            ));
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return bad(format!("lr {} must be positive and finite", self.lr));
        }
        if self.batch_size == 0 {
            return bad("batch_size must be at least 1".into());
        }
        if self.buffer == BufferKind::Fifo && self.buffer_capacity == 0 {
            return bad("buffer_capacity must be at least 1 for a fifo buffer".into());
        }
        if self.grad_shards == 0 {
            return bad("grad_shards must be at least 1".into());
        }
        if self.ensemble == 0 {
            return bad("ensemble must be at least 1".into());
        }
        Ok(())
    }

    /// Network layer sizes `[2n or 3n, hidden…, m]` for n-dim states and m-dim actions.
    pub fn layer_sizes(&self, obs_dim: usize, act_dim: usize) -> Vec<usize> {
        let mut s = Vec::with_capacity(self.hidden_sizes.len() + 2);
        s.push(self.input.states() * obs_dim);
        s.extend_from_slice(&self.hidden_sizes);
        s.push(act_dim);
        s
    }
}
