//! `soil summarize RUN...`: a markdown table of runs, computed from their directories only
//! (config.toml + metrics.jsonl), so a report cannot drift from its data.

use crate::train::rundir::{RunDir, CONFIG};
use crate::train::RunConfig;
use anyhow::{Context, Result};
use serde_json::Value;
use std::path::Path;

#[derive(Debug, serde::Serialize)]
pub struct RunSummary {
    pub run: String,
    pub task: String,
    pub method: String,
    pub seed: u64,
    pub iterations: usize,
    pub planned: usize,
    pub final_success: f64,
    pub best_success: f64,
    pub final_score: f64,
    /// First iteration whose deterministic evaluation reached the threshold.
    pub first_at_threshold: Option<usize>,
    pub env_steps: u64,
    pub wall_seconds: f64,
}

pub fn summarize(dir: &Path, threshold: f64) -> Result<RunSummary> {
    let run = RunDir::create(dir)?;
    let cfg_text = std::fs::read_to_string(run.path(CONFIG)).with_context(|| format!("{}: not a run directory", dir.display()))?;
    let cfg: RunConfig = toml::from_str(&cfg_text).with_context(|| format!("{}: bad {CONFIG}", dir.display()))?;
    let rows = run.rows()?;
    let get = |r: &serde_json::Map<String, Value>, k: &str| r.get(k).and_then(Value::as_f64).unwrap_or(f64::NAN);
    let last = rows.last();
    Ok(RunSummary {
        run: dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default(),
        task: cfg.task.to_string(),
        method: cfg.method.name().into(),
        seed: cfg.seed,
        iterations: rows.len(),
        planned: cfg.iterations,
        final_success: last.map_or(f64::NAN, |r| get(r, "eval_success")),
        best_success: rows.iter().map(|r| get(r, "eval_success")).fold(f64::NAN, f64::max),
        final_score: last.map_or(f64::NAN, |r| get(r, "eval_score")),
        first_at_threshold: rows.iter().position(|r| get(r, "eval_success") >= threshold),
        env_steps: rows.iter().map(|r| r.get("env_steps").and_then(Value::as_u64).unwrap_or(0)).sum(),
        wall_seconds: rows.iter().map(|r| get(r, "time_iteration")).filter(|x| x.is_finite()).sum(),
    })
}

pub fn markdown(rows: &[RunSummary], threshold: f64) -> String {
    let mut s = format!(
        "| run | task | method | seed | iterations | final success % | best success % | final eval return | first iter ≥ {threshold:.0} % | env steps | wall time |\n|---|---|---|---|---|---|---|---|---|---|---|\n"
    );
    for r in rows {
        s += &format!(
            "| {} | {} | {} | {} | {}/{} | {:.0} | {:.0} | {:.1} | {} | {:.2} M | {:.0} min |\n",
            r.run, r.task, r.method, r.seed, r.iterations, r.planned, r.final_success, r.best_success, r.final_score,
            r.first_at_threshold.map_or("—".into(), |i| i.to_string()),
            r.env_steps as f64 / 1e6,
            r.wall_seconds / 60.0
        );
    }
    s
}
