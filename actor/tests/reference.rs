//! adroit-tasks §9 on MuJoCo 2.2.2: the seed-0 randomized values set directly, the reset
//! observations, and the v0 reward after one zero-action step.

use soil_actor::rotation::euler2quat;
use soil_actor::{Env, TaskId};
use soil_protocol::EnvState;

fn env(task: TaskId) -> Env {
    Env::from_default_assets(task).expect("ADROIT assets (run assets/fetch.sh)")
}

fn state(env: &Env, key: &str, value: &[f64]) -> EnvState {
    let mut s = env.state();
    s.insert("qpos", vec![0.0; env.sim().model().nq()]);
    s.insert("qvel", vec![0.0; env.sim().model().nv()]);
    s.insert(key, value);
    s
}

fn assert_close(got: &[f64], want: &[f64], tol: f64, what: &str) {
    assert_eq!(got.len(), want.len(), "{what}");
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        assert!(
            (g - w).abs() <= tol,
            "{what}[{i}]: got {g}, want {w}\n got {got:?}"
        );
    }
}

/// Resets to `s`, checks obs[from..] and the zero-action reward.
fn check(task: TaskId, s: impl Fn(&Env) -> EnvState, from: usize, obs: &[f64], reward: f64) {
    let mut e = env(task);
    let st = s(&e);
    let o = e.reset_to(&st).unwrap().to_vec();
    assert_eq!(o.len(), task.obs_dim());
    assert!(
        o[..from.min(24)].iter().all(|&x| x == 0.0),
        "{task}: leading qpos not zero"
    );
    assert_close(&o[from..], obs, 1e-8, &format!("{task} reset obs"));
    let step = e.step(&vec![0.0; task.act_dim()]).unwrap();
    assert!(
        (step.reward - reward).abs() < 1e-9,
        "{task}: reward {:.12} want {reward:.12}",
        step.reward
    );
    assert!(!step.goal_achieved && !step.done && step.warnings.is_empty());
}

#[test]
fn relocate_seed0() {
    check(
        TaskId::Relocate,
        |e| {
            let mut s = state(e, "obj_pos", &[0.0410885062, -0.0285959788, 0.035]);
            s.insert(
                "target_pos",
                vec![-0.1836105904, -0.1933889458, 0.3126540478],
            );
            s
        },
        30,
        &[
            -0.0480088647,
            -0.171364355,
            0.115387094,
            0.176690232,
            -0.00657138758,
            -0.162266954,
            0.224699097,
            0.164792967,
            -0.277654048,
        ],
        -0.021137737881,
    );
}

#[test]
fn pen_seed0() {
    check(
        TaskId::Pen,
        |e| {
            state(
                e,
                "desired_orien",
                &euler2quat([0.2739233746, -0.4604265725, 0.0]),
            )
        },
        24,
        &[
            0.0,
            -0.2,
            0.25,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.999999683,
            0.0,
            0.000796326711,
            -0.444330298,
            -0.242340456,
            0.862462573,
            0.0,
            0.0,
            0.0,
            1.44432998,
            0.242340456,
            -0.861666246,
        ],
        -0.444033392560,
    );
}

#[test]
fn door_seed0() {
    check(
        TaskId::Door,
        |e| {
            state(
                e,
                "door_body_pos",
                &[-0.2363038313, 0.2769786714, 0.2560154053],
            )
        },
        27,
        &[
            0.0,
            0.0,
            -0.00692035848,
            -0.199960333,
            0.150387094,
            0.0536961687,
            0.126978671,
            0.231015405,
            -0.0606165272,
            -0.326939005,
            -0.0806283113,
            -1.0,
        ],
        -0.286360372614,
    );
}

#[test]
fn hammer_seed0() {
    check(
        TaskId::Hammer,
        |e| state(e, "board_pos", &[0.05, 0.0, 0.1955442531]),
        27,
        &[
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            -0.00692035848,
            -0.199960333,
            0.150387094,
            0.0,
            -0.2,
            0.035,
            1.57000012,
            0.0,
            -0.0,
            -0.0441359405,
            -0.0365981399,
            0.195573504,
            0.0,
        ],
        -1.389187163140,
    );
}
