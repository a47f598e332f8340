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

/// Where the input standardisation's statistics come from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NormStats {
    /// The agent's replay buffer only (§9.2's proposal). A dimension the agent never moves
    /// (hammer's nail, door's latch) gets the floor as its std, and demo states standardise to
    /// |z| in the hundreds there.
    Buffer,
    /// An equal-weight mixture of the buffer's and the demo states' moments: demo states are
    /// state-only information, and a plain union by count would let 10⁶ buffer states drown
    /// the 6 729 demo states.
    BufferAndDemos,
    /// No standardisation (the SOIL lineage's raw inputs, `soil-lineage.md` §1).
    None,
}

impl NormStats {
    fn is_buffer(&self) -> bool {
        *self == NormStats::Buffer
    }
}

/// The arithmetic of the inverse model's training pass (issue 18).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Precision {
    /// f64 throughout (default; the runs made before the key existed).
    #[default]
    F64,
    /// The minibatch forward/backward in f32 (`soil_nn::mse_grad_f32`), Adam and the master
    /// weights in f64: the minibatch gradient 1.9–2.1× faster at 256 × 256, 1.2–1.5× at
    /// 64 × 64 (`bench_mse32`, every kernel path). Labels and
    /// errors are still predicted in f64 from the master weights.
    F32,
}

/// When iteration k's N_inv updates run (issue 18; `crate::streaming`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Schedule {
    /// All after the batch is in, on the full buffer (§9.5 step 3; default).
    #[default]
    Batch,
    /// Spread over the batch's trajectories as they arrive, in j order: update u once
    /// τ_0..τ_⌊u·n/N_inv⌋ are in the buffer; only the last slots' updates are left for the
    /// critical path. In `soil-inverse` they run on a thread at nice 19, in the CPU the actors
    /// leave idle.
    Streaming,
}

impl Schedule {
    fn is_batch(&self) -> bool {
        *self == Schedule::Batch
    }
}

impl Precision {
    fn is_f64(&self) -> bool {
        *self == Precision::F64
    }
}

fn is_zero(x: &f64) -> bool {
    *x == 0.0
}

fn is_zero_u32(x: &u32) -> bool {
    *x == 0
}

fn is_one_usize(x: &usize) -> bool {
    *x == 1
}

fn is_one(x: &f64) -> bool {
    *x == 1.0
}

/// The keys a serialized [`InverseConfig`] leaves out at their default (so that the saved
/// configs of runs made before the key existed still match), with that default as TOML reads.
pub const OMITTED_AT_DEFAULT: &[(&str, &str)] = &[
    ("norm_stats", "buffer"),
    ("std_floor_rel", "0"),
    ("input_clip", "0"),
    ("range_margin", "none"),
    ("range_dims", "all"),
    ("state_dims", "all"),
    ("last_layer_scale", "1"),
    ("precision", "f64"),
    ("schedule", "batch"),
    ("save_labels_every", "0"),
    ("label_smooth", "1"),
];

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
    /// Statistics of the standardisation (default buffer).
    #[serde(skip_serializing_if = "NormStats::is_buffer")]
    pub norm_stats: NormStats,
    /// A further floor on each dimension's std: this fraction of the dimension's range
    /// (max − min) over the same states (default 0: off). Keeps a dimension that is nearly
    /// constant in the agent's data but not in the demos from being scaled up without bound.
    #[serde(skip_serializing_if = "is_zero")]
    pub std_floor_rel: f64,
    /// Clip every standardised state entry z to [−c, c] before it is encoded (default 0: off),
    /// in training and labelling alike, so no input lies far outside what the network saw.
    #[serde(skip_serializing_if = "is_zero")]
    pub input_clip: f64,
    /// Clamp every state entry to the range the buffer holds, widened by this fraction of it
    /// on each side (default: off). A dimension the agent never moves is then the constant the
    /// network was trained on, whatever the demo says: its untrained first-layer weights add
    /// nothing, as if the model had never seen the dimension.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub range_margin: Option<f64>,
    /// The state dimensions `range_margin` clamps, in `state_dims`' syntax (default `""`: all).
    /// `"object"` (resolved by the run config to the dimensions after the hand's joints) lets
    /// the hand's joints extrapolate as the hand-joint model does, while the object's state,
    /// which the agent's early data never moves, stays invisible until the agent moves it:
    /// the model then reads what the grasp does to the object, which cloning needs.
    #[serde(skip_serializing_if = "String::is_empty")]
    pub range_dims: String,
    /// The state dimensions the model reads, as inclusive ranges `"0-29"` or `"0-26,29-31"`
    /// (default `""`: all). The SOIL lineage's option to see the hand's joints only: the
    /// action drives the hand, and the object's state is where the agent's data and the demos
    /// differ most.
    #[serde(skip_serializing_if = "String::is_empty")]
    pub state_dims: String,
    /// Factor on the last layer's initial weights and bias (default 1; the lineage's 1e-2).
    #[serde(skip_serializing_if = "is_one")]
    pub last_layer_scale: f64,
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
    /// The training pass's arithmetic (default f64).
    #[serde(skip_serializing_if = "Precision::is_f64")]
    pub precision: Precision,
    /// When the N_inv updates run (default batch).
    #[serde(skip_serializing_if = "Schedule::is_batch")]
    pub schedule: Schedule,
    /// Save the demo labels of every N-th iteration (k = 0, N, 2N, …) to the run directory's
    /// `labels/` for `soil diagnose consistency` (default 0: never; `crate::labels_log`).
    /// Diagnostic only: the labels SOIL trains on are the same either way.
    #[serde(skip_serializing_if = "is_zero_u32")]
    pub save_labels_every: u32,
    /// Smooth each demo's labels along time: a′_t becomes the mean of the (clipped) labels
    /// t − w..t + w of its demo, w = (label_smooth − 1)/2, the window cut at the demo's ends
    /// (default 1: off; odd). A state-only use of the demos' time order: where the
    /// demonstrator's actions change slowly (relocate's grip), the labels' errors that do not
    /// persist from step to step average out.
    #[serde(skip_serializing_if = "is_one_usize")]
    pub label_smooth: usize,
}

