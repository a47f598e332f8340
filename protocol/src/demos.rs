//! soil's own demonstration file: `SOILDEMO`, a little-endian u32 format version, then the
//! postcard encoding of a [`DemoSet`]. Written atomically (temporary file + rename), so a
//! crash never leaves a half-written file under the final name.

use crate::EnvState;
use serde::{Deserialize, Serialize};
use std::path::Path;

pub const MAGIC: &[u8; 8] = b"SOILDEMO";
pub const FORMAT_VERSION: u32 = 1;

/// What a file holds, checked against every episode on read.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DemoHeader {
    /// Task name (`door`, `pen`, ...).
    pub task: String,
    pub obs_dim: usize,
    pub act_dim: usize,
    /// Whether the episodes carry actions. State-only methods never read them even if present.
    pub has_actions: bool,
    /// Where the demonstrations came from, e.g. `hand_dapg door-v0_demos.pickle (human, VR)` or
    /// `recorded: policy door-v0.json, mean action, seed 7`.
    pub source: String,
}

/// One demonstration: T observations s_0..s_{T-1}, the action taken in each (optional) and
/// the reward that followed it (hand_dapg alignment: `rewards[t]` comes after `actions[t]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DemoEpisode {
    /// T × obs_dim, row-major.
    pub observations: Vec<f64>,
    /// T × act_dim when the set has actions.
    pub actions: Option<Vec<f64>>,
    pub rewards: Vec<f64>,
    /// The simulator state the episode started from, if known.
    pub init_state: Option<EnvState>,
}

impl DemoEpisode {
    pub fn len(&self) -> usize {
        self.rewards.len()
    }

    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DemoSet {
    pub header: DemoHeader,
    pub episodes: Vec<DemoEpisode>,
}

#[derive(Debug, thiserror::Error)]
pub enum DemoError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}: not a soil demonstration file (no SOILDEMO header); hand_dapg pickles are read with `soil demos import`")]
    NotDemoFile { path: String },
    #[error(
        "{path}: demonstration format version {found}, this soil reads version {FORMAT_VERSION}"
    )]
    Version { path: String, found: u32 },
    #[error("{path}: corrupt demonstration file: {reason}")]
    Corrupt { path: String, reason: String },
    #[error("{path}: episode {episode}: {reason}")]
    Episode {
        path: String,
        episode: usize,
        reason: String,
    },
}

impl DemoSet {
    pub fn total_steps(&self) -> usize {
        self.episodes.iter().map(DemoEpisode::len).sum()
    }

    /// Checks every episode against the header: array sizes, finite values, actions present
    /// exactly when the header says so.
    pub fn validate(&self) -> Result<(), (usize, String)> {
        let h = &self.header;
        if h.obs_dim == 0 || h.act_dim == 0 {
            return Err((
                0,
                format!(
                    "header dims obs {} act {} must be positive",
                    h.obs_dim, h.act_dim
                ),
            ));
        }
        for (i, ep) in self.episodes.iter().enumerate() {
            let t = ep.rewards.len();
            if t == 0 {
                return Err((i, "episode has no steps".into()));
            }
            if ep.observations.len() != t * h.obs_dim {
                return Err((
                    i,
                    format!(
                        "{} observation values, expected {} steps × {} = {}",
                        ep.observations.len(),
                        t,
                        h.obs_dim,
                        t * h.obs_dim
                    ),
                ));
            }
            match (&ep.actions, h.has_actions) {
                (Some(a), true) if a.len() != t * h.act_dim => {
                    return Err((
                        i,
                        format!(
                            "{} action values, expected {} steps × {} = {}",
                            a.len(),
                            t,
                            h.act_dim,
                            t * h.act_dim
                        ),
                    ));
                }
                (Some(_), false) => {
                    return Err((i, "has actions but the header says state-only".into()))
                }
                (None, true) => {
                    return Err((i, "has no actions but the header says it has".into()))
                }
                _ => {}
            }
            let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
            if !finite(&ep.observations)
                || !finite(&ep.rewards)
                || !ep.actions.as_deref().is_none_or(finite)
            {
                return Err((i, "holds a NaN or infinite value".into()));
            }
        }
        Ok(())
    }

    pub fn to_bytes(&self) -> Vec<u8> {
        let mut out = MAGIC.to_vec();
        out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
        out.extend(
            postcard::to_allocvec(self).expect("postcard encoding of plain data cannot fail"),
        );
        out
    }

