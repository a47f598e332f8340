//! `soil experiment run`: executes the grid's unfinished runs, up to `parallel` at a time,
//! each resumed from its own checkpoint. Serial runs are threads of this process calling the
//! serial trainer; cluster runs are `soil cluster` subprocesses (each supervises its own
//! processes, has its own log, and is stopped with SIGTERM when this runner is stopped or
//! dies).

use super::grid::{self, Backend, Grid, PlannedRun};
use super::probe::{self, PidFile, RunState, RUN_PID};
use super::reuse;
use super::state::{self, now_unix, GridState, RunRecord, RUNNER_PID};
use crate::train::rundir::{config_change, ConfigChange, RunDir, CHECKPOINT, CONFIG};
use crate::train::{serial, RunConfig};
use anyhow::{anyhow, bail, Context, Result};
use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicI32, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

/// In a cluster run's directory: the output of its `soil cluster` processes (appended).
pub const CLUSTER_LOG: &str = "cluster.log";
const POLL: Duration = Duration::from_millis(200);

#[derive(Clone)]
pub struct RunOptions {
    /// Show what would run; start nothing and write nothing.
    pub dry_run: bool,
    /// ADROIT assets (serial backend).
    pub assets: PathBuf,
    /// The `soil` executable that runs `soil cluster` (default: the running executable, as
    /// `run_grid` starts).
    pub soil_exe: Option<PathBuf>,
    /// Stop after this many iterations in total, checkpointed, as an interruption would
    /// (serial backend only; tests use it to "kill" a grid).
    pub stop_after: Option<usize>,
    /// On SIGINT/SIGTERM: start nothing more, stop the cluster runs, and return an error
    /// (the command line sets it; a library caller keeps its own signal handling).
    pub handle_signals: bool,
    /// Run only the runs whose id matches one of these patterns (`*` matches any text, e.g.
    /// `pen-*-s124`); empty: every run. The others are left as they are.
    pub only: Vec<String>,
    /// Runs side by side and actors per run instead of the grid's `parallel` / `actors` (the
    /// curves do not depend on either: §determinism).
    pub parallel: Option<usize>,
    pub actors: Option<usize>,
}

impl RunOptions {
    /// Whether `--only` selects the run `id`.
    pub fn selects(&self, id: &str) -> bool {
        self.only.is_empty() || self.only.iter().any(|p| wildcard_match(p, id))
    }
}

/// `pattern` matches all of `text`, `*` standing for any (possibly empty) text.
fn wildcard_match(pattern: &str, text: &str) -> bool {
    let parts: Vec<&str> = pattern.split('*').collect();
    if parts.len() == 1 {
        return pattern == text;
    }
    let (first, last) = (parts[0], parts[parts.len() - 1]);
    if !text.starts_with(first) || text.len() < first.len() + last.len() || !text.ends_with(last) {
        return false;
    }
    // The middle pieces, leftmost first, in what the first and last pieces leave.
    let mut rest = &text[first.len()..text.len() - last.len()];
    for mid in &parts[1..parts.len() - 1] {
        match rest.find(mid) {
            Some(at) => rest = &rest[at + mid.len()..],
            None => return false,
        }
    }
    true
}

impl Default for RunOptions {
    fn default() -> Self {
        RunOptions {
            dry_run: false,
            assets: soil_actor::assets::default_dir(),
            soil_exe: None,
            stop_after: None,
            handle_signals: false,
            only: vec![],
            parallel: None,
            actors: None,
        }
    }
}

#[derive(Debug, Clone, serde::Serialize)]
pub struct Report {
    pub name: String,
    pub root: PathBuf,
    pub dry_run: bool,
    /// Every run of the grid in order, with its state before this invocation.
    pub plan: Vec<(String, RunState)>,
    /// Runs this invocation started (or, dry, would start).
    pub started: Vec<String>,
    /// Runs it finished.
    pub finished: Vec<String>,
    /// Runs it left partial (stopped by `stop_after`).
    pub stopped: Vec<String>,
    /// Runs it took from a finished twin in another grid (same config): (run, the twin's directory).
    pub reused: Vec<(String, PathBuf)>,
    /// Runs side by side and actors per run, as run (the grid's, or the options').
    pub parallel: usize,
    pub actors: usize,
}