impl Default for InverseConfig {
    fn default() -> Self {
        Self {
            hidden_sizes: vec![256, 256],
            activation: Activation::Relu,
            input: InputEncoding::ConcatDelta,
            std_floor: 1e-3,
            norm_stats: NormStats::Buffer,
            std_floor_rel: 0.0,
            input_clip: 0.0,
            range_margin: None,
            range_dims: String::new(),
            state_dims: String::new(),
            last_layer_scale: 1.0,
            target: TargetMode::Clip,
            lr: 1e-3,
            batch_size: 256,
            n_inv: 500,
            buffer: BufferKind::Fifo,
            buffer_capacity: 1_000_000,
            ensemble: 1,
            label_clip: true,
            grad_shards: 2,
            precision: Precision::F64,
            schedule: Schedule::Batch,
            save_labels_every: 0,
            label_smooth: 1,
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
        if !(self.std_floor_rel.is_finite() && self.std_floor_rel >= 0.0) {
            return bad(format!(
                "std_floor_rel {} must be finite and ≥ 0",
                self.std_floor_rel
            ));
        }
        if !(self.input_clip.is_finite() && self.input_clip >= 0.0) {
            return bad(format!(
                "input_clip {} must be finite and ≥ 0 (0: off)",
                self.input_clip
            ));
        }
        if !(self.last_layer_scale.is_finite() && self.last_layer_scale > 0.0) {
            return bad(format!(
                "last_layer_scale {} must be positive and finite",
                self.last_layer_scale
            ));
        }
        if let Some(r) = self.range_margin {
            if !(r.is_finite() && r >= 0.0) {
                return bad(format!("range_margin {r} must be finite and ≥ 0"));
            }
        }
        parse_ranges(&self.state_dims).map_err(InverseError::Config)?;
        parse_ranges(&self.range_dims).map_err(InverseError::Config)?;
        if !self.range_dims.trim().is_empty() && self.range_margin.is_none() {
            return bad(format!(
                "range_dims {:?} needs range_margin (the clamp it restricts)",
                self.range_dims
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
        if self.label_smooth % 2 == 0 {
            return bad(format!(
                "label_smooth {} must be odd (a window centred on each pair; 1: off)",
                self.label_smooth
            ));
        }
        Ok(())
    }

    /// The state dimensions read (ascending, distinct) for n-dim states; an error names a
    /// dimension ≥ n.
    pub fn selected_dims(&self, obs_dim: usize) -> Result<Vec<usize>, InverseError> {
        dims_within("state_dims", &self.state_dims, obs_dim)
    }

    /// The state dimensions `range_margin` clamps (ascending, distinct), as
    /// [`selected_dims`](Self::selected_dims) for `range_dims`.
    pub fn range_clamped_dims(&self, obs_dim: usize) -> Result<Vec<usize>, InverseError> {
        dims_within("range_dims", &self.range_dims, obs_dim)
    }

    /// Network layer sizes `[2d or 3d, hidden…, m]` for the d selected dimensions of n-dim
    /// states and m-dim actions (`state_dims` must be valid for n).
    pub fn layer_sizes(&self, obs_dim: usize, act_dim: usize) -> Vec<usize> {
        let d = self.selected_dims(obs_dim).map_or(obs_dim, |v| v.len());
        let mut s = Vec::with_capacity(self.hidden_sizes.len() + 2);
        s.push(self.input.states() * d);
        s.extend_from_slice(&self.hidden_sizes);
        s.push(act_dim);
        s
    }
}

/// The dimensions `spec` lists (all of them for `""`) for n-dim states; an error names the key
/// and a dimension ≥ n.
pub fn dims_within(key: &str, spec: &str, obs_dim: usize) -> Result<Vec<usize>, InverseError> {
    let ranges = parse_ranges(spec).map_err(InverseError::Config)?;
    if ranges.is_empty() {
        return Ok((0..obs_dim).collect());
    }
    // Checked before anything is expanded: `0-99999999999` is an error, not an allocation.
    if let Some(&(a, _)) = ranges.iter().find(|&&(_, b)| b >= obs_dim) {
        let d = a.max(obs_dim);
        return Err(InverseError::Config(format!(
            "{key} {spec:?} names dimension {d}, but the states have {obs_dim}"
        )));
    }
    Ok(ranges.into_iter().flat_map(|(a, b)| a..=b).collect())
}

/// `"0-29"`, `"0-26,29-31"`, `"3"` → the listed inclusive ranges, ascending, merged where
/// they overlap or touch; `""` or `"all"` → none (all dimensions).
fn parse_ranges(spec: &str) -> Result<Vec<(usize, usize)>, String> {
    let spec = spec.trim();
    if spec.is_empty() || spec == "all" {
        return Ok(Vec::new());
    }
    let bad = |part: &str| {
        format!("state_dims {spec:?}: {part:?} is not a dimension or an inclusive range a-b")
    };
    let mut ranges = Vec::new();
    for part in spec.split(',').map(str::trim) {
        let num = |t: &str| t.trim().parse::<usize>().map_err(|_| bad(part));
        let (a, b) = match part.split_once('-') {
            Some((a, b)) => (num(a)?, num(b)?),
            None => (num(part)?, num(part)?),
        };
        if a > b {
            return Err(bad(part));
        }
        ranges.push((a, b));
    }
    ranges.sort_unstable();
    let mut merged: Vec<(usize, usize)> = Vec::with_capacity(ranges.len());
    for (a, b) in ranges {
        match merged.last_mut() {
            Some(last) if a <= last.1.saturating_add(1) => last.1 = last.1.max(b),
            _ => merged.push((a, b)),
        }
    }
    Ok(merged)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn state_dims_parse_ranges_and_refuse_nonsense() {
        assert_eq!(parse_ranges(""), Ok(vec![]));
        assert_eq!(parse_ranges("all"), Ok(vec![]));
        assert_eq!(parse_ranges("0-2, 5,4-5"), Ok(vec![(0, 2), (4, 5)]));
        assert_eq!(parse_ranges("3,0-2,2-3,7"), Ok(vec![(0, 3), (7, 7)]));
        assert_eq!(
            dims_within("state_dims", "0-2, 5,4-5", 6).unwrap(),
            vec![0, 1, 2, 4, 5]
        );
        for bad in ["x", "3-1", "1-", "-2", "1,,2"] {
            assert!(parse_ranges(bad).is_err(), "{bad}");
        }
        let cfg = InverseConfig {
            state_dims: "0-29".into(),
            ..Default::default()
        };
        assert_eq!(cfg.selected_dims(39).unwrap().len(), 30);
        assert_eq!(cfg.layer_sizes(39, 30), vec![60, 256, 256, 30]);
        let e = cfg.selected_dims(20).unwrap_err().to_string();
        assert!(e.contains("names dimension 20"), "{e}");
    }

    /// A range far beyond the state size is refused before it is expanded (it was expanded
    /// first: `0-99999999999` in a config or a checkpoint ran out of memory).
    #[test]
    fn a_huge_range_is_an_error_not_an_allocation() {
        let top = usize::MAX.to_string();
        for spec in ["0-99999999999999", &format!("5,0-{top}"), top.as_str()] {
            let cfg = InverseConfig {
                state_dims: spec.to_string(),
                ..Default::default()
            };
            cfg.validate().unwrap();
            let e = cfg.selected_dims(39).unwrap_err().to_string();
            assert!(e.contains("but the states have 39"), "{spec}: {e}");
        }
    }
}
