//! The published DAPG experts on our tasks, and the human door demonstrations: the numbers
//! that say our tasks behave like hand_dapg's (issue: ADROIT in Rust).

use soil_actor::TaskId;
use soil_deploy::{data, demos, eval};
use soil_protocol::Mode;

fn data_dir() -> Option<std::path::PathBuf> {
    let d = data::data_dir_if_present();
    if d.is_none() {
        eprintln!("skipping: no hand_dapg data (../shared/data/dapg or $SOIL_DATA)");
    }
    d
}

#[test]
fn experts_reach_their_published_success_over_100_episodes() {
    let Some(data) = data_dir() else { return };
    let assets = soil_actor::assets::default_dir();
    for (task, min_success) in [
        (TaskId::Relocate, 90.0),
        (TaskId::Door, 90.0),
        (TaskId::Hammer, 90.0),
        (TaskId::Pen, 60.0),
    ] {
        let path = data::expert_policy_path(&data, task).unwrap();
        let policy = data::load_policy_for(&path, task).unwrap();
        let (report, trajs) = eval::run(eval::EvalArgs {
            task,
            policy: &policy,
            policy_name: task.v0_name(),
            episodes: 100,
            seed: 0,
            mode: Mode::Eval,
            threads: 2,
            assets: &assets,
            variant: &Default::default(),
            show_progress: false,
            episodes_csv: None,
        })
        .unwrap();
        eprintln!("{report}");
        assert_eq!(report.diverged, 0);
        assert!(
            report.stats.success_percent >= min_success,
            "{task}: {report}"
        );
        // The per-step flag recomputed from observations agrees with the task's own flag.
        let (mut agree, mut total) = (0, 0);
        for t in &trajs {
            for (s, &g) in t.goal_achieved.iter().enumerate() {
                let obs: Vec<f64> = t.obs(s + 1).iter().map(|&x| x as f64).collect();
                agree += (task.goal_from_observation(&obs) == g) as usize;
                total += 1;
            }
        }
        let rate = agree as f64 / total as f64;
        assert!(
            rate > if task == TaskId::Hammer { 0.99 } else { 0.9999 },
            "{task}: goal flag agreement {rate}"
        );
    }
}

#[test]
fn human_door_demos_import_and_replay_six_successes() {
    let Some(data) = data_dir() else { return };
    let set =
        demos::import_pickle(&data::demos_pickle_path(&data, TaskId::Door), TaskId::Door).unwrap();
    assert_eq!(set.episodes.len(), 25);
    assert_eq!(set.total_steps(), 6729);
    assert_eq!(
        (
            set.header.obs_dim,
            set.header.act_dim,
            set.header.has_actions
        ),
        (39, 28, true)
    );
    let info = demos::info(&set, TaskId::Door, Some(&soil_actor::assets::default_dir())).unwrap();
    // adroit-tasks §8: by the recordings, demos 11, 16, 18, 22, 23, 24 succeed.
    let recorded: Vec<usize> = (0..25).filter(|&i| info.goal_steps[i] > 25).collect();
    assert_eq!(recorded, vec![11, 16, 18, 22, 23, 24]);
    assert!(
        (info.total_reward - 19852.516).abs() < 1e-3,
        "{}",
        info.total_reward
    );
    let replay = info.replay.unwrap();
    let replayed: Vec<usize> = (0..25).filter(|&i| replay.goal_steps[i] > 25).collect();
    assert_eq!(
        replayed,
        vec![11, 16, 18, 22, 23, 24],
        "goal steps {:?}",
        replay.goal_steps
    );
    // The spec's 2.2.2 replay counts for those demos are 71, 50, 61, 73, 48, 60.
    for (i, want) in [(11, 71), (16, 50), (18, 61), (22, 73), (23, 48), (24, 60)] {
        assert!(
            replay.goal_steps[i].abs_diff(want) <= 2,
            "demo {i}: {} goal steps",
            replay.goal_steps[i]
        );
    }
    // Round trip through soil's own file format.
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("door.demos");
    set.write(&path).unwrap();
    assert_eq!(demos::load(&path, TaskId::Door).unwrap(), set);
}

#[test]
fn recorded_demos_are_state_only_successes_and_deterministic() {
    let Some(data) = data_dir() else { return };
    let assets = soil_actor::assets::default_dir();
    let task = TaskId::Pen;
    let policy =
        data::load_policy_for(&data::expert_policy_path(&data, task).unwrap(), task).unwrap();
    let record = |threads, with_actions| {
        demos::record(demos::RecordArgs {
            task,
            policy: &policy,
            policy_name: "pen-v0.json".into(),
            episodes: 5,
            seed: 3,
            only_successful: true,
            with_actions,
            threads,
            assets: &assets,
            variant: &Default::default(),
        })
        .unwrap()
        .0
    };
    let a = record(1, false);
    let b = record(2, false);
    assert_eq!(a, b, "recording must not depend on the thread count");
    assert!(!a.header.has_actions && a.episodes.iter().all(|e| e.actions.is_none()));
    let info = demos::info(&a, task, None).unwrap();
    assert_eq!(info.successes, 5, "{:?}", info.goal_steps);
    // The recorded initial state reproduces the first observation.
    let mut env = soil_actor::Env::new(task, &assets).unwrap();
    let obs0 = env
        .reset_to(a.episodes[0].init_state.as_ref().unwrap())
        .unwrap();
    for (x, y) in obs0.iter().zip(&a.episodes[0].observations[..45]) {
        assert!((x - y).abs() < 1e-6, "{x} vs {y}");
    }
    // With actions, replaying them reproduces the recorded successes.
    let c = record(2, true);
    assert_eq!(demos::replay(&c, task, &assets).unwrap().successes, 5);
}
