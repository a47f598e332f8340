//! The experiment runner on real (tiny) training: a grid of npg and soil × two seeds on door,
//! 3 iterations of 2 trajectories each. A finished grid is left alone by a re-run; a grid
//! stopped part-way resumes without redoing finished runs or duplicating rows and ends with the
//! metrics of an uninterrupted run; status counts what is done, running, partial and left;
//! bad grid files and changed configs are refused with the file and the problem named.

use serde_json::{Map, Value};
use soil_actor::TaskId;
use soil_deploy::experiment::{self, probe::PidFile, RunOptions, RunState};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::SystemTime;

/// State-only door demonstrations recorded from a random policy with the project's own
/// recorder (SOIL reads states only; no data folder needed).
fn demo_file(dir: &Path) -> PathBuf {
    use rand::SeedableRng;
    let mut rng = rand_pcg::Pcg64::seed_from_u64(7);
    let policy = soil_nn::GaussianPolicy::new(
        TaskId::Door.obs_dim(),
        TaskId::Door.act_dim(),
        &[8],
        -1.0,
        &mut rng,
    );
    let assets = soil_actor::assets::default_dir();
    let (set, _) = soil_deploy::demos::record(soil_deploy::demos::RecordArgs {
        task: TaskId::Door,
        policy: &policy,
        policy_name: "random".into(),
        episodes: 2,
        seed: 1,
        only_successful: false,
        with_actions: false,
        threads: 2,
        assets: &assets,
        variant: &Default::default(),
    })
    .unwrap();
    let p = dir.join("door-random.demos");
    set.write(&p).unwrap();
    p
}

/// A grid file in `dir` (runs under `dir/out/<name>`); `extra` is appended before [demos].
fn grid(
    dir: &Path,
    name: &str,
    methods: &str,
    seeds: &str,
    extra: &str,
    demos: Option<&Path>,
) -> PathBuf {
    let mut text = format!(
        r#"name = "{name}"
out = {out:?}
tasks = ["door"]
methods = {methods}
seeds = {seeds}
iterations = 3
trajectories = 2
eval_episodes = 1
backend = "serial"
actors = 1
set = ["inverse.n_inv=20", "inverse.batch_size=64"]
{extra}
"#,
        out = dir.join("out").display().to_string()
    );
    if let Some(d) = demos {
        text += &format!("[demos]\ndoor = {:?}\n", d.display().to_string());
    }
    let p = dir.join(format!("{name}.toml"));
    std::fs::write(&p, text).unwrap();
    p
}

fn rows(dir: &Path) -> Vec<Map<String, Value>> {
    std::fs::read_to_string(dir.join("metrics.jsonl"))
        .unwrap_or_default()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

/// A row without its wall-clock columns.
fn untimed(mut row: Map<String, Value>) -> Map<String, Value> {
    row.retain(|k, _| !k.starts_with("time") && k != "t_opt" && !k.ends_with("_seconds"));
    row
}

/// Bytes and modification times of every run's result files.
fn snapshot(root: &Path) -> BTreeMap<PathBuf, (Vec<u8>, SystemTime)> {
    let mut out = BTreeMap::new();
    for run in std::fs::read_dir(root)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.path().is_dir())
    {
        for f in [
            "metrics.jsonl",
            "metrics.csv",
            "checkpoint.bin",
            "policy.json",
            "config.toml",
        ] {
            let p = run.path().join(f);
            if let Ok(bytes) = std::fs::read(&p) {
                let mtime = std::fs::metadata(&p).unwrap().modified().unwrap();
                out.insert(p, (bytes, mtime));
            }
        }
    }
    out
}

fn serial(stop_after: Option<usize>) -> RunOptions {
    RunOptions {
        stop_after,
        ..RunOptions::default()
    }
}

fn assert_complete(dir: &Path, iterations: usize) {
    let r = rows(dir);
    let idx: Vec<u64> = r.iter().map(|r| r["iteration"].as_u64().unwrap()).collect();
    assert_eq!(
        idx,
        (0..iterations as u64).collect::<Vec<_>>(),
        "{}: iteration indices",
        dir.display()
    );
    let ck = experiment::probe::checkpoint_iterations(&dir.join("checkpoint.bin")).unwrap();
    assert_eq!(ck, Some(iterations), "{}", dir.display());
}

