//! The inverse dynamics model of SOIL, its replay buffer and trainer (algorithms spec §9.2,
//! §9.3, §9.5; ablations §10).
//!
//! * [`InverseConfig`]: the [PROPOSAL] defaults of §9.2 (256×256 ReLU, `[s̃_t, s̃_{t+1} − s̃_t]`,
//!   Adam 1e-3, batch 256, N_inv = 500, FIFO buffer of 10⁶ transitions, K = 1).
//! * [`ReplayBuffer`]: the agent's transitions, f32, one segment of T+1 state rows per
//!   trajectory (no duplicated s′), per-transition FIFO eviction, uniform sampling.
//! * [`InverseModel`]: K MLPs behind a per-dimension standardisation; prediction = their mean.
//! * [`InverseTrainer`]: the trainer role. [`InverseTrainer::iteration`] runs §9.5 steps 2–4:
//!   `observe_batch` (inv_err_new on τ_i before training on it, then insert), `train`
//!   (normalizer refit + N_inv Adam steps), `label` (all demo pairs).
//! * Checkpoints: [`InverseTrainer::to_bytes`] / [`InverseTrainer::from_bytes`] restore a
//!   trainer that continues bit for bit (see [`checkpoint`]).
//!
//! Randomness: member k of the ensemble owns a PCG64 stream seeded with
//! [`member_seed`]`(seed, k)`; it initialises the member's weights and then draws its minibatches,
//! so members are independently initialised and see independent minibatch streams (§9.2
//! "Ensemble"). Everything is single-threaded and deterministic given the seed and the inputs.

mod buffer;
pub mod checkpoint;
mod config;
mod error;
pub mod labels_log;
mod model;
pub mod process;
mod stream_worker;
mod streaming;
mod trainer;

pub use buffer::{ReplayBuffer, Transition};
pub use config::{
    dims_within, BufferKind, InputEncoding, InverseConfig, NormStats, Precision, Schedule,
    TargetMode, OMITTED_AT_DEFAULT as INVERSE_OMITTED_AT_DEFAULT,
};
pub use error::InverseError;
pub use model::{InverseModel, Moments, Normalizer, PredictWorkspace, PREDICT_CHUNK};
pub use trainer::{
    member_seed, smooth_along_episodes, InverseStats, InverseTrainer, Labels, TrainStats,
};