impl Report {
    pub fn summary(&self) -> String {
        let done = self.plan.iter().filter(|(_, s)| s.finished()).count();
        if self.dry_run {
            let mut s = format!(
                "experiment {} ({}): {} runs, {done} done; {} side by side, {} actor(s) each\n",
                self.name,
                self.root.display(),
                self.plan.len(),
                self.parallel,
                self.actors
            );
            for (id, st) in &self.plan {
                let twin = self.reused.iter().find(|(r, _)| r == id).map(|(_, t)| t);
                let what = match twin {
                    Some(t) => format!("would copy {}", t.display()),
                    None if self.started.contains(id) => "would run".into(),
                    None if *st == RunState::Collected => "skip (collected)".into(),
                    None if *st == RunState::Done => "skip".into(),
                    None => "skip (not selected)".into(),
                };
                s += &format!("  {id:<40} {:<9} {what}\n", state_name(*st));
            }
            return s;
        }
        format!(
            "experiment {}: {} runs; {done} were done already, {} copied from other grids, {} started, {} finished, {} stopped part-way ({})\n",
            self.name,
            self.plan.len(),
            self.reused.len(),
            self.started.len(),
            self.finished.len(),
            self.stopped.len(),
            self.root.display()
        )
    }
}

pub fn state_name(s: RunState) -> &'static str {
    match s {
        RunState::Left => "left",
        RunState::Partial => "partial",
        RunState::Running => "running",
        RunState::Done => "done",
        RunState::Collected => "collected",
        RunState::Conflict => "conflict",
    }
}

/// Runs every unfinished run of the grid file at `path`. Finished runs are skipped, partial
/// ones continue from their checkpoints; a run whose directory holds another config is
/// refused (before anything starts). Fails at the end if any run failed (the others still ran).
pub fn run_grid(path: &Path, opts: &RunOptions) -> Result<Report> {
    let mut grid = grid::load(path)?;
    if let Some(p) = opts.parallel {
        grid.parallel = p.max(1);
    }
    if let Some(a) = opts.actors {
        grid.actors = a.max(1);
    }
    // The path of this executable, taken now: rebuilding `soil` while a grid runs replaces the
    // file, and the running process's own path then reads "<path> (deleted)".
    let mut opts = opts.clone();
    if opts.soil_exe.is_none() && grid.backend == Backend::Cluster {
        opts.soil_exe = Some(std::env::current_exe().context("locating the soil executable")?);
    }
    let opts = &opts;
    if opts.stop_after.is_some() && grid.backend != Backend::Serial {
        bail!(
            "{}: stop_after needs backend = \"serial\" (stop a cluster grid with Ctrl-C)",
            path.display()
        );
    }
    let probes = grid
        .runs
        .iter()
        .map(probe::probe)
        .collect::<Result<Vec<_>>>()?;
    if !opts.dry_run {
        // The demo files the selected unfinished runs read, made where they are missing.
        let mut needed = std::collections::BTreeSet::new();
        for (run, p) in grid.runs.iter().zip(&probes) {
            if opts.selects(&run.id) && !p.state.finished() && run.cfg.method.uses_demos() {
                if let Some(d) = &run.cfg.demos {
                    needed.insert((d.clone(), run.task));
                }
            }
        }
        let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
        for (path, task) in needed {
            crate::demos::ensure_standard(&path, task, &opts.assets, threads)
                .with_context(|| format!("{}: [demos] {task}", grid.file.display()))?;
        }
    }
    let conflicts: Vec<&PlannedRun> = grid
        .runs
        .iter()
        .zip(&probes)
        .filter(|(_, p)| p.state == RunState::Conflict)
        .map(|(r, _)| r)
        .collect();
    probe::refuse_conflicts(&conflicts, path)?;
    if let Some(p) = opts
        .only
        .iter()
        .find(|p| !grid.runs.iter().any(|r| wildcard_match(p, &r.id)))
    {
        let ids: Vec<&str> = grid.runs.iter().map(|r| r.id.as_str()).collect();
        bail!(
            "{}: --only {p:?} selects no run (the runs: {})",
            path.display(),
            ids.join(", ")
        );
    }
    let mut report = Report {
        name: grid.name.clone(),
        root: grid.root.clone(),
        dry_run: opts.dry_run,
        plan: grid
            .runs
            .iter()
            .zip(&probes)
            .map(|(r, p)| (r.id.clone(), p.state))
            .collect(),
        started: vec![],
        finished: vec![],
        stopped: vec![],
        reused: vec![],
        parallel: grid.parallel,
        actors: grid.actors,
    };
    if opts.dry_run {
        for (run, p) in grid.runs.iter().zip(&probes) {
            match p.state {
                RunState::Done | RunState::Collected => {}
                _ if !opts.selects(&run.id) => {}
                RunState::Left => match reuse::find_twin(run, &grid.root)? {
                    Some(twin) => report.reused.push((run.id.clone(), twin)),
                    None => report.started.push(run.id.clone()),
                },
                _ => report.started.push(run.id.clone()),
            }
        }
        return Ok(report);
    }

    std::fs::create_dir_all(&grid.root)
        .with_context(|| format!("creating {}", grid.root.display()))?;
    let me = std::process::id();
    let lock = PidFile::new(grid.root.join(RUNNER_PID));
    if let Err(pid) = lock.acquire(me) {
        bail!(
            "{}: another `soil experiment run` (pid {pid}) is executing this grid ({})",
            path.display(),
            grid.root.display()
        );
    }
    let signals = opts.handle_signals.then(Signals::install);
    let result = Runner::new(&grid, opts, &mut report).and_then(|mut r| r.run());
    drop(signals);
    lock.release(&[me]);
    result.map(|()| report)
}

