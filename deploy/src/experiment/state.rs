//! `<out>/<name>/grid.json`: the runner's record of the grid (per-run status, start and end
//! times, seconds per iteration, last error). Advisory only — the run directories are the
//! truth, so a stale or missing file never makes a run redone or skipped.

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

pub const STATE: &str = "grid.json";
/// In the grid's root: the `soil experiment run` process executing it.
pub const RUNNER_PID: &str = "runner.pid";

#[derive(Debug, Clone, Default, Serialize, Deserialize)]
#[serde(default)]
pub struct GridState {
    pub name: String,
    pub grid_file: String,
    pub runner_pid: Option<u32>,
    pub updated_unix: f64,
    pub runs: BTreeMap<String, RunRecord>,
}

#[derive(Debug, Clone, Default, Serialize, Deserialize)]
#[serde(default)]
pub struct RunRecord {
    /// done, running, partial, left, failed, stopped.
    pub status: String,
    pub iterations: usize,
    pub iterations_done: usize,
    pub started_unix: Option<f64>,
    pub ended_unix: Option<f64>,
    pub seconds_per_iteration: Option<f64>,
    pub error: Option<String>,
}

pub fn path(root: &Path) -> PathBuf {
    root.join(STATE)
}

/// The saved state, or an empty one when there is none or it cannot be read (it is rebuilt
/// from the run directories anyway).
pub fn load(root: &Path) -> GridState {
    let p = path(root);
    match std::fs::read(&p) {
        Ok(bytes) => serde_json::from_slice(&bytes).unwrap_or_else(|e| {
            tracing::warn!(
                "{}: unreadable ({e}); rebuilding it from the run directories",
                p.display()
            );
            GridState::default()
        }),
        Err(_) => GridState::default(),
    }
}

/// Writes atomically (temporary file + rename), so a crash never leaves a torn file.
pub fn save(root: &Path, state: &mut GridState) -> Result<()> {
    state.updated_unix = now_unix();
    let p = path(root);
    let bytes = serde_json::to_vec_pretty(state)?;
    soil_protocol::demos::write_atomic(&p, &bytes)
        .with_context(|| format!("writing {}", p.display()))
}

pub fn now_unix() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}
