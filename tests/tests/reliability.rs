//! Reliability under faults and file permissions, with the real binaries:
//! * a short `soil bench soak` (the long one is a README command): a pen SOIL cluster while
//!   actors, the learner and the inverse trainer are SIGKILLed at random (restarted, resumed),
//!   against the same run without faults: no hang, the same metrics rows and final policy,
//!   memory and /dev/shm flat;
//! * a live cluster started under a permissive umask (000): its shared-memory segments and
//!   iceoryx2 files are the owner's only, and its run directory is not group/world-writable.
//!
//! The binaries are the release builds next to this test's executable; a test whose binaries
//! or data are missing says so and is skipped.

use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant, SystemTime};

fn soil_binary() -> Option<PathBuf> {
    let exe = std::env::current_exe().unwrap();
    let dir = exe
        .parent()
        .and_then(Path::parent)
        .expect("target/<profile>/deps/<test>");
    let bins = ["soil", "soil-learner", "soil-inverse", "soil-actor"].map(|b| dir.join(b));
    if let Some(missing) = bins.iter().find(|b| !b.is_file()) {
        eprintln!(
            "skipping: {} is not built; run `cargo build --release` first",
            missing.display()
        );
        return None;
    }
    Some(bins[0].clone())
}

fn data_present() -> bool {
    let ok = soil_deploy::data::data_dir_if_present().is_some();
    if !ok {
        eprintln!("skipping: hand_dapg's data (../shared/data/dapg or $SOIL_DATA) is needed to record pen's demos");
    }
    ok
}

#[test]
fn a_short_soak_under_sigkills_loses_nothing_and_gives_the_fault_free_run() {
    let Some(soil) = soil_binary() else { return };
    if !data_present() {
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("soak");
    let o = Command::new(&soil)
        .args(["bench", "soak", "--iterations", "30", "--actors", "3"])
        .args([
            "--kill-actor-every",
            "0.5",
            "--kill-learner-every",
            "3",
            "--kill-inverse-every",
            "3",
        ])
        .args(["--set", "inverse.n_inv=50", "--json", "--out"])
        .arg(&out)
        .arg("--demos")
        .arg(tmp.path().join("pen-expert.demos"))
        .stdin(Stdio::null())
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "soil bench soak failed: {stderr}");
    let r: serde_json::Value = serde_json::from_slice(
        o.stdout
            .split(|&b| b == b'\n')
            .find(|l| l.starts_with(b"{"))
            .expect("a JSON report"),
    )
    .unwrap();
    eprintln!("{r:#}");
    let n = |k: &str| r[k].as_u64().unwrap();
    let kills = |k: &str| r["kills"][k].as_u64().unwrap_or(0);
    assert!(
        r["rows_equal"].as_bool().unwrap(),
        "{}",
        r["first_difference"]
    );
    assert!(r["policy_equal"].as_bool().unwrap());
    assert_eq!(n("rows"), 30);
    assert!(
        kills("actor") >= 5,
        "too few actor kills to mean anything: {r}"
    );
    assert!(n("actor_restarts") >= 1);
    assert!(
        kills("learner") + kills("inverse") >= 1,
        "neither the learner nor the inverse trainer was killed: {r}"
    );
    assert!(
        n("resumes") >= 1,
        "a learner or inverse kill must end in a resume: {r}"
    );
    // Flat: the fault-free run's segments do not grow after warm-up, and under faults the
    // killed processes' segments do not pile up.
    assert!(
        n("shm_warm_bytes") > 0 && n("shm_final_bytes") as f64 <= 1.25 * n("shm_warm_bytes") as f64,
        "{r}"
    );
    assert!(
        n("shm_chaos_peak_bytes") as f64 <= 1.25 * n("shm_peak_bytes") as f64,
        "{r}"
    );
    // Per role, the fault-free run's processes (each lives the whole run) and the peak under
    // faults against the fault-free peak: restarts and resumes do not bloat a process.
    for m in r["memory"].as_array().unwrap() {
        let b = |k: &str| m[k].as_u64().unwrap();
        let (warm, end) = (b("warm_rss_bytes"), b("final_rss_bytes"));
        assert!(
            warm > 0 && end < 2 * warm,
            "{}: {warm} → {end} bytes without faults",
            m["role"]
        );
        let (peak, chaos) = (b("peak_rss_bytes"), b("chaos_peak_rss_bytes"));
        assert!(
            chaos as f64 <= 1.5 * peak as f64,
            "{}: peak {chaos} bytes under faults against {peak} without",
            m["role"]
        );
    }
}

fn children(parent: u32) -> Vec<u32> {
    std::fs::read_dir("/proc")
        .unwrap()
        .filter_map(|e| e.ok()?.file_name().to_str()?.parse::<u32>().ok())
        .filter(|pid| {
            std::fs::read_to_string(format!("/proc/{pid}/stat"))
                .ok()
                .and_then(|s| {
                    s.rsplit_once(')')?
                        .1
                        .split_whitespace()
                        .nth(1)?
                        .parse::<u32>()
                        .ok()
                })
                == Some(parent)
        })
        .collect()
}

