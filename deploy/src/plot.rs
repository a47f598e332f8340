//! `soil plot RUN...`: learning curves from run directories (`config.toml` + `metrics.csv`),
//! written as `<stem>.png` and `<stem>.svg`.
//!
//! Runs are grouped into curves by a label (the method, plus the values of any config keys
//! asked for, e.g. `learner.lam_1` → "soil λ1=0.99"); runs sharing a label are seeds of one
//! curve, drawn as the mean with a ±1 sample-std band clipped to the seeds' range. Rows are
//! matched across runs by their `iteration` value. Runs of unequal length: at each iteration
//! the mean and std are over the runs that have a finite value there, so a curve's tail may
//! rest on fewer seeds than its legend counts. With `--x env-steps` a run's x is its
//! cumulative `env_steps`, and the curve's x at an iteration is the mean of its runs' x there
//! (pen's per-iteration steps vary, so the runs' x never coincide exactly).
//!
//! Text needs a font: plotters is built with `ab_glyph` (no fontconfig / freetype), and the
//! font is read at run time from Debian's `fonts-dejavu-core` (or `$SOIL_FONT`).

use anyhow::{anyhow, bail, Context, Result};
use plotters::coord::Shift;
use plotters::prelude::*;
use serde_json::Value;
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

pub const METRICS_CSV: &str = "metrics.csv";
pub const METRICS_JSONL: &str = "metrics.jsonl";
/// Debian 12's `fonts-dejavu-core`.
pub const DEFAULT_FONT: &str = "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf";
pub(crate) const FONT: &str = "sans-serif";

/// `clap::ValueEnum` so the command line takes `--x iterations|env-steps`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum XAxis {
    Iterations,
    /// Cumulative `env_steps` (drawn in millions).
    EnvSteps,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum GroupBy {
    /// One curve per method (+ label keys); seeds of the same label are aggregated.
    Method,
    /// One curve per run directory (label: the directory's name, + label keys).
    Run,
}

#[derive(Debug, Clone)]
pub struct PlotSpec {
    /// Column of metrics.csv on the y axis.
    pub metric: String,
    /// A second metric, drawn as a right-hand panel with the same groups and colours.
    pub second: Option<String>,
    pub x: XAxis,
    /// Logarithmic y axis (inverse-model errors span decades when labels blow up); a panel
    /// whose metric has values ≤ 0 stays linear.
    pub log_y: bool,
    pub group_by: GroupBy,
    /// Dotted config keys whose values join the label, e.g. `learner.lam_1`.
    pub label_keys: Vec<String>,
    /// Figure title; default "<metric> (<task>)" or "<metric> and <second>".
    pub title: Option<String>,
    /// Output path without extension; `.png` and `.svg` are appended.
    pub out: PathBuf,
    /// Size of one panel in pixels.
    pub panel_size: (u32, u32),
}

impl Default for PlotSpec {
    fn default() -> Self {
        PlotSpec {
            metric: "eval_success".into(),
            second: None,
            x: XAxis::Iterations,
            log_y: false,
            group_by: GroupBy::Method,
            label_keys: Vec::new(),
            title: None,
            out: PathBuf::from("plot"),
            panel_size: (900, 600),
        }
    }
}

/// A run directory as read for plotting: its config flattened to dotted keys (so any key can
/// label a curve, whatever the config schema was when the run was made) and its metric table.
#[derive(Debug, Clone)]
pub struct Run {
    pub dir: PathBuf,
    pub config: BTreeMap<String, String>,
    pub metrics: Metrics,
}

impl Run {
    pub fn method(&self) -> &str {
        self.config.get("method").map_or("?", String::as_str)
    }
    pub fn task(&self) -> &str {
        self.config.get("task").map_or("?", String::as_str)
    }
    pub fn seed(&self) -> Option<&str> {
        self.config.get("seed").map(String::as_str)
    }
    fn name(&self) -> String {
        self.dir.file_name().map_or_else(
            || self.dir.display().to_string(),
            |n| n.to_string_lossy().into_owned(),
        )
    }
}

