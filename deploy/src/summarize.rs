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
    /// Mean deterministic success over the last `LAST_N` iterations (fewer if the run is
    /// shorter): the success the fidelity targets are stated in (issue 13).
    pub last_success: f64,
    pub final_score: f64,
    /// First iteration whose deterministic evaluation reached the threshold.
    pub first_at_threshold: Option<usize>,
    pub env_steps: u64,
    pub wall_seconds: f64,
    /// The resolved config without its seed: runs that share it are seeds of one setting.
    #[serde(skip)]
    pub setting: String,
    /// The directory holding the run (its grid, for grid runs): told apart settings whose
    /// runs share a name, e.g. NPG at two σ in two grids.
    #[serde(skip)]
    pub parent: String,
    /// The learner environment's `[env]` keys (issue 14's variants), `standard` when none.
    pub variant: String,
}

/// The success threshold (%) whose first iteration the table reports, unless told otherwise.
pub const DEFAULT_THRESHOLD: f64 = 80.0;

/// How many final iterations `last_success` averages: one evaluation of 25 episodes has a
/// binomial std of ±10 points at p = 0.5, ten of them ±3.
pub const LAST_N: usize = 10;

pub fn summarize(dir: &Path, threshold: f64) -> Result<RunSummary> {
    let run = RunDir::create(dir)?;
    let cfg_text = std::fs::read_to_string(run.path(CONFIG))
        .with_context(|| format!("{}: not a run directory", dir.display()))?;
    let cfg: RunConfig =
        toml::from_str(&cfg_text).with_context(|| format!("{}: bad {CONFIG}", dir.display()))?;
    let rows = run.rows()?;
    let mut unseeded: toml::Table =
        toml::from_str(&cfg_text).with_context(|| format!("{}: bad {CONFIG}", dir.display()))?;
    unseeded.remove("seed");
    let variant = variant_of(unseeded.get("env"));
    let get = |r: &serde_json::Map<String, Value>, k: &str| {
        r.get(k).and_then(Value::as_f64).unwrap_or(f64::NAN)
    };
    let last = rows.last();
    Ok(RunSummary {
        run: dir
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default(),
        task: cfg.task.to_string(),
        method: cfg.method.name().into(),
        seed: cfg.seed,
        iterations: rows.len(),
        planned: cfg.iterations,
        final_success: last.map_or(f64::NAN, |r| get(r, "eval_success")),
        best_success: rows
            .iter()
            .map(|r| get(r, "eval_success"))
            .fold(f64::NAN, f64::max),
        last_success: {
            let tail = &rows[rows.len().saturating_sub(LAST_N)..];
            tail.iter().map(|r| get(r, "eval_success")).sum::<f64>() / tail.len() as f64
        },
        final_score: last.map_or(f64::NAN, |r| get(r, "eval_score")),
        first_at_threshold: rows
            .iter()
            .position(|r| get(r, "eval_success") >= threshold),
        env_steps: rows
            .iter()
            .map(|r| r.get("env_steps").and_then(Value::as_u64).unwrap_or(0))
            .sum(),
        wall_seconds: rows
            .iter()
            .map(|r| get(r, "time_iteration"))
            .filter(|x| x.is_finite())
            .sum(),
        setting: unseeded.to_string(),
        parent: dir
            .parent()
            .and_then(Path::file_name)
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default(),
        variant,
    })
}

/// `[env]` as `key = value, ...` in key order (strings unquoted), or `standard`.
fn variant_of(env: Option<&toml::Value>) -> String {
    let Some(t) = env
        .and_then(toml::Value::as_table)
        .filter(|t| !t.is_empty())
    else {
        return "standard".into();
    };
    let mut keys: Vec<&String> = t.keys().collect();
    keys.sort();
    keys.iter()
        .map(|k| match &t[k.as_str()] {
            // The inner str prints unquoted; a toml::Value prints as TOML.
            toml::Value::String(v) => format!("{k} = {v}"),
            v => format!("{k} = {v}"),
        })
        .collect::<Vec<_>>()
        .join(", ")
}

