//! Everything a run needs to continue the exact same curve: the learner's and the inverse
//! trainer's full state (parameters, optimizers, RNGs, replay buffer), the iteration count and
//! the best policy so far. `SOILCKPT`, a u32 format version, then postcard.

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};

const MAGIC: &[u8; 8] = b"SOILCKPT";
const VERSION: u32 = 1;

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Checkpoint {
    /// Iterations finished; the next one to run has this index.
    pub iterations_done: usize,
    pub learner: Vec<u8>,
    pub inverse: Option<Vec<u8>>,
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
        if v != VERSION {
            bail!("{name}: checkpoint format version {v}, this soil reads {VERSION}");
        }
        postcard::from_bytes(&bytes[12..]).with_context(|| format!("{name}: corrupt checkpoint"))
    }
}