/// The metric rows as text cells, parsed per column on use, so a bad cell is reported only
/// when (and where) it matters.
#[derive(Debug, Clone)]
pub struct Metrics {
    pub file: PathBuf,
    pub header: Vec<String>,
    pub rows: Vec<Vec<String>>,
}

impl Metrics {
    pub fn read_csv(file: &Path) -> Result<Metrics> {
        let text =
            std::fs::read_to_string(file).with_context(|| format!("reading {}", file.display()))?;
        let mut lines = text
            .lines()
            .enumerate()
            .filter(|(_, l)| !l.trim().is_empty());
        let Some((_, head)) = lines.next() else {
            bail!("{}: empty metrics file", file.display())
        };
        let header: Vec<String> = head.split(',').map(|h| h.trim().to_string()).collect();
        let mut rows = Vec::new();
        for (i, line) in lines {
            let cells: Vec<String> = line.split(',').map(|c| c.trim().to_string()).collect();
            if cells.len() != header.len() {
                bail!(
                    "{}: line {} has {} fields, the header has {}",
                    file.display(),
                    i + 1,
                    cells.len(),
                    header.len()
                );
            }
            rows.push(cells);
        }
        Metrics::checked(Metrics {
            file: file.to_path_buf(),
            header,
            rows,
        })
    }

    /// The same table from metrics.jsonl, for run directories without the CSV.
    pub fn read_jsonl(file: &Path) -> Result<Metrics> {
        let text =
            std::fs::read_to_string(file).with_context(|| format!("reading {}", file.display()))?;
        let mut header: Vec<String> = Vec::new();
        let mut rows = Vec::new();
        for (i, line) in text
            .lines()
            .enumerate()
            .filter(|(_, l)| !l.trim().is_empty())
        {
            let row: serde_json::Map<String, Value> =
                serde_json::from_str(line).with_context(|| {
                    format!("{}: line {} is not a JSON object", file.display(), i + 1)
                })?;
            if header.is_empty() {
                header = row.keys().cloned().collect();
            }
            rows.push(
                header
                    .iter()
                    .map(|k| match row.get(k) {
                        None | Some(Value::Null) => String::new(),
                        Some(Value::String(s)) => s.clone(),
                        Some(v) => v.to_string(),
                    })
                    .collect(),
            );
        }
        Metrics::checked(Metrics {
            file: file.to_path_buf(),
            header,
            rows,
        })
    }

    /// These rows with `other`'s columns added, matched on `iteration` (empty cells where
    /// `other` has no row; columns already here are kept as they are).
    pub fn joined(mut self, other: &Metrics) -> Result<Metrics> {
        let key = |m: &Metrics| m.header.iter().position(|h| h == "iteration");
        let (Some(i), Some(j)) = (key(&self), key(other)) else {
            bail!("{}: no `iteration` column to join on", other.file.display());
        };
        let by_iter: BTreeMap<&str, &Vec<String>> =
            other.rows.iter().map(|r| (r[j].as_str(), r)).collect();
        let cols: Vec<usize> = (0..other.header.len())
            .filter(|&c| !self.header.contains(&other.header[c]))
            .collect();
        self.header
            .extend(cols.iter().map(|&c| other.header[c].clone()));
        for row in &mut self.rows {
            let theirs = by_iter.get(row[i].as_str());
            row.extend(
                cols.iter()
                    .map(|&c| theirs.map_or_else(String::new, |r| r[c].clone())),
            );
        }
        Ok(self)
    }