enum Exec {
    /// Taken when joined.
    Thread(Option<JoinHandle<Result<()>>>),
    Child {
        child: Child,
        log: PathBuf,
    },
}

struct Active {
    run: usize,
    exec: Exec,
    pid_file: PidFile,
    rows: usize,
}

struct Runner<'a> {
    grid: &'a Grid,
    opts: &'a RunOptions,
    report: &'a mut Report,
    state: GridState,
    /// Iterations this invocation may still start (`stop_after`).
    budget: Option<usize>,
    failed: Vec<(String, String)>,
}

impl<'a> Runner<'a> {
    fn new(grid: &'a Grid, opts: &'a RunOptions, report: &'a mut Report) -> Result<Runner<'a>> {
        let mut st = state::load(&grid.root);
        st.name = grid.name.clone();
        st.grid_file = grid.file.display().to_string();
        st.runner_pid = Some(std::process::id());
        // Rebuilt from the run directories: they are the truth.
        let old = std::mem::take(&mut st.runs);
        for (run, (_, s)) in grid.runs.iter().zip(&report.plan) {
            let mut rec = old.get(&run.id).cloned().unwrap_or_default();
            let p = probe::probe(run)?;
            rec.status = state_name(*s).into();
            rec.iterations = run.iterations;
            rec.iterations_done = p.rows;
            rec.seconds_per_iteration = p.seconds_per_iteration;
            st.runs.insert(run.id.clone(), rec);
        }
        state::save(&grid.root, &mut st)?;
        Ok(Runner {
            grid,
            opts,
            report,
            state: st,
            budget: opts.stop_after,
            failed: vec![],
        })
    }

    fn run(&mut self) -> Result<()> {
        let grid = self.grid;
        let mut pending: VecDeque<usize> = (0..grid.runs.len())
            .filter(|&i| !self.report.plan[i].1.finished() && self.opts.selects(&grid.runs[i].id))
            .collect();
        let total = pending.len();
        let mut active: Vec<Active> = vec![];
        let mut waiting_note = false;
        let mut stopping = false;
        let per_run = match grid.backend {
            Backend::Cluster => format!(
                "soil cluster with {} actor(s) × {} env(s)",
                grid.actors, grid.envs
            ),
            Backend::Serial => format!("serial, {} thread(s)", grid.actors),
        };
        log(&format!(
            "{}: {} runs, {total} to do, {} side by side ({per_run} each)",
            grid.name,
            grid.runs.len(),
            grid.parallel
        ));
        loop {
            if !stopping && self.opts.handle_signals && interrupted() {
                stopping = true;
                log("interrupted: stopping the running runs (they continue from their checkpoints next time)");
                for a in &active {
                    if let Exec::Child { child, .. } = &a.exec {
                        unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
                    }
                }
            }
            // Fill the free slots in grid order, skipping runs another live process still holds.
            let mut i = 0;
            while !stopping
                && active.len() < grid.parallel
                && i < pending.len()
                && self.budget != Some(0)
            {
                let idx = pending[i];
                let launched = match self.try_launch(idx) {
                    Ok(l) => l,
                    Err(e) => {
                        // Counted as this run's failure; the others still run.
                        let msg = format!("{e:#}");
                        log(&format!("FAILED to start {}: {msg}", grid.runs[idx].id));
                        let rec = self.record(idx);
                        rec.status = "failed".into();
                        rec.ended_unix = Some(state::now_unix());
                        rec.error = Some(msg.clone());
                        self.failed.push((grid.runs[idx].id.clone(), msg));
                        state::save(&grid.root, &mut self.state)?;
                        pending.remove(i);
                        continue;
                    }
                };
                match launched {
                    Launch::Started(a) => {
                        pending.remove(i);
                        active.push(a);
                        waiting_note = false;
                    }
                    Launch::AlreadyDone => {
                        pending.remove(i);
                    }
                    Launch::Busy(pid) => {
                        if !waiting_note && active.is_empty() {
                            log(&format!(
                                "{} is still held by pid {pid}; waiting for it",
                                grid.runs[idx].id
                            ));
                            waiting_note = true;
                        }
                        i += 1;
                    }
                }
            }
            // Reap finished runs and follow the others' progress.
            let mut k = 0;
            while k < active.len() {
                match poll(&mut active[k])? {
                    Some(outcome) => {
                        let a = active.swap_remove(k);
                        self.finish(a, outcome)?;
                    }
                    None => {
                        let a = &mut active[k];
                        let run = &grid.runs[a.run];
                        let rows = probe::read_rows(&run.dir).unwrap_or_default();
                        if rows.len() != a.rows {
                            let grew = rows.len() > a.rows;
                            a.rows = rows.len();
                            // The serial trainer prints its own lines; a cluster run's go to its log.
                            if let (true, Exec::Child { .. }, Some(r)) =
                                (grew, &a.exec, rows.last())
                            {
                                let f =
                                    |k: &str| r.get(k).and_then(|v| v.as_f64()).unwrap_or(f64::NAN);
                                log(&format!(
                                    "{}: iteration {}/{}: eval success {:.1} %, eval score {:.2}, {:.1} s",
                                    run.id, rows.len(), run.iterations, f("eval_success"), f("eval_score"), f("time_iteration")
                                ));
                            }
                            let rows = rows.len();
                            let rec = self.record(a.run);
                            rec.iterations_done = rows;
                            state::save(&grid.root, &mut self.state)?;
                        }
                        k += 1;
                    }
                }
            }
            let launchable = !stopping && !pending.is_empty() && self.budget != Some(0);
            if active.is_empty() && !launchable {
                break;
            }
            // Stopping: wait for the cluster runs only (serial threads end with the process).
            if stopping && active.iter().all(|a| matches!(a.exec, Exec::Thread(_))) {
                break;
            }
            std::thread::sleep(POLL);
        }
        if stopping {
            // Serial runs are threads of this process: they stop when it exits, at worst
            // losing the iteration in progress (every file is replaced atomically).
            return Err(crate::interrupt::Interrupted {
                signal: INTERRUPTED.load(Ordering::SeqCst),
                message: "interrupted; run the same command again to continue".into(),
            }
            .into());
        }
        if !self.failed.is_empty() {
            let list: Vec<String> = self
                .failed
                .iter()
                .map(|(id, e)| format!("  {id}: {e}"))
                .collect();
            bail!(
                "{}: {} run(s) failed (the others ran; re-run to retry):\n{}",
                grid.file.display(),
                self.failed.len(),
                list.join("\n")
            );
        }
        Ok(())
    }

    fn record(&mut self, run: usize) -> &mut RunRecord {
        self.state
            .runs
            .entry(self.grid.runs[run].id.clone())
            .or_default()
    }

    fn try_launch(&mut self, idx: usize) -> Result<Launch> {
        let run = &self.grid.runs[idx];
        let p = probe::probe(run)?;
        match p.state {
            RunState::Done | RunState::Collected => return Ok(Launch::AlreadyDone),
            RunState::Running => return Ok(Launch::Busy(p.pid.unwrap_or(0))),
            RunState::Conflict => probe::refuse_conflicts(&[run], &self.grid.file)?,
            RunState::Left | RunState::Partial => {}
        }
        if p.state == RunState::Left {
            if let Some(twin) = reuse::find_twin(run, &self.grid.root)? {
                reuse::copy_run(&twin, &run.dir)?;
                log(&format!(
                    "reused {} for {}: a finished run with the same config",
                    twin.display(),
                    run.id
                ));
                self.report.reused.push((run.id.clone(), twin));
                let iterations = run.iterations;
                let rec = self.record(idx);
                rec.status = "done".into();
                rec.iterations_done = iterations;
                rec.error = None;
                state::save(&self.grid.root, &mut self.state)?;
                return Ok(Launch::AlreadyDone);
            }
        }
        let dir = RunDir::create(&run.dir)?;
        let pid_file = PidFile::new(run.dir.join(RUN_PID));
        let me = std::process::id();
        if let Err(pid) = pid_file.acquire(me) {
            return Ok(Launch::Busy(pid));
        }
        // The trainers continue from the checkpoint (rows past it are dropped), else from 0.
        let done = probe::checkpoint_iterations(&dir.path(CHECKPOINT))?
            .unwrap_or(0)
            .min(run.iterations);
        let stop_after = self.budget.map(|b| b.min(run.iterations - done).max(1));
        if let (Some(b), Some(s)) = (self.budget.as_mut(), stop_after) {
            *b = b.saturating_sub(s);
        }
        let started = match self.start(run, &dir, stop_after) {
            Ok(e) => e,
            Err(e) => {
                pid_file.release(&[me]);
                return Err(e);
            }
        };
        if let Exec::Child { child, .. } = &started {
            // The child, not this runner, now holds the run: if this runner dies, the run
            // counts as running until the child has stopped too.
            pid_file.hand_to(child.id())?;
        }
        let what = if done > 0 {
            format!("continuing at iteration {done} of {}", run.iterations)
        } else {
            format!("{} iterations", run.iterations)
        };
        log(&format!(
            "start {} ({what}) in {}",
            run.id,
            run.dir.display()
        ));
        self.report.started.push(run.id.clone());
        let rec = self.record(idx);
        rec.status = "running".into();
        rec.started_unix = Some(now_unix());
        rec.ended_unix = None;
        rec.error = None;
        state::save(&self.grid.root, &mut self.state)?;
        Ok(Launch::Started(Active {
            run: idx,
            exec: started,
            pid_file,
            rows: p.rows,
        }))
    }

    fn start(&self, run: &PlannedRun, dir: &RunDir, stop_after: Option<usize>) -> Result<Exec> {
        let toml = run.cfg.to_toml();
        // A fresh run, or one the grid now makes longer: its config is what the grid resolved
        // (the trainers write it too; `soil cluster --config` reads it).
        let extends = probe::saved_config(&run.dir)?.is_some_and(|s| {
            matches!(
                config_change(&s, &toml),
                ConfigChange::MoreIterations { .. }
            )
        });
        if !dir.has_checkpoint() || extends {
            dir.write(CONFIG, toml.as_bytes())?;
        }
        match self.grid.backend {
            Backend::Serial => {
                let (cfg, root, assets, threads) = (
                    run.cfg.clone(),
                    run.dir.clone(),
                    self.opts.assets.clone(),
                    self.grid.actors,
                );
                let t = std::thread::Builder::new()
                    .name(run.id.clone())
                    .spawn(move || {
                        let dir = RunDir::create(&root)?;
                        serial::run(
                            cfg,
                            &dir,
                            serial::Options {
                                assets: &assets,
                                threads,
                                resume: true,
                                quiet: true,
                                stop_after,
                            },
                        )
                    });
                Ok(Exec::Thread(Some(t.context("starting a run thread")?)))
            }
            Backend::Cluster => {
                let config = dir.path(CONFIG);
                // `soil cluster --config` re-resolves the saved file; it must give the same run.
                let again = RunConfig::resolve(Some(&config), None, None, &[])?;
                if again.to_toml() != toml {
                    bail!("{}: does not resolve back to the same config; cannot hand it to `soil cluster`", config.display());
                }
                let soil = self
                    .opts
                    .soil_exe
                    .clone()
                    .expect("run_grid resolves the executable of a cluster grid");
                let log = dir.path(CLUSTER_LOG);
                let mut f = std::fs::OpenOptions::new()
                    .create(true)
                    .append(true)
                    .open(&log)
                    .with_context(|| format!("opening {}", log.display()))?;
                use std::io::Write;
                writeln!(
                    f,
                    "=== soil experiment: soil cluster started at unix time {:.0} ===",
                    now_unix()
                )?;
                let mut cmd = Command::new(&soil);
                cmd.arg("cluster")
                    .arg("--config")
                    .arg(&config)
                    .arg("--out")
                    .arg(&run.dir);
                cmd.args([
                    "--resume",
                    "--quiet",
                    "--actors",
                    &self.grid.actors.to_string(),
                    "--envs",
                    &self.grid.envs.to_string(),
                ]);
                cmd.stdin(Stdio::null()).stdout(f.try_clone()?).stderr(f);
                use std::os::unix::process::CommandExt;
                // SAFETY: prctl is async-signal-safe; it only sets this child's parent-death
                // signal, so a killed runner does not leave a cluster run behind.
                unsafe {
                    cmd.pre_exec(|| {
                        libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
                        Ok(())
                    });
                }
                let child = cmd
                    .spawn()
                    .with_context(|| format!("starting {} cluster", soil.display()))?;
                Ok(Exec::Child { child, log })
            }
        }
    }

    fn finish(&mut self, a: Active, outcome: Result<()>) -> Result<()> {
        let run = &self.grid.runs[a.run];
        a.pid_file
            .release(&[std::process::id(), child_pid(&a.exec)]);
        let p = probe::probe(run)?;
        let now = now_unix();
        let (status, error) = match (&outcome, p.state) {
            (_, RunState::Done) => {
                log(&format!(
                    "done  {} ({} iterations{})",
                    run.id,
                    p.rows,
                    per_iteration(p.seconds_per_iteration)
                ));
                self.report.finished.push(run.id.clone());
                ("done", None)
            }
            (Ok(()), _) => {
                log(&format!(
                    "stopped {} at iteration {} of {}",
                    run.id, p.rows, run.iterations
                ));
                self.report.stopped.push(run.id.clone());
                ("stopped", None)
            }
            (Err(e), _) => {
                let msg = format!("{e:#}");
                log(&format!(
                    "FAILED {} at iteration {} of {}: {msg}",
                    run.id, p.rows, run.iterations
                ));
                self.failed.push((run.id.clone(), msg.clone()));
                ("failed", Some(msg))
            }
        };
        let rec = self.record(a.run);
        rec.status = status.into();
        rec.ended_unix = Some(now);
        rec.iterations_done = p.rows;
        rec.seconds_per_iteration = p.seconds_per_iteration;
        rec.error = error;
        state::save(&self.grid.root, &mut self.state)
    }
}

enum Launch {
    Started(Active),
    AlreadyDone,
    /// Held by this live process (e.g. a cluster run of a killed runner, still stopping).
    Busy(u32),
}

fn child_pid(e: &Exec) -> u32 {
    match e {
        Exec::Child { child, .. } => child.id(),
        Exec::Thread(_) => std::process::id(),
    }
}

/// The run's outcome once it has ended.
fn poll(a: &mut Active) -> Result<Option<Result<()>>> {
    match &mut a.exec {
        Exec::Thread(slot) => match slot.take_if(|t| t.is_finished()) {
            None => Ok(None),
            Some(t) => {
                Ok(Some(t.join().unwrap_or_else(|_| {
                    Err(anyhow!("the run's thread panicked"))
                })))
            }
        },
        Exec::Child { child, log } => match child.try_wait().context("waiting for soil cluster")? {
            None => Ok(None),
            Some(s) if s.success() => Ok(Some(Ok(()))),
            // 130 / 143: `soil cluster` stopped by SIGINT / SIGTERM (ours or a user's), its
            // checkpoint intact: a stopped run, not a failed one.
            Some(s) if matches!(s.code(), Some(130 | 143)) => Ok(Some(Ok(()))),
            Some(s) => Ok(Some(Err(anyhow!(
                "soil cluster exited with {s}; its log ({}) ends with:\n{}",
                log.display(),
                tail(log, 15)
            )))),
        },
    }
}

fn tail(path: &Path, n: usize) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let lines: Vec<&str> = text.lines().collect();
    lines[lines.len().saturating_sub(n)..].join("\n")
}

