//! The serial trainer on a real task with tiny batches: every method runs, a resumed run
//! continues the same curve bit for bit, and demo requirements are enforced.

use serde_json::{Map, Value};
use soil_actor::TaskId;
use soil_deploy::train::rundir::RunDir;
use soil_deploy::train::{serial, Method, RunConfig};
use soil_deploy::{data, demos};
use std::path::{Path, PathBuf};

/// The door human demos in soil's format (with actions) and stripped to states only.
fn demo_files(dir: &Path) -> Option<(PathBuf, PathBuf)> {
    let Some(data) = data::data_dir_if_present() else {
        eprintln!("skipping: no hand_dapg data (../shared/data/dapg or $SOIL_DATA)");
        return None;
    };
    let mut set =
        demos::import_pickle(&data::demos_pickle_path(&data, TaskId::Door), TaskId::Door).unwrap();
    // Three shortened demos keep the tests fast.
    set.episodes.truncate(3);
    for e in &mut set.episodes {
        e.rewards.truncate(60);
        e.observations.truncate(60 * 39);
        e.actions.as_mut().unwrap().truncate(60 * 28);
    }
    let with = dir.join("with-actions.demos");
    set.write(&with).unwrap();
    set.header.has_actions = false;
    set.episodes.iter_mut().for_each(|e| e.actions = None);
    let without = dir.join("state-only.demos");
    set.write(&without).unwrap();
    Some((with, without))
}

fn config(method: Method, demos: Option<&Path>, iterations: usize) -> RunConfig {
    let mut o = vec![
        format!("iterations={iterations}"),
        "trajectories=3".into(),
        "eval_episodes=2".into(),
        "inverse.n_inv=20".into(),
        "inverse.batch_size=64".into(),
        "learner.ppo.epochs=2".into(),
    ];
    if let Some(d) = demos {
        o.push(format!("demos={:?}", d.display().to_string()));
    }
    RunConfig::resolve(None, Some(TaskId::Door), Some(method), &o).unwrap()
}

fn train(cfg: RunConfig, dir: &Path, resume: bool) -> anyhow::Result<Vec<Map<String, Value>>> {
    train_until(cfg, dir, resume, None)
}

fn train_until(
    cfg: RunConfig,
    dir: &Path,
    resume: bool,
    stop_after: Option<usize>,
) -> anyhow::Result<Vec<Map<String, Value>>> {
    let run = RunDir::create(dir)?;
    let assets = soil_actor::assets::default_dir();
    serial::run(
        cfg,
        &run,
        serial::Options {
            assets: &assets,
            threads: 2,
            resume,
            quiet: true,
            stop_after,
        },
    )?;
    run.rows()
}

/// A SOIL run of `iterations` on door's human demos.
fn train_soil(
    demos: &Path,
    iterations: usize,
    dir: &Path,
    resume: bool,
) -> Vec<Map<String, Value>> {
    train(config(Method::Soil, Some(demos), iterations), dir, resume).unwrap()
}

/// The two runs' metrics agree row for row, timings aside.
fn assert_same_curve(a: Vec<Map<String, Value>>, b: Vec<Map<String, Value>>) {
    let a: Vec<_> = a.into_iter().map(untimed).collect();
    let b: Vec<_> = b.into_iter().map(untimed).collect();
    assert_eq!(a, b);
}

/// A row without its wall-clock columns.
fn untimed(mut row: Map<String, Value>) -> Map<String, Value> {
    row.retain(|k, _| !k.starts_with("time") && k != "t_opt" && !k.ends_with("_seconds"));
    row
}

#[test]
fn every_method_runs_two_iterations_on_door() {
    let tmp = tempfile::tempdir().unwrap();
    let Some((with, _)) = demo_files(tmp.path()) else {
        return;
    };
    use Method::*;
    for method in [
        Npg, Bc, Bcrl, Dapg, Soil, Ppo, PpoDapg, PpoSoil, Chamfer, Nearest, Dtw, Density,
    ] {
        let demos = method.uses_demos().then_some(with.as_path());
        let rows = train(
            config(method, demos, 2),
            &tmp.path().join(method.name()),
            false,
        )
        .unwrap();
        let expect = if method == Method::Bc { 1 } else { 2 };
        assert_eq!(rows.len(), expect, "{method:?}");
        for r in &rows {
            assert!(
                r["eval_score"].as_f64().unwrap().is_finite(),
                "{method:?}: {r:?}"
            );
            if method != Method::Bc {
                assert_eq!(r["num_samples"].as_u64(), Some(600), "{method:?}");
            }
            assert_eq!(
                r.contains_key("inv_loss_train"),
                method.inverse_model(),
                "{method:?}"
            );
            assert_eq!(
                r.contains_key("sr_beta"),
                method.state_reward().is_some(),
                "{method:?}"
            );
            if method.state_reward().is_some() {
                // the learner saw shaped rewards; the row reports the task's own return
                assert_ne!(r["shaped_pol_mean"], r["stoc_pol_mean"], "{method:?}");
            }
        }
        assert!(tmp
            .path()
            .join(method.name())
            .join("checkpoint.bin")
            .is_file());
        let policy =
            std::fs::read_to_string(tmp.path().join(method.name()).join("policy.json")).unwrap();
        soil_nn::GaussianPolicy::from_json_str(&policy)
            .unwrap()
            .check_dims(39, 28)
            .unwrap();
    }
}

