//! Errors of the inverse-model crate.

/// Everything that can go wrong in this crate; no function panics on bad input data.
#[derive(Debug, thiserror::Error)]
pub enum InverseError {
    /// An [`crate::InverseConfig`] value is out of range.
    #[error("invalid inverse-model config: {0}")]
    Config(String),
    /// Observation/action dimensions disagree (trainer vs trajectory, demo set or checkpoint).
    #[error("dimension mismatch: {0}")]
    Dims(String),
    /// A trajectory is malformed (sizes or non-finite values).
    #[error("trajectory {iteration}/{episode}: {reason}")]
    Trajectory {
        iteration: u32,
        episode: u32,
        reason: String,
    },
    /// A demonstration set is malformed.
    #[error("demonstrations, episode {episode}: {reason}")]
    Demo { episode: usize, reason: String },
    /// A checkpoint could not be decoded.
    #[error("corrupt inverse-model checkpoint: {0}")]
    Checkpoint(String),
    /// Reading or writing a checkpoint file failed.
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
}