fn per_iteration(s: Option<f64>) -> String {
    s.map_or(String::new(), |s| format!(", {s:.1} s/iteration"))
}

fn log(line: &str) {
    eprintln!("[experiment] {line}");
}

/// The signal that arrived while [`Signals`] is installed (0: none).
static INTERRUPTED: AtomicI32 = AtomicI32::new(0);

fn interrupted() -> bool {
    INTERRUPTED.load(Ordering::SeqCst) != 0
}

extern "C" fn on_signal(sig: libc::c_int) {
    INTERRUPTED.store(sig, Ordering::SeqCst);
}

/// SIGINT/SIGTERM set [`INTERRUPTED`] instead of killing the runner, so it can stop its cluster
/// runs cleanly; the previous handlers come back on drop.
struct Signals {
    old: Vec<(libc::c_int, libc::sighandler_t)>,
}

impl Signals {
    fn install() -> Signals {
        INTERRUPTED.store(0, Ordering::SeqCst);
        let old = [libc::SIGINT, libc::SIGTERM]
            .into_iter()
            // SAFETY: the handler only stores to an atomic.
            .map(|s| {
                (s, unsafe {
                    libc::signal(
                        s,
                        on_signal as extern "C" fn(libc::c_int) as libc::sighandler_t,
                    )
                })
            })
            .collect();
        Signals { old }
    }
}

