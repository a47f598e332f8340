//! The error type of the pickle reader.

use thiserror::Error;

/// Why a pickle was refused. Every variant carries the byte offset (into the outer file, also
/// for payloads embedded in it) where the problem was found.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum PickleError {
    /// The whole input is larger than [`crate::Limits::max_input_bytes`].
    #[error("input of {len} bytes exceeds the limit of {limit} bytes")]
    InputTooLarge { len: usize, limit: usize },
    /// The input ended inside an opcode or its argument.
    #[error(
        "truncated at byte {offset} while reading {what}: needs {needed} bytes, {available} left"
    )]
    Truncated {
        offset: usize,
        what: &'static str,
        needed: u64,
        available: usize,
    },
    /// An opcode outside the supported subset (or not an opcode at all).
    #[error("unsupported opcode 0x{opcode:02x} ({name}) at byte {offset}")]
    UnsupportedOpcode {
        opcode: u8,
        name: &'static str,
        offset: usize,
    },
    /// A GLOBAL / STACK_GLOBAL naming something outside the allow-list.
    #[error("global not allowed: {module}.{name} (at byte {offset})")]
    GlobalNotAllowed {
        module: String,
        name: String,
        offset: usize,
    },
    /// One of the [`crate::Limits`] would be exceeded.
    #[error("{what} exceeds the limit of {limit} at byte {offset}")]
    LimitExceeded {
        what: String,
        limit: u64,
        offset: usize,
    },
    /// Structurally invalid or unsupported content.
    #[error("invalid pickle at byte {offset}: {msg}")]
    Invalid { offset: usize, msg: String },
}

impl PickleError {
    /// The byte offset the error refers to (for `InputTooLarge`, the limit).
    pub fn offset(&self) -> usize {
        match self {
            PickleError::InputTooLarge { limit, .. } => *limit,
            PickleError::Truncated { offset, .. }
            | PickleError::UnsupportedOpcode { offset, .. }
            | PickleError::GlobalNotAllowed { offset, .. }
            | PickleError::LimitExceeded { offset, .. }
            | PickleError::Invalid { offset, .. } => *offset,
        }
    }

    pub(crate) fn invalid(offset: usize, msg: impl Into<String>) -> Self {
        PickleError::Invalid {
            offset,
            msg: msg.into(),
        }
    }

    pub(crate) fn limit(offset: usize, what: impl Into<String>, limit: usize) -> Self {
        PickleError::LimitExceeded {
            what: what.into(),
            limit: limit as u64,
            offset,
        }
    }
}
