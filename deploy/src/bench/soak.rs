//! `soil bench soak`: a local cluster run under random SIGKILLs against the same run without
//! faults. A chaos thread kills a random actor every few seconds (the supervisor restarts it)
//! and now and then the learner or the inverse trainer (which stops the cluster; the soak
//! resumes it from its checkpoint, as a user would with `soil cluster --resume`). The cluster
//! is `soil cluster` itself, a child process, as users run it; its log is OUT/chaos.log. Measured:
//! kills and restarts, the items the learner gave back to its queue, each process type's
//! resident memory (after warm-up, at half and at the end of the fault-free run, whose
//! processes live the whole run; the peak under faults beside it), the run's /dev/shm bytes
//! (the same), and whether the metrics rows (every untimed column) and the final `policy.json`
//! equal the fault-free run's.
//!
//! Why flatness is read off the fault-free run: a process restarted under faults starts small
//! and grows to its working size in its first iteration (an inverse trainer resumed from its
//! checkpoint: ~10 MiB, then ~35 after its first training pass at 256 × 256), and a
//! restarting cluster maps a tenth of its segments, so "late against early" under faults
//! compares a young process or cluster with a settled one, not a leak. Under faults only the
//! peaks compare.

use super::procfs;
use crate::train::rundir::RunDir;
use crate::train::RunConfig;
use anyhow::{bail, Context, Result};
use rand::{Rng, SeedableRng};
use serde::Serialize;
use serde_json::{Map, Value};
use std::collections::{BTreeMap, BTreeSet};
use std::os::unix::fs::MetadataExt;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant};

pub struct Options<'a> {
    pub cfg: RunConfig,
    pub out: &'a Path,
    pub actors: usize,
    /// Mean seconds between kills of a random actor (exponential gaps); 0: never.
    pub actor_every: f64,
    /// Mean seconds between kills of the learner; 0: never.
    pub learner_every: f64,
    /// Mean seconds between kills of the inverse trainer; 0: never.
    pub inverse_every: f64,
    /// Seeds the chaos (which actor, when).
    pub seed: u64,
}

#[derive(Clone, Debug, Default, Serialize)]
pub struct Memory {
    pub role: String,
    /// Largest VmRSS of one process of this role over the whole fault-free run.
    pub peak_rss_bytes: u64,
    /// Largest VmRSS of one process of this role in the fault-free run's first sample after
    /// warm-up (a quarter of the iterations: at the default 300, the replay buffer of the
    /// soak's settings is full by then).
    pub warm_rss_bytes: u64,
    /// The same at half of the iterations.
    pub half_rss_bytes: u64,
    /// The same in the last sample before the run ended.
    pub final_rss_bytes: u64,
    /// Largest VmRSS of one process of this role over the whole run under faults: restarts
    /// and resumes must not make a process larger than the fault-free one.
    pub chaos_peak_rss_bytes: u64,
}

#[derive(Clone, Debug, Default, Serialize)]
pub struct Report {
    pub task: String,
    pub method: String,
    pub iterations: usize,
    pub trajectories: usize,
    pub actors: usize,
    pub clean_wall_s: f64,
    pub chaos_wall_s: f64,
    /// SIGKILLs sent, by process type.
    pub kills: BTreeMap<String, usize>,
    /// Times the cluster was resumed from its checkpoint (after a learner or inverse kill).
    pub resumes: usize,
    /// Actor restarts by the supervisor (its log).
    pub actor_restarts: usize,
    /// Work items the learner gave back to its queue (a killed actor's unfinished episodes).
    pub items_requeued: usize,
    /// Metrics rows of the chaos run, and whether each equals the fault-free run's in every
    /// column but the timings (same episodes, steps, returns, losses, evaluations).
    pub rows: usize,
    pub rows_equal: bool,
    pub first_difference: Option<String>,
    pub policy_equal: bool,
    pub memory: Vec<Memory>,
    /// Bytes the fault-free run's shared-memory files occupy (tmpfs blocks), after warm-up, at
    /// half of the iterations, at the end, and their peak.
    pub shm_warm_bytes: u64,
    pub shm_half_bytes: u64,
    pub shm_final_bytes: u64,
    pub shm_peak_bytes: u64,
    /// The peak under faults: the segments of killed processes must not pile up. (A sample
    /// under faults at a fixed point of the run may fall on a restart, when a cluster has
    /// mapped a tenth of its segments, so only the peak compares.)
    pub shm_chaos_peak_bytes: u64,
}

/// Wall-clock columns differ between any two runs.
pub fn is_timing(k: &str) -> bool {
    k.starts_with("time") || k == "t_opt" || k.ends_with("_seconds")
}

