//! The SOIL/DAPG/NPG/PPO learner (algorithms spec §3–9), in f64.
//!
//! * [`Learner`]: the learner role. [`Learner::update`] runs one iteration's learning in mjrl's
//!   order (§7.1 steps 3–6): the f32 trajectories are converted once into contiguous f64
//!   matrices ([`SampleBatch`]), returns and GAE use the current baseline (b_T per §3.3,
//!   time-limit ends terminal when configured), Â is normalised over all N samples, then the
//!   policy update ([`npg`] with the [`demo_term`] weighting, or [`ppo`]), then the
//!   [`baseline`] fit on the same batch (§13.2). [`Learner::bc_pretrain`] is DAPG's BC warm
//!   start ([`bc`]). The whole state serialises ([`Learner::to_bytes`]) and restores to a
//!   learner whose next update is bit-identical.
//! * Demonstrations enter only through [`DemoPairs`] (M × n states, M × m actions: DAPG's true
//!   actions or SOIL's inverse-model labels a′) and only when λ0 > 0.
//! * Building blocks usable on their own: [`returns`] (§3), [`cg`] (§5.3), [`gauss`] (§1.5 on
//!   precomputed means), [`npg::npg_step`], [`ppo::ppo_update`], [`bc::bc_pretrain`],
//!   [`MlpBaseline`].
//!
//! Performance: `cargo run --release -p soil-learner --example bench_update` times one update
//! of a door-sized batch (200 × 200 samples, 39/28 dims) per phase. The network work is done
//! by soil-nn's batched kernels; the learner adds no per-minibatch allocation and keeps the
//! baseline's state free of subnormal numbers ([`baseline::flush_tiny_state`]).

pub mod baseline;
pub mod batch;
pub mod bc;
pub mod cg;
pub mod checkpoint;
pub mod config;
pub mod demo_term;
mod fisher;
pub mod gauss;
mod learner;
pub mod metrics;
pub mod npg;
pub mod policy_state;
pub mod ppo;
pub mod process;
pub mod returns;
pub mod rundir;
pub mod state_reward;

pub use baseline::{BaselineConfig, MlpBaseline};
pub use batch::SampleBatch;
pub use bc::{BcConfig, BcStats};
pub use config::{
    Algorithm, InputTransform, LearnerConfig, DEMO_STATE_STD_FLOOR, OMITTED_AT_DEFAULT,
};
pub use demo_term::{DemoPairs, GradientWeights};
pub use gauss::Samples;
pub use learner::{Learner, CHECKPOINT_MAGIC};
pub use metrics::UpdateMetrics;
pub use npg::{FisherPrecision, NpgConfig, NpgStats, StepRule};
pub use policy_state::PolicyState;
pub use ppo::{PpoConfig, PpoStats};

/// Errors of the learner.
#[derive(Debug, thiserror::Error)]
pub enum LearnerError {
    /// No trajectories, or only empty ones.
    #[error("empty batch: no samples to learn from")]
    EmptyBatch,
    /// Dimensions disagree with the learner's.
    #[error("{what}: dimensions (obs {}, act {}) but the learner has (obs {}, act {})", got.0, got.1, expected.0, expected.1)]
    Dims {
        /// What was checked.
        what: String,
        /// The learner's (obs, act).
        expected: (usize, usize),
        /// The input's (obs, act).
        got: (usize, usize),
    },
    /// A malformed trajectory.
    #[error("bad trajectory: {0}")]
    BadTrajectory(String),
    /// Demo pair arrays that are not M × n and M × m.
    #[error("demo pairs: {obs_len} observation values and {act_len} action values do not form M × {obs_dim} and M × {act_dim}")]
    DemoShape {
        /// obs length.
        obs_len: usize,
        /// actions length.
        act_len: usize,
        /// n.
        obs_dim: usize,
        /// m.
        act_dim: usize,
    },
    /// A NaN or infinity in the demo pairs.
    #[error("demo pairs hold a NaN or infinite value")]
    NonFiniteDemos,
    /// BC (or DAPG pairs) needs demo actions.
    #[error("demonstrations without actions (episode {episode}): BC and DAPG need state-action demos; state-only demos are for SOIL (label them with the inverse model)")]
    DemosWithoutActions {
        /// First episode without actions.
        episode: usize,
    },
    /// An inconsistent demo set.
    #[error("bad demonstrations: {0}")]
    BadDemos(String),
    /// An invalid configuration.
    #[error("invalid learner config: {0}")]
    Config(String),
    /// A checkpoint that cannot be restored.
    #[error("{0}")]
    Checkpoint(String),
}
