//! [`EnvState`]: a simulator state by name, as hand_dapg's `get_env_state` dicts hold it.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Named vectors: always `qpos` and `qvel`, plus the task's randomized model fields
/// (`door_body_pos`, `desired_orien`, `obj_pos`/`target_pos`, `board_pos`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct EnvState(pub BTreeMap<String, Vec<f64>>);

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum StateError {
    #[error("state has no '{0}' (it has: {1})")]
    Missing(String, String),
    #[error("state '{key}' has {found} values, expected {expected}")]
    Length {
        key: String,
        found: usize,
        expected: usize,
    },
    #[error("state '{0}' holds a non-finite value")]
    NonFinite(String),
}

impl EnvState {
    pub fn insert(&mut self, key: &str, values: impl Into<Vec<f64>>) {
        self.0.insert(key.to_string(), values.into());
    }

    /// The vector stored under `key`, checked to hold exactly `len` finite values.
    pub fn get(&self, key: &str, len: usize) -> Result<&[f64], StateError> {
        let v = self.0.get(key).ok_or_else(|| {
            StateError::Missing(
                key.into(),
                self.0.keys().cloned().collect::<Vec<_>>().join(", "),
            )
        })?;
        if v.len() != len {
            return Err(StateError::Length {
                key: key.into(),
                found: v.len(),
                expected: len,
            });
        }
        if v.iter().any(|x| !x.is_finite()) {
            return Err(StateError::NonFinite(key.into()));
        }
        Ok(v)
    }

    pub fn get3(&self, key: &str) -> Result<[f64; 3], StateError> {
        let v = self.get(key, 3)?;
        Ok([v[0], v[1], v[2]])
    }
}
