//! A run's directory: `config.toml` (resolved), `metrics.csv` and `metrics.jsonl` (one row per
//! iteration), `checkpoint.bin` (everything needed to continue the same curve), and the
//! latest and best policies as JSON. Every file is replaced atomically.

use crate::checkpoint::Checkpoint;
use anyhow::{bail, Context, Result};
use serde_json::{Map, Value};
use soil_protocol::demos::write_atomic;
use std::path::{Path, PathBuf};

pub struct RunDir {
    root: PathBuf,
}

pub const CONFIG: &str = "config.toml";
pub const CHECKPOINT: &str = "checkpoint.bin";
/// The kernel path (`soil_nn::cpu`) the run was last computed on, one word.
pub const KERNEL_PATH: &str = "kernel-path.txt";

impl RunDir {
    pub fn create(root: &Path) -> Result<RunDir> {
        std::fs::create_dir_all(root)
            .with_context(|| format!("creating run directory {}", root.display()))?;
        Ok(RunDir {
            root: root.to_path_buf(),
        })
    }

    pub fn path(&self, name: &str) -> PathBuf {
        self.root.join(name)
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    pub fn has_checkpoint(&self) -> bool {
        self.path(CHECKPOINT).is_file()
    }

    /// The checkpoint a run continues from, or `None` for a fresh run. A directory that holds
    /// a run is only continued when asked (`resume`) and with the config it was made with (or
    /// more iterations, [`check_resume`]); metric rows written after the checkpoint (a crash
    /// between the two writes) are dropped, so a resumed curve has no duplicated rows.
    pub fn resume_from(&self, resume: bool, config_toml: &str) -> Result<Option<Checkpoint>> {
        if !self.has_checkpoint() {
            self.note_kernel_path(false)?;
            return Ok(None);
        }
        if !resume {
            bail!(
                "{} already holds a run; pass --resume to continue it, or choose another --out",
                self.root.display()
            );
        }
        let name = self.path(CHECKPOINT).display().to_string();
        let ck = Checkpoint::from_bytes(
            &std::fs::read(self.path(CHECKPOINT)).with_context(|| format!("reading {name}"))?,
            &name,
        )?;
        check_resume(&self.root, &ck.config_toml, config_toml)?;
        let mut rows = self.rows()?;
        if rows.len() < ck.iterations_done {
            bail!(
                "{}: metrics hold {} rows but the checkpoint {} iterations",
                self.root.display(),
                rows.len(),
                ck.iterations_done
            );
        }
        rows.truncate(ck.iterations_done);
        self.write_rows(&rows)?;
        self.note_kernel_path(true)?;
        tracing::info!(
            "resuming {} at iteration {}",
            self.root.display(),
            ck.iterations_done
        );
        Ok(Some(ck))
    }

    /// Records the kernel path this process computes on ([`KERNEL_PATH`]). A run continued on
    /// another path (another CPU, or `SOIL_KERNEL`) says so in one log line: its curve goes on
    /// correctly but is not the bit-identical continuation a same-path resume gives.
    fn note_kernel_path(&self, resuming: bool) -> Result<()> {
        let now = soil_nn::cpu::kernel_path().name();
        let before = std::fs::read_to_string(self.path(KERNEL_PATH)).ok();
        let before = before.as_deref().map(str::trim);
        if resuming {
            if let Some(old) = before.filter(|old| *old != now) {
                tracing::warn!(
                    "{}: made on the {old} kernel path, continuing on {now}: from here the curve \
                     is not bit-identical to a run on one path",
                    self.root.display()
                );
            }
        }
        if before != Some(now) {
            self.write(KERNEL_PATH, format!("{now}\n").as_bytes())?;
        }
        Ok(())
    }

    pub fn write(&self, name: &str, bytes: &[u8]) -> Result<()> {
        write_atomic(&self.path(name), bytes)
            .with_context(|| format!("writing {}", self.path(name).display()))
    }

    /// The rows written so far (from `metrics.jsonl`).
    pub fn rows(&self) -> Result<Vec<Map<String, Value>>> {
        let p = self.path("metrics.jsonl");
        if !p.exists() {
            return Ok(Vec::new());
        }
        let text =
            std::fs::read_to_string(&p).with_context(|| format!("reading {}", p.display()))?;
        text.lines()
            .enumerate()
            .map(|(i, l)| {
                serde_json::from_str(l)
                    .with_context(|| format!("{}: line {} is not JSON", p.display(), i + 1))
            })
            .collect()
    }

    /// Rewrites both metric files with exactly `rows` (used to drop rows past a checkpoint on
    /// resume, so no row is ever duplicated).
    pub fn write_rows(&self, rows: &[Map<String, Value>]) -> Result<()> {
        let mut jsonl = String::new();
        for r in rows {
            jsonl.push_str(&serde_json::to_string(r)?);
            jsonl.push('\n');
        }
        self.write("metrics.jsonl", jsonl.as_bytes())?;
        self.write("metrics.csv", to_csv(rows).as_bytes())
    }

    /// Appends one row (rewrites the files: they are small, and a crash mid-append must not
    /// leave a torn line).
    pub fn append_row(
        &self,
        rows: &mut Vec<Map<String, Value>>,
        row: Map<String, Value>,
    ) -> Result<()> {
        if let Some(first) = rows.first() {
            if first.keys().ne(row.keys()) {
                bail!("metric columns changed within a run");
            }
        }
        rows.push(row);
        self.write_rows(rows)
    }
}

fn to_csv(rows: &[Map<String, Value>]) -> String {
    // The columns are every key any row has, in first-seen order: a run resumed by a newer
    // build logs keys its old rows lack, and each cell must stay under its own header.
    let mut header: Vec<&String> = Vec::new();
    for r in rows {
        for k in r.keys() {
            if !header.contains(&k) {
                header.push(k);
            }
        }
    }
    if header.is_empty() {
        return String::new();
    }
    let mut out = header
        .iter()
        .map(|k| k.as_str())
        .collect::<Vec<_>>()
        .join(",");
    out.push('\n');
    for r in rows {
        let cells: Vec<String> = header
            .iter()
            .map(|k| match r.get(*k) {
                None | Some(Value::Null) => String::new(),
                Some(Value::String(s)) => s.clone(),
                Some(other) => other.to_string(),
            })
            .collect();
        out.push_str(&cells.join(","));
        out.push('\n');
    }
    out
}

/// How the resolved config a resume asks for relates to the one a run was made with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ConfigChange {
    /// The same config.
    Same,
    /// The same but for a larger `iterations`: the run goes on past its old end (a finished
    /// run too). Each iteration's work items are seeded by its index, so the longer run is
    /// the curve a run made that long from the start would have drawn.
    MoreIterations { saved: usize, wanted: usize },
    /// Anything else, fewer iterations included: refused, since the checkpoint belongs to
    /// another experiment.
    Other,
}

