//! Round trips through process-local services (`local::Service`: nothing in /dev/shm, so
//! parallel tests cannot meet), corrupt headers, attribute refusal and the QoS the notes ask for.

use super::msg::decode;
use super::*;
use crate::{Mode, Trajectory, WorkItem};
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use iceoryx2::service::attribute::{AttributeKey, AttributeValue};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;
use soil_nn::GaussianPolicy;
use std::sync::atomic::{AtomicUsize, Ordering};

type L = local::Service;

fn fresh_run() -> Run {
    static N: AtomicUsize = AtomicUsize::new(0);
    Run::new(&format!(
        "unit-{}-{}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    ))
    .unwrap()
}

fn local_node() -> Node<L> {
    node::<L>("soil-unit-test").unwrap()
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

fn assert_same_trajectory(a: &Trajectory, b: &Trajectory) {
    assert_eq!(
        (a.item, a.policy_version, a.obs_dim, a.act_dim, a.terminated),
        (b.item, b.policy_version, b.obs_dim, b.act_dim, b.terminated)
    );
    assert_eq!(bits(&a.observations), bits(&b.observations));
    assert_eq!(bits(&a.actions), bits(&b.actions));
    assert_eq!(bits(&a.rewards), bits(&b.rewards));
    assert_eq!(a.goal_achieved, b.goal_achieved);
}

fn sample_trajectory(t: usize, n: usize, m: usize, seed: u64) -> Trajectory {
    let mut rng = Pcg64::seed_from_u64(seed);
    let mut observations: Vec<f32> = (0..(t + 1) * n)
        .map(|_| rng.random_range(-3.0..3.0))
        .collect();
    // values whose bits a lossy copy would change
    observations[0] = -0.0;
    observations[1] = f32::MIN_POSITIVE / 4.0;
    observations[2] = f32::from_bits(0x7fc0_1234); // a NaN with payload
    Trajectory {
        item: WorkItem {
            iteration: 7,
            episode: 3,
            seed: u64::MAX - 5,
            mode: Mode::Eval,
        },
        policy_version: 8,
        obs_dim: n,
        act_dim: m,
        observations,
        actions: (0..t * m).map(|_| rng.random_range(-2.0..2.0)).collect(),
        rewards: (0..t).map(|_| rng.random_range(-1.0..10.0)).collect(),
        goal_achieved: (0..t).map(|i| i % 3 == 0).collect(),
        terminated: true,
    }
}

#[test]
fn header_layouts_and_type_names_are_pinned() {
    use std::mem::{align_of, size_of};
    assert_eq!((size_of::<TrajHeader>(), align_of::<TrajHeader>()), (48, 8));
    assert_eq!(
        (size_of::<PolicyHeader>(), align_of::<PolicyHeader>()),
        (64, 8)
    );
    assert_eq!(
        (size_of::<LabelsHeader>(), align_of::<LabelsHeader>()),
        (88, 8)
    );
    assert_eq!((size_of::<MsgHeader>(), align_of::<MsgHeader>()), (8, 8));
    // SAFETY: type_name only returns a string.
    unsafe {
        assert_eq!(
            <TrajHeader as ZeroCopySend>::type_name(),
            "soil::TrajHeader.v1"
        );
        assert_eq!(
            <PolicyHeader as ZeroCopySend>::type_name(),
            "soil::PolicyHeader.v1"
        );
        assert_eq!(
            <LabelsHeader as ZeroCopySend>::type_name(),
            "soil::LabelsHeader.v3"
        );
        assert_eq!(
            <MsgHeader as ZeroCopySend>::type_name(),
            "soil::MsgHeader.v1"
        );
    }
    assert_eq!(MAX_TRAJ_PAYLOAD_LEN, 201 * 46 + 200 * 30 + 400);
}

#[test]
fn trajectories_round_trip_bit_for_bit_through_a_service() {
    let node = local_node();
    let run = fresh_run();
    let ch = run.trajectories(&node).unwrap();
    let publisher = ch.publisher().unwrap();
    let subscriber = ch.subscriber().unwrap();

    let traj = sample_trajectory(17, 39, 28, 1);
    assert_eq!(send_trajectory(&publisher, &traj, 5).unwrap(), 1);
    let item = WorkItem {
        iteration: 2,
        episode: 9,
        seed: 77,
        mode: Mode::Train,
    };
    assert_eq!(send_diverged(&publisher, item, 4, 39, 28, 5).unwrap(), 1);
    // the largest task fits the static segment exactly
    let big = sample_trajectory(MAX_STEPS, MAX_OBS_DIM, MAX_ACT_DIM, 2);
    assert_eq!(send_trajectory(&publisher, &big, 5).unwrap(), 1);

    let s = subscriber.receive().unwrap().expect("the trajectory");
    let h = *s.user_header();
    assert_eq!(
        (
            h.actor,
            h.steps,
            h.obs_dim,
            h.act_dim,
            h.mode,
            h.terminated,
            h.diverged
        ),
        (5, 17, 39, 28, 1, 1, 0)
    );
    assert!(h.sent_ns > 0);
    match read_trajectory(&h, s.payload()).unwrap() {
        Episode::Done(back) => assert_same_trajectory(&back, &traj),
        other => panic!("{other:?}"),
    }
    drop(s);
    let s = subscriber.receive().unwrap().expect("the diverged report");
    assert_eq!(s.payload().len(), 0);
    assert_eq!(
        read_trajectory(s.user_header(), s.payload()).unwrap(),
        Episode::Diverged {
            item,
            policy_version: 4,
            obs_dim: 39,
            act_dim: 28
        }
    );
    drop(s);
    let s = subscriber
        .receive()
        .unwrap()
        .expect("the largest trajectory");
    match read_trajectory(s.user_header(), s.payload()).unwrap() {
        Episode::Done(back) => assert_same_trajectory(&back, &big),
        other => panic!("{other:?}"),
    }
}

#[test]
fn oversized_and_inconsistent_trajectories_are_refused_at_the_sender() {
    let node = local_node();
    let ch = fresh_run().trajectories(&node).unwrap();
    let publisher = ch.publisher().unwrap();
    let too_long = sample_trajectory(MAX_STEPS + 1, MAX_OBS_DIM, MAX_ACT_DIM, 3);
    let e = send_trajectory(&publisher, &too_long, 1).unwrap_err();
    assert!(
        matches!(&e, WireError::Transfer { op: "loan", detail, .. } if detail.contains("ExceedsMaxLoanSize")),
        "{e}"
    );
    let mut bad = sample_trajectory(4, 3, 2, 4);
    bad.actions.pop();
    let e = send_trajectory(&publisher, &bad, 1).unwrap_err();
    assert!(matches!(e, WireError::Unsendable { .. }), "{e}");
}

#[test]
fn corrupt_trajectory_samples_are_errors_not_panics() {
    let traj = sample_trajectory(6, 4, 3, 5);
    let good_header = traj_header(&traj, 2).unwrap();
    let mut payload = vec![0.0f32; traj_payload_len(6, 4, 3)];
    payload[..traj.observations.len()].copy_from_slice(&traj.observations);
    assert!(read_trajectory(&good_header, &payload).is_ok());

    let cases: Vec<(&str, TrajHeader, usize)> = vec![
        (
            "mode",
            TrajHeader {
                mode: 2,
                ..good_header
            },
            payload.len(),
        ),
        (
            "flag",
            TrajHeader {
                terminated: 3,
                ..good_header
            },
            payload.len(),
        ),
        (
            "flag",
            TrajHeader {
                diverged: 9,
                ..good_header
            },
            payload.len(),
        ),
        (
            "diverged with",
            TrajHeader {
                diverged: 1,
                ..good_header
            },
            payload.len(),
        ),
        (
            "diverged with",
            TrajHeader {
                diverged: 1,
                steps: 0,
                terminated: 0,
                ..good_header
            },
            payload.len(),
        ),
        ("values for", good_header, payload.len() - 1),
        (
            "values for",
            TrajHeader {
                steps: 7,
                ..good_header
            },
            payload.len(),
        ),
        (
            "obs_dim 0",
            TrajHeader {
                obs_dim: 0,
                ..good_header
            },
            payload.len(),
        ),
        (
            "values for",
            TrajHeader {
                steps: u32::MAX,
                obs_dim: u32::MAX,
                act_dim: u32::MAX,
                ..good_header
            },
            payload.len(),
        ),
    ];
    for (want, h, len) in cases {
        let e = read_trajectory(&h, &payload[..len]).unwrap_err();
        assert!(
            matches!(
                e,
                WireError::Corrupt {
                    what: "trajectory",
                    ..
                }
            ),
            "{e}"
        );
        assert!(e.to_string().contains(want), "{want:?} not in {e}");
    }
    let mut bad_goal = payload.clone();
    *bad_goal.last_mut().unwrap() = 0.5;
    let e = read_trajectory(&good_header, &bad_goal).unwrap_err();
    assert!(e.to_string().contains("goal flag 5 is 0.5"), "{e}");
}

fn test_policy(seed: u64) -> GaussianPolicy {
    let mut rng = Pcg64::seed_from_u64(seed);
    let mut p = GaussianPolicy::new(39, 28, &[32, 32], -0.5, &mut rng);
    let v = |n: usize, rng: &mut Pcg64| {
        (0..n)
            .map(|_| rng.random_range(0.1..2.0))
            .collect::<Vec<f64>>()
    };
    let (a, b, c, d) = (
        v(39, &mut rng),
        v(39, &mut rng),
        v(28, &mut rng),
        v(28, &mut rng),
    );
    p.set_transforms(&a, &b, &c, &d).unwrap();
    let mut log_std = v(28, &mut rng);
    log_std[0] = -7.0; // clamped at min_log_std by the policy itself
    p.set_log_std(&log_std);
    p
}

fn assert_same_policy(a: &GaussianPolicy, b: &GaussianPolicy) {
    let bits64 = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(a.layer_sizes(), b.layer_sizes());
    assert_eq!(a.layout().activation(), b.layout().activation());
    assert_eq!(a.min_log_std().to_bits(), b.min_log_std().to_bits());
    assert_eq!(bits64(a.params()), bits64(b.params()));
    assert_eq!(bits64(a.in_shift()), bits64(b.in_shift()));
    assert_eq!(bits64(a.in_scale()), bits64(b.in_scale()));
    assert_eq!(bits64(a.out_shift()), bits64(b.out_shift()));
    assert_eq!(bits64(a.out_scale()), bits64(b.out_scale()));
    let obs: Vec<f64> = (0..a.obs_dim()).map(|i| (i as f64 * 0.37).sin()).collect();
    let (mut ma, mut mb) = (vec![0.0; a.act_dim()], vec![0.0; b.act_dim()]);
    a.mean(&obs, &mut ma);
    b.mean(&obs, &mut mb);
    assert_eq!(bits64(&ma), bits64(&mb));
}

#[test]
fn policies_round_trip_bit_for_bit_and_late_subscribers_get_the_history() {
    let node = local_node();
    let ch = fresh_run().policy(&node).unwrap();
    let policy = test_policy(11);
    let publisher = ch.publisher(policy_payload_len(&policy)).unwrap();
    assert_eq!(send_policy(&publisher, &policy, 41).unwrap(), 0);
    // relu networks too (built through the JSON form, the only way to make one)
    let mut json = policy.to_json();
    json.nonlinearity = "relu".into();
    let relu = GaussianPolicy::from_json(&json).unwrap();
    assert_eq!(send_policy(&publisher, &relu, 42).unwrap(), 0);

    // a late joiner: history arrives with update_connections (notes §6), the latest only
    let subscriber = ch.subscriber().unwrap();
    publisher.update_connections().unwrap();
    let s = subscriber
        .receive()
        .unwrap()
        .expect("history delivers the latest policy");
    assert_eq!(s.user_header().version, 42);
    assert_eq!(s.user_header().activation, ACTIVATION_RELU);
    assert_same_policy(&read_policy(s.user_header(), s.payload()).unwrap(), &relu);
    drop(s);
    assert!(subscriber.receive().unwrap().is_none());

    send_policy(&publisher, &policy, 43).unwrap();
    let s = subscriber.receive().unwrap().unwrap();
    let h = *s.user_header();
    assert_eq!(
        (h.version, h.n_layers, &h.layer_sizes[..5], h.n_params),
        (43, 4, &[39, 32, 32, 28, 0][..], policy.num_params() as u32)
    );
    assert_eq!(h.min_log_std, -3.0);
    assert_same_policy(&read_policy(&h, s.payload()).unwrap(), &policy);
    // a policy too large for the publisher's segment is refused at the loan
    let mut rng = Pcg64::seed_from_u64(1);
    let wide = GaussianPolicy::new(39, 28, &[64, 64], 0.0, &mut rng);
    assert!(matches!(
        send_policy(&publisher, &wide, 44),
        Err(WireError::Transfer { op: "loan", .. })
    ));
}

#[test]
fn corrupt_policy_samples_are_errors_not_panics() {
    let policy = test_policy(12);
    let good = policy_header(&policy, 3).unwrap();
    let mut payload = policy.params().to_vec();
    for part in [
        policy.in_shift(),
        policy.in_scale(),
        policy.out_shift(),
        policy.out_scale(),
    ] {
        payload.extend_from_slice(part);
    }
    assert_same_policy(&read_policy(&good, &payload).unwrap(), &policy);

    let with_sizes = |sizes: &[u32]| {
        let mut h = good;
        h.layer_sizes = [0; MAX_POLICY_LAYERS];
        h.layer_sizes[..sizes.len()].copy_from_slice(sizes);
        h
    };
    let cases: Vec<(&str, PolicyHeader, Vec<f64>)> = vec![
        (
            "layers",
            PolicyHeader {
                n_layers: 0,
                ..good
            },
            payload.clone(),
        ),
        (
            "layers",
            PolicyHeader {
                n_layers: 1,
                ..good
            },
            payload.clone(),
        ),
        (
            "layers",
            PolicyHeader {
                n_layers: 9,
                ..good
            },
            payload.clone(),
        ),
        ("layer sizes", with_sizes(&[39, 0, 32, 28]), payload.clone()),
        (
            "layer sizes",
            with_sizes(&[39, 32, 32, 28, 5]),
            payload.clone(),
        ),
        (
            "n_params",
            PolicyHeader {
                n_params: good.n_params + 1,
                ..good
            },
            payload.clone(),
        ),
        (
            "n_params",
            with_sizes(&[u32::MAX, u32::MAX, u32::MAX, 28]),
            payload.clone(),
        ),
        ("values for", good, payload[1..].to_vec()),
        (
            "activation code 7",
            PolicyHeader {
                activation: 7,
                ..good
            },
            payload.clone(),
        ),
        ("is NaN", good, {
            let mut p = payload.clone();
            p[10] = f64::NAN;
            p
        }),
        ("below min_log_std", good, {
            let mut p = payload.clone();
            p[policy.num_net_params()] = -9.0;
            p
        }),
        (
            "min_log_std",
            PolicyHeader {
                min_log_std: f64::INFINITY,
                ..good
            },
            payload.clone(),
        ),
    ];
    for (want, h, p) in cases {
        let e = read_policy(&h, &p).unwrap_err();
        assert!(
            matches!(e, WireError::Corrupt { what: "policy", .. }),
            "{e}"
        );
        assert!(e.to_string().contains(want), "{want:?} not in {e}");
    }
}

#[test]
fn messages_round_trip_and_bad_bytes_are_errors() {
    let node = local_node();
    let run = fresh_run();
    let requests = run.requests(&node).unwrap();
    let (tx, rx) = (
        requests.publisher().unwrap(),
        requests.subscriber().unwrap(),
    );
    let msgs = [
        ActorMsg::Hello {
            actor: 3,
            pid: 1234,
            protocol: PROTOCOL_VERSION,
            task: "door".into(),
            env: "fingers=\"10011\"".into(),
        },
        ActorMsg::Want { actor: 3, n: 4 },
        ActorMsg::Bye { actor: 3 },
    ];
    for m in &msgs {
        assert_eq!(tx.send(m).unwrap(), 1);
    }
    for m in &msgs {
        let (h, got) = rx.receive_with_header().unwrap().unwrap();
        assert!(h.sent_ns > 0);
        assert_eq!(&got, m);
    }
    assert!(rx.receive().unwrap().is_none());

    let work = run.work(&node).unwrap();
    let (tx, rx) = (work.publisher().unwrap(), work.subscriber().unwrap());
    let items: Vec<WorkItem> = (0..190)
        .map(|j| WorkItem {
            iteration: u32::MAX,
            episode: j,
            seed: u64::MAX - j as u64,
            mode: Mode::Train,
        })
        .collect();
    let assign = Assign {
        actor: 9,
        policy_version: 5,
        items,
    };
    tx.send(&assign).unwrap();
    assert_eq!(rx.receive().unwrap().unwrap(), assign);
    let too_many = Assign {
        items: [assign.items.clone(), assign.items.clone()].concat(),
        ..assign
    };
    assert!(matches!(
        tx.send(&too_many),
        Err(WireError::Unsendable {
            what: "message",
            ..
        })
    ));

    let control = run.control(&node).unwrap();
    let (tx, rx) = (control.publisher().unwrap(), control.subscriber().unwrap());
    tx.send(&Control::Stop).unwrap();
    assert_eq!(rx.receive().unwrap(), Some(Control::Stop));
    tx.send(&Control::Iteration { k: 7, n: 200 }).unwrap();
    assert_eq!(
        rx.receive().unwrap(),
        Some(Control::Iteration { k: 7, n: 200 })
    );
    // appended last: Stop keeps the encoding of protocol 1's only variant
    assert_eq!(postcard::to_allocvec(&Control::Stop).unwrap(), vec![0]);

    assert!(decode::<ActorMsg>(&[0xff, 0xff]).is_err());
    let mut bytes = postcard::to_allocvec(&ActorMsg::Bye { actor: 1 }).unwrap();
    bytes.push(0);
    assert!(decode::<ActorMsg>(&bytes).unwrap_err().contains("trailing"));
}

#[test]
fn every_service_is_created_with_the_notes_qos_and_both_attributes() {
    let node = local_node();
    let run = fresh_run();
    let traj = run.trajectories(&node).unwrap();
    let sc = traj.data().static_config();
    assert!(
        sc.max_publishers() >= MAX_ACTORS && sc.max_nodes() >= MAX_ACTORS + 2,
        "{sc:?}"
    );
    assert!(!sc.has_safe_overflow());
    assert_eq!(
        traj.event().static_config().notifier_dead_event(),
        Some(EventId::new(DEAD_NOTIFIER_EVENT))
    );
    let policy = run.policy(&node).unwrap();
    let sc = policy.data().static_config();
    assert!(
        sc.has_safe_overflow() && sc.history_size() == 1 && sc.max_subscribers() >= MAX_ACTORS,
        "{sc:?}"
    );
    let work = run.work(&node).unwrap();
    assert!(work.channel().data().static_config().max_subscribers() >= MAX_ACTORS);
    for attrs in [
        traj.data().attributes(),
        traj.event().attributes(),
        policy.data().attributes(),
    ] {
        let get = |k: &str| {
            attrs
                .key_value(&AttributeKey::try_from(k).unwrap(), 0)
                .map(|v| v.to_string())
        };
        assert_eq!(get(ATTR_PROTOCOL), Some(PROTOCOL_VERSION.to_string()));
        assert_eq!(get(ATTR_RUN), Some(run.id().to_string()));
    }
    assert_eq!(traj.name(), format!("soil/{}/trajectories", run.id()));
    assert_eq!(
        run.event_name(ServiceKind::Metrics),
        format!("soil/{}/metrics/ev", run.id())
    );
    // the other processes' view: a second node opens the same services
    let other = super::node::<L>("soil-unit-other").unwrap();
    assert!(run.trajectories(&other).is_ok() && run.policy(&other).is_ok());
}

#[test]
fn another_protocol_version_or_run_is_refused_with_a_clear_error() {
    let node = local_node();
    let run = fresh_run();
    let _policy = run.policy(&node).unwrap();
    let other = super::node::<L>("soil-unit-v2").unwrap();
    let e = run
        .clone()
        .with_protocol(PROTOCOL_VERSION + 1)
        .policy(&other)
        .err()
        .expect("refused");
    let service = format!("soil/{}/policy", run.id());
    assert_eq!(
        e,
        WireError::ProtocolMismatch {
            service: service.clone(),
            expected: PROTOCOL_VERSION + 1,
            found: PROTOCOL_VERSION.to_string()
        }
    );
    let text = e.to_string();
    assert!(
        text.contains(&service)
            && text.contains(&format!("protocol {PROTOCOL_VERSION}"))
            && text.contains(&format!("protocol {}", PROTOCOL_VERSION + 1)),
        "{text}"
    );

    // a doorbell created by version 1 refuses this version too
    let ev = run.event_name(ServiceKind::Control);
    let key = |k: &str| AttributeKey::try_from(k).unwrap();
    let val = |v: &str| AttributeValue::try_from(v).unwrap();
    let v1 = AttributeSpecifier::new()
        .define(&key(ATTR_PROTOCOL), &val("1"))
        .unwrap()
        .define(&key(ATTR_RUN), &val(run.id()))
        .unwrap();
    let _ev = node
        .service_builder(&ServiceName::new(&ev).unwrap())
        .event()
        .max_notifiers(MAX_NODES)
        .max_listeners(MAX_NODES)
        .max_nodes(MAX_NODES)
        .notifier_dead_event(EventId::new(DEAD_NOTIFIER_EVENT))
        .create_with_attributes(&v1)
        .unwrap();
    let e = run.clone().control(&other).err().expect("refused");
    assert!(
        matches!(&e, WireError::ProtocolMismatch { service, expected: PROTOCOL_VERSION, found } if *service == ev && found == "1"),
        "{e}"
    );

    // a service of another run under this name, and one without attributes
    let foreign = AttributeSpecifier::new()
        .define(&key(ATTR_PROTOCOL), &val(&PROTOCOL_VERSION.to_string()))
        .unwrap()
        .define(&key(ATTR_RUN), &val("someone-else"))
        .unwrap();
    let work = run.service_name(ServiceKind::Work);
    let _w = node
        .service_builder(&ServiceName::new(&work).unwrap())
        .publish_subscribe::<[u8]>()
        .user_header::<MsgHeader>()
        .create_with_attributes(&foreign)
        .unwrap();
    let e = run.work(&other).err().expect("refused");
    assert_eq!(
        e,
        WireError::RunMismatch {
            service: work,
            expected: run.id().into(),
            found: "someone-else".into()
        }
    );
    let labels = run.service_name(ServiceKind::Labels);
    let _l = node
        .service_builder(&ServiceName::new(&labels).unwrap())
        .publish_subscribe::<[f64]>()
        .user_header::<LabelsHeader>()
        .create()
        .unwrap();
    let e = run.labels(&other).err().expect("refused");
    assert!(
        matches!(&e, WireError::ProtocolMismatch { found, .. } if found.contains("no soil.protocol")),
        "{e}"
    );

    // and a service of the right version with the wrong types names the cause
    let metrics = run.service_name(ServiceKind::Metrics);
    let _m = node
        .service_builder(&ServiceName::new(&metrics).unwrap())
        .publish_subscribe::<[u32]>()
        .user_header::<MsgHeader>()
        .create_with_attributes(&v1)
        .unwrap();
    let e = run.metrics::<L, u32>(&other).err().expect("refused");
    assert!(e.to_string().contains("payload or header types"), "{e}");
}

#[test]
fn run_ids_are_checked() {
    for bad in ["", "a/b", "run id", "é", &"x".repeat(MAX_RUN_ID_LEN + 1)] {
        assert!(
            matches!(Run::new(bad), Err(WireError::InvalidRun { .. })),
            "{bad:?}"
        );
    }
    assert_eq!(
        Run::new("door-seed_3.a").unwrap().protocol(),
        PROTOCOL_VERSION
    );
}

#[test]
fn labels_round_trip_and_bad_lengths_are_errors() {
    let node = local_node();
    let run = fresh_run();
    let ch = run.labels(&node).unwrap();
    let (tx, rx) = (ch.publisher(6).unwrap(), ch.subscriber().unwrap());
    let h = LabelsHeader {
        inv_loss_train: 0.5,
        inv_err_new: f64::NAN,
        buffer_size: 99,
        iteration: 3,
        pairs: 3,
        act_dim: 2,
        ..LabelsHeader::default()
    };
    let actions = [0.1, -0.2, 0.3, 1e-300, -1.0, 5.0];
    assert_eq!(send_labels(&tx, h, &actions).unwrap(), 1);
    let s = rx.receive().unwrap().unwrap();
    let got = *s.user_header();
    assert!(got.sent_ns > 0);
    assert_eq!(
        (
            got.iteration,
            got.pairs,
            got.buffer_size,
            got.inv_loss_train
        ),
        (3, 3, 99, 0.5)
    );
    assert!(got.inv_err_new.is_nan());
    assert_eq!(read_labels(&got, s.payload()).unwrap(), actions);
    assert!(matches!(
        read_labels(&got, &actions[..4]),
        Err(WireError::Corrupt { .. })
    ));
    assert!(matches!(
        read_labels(&got, &[f64::NAN; 6]),
        Err(WireError::Corrupt { .. })
    ));
    assert!(matches!(
        send_labels(&tx, h, &actions[..5]),
        Err(WireError::Unsendable { .. })
    ));
}

mod frames {
    use crate::wire::frame::{decode, encode, Frame, FrameError, Welcome};
    use crate::wire::{ActorMsg, Assign, Control, PolicyHeader, TrajHeader, PROTOCOL_VERSION};
    use crate::{Mode, WorkItem};

    fn samples() -> Vec<Frame> {
        let mut ph = PolicyHeader {
            min_log_std: -3.0,
            sent_ns: 7,
            version: 12,
            n_layers: 3,
            n_params: 5,
            activation: 1,
            ..Default::default()
        };
        ph.layer_sizes[..3].copy_from_slice(&[4, 8, 2]);
        let th = TrajHeader {
            seed: u64::MAX - 3,
            iteration: 4,
            episode: 9,
            policy_version: 4,
            actor: 1001,
            obs_dim: 2,
            act_dim: 1,
            steps: 1,
            mode: 1,
            ..Default::default()
        };
        vec![
            Frame::Policy {
                header: ph,
                payload: vec![0.5, -1.25, f64::MIN_POSITIVE, 3.0e300, -0.0],
            },
            Frame::Trajectory {
                header: th,
                payload: vec![1.0, 2.0, 3.0, 4.0, 0.5, -1.0, 1.0],
            },
            Frame::Request(ActorMsg::Hello {
                actor: 1000,
                pid: 42,
                protocol: PROTOCOL_VERSION,
                task: "door".into(),
                env: "env.fingers=10011".into(),
            }),
            Frame::Work(Assign {
                actor: 1000,
                policy_version: 3,
                items: vec![WorkItem {
                    iteration: 3,
                    episode: 17,
                    seed: 99,
                    mode: Mode::Train,
                }],
            }),
            Frame::Control(Control::Iteration { k: 2, n: 200 }),
            Frame::LearnerEpoch(5),
            Frame::Join {
                actors: 2,
                first_actor: Some(1064),
                session: "a1b2".into(),
            },
            Frame::Welcome(Welcome {
                task: "relocate".into(),
                env: vec!["env.object=box".into()],
                first_actor: 1064,
            }),
            Frame::Refused("no".into()),
        ]
    }

    #[test]
    fn every_frame_round_trips_bit_for_bit() {
        for f in samples() {
            let bytes = encode("run-1", "hostB", &f);
            let e = decode(&bytes, Some("run-1")).unwrap_or_else(|e| panic!("{}: {e}", f.kind()));
            assert_eq!(e.run, "run-1");
            assert_eq!(e.host, "hostB");
            // PartialEq on f64 would pass -0.0 == 0.0: compare the bytes again
            assert_eq!(encode(&e.run, &e.host, &e.frame), bytes, "{}", f.kind());
            assert_eq!(e.frame, f);
        }
    }

    #[test]
    fn another_run_another_protocol_and_garbage_are_refused_by_name() {
        let bytes = encode("run-1", "hostB", &Frame::LearnerEpoch(1));
        match decode(&bytes, Some("run-2")) {
            Err(FrameError::Run {
                expected,
                found,
                host,
            }) => assert_eq!((&*expected, &*found, &*host), ("run-2", "run-1", "hostB")),
            other => panic!("{other:?}"),
        }
        let mut old = bytes.clone();
        old[4..8].copy_from_slice(&(PROTOCOL_VERSION + 1).to_le_bytes());
        let e = decode(&old, Some("run-1")).unwrap_err();
        assert_eq!(
            e,
            FrameError::Protocol {
                expected: PROTOCOL_VERSION,
                found: PROTOCOL_VERSION + 1
            }
        );
        assert!(e
            .to_string()
            .contains(&format!("protocol {PROTOCOL_VERSION}")));
        assert_eq!(decode(b"GET / HTTP", None), Err(FrameError::NotSoil(10)));
        let mut cut = encode("run-1", "h", &samples()[1]);
        cut.truncate(cut.len() - 3);
        assert!(matches!(decode(&cut, None), Err(FrameError::Corrupt(_))));
        let mut long = bytes;
        long.push(0);
        assert!(
            matches!(decode(&long, None), Err(FrameError::Corrupt(m)) if m.contains("trailing"))
        );
    }
}

/// The reaper's liveness check: a running process is running; one that exited is gone even
/// while its parent has not waited for it (a zombie), as is a pid no process has.
#[test]
fn process_running_tells_live_processes_from_exited_ones() {
    assert!(process_running(std::process::id()));
    let mut sleeper = std::process::Command::new("sleep")
        .arg("30")
        .spawn()
        .unwrap();
    assert!(process_running(sleeper.id()));
    let mut quick = std::process::Command::new("true").spawn().unwrap();
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
    while process_running(quick.id()) {
        assert!(
            std::time::Instant::now() < deadline,
            "`true` still running after 10 s"
        );
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    // Exited, not yet waited for: the zombie is still in /proc.
    assert!(std::path::Path::new(&format!("/proc/{}", quick.id())).exists());
    quick.wait().unwrap();
    assert!(!process_running(quick.id()));
    assert!(!process_running(u32::MAX));
    sleeper.kill().unwrap();
    sleeper.wait().unwrap();
    assert!(!process_running(sleeper.id()));
}

/// The reaper's pace: at most once a second, and slow looks spaced out so that they take at
/// most REAP_SHARE of a core, but never more than REAP_AT_LEAST_EVERY apart.
#[test]
fn reaper_spaces_slow_looks_out_within_its_bounds() {
    use std::time::Duration;
    assert_eq!(Reaper::pause_after(Duration::ZERO), REAP_EVERY);
    assert_eq!(Reaper::pause_after(Duration::from_micros(10)), REAP_EVERY);
    // 90 ms per look (~950 leftovers): 9 s, so 1 % of a core instead of 9 %.
    let p = Reaper::pause_after(Duration::from_millis(90));
    assert!((p.as_secs_f64() - 9.0).abs() < 1e-9, "{p:?}");
    assert_eq!(
        Reaper::pause_after(Duration::from_millis(280)),
        REAP_AT_LEAST_EVERY
    );
    assert_eq!(
        Reaper::pause_after(Duration::from_secs(5)),
        REAP_AT_LEAST_EVERY
    );
}

/// The first poll looks at once; the next within REAP_EVERY does not.
#[test]
fn reaper_looks_at_once_then_waits() {
    let mut r = Reaper::new();
    assert!(r.poll::<ipc::Service>().is_some());
    assert!(r.poll::<ipc::Service>().is_none());
}

/// Which files keep a dead node's directory from going: port tags, and service tags of
/// services that are gone, when nothing else is there (the leftovers iceoryx2 0.10.0's own
/// cleanup fails on, docs/distributed.md); never details, a live service's tag or a stranger.
#[test]
fn only_tags_that_nothing_else_needs_count_as_blocking() {
    let root = std::env::temp_dir().join(format!("soil-tags-{}", std::process::id()));
    let services = root.join("services");
    std::fs::create_dir_all(&services).unwrap();
    std::fs::write(services.join("iox2_live.service"), b"").unwrap();
    let l = TagLayout {
        prefix: "iox2_".into(),
        port_tag: ".port_tag".into(),
        service_tag: ".service_tag".into(),
        services,
        service_config: ".service".into(),
    };
    let node = |name: &str, files: &[&str]| {
        let dir = root.join(name);
        std::fs::create_dir_all(&dir).unwrap();
        for f in files {
            std::fs::write(dir.join(f), b"").unwrap();
        }
        let mut got: Vec<String> = blocking_tags(&dir, &l)
            .iter()
            .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
            .collect();
        got.sort();
        got
    };
    assert_eq!(node("a", &["iox2_1.port_tag"]), ["iox2_1.port_tag"]);
    assert_eq!(
        node("b", &["iox2_2.port_tag", "iox2_gone.service_tag"]),
        ["iox2_2.port_tag", "iox2_gone.service_tag"]
    );
    assert_eq!(
        node("c", &["iox2_gone.service_tag"]),
        ["iox2_gone.service_tag"]
    );
    // the node's details: iceoryx2 has not got that far, so it is not ours to finish
    assert!(node("d", &["iox2_3.port_tag", "iox2_node.details"]).is_empty());
    // a tag of a service that still exists: the service still lists the node
    assert!(node("e", &["iox2_4.port_tag", "iox2_live.service_tag"]).is_empty());
    // anything else, another domain's prefix, a directory, or nothing at all
    assert!(node("f", &["iox2_5.port_tag", "notes.txt"]).is_empty());
    assert!(node("g", &["soil_x_6.port_tag"]).is_empty());
    std::fs::create_dir_all(root.join("h").join("iox2_7.port_tag")).unwrap();
    assert!(node("h", &[]).is_empty());
    assert!(node("i", &[]).is_empty());
    assert!(blocking_tags(&root.join("missing"), &l).is_empty());
    std::fs::remove_dir_all(&root).unwrap();
}