    fn checked(m: Metrics) -> Result<Metrics> {
        // Every metrics file the trainers write starts with `iteration`; without it this is
        // not one (or it is torn), and rows could not be matched across seeds.
        if !m.header.iter().any(|h| h == "iteration") {
            bail!(
                "{}: not a metrics file (no `iteration` column in the header)",
                m.file.display()
            );
        }
        if m.rows.is_empty() {
            bail!("{}: no rows", m.file.display());
        }
        Ok(m)
    }

    /// The column as numbers (empty cells, i.e. nulls, are NaN); None when absent.
    pub fn column(&self, name: &str) -> Result<Option<Vec<f64>>> {
        let Some(j) = self.header.iter().position(|h| h == name) else {
            return Ok(None);
        };
        self.rows
            .iter()
            .enumerate()
            .map(|(i, r)| {
                let c = r[j].as_str();
                match c {
                    "" | "null" | "NaN" | "nan" => Ok(f64::NAN),
                    "true" => Ok(1.0),
                    "false" => Ok(0.0),
                    _ => c.parse::<f64>().with_context(|| {
                        format!(
                            "{}: row {} column `{name}`: `{c}` is not a number",
                            self.file.display(),
                            i + 1
                        )
                    }),
                }
            })
            .collect::<Result<Vec<_>>>()
            .map(Some)
    }
}

/// Reads one run directory: config.toml (required: it names the method) and metrics.csv
/// (metrics.jsonl when there is no CSV).
pub fn load_run(dir: &Path) -> Result<Run> {
    if !dir.is_dir() {
        bail!("{}: not a directory", dir.display());
    }
    let cfg_path = dir.join("config.toml");
    let text = std::fs::read_to_string(&cfg_path)
        .with_context(|| format!("reading {} (not a run directory?)", cfg_path.display()))?;
    let table: toml::Table =
        toml::from_str(&text).with_context(|| format!("{}: not valid TOML", cfg_path.display()))?;
    let mut config = BTreeMap::new();
    flatten("", &table, &mut config);
    let csv = dir.join(METRICS_CSV);
    let jsonl = dir.join(METRICS_JSONL);
    let metrics = if csv.exists() {
        Metrics::read_csv(&csv)?
    } else if jsonl.exists() {
        Metrics::read_jsonl(&jsonl)?
    } else {
        bail!(
            "{}: missing (and no {METRICS_JSONL} beside it)",
            csv.display()
        );
    };
    // `soil diagnose consistency`'s columns, where it has been run on this directory.
    let extra = dir.join(crate::consistency::CSV);
    let metrics = if extra.is_file() {
        metrics.joined(&Metrics::read_csv(&extra)?)?
    } else {
        metrics
    };
    Ok(Run {
        dir: dir.to_path_buf(),
        config,
        metrics,
    })
}

fn flatten(prefix: &str, t: &toml::Table, out: &mut BTreeMap<String, String>) {
    for (k, v) in t {
        let key = if prefix.is_empty() {
            k.clone()
        } else {
            format!("{prefix}.{k}")
        };
        match v {
            toml::Value::Table(sub) => flatten(&key, sub, out),
            toml::Value::String(s) => {
                out.insert(key, s.clone());
            }
            other => {
                out.insert(key, other.to_string());
            }
        }
    }
}

/// How a config key reads in a legend: its last segment, with the paper's symbols for λ0/λ1.
fn key_name(key: &str) -> String {
    match key.rsplit('.').next().unwrap_or(key) {
        "lam_0" => "λ0".into(),
        "lam_1" => "λ1".into(),
        other => other.into(),
    }
}

