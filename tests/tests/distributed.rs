//! The distributed runtime gives the serial trainer's numbers (docs/distributed.md "Why the
//! result cannot depend on the actors"): three SOIL iterations on door run (a) with
//! `serial::run`, (b) as `soil-learner` + `soil-inverse` + 1 `soil-actor` process and (c) with
//! 3 actor processes, and with 2 actors through (d) a SIGKILLed actor, (e) a SIGKILLed learner
//! restarted with `--resume`, (f) a SIGKILLed inverse trainer restarted from its checkpoint,
//! (g) a SIGSTOPped (stalled) actor and (h) every process paused by SIGSTOP/SIGCONT;
//! the final `policy.json` bytes and the untimed metrics rows are identical every time. NPG
//! (no inverse trainer) is checked the same way, plain and through a learner restart.
//!
//! The processes are the real release binaries. Cargo builds a package's binaries for its
//! own integration tests only, so these tests find the learner's, inverse trainer's and
//! actor's next to their own executable (`target/release/deps/..`). Run them with
//! `cargo test --release -p soil-learner -p soil-inverse -p soil-actor -p soil-deploy`, which
//! builds all four binaries first; run alone, a test whose binaries are missing says so and
//! is skipped (binaries older than the sources would be used as they are).

use soil_deploy::train::rundir::RunDir;
use soil_deploy::train::{Method, RunConfig};
use soil_protocol::wire;
use soil_protocol::wire::iceoryx2::node::{Node, NodeState, NodeView};
use soil_protocol::wire::iceoryx2::prelude::CallbackProgression;
use soil_protocol::wire::iceoryx2::service::ipc;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use serde_json::{Map, Value};
use soil_tests::{is_timing, untimed, TASK};
/// Generous: the machine may be busy with training runs.
const RUN_TIMEOUT: Duration = Duration::from_secs(1200);
const EXIT_TIMEOUT: Duration = Duration::from_secs(60);

fn demo_file(dir: &Path) -> Option<PathBuf> {
    soil_tests::door_state_only_demos(dir)
}

fn config(demos: &Path) -> RunConfig {
    config_for(Method::Soil, demos)
}

fn config_for(method: Method, demos: &Path) -> RunConfig {
    config_with(method, demos, &[])
}

fn config_with(method: Method, demos: &Path, extra: &[&str]) -> RunConfig {
    soil_tests::small_run(method, demos, 4, extra)
}

/// The release binaries of the other packages, or None (with a message) when not built.
fn binaries() -> Option<[PathBuf; 3]> {
    let names = ["soil-learner", "soil-inverse", "soil-actor"];
    soil_tests::release_binaries(&names).map(|d| names.map(|b| d.join(b)))
}

/// The children of one run: killed and reaped if the test fails before they exit.
struct Procs {
    children: Vec<(String, Child)>,
    /// Processes the test killed on purpose.
    killed: Vec<u32>,
}

impl Procs {
    fn spawn(&mut self, name: &str, cmd: &mut Command) {
        let child = cmd
            .stdin(Stdio::null())
            .spawn()
            .unwrap_or_else(|e| panic!("spawning {name}: {e}"));
        self.children.push((name.to_string(), child));
    }

    fn wait(&mut self, i: usize, timeout: Duration) -> ExitStatus {
        let t0 = Instant::now();
        loop {
            if let Some(s) = self.children[i].1.try_wait().unwrap() {
                return s;
            }
            // a crashed sibling ends the wait early
            for (other, c) in self.children.iter_mut() {
                if let Ok(Some(s)) = c.try_wait() {
                    assert!(s.success(), "{other} exited with {s}");
                }
            }
            assert!(
                t0.elapsed() < timeout,
                "{} still running after {timeout:?}",
                self.children[i].0
            );
            std::thread::sleep(Duration::from_millis(100));
        }
    }
}

impl Drop for Procs {
    fn drop(&mut self) {
        for (_, c) in &mut self.children {
            if c.try_wait().ok().flatten().is_none() {
                let _ = c.kill();
                let _ = c.wait();
            }
        }
        remove_dead_nodes(&self.pids());
    }
}

impl Procs {
    fn pids(&self) -> Vec<u32> {
        self.children
            .iter()
            .map(|(_, c)| c.id())
            .chain(self.killed.iter().copied())
            .collect()
    }
}

/// Nodes (alive or dead) of `pids`; dead ones are removed as they are found.
fn remove_dead_nodes(pids: &[u32]) -> Vec<String> {
    let mut found = vec![];
    let _ = Node::<ipc::Service>::list(wire::config(), |state| {
        let (alive, details) = match &state {
            NodeState::Alive(v) => (true, v.details().clone()),
            NodeState::Dead(v) => (false, v.details().clone()),
            _ => return CallbackProgression::Continue,
        };
        if let Some(d) = details.filter(|d| pids.contains(&(d.process_id().value() as u32))) {
            found.push(format!(
                "{} {}",
                if alive { "alive" } else { "dead" },
                d.name()
            ));
            if let NodeState::Dead(v) = state {
                let _ = v.try_remove_stale_resources();
            }
        }
        CallbackProgression::Continue
    });
    found
}