fn rows(dir: &Path) -> Result<Vec<Map<String, Value>>> {
    let mut rows = RunDir::create(dir)?.rows()?;
    for r in &mut rows {
        r.retain(|k, _| !is_timing(k));
    }
    Ok(rows)
}

/// `soil cluster` on `dir`, as a user runs it, its output appended to `log`; the child's pid
/// goes to `pid` while it runs.
fn cluster(
    config: &Path,
    dir: &Path,
    actors: usize,
    log: &Path,
    pid: &Mutex<Option<u32>>,
) -> Result<std::process::ExitStatus> {
    let exe = std::env::current_exe().context("locating the soil executable")?;
    let out = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(log)
        .with_context(|| format!("opening {}", log.display()))?;
    let mut c = std::process::Command::new(exe);
    c.arg("cluster")
        .arg("--config")
        .arg(config)
        .arg("--out")
        .arg(dir)
        .args(["--actors", &actors.to_string(), "--quiet"])
        // Kills are the point: the supervisor must keep restarting actors.
        .args(["--max-restarts", &u32::MAX.to_string()])
        .stdin(std::process::Stdio::null())
        .stdout(out.try_clone()?)
        .stderr(out);
    if dir.join("checkpoint.bin").is_file() {
        c.arg("--resume");
    }
    // The cluster must not outlive the soak (Ctrl-C, or the soak itself killed): it gets
    // SIGTERM when this thread's process dies, and stops its children as on Ctrl-C.
    // SAFETY: prctl(2) is async-signal-safe; nothing else runs between fork and exec.
    unsafe {
        use std::os::unix::process::CommandExt;
        c.pre_exec(|| {
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
            Ok(())
        });
    }
    let mut child = c.spawn().context("starting soil cluster")?;
    *pid.lock().unwrap() = Some(child.id());
    let status = child.wait();
    *pid.lock().unwrap() = None;
    Ok(status?)
}

/// Role of a child process by its executable name.
fn role(name: &str) -> Option<&'static str> {
    match name {
        "soil-actor" => Some("actor"),
        "soil-learner" => Some("learner"),
        "soil-inverse" => Some("inverse"),
        _ => None,
    }
}

/// One look at the cluster under `parent`: each role's largest VmRSS and the run's /dev/shm
/// bytes (the files its processes map).
fn sample(parent: Option<u32>) -> (BTreeMap<&'static str, u64>, u64, Vec<(u32, &'static str)>) {
    let mut rss: BTreeMap<&'static str, u64> = BTreeMap::new();
    let mut files = BTreeSet::new();
    let mut procs = vec![];
    for pid in parent.map(procfs::children).unwrap_or_default() {
        let Some(r) = procfs::read(pid) else { continue };
        let Some(role) = role(&r.name) else { continue };
        procs.push((pid, role));
        let e = rss.entry(role).or_default();
        *e = (*e).max(r.rss);
        files.extend(procfs::shm_files(pid));
    }
    let shm = files
        .iter()
        .filter_map(|f| std::fs::metadata(f).ok())
        .map(|m| m.blocks() * 512)
        .sum();
    (rss, shm, procs)
}

#[derive(Default)]
struct Watch {
    kills: BTreeMap<String, usize>,
    memory: BTreeMap<&'static str, Memory>,
    shm_warm: Option<u64>,
    shm_half: Option<u64>,
    shm_final: u64,
    shm_peak: u64,
}