/// The curve label of a run. The task is prepended when the runs span several tasks.
pub fn group_label(run: &Run, spec: &PlotSpec, several_tasks: bool) -> String {
    let mut parts = Vec::new();
    if several_tasks {
        parts.push(run.task().to_string());
    }
    parts.push(match spec.group_by {
        GroupBy::Method => run.method().to_string(),
        GroupBy::Run => run.name(),
    });
    for k in &spec.label_keys {
        // An environment key left out is the task as specified: nothing to say.
        if k.starts_with("env.") && !run.config.contains_key(k) {
            continue;
        }
        let omitted = || {
            let (table, key) = match k.split_once('.')? {
                ("learner", key) => (soil_learner::OMITTED_AT_DEFAULT, key),
                ("inverse", key) => (soil_inverse::INVERSE_OMITTED_AT_DEFAULT, key),
                _ => return None,
            };
            table.iter().find(|(name, _)| *name == key).map(|(_, v)| *v)
        };
        parts.push(format!(
            "{}={}",
            key_name(k),
            run.config
                .get(k)
                .map(String::as_str)
                .or_else(omitted)
                .unwrap_or("—")
        ));
    }
    parts.join(" ")
}

/// One aggregated curve; `std` is NaN where fewer than two runs contribute, `min`/`max` are
/// the runs' extremes at each point.
#[derive(Debug, Clone)]
pub struct Curve {
    pub label: String,
    pub runs: usize,
    pub x: Vec<f64>,
    pub mean: Vec<f64>,
    pub std: Vec<f64>,
    pub min: Vec<f64>,
    pub max: Vec<f64>,
    pub count: Vec<usize>,
}

impl Curve {
    /// Band edges: mean ± std, clipped to the runs' range, so a band never claims values no
    /// seed reached (below 0 % success, say, for three seeds with one near 0).
    pub fn upper(&self, i: usize) -> f64 {
        (self.mean[i] + self.spread(i)).min(self.max[i])
    }
    pub fn lower(&self, i: usize) -> f64 {
        (self.mean[i] - self.spread(i)).max(self.min[i])
    }
    fn spread(&self, i: usize) -> f64 {
        if self.std[i].is_finite() {
            self.std[i]
        } else {
            0.0
        }
    }
}