/// `A,B` of `--versus A,B`: two method names.
pub fn parse_versus(v: &str) -> Result<(String, String)> {
    match v.split_once(',') {
        Some((a, b)) if !a.is_empty() && !b.is_empty() && !b.contains(',') => {
            Ok((a.into(), b.into()))
        }
        _ => anyhow::bail!("--versus {v}: give two methods, e.g. --versus soil,dapg"),
    }
}

/// One row per task and learner environment (`[env]`): method `a`'s and method `b`'s
/// last-`LAST_N` success over their seeds, the difference of the means, and whether "a > b"
/// holds — on every seed both have, or on the mean only (issue 14's claim table).
pub fn markdown_versus(rows: &[RunSummary], a: &str, b: &str) -> String {
    let mut groups: Vec<(&str, &str)> = Vec::new();
    for r in rows {
        let key = (r.task.as_str(), r.variant.as_str());
        if !groups.contains(&key) {
            groups.push(key);
        }
    }
    let mut s = format!(
        "| task | learner environment | {a} last-{LAST_N} success % | {b} last-{LAST_N} success % | {a} − {b} (points) | \"{a} > {b}\" |\n|---|---|---|---|---:|---|\n"
    );
    for (task, variant) in groups {
        let of = |m: &str| -> Vec<&RunSummary> {
            rows.iter()
                .filter(|r| r.task == task && r.variant == variant && r.method == m)
                .collect()
        };
        let (ra, rb) = (of(a), of(b));
        let last = |g: &[&RunSummary]| g.iter().map(|r| r.last_success).collect::<Vec<_>>();
        let cell = |g: &[&RunSummary]| {
            if g.is_empty() {
                return "—".to_string();
            }
            let xs = last(g);
            let (mean, std) = mean_std(&xs);
            let iters = g.iter().map(|r| r.iterations).min().unwrap_or(0);
            let seeds: Vec<String> = g.iter().map(|r| r.seed.to_string()).collect();
            if g.len() > 1 {
                let each: Vec<String> = xs.iter().map(|x| format!("{x:.1}")).collect();
                format!(
                    "{mean:.1} ± {std:.1} ({}; seeds {}, {iters} it.)",
                    each.join(", "),
                    seeds.join(", ")
                )
            } else {
                format!("{mean:.1} (seed {}, {iters} it.)", seeds[0])
            }
        };
        let (diff, verdict) = if ra.is_empty() || rb.is_empty() {
            ("—".to_string(), "—".to_string())
        } else {
            let d = mean_std(&last(&ra)).0 - mean_std(&last(&rb)).0;
            let paired: Vec<f64> = ra
                .iter()
                .filter_map(|x| {
                    rb.iter()
                        .find(|y| y.seed == x.seed)
                        .map(|y| x.last_success - y.last_success)
                })
                .collect();
            let verdict = if d <= 0.0 {
                "no"
            } else if !paired.is_empty() && paired.iter().all(|&p| p > 0.0) {
                "yes, on every seed"
            } else {
                "on the mean only"
            };
            (format!("{d:+.1}"), verdict.to_string())
        };
        s += &format!(
            "| {task} | {variant} | {} | {} | {diff} | {verdict} |\n",
            cell(&ra),
            cell(&rb)
        );
    }
    s
}