#[test]
fn a_state_only_baseline_with_learned_state_resumes_bit_for_bit() {
    // the density baseline's discriminator (network, Adam, RNG) is in the checkpoint
    let tmp = tempfile::tempdir().unwrap();
    let Some((with, _)) = demo_files(tmp.path()) else {
        return;
    };
    let whole = train(
        config(Method::Density, Some(&with), 3),
        &tmp.path().join("whole"),
        false,
    )
    .unwrap();
    let split = tmp.path().join("split");
    train_until(
        config(Method::Density, Some(&with), 3),
        &split,
        false,
        Some(2),
    )
    .unwrap();
    let resumed = train(config(Method::Density, Some(&with), 3), &split, true).unwrap();
    assert_same_curve(whole, resumed);
}

#[test]
fn resume_continues_the_same_curve_bit_for_bit() {
    let tmp = tempfile::tempdir().unwrap();
    let Some((with, _)) = demo_files(tmp.path()) else {
        return;
    };
    let whole = train_soil(&with, 3, &tmp.path().join("whole"), false);
    let split = tmp.path().join("split");
    // Interrupted after the first iteration, then resumed by the same command.
    assert_eq!(
        train_until(config(Method::Soil, Some(&with), 3), &split, false, Some(1))
            .unwrap()
            .len(),
        1
    );
    let resumed = train_soil(&with, 3, &split, true);
    assert_eq!(resumed.len(), 3, "no duplicated or missing rows");
    assert_same_curve(whole, resumed);

    let pa = std::fs::read(tmp.path().join("whole/policy.json")).unwrap();
    let pb = std::fs::read(split.join("policy.json")).unwrap();
    assert_eq!(pa, pb, "final policies differ");
}

/// A finished run resumed with a larger `--iterations` goes on from its checkpoint and draws
/// the curve of a run made that long from the start; fewer iterations or another change is
/// refused, naming the run directory.
#[test]
fn a_finished_run_extends_to_more_iterations_on_the_same_curve() {
    let tmp = tempfile::tempdir().unwrap();
    let Some((with, _)) = demo_files(tmp.path()) else {
        return;
    };
    let whole = train_soil(&with, 3, &tmp.path().join("whole"), false);
    let dir = tmp.path().join("extended");
    assert_eq!(train_soil(&with, 2, &dir, false).len(), 2);
    let extended = train_soil(&with, 3, &dir, true);
    assert_eq!(extended.len(), 3, "no duplicated or missing rows");
    assert_same_curve(whole, extended);
    let saved = std::fs::read_to_string(dir.join("config.toml")).unwrap();
    assert!(
        saved.contains("iterations = 3"),
        "config.toml not updated:\n{saved}"
    );

    for (what, cfg) in [
        ("fewer iterations", config(Method::Soil, Some(&with), 2)),
        (
            "another seed",
            RunConfig {
                seed: 99,
                ..config(Method::Soil, Some(&with), 4)
            },
        ),
    ] {
        let err = format!("{:#}", train(cfg, &dir, true).unwrap_err());
        assert!(
            err.contains("differs") && err.contains(&dir.display().to_string()),
            "{what}: {err}"
        );
    }
    assert_eq!(
        std::fs::read_to_string(dir.join("config.toml")).unwrap(),
        saved,
        "a refused resume changed the run"
    );
}

#[test]
fn a_run_directory_is_not_overwritten_without_resume() {
    let tmp = tempfile::tempdir().unwrap();
    if data::data_dir_if_present().is_none() {
        return;
    }
    let dir = tmp.path().join("run");
    train(config(Method::Npg, None, 1), &dir, false).unwrap();
    let err = train(config(Method::Npg, None, 1), &dir, false)
        .unwrap_err()
        .to_string();
    assert!(err.contains("--resume"), "{err}");

    // Metrics cut short of the checkpoint (not something a crash leaves: rows are written
    // first) are refused rather than resumed with a hole, and nothing is rewritten.
    let metrics = dir.join("metrics.jsonl");
    std::fs::write(&metrics, "").unwrap();
    let checkpoint = std::fs::read(dir.join("checkpoint.bin")).unwrap();
    let err = train(config(Method::Npg, None, 1), &dir, true)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("metrics hold 0 rows but the checkpoint 1"),
        "{err}"
    );
    assert_eq!(std::fs::read(&metrics).unwrap(), b"");
    assert_eq!(
        std::fs::read(dir.join("checkpoint.bin")).unwrap(),
        checkpoint
    );
}