/// Groups `runs` by label (first-appearance order, so colours follow the command line) and
/// aggregates `metric`. Runs without the column are left out of this metric's curves (NPG
/// has no inverse-model columns); it is an error when no run has it.
pub fn curves(runs: &[Run], spec: &PlotSpec, metric: &str) -> Result<Vec<Curve>> {
    let several_tasks = runs.iter().map(Run::task).collect::<BTreeSet<_>>().len() > 1;
    let mut groups: Vec<(String, Vec<&Run>)> = Vec::new();
    for r in runs {
        let label = group_label(r, spec, several_tasks);
        match groups.iter_mut().find(|(l, _)| *l == label) {
            Some((_, g)) => g.push(r),
            None => groups.push((label, vec![r])),
        }
    }
    let mut out = Vec::new();
    for (label, members) in groups {
        warn_if_conflated(&label, &members);
        // iteration -> (x, y) of each run with a finite y there
        let mut at: BTreeMap<i64, Vec<(f64, f64)>> = BTreeMap::new();
        let mut used = 0;
        for r in &members {
            let Some(y) = r.metrics.column(metric)? else {
                tracing::warn!(
                    "{}: no column `{metric}`; run left out of that curve",
                    r.metrics.file.display()
                );
                continue;
            };
            used += 1;
            let it = r.metrics.column("iteration")?.expect("checked on read");
            let x = match spec.x {
                XAxis::Iterations => it.clone(),
                XAxis::EnvSteps => {
                    let steps = r.metrics.column("env_steps")?.ok_or_else(|| {
                        anyhow!(
                            "{}: no column `env_steps` for --x env-steps",
                            r.metrics.file.display()
                        )
                    })?;
                    steps
                        .iter()
                        .scan(0.0, |acc, s| {
                            *acc += if s.is_finite() { *s } else { 0.0 };
                            Some(*acc / 1e6)
                        })
                        .collect()
                }
            };
            for ((i, x), y) in it.iter().zip(x).zip(y) {
                if i.is_finite() && y.is_finite() {
                    at.entry(*i as i64).or_default().push((x, y));
                }
            }
        }
        if used == 0 {
            continue;
        }
        let mut c = Curve {
            label,
            runs: used,
            x: vec![],
            mean: vec![],
            std: vec![],
            min: vec![],
            max: vec![],
            count: vec![],
        };
        for pts in at.values() {
            let n = pts.len() as f64;
            let mean = pts.iter().map(|p| p.1).sum::<f64>() / n;
            let std = if pts.len() > 1 {
                (pts.iter().map(|p| (p.1 - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt()
            } else {
                f64::NAN
            };
            c.x.push(pts.iter().map(|p| p.0).sum::<f64>() / n);
            c.mean.push(mean);
            c.std.push(std);
            let (lo, hi) = pts
                .iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
                    (lo.min(p.1), hi.max(p.1))
                });
            c.min.push(lo);
            c.max.push(hi);
            c.count.push(pts.len());
        }
        out.push(c);
    }
    if out.is_empty() {
        let files: Vec<String> = runs
            .iter()
            .map(|r| r.metrics.file.display().to_string())
            .collect();
        bail!("no run has a column `{metric}` (read {})", files.join(", "));
    }
    Ok(out)
}

/// Two runs with the same seed in one curve are not seeds of one configuration: say which
/// config keys tell them apart, so the user can add them with `--label`.
fn warn_if_conflated(label: &str, members: &[&Run]) {
    let seeds: BTreeSet<_> = members.iter().map(|r| r.seed()).collect();
    if seeds.len() == members.len() {
        return;
    }
    let keys: BTreeSet<&String> = members.iter().flat_map(|r| r.config.keys()).collect();
    let differing: Vec<&str> = keys
        .into_iter()
        .filter(|k| {
            k.as_str() != "seed"
                && members
                    .iter()
                    .map(|r| r.config.get(*k))
                    .collect::<BTreeSet<_>>()
                    .len()
                    > 1
        })
        .map(String::as_str)
        .collect();
    tracing::warn!(
        "curve `{label}` aggregates {} runs with repeated seeds; they differ in: {} (add --label KEY to separate them)",
        members.len(),
        if differing.is_empty() { "nothing in config.toml".to_string() } else { differing.join(", ") }
    );
}

/// Renders the runs as `<spec.out>.png` and `<spec.out>.svg`; returns both paths.
pub fn plot_runs(run_dirs: &[PathBuf], spec: &PlotSpec) -> Result<Vec<PathBuf>> {
    if run_dirs.is_empty() {
        bail!("no run directories to plot");
    }
    let runs = run_dirs
        .iter()
        .map(|d| load_run(d))
        .collect::<Result<Vec<_>>>()?;
    let mut panels = vec![Panel::new(&spec.metric, curves(&runs, spec, &spec.metric)?)];
    if let Some(m) = &spec.second {
        panels.push(Panel::new(m, curves(&runs, spec, m)?));
    }
    let tasks: BTreeSet<&str> = runs.iter().map(Run::task).collect();
    let title = spec.title.clone().unwrap_or_else(|| {
        let what = panels
            .iter()
            .map(|p| p.metric.as_str())
            .collect::<Vec<_>>()
            .join(" and ");
        format!(
            "{what} ({})",
            tasks.into_iter().collect::<Vec<_>>().join(", ")
        )
    });
    draw(spec, title, panels)
}

/// One metric over several sets of runs, one captioned panel per set side by side (the
/// paper's mismatch figure: dynamics | morphology | objects).
pub fn plot_panels(sets: &[(String, Vec<PathBuf>)], spec: &PlotSpec) -> Result<Vec<PathBuf>> {
    let mut panels = Vec::new();
    for (caption, dirs) in sets {
        let runs = dirs
            .iter()
            .map(|d| load_run(d))
            .collect::<Result<Vec<_>>>()?;
        let mut p = Panel::new(&spec.metric, curves(&runs, spec, &spec.metric)?);
        p.caption = Some(caption.clone());
        panels.push(p);
    }
    if panels.is_empty() {
        bail!("no panels to plot");
    }
    let title = spec.title.clone().unwrap_or_else(|| spec.metric.clone());
    draw(spec, title, panels)
}

fn draw(spec: &PlotSpec, title: String, panels: Vec<Panel>) -> Result<Vec<PathBuf>> {
    // Colours by label across panels, so one group is one colour in all of them.
    let mut labels: Vec<String> = Vec::new();
    for c in panels.iter().flat_map(|p| &p.curves) {
        if !labels.contains(&c.label) {
            labels.push(c.label.clone());
        }
    }
    let fig = Figure {
        title,
        panels,
        labels,
        x: spec.x,
        log_y: spec.log_y,
    };

    ensure_font()?;
    if let Some(parent) = spec.out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("creating {}", parent.display()))?;
    }
    let size = (
        spec.panel_size.0 * fig.panels.len() as u32,
        spec.panel_size.1,
    );
    let png = with_ext(&spec.out, "png");
    let svg = with_ext(&spec.out, "svg");
    render(BitMapBackend::new(&png, size).into_drawing_area(), &fig)
        .with_context(|| format!("drawing {}", png.display()))?;
    render(SVGBackend::new(&svg, size).into_drawing_area(), &fig)
        .with_context(|| format!("drawing {}", svg.display()))?;
    Ok(vec![png, svg])
}

