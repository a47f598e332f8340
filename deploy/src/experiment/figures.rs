//! `soil experiment figures`: the grid's `[[figures]]`, one per task, from the runs that have
//! written at least one metrics row (so a grid in progress plots what it has; seeds aggregate
//! into mean ± std, `crate::plot`), or from the finished runs only (`--finished`: the figures
//! that are committed beside the collected results, whatever is running).

use super::grid::{self, Figure, FigureX, Grid, PlannedRun};
use super::probe::{self, RunState};
use crate::plot::{plot_panels, plot_runs, GroupBy, PlotSpec, XAxis};
use anyhow::Result;
use std::path::{Path, PathBuf};

/// The metrics directories of the figure's runs of `task` that have any.
fn selected(
    grid: &Grid,
    f: &Figure,
    variants: &Option<Vec<String>>,
    task: &str,
    finished_only: bool,
) -> Result<Vec<PathBuf>> {
    let keep = |list: &Option<Vec<String>>, v: &str| {
        list.as_ref().is_none_or(|l| l.iter().any(|x| x == v))
    };
    let mut dirs = Vec::new();
    for r in grid
        .runs
        .iter()
        .filter(|r| r.task.name() == task && keep(&f.methods, r.method.name()))
        .filter(|r| variants.is_none() || r.variant.as_deref().is_some_and(|v| keep(variants, v)))
    {
        dirs.extend(metrics_dir(r, finished_only)?);
    }
    Ok(dirs)
}

/// Where a run's metrics are: its directory while it has rows (a grid in progress plots what
/// it has), else its collected results where the probe finds them (a fresh checkout). With
/// `finished_only`, only a run with all its iterations, here or collected.
fn metrics_dir(r: &PlannedRun, finished_only: bool) -> Result<Option<PathBuf>> {
    if finished_only {
        return Ok(match probe::probe(r)?.state {
            RunState::Done => Some(r.dir.clone()),
            RunState::Collected => Some(r.collected.clone()),
            _ => None,
        });
    }
    if has_rows(&r.dir) {
        return Ok(Some(r.dir.clone()));
    }
    Ok((probe::probe(r)?.state == RunState::Collected).then(|| r.collected.clone()))
}

fn has_rows(dir: &Path) -> bool {
    std::fs::read_to_string(dir.join("metrics.csv")).is_ok_and(|t| t.lines().count() > 1)
}

/// Draws every figure of the grid file (from finished runs only, with `finished_only`);
/// returns the files written (PNG and SVG) and the figures skipped for want of runs.
pub fn figures(path: &Path, finished_only: bool) -> Result<(Vec<PathBuf>, Vec<String>)> {
    let grid = grid::load(path)?;
    let dir = grid.root.join("figures");
    let (mut written, mut skipped) = (vec![], vec![]);
    // Runs are seed-major, so a task recurs after every seed: keep its first appearance.
    let mut tasks: Vec<&str> = vec![];
    for r in &grid.runs {
        if !tasks.contains(&r.task.name()) {
            tasks.push(r.task.name());
        }
    }
    for f in &grid.figures {
        for &task in tasks
            .iter()
            .filter(|t| f.tasks.as_ref().is_none_or(|l| l.iter().any(|x| x == *t)))
        {
            let name = format!("{}-{task}", f.name);
            let panels: Vec<(String, Vec<PathBuf>)> = f
                .panels
                .iter()
                .map(|p| {
                    Ok((
                        p.name.clone(),
                        selected(&grid, f, &Some(p.variants.clone()), task, finished_only)?,
                    ))
                })
                .collect::<Result<Vec<_>>>()?
                .into_iter()
                .filter(|(_, dirs)| !dirs.is_empty())
                .collect();
            let runs = selected(&grid, f, &f.variants, task, finished_only)?;
            if (f.panels.is_empty() && runs.is_empty())
                || (!f.panels.is_empty() && panels.is_empty())
            {
                skipped.push(name);
                continue;
            }
            std::fs::create_dir_all(&dir)?;
            let spec = PlotSpec {
                metric: f.metric.clone(),
                second: f.second.clone(),
                x: match f.x {
                    FigureX::Iterations => XAxis::Iterations,
                    FigureX::EnvSteps => XAxis::EnvSteps,
                },
                log_y: f.log_y,
                group_by: GroupBy::Method,
                label_keys: f.label.clone(),
                title: Some(format!("{} ({task})", f.name)),
                out: dir.join(&name),
                ..PlotSpec::default()
            };
            if f.panels.is_empty() {
                written.extend(plot_runs(&runs, &spec)?);
            } else {
                written.extend(plot_panels(&panels, &spec)?);
            }
        }
    }
    Ok((written, skipped))
}