/// Samples memory every 200 ms until `stop` and, with `faults`, kills at exponential gaps.
fn watch(
    opt: &Options,
    faults: bool,
    dir: &Path,
    warmup: usize,
    parent: &Mutex<Option<u32>>,
    stop: &AtomicBool,
    state: &Mutex<Watch>,
) {
    let mut rng = rand_pcg::Pcg64::seed_from_u64(opt.seed);
    let next = |rng: &mut rand_pcg::Pcg64, every: f64| {
        (every > 0.0).then(|| {
            Instant::now() + Duration::from_secs_f64(-every * (1.0 - rng.random::<f64>()).ln())
        })
    };
    let mut at: BTreeMap<&'static str, Option<Instant>> = BTreeMap::new();
    let every = |r: &str| match r {
        _ if !faults => 0.0,
        "actor" => opt.actor_every,
        "learner" => opt.learner_every,
        _ => opt.inverse_every,
    };
    for r in ["actor", "learner", "inverse"] {
        at.insert(r, next(&mut rng, every(r)));
    }
    let metrics = dir.join("metrics.jsonl");
    while !stop.load(Ordering::Relaxed) {
        let (rss, shm, procs) = sample(*parent.lock().unwrap());
        let done = std::fs::read_to_string(&metrics).map_or(0, |t| t.lines().count());
        {
            let mut s = state.lock().unwrap();
            let warm = done >= warmup;
            let half = done >= 2 * warmup;
            for (&r, &b) in &rss {
                let m = s.memory.entry(r).or_insert_with(|| Memory {
                    role: r.into(),
                    ..Memory::default()
                });
                m.peak_rss_bytes = m.peak_rss_bytes.max(b);
                if warm && m.warm_rss_bytes == 0 {
                    m.warm_rss_bytes = b;
                }
                if half && m.half_rss_bytes == 0 {
                    m.half_rss_bytes = b;
                }
                m.final_rss_bytes = b;
            }
            if shm > 0 {
                if warm && s.shm_warm.is_none() {
                    s.shm_warm = Some(shm);
                }
                if half && s.shm_half.is_none() {
                    s.shm_half = Some(shm);
                }
                s.shm_final = shm;
                s.shm_peak = s.shm_peak.max(shm);
            }
        }
        let now = Instant::now();
        for (r, when) in at.iter_mut() {
            if !when.is_some_and(|t| now >= t) {
                continue;
            }
            let victims: Vec<u32> = procs.iter().filter(|p| p.1 == *r).map(|p| p.0).collect();
            // Only once the run has a checkpoint: a learner killed before it restarts from 0.
            if !victims.is_empty() && (*r == "actor" || dir.join("checkpoint.bin").is_file()) {
                let pid = victims[rng.random_range(0..victims.len())];
                // SAFETY: kill(2) on a child's pid; at worst ESRCH if it just exited.
                if unsafe { libc::kill(pid as i32, libc::SIGKILL) } == 0 {
                    *state
                        .lock()
                        .unwrap()
                        .kills
                        .entry(r.to_string())
                        .or_default() += 1;
                }
            }
            *when = next(&mut rng, every(r));
        }
        std::thread::sleep(Duration::from_millis(200));
    }
}

fn count_lines(log: &str, pat: &str) -> usize {
    log.lines().filter(|l| l.contains(pat)).count()
}

/// The number N in "... N items back to the queue" lines.
fn requeued(log: &str) -> usize {
    log.lines()
        .filter_map(|l| {
            let head = l
                .split(" items back to the queue")
                .next()
                .filter(|h| h.len() < l.len())?;
            head.rsplit(' ').next()?.parse::<usize>().ok()
        })
        .sum()
}

pub fn run(opt: Options) -> Result<Report> {
    let cfg = &opt.cfg;
    if opt.out.exists() && std::fs::read_dir(opt.out)?.next().is_some() {
        bail!("{} is not empty; choose a new --out", opt.out.display());
    }
    std::fs::create_dir_all(opt.out).with_context(|| format!("creating {}", opt.out.display()))?;
    let config = opt.out.join("config.toml");
    std::fs::write(&config, cfg.to_toml())
        .with_context(|| format!("writing {}", config.display()))?;
    let (clean, faulty) = (opt.out.join("clean"), opt.out.join("chaos"));
    let pid = Mutex::new(None);

    eprintln!(
        "[1/2] the run without faults ({} iterations, {} actors)",
        cfg.iterations, opt.actors
    );
    let warmup = (cfg.iterations / 4).max(1);
    let t0 = Instant::now();
    let log = opt.out.join("clean.log");
    let (stop, calm) = (AtomicBool::new(false), Mutex::new(Watch::default()));
    let s = std::thread::scope(|scope| {
        scope.spawn(|| watch(&opt, false, &clean, warmup, &pid, &stop, &calm));
        let s = cluster(&config, &clean, opt.actors, &log, &pid);
        stop.store(true, Ordering::Relaxed);
        s
    })?;
    if !s.success() {
        bail!("the run without faults failed ({s}); see {}", log.display());
    }
    let clean_wall_s = t0.elapsed().as_secs_f64();

    eprintln!(
        "[2/2] the same run under SIGKILLs (an actor every {} s, the learner every {} s, the inverse trainer every {} s on average)",
        opt.actor_every, opt.learner_every, opt.inverse_every
    );
    // Anything slower than this is a hang.
    let deadline = Duration::from_secs_f64(clean_wall_s * 20.0 + 300.0);
    let stop = AtomicBool::new(false);
    let state = Mutex::new(Watch::default());
    let log = opt.out.join("chaos.log");
    let t1 = Instant::now();
    let mut resumes = 0;
    std::thread::scope(|scope| -> Result<()> {
        scope.spawn(|| watch(&opt, true, &faulty, warmup, &pid, &stop, &state));
        let end = (|| loop {
            let s = cluster(&config, &faulty, opt.actors, &log, &pid)?;
            if s.success() {
                return Ok(());
            }
            if t1.elapsed() > deadline {
                bail!(
                    "the run under faults did not finish within {deadline:?}: a hang (see {})",
                    log.display()
                );
            }
            resumes += 1;
            eprintln!("[soak] soil cluster stopped ({s}); resuming it ({resumes})");
        })();
        stop.store(true, Ordering::Relaxed);
        end
    })?;
    let chaos_wall_s = t1.elapsed().as_secs_f64();

    let (a, b) = (rows(&clean)?, rows(&faulty)?);
    let first_difference = if a.len() != b.len() {
        Some(format!("{} rows without faults, {} with", a.len(), b.len()))
    } else {
        a.iter()
            .zip(&b)
            .enumerate()
            .find(|(_, (x, y))| x != y)
            .map(|(i, (x, y))| {
                let key = x
                    .keys()
                    .chain(y.keys())
                    .find(|k| x.get(*k) != y.get(*k))
                    .cloned()
                    .unwrap_or_default();
                format!(
                    "row {i}, column {key}: {:?} against {:?}",
                    x.get(&key),
                    y.get(&key)
                )
            })
    };
    let read = |d: &Path| {
        std::fs::read(d.join("policy.json"))
            .with_context(|| format!("reading {}/policy.json", d.display()))
    };
    let policy_equal = read(&clean)? == read(&faulty)?;
    let text = std::fs::read_to_string(&log).unwrap_or_default();
    let s = state.lock().unwrap();
    let calm = calm.into_inner().unwrap();
    let mut memory = calm.memory;
    for (role, m) in &s.memory {
        memory
            .entry(role)
            .or_insert_with(|| Memory {
                role: role.to_string(),
                ..Memory::default()
            })
            .chaos_peak_rss_bytes = m.peak_rss_bytes;
    }
    Ok(Report {
        task: cfg.task.to_string(),
        method: cfg.method.name().into(),
        iterations: cfg.iterations,
        trajectories: cfg.trajectories,
        actors: opt.actors,
        clean_wall_s,
        chaos_wall_s,
        kills: s.kills.clone(),
        resumes,
        actor_restarts: count_lines(&text, "restarting it"),
        items_requeued: requeued(&text),
        rows: b.len(),
        rows_equal: first_difference.is_none(),
        first_difference,
        policy_equal,
        memory: memory.into_values().collect(),
        shm_warm_bytes: calm.shm_warm.unwrap_or(0),
        shm_half_bytes: calm.shm_half.unwrap_or(0),
        shm_final_bytes: calm.shm_final,
        shm_peak_bytes: calm.shm_peak,
        shm_chaos_peak_bytes: s.shm_peak,
    })
}