/// Two panels side by side, e.g. `inv_err_demo` next to `eval_score`.
pub fn plot_pair(
    run_dirs: &[PathBuf],
    spec: &PlotSpec,
    left: &str,
    right: &str,
) -> Result<Vec<PathBuf>> {
    let spec = PlotSpec {
        metric: left.into(),
        second: Some(right.into()),
        ..spec.clone()
    };
    plot_runs(run_dirs, &spec)
}

fn with_ext(stem: &Path, ext: &str) -> PathBuf {
    let mut s = stem.as_os_str().to_owned();
    s.push(".");
    s.push(ext);
    PathBuf::from(s)
}

struct Panel {
    metric: String,
    /// Drawn above the panel (several run sets in one figure); none for a metric pair.
    caption: Option<String>,
    curves: Vec<Curve>,
}

impl Panel {
    fn new(metric: &str, curves: Vec<Curve>) -> Panel {
        Panel {
            metric: metric.to_string(),
            caption: None,
            curves,
        }
    }
}

struct Figure {
    title: String,
    panels: Vec<Panel>,
    labels: Vec<String>,
    x: XAxis,
    log_y: bool,
}

/// Tableau 10: distinct, and readable for the common colour-vision deficiencies.
const COLOURS: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

fn render<DB: DrawingBackend>(root: DrawingArea<DB, Shift>, fig: &Figure) -> Result<()>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE)?;
    let body = root.titled(&fig.title, (FONT, 26))?;
    // The legend sits right of the panels, one for the figure: it never hides a curve, and
    // in a pair the same colour is the same group in both panels.
    let entries: Vec<String> = fig
        .labels
        .iter()
        .map(|l| {
            let runs = fig
                .panels
                .iter()
                .flat_map(|p| &p.curves)
                .filter(|c| c.label == *l)
                .map(|c| c.runs)
                .max()
                .unwrap_or(0);
            format!("{l} ({runs} seed{})", if runs == 1 { "" } else { "s" })
        })
        .collect();
    let legend_font: TextStyle = (FONT, 15).into();
    let width = body.dim_in_pixel().0;
    // At most half the figure; a longer entry wraps at spaces rather than running off the edge.
    let mut text_w = 0;
    for e in &entries {
        text_w = text_w.max(body.estimate_text_size(e, &legend_font)?.0);
    }
    let legend_w = (text_w + 60).min(width / 2);
    let room = legend_w.saturating_sub(42);
    let mut wrapped: Vec<Vec<String>> = vec![];
    for e in &entries {
        let mut lines: Vec<String> = vec![];
        for word in e.split(' ') {
            match lines.last_mut() {
                Some(line)
                    if body
                        .estimate_text_size(&format!("{line} {word}"), &legend_font)?
                        .0
                        <= room =>
                {
                    line.push(' ');
                    line.push_str(word);
                }
                _ => lines.push(word.to_string()),
            }
        }
        wrapped.push(lines);
    }
    let (plots, legend) = body.split_horizontally(width - legend_w);
    let mut y = 50;
    for (i, lines) in wrapped.iter().enumerate() {
        let x = 10;
        let colour = COLOURS[i % COLOURS.len()];
        legend.draw(&PathElement::new(
            vec![(x, y), (x + 24, y)],
            colour.stroke_width(3),
        ))?;
        for (j, line) in lines.iter().enumerate() {
            legend.draw(&Text::new(
                line.as_str(),
                (x + 32, y - 8 + 18 * j as i32),
                legend_font.clone(),
            ))?;
        }
        y += 24 + 18 * (lines.len() as i32 - 1);
    }
    let areas = plots.split_evenly((1, fig.panels.len()));
    for (area, p) in areas.iter().zip(&fig.panels) {
        match &p.caption {
            Some(c) => panel(&area.titled(c, (FONT, 20))?, fig, &p.metric, &p.curves)?,
            None => panel(area, fig, &p.metric, &p.curves)?,
        }
    }
    root.present()?;
    Ok(())
}