impl Drop for Signals {
    fn drop(&mut self) {
        for &(s, h) in &self.old {
            // SAFETY: restores the handler that was there before.
            unsafe { libc::signal(s, h) };
        }
        INTERRUPTED.store(0, Ordering::SeqCst);
    }
}

#[cfg(test)]
mod tests {
    use super::wildcard_match;

    #[test]
    fn only_patterns_match_whole_run_ids_with_stars_for_any_text() {
        assert!(wildcard_match("pen-dapg-s124", "pen-dapg-s124"));
        assert!(
            !wildcard_match("pen-dapg", "pen-dapg-s124"),
            "a pattern without * matches the whole id"
        );
        assert!(wildcard_match("pen-*", "pen-dapg-s124"));
        assert!(wildcard_match("*-s124", "pen-dapg-s124"));
        assert!(wildcard_match("pen-*-s124", "pen-npg-s124"));
        assert!(!wildcard_match("pen-*-s124", "door-npg-s124"));
        assert!(wildcard_match("*dapg*", "pen-dapg-s124"));
        assert!(wildcard_match("*", "anything"));
        assert!(
            !wildcard_match("a*a", "a"),
            "first and last pieces may not overlap"
        );
        assert!(wildcard_match("a*b*c", "axxbyyc"));
        assert!(!wildcard_match("a*c*b", "axxbyyc"));
    }
}
