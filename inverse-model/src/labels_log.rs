//! Saved demo labels (`inverse.save_labels_every`): the labels a′ of every N-th iteration, in
//! the run directory's `labels/`, for diagnostics read after the run (`soil diagnose
//! consistency`: what the labels do when executed from the demos' true states, issue 13 item
//! 3). SOIL never reads them back; a resume rewrites the file of an iteration it repeats.
//!
//! One file per iteration, `labels/<k, 6 digits>.lab`: the magic `SOILLAB1`, then k, the
//! action dimension m and the number of rows (u32, u32, u64, little-endian), then the labels
//! as f32 row-major in [`crate::InverseTrainer::label`]'s row order. f32 halves the files
//! (relocate: 0.6 MB each) and moves a label by < 1e-7, far below what its consistency resolves.

use crate::InverseError;
use std::path::{Path, PathBuf};

/// The folder of a run directory that holds the saved labels.
pub const DIR: &str = "labels";
const MAGIC: &[u8; 8] = b"SOILLAB1";
const HEADER: usize = 8 + 4 + 4 + 8;

/// One iteration's saved labels.
#[derive(Debug, Clone, PartialEq)]
pub struct SavedLabels {
    pub k: u32,
    pub act_dim: usize,
    /// rows × act_dim, row-major.
    pub actions: Vec<f64>,
}

impl SavedLabels {
    pub fn rows(&self) -> usize {
        self.actions.len() / self.act_dim.max(1)
    }
}

/// Whether iteration k's labels are saved under `every` (0: never).
pub fn due(every: u32, k: u32) -> bool {
    every > 0 && k % every == 0
}

/// The file of iteration k in `run_dir`.
pub fn path(run_dir: &Path, k: u32) -> PathBuf {
    run_dir.join(DIR).join(format!("{k:06}.lab"))
}

/// Writes iteration k's labels atomically (a crash leaves the old file or none).
pub fn write(run_dir: &Path, k: u32, act_dim: usize, actions: &[f64]) -> Result<(), InverseError> {
    let file = path(run_dir, k);
    let bytes = to_bytes(k, act_dim, actions)
        .map_err(|why| InverseError::Dims(format!("{}: {why}", file.display())))?;
    soil_protocol::demos::write_atomic(&file, &bytes).map_err(|source| InverseError::Io {
        path: file.display().to_string(),
        source,
    })
}

/// The file's bytes; an error when `actions` are not whole rows of `act_dim`.
pub fn to_bytes(k: u32, act_dim: usize, actions: &[f64]) -> Result<Vec<u8>, String> {
    if act_dim == 0 || actions.len() % act_dim != 0 {
        return Err(format!(
            "{} label values are not rows of {act_dim}",
            actions.len()
        ));
    }
    let mut bytes = Vec::with_capacity(HEADER + 4 * actions.len());
    bytes.extend_from_slice(MAGIC);
    bytes.extend_from_slice(&k.to_le_bytes());
    bytes.extend_from_slice(&(act_dim as u32).to_le_bytes());
    bytes.extend_from_slice(&((actions.len() / act_dim) as u64).to_le_bytes());
    for &a in actions {
        bytes.extend_from_slice(&(a as f32).to_le_bytes());
    }
    Ok(bytes)
}

/// Reads one saved file; a malformed one is an error naming the file and what is wrong.
pub fn read(file: &Path) -> Result<SavedLabels, InverseError> {
    let name = file.display().to_string();
    let bytes = std::fs::read(file).map_err(|source| InverseError::Io {
        path: name.clone(),
        source,
    })?;
    from_bytes(&bytes, &name)
}

/// Parses a saved file's bytes (`name` for the messages). Never panics.
pub fn from_bytes(bytes: &[u8], name: &str) -> Result<SavedLabels, InverseError> {
    let bad = |why: String| InverseError::Checkpoint(format!("{name}: {why}"));
    if bytes.len() < HEADER || &bytes[..8] != MAGIC {
        return Err(bad("not a saved-labels file (no SOILLAB1 header)".into()));
    }
    let u32_at = |i: usize| u32::from_le_bytes(bytes[i..i + 4].try_into().expect("4 bytes"));
    let (k, act_dim) = (u32_at(8), u32_at(12) as usize);
    let rows = u64::from_le_bytes(bytes[16..24].try_into().expect("8 bytes"));
    let want = usize::try_from(rows)
        .ok()
        .and_then(|r| r.checked_mul(act_dim))
        .and_then(|v| v.checked_mul(4))
        .ok_or_else(|| bad(format!("{rows} rows × {act_dim} overflows")))?;
    if act_dim == 0 || bytes.len() - HEADER != want {
        return Err(bad(format!(
            "{rows} rows × {act_dim} need {want} bytes of labels, the file has {}",
            bytes.len() - HEADER
        )));
    }
    let actions: Vec<f64> = bytes[HEADER..]
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")) as f64)
        .collect();
    if let Some(i) = actions.iter().position(|a| !a.is_finite()) {
        return Err(bad(format!("label value {i} is not finite")));
    }
    Ok(SavedLabels {
        k,
        act_dim,
        actions,
    })
}

/// The saved files of `run_dir`, in iteration order (none: an empty list).
pub fn list(run_dir: &Path) -> Result<Vec<PathBuf>, InverseError> {
    let dir = run_dir.join(DIR);
    if !dir.is_dir() {
        return Ok(Vec::new());
    }
    let io = |source| InverseError::Io {
        path: dir.display().to_string(),
        source,
    };
    let mut files = Vec::new();
    for entry in std::fs::read_dir(&dir).map_err(io)? {
        let p = entry.map_err(io)?.path();
        if p.extension().is_some_and(|e| e == "lab") {
            files.push(p);
        }
    }
    files.sort(); // six-digit names: lexical = iteration order
    Ok(files)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_refusals() {
        let tmp = tempfile::tempdir().unwrap();
        let acts: Vec<f64> = (0..12).map(|i| (i as f64 - 6.0) / 7.0).collect();
        write(tmp.path(), 3, 4, &acts).unwrap();
        write(tmp.path(), 10, 4, &acts[..8]).unwrap();
        let files = list(tmp.path()).unwrap();
        assert_eq!(files, vec![path(tmp.path(), 3), path(tmp.path(), 10)]);
        let s = read(&files[0]).unwrap();
        assert_eq!((s.k, s.act_dim, s.rows()), (3, 4, 3));
        for (a, b) in s.actions.iter().zip(&acts) {
            assert!((a - b).abs() < 1e-7, "{a} {b}");
        }
        assert!(matches!(
            write(tmp.path(), 4, 5, &acts),
            Err(InverseError::Dims(_))
        ));
        // A truncated file names itself and the shortfall.
        let bytes = std::fs::read(&files[1]).unwrap();
        std::fs::write(&files[1], &bytes[..bytes.len() - 3]).unwrap();
        let e = read(&files[1]).unwrap_err().to_string();
        assert!(
            e.contains("000010.lab") && e.contains("need 32 bytes"),
            "{e}"
        );
        std::fs::write(&files[1], b"not labels").unwrap();
        let e = read(&files[1]).unwrap_err().to_string();
        assert!(e.contains("SOILLAB1"), "{e}");
        assert!(due(5, 0) && due(5, 10) && !due(5, 3) && !due(0, 0));
        assert!(list(&tmp.path().join("none")).unwrap().is_empty());
    }
}