/// One row per setting (runs whose configs differ only in the seed), in first-seen order:
/// mean ± std over its seeds of the last-`LAST_N` success (with each seed's value), the final
/// and best success and the final return.
pub fn markdown_by_setting(rows: &[RunSummary]) -> String {
    let mut groups: Vec<Vec<&RunSummary>> = Vec::new();
    for r in rows {
        match groups.iter_mut().find(|g| g[0].setting == r.setting) {
            Some(g) => g.push(r),
            None => groups.push(vec![r]),
        }
    }
    let mut s = format!("| setting | task | method | seeds | iterations | last-{LAST_N} success % (per seed) | final success % | best success % | final eval return |\n|---|---|---|---|---|---|---|---|---|\n");
    // The first run's name, its seed suffix dropped: grid runs are `<task>-<method>[-<variant>]-s<seed>`.
    let label_of = |g: &[&RunSummary]| {
        let name = &g[0].run;
        name.strip_suffix(&format!("-s{}", g[0].seed))
            .unwrap_or(name)
            .to_string()
    };
    let labels: Vec<String> = groups.iter().map(|g| label_of(g)).collect();
    for (gi, g) in groups.iter().enumerate() {
        let label = if labels.iter().filter(|l| **l == labels[gi]).count() > 1 {
            format!("{}/{}", g[0].parent, labels[gi])
        } else {
            labels[gi].clone()
        };
        let stat = |f: fn(&RunSummary) -> f64, digits: usize| {
            let xs: Vec<f64> = g.iter().map(|r| f(r)).collect();
            let (mean, std) = mean_std(&xs);
            if xs.len() > 1 {
                format!("{mean:.digits$} ± {std:.digits$}")
            } else {
                format!("{mean:.digits$}")
            }
        };
        let seeds: Vec<String> = g.iter().map(|r| r.seed.to_string()).collect();
        let iters = g.iter().map(|r| r.iterations).min().unwrap_or(0);
        let last = if g.len() > 1 {
            let each: Vec<String> = g.iter().map(|r| format!("{:.1}", r.last_success)).collect();
            format!("{} ({})", stat(|r| r.last_success, 1), each.join(", "))
        } else {
            stat(|r| r.last_success, 1)
        };
        s += &format!(
            "| {label} | {} | {} | {} | {iters}/{} | {last} | {} | {} | {} |\n",
            g[0].task,
            g[0].method,
            seeds.join(", "),
            g[0].planned,
            stat(|r| r.final_success, 0),
            stat(|r| r.best_success, 0),
            stat(|r| r.final_score, 1),
        );
    }
    s
}

/// Mean and sample standard deviation (0 for one value).
fn mean_std(xs: &[f64]) -> (f64, f64) {
    let n = xs.len() as f64;
    let mean = xs.iter().sum::<f64>() / n;
    let var = if xs.len() > 1 {
        xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0)
    } else {
        0.0
    };
    (mean, var.sqrt())
}