#[test]
fn state_action_methods_refuse_state_only_demos_and_soil_ignores_actions() {
    let tmp = tempfile::tempdir().unwrap();
    let Some((with, without)) = demo_files(tmp.path()) else {
        return;
    };
    for method in [Method::Dapg, Method::Bc, Method::Bcrl] {
        let err = train(
            config(method, Some(&without), 1),
            &tmp.path().join(method.name()),
            false,
        )
        .unwrap_err();
        let msg = format!("{err:#}");
        assert!(
            msg.contains("needs demonstrations with actions") && msg.contains("state-only.demos"),
            "{msg}"
        );
    }
    let err = RunConfig::resolve(None, Some(TaskId::Door), Some(Method::Soil), &[])
        .unwrap_err()
        .to_string();
    assert!(err.contains("--demos"), "{err}");
    // SOIL learns the same with or without the demo actions in the file (they only feed the
    // inv_err_demo diagnostic).
    let a = train(
        config(Method::Soil, Some(&with), 2),
        &tmp.path().join("soil-with"),
        false,
    )
    .unwrap();
    let b = train(
        config(Method::Soil, Some(&without), 2),
        &tmp.path().join("soil-without"),
        false,
    )
    .unwrap();
    let strip = |rows: Vec<Map<String, Value>>| -> Vec<_> {
        rows.into_iter()
            .map(|r| {
                let mut r = untimed(r);
                // the diagnostics that read the demo actions
                r.remove("inv_err_demo");
                r.remove("inv_err_demo_const");
                r
            })
            .collect()
    };
    assert_eq!(strip(a), strip(b));
    assert_eq!(
        std::fs::read(tmp.path().join("soil-with/policy.json")).unwrap(),
        std::fs::read(tmp.path().join("soil-without/policy.json")).unwrap()
    );
}

/// `learner.input_transform = "demo_states"` (§9.4 (a)): the policy standardises its input with
/// the demo states' mean and std (a state-only statistic); NPG, with no demos, is refused.
#[test]
fn the_input_transform_can_come_from_the_demo_states() {
    let tmp = tempfile::tempdir().unwrap();
    let Some((_, without)) = demo_files(tmp.path()) else {
        return;
    };
    let mut cfg = config(Method::Soil, Some(&without), 1);
    cfg.learner.input_transform = soil_learner::InputTransform::DemoStates;
    train(cfg, &tmp.path().join("soil"), false).unwrap();
    let policy: Value =
        serde_json::from_slice(&std::fs::read(tmp.path().join("soil/policy.json")).unwrap())
            .unwrap();
    let set = soil_protocol::demos::DemoSet::read(&without).unwrap();
    let obs: Vec<f64> = set
        .episodes
        .iter()
        .flat_map(|e| e.observations.iter().copied())
        .collect();
    let rows = obs.len() / 39;
    for (d, (shift, scale)) in policy["in_shift"]
        .as_array()
        .unwrap()
        .iter()
        .zip(policy["in_scale"].as_array().unwrap())
        .enumerate()
    {
        let col: Vec<f64> = obs.iter().skip(d).step_by(39).copied().collect();
        let mean = col.iter().sum::<f64>() / rows as f64;
        let std = (col.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / rows as f64).sqrt();
        assert!(
            (shift.as_f64().unwrap() - mean).abs() < 1e-9,
            "dim {d}: shift"
        );
        assert!(
            (scale.as_f64().unwrap() - std.max(soil_learner::DEMO_STATE_STD_FLOOR)).abs() < 1e-9,
            "dim {d}: scale"
        );
    }
    assert!(std::fs::read_to_string(tmp.path().join("soil/config.toml"))
        .unwrap()
        .contains("input_transform = \"demo_states\""));

    let mut npg = config(Method::Npg, None, 1);
    npg.learner.input_transform = soil_learner::InputTransform::DemoStates;
    let err = format!(
        "{:#}",
        train(npg, &tmp.path().join("npg"), false).unwrap_err()
    );
    assert!(
        err.contains("demo_states") && err.contains("--demos"),
        "{err}"
    );
}
