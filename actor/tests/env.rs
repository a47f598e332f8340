//! Behaviour of the shared environment machinery: seeded resets, state round trips, the stale
//! kinematics rule, action mapping, pen's early termination and bad input.

use rand::SeedableRng;
use rand_pcg::Pcg64;
use soil_actor::{Env, EnvError, TaskId};
use soil_mujoco::ObjKind;

fn env(task: TaskId) -> Env {
    Env::from_default_assets(task).expect("ADROIT assets (run assets/fetch.sh)")
}

#[test]
fn resets_are_seeded_and_randomize_within_the_spec_ranges() {
    for task in TaskId::ALL {
        let mut e = env(task);
        let a = e.reset(&mut Pcg64::seed_from_u64(7)).to_vec();
        let b = e.reset(&mut Pcg64::seed_from_u64(8)).to_vec();
        let a2 = e.reset(&mut Pcg64::seed_from_u64(7)).to_vec();
        assert_eq!(a, a2, "{task}: same seed, same reset");
        assert_ne!(a, b, "{task}: different seeds, different resets");
    }
    let mut e = env(TaskId::Door);
    let frame = e.sim().model().id(ObjKind::Body, "frame").unwrap();
    let mut rng = Pcg64::seed_from_u64(1);
    for _ in 0..200 {
        e.reset(&mut rng);
        let p = &e.sim().model().body_pos()[3 * frame..3 * frame + 3];
        assert!(
            (-0.3..-0.2).contains(&p[0])
                && (0.25..0.35).contains(&p[1])
                && (0.252..0.35).contains(&p[2]),
            "{p:?}"
        );
    }
    let mut e = env(TaskId::Hammer);
    let board = e.sim().model().id(ObjKind::Body, "nail_board").unwrap();
    for _ in 0..200 {
        e.reset(&mut rng);
        let p = &e.sim().model().body_pos()[3 * board..3 * board + 3];
        assert!(
            p[0] == 0.05 && p[1] == 0.0 && (0.1..0.25).contains(&p[2]),
            "{p:?}"
        );
    }
}

#[test]
fn state_round_trips_through_set_state() {
    for task in TaskId::ALL {
        let mut e = env(task);
        e.reset(&mut Pcg64::seed_from_u64(3));
        for _ in 0..20 {
            e.step(&vec![0.3; task.act_dim()]).unwrap();
        }
        let saved = e.state();
        // Relocate's v0 set_state counts a displaced ball twice (adroit-tasks §2 caveat 1), so
        // compare it only on qpos/qvel.
        let mut other = env(task);
        other.reset(&mut Pcg64::seed_from_u64(99));
        other.set_state(&saved).unwrap();
        assert_eq!(other.sim().qpos(), e.sim().qpos(), "{task}");
        assert_eq!(other.sim().qvel(), e.sim().qvel(), "{task}");
        if task != TaskId::Relocate {
            assert_eq!(other.state(), saved, "{task}");
        }
    }
}

#[test]
fn observations_use_stale_kinematics() {
    // After mj_step, xpos/site_xpos lag qpos by one substep; the observation must keep that.
    let mut e = env(TaskId::Door);
    e.reset(&mut Pcg64::seed_from_u64(0));
    for _ in 0..10 {
        e.step(&vec![0.5; 28]).unwrap();
    }
    let stale = e.observation().to_vec();
    let mut fresh = e.state();
    fresh.0.remove("nothing");
    e.sim_mut().forward();
    let mut probe = env(TaskId::Door);
    probe.set_state(&fresh).unwrap(); // set_state ends with mj_forward: fresh kinematics
    let diff: f64 = stale
        .iter()
        .zip(probe.observation())
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    assert!(
        diff > 1e-6,
        "observation should differ from a forwarded one (max diff {diff})"
    );
}

#[test]
fn zero_action_is_mid_range_control_and_actions_are_clipped() {
    let mut e = env(TaskId::Door);
    e.reset(&mut Pcg64::seed_from_u64(0));
    e.step(&vec![0.0; 28]).unwrap();
    let range = e.sim().model().actuator_ctrlrange().to_vec();
    for i in 0..28 {
        assert!((e.sim().ctrl()[i] - 0.5 * (range[2 * i] + range[2 * i + 1])).abs() < 1e-12);
    }
    e.step(&vec![7.0; 28]).unwrap();
    for i in 0..28 {
        assert!(
            (e.sim().ctrl()[i] - range[2 * i + 1]).abs() < 1e-12,
            "actuator {i} not clipped to its upper limit"
        );
    }
    let err = e.step(&[0.0; 5]).unwrap_err();
    assert!(
        matches!(
            err,
            EnvError::ActionDim {
                expected: 28,
                found: 5,
                ..
            }
        ),
        "{err}"
    );
}