    pub fn from_bytes(bytes: &[u8], path: &str) -> Result<DemoSet, DemoError> {
        if bytes.len() < 12 || &bytes[..8] != MAGIC {
            return Err(DemoError::NotDemoFile { path: path.into() });
        }
        let found = u32::from_le_bytes(bytes[8..12].try_into().unwrap());
        if found != FORMAT_VERSION {
            return Err(DemoError::Version {
                path: path.into(),
                found,
            });
        }
        let (set, rest): (DemoSet, _) =
            postcard::take_from_bytes(&bytes[12..]).map_err(|e| DemoError::Corrupt {
                path: path.into(),
                reason: e.to_string(),
            })?;
        if !rest.is_empty() {
            return Err(DemoError::Corrupt {
                path: path.into(),
                reason: format!("{} trailing bytes", rest.len()),
            });
        }
        set.validate()
            .map_err(|(episode, reason)| DemoError::Episode {
                path: path.into(),
                episode,
                reason,
            })?;
        Ok(set)
    }

    pub fn read(path: &Path) -> Result<DemoSet, DemoError> {
        let name = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|source| DemoError::Io {
            path: name.clone(),
            source,
        })?;
        DemoSet::from_bytes(&bytes, &name)
    }

    /// Writes next to `path` and renames over it: readers see the old file or the new one.
    pub fn write(&self, path: &Path) -> Result<(), DemoError> {
        let name = path.display().to_string();
        if let Err((episode, reason)) = self.validate() {
            return Err(DemoError::Episode {
                path: name,
                episode,
                reason,
            });
        }
        write_atomic(path, &self.to_bytes()).map_err(|source| DemoError::Io { path: name, source })
    }
}

/// Writes `bytes` to a temporary sibling of `path`, syncs it, and renames it over `path`.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    use std::io::Write;
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir)?;
    let file_name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = dir.join(format!(".{file_name}.tmp{}", std::process::id()));
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> DemoSet {
        let mut init = EnvState::default();
        init.insert("qpos", vec![0.0; 3]);
        DemoSet {
            header: DemoHeader {
                task: "door".into(),
                obs_dim: 2,
                act_dim: 1,
                has_actions: true,
                source: "test".into(),
            },
            episodes: vec![DemoEpisode {
                observations: vec![0.0, 1.0, 2.0, 3.0],
                actions: Some(vec![0.5, -0.5]),
                rewards: vec![1.0, 2.0],
                init_state: Some(init),
            }],
        }
    }

    #[test]
    fn round_trip_and_atomic_write() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("d.demos");
        sample().write(&path).unwrap();
        assert_eq!(DemoSet::read(&path).unwrap(), sample());
        assert_eq!(
            std::fs::read_dir(dir.path()).unwrap().count(),
            1,
            "no temporary file left behind"
        );
    }

    #[test]
    fn rejects_garbage_with_the_file_name() {
        let e = DemoSet::from_bytes(b"hello world, not demos", "x.demos")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("x.demos") && e.contains("not a soil demonstration file"),
            "{e}"
        );
        let mut bytes = sample().to_bytes();
        bytes[8] = 9;
        assert!(DemoSet::from_bytes(&bytes, "v")
            .unwrap_err()
            .to_string()
            .contains("version 9"));
        let bytes = sample().to_bytes();
        for cut in 12..bytes.len() {
            assert!(
                DemoSet::from_bytes(&bytes[..cut], "t").is_err(),
                "cut at {cut} accepted"
            );
        }
    }

    #[test]
    fn rejects_inconsistent_episodes() {
        let mut s = sample();
        s.episodes[0].observations.pop();
        let e = DemoSet::from_bytes(&s.to_bytes(), "f")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("episode 0") && e.contains("3 observation values"),
            "{e}"
        );
        let mut s = sample();
        s.episodes[0].rewards[1] = f64::NAN;
        assert!(s
            .write(Path::new("/nonexistent/never"))
            .unwrap_err()
            .to_string()
            .contains("NaN"));
    }

    proptest::proptest! {
        #[test]
        fn random_mutations_never_panic(pos in 0usize..200, byte in 0u8..=255) {
            let mut bytes = sample().to_bytes();
            let i = pos % bytes.len();
            bytes[i] = byte;
            let _ = DemoSet::from_bytes(&bytes, "m");
        }
    }
}