#[test]
fn a_grid_runs_every_run_side_by_side_and_a_rerun_changes_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let demos = demo_file(tmp.path());
    let figs = "parallel = 2\n[[figures]]\nname = \"score\"\nmetric = \"eval_score\"\nx = \"env-steps\"\n\
                [[figures]]\nname = \"inverse\"\nmetric = \"inv_loss_train\"\nsecond = \"eval_score\"\nmethods = [\"soil\"]\n";
    let file = grid(
        tmp.path(),
        "full",
        r#"["npg", "soil"]"#,
        "[1, 2]",
        figs,
        Some(&demos),
    );
    let report = experiment::run_grid(&file, &serial(None)).unwrap();
    // The grid's figures, from its run directories (2 seeds per curve).
    let (written, skipped) = experiment::figures(&file, false).unwrap();
    assert!(skipped.is_empty(), "{skipped:?}");
    let names: Vec<String> = written
        .iter()
        .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    assert_eq!(
        names,
        [
            "score-door.png",
            "score-door.svg",
            "inverse-door.png",
            "inverse-door.svg"
        ]
    );
    for f in &written {
        assert!(
            std::fs::metadata(f).unwrap().len() > 5_000,
            "{}",
            f.display()
        );
    }
    let svg = std::fs::read_to_string(&written[1]).unwrap();
    assert!(
        svg.contains("npg (2 seeds)") && svg.contains("soil (2 seeds)"),
        "legend of {}",
        written[1].display()
    );
    let root = tmp.path().join("out/full");
    let ids = ["door-npg-s1", "door-soil-s1", "door-npg-s2", "door-soil-s2"];
    assert_eq!(
        report
            .plan
            .iter()
            .map(|(id, _)| id.as_str())
            .collect::<Vec<_>>(),
        ids,
        "seed-major order"
    );
    assert_eq!(report.finished.len(), 4, "{report:?}");
    for id in ids {
        assert_complete(&root.join(id), 3);
        let saved = std::fs::read_to_string(root.join(id).join("config.toml")).unwrap();
        assert!(
            saved.contains("iterations = 3") && saved.contains("n_inv = 20"),
            "{saved}"
        );
    }
    let st = experiment::status(&file).unwrap();
    assert_eq!((st.done, st.running, st.partial, st.left), (4, 0, 0, 0));
    assert_eq!(st.iterations_left, 0);
    assert!(st
        .runs
        .iter()
        .all(|r| r.seconds_per_iteration.is_some_and(|s| s > 0.0)));
    let state: Value =
        serde_json::from_slice(&std::fs::read(root.join("grid.json")).unwrap()).unwrap();
    for id in ids {
        assert_eq!(state["runs"][id]["status"], "done", "{state}");
        assert!(
            state["runs"][id]["ended_unix"].as_f64().is_some(),
            "{state}"
        );
    }
    assert!(
        !root.join("runner.pid").exists() && !root.join("door-npg-s1/run.pid").exists(),
        "locks released"
    );

    // The same command again: nothing is started and no file is touched.
    let before = snapshot(&root);
    let again = experiment::run_grid(&file, &serial(None)).unwrap();
    assert!(again.started.is_empty(), "{again:?}");
    assert_eq!(
        again
            .plan
            .iter()
            .filter(|(_, s)| *s == RunState::Done)
            .count(),
        4
    );
    assert_eq!(
        snapshot(&root),
        before,
        "a re-run of a finished grid touched its runs"
    );
}