fn mapped_shm(pid: u32) -> Vec<PathBuf> {
    let maps = std::fs::read_to_string(format!("/proc/{pid}/maps")).unwrap_or_default();
    let mut v: Vec<PathBuf> = maps
        .lines()
        .filter_map(|l| {
            l.find(" /dev/shm/")
                .map(|i| PathBuf::from(l[i + 1..].trim()))
        })
        .collect();
    v.sort();
    v.dedup();
    v
}

/// Every file below `dir` with its permission bits and modification time, read as it is
/// found: a live run renames and removes files (checkpoint temporaries) all the time, and one
/// gone by the time it is read is skipped.
fn walk(dir: &Path, out: &mut Vec<(PathBuf, u32, SystemTime)>) {
    for e in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let p = e.path();
        match e.file_type() {
            Ok(t) if t.is_dir() => walk(&p, out),
            Ok(_) => {
                if let Ok(m) = std::fs::metadata(&p) {
                    let t = m.modified().unwrap_or(SystemTime::UNIX_EPOCH);
                    out.push((p, m.permissions().mode() & 0o777, t));
                }
            }
            Err(_) => {}
        }
    }
}

#[test]
fn a_live_runs_shared_memory_is_the_owners_only_and_its_files_not_writable_by_others() {
    let Some(soil) = soil_binary() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("run");
    let started = SystemTime::now() - Duration::from_secs(1);
    // The most permissive umask a user could have: soil must not inherit it.
    let mut child = Command::new("sh")
        .arg("-c")
        .arg(r#"umask 000; exec "$0" cluster --task door --method npg --iterations 40 --trajectories 4 --eval-episodes 1 --actors 2 --quiet --out "$1""#)
        .arg(&soil)
        .arg(&dir)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    while std::fs::read_to_string(dir.join("metrics.jsonl")).map_or(0, |t| t.lines().count()) < 2 {
        assert!(
            child.try_wait().unwrap().is_none(),
            "the cluster ended early"
        );
        assert!(
            t0.elapsed() < Duration::from_secs(120),
            "no metrics within 120 s"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    // Shared memory the run's processes map; iceoryx2's files made since the run started.
    let procs = children(child.id());
    assert!(procs.len() >= 3, "learner and two actors: {procs:?}");
    let mode = |p: &Path| std::fs::metadata(p).map(|m| m.permissions().mode() & 0o777);
    let mut shm: Vec<PathBuf> = procs.iter().flat_map(|&p| mapped_shm(p)).collect();
    shm.sort();
    shm.dedup();
    // iceoryx2's one domain-wide management file (16 bytes, `<prefix><hash>_node…global_mgmt`)
    // is world-rw by iceoryx2's design and holds no run data; every segment of the run is not.
    shm.retain(|p| !p.to_string_lossy().ends_with(".global_mgmt"));
    let shm: Vec<(PathBuf, u32)> = shm
        .into_iter()
        .filter_map(|p| Some((p.clone(), mode(&p).ok()?)))
        .collect();
    let mut iox = vec![];
    walk(Path::new("/tmp/iceoryx2"), &mut iox);
    iox.retain(|f| f.2 >= started);
    let mut run_files = vec![];
    walk(&dir, &mut run_files);
    // SAFETY: kill(2) on our own child; SIGINT stops the cluster cleanly.
    unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
    let status = child.wait().unwrap();
    assert_eq!(status.code(), Some(130), "an interrupted cluster exits 130");

    assert!(
        !shm.is_empty(),
        "the run's processes map no /dev/shm segment"
    );
    for (p, m) in &shm {
        assert_eq!(
            m & 0o077,
            0,
            "{}: mode {m:o}, not the owner's only",
            p.display()
        );
    }
    assert!(!iox.is_empty(), "no iceoryx2 file made under /tmp/iceoryx2");
    for (p, m, _) in &iox {
        assert_eq!(
            m & 0o077,
            0,
            "{}: mode {m:o}, not the owner's only",
            p.display()
        );
    }
    assert!(run_files.iter().any(|f| f.0.ends_with("checkpoint.bin")));
    for (p, m, _) in &run_files {
        assert_eq!(
            m & 0o022,
            0,
            "{}: mode {m:o} is group/world-writable under umask 000",
            p.display()
        );
    }
    let d = std::fs::metadata(&dir).unwrap();
    assert_eq!(
        d.mode() & 0o022,
        0,
        "the run directory is group/world-writable"
    );
    eprintln!(
        "{} segments, {} iceoryx2 files, {} run files checked",
        shm.len(),
        iox.len(),
        run_files.len()
    );
}