/// Tick labels without plotters' fixed "10.0" decimals.
fn tick(v: &f64) -> String {
    let a = v.abs();
    if a == 0.0 {
        "0".into()
    } else if !(1e-3..1e6).contains(&a) {
        format!("{v:.1e}")
    } else {
        let s = format!("{v:.3}");
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    }
}

/// A log axis gets a grid line at every 1..9 × 10^k but labels only at 1, 2, 3 and 5 × 10^k,
/// which stay legible over several decades.
fn log_tick(v: &f64) -> String {
    let mantissa = v / 10f64.powf(v.log10().floor());
    if [1.0, 2.0, 3.0, 5.0]
        .iter()
        .any(|m| (mantissa - m).abs() < 1e-6)
    {
        tick(v)
    } else {
        String::new()
    }
}

fn panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    fig: &Figure,
    metric: &str,
    curves: &[Curve],
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let (mut y0, mut y1, mut x1) = (f64::INFINITY, f64::NEG_INFINITY, 0.0f64);
    let mut min_mean = f64::INFINITY;
    for c in curves {
        for i in 0..c.x.len() {
            y0 = y0.min(c.lower(i));
            y1 = y1.max(c.upper(i));
            x1 = x1.max(c.x[i]);
            min_mean = min_mean.min(c.mean[i]);
        }
    }
    let x1 = if x1 > 0.0 { x1 } else { 1.0 };
    let mut builder = ChartBuilder::on(area);
    builder
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(75);
    // A log axis only for a metric that stays positive (errors, not returns), so one flag
    // serves a pair like inv_err_demo | eval_score.
    let log_y = fig.log_y && min_mean > 0.0 && min_mean.is_finite();
    if fig.log_y && !log_y {
        tracing::warn!("`{metric}` has values ≤ 0: linear axis instead of log");
    }
    if log_y {
        // The floor is the power of ten below the smallest mean (with room), so plotters' ticks,
        // which start at a power of ten, label the whole axis; band edges are clamped to it.
        // (A hair below it: plotters starts at 10^ceil(log10(floor)), and ln(0.1)/ln(10) rounds
        // above −1.)
        let floor = 10f64.powf((min_mean / 1.5).log10().floor()) * 0.999;
        let top = if y1 > floor { y1 * 1.5 } else { floor * 10.0 };
        let chart = builder.build_cartesian_2d(0.0..x1, (floor..top).log_scale())?;
        draw_curves(chart, fig, metric, curves, floor, true)
    } else {
        if !(y0.is_finite() && y1.is_finite()) {
            (y0, y1) = (0.0, 1.0);
        }
        let pad = if y1 > y0 { 0.05 * (y1 - y0) } else { 1.0 };
        let chart = builder.build_cartesian_2d(0.0..x1, (y0 - pad)..(y1 + pad))?;
        draw_curves(chart, fig, metric, curves, f64::NEG_INFINITY, false)
    }
}