#[test]
fn a_killed_grid_resumes_without_redoing_finished_runs_or_duplicating_rows() {
    let tmp = tempfile::tempdir().unwrap();
    let demos = demo_file(tmp.path());
    let file = grid(
        tmp.path(),
        "killed",
        r#"["npg", "soil"]"#,
        "[1, 2]",
        "[[figures]]\nname = \"score\"\nmetric = \"eval_score\"\n",
        Some(&demos),
    );
    let root = tmp.path().join("out/killed");

    // "Killed" after 4 iterations: door-npg-s1 finished, door-soil-s1 stopped at 1 of 3.
    let first = experiment::run_grid(&file, &serial(Some(4))).unwrap();
    assert_eq!(first.finished, ["door-npg-s1"]);
    assert_eq!(first.stopped, ["door-soil-s1"]);
    assert_eq!(rows(&root.join("door-soil-s1")).len(), 1);
    let st = experiment::status(&file).unwrap();
    assert_eq!(
        (st.done, st.running, st.partial, st.left),
        (1, 0, 1, 2),
        "{}",
        experiment::status_table(&st)
    );
    assert_eq!(st.iterations_left, 2 + 3 + 3);
    assert!(st.eta_seconds.is_some_and(|t| t > 0.0), "{st:?}");
    let table = experiment::status_table(&st);
    assert!(
        table.contains("1 done, 0 running, 1 partial, 2 left; 8 iterations left, about"),
        "{table}"
    );
    assert!(
        table.contains("door-soil-s1") && table.contains("1/3"),
        "{table}"
    );
    let json = serde_json::to_value(&st).unwrap();
    assert_eq!(json["runs"][1]["state"], "partial", "{json}");
    assert_eq!(json["runs"][2]["state"], "left", "{json}");
    // The figures plot the partial run too, or with `--finished` the finished one alone.
    let legend = |finished_only: bool| {
        let (written, _) = experiment::figures(&file, finished_only).unwrap();
        std::fs::read_to_string(
            written
                .iter()
                .find(|p| p.extension().unwrap() == "svg")
                .unwrap(),
        )
        .unwrap()
    };
    let all = legend(false);
    assert!(
        all.contains("npg (1 seed)") && all.contains("soil (1 seed)"),
        "{all}"
    );
    let finished = legend(true);
    assert!(
        finished.contains("npg (1 seed)") && !finished.contains("soil ("),
        "{finished}"
    );

    // A kill mid-iteration leaves a metrics row past the checkpoint (rows are written first):
    // it must be dropped, not duplicated. And a crash may lose grid.json entirely.
    let partial = root.join("door-soil-s1");
    let mut text = std::fs::read_to_string(partial.join("metrics.jsonl")).unwrap();
    let last = text
        .lines()
        .last()
        .unwrap()
        .replace("\"iteration\":0", "\"iteration\":1");
    text += &format!("{last}\n");
    std::fs::write(partial.join("metrics.jsonl"), text).unwrap();
    std::fs::remove_file(root.join("grid.json")).unwrap();
    let finished_before: BTreeMap<_, _> = snapshot(&root)
        .into_iter()
        .filter(|(p, _)| p.starts_with(root.join("door-npg-s1")))
        .collect();

    let second = experiment::run_grid(&file, &serial(None)).unwrap();
    assert_eq!(
        second.started,
        ["door-soil-s1", "door-npg-s2", "door-soil-s2"],
        "finished runs are not redone"
    );
    let finished_after: BTreeMap<_, _> = snapshot(&root)
        .into_iter()
        .filter(|(p, _)| p.starts_with(root.join("door-npg-s1")))
        .collect();
    assert_eq!(
        finished_after, finished_before,
        "the finished run was touched"
    );
    for id in ["door-npg-s1", "door-soil-s1", "door-npg-s2", "door-soil-s2"] {
        assert_complete(&root.join(id), 3);
    }

    // The resumed run has exactly the metrics of an uninterrupted one.
    let reference = grid(
        tmp.path(),
        "reference",
        r#"["soil"]"#,
        "[1]",
        "",
        Some(&demos),
    );
    experiment::run_grid(&reference, &serial(None)).unwrap();
    let a: Vec<_> = rows(&tmp.path().join("out/reference/door-soil-s1"))
        .into_iter()
        .map(untimed)
        .collect();
    let b: Vec<_> = rows(&partial).into_iter().map(untimed).collect();
    assert_eq!(a, b, "resumed metrics differ from an uninterrupted run's");
    assert_eq!(
        std::fs::read(tmp.path().join("out/reference/door-soil-s1/policy.json")).unwrap(),
        std::fs::read(partial.join("policy.json")).unwrap()
    );
    let st = experiment::status(&file).unwrap();
    assert_eq!(
        (st.done, st.partial, st.left, st.iterations_left),
        (4, 0, 0, 0)
    );
}

#[test]
fn parallel_and_actors_options_replace_the_grids() {
    let tmp = tempfile::tempdir().unwrap();
    let file = grid(
        tmp.path(),
        "scaled",
        r#"["npg"]"#,
        "[1, 2]",
        "parallel = 1",
        None,
    );
    let dry = |parallel, actors| {
        experiment::run_grid(
            &file,
            &RunOptions {
                dry_run: true,
                parallel,
                actors,
                ..serial(None)
            },
        )
        .unwrap()
    };
    let as_grid = dry(None, None);
    assert_eq!((as_grid.parallel, as_grid.actors), (1, 1));
    let scaled = dry(Some(2), Some(3));
    assert_eq!((scaled.parallel, scaled.actors), (2, 3));
    assert!(
        scaled.summary().contains("2 side by side, 3 actor(s) each"),
        "{}",
        scaled.summary()
    );
}