/// Compares two resolved `config.toml` texts (top-level `iterations`, all else verbatim).
pub fn config_change(saved: &str, wanted: &str) -> ConfigChange {
    if saved == wanted {
        return ConfigChange::Same;
    }
    let parse = |s: &str| s.parse::<toml::Table>().ok();
    let (Some(mut a), Some(mut b)) = (parse(saved), parse(wanted)) else {
        return ConfigChange::Other;
    };
    let iterations = |t: &mut toml::Table| t.remove("iterations").and_then(|v| v.as_integer());
    match (iterations(&mut a), iterations(&mut b)) {
        (Some(s), Some(w)) if a == b && w > s && s > 0 => ConfigChange::MoreIterations {
            saved: s as usize,
            wanted: w as usize,
        },
        _ => ConfigChange::Other,
    }
}

/// The trainers' resume check, for the config a resume asks for against the run's saved one:
/// an extension is logged, any other change refused (naming the run directory).
pub fn check_resume(dir: &Path, saved: &str, wanted: &str) -> Result<()> {
    match config_change(saved, wanted) {
        ConfigChange::Same => Ok(()),
        ConfigChange::MoreIterations { saved, wanted } => {
            tracing::info!("extending {} from {saved} to {wanted} iterations", dir.display());
            Ok(())
        }
        ConfigChange::Other => bail!(
            "{}: the resolved config differs from the run's saved {CONFIG}; resume with the same options (only a larger iterations may change)",
            dir.display()
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const SAVED: &str =
        "method = \"soil\"\niterations = 100\nseed = 1\n\n[learner]\nlam_1 = 0.99\n";

    #[test]
    fn only_a_larger_iteration_count_extends_a_run() {
        assert_eq!(config_change(SAVED, SAVED), ConfigChange::Same);
        let more = SAVED.replace("iterations = 100", "iterations = 250");
        assert_eq!(
            config_change(SAVED, &more),
            ConfigChange::MoreIterations {
                saved: 100,
                wanted: 250
            }
        );
        let fewer = SAVED.replace("iterations = 100", "iterations = 50");
        assert_eq!(config_change(SAVED, &fewer), ConfigChange::Other);
        let other = more.replace("lam_1 = 0.99", "lam_1 = 0.95");
        assert_eq!(config_change(SAVED, &other), ConfigChange::Other);
        assert_eq!(config_change(SAVED, "not toml ["), ConfigChange::Other);
        // `iterations` inside a table is another key, not the run's length.
        let nested = SAVED.replace("lam_1 = 0.99", "lam_1 = 0.99\niterations = 7");
        assert_eq!(config_change(SAVED, &nested), ConfigChange::Other);
    }

    #[test]
    fn csv_keeps_each_cell_under_its_header_when_later_rows_add_keys() {
        let row = |json: &str| match serde_json::from_str::<Value>(json).unwrap() {
            Value::Object(m) => m,
            _ => unreachable!(),
        };
        // an old build's row, then a newer build's with a key inserted before the last one
        let rows = [
            row(r#"{"iteration": 0, "kl_dist": 0.5, "eval_success": 10.0}"#),
            row(
                r#"{"iteration": 1, "kl_dist": 0.25, "policy_log_std": -0.5, "eval_success": 20.0}"#,
            ),
        ];
        assert_eq!(
            to_csv(&rows),
            "iteration,kl_dist,eval_success,policy_log_std\n0,0.5,10.0,\n1,0.25,20.0,-0.5\n"
        );
        assert_eq!(to_csv(&[]), "");
    }
}