#[test]
fn pen_terminates_when_dropped() {
    let mut e = env(TaskId::Pen);
    e.reset(&mut Pcg64::seed_from_u64(0));
    // Fingers open, wrist flexed the other way: the pen rolls off the palm (step 72 here).
    let mut action = vec![-1.0; 24];
    action[0] = 1.0;
    action[1] = 1.0;
    let mut done_at = None;
    for t in 0..100 {
        let s = e.step(&action).unwrap();
        if s.done {
            assert!(s.reward < -4.0, "drop penalty missing: {}", s.reward);
            done_at = Some(t);
            break;
        }
    }
    assert!(done_at.is_some(), "pen never dropped below z = 0.075");
}

#[test]
fn bad_state_and_missing_assets_are_clear_errors() {
    let mut e = env(TaskId::Door);
    let mut s = e.state();
    s.0.remove("door_body_pos");
    let msg = e.set_state(&s).unwrap_err().to_string();
    assert!(
        msg.contains("door") && msg.contains("door_body_pos"),
        "{msg}"
    );
    let mut s = e.state();
    s.insert("qpos", vec![0.0; 3]);
    let msg = e.set_state(&s).unwrap_err().to_string();
    assert!(
        msg.contains("qpos") && msg.contains("3 values, expected 30"),
        "{msg}"
    );
    let msg = match Env::new(TaskId::Pen, std::path::Path::new("/nonexistent/assets")) {
        Err(e) => e.to_string(),
        Ok(_) => panic!("loaded from a missing folder"),
    };
    assert!(
        msg.contains("adroit_pen.xml") && msg.contains("assets/fetch.sh"),
        "{msg}"
    );
    assert!("spoon"
        .parse::<TaskId>()
        .unwrap_err()
        .to_string()
        .contains("relocate, pen, door, hammer"));
    assert_eq!("door-v0".parse::<TaskId>().unwrap(), TaskId::Door);
}

/// `reset_conditions` reports the reset the episode itself started from: resetting by the
/// item's stream reproduces the episode's first observation, and different items differ.
#[test]
fn reset_conditions_are_those_of_the_episode_that_ran() {
    use soil_actor::rollout::{reset_conditions, rollout, Scratch};
    use soil_protocol::{Mode, WorkItem};
    for task in [TaskId::Hammer, TaskId::Relocate] {
        let mut e = env(task);
        let policy = soil_nn::GaussianPolicy::new(
            e.obs_dim(),
            e.act_dim(),
            &[8],
            -1.0,
            &mut Pcg64::seed_from_u64(3),
        );
        let item = |episode, seed| WorkItem {
            iteration: 0,
            episode,
            seed,
            mode: Mode::Eval,
        };
        let (a, b) = (item(0, 11), item(1, 12));
        let traj = rollout(&mut e, &policy, 0, a, &mut Scratch::default()).unwrap();
        let ca = reset_conditions(&mut e, &a);
        let first: Vec<f32> = e.observation().iter().map(|&x| x as f32).collect();
        assert_eq!(first, traj.observations[..e.obs_dim()], "{task}");
        let cb = reset_conditions(&mut e, &b);
        assert_eq!(ca.len(), cb.len(), "{task}");
        assert_ne!(ca, cb, "{task}: two items, two resets");
        let names: Vec<&str> = ca.iter().map(|(k, _)| k.as_str()).collect();
        assert!(!names.iter().any(|k| k.starts_with("qpos")), "{names:?}");
        match task {
            TaskId::Hammer => {
                let z = ca.iter().find(|(k, _)| k == "board_pos[2]").unwrap().1;
                assert!((0.1..0.25).contains(&z), "board z {z}");
            }
            _ => assert!(names.contains(&"obj_pos[0]") && names.contains(&"target_pos[2]")),
        }
    }
}