pub fn markdown(rows: &[RunSummary], threshold: f64) -> String {
    let mut s = format!(
        "| run | task | method | seed | iterations | last-{LAST_N} success % | final success % | best success % | final eval return | first iter ≥ {threshold:.0} % | env steps | wall time |\n|---|---|---|---|---|---|---|---|---|---|---|---|\n"
    );
    for r in rows {
        s += &format!(
            "| {} | {} | {} | {} | {}/{} | {:.1} | {:.0} | {:.0} | {:.1} | {} | {:.2} M | {:.0} min |\n",
            r.run,
            r.task,
            r.method,
            r.seed,
            r.iterations,
            r.planned,
            r.last_success,
            r.final_success,
            r.best_success,
            r.final_score,
            r.first_at_threshold.map_or("—".into(), |i| i.to_string()),
            r.env_steps as f64 / 1e6,
            r.wall_seconds / 60.0
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(name: &str, seed: u64, setting: &str, final_success: f64, best: f64) -> RunSummary {
        RunSummary {
            run: name.into(),
            task: "pen".into(),
            method: "soil".into(),
            seed,
            iterations: 100,
            planned: 100,
            final_success,
            best_success: best,
            last_success: final_success / 2.0,
            final_score: 1.0,
            first_at_threshold: None,
            env_steps: 0,
            wall_seconds: 0.0,
            setting: setting.into(),
            parent: format!("grid-{setting}"),
            variant: "standard".into(),
        }
    }

    #[test]
    fn versus_pairs_two_methods_per_learner_environment() {
        let at = |method: &str, seed: u64, variant: &str, last: f64| RunSummary {
            method: method.into(),
            variant: variant.into(),
            last_success: last,
            ..run("x", seed, "s", 0.0, 0.0)
        };
        let rows = [
            at("soil", 1, "finger_mass_scale = 16.0", 40.0),
            at("dapg", 1, "finger_mass_scale = 16.0", 90.0),
            at("soil", 1, "fingers = 10011", 60.0),
            at("soil", 2, "fingers = 10011", 20.0),
            at("dapg", 1, "fingers = 10011", 50.0),
            at("dapg", 2, "fingers = 10011", 10.0),
            at("soil", 1, "object = box", 70.0),
            at("soil", 2, "object = box", 10.0),
            at("dapg", 1, "object = box", 30.0),
            at("dapg", 2, "object = box", 30.0),
            at("soil", 1, "object = banana", 5.0),
        ];
        let t = markdown_versus(&rows, "soil", "dapg");
        let lines: Vec<&str> = t.lines().collect();
        assert_eq!(lines.len(), 6, "{t}");
        assert!(
            lines[0].contains("| soil − dapg (points) | \"soil > dapg\" |"),
            "{t}"
        );
        assert_eq!(
            lines[2],
            "| pen | finger_mass_scale = 16.0 | 40.0 (seed 1, 100 it.) | 90.0 (seed 1, 100 it.) | -50.0 | no |"
        );
        assert_eq!(
            lines[3],
            "| pen | fingers = 10011 | 40.0 ± 28.3 (60.0, 20.0; seeds 1, 2, 100 it.) | 30.0 ± 28.3 (50.0, 10.0; seeds 1, 2, 100 it.) | +10.0 | yes, on every seed |"
        );
        assert!(lines[4].ends_with("| +10.0 | on the mean only |"), "{t}");
        assert!(lines[5].ends_with("| — | — | — |"), "{t}");
    }

    #[test]
    fn the_variant_is_the_env_table_or_standard() {
        let t: toml::Table =
            toml::from_str("[env]\nfingers = \"10011\"\nfinger_mass_scale = 16.0\n").unwrap();
        assert_eq!(
            variant_of(t.get("env")),
            "finger_mass_scale = 16.0, fingers = 10011"
        );
        assert_eq!(variant_of(None), "standard");
        let empty: toml::Table = toml::from_str("[env]\n").unwrap();
        assert_eq!(variant_of(empty.get("env")), "standard");
    }

    #[test]
    fn seeds_of_one_setting_share_a_row_with_mean_and_std() {
        let rows = [
            run("pen-soil-s1", 1, "a", 60.0, 68.0),
            run("pen-npg-s1", 1, "b", 0.0, 4.0),
            run("pen-soil-s2", 2, "a", 40.0, 56.0),
        ];
        let t = markdown_by_setting(&rows);
        let lines: Vec<&str> = t.lines().collect();
        assert_eq!(lines.len(), 4, "{t}");
        assert_eq!(
            lines[2],
            "| pen-soil | pen | soil | 1, 2 | 100/100 | 25.0 ± 7.1 (30.0, 20.0) | 50 ± 14 | 62 ± 8 | 1.0 ± 0.0 |"
        );
        assert_eq!(
            lines[3],
            "| pen-npg | pen | soil | 1 | 100/100 | 0.0 | 0 | 4 | 1.0 |"
        );
        // Two settings under one name are told apart by their directories.
        let twins = [
            run("pen-npg-s1", 1, "a", 0.0, 4.0),
            run("pen-npg-s1", 1, "b", 0.0, 4.0),
        ];
        let t2 = markdown_by_setting(&twins);
        assert!(
            t2.contains("| grid-a/pen-npg |") && t2.contains("| grid-b/pen-npg |"),
            "{t2}"
        );
    }

    /// `last_success` is the mean over the last ten rows of a real run directory, or over all
    /// of them when the run is shorter.
    #[test]
    fn last_success_averages_the_final_ten_evaluations() {
        let committed = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../docs/results/fidelity-door-pen/pen-soil-hand-tanh-bc-s123");
        let cfg = std::fs::read(committed.join(CONFIG)).expect("a committed run's config");
        for (n, want) in [(15usize, 9.5), (3, 1.0)] {
            let dir = tempfile::tempdir().unwrap();
            std::fs::write(dir.path().join(CONFIG), &cfg).unwrap();
            let jsonl: String = (0..n)
                .map(|i| format!("{{\"eval_success\": {i}.0, \"eval_score\": 0.0}}\n"))
                .collect();
            std::fs::write(dir.path().join("metrics.jsonl"), jsonl).unwrap();
            let r = summarize(dir.path(), DEFAULT_THRESHOLD).unwrap();
            assert_eq!((r.iterations, r.last_success), (n, want));
            assert_eq!(r.final_success, (n - 1) as f64);
        }
    }
}
