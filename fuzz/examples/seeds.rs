//! Writes the structured seed inputs of the fuzz targets into `corpus/<target>/`: real
//! shared-memory samples (trajectories rolled out in MuJoCo, policies, labels, every message
//! kind) in the layout of `soil_fuzz::split_header`, a small demo file, fresh policy JSON and
//! resolved run configs. `fuzz/run.sh` adds the real files (hand_dapg's pickles, a generated
//! run's checkpoints, the repository's grid files).
//!
//!     cargo run --release --example seeds -- corpus                # the structured seeds
//!     cargo run --release --example seeds -- corpus --run DIR      # a run's checkpoint.bin, split

use rand::SeedableRng;
use soil_actor::rollout::{rollout, Scratch};
use soil_actor::{Env, TaskId};
use soil_deploy::train::RunConfig;
use soil_nn::GaussianPolicy;
use soil_protocol::demos::{DemoEpisode, DemoHeader, DemoSet};
use soil_protocol::wire::{
    policy_header, traj_header, ActorMsg, Assign, Control, LabelsHeader, PROTOCOL_VERSION,
};
use soil_protocol::{Mode, Trajectory, WorkItem};
use std::path::{Path, PathBuf};

/// CPython/numpy pickles captured as byte literals (the pickle crate's test fixtures).
#[allow(dead_code)]
#[path = "../../pickle/tests/common/fixtures.rs"]
mod fixtures;

fn put(root: &Path, target: &str, name: &str, bytes: &[u8]) {
    let dir = root.join(target);
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join(name), bytes).unwrap();
}