/// What goes wrong during a distributed run, once its first metrics row is written.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Fault {
    None,
    /// SIGKILL actor 0: what it held goes back to the queue.
    KillActor,
    /// SIGKILL the learner and start it again with --resume.
    RestartLearner,
    /// SIGKILL the inverse trainer and start it again (from inverse.bin).
    RestartInverse,
    /// SIGSTOP actor 0 (alive but silent): after the learner's stall timeout its work goes to
    /// the other actor; SIGCONT at the end, so that it sees Stop and exits cleanly.
    StallActor,
    /// SIGSTOP every process for a moment, then SIGCONT (Ctrl-Z and `fg`, a debugger, a
    /// benchmark pausing a run): the EINTR this gives blocked waits is not a stop request.
    PauseAll,
}

fn rows_written(dir: &Path) -> usize {
    std::fs::read_to_string(dir.join("metrics.jsonl")).map_or(0, |t| t.lines().count())
}

fn distributed(
    cfg: &RunConfig,
    dir: &Path,
    actors: usize,
    bins: &[PathBuf; 3],
    fault: Fault,
) -> Vec<Map<String, Value>> {
    std::fs::create_dir_all(dir).unwrap();
    let config = dir.join("config.toml");
    std::fs::write(&config, cfg.to_toml()).unwrap();
    let run = format!(
        "disttest-{actors}-{}-{}",
        std::process::id(),
        wire::now_ns() % 1_000_000_000
    );
    let dims = format!("{},{}", TASK.obs_dim(), TASK.act_dim());
    let mut procs = Procs {
        children: vec![],
        killed: vec![],
    };
    // Children: [soil-inverse (SOIL only)], soil-learner, the actors.
    let with_inverse = cfg.method.inverse_model();
    let li = with_inverse as usize;
    if with_inverse {
        procs.spawn(
            "soil-inverse",
            Command::new(&bins[1])
                .args(["--run", &run, "--task-dims", &dims])
                .arg("--config")
                .arg(&config),
        );
    }
    let mut c = Command::new(&bins[0]);
    c.args(["--run", &run, "--task-dims", &dims])
        .args([
            "--success-threshold",
            &TASK.success_threshold().to_string(),
            "--stall-timeout",
            "2",
        ])
        .arg("--config")
        .arg(&config);
    procs.spawn("soil-learner", &mut c);
    for a in 0..actors {
        procs.spawn(
            &format!("soil-actor {a}"),
            Command::new(&bins[2]).args([
                "--run",
                &run,
                "--task",
                TASK.name(),
                "--envs",
                "1",
                "--actor-id",
                &a.to_string(),
            ]),
        );
    }
    let learner_cmd = |resume: bool| {
        let mut c = Command::new(&bins[0]);
        c.args(["--run", &run, "--task-dims", &dims])
            .args([
                "--success-threshold",
                &TASK.success_threshold().to_string(),
                "--stall-timeout",
                "2",
            ])
            .arg("--config")
            .arg(&config);
        if resume {
            c.arg("--resume");
        }
        c
    };
    let victim = match fault {
        Fault::None => None,
        Fault::KillActor => Some(li + 1),
        Fault::RestartLearner => Some(li),
        Fault::RestartInverse => Some(0).filter(|_| with_inverse),
        Fault::StallActor | Fault::PauseAll => None,
    };
    let mut stopped = None;
    if fault == Fault::StallActor {
        let t0 = Instant::now();
        while rows_written(dir) == 0 {
            assert!(
                t0.elapsed() < RUN_TIMEOUT,
                "no metrics row within {RUN_TIMEOUT:?}"
            );
            std::thread::sleep(Duration::from_millis(5));
        }
        let pid = procs.children[li + 1].1.id();
        eprintln!("stopping actor 0 (pid {pid}) with SIGSTOP");
        assert!(Command::new("kill")
            .args(["-STOP", &pid.to_string()])
            .status()
            .unwrap()
            .success());
        stopped = Some(pid);
    }
    if fault == Fault::PauseAll {
        let t0 = Instant::now();
        while rows_written(dir) == 0 {
            assert!(
                t0.elapsed() < RUN_TIMEOUT,
                "no metrics row within {RUN_TIMEOUT:?}"
            );
            std::thread::sleep(Duration::from_millis(5));
        }
        let pids: Vec<String> = procs
            .children
            .iter()
            .map(|(_, c)| c.id().to_string())
            .collect();
        // Several pauses, so that some catch the processes inside a wait.
        eprintln!("pausing every process ({pids:?}) with SIGSTOP, 5 × 400 ms");
        for _ in 0..5 {
            assert!(Command::new("kill")
                .arg("-STOP")
                .args(&pids)
                .status()
                .unwrap()
                .success());
            std::thread::sleep(Duration::from_millis(400));
            assert!(Command::new("kill")
                .arg("-CONT")
                .args(&pids)
                .status()
                .unwrap()
                .success());
            std::thread::sleep(Duration::from_millis(100));
        }
    }
    if let Some(i) = victim {
        let t0 = Instant::now();
        // The learner dies after its first checkpoint (so it resumes), the others after the
        // first row.
        let ready = |d: &Path| match fault {
            Fault::RestartLearner => d.join("checkpoint.bin").is_file(),
            _ => rows_written(d) > 0,
        };
        while !ready(dir) {
            assert!(
                t0.elapsed() < RUN_TIMEOUT,
                "no metrics row within {RUN_TIMEOUT:?}"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
        let (name, child) = &mut procs.children[i];
        eprintln!("killing {name} (pid {})", child.id());
        child.kill().unwrap();
        child.wait().unwrap();
        let killed = procs.children.remove(i);
        procs.killed.push(killed.1.id());
        let mut again = match fault {
            Fault::RestartLearner => learner_cmd(true),
            Fault::RestartInverse => {
                let mut c = Command::new(&bins[1]);
                c.args(["--run", &run, "--task-dims", &dims])
                    .arg("--config")
                    .arg(&config);
                c
            }
            _ => Command::new("true"),
        };
        if fault != Fault::KillActor {
            let child = again.stdin(Stdio::null()).spawn().unwrap();
            procs.children.insert(i, (killed.0, child));
        }
    }
    // The learner ends the run and sends Stop; everyone else then exits with 0.
    let s = procs.wait(li, RUN_TIMEOUT);
    assert!(s.success(), "soil-learner exited with {s}");
    if let Some(pid) = stopped {
        assert!(Command::new("kill")
            .args(["-CONT", &pid.to_string()])
            .status()
            .unwrap()
            .success());
    }
    for i in 0..procs.children.len() {
        let s = procs.wait(i, EXIT_TIMEOUT);
        assert!(s.success(), "{} exited with {s}", procs.children[i].0);
    }
    // Clean exits leave nothing; a killed process may leave a dead node until someone cleans
    // up (notes §8), which this pass does; then nothing of any of them is left.
    let first = remove_dead_nodes(&procs.pids());
    assert!(
        !first.iter().any(|n| n.starts_with("alive")),
        "nodes still alive: {first:?}"
    );
    let left = remove_dead_nodes(&procs.pids());
    assert!(left.is_empty(), "nodes left behind: {left:?}");
    for (name, c) in &mut procs.children {
        assert!(c.try_wait().unwrap().is_some(), "{name} still running");
    }
    RunDir::create(dir).unwrap().rows().unwrap()
}

#[test]
fn learner_inverse_and_actors_give_the_serial_numbers_through_crashes() {
    let Some(bins) = binaries() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let Some(demos) = demo_file(tmp.path()) else {
        return;
    };
    let soil = [
        (1, Fault::None),
        (3, Fault::None),
        (2, Fault::KillActor),
        (2, Fault::RestartLearner),
        (2, Fault::RestartInverse),
        (2, Fault::StallActor),
        (2, Fault::PauseAll),
    ];
    // The streamed schedule (issue 18): the inverse trainer's thread trains while the
    // trajectories arrive, in whatever order and timing, and the numbers are still the serial
    // trainer's, also when the inverse trainer is killed mid-iteration.
    // Both SOIL configs save every iteration's labels (`inverse.save_labels_every`): the
    // files must be the serial run's, byte for byte, through the faults.
    let streaming = config_with(
        Method::Soil,
        &demos,
        &[
            "inverse.schedule=\"streaming\"",
            "inverse.save_labels_every=1",
        ],
    );
    check_against_serial(
        &streaming,
        &tmp.path().join("soil-streaming"),
        &bins,
        &[
            (1, Fault::None),
            (3, Fault::None),
            (2, Fault::RestartInverse),
        ],
    );
    // NPG: no inverse trainer; the learner hands out work at once.
    let npg = [(2, Fault::None), (2, Fault::RestartLearner)];
    check_against_serial(
        &config_with(Method::Soil, &demos, &["inverse.save_labels_every=1"]),
        &tmp.path().join("soil"),
        &bins,
        &soil,
    );
    check_against_serial(
        &config_for(Method::Npg, &demos),
        &tmp.path().join("npg"),
        &bins,
        &npg,
    );
    // A §11 baseline: the learner process shapes the rewards (the discriminator's state is in
    // its checkpoint) exactly as the serial trainer does.
    check_against_serial(
        &config_for(Method::Density, &demos),
        &tmp.path().join("density"),
        &bins,
        &npg,
    );
}

fn check_against_serial(
    cfg: &RunConfig,
    root: &Path,
    bins: &[PathBuf; 3],
    cases: &[(usize, Fault)],
) {
    let cfg = cfg.clone();
    let bins = bins.clone();
    let serial_dir = root.join("serial");
    let rd = soil_tests::run_serial(&cfg, &serial_dir);
    let want_rows: Vec<_> = rd.rows().unwrap().into_iter().map(untimed).collect();
    let want_policy = std::fs::read(serial_dir.join("policy.json")).unwrap();
    assert_eq!(want_rows.len(), 3);

    for &(actors, fault) in cases {
        let dir = root.join(format!("dist-{actors}-{fault:?}"));
        let rows: Vec<_> = distributed(&cfg, &dir, actors, &bins, fault)
            .into_iter()
            .map(untimed)
            .collect();
        let actors = format!("{actors} ({fault:?})");
        assert_eq!(
            rows, want_rows,
            "{actors} actor(s): metrics differ from the serial run"
        );
        // The same columns in the same order, beside the distributed run's extra timings.
        let csv = |d: &Path| {
            let t = std::fs::read_to_string(d.join("metrics.csv")).unwrap();
            let head = t.lines().next().unwrap().to_string();
            head.split(',')
                .filter(|k| !is_timing(k))
                .map(str::to_string)
                .collect::<Vec<_>>()
        };
        assert_eq!(
            csv(&dir),
            csv(&serial_dir),
            "{actors} actor(s): metrics columns"
        );
        let policy = std::fs::read(dir.join("policy.json")).unwrap();
        assert!(
            policy == want_policy,
            "{actors} actor(s): policy.json differs from the serial run"
        );
        let saved = |d: &Path| {
            soil_inverse::labels_log::list(d)
                .unwrap()
                .iter()
                .map(|f| std::fs::read(f).unwrap())
                .collect::<Vec<_>>()
        };
        let want = saved(&serial_dir);
        if cfg.inverse.save_labels_every > 0 {
            assert_eq!(
                want.len(),
                3,
                "the serial run saved every iteration's labels"
            );
        }
        assert!(
            saved(&dir) == want,
            "{actors} actor(s): saved labels differ from the serial run's"
        );
    }
}

/// SIGTERM ends an idle learner (waiting for actors) and inverse trainer with status 0, and
/// their nodes are gone (notes §7).
#[test]
fn learner_and_inverse_exit_cleanly_on_sigterm() {
    let Some(bins) = binaries() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let Some(demos) = demo_file(tmp.path()) else {
        return;
    };
    let dir = tmp.path().join("sigterm");
    std::fs::create_dir_all(&dir).unwrap();
    let cfg_file = dir.join("config.toml");
    std::fs::write(&cfg_file, config(&demos).to_toml()).unwrap();
    let run = format!(
        "disttest-term-{}-{}",
        std::process::id(),
        wire::now_ns() % 1_000_000_000
    );
    let dims = format!("{},{}", TASK.obs_dim(), TASK.act_dim());
    let mut procs = Procs {
        children: vec![],
        killed: vec![],
    };
    procs.spawn(
        "soil-inverse",
        Command::new(&bins[1])
            .args(["--run", &run, "--task-dims", &dims])
            .arg("--config")
            .arg(&cfg_file),
    );
    let mut c = Command::new(&bins[0]);
    c.args([
        "--run",
        &run,
        "--task-dims",
        &dims,
        "--success-threshold",
        "25",
    ])
    .arg("--config")
    .arg(&cfg_file);
    procs.spawn("soil-learner", &mut c);
    // Both nodes alive means both installed their signal handlers.
    let t0 = Instant::now();
    while remove_dead_nodes(&procs.pids())
        .iter()
        .filter(|n| n.starts_with("alive"))
        .count()
        < 2
    {
        assert!(t0.elapsed() < EXIT_TIMEOUT, "the processes did not come up");
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(Duration::from_millis(300));
    for pid in procs.pids() {
        let ok = Command::new("kill")
            .args(["-TERM", &pid.to_string()])
            .status()
            .unwrap();
        assert!(ok.success());
    }
    for i in 0..2 {
        let s = procs.wait(i, EXIT_TIMEOUT);
        assert!(
            s.success(),
            "{} exited with {s} on SIGTERM",
            procs.children[i].0
        );
    }
    let left = remove_dead_nodes(&procs.pids());
    assert!(left.is_empty(), "nodes left behind: {left:?}");
}
