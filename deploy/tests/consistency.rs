//! `inverse.save_labels_every` and `soil diagnose consistency`: a SOIL run saves its demo labels,
//! and the consistency of each saved set is scored by executing it from the demos' true states.
//! The replay must be aligned with the labels' rows: the demos' own actions saved as labels
//! score the replay's floor, the demo-mean action the constant's bar, and both beat or match
//! what a shifted set of rows would do.

use soil_actor::TaskId;
use soil_deploy::train::rundir::RunDir;
use soil_deploy::train::{serial, Method, RunConfig};
use soil_deploy::{consistency, data, demos, plot};
use soil_inverse::{labels_log, InverseTrainer};

#[test]
fn saved_labels_score_against_the_demos_true_path() {
    let Some(dir) = data::data_dir_if_present() else {
        eprintln!("skipping: no hand_dapg data (../shared/data/dapg or $SOIL_DATA)");
        return;
    };
    let task = TaskId::Door;
    let assets = soil_actor::assets::default_dir();
    let expert =
        data::load_policy_for(&data::expert_policy_path(&dir, task).unwrap(), task).unwrap();
    let (mut set, _) = demos::record(demos::RecordArgs {
        task,
        policy: &expert,
        policy_name: "expert".into(),
        episodes: 3,
        seed: 7,
        only_successful: false,
        with_actions: true,
        threads: 2,
        assets: &assets,
        variant: &Default::default(),
    })
    .unwrap();
    // Shortened: the replay starts from each demo's initial state, so a prefix is a demo.
    let (n, m, t) = (task.obs_dim(), task.act_dim(), 40);
    for e in &mut set.episodes {
        e.rewards.truncate(t);
        e.observations.truncate(t * n);
        e.actions.as_mut().unwrap().truncate(t * m);
    }
    let tmp = tempfile::tempdir().unwrap();
    let demo_path = tmp.path().join("door-expert.demos");
    set.write(&demo_path).unwrap();

    let cfg = RunConfig::resolve(
        None,
        Some(task),
        Some(Method::Soil),
        &[
            "iterations=3".into(),
            "trajectories=3".into(),
            "eval_episodes=1".into(),
            "inverse.n_inv=20".into(),
            "inverse.batch_size=64".into(),
            "inverse.save_labels_every=2".into(),
            format!("demos={:?}", demo_path.display().to_string()),
        ],
    )
    .unwrap();
    let run_dir = tmp.path().join("run");
    let rd = RunDir::create(&run_dir).unwrap();
    serial::run(
        cfg,
        &rd,
        serial::Options {
            assets: &assets,
            threads: 2,
            resume: false,
            quiet: true,
            stop_after: None,
        },
    )
    .unwrap();
    // Iterations 0 and 2 of 0..3.
    let files = labels_log::list(&run_dir).unwrap();
    assert_eq!(
        files,
        vec![labels_log::path(&run_dir, 0), labels_log::path(&run_dir, 2)]
    );
    let pairs = 3 * (t - 1);
    let report = consistency::run(&run_dir, None, &assets, 2).unwrap();
    assert_eq!(report.rows.len(), 2);
    // The saved labels are the run's: their error is the logged inv_err_demo (f32 rounding).
    let rows = rd.rows().unwrap();
    for r in &report.rows {
        let logged = rows[r.iteration as usize]["inv_err_demo"].as_f64().unwrap();
        assert!(
            (r.inv_err_demo - logged).abs() <= 1e-5 * logged.max(1.0),
            "iteration {}: saved labels' error {} against the logged {logged}",
            r.iteration,
            r.inv_err_demo
        );
        assert!(r.consistency.is_finite() && r.consistency > 0.0);
    }
    // Replaying recorded demos by their own actions stays on their path.
    assert!(
        report.consistency_demo_action < 1e-6 * report.consistency_demo_mean,
        "the demos' own actions: {:e} against the demo mean's {:e}",
        report.consistency_demo_action,
        report.consistency_demo_mean
    );

    // Alignment: the executed demo actions as labels score the floor; the same rows shifted by
    // one pair score far worse; the demo-mean action scores the constant's bar.
    let replay = consistency::DemoReplay::new(&set, &soil_actor::EnvSpec::new(task, &assets))
        .unwrap()
        .unwrap();
    assert_eq!(replay.pairs(), pairs);
    let executed = InverseTrainer::executed_demo_actions(&set).unwrap();
    let own = replay.score(&executed).unwrap();
    assert!(own.label < 1e-6 * own.demo_mean, "{own:?}");
    let mut shifted = executed[m..].to_vec();
    shifted.extend_from_slice(&executed[..m]);
    let off = replay.score(&shifted).unwrap();
    assert!(
        off.label > 1e3 * own.label.max(1e-12),
        "{off:?} against {own:?}"
    );
    let mean = InverseTrainer::demo_mean_action(&set).unwrap();
    let consts = replay.score(&mean.repeat(pairs)).unwrap();
    assert!(
        (consts.label - consts.demo_mean).abs() <= 1e-3 * consts.demo_mean,
        "{consts:?}"
    );
    assert!(replay.score(&executed[m..]).is_err(), "a row short");

    // The CSV joins the run's metrics for `soil plot`.
    let run = plot::load_run(&run_dir).unwrap();
    let c = run.metrics.column("consistency").unwrap().unwrap();
    assert_eq!(c.len(), 3);
    assert!(
        c[0].is_finite() && c[1].is_nan() && c[2].is_finite(),
        "{c:?}"
    );
    assert_eq!(c[2], report.rows[1].consistency);

    // A truncated labels file is refused, naming the file; nothing is written over the CSV.
    let csv_before = std::fs::read(run_dir.join(consistency::CSV)).unwrap();
    let bytes = std::fs::read(&files[1]).unwrap();
    std::fs::write(&files[1], &bytes[..bytes.len() - 4]).unwrap();
    let e = format!(
        "{:#}",
        consistency::run(&run_dir, None, &assets, 2).unwrap_err()
    );
    assert!(e.contains("000002.lab"), "{e}");
    assert_eq!(
        std::fs::read(run_dir.join(consistency::CSV)).unwrap(),
        csv_before
    );
    // Labels of other demos (another pair count) are refused before any replay.
    labels_log::write(&run_dir, 2, m, &vec![0.0; (pairs + 1) * m]).unwrap();
    let e = format!(
        "{:#}",
        consistency::run(&run_dir, None, &assets, 2).unwrap_err()
    );
    assert!(
        e.contains("000002.lab") && e.contains(&format!("{pairs} pairs")),
        "{e}"
    );
}