pub fn markdown(r: &Report) -> String {
    let mib = |b: u64| format!("{:.1}", b as f64 / (1 << 20) as f64);
    let mut s = format!(
        "soak: {} {} · {} iterations × {} trajectories · {} actors\n\n\
         | | value |\n|---|---|\n\
         | wall time without faults / with | {:.0} s / {:.0} s |\n\
         | kills (actor / learner / inverse) | {} / {} / {} |\n\
         | actor restarts by the supervisor | {} |\n\
         | cluster resumes from the checkpoint | {} |\n\
         | items given back to the queue | {} |\n\
\
         | metrics rows equal to the fault-free run's | {} of {}{} |\n\
         | final policy.json identical | {} |\n\
         | /dev/shm without faults at 1/4, 1/2, end of the run / peak; peak under faults (MiB) | {} / {} / {} / {}; {} |\n",
        r.task,
        r.method,
        r.iterations,
        r.trajectories,
        r.actors,
        r.clean_wall_s,
        r.chaos_wall_s,
        r.kills.get("actor").unwrap_or(&0),
        r.kills.get("learner").unwrap_or(&0),
        r.kills.get("inverse").unwrap_or(&0),
        r.actor_restarts,
        r.resumes,
        r.items_requeued,
        if r.rows_equal { r.rows } else { 0 },
        r.rows,
        r.first_difference
            .as_deref()
            .map(|d| format!(" ({d})"))
            .unwrap_or_default(),
        if r.policy_equal { "yes" } else { "NO" },
        mib(r.shm_warm_bytes),
        mib(r.shm_half_bytes),
        mib(r.shm_final_bytes),
        mib(r.shm_peak_bytes),
        mib(r.shm_chaos_peak_bytes),
    );
    s.push_str("\n| process (largest of its kind) | RSS without faults at 1/4 of the run (MiB) | at 1/2 | at the end | peak | peak under faults |\n|---|---:|---:|---:|---:|---:|\n");
    for m in &r.memory {
        s.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} |\n",
            m.role,
            mib(m.warm_rss_bytes),
            mib(m.half_rss_bytes),
            mib(m.final_rss_bytes),
            mib(m.peak_rss_bytes),
            mib(m.chaos_peak_rss_bytes)
        ));
    }
    s
}