fn draw_curves<DB, Y>(
    mut chart: ChartContext<'_, DB, Cartesian2d<plotters::coord::types::RangedCoordf64, Y>>,
    fig: &Figure,
    metric: &str,
    curves: &[Curve],
    floor: f64,
    log_y: bool,
) -> Result<()>
where
    DB: DrawingBackend,
    DB::ErrorType: 'static,
    Y: Ranged<ValueType = f64> + plotters::coord::ranged1d::ValueFormatter<f64>,
{
    let mut mesh = chart.configure_mesh();
    if log_y {
        // Enough key points that plotters fills every decade of a log axis (it drops the
        // in-between ones when asked for few).
        mesh.y_labels(40);
    }
    mesh.x_desc(match fig.x {
        XAxis::Iterations => "iteration",
        XAxis::EnvSteps => "environment steps (millions)",
    })
    .y_desc(if log_y {
        format!("{metric} (log scale)")
    } else {
        metric.to_string()
    })
    .x_label_formatter(&tick)
    .y_label_formatter(if log_y { &log_tick } else { &tick })
    .label_style((FONT, 15))
    .axis_desc_style((FONT, 17))
    .light_line_style(WHITE.mix(0.0))
    .draw()?;
    for c in curves {
        let colour =
            COLOURS[fig.labels.iter().position(|l| *l == c.label).unwrap_or(0) % COLOURS.len()];
        if c.count.iter().any(|&n| n > 1) {
            // Band as one polygon: upper edge forward, lower edge back (zero width where a
            // single run is left, so it stays one shape).
            let mut pts: Vec<(f64, f64)> = (0..c.x.len())
                .map(|i| (c.x[i], c.upper(i).max(floor)))
                .collect();
            pts.extend(
                (0..c.x.len())
                    .rev()
                    .map(|i| (c.x[i], c.lower(i).max(floor))),
            );
            chart.draw_series(std::iter::once(Polygon::new(pts, colour.mix(0.2).filled())))?;
        }
        let line = c.x.iter().copied().zip(c.mean.iter().copied());
        chart.draw_series(LineSeries::new(line, colour.stroke_width(2)))?;
    }
    Ok(())
}

/// Registers the font once per process. ab_glyph wants `'static` bytes, hence the leak (one
/// font file per process).
pub(crate) fn ensure_font() -> Result<()> {
    static DONE: OnceLock<std::result::Result<(), String>> = OnceLock::new();
    DONE.get_or_init(|| {
        let (path, from_env) = match std::env::var_os("SOIL_FONT") {
            Some(p) => (PathBuf::from(p), true),
            None => (PathBuf::from(DEFAULT_FONT), false),
        };
        let bytes = std::fs::read(&path).map_err(|e| {
            if from_env {
                format!("font {} (from $SOIL_FONT): {e}", path.display())
            } else {
                format!(
                    "font {}: {e}; install it with `apt-get install fonts-dejavu-core` (deploy/setup.sh does), or point $SOIL_FONT at a .ttf",
                    path.display()
                )
            }
        })?;
        let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
        plotters::style::register_font(FONT, FontStyle::Normal, bytes)
            .map_err(|_| format!("font {}: not a TrueType/OpenType font", path.display()))
    })
    .clone()
    .map_err(|e| anyhow!(e))
}
