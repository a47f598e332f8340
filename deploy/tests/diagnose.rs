//! `soil diagnose labels` on real rollouts: the clone evaluation (`--clone-eval`) puts a BC warm
//! start on the labels beside the same warm start on the demos' own actions. On door, labels of
//! an inverse model trained on a few rollouts of the initial policy are far from the expert's
//! actions, so their clone cannot do what the actions' clone does; both are deterministic. The
//! per-actuator errors add up to the label error (the per-phase ones, pair-weighted, too), and
//! a clone whose every dimension comes from the demos (`--clone-true-dims`) is the actions'
//! clone.

use soil_actor::TaskId;
use soil_deploy::{data, demos, diagnose};

#[test]
fn clone_eval_puts_the_labels_clone_beside_the_actions_clone() {
    let Some(dir) = data::data_dir_if_present() else {
        eprintln!("skipping: no hand_dapg data (../shared/data/dapg or $SOIL_DATA)");
        return;
    };
    let task = TaskId::Door;
    let assets = soil_actor::assets::default_dir();
    let expert =
        data::load_policy_for(&data::expert_policy_path(&dir, task).unwrap(), task).unwrap();
    let (set, _) = demos::record(demos::RecordArgs {
        task,
        policy: &expert,
        policy_name: "expert".into(),
        episodes: 10,
        seed: 5,
        only_successful: true,
        with_actions: true,
        threads: 2,
        assets: &assets,
        variant: &Default::default(),
    })
    .unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("door-expert.demos");
    set.write(&path).unwrap();
    let cfg = diagnose::config(
        None,
        task,
        &path,
        &[
            "trajectories=4".into(),
            "inverse.n_inv=50".into(),
            "inverse.hidden_sizes=[16]".into(),
            // Ten demos are few: enough epochs for their actions' clone to open the door.
            "learner.bc.epochs=100".into(),
        ],
    )
    .unwrap();
    let run_with = |clone_eval, clone_true_dims: Option<&str>, with_mean_episodes| {
        diagnose::labels(diagnose::LabelArgs {
            cfg: cfg.clone(),
            source: diagnose::Source::Init,
            expert: None,
            iterations: 1,
            clone_eval,
            clone_true_dims: clone_true_dims.map(String::from),
            with_mean_episodes,
            threads: 2,
            assets: &assets,
        })
        .unwrap()
    };
    let plain = run_with(None, None, 0);
    assert!(plain.clone.is_none(), "only when asked");
    // Per actuator: named from the model, and summing to the label error.
    let per = &plain.per_actuator;
    assert_eq!(per.len(), task.act_dim());
    assert!(per.iter().all(|e| e.actuator.starts_with("A_")), "{per:?}");
    let (sum, row) = (
        per.iter().map(|e| e.label).sum::<f64>(),
        plain.rows.last().unwrap(),
    );
    assert!(
        (sum - row.inv_err_demo).abs() < 1e-9 * row.inv_err_demo.max(1.0),
        "per-actuator errors sum to the label error: {sum} against {}",
        row.inv_err_demo
    );
    let consts = per.iter().map(|e| e.demo_mean).sum::<f64>();
    assert!((consts - row.inv_err_demo_const).abs() < 1e-9 * consts.max(1.0));
    // Per phase (before / once the door's latch or hinge moves): the pairs of both phases are
    // all the pairs, and their pair-weighted errors are the label error and the constant's.
    let phases = &plain.per_phase;
    assert_eq!(phases.len(), 2);
    let pairs: usize = phases.iter().map(|p| p.pairs).sum();
    assert_eq!(pairs, set.total_steps() - set.episodes.len());
    assert!(
        phases[1].pairs > 0,
        "expert demos open the door: {phases:?}"
    );
    let weighted = |f: fn(&diagnose::PhaseError) -> f64| {
        phases.iter().map(|p| f(p) * p.pairs as f64).sum::<f64>() / pairs as f64
    };
    let (l, c) = (weighted(|p| p.label), weighted(|p| p.demo_mean));
    assert!(
        (l - row.inv_err_demo).abs() < 1e-9 * l.max(1.0),
        "{l} against {}",
        row.inv_err_demo
    );
    assert!((c - row.inv_err_demo_const).abs() < 1e-9 * c.max(1.0));
    // Mean-action episodes join the batch: two more door episodes of 200 steps each, and a
    // model trained on more data labels differently.
    let more = run_with(None, None, 2);
    let with = more.rows.last().unwrap();
    assert_eq!(with.buffer_size, row.buffer_size + 2 * task.horizon());
    assert_ne!(with.inv_err_demo, row.inv_err_demo);
    // A third clone with every action dimension from the demos is the actions' own clone, to
    // the bit; with one dimension from the demos it is not.
    let all = format!("0-{}", task.act_dim() - 1);
    let a = run_with(Some(5), Some(&all), 0).clone.expect("asked for");
    let b = run_with(Some(5), Some("0"), 0).clone.unwrap();
    eprintln!("{a:?}");
    assert_eq!(a.episodes, 5);
    assert_eq!(
        (a.labels_return, a.actions_return),
        (b.labels_return, b.actions_return),
        "seeded: the same numbers twice"
    );
    assert_eq!(a.mixed.as_ref().expect("asked for").ret, a.actions_return);
    assert_ne!(b.mixed.unwrap().ret, a.actions_return);
    assert!(
        a.actions_return > a.labels_return + 100.0,
        "cloning ten expert demos' actions opens the door further than cloning an untrained \
         model's labels: {} against {}",
        a.actions_return,
        a.labels_return
    );
}