fn le32(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

fn le64(v: &[f64]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// A real episode of `task`, cut to `steps` steps (a sample's size does not change the code
/// path, and small seeds keep the fuzzer fast).
fn episode(task: TaskId, policy: &GaussianPolicy, steps: usize) -> Trajectory {
    let mut env = Env::from_default_assets(task).expect("assets (bash assets/fetch.sh)");
    let item = WorkItem {
        iteration: 3,
        episode: 7,
        seed: 11,
        mode: Mode::Train,
    };
    let mut t = rollout(&mut env, policy, 5, item, &mut Scratch::default()).unwrap();
    let (n, m) = (t.obs_dim, t.act_dim);
    t.observations.truncate((steps + 1) * n);
    t.actions.truncate(steps * m);
    t.rewards.truncate(steps);
    t.goal_achieved.truncate(steps);
    t
}

fn traj_sample(t: &Trajectory) -> Vec<u8> {
    let header = traj_header(t, 1).unwrap();
    let goal: Vec<f32> = t.goal_achieved.iter().map(|&g| g as u8 as f32).collect();
    soil_fuzz::encode_sample(
        &header,
        [
            le32(&t.observations),
            le32(&t.actions),
            le32(&t.rewards),
            le32(&goal),
        ],
    )
}

fn policy_sample(p: &GaussianPolicy) -> Vec<u8> {
    let header = policy_header(p, 9).unwrap();
    soil_fuzz::encode_sample(
        &header,
        [
            p.params(),
            p.in_shift(),
            p.in_scale(),
            p.out_shift(),
            p.out_scale(),
        ]
        .map(le64),
    )
}

/// The host bridge's frames of one policy and one episode, and its small frames.
fn bridge_frames(root: &Path, name: &str, p: &GaussianPolicy, t: &Trajectory) {
    use soil_protocol::wire::frame::{encode, Frame};
    let payload: Vec<f64> = [
        p.params(),
        p.in_shift(),
        p.in_scale(),
        p.out_shift(),
        p.out_scale(),
    ]
    .concat();
    let policy = Frame::Policy {
        header: policy_header(p, 9).unwrap(),
        payload,
    };
    let goal: Vec<f32> = t.goal_achieved.iter().map(|&g| g as u8 as f32).collect();
    let traj = Frame::Trajectory {
        header: traj_header(t, 1000).unwrap(),
        payload: [&t.observations[..], &t.actions, &t.rewards, &goal].concat(),
    };
    put(
        root,
        "bridge_frame",
        &format!("{name}-policy"),
        &encode("run-1", "w1", &policy),
    );
    put(
        root,
        "bridge_frame",
        &format!("{name}-trajectory"),
        &encode("run-1", "w1", &traj),
    );
    for (n, f) in [
        (
            "join",
            Frame::Join {
                actors: 2,
                first_actor: Some(1100),
                session: "a1b2".into(),
            },
        ),
        (
            "welcome",
            Frame::Welcome(soil_protocol::wire::frame::Welcome {
                task: "door".into(),
                env: vec!["env.fingers=10011".into()],
                first_actor: 1000,
            })
        ),
        ("epoch", Frame::LearnerEpoch(3)),
        ("refused", Frame::Refused("serves run x".into())),
    ] {
        put(root, "bridge_frame", n, &encode("run-1", "hub", &f));
    }
}

fn msg<M: serde::Serialize>(kind: u8, m: &M) -> Vec<u8> {
    let mut out = vec![kind];
    out.extend(postcard::to_allocvec(m).unwrap());
    out
}

/// A generated run's `checkpoint.bin`, whole and its parts: the learner's state and the
/// inverse trainer's checkpoint (each fuzzed on its own too).
fn split_run(root: &Path, run: &Path) {
    let name = run.file_name().unwrap().to_string_lossy().into_owned();
    let bytes = std::fs::read(run.join("checkpoint.bin"))
        .unwrap_or_else(|e| panic!("{}/checkpoint.bin: {e}", run.display()));
    let c = soil_learner::checkpoint::Checkpoint::from_bytes(&bytes, "checkpoint.bin").unwrap();
    put(root, "checkpoint", &name, &bytes);
    put(root, "learner_state", &name, &c.learner);
    if let Some(inv) = &c.inverse {
        put(root, "inverse_checkpoint", &name, inv);
    }
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let root = PathBuf::from(args.first().cloned().unwrap_or_else(|| "corpus".into()));
    if let [_, flag, run] = args.as_slice() {
        assert_eq!(flag, "--run", "usage: seeds CORPUS [--run RUN_DIR]");
        split_run(&root, Path::new(run));
        return;
    }
    let mut rng = rand_pcg::Pcg64::seed_from_u64(1);

    for task in [TaskId::Pen, TaskId::Relocate] {
        let policy = GaussianPolicy::new(task.obs_dim(), task.act_dim(), &[8], -0.5, &mut rng);
        let t = episode(task, &policy, 4);
        put(
            &root,
            "shm_trajectory",
            &format!("{task}"),
            &traj_sample(&t),
        );
        let mut ended = t.clone();
        ended.terminated = true;
        put(
            &root,
            "shm_trajectory",
            &format!("{task}-terminated"),
            &traj_sample(&ended),
        );
        put(
            &root,
            "shm_policy",
            &format!("{task}"),
            &policy_sample(&policy),
        );
        put(
            &root,
            "policy_json",
            &format!("{task}.json"),
            policy.to_json_string().as_bytes(),
        );
        bridge_frames(&root, &format!("{task}"), &policy, &t);

        let labels: Vec<f64> = t.actions.iter().map(|&a| a as f64).collect();
        let header = LabelsHeader {
            iteration: 3,
            pairs: t.len() as u32,
            act_dim: t.act_dim as u32,
            has_inv_err_demo: 1,
            ..LabelsHeader::default()
        };
        put(
            &root,
            "shm_labels",
            &format!("{task}"),
            &soil_fuzz::encode_sample(&header, [le64(&labels)]),
        );

        let ep = DemoEpisode {
            observations: t.observations[..t.len() * t.obs_dim]
                .iter()
                .map(|&x| x as f64)
                .collect(),
            actions: Some(labels.clone()),
            rewards: t.rewards.iter().map(|&r| r as f64).collect(),
            init_state: None,
        };
        let set = DemoSet {
            header: DemoHeader {
                task: task.name().into(),
                obs_dim: task.obs_dim(),
                act_dim: task.act_dim(),
                has_actions: true,
                source: "fuzz seed".into(),
            },
            episodes: vec![
                ep.clone(),
                DemoEpisode {
                    actions: Some(labels),
                    ..ep
                },
            ],
        };
        put(
            &root,
            "demo_file",
            &format!("{task}.demos"),
            &set.to_bytes(),
        );
    }
    put(
        &root,
        "pickle_demos",
        "mini-demos.pickle",
        fixtures::MINI_DEMOS,
    );
    put(&root, "pickle_policy", "plain.pickle", fixtures::PLAIN);
    let labels: Vec<f64> = (0..12).map(|i| (i as f64 - 6.0) / 5.0).collect();
    put(
        &root,
        "saved_labels",
        "three-rows",
        &soil_inverse::labels_log::to_bytes(7, 4, &labels).expect("whole rows"),
    );
    let deep = GaussianPolicy::new(3, 2, &[4, 4, 4], 0.0, &mut rng);
    put(&root, "shm_policy", "deep", &policy_sample(&deep));
    put(
        &root,
        "policy_json",
        "deep.json",
        deep.to_json_string().as_bytes(),
    );

    let hello = ActorMsg::Hello {
        actor: 2,
        pid: 4242,
        protocol: PROTOCOL_VERSION,
        task: "relocate".into(),
        env: "finger_mass_scale=16,object=box".into(),
    };
    put(&root, "shm_messages", "hello", &msg(0, &hello));
    put(
        &root,
        "shm_messages",
        "want",
        &msg(0, &ActorMsg::Want { actor: 2, n: 3 }),
    );
    put(
        &root,
        "shm_messages",
        "bye",
        &msg(0, &ActorMsg::Bye { actor: 2 }),
    );
    let items = soil_protocol::seeds::train_items(123, 4, 5);
    put(
        &root,
        "shm_messages",
        "assign",
        &msg(
            1,
            &Assign {
                actor: 2,
                policy_version: 4,
                items,
            },
        ),
    );
    put(&root, "shm_messages", "stop", &msg(2, &Control::Stop));
    put(
        &root,
        "shm_messages",
        "iteration",
        &msg(2, &Control::Iteration { k: 4, n: 200 }),
    );
    put(
        &root,
        "shm_messages",
        "metrics",
        &msg(3, &"{\"iteration\":4,\"eval_success\":0.5}".to_string()),
    );

    let cases: [(&str, &[&str]); 4] = [
        (
            "door",
            &["method=\"soil\"", "demos=\"d.demos\"", "learner.lam_0=0.1"],
        ),
        (
            "relocate",
            &[
                "method=\"dapg\"",
                "demos=\"d.demos\"",
                "env.fingers=\"10011\"",
                "env.object=\"box\"",
            ],
        ),
        ("hammer", &["method=\"chamfer\"", "demos=\"d.demos\""]),
        ("pen", &["method=\"ppo\"", "inverse.state_dims=\"hand\""]),
    ];
    for (task, sets) in cases {
        let mut text = format!("task = \"{task}\"\n");
        for s in sets {
            text.push_str(s);
            text.push('\n');
        }
        let cfg = RunConfig::resolve_text(Some((&text, "seed.toml")), None, None, &[])
            .unwrap_or_else(|e| panic!("{text}: {e:#}"));
        put(
            &root,
            "run_config",
            &format!("{task}.toml"),
            toml::to_string(&cfg).unwrap().as_bytes(),
        );
        put(
            &root,
            "run_config",
            &format!("{task}-short.toml"),
            text.as_bytes(),
        );
    }
    println!("seeds written under {}", root.display());
}
