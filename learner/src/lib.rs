//! The SOIL/DAPG/NPG/PPO learner (algorithms spec §3–9), in f64.
//!
//! * [`Learner`]: the learner role. [`Learner::update`] runs one iteration's learning in mjrl's
//!   order (§7.1 steps 3–6): returns and GAE with the current baseline, Â over the batch, the
//!   policy update ([`npg`] with the [`demo_term`] weighting, or [`ppo`]), then the
//!   [`baseline`] fit. [`Learner::bc_pretrain`] is DAPG's BC warm start ([`bc`]).
//! * Building blocks usable on their own: [`returns`] (§3), [`cg`] (§5.3), [`batch`] (f32
//!   trajectories → contiguous f64 samples), [`gauss`] (§1.5 on precomputed means).

pub mod baseline;
pub mod batch;
pub mod bc;
pub mod cg;
pub mod demo_term;
pub mod gauss;
mod learner;
pub mod npg;
pub mod policy_state;
pub mod ppo;
pub mod returns;

pub use baseline::{BaselineConfig, MlpBaseline};
pub use batch::SampleBatch;
pub use bc::{BcConfig, BcStats};
pub use demo_term::{DemoPairs, GradientWeights};
pub use gauss::Samples;
pub use learner::{Algorithm, Learner, LearnerConfig, UpdateMetrics, CHECKPOINT_MAGIC};
pub use npg::{NpgConfig, NpgStats};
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