#[test]
fn only_runs_the_selected_runs_and_refuses_a_pattern_that_selects_none() {
    let tmp = tempfile::tempdir().unwrap();
    let file = grid(tmp.path(), "some", r#"["npg"]"#, "[1, 2, 3]", "", None);
    let only = |p: &[&str]| RunOptions {
        only: p.iter().map(|s| s.to_string()).collect(),
        ..serial(None)
    };
    let report = experiment::run_grid(&file, &only(&["*-s2", "door-npg-s3"])).unwrap();
    assert_eq!(
        report.finished,
        ["door-npg-s2", "door-npg-s3"],
        "{report:?}"
    );
    let root = tmp.path().join("out/some");
    assert!(
        !root.join("door-npg-s1").exists(),
        "an unselected run was started"
    );
    let st = experiment::status(&file).unwrap();
    assert_eq!((st.done, st.left), (2, 1));
    // The dry run says which runs the pattern leaves out.
    let dry = experiment::run_grid(
        &file,
        &RunOptions {
            dry_run: true,
            ..only(&["*-s2"])
        },
    )
    .unwrap();
    assert!(
        dry.started.is_empty() && dry.summary().contains("skip (not selected)"),
        "{}",
        dry.summary()
    );
    let err = format!(
        "{:#}",
        experiment::run_grid(&file, &only(&["pen-*"])).unwrap_err()
    );
    assert!(
        err.contains("some.toml")
            && err.contains("\"pen-*\" selects no run")
            && err.contains("door-npg-s1"),
        "{err}"
    );
}

#[test]
fn status_shows_a_run_held_by_a_live_process_as_running() {
    let tmp = tempfile::tempdir().unwrap();
    let file = grid(tmp.path(), "held", r#"["npg"]"#, "[1, 2]", "", None);
    let run = tmp.path().join("out/held/door-npg-s1");
    std::fs::create_dir_all(&run).unwrap();
    // A pid file of a dead process (or a reused pid: wrong start time) does not count.
    std::fs::write(run.join("run.pid"), format!("{} 1\n", std::process::id())).unwrap();
    let st = experiment::status(&file).unwrap();
    assert_eq!((st.running, st.left), (0, 2));
    std::fs::remove_file(run.join("run.pid")).unwrap();
    PidFile::new(run.join("run.pid"))
        .acquire(std::process::id())
        .unwrap();
    let st = experiment::status(&file).unwrap();
    assert_eq!(
        (st.running, st.left),
        (1, 1),
        "{}",
        experiment::status_table(&st)
    );
    assert_eq!(st.runs[0].pid, Some(std::process::id()));
    assert!(st.eta_seconds.is_none(), "no timing yet");
    // Another process's lock is respected.
    assert_eq!(
        PidFile::new(run.join("run.pid")).acquire(1),
        Err(std::process::id())
    );
}

#[test]
fn a_changed_grid_adds_new_runs_and_refuses_runs_whose_config_changed() {
    let tmp = tempfile::tempdir().unwrap();
    let file = grid(tmp.path(), "changed", r#"["npg"]"#, "[1]", "", None);
    experiment::run_grid(&file, &serial(None)).unwrap();
    let root = tmp.path().join("out/changed");
    let before = snapshot(&root);

    // A new seed: only it would run.
    let file = grid(tmp.path(), "changed", r#"["npg"]"#, "[1, 2]", "", None);
    let dry = experiment::run_grid(
        &file,
        &RunOptions {
            dry_run: true,
            ..RunOptions::default()
        },
    )
    .unwrap();
    assert_eq!(dry.started, ["door-npg-s2"]);
    assert!(
        dry.summary().contains("door-npg-s1") && dry.summary().contains("would run"),
        "{}",
        dry.summary()
    );
    assert!(
        !root.join("door-npg-s2").exists(),
        "a dry run writes nothing"
    );

    // A changed config for the existing run: refused, naming the run and the difference.
    let file = grid(
        tmp.path(),
        "changed",
        r#"["npg"]"#,
        "[1, 2]",
        "learner.npg.delta = 0.2",
        None,
    );
    let msg = format!(
        "{:#}",
        experiment::run_grid(&file, &serial(None)).unwrap_err()
    );
    assert!(
        msg.contains("changed.toml")
            && msg.contains("door-npg-s1")
            && msg.contains("config.toml differs"),
        "{msg}"
    );
    assert!(msg.contains("delta"), "{msg}");
    assert!(
        !root.join("door-npg-s2").exists(),
        "nothing starts when a run conflicts"
    );
    assert_eq!(snapshot(&root), before);
    let st = experiment::status(&file).unwrap();
    assert_eq!((st.conflict, st.left), (1, 1));
}

#[test]
fn bad_grid_files_are_refused_naming_the_file_and_the_problem() {
    let tmp = tempfile::tempdir().unwrap();
    let err = |extra: &str, methods: &str| {
        let file = grid(tmp.path(), "bad", methods, "[1]", extra, None);
        let msg = format!(
            "{:#}",
            experiment::run_grid(&file, &serial(None)).unwrap_err()
        );
        assert!(
            msg.contains(&file.display().to_string()),
            "no file name in: {msg}"
        );
        assert!(
            !tmp.path().join("out/bad").exists(),
            "a refused grid wrote something"
        );
        msg
    };
    let m = err("iteratons = 4", r#"["npg"]"#);
    assert!(m.contains("unknown key `iteratons`"), "{m}");
    let m = err("", r#"["npg", "sooil"]"#);
    assert!(
        m.contains("unknown method \"sooil\"") && m.contains("ppo-soil"),
        "{m}"
    );
    let m = err("", r#"["soil"]"#);
    assert!(
        m.contains("needs demonstrations for door") && m.contains("[demos]"),
        "{m}"
    );
    let m = err("seed = 4", r#"["npg"]"#);
    assert!(m.contains("seeds = [...]"), "{m}");
    let m = err("[learner]\nnot_a_key = 1", r#"["npg"]"#);
    assert!(
        m.contains("run door-npg-s1") && m.contains("not_a_key"),
        "{m}"
    );
    let m = err("[[variants]]\nname = \"a b\"", r#"["npg"]"#);
    assert!(m.contains("variant name"), "{m}");
    let m = err("[demos]\ndoor = \"/nonexistent.demos\"", r#"["soil"]"#);
    assert!(m.contains("file not found"), "{m}");
}

#[test]
fn variants_are_an_axis_with_their_own_overrides() {
    let tmp = tempfile::tempdir().unwrap();
    let file = grid(
        tmp.path(),
        "variants",
        r#"["npg"]"#,
        "[5]",
        "[[variants]]\nname = \"d1\"\nset = [\"learner.npg.delta=0.1\"]\n[[variants]]\nname = \"d2\"\nset = [\"learner.npg.delta=0.2\"]",
        None,
    );
    let g = experiment::load(&file).unwrap();
    let ids: Vec<_> = g.runs.iter().map(|r| r.id.as_str()).collect();
    assert_eq!(ids, ["door-npg-d1-s5", "door-npg-d2-s5"]);
    assert_eq!(g.runs[1].cfg.seed, 5);
    assert_eq!(g.runs[0].cfg.iterations, 3);
    assert!(
        g.runs[1].cfg.to_toml().contains("delta = 0.2"),
        "{}",
        g.runs[1].cfg.to_toml()
    );
    assert!(g.runs[0].dir.ends_with("out/variants/door-npg-d1-s5"));
}

#[test]
fn a_finished_twin_in_another_grid_is_copied_instead_of_run_again() {
    let tmp = tempfile::tempdir().unwrap();
    let first = grid(tmp.path(), "first", r#"["npg"]"#, "[1]", "", None);
    experiment::run_grid(&first, &serial(None)).unwrap();
    let twin = tmp.path().join("out/first/door-npg-s1");
    // A second grid holding the same run (same resolved config) and one of its own.
    let second = grid(tmp.path(), "second", r#"["npg"]"#, "[1, 2]", "", None);
    let dry = experiment::run_grid(
        &second,
        &RunOptions {
            dry_run: true,
            ..serial(None)
        },
    )
    .unwrap();
    assert_eq!(dry.reused, [("door-npg-s1".to_string(), twin.clone())]);
    assert_eq!(dry.started, ["door-npg-s2"]);
    assert!(dry.summary().contains("would copy"), "{}", dry.summary());
    assert!(
        !tmp.path().join("out/second").exists(),
        "a dry run wrote something"
    );

    let report = experiment::run_grid(&second, &serial(None)).unwrap();
    assert_eq!(report.started, ["door-npg-s2"], "{report:?}");
    let copy = tmp.path().join("out/second/door-npg-s1");
    assert_complete(&copy, 3);
    for f in [
        "config.toml",
        "metrics.jsonl",
        "metrics.csv",
        "checkpoint.bin",
    ] {
        // Byte for byte, timings included: nothing ran again.
        assert_eq!(
            std::fs::read(copy.join(f)).unwrap(),
            std::fs::read(twin.join(f)).unwrap(),
            "{f}"
        );
    }
    let st = experiment::status(&second).unwrap();
    assert_eq!((st.done, st.left), (2, 0));
    // A twin with another config (here: another seed count changes nothing, another delta does).
    let third = grid(
        tmp.path(),
        "third",
        r#"["npg"]"#,
        "[1]",
        "[learner.npg]\ndelta = 0.07",
        None,
    );
    let dry = experiment::run_grid(
        &third,
        &RunOptions {
            dry_run: true,
            ..serial(None)
        },
    )
    .unwrap();
    assert!(
        dry.reused.is_empty() && dry.started == ["door-npg-s1"],
        "{dry:?}"
    );
}

#[test]
fn overrides_apply_to_the_tasks_and_methods_they_name_only() {
    let tmp = tempfile::tempdir().unwrap();
    let demos = demo_file(tmp.path());
    let entry = "[[overrides]]\nmethods = [\"soil\"]\ntasks = [\"door\"]\nset = [\"learner.init_log_std=-0.5\"]\n\
                 [[overrides]]\nset = [\"learner.npg.delta=0.1\"]\n";
    let file = grid(
        tmp.path(),
        "scoped",
        r#"["npg", "soil"]"#,
        "[1]",
        entry,
        Some(&demos),
    );
    let g = experiment::load(&file).unwrap();
    let cfg = |id: &str| g.runs.iter().find(|r| r.id == id).unwrap().cfg.clone();
    let (npg, soil) = (cfg("door-npg-s1"), cfg("door-soil-s1"));
    assert_eq!(
        (npg.learner.init_log_std, soil.learner.init_log_std),
        (0.0, -0.5)
    );
    assert_eq!(
        (npg.learner.npg.delta, soil.learner.npg.delta),
        (0.1, 0.1),
        "an entry without filters applies to all"
    );

    let err = |entry: &str| {
        let file = grid(tmp.path(), "scoped-bad", r#"["npg"]"#, "[1]", entry, None);
        let msg = format!("{:#}", experiment::load(&file).unwrap_err());
        assert!(
            msg.contains(&file.display().to_string()),
            "no file name in: {msg}"
        );
        msg
    };
    let m = err("[[overrides]]\nmethods = [\"soil\"]\nset = [\"learner.lam_0=0.1\"]");
    assert!(m.contains("entry 1 selects no run"), "{m}");
    let m = err("[[overrides]]\ntasks = [\"dor\"]\nset = []");
    assert!(m.contains("unknown task \"dor\""), "{m}");
    let m = err("[[overrides]]\nset = [\"learner.not_a_key=1\"]");
    assert!(m.contains("not_a_key"), "{m}");
}

/// The cluster backend: `soil cluster` subprocesses of the release `soil` next to this test
/// (`target/release/`), skipped when the binaries are not built.
#[test]
fn cluster_backend_runs_and_resumes_a_grid() {
    let exe = std::env::current_exe().unwrap();
    let bin = exe.parent().and_then(Path::parent).unwrap().to_path_buf();
    if let Some(missing) = ["soil", "soil-learner", "soil-actor"]
        .iter()
        .map(|b| bin.join(b))
        .find(|b| !b.is_file())
    {
        eprintln!(
            "skipping: {} is not built; run `cargo build --release` first",
            missing.display()
        );
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(grid(tmp.path(), "cluster", r#"["npg"]"#, "[1]", "", None))
        .unwrap()
        .replace("backend = \"serial\"", "backend = \"cluster\"")
        .replace("iterations = 3", "iterations = 2");
    let file = tmp.path().join("cluster.toml");
    std::fs::write(&file, text).unwrap();
    let opts = RunOptions {
        soil_exe: Some(bin.join("soil")),
        ..RunOptions::default()
    };
    let report = experiment::run_grid(&file, &opts).unwrap();
    let run = tmp.path().join("out/cluster/door-npg-s1");
    assert_eq!(
        report.finished,
        ["door-npg-s1"],
        "log:\n{}",
        std::fs::read_to_string(run.join("cluster.log")).unwrap_or_default()
    );
    assert_complete(&run, 2);
    let before = snapshot(&tmp.path().join("out/cluster"));
    assert!(experiment::run_grid(&file, &opts)
        .unwrap()
        .started
        .is_empty());
    assert_eq!(snapshot(&tmp.path().join("out/cluster")), before);
    assert_eq!(experiment::status(&file).unwrap().done, 1);

    // A longer grid continues the finished run from its checkpoint (not from scratch).
    let longer = std::fs::read_to_string(&file)
        .unwrap()
        .replace("iterations = 2", "iterations = 3");
    std::fs::write(&file, longer).unwrap();
    assert_eq!(experiment::status(&file).unwrap().done, 0);
    let report = experiment::run_grid(&file, &opts).unwrap();
    assert_eq!(report.finished, ["door-npg-s1"]);
    assert_complete(&run, 3);
    let log = std::fs::read_to_string(run.join("cluster.log")).unwrap();
    assert!(log.contains("extending"), "no extension in the log:\n{log}");
}

/// A run that cannot start is a failure of that run (the grid reports it at the end), and
/// `status` shows the error with how long ago it happened.
#[test]
fn a_run_that_cannot_start_is_reported_with_its_age() {
    let tmp = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(grid(tmp.path(), "nostart", r#"["npg"]"#, "[1]", "", None))
        .unwrap()
        .replace("backend = \"serial\"", "backend = \"cluster\"");
    let file = tmp.path().join("nostart.toml");
    std::fs::write(&file, text).unwrap();
    let missing = tmp.path().join("no-such-soil");
    let opts = RunOptions {
        soil_exe: Some(missing.clone()),
        ..RunOptions::default()
    };
    let err = format!("{:#}", experiment::run_grid(&file, &opts).unwrap_err());
    assert!(err.contains("door-npg-s1"), "{err}");
    let st = experiment::status(&file).unwrap();
    let run = &st.runs[0];
    assert_ne!(run.state, RunState::Done);
    assert!(
        run.error.as_deref().unwrap().contains("no-such-soil"),
        "{run:?}"
    );
    assert!(run.error_age_seconds.unwrap() < 60.0, "{run:?}");
    let table = experiment::status_table(&st);
    let line = table
        .lines()
        .find(|l| l.starts_with("door-npg-s1"))
        .unwrap();
    assert!(
        line.contains("last attempt failed ") && line.contains(" s ago: "),
        "{table}"
    );
}

/// Ctrl-C on `soil experiment run` of a cluster grid: the running `soil cluster` is stopped
/// (it checkpoints), nothing more starts, and the same command then finishes the grid with
/// every iteration exactly once.
#[test]
fn an_interrupted_cluster_grid_stops_cleanly_and_resumes() {
    let exe = std::env::current_exe().unwrap();
    let bin = exe.parent().and_then(Path::parent).unwrap().to_path_buf();
    if let Some(missing) = ["soil", "soil-learner", "soil-actor"]
        .iter()
        .map(|b| bin.join(b))
        .find(|b| !b.is_file())
    {
        eprintln!(
            "skipping: {} is not built; run `cargo build --release` first",
            missing.display()
        );
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let text =
        std::fs::read_to_string(grid(tmp.path(), "sigint", r#"["npg"]"#, "[1, 2]", "", None))
            .unwrap()
            .replace("backend = \"serial\"", "backend = \"cluster\"")
            .replace("iterations = 3", "iterations = 6");
    let file = tmp.path().join("sigint.toml");
    std::fs::write(&file, text).unwrap();
    let run = tmp.path().join("out/sigint/door-npg-s1");
    let watcher = {
        let run = run.clone();
        std::thread::spawn(move || {
            let t0 = std::time::Instant::now();
            while rows(&run).len() < 2 {
                assert!(t0.elapsed().as_secs() < 120, "no progress");
                std::thread::sleep(std::time::Duration::from_millis(20));
            }
            // As Ctrl-C would: to the runner (which handles it and stops its cluster runs).
            unsafe { libc::kill(std::process::id() as i32, libc::SIGINT) };
        })
    };
    let opts = RunOptions {
        soil_exe: Some(bin.join("soil")),
        handle_signals: true,
        ..RunOptions::default()
    };
    let msg = format!("{:#}", experiment::run_grid(&file, &opts).unwrap_err());
    watcher.join().unwrap();
    assert!(msg.contains("interrupted"), "{msg}");
    let log = std::fs::read_to_string(run.join("cluster.log")).unwrap_or_default();
    let st = experiment::status(&file).unwrap();
    assert_eq!(
        (st.done, st.running, st.partial, st.left),
        (0, 0, 1, 1),
        "{}\n{log}",
        experiment::status_table(&st)
    );
    assert!(
        !tmp.path().join("out/sigint/door-npg-s2").exists(),
        "a run started after the interrupt"
    );
    // Its `soil cluster` exited 130 (interrupted): a stopped run, not a failed one.
    let table = experiment::status_table(&st);
    assert!(!table.contains("failed"), "{table}");

    let opts = RunOptions {
        soil_exe: Some(bin.join("soil")),
        ..RunOptions::default()
    };
    let report = experiment::run_grid(&file, &opts).unwrap();
    assert_eq!(report.finished, ["door-npg-s1", "door-npg-s2"]);
    assert_complete(&run, 6);
    assert_complete(&tmp.path().join("out/sigint/door-npg-s2"), 6);
}

#[test]
fn missing_standard_demos_do_not_stop_status_and_are_made_by_run() {
    // A fresh clone has no runs/*.demos: status and dry runs must not need them, and `run`
    // makes a standard one (<task>-human.demos from hand_dapg's pickle) before training.
    let tmp = tempfile::tempdir().unwrap();
    let demos = tmp.path().join("made/door-human.demos");
    let file = grid(tmp.path(), "fresh", r#"["soil"]"#, "[1]", "", Some(&demos));
    let st = experiment::status(&file).unwrap();
    assert!(
        experiment::status_table(&st).contains("door-soil-s1"),
        "status lists the run"
    );
    assert!(!demos.exists(), "status made nothing");
    if soil_deploy::data::data_dir_if_present().is_none() {
        eprintln!("skipping the run part: hand_dapg's data folder (../shared/data/dapg) is absent");
        return;
    }
    experiment::run_grid(&file, &serial(None)).unwrap();
    let set = soil_deploy::demos::load(&demos, soil_actor::TaskId::Door).unwrap();
    assert_eq!((set.episodes.len(), set.total_steps()), (25, 6729));
    // A missing file of another name is refused, naming the commands that make one.
    let other = tmp.path().join("mine.demos");
    let file = grid(tmp.path(), "other", r#"["soil"]"#, "[1]", "", Some(&other));
    let m = format!(
        "{:#}",
        experiment::run_grid(&file, &serial(None)).unwrap_err()
    );
    assert!(
        m.contains("mine.demos")
            && m.contains("soil demos record")
            && m.contains(&file.display().to_string()),
        "{m}"
    );
}

#[test]
fn runs_collected_into_the_results_are_done_in_a_checkout_without_runs() {
    let tmp = tempfile::tempdir().unwrap();
    let results = tmp.path().join("results");
    let extra = format!("results = {:?}", results.display().to_string());
    let file = grid(tmp.path(), "g", r#"["npg"]"#, "[1, 2]", &extra, None);
    experiment::run_grid(&file, &serial(None)).unwrap();
    // What deploy/collect-results.sh copies (no checkpoint), then a checkout without runs/.
    for id in ["door-npg-s1", "door-npg-s2"] {
        let (from, to) = (
            tmp.path().join("out/g").join(id),
            results.join("g").join(id),
        );
        std::fs::create_dir_all(&to).unwrap();
        for f in ["config.toml", "metrics.csv", "metrics.jsonl"] {
            std::fs::copy(from.join(f), to.join(f)).unwrap();
        }
    }
    std::fs::remove_dir_all(tmp.path().join("out")).unwrap();
    // s2's collected copy stops part-way: it is not that run's result.
    let s2 = results.join("g/door-npg-s2/metrics.jsonl");
    let first_two: Vec<String> = std::fs::read_to_string(&s2)
        .unwrap()
        .lines()
        .take(2)
        .map(|l| format!("{l}\n"))
        .collect();
    std::fs::write(&s2, first_two.concat()).unwrap();

    let st = experiment::status(&file).unwrap();
    let states: Vec<RunState> = st.runs.iter().map(|r| r.state).collect();
    assert_eq!(states, [RunState::Collected, RunState::Left]);
    assert_eq!((st.done, st.left, st.iterations_left), (1, 1, 3));
    let table = experiment::status_table(&st);
    assert!(
        table.contains("collected") && table.contains("1 done (1 collected)"),
        "{table}"
    );

    let report = experiment::run_grid(&file, &serial(None)).unwrap();
    assert_eq!(report.started, ["door-npg-s2"], "{report:?}");
    assert!(
        !tmp.path().join("out/g/door-npg-s1").exists(),
        "a collected run ran again"
    );
    assert_complete(&tmp.path().join("out/g/door-npg-s2"), 3);

    // Another grid with the same run finds that run's collected results and does not run it.
    let other = grid(tmp.path(), "h", r#"["npg"]"#, "[1]", &extra, None);
    let st = experiment::status(&other).unwrap();
    assert_eq!(st.runs[0].state, RunState::Collected, "{st:?}");
    assert_eq!(
        st.runs[0].collected.as_deref(),
        Some(results.join("g/door-npg-s1").as_path())
    );
    let report = experiment::run_grid(&other, &serial(None)).unwrap();
    assert!(report.started.is_empty(), "{report:?}");

    // Another config (here δ) makes the collected copy another run's: it runs.
    let changed = grid(
        tmp.path(),
        "g",
        r#"["npg"]"#,
        "[1]",
        &format!("{extra}\n[learner.npg]\ndelta = 0.07"),
        None,
    );
    let st = experiment::status(&changed).unwrap();
    assert_eq!(st.runs[0].state, RunState::Left, "{st:?}");
}

/// `[[overrides]] config = "FILE"`: a run config file's keys (a `configs/soil/<task>.toml`
/// preset) apply to the runs the entry selects, before its `set`; a file that sets an axis of
/// the grid, or does not parse, is refused naming it.
#[test]
fn an_override_may_take_its_keys_from_a_config_file() {
    let tmp = tempfile::tempdir().unwrap();
    let demos = demo_file(tmp.path());
    let preset = tmp.path().join("door-preset.toml");
    std::fs::write(
        &preset,
        "# a preset\n[learner]\nlam_0 = 0.1\ninit_log_std = -0.5\n[inverse]\nhidden_sizes = [16, 16]\nactivation = \"tanh\"\n",
    )
    .unwrap();
    let entry = format!(
        "[[overrides]]\nmethods = [\"soil\"]\nconfig = {:?}\nset = [\"learner.lam_0=0.2\"]\n",
        preset.display().to_string()
    );
    let file = grid(
        tmp.path(),
        "preset",
        r#"["npg", "soil"]"#,
        "[1]",
        &entry,
        Some(&demos),
    );
    let g = experiment::load(&file).unwrap();
    let cfg = |id: &str| g.runs.iter().find(|r| r.id == id).unwrap().cfg.clone();
    let (npg, soil) = (cfg("door-npg-s1"), cfg("door-soil-s1"));
    assert_eq!(soil.learner.init_log_std, -0.5);
    assert_eq!(soil.inverse.hidden_sizes, [16, 16]);
    assert_eq!(
        soil.learner.lam_0, 0.2,
        "the entry's set comes after the file"
    );
    assert_eq!(npg.learner.init_log_std, 0.0, "the entry selects soil only");

    for (text, want) in [
        ("seed = 3\n", "`seed` is set by the grid"),
        ("[learner\n", "invalid TOML"),
    ] {
        std::fs::write(&preset, text).unwrap();
        let msg = format!("{:#}", experiment::load(&file).unwrap_err());
        assert!(
            msg.contains(&preset.display().to_string()) && msg.contains(want),
            "{msg}"
        );
    }
    std::fs::remove_file(&preset).unwrap();
    let msg = format!("{:#}", experiment::load(&file).unwrap_err());
    assert!(msg.contains("reading config"), "{msg}");
}
