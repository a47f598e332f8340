//! `configs/soil/<task>.toml`, the per-task SOIL settings that docs/results.md measured, are
//! exactly the settings of the grid runs they quote: a preset that drifts from its grid (a key
//! added to one and not the other) fails here, naming the first differing lines. And every
//! grid the repository ships loads (from the repository root, as `soil experiment` runs).

use soil_actor::TaskId;
use soil_deploy::experiment;
use soil_deploy::train::{Method, RunConfig};
use std::path::Path;

fn repo(p: &str) -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(p)
}

/// The learner and inverse-model sections and the iteration budget, as TOML: what a setting is
/// (seed, demos, evaluation and the labels' diagnostic dumps are not).
fn setting(cfg: &RunConfig) -> String {
    let mut inverse = cfg.inverse.clone();
    inverse.save_labels_every = 0;
    format!(
        "iterations = {}\n[learner]\n{}\n[inverse]\n{}",
        cfg.iterations,
        toml::to_string(&cfg.learner).unwrap(),
        toml::to_string(&inverse).unwrap()
    )
}

#[test]
fn each_task_preset_is_the_setting_its_grid_measured() {
    std::env::set_current_dir(repo("")).unwrap();
    for (task, grid, run) in [
        (
            TaskId::Door,
            "fidelity-door",
            "door-soil-hand-tanh-lam0.1-trpo0.05-s123",
        ),
        (
            TaskId::Pen,
            "fidelity-door-pen",
            "pen-soil-hand-tanh-bc-s123",
        ),
        (
            TaskId::Relocate,
            "fidelity-relocate",
            "relocate-soil-lam0.1-bc-delta0.1-s123",
        ),
        (
            TaskId::Hammer,
            "fidelity",
            "hammer-soil-hand-tanh-bc-std-1-s123",
        ),
    ] {
        let preset = repo(&format!("configs/soil/{}.toml", task.name()));
        let demos = ["demos=\"any.demos\"".to_string()];
        let cfg = RunConfig::resolve(Some(&preset), Some(task), Some(Method::Soil), &demos)
            .unwrap_or_else(|e| panic!("{}: {e:#}", preset.display()));
        let g = experiment::load(&repo(&format!("configs/experiments/{grid}.toml"))).unwrap();
        let planned = g
            .runs
            .iter()
            .find(|r| r.id == run)
            .unwrap_or_else(|| panic!("{grid} has no run {run}"));
        let (a, b) = (setting(&cfg), setting(&planned.cfg));
        assert!(
            a == b,
            "{} differs from {grid}'s {run}:\n{}",
            preset.display(),
            experiment::probe::config_diff(&a, &b)
        );
    }
}

/// Every grid the repository ships parses and resolves (a key renamed in the config
/// structs, or a typo in a variant, fails here rather than hours into a session).
#[test]
fn the_shipped_grids_load() {
    // Paths in grids (demos, [[overrides]] config) are relative to the repository root, where
    // `soil experiment` runs; every test of this binary runs there.
    std::env::set_current_dir(repo("")).unwrap();
    let dir = repo("configs/experiments");
    let mut n = 0;
    for e in std::fs::read_dir(&dir).unwrap() {
        let p = e.unwrap().path();
        if p.extension().is_some_and(|x| x == "toml") {
            let g = experiment::load(&p).unwrap_or_else(|e| panic!("{}: {e:#}", p.display()));
            assert!(!g.runs.is_empty(), "{}: no runs", p.display());
            n += 1;
        }
    }
    assert!(n >= 10, "only {n} grids in {}", dir.display());
}
