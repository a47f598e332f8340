//! Everything a run needs to continue the exact same curve: the learner's and the inverse
//! trainer's full state (parameters, optimizers, RNGs, replay buffer), the iteration count and
//! the best policy so far, and a state-only baseline's state (§11). `SOILCKPT`, a u32 format
//! version, then postcard. Version 1 (before the baselines) is still read.

use crate::state_reward::StateReward;
use crate::Learner;
use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};

const MAGIC: &[u8; 8] = b"SOILCKPT";
const VERSION: u32 = 2;

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Checkpoint {
    /// Iterations finished; the next one to run has this index.
    pub iterations_done: usize,
    pub learner: Vec<u8>,
    pub inverse: Option<Vec<u8>>,
    /// [`crate::state_reward::StateReward::to_bytes`] for the §11 baselines (version 2).
    pub state_reward: Option<Vec<u8>>,
    pub best_eval_score: f64,
    pub best_policy_json: Option<String>,
    /// The resolved config the run started with; a resume must match it.
    pub config_toml: String,
}

impl Checkpoint {
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut out = MAGIC.to_vec();
        out.extend_from_slice(&VERSION.to_le_bytes());
        out.extend(postcard::to_allocvec(self).expect("plain data encodes"));
        out
    }

    pub fn from_bytes(bytes: &[u8], name: &str) -> Result<Checkpoint> {
        if bytes.len() < 12 || &bytes[..8] != MAGIC {
            bail!("{name}: not a soil checkpoint");
        }
        let v = u32::from_le_bytes(bytes[8..12].try_into().unwrap());
        let corrupt = || format!("{name}: corrupt checkpoint");
        match v {
            VERSION => postcard::from_bytes(&bytes[12..]).with_context(corrupt),
            1 => {
                let c: CheckpointV1 = postcard::from_bytes(&bytes[12..]).with_context(corrupt)?;
                Ok(Checkpoint {
                    iterations_done: c.iterations_done,
                    learner: c.learner,
                    inverse: c.inverse,
                    state_reward: None,
                    best_eval_score: c.best_eval_score,
                    best_policy_json: c.best_policy_json,
                    config_toml: c.config_toml,
                })
            }
            _ => bail!("{name}: checkpoint format version {v}, this soil reads 1 and {VERSION}"),
        }
    }

    /// The learner's and the baseline's states, decoded: what a resume restores on the
    /// learner's side, in the serial trainer and the learner process alike. Errors name the
    /// checkpoint file `name` and the part that is damaged.
    pub fn learner_side(&self, name: &str) -> Result<(Learner, Option<StateReward>)> {
        let learner =
            Learner::from_bytes(&self.learner).with_context(|| format!("{name}: learner state"))?;
        let state_reward = match &self.state_reward {
            Some(b) => Some(
                StateReward::from_bytes(b)
                    .with_context(|| format!("{name}: state-reward state"))?,
            ),
            None => None,
        };
        Ok((learner, state_reward))
    }
}

/// The version-1 layout (no baseline state).
#[derive(Deserialize)]
struct CheckpointV1 {
    iterations_done: usize,
    learner: Vec<u8>,
    inverse: Option<Vec<u8>>,
    best_eval_score: f64,
    best_policy_json: Option<String>,
    config_toml: String,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::LearnerConfig;

    fn checkpoint() -> Checkpoint {
        Checkpoint {
            iterations_done: 3,
            learner: Learner::new(LearnerConfig::default(), 4, 2, 7).to_bytes(),
            inverse: None,
            state_reward: None,
            best_eval_score: 1.0,
            best_policy_json: None,
            config_toml: String::new(),
        }
    }

    #[test]
    fn learner_side_decodes_and_names_the_damaged_part() {
        let ck = checkpoint();
        let (learner, state_reward) = ck.learner_side("run/checkpoint.bin").unwrap();
        assert_eq!(learner.to_bytes(), ck.learner);
        assert!(state_reward.is_none());

        let mut bad = ck.clone();
        bad.learner.truncate(bad.learner.len() / 2);
        let e = format!("{:#}", bad.learner_side("run/checkpoint.bin").unwrap_err());
        assert!(e.starts_with("run/checkpoint.bin: learner state"), "{e}");

        let mut bad = ck;
        bad.state_reward = Some(b"not a state reward".to_vec());
        let e = format!("{:#}", bad.learner_side("run/checkpoint.bin").unwrap_err());
        assert!(
            e.starts_with("run/checkpoint.bin: state-reward state"),
            "{e}"
        );
    }
}
