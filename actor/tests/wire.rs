//! The real `soil-actor` binary against a learner played by this test process over iceoryx2
//! shared memory: the trajectories it publishes are bit for bit what `rollout` gives in
//! process, a diverged episode comes back as a flagged header, it stops cleanly (status 0,
//! nothing of its node left) on `Control::Stop` and on SIGTERM, it finds a learner that starts
//! after it, and a process of another protocol version is refused with a clear error.
//! Each test uses its own run id, so the tests (and any other iceoryx2 user) cannot meet.

use rand::SeedableRng;
use rand_pcg::Pcg64;
use soil_actor::rollout::{rollout, RolloutError, Scratch};
use soil_actor::{assets, Env, TaskId};
use soil_nn::GaussianPolicy;
use soil_protocol::seeds::{derive, Purpose};
use soil_protocol::wire::iceoryx2::node::{Node, NodeState, NodeView};
use soil_protocol::wire::iceoryx2::port::listener::Listener;
use soil_protocol::wire::iceoryx2::port::notifier::Notifier;
use soil_protocol::wire::iceoryx2::port::publisher::Publisher;
use soil_protocol::wire::iceoryx2::port::subscriber::Subscriber;
use soil_protocol::wire::iceoryx2::port::update_connections::UpdateConnections;
use soil_protocol::wire::iceoryx2::prelude::{CallbackProgression, PortFactory};
use soil_protocol::wire::iceoryx2::service::{ipc, Service};
use soil_protocol::wire::{
    self, ActorMsg, Assign, Control, Episode, MsgChannel, MsgPublisher, MsgSubscriber,
    PolicyChannel, PolicyHeader, Run, TrajChannel, TrajHeader, WireError, PROTOCOL_VERSION,
};
use soil_protocol::{Mode, Trajectory, WorkItem};
use std::collections::VecDeque;
use std::path::PathBuf;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

type Ipc = ipc::Service;

const TASK: TaskId = TaskId::Door;
/// Generous: the test machine may be busy with training runs.
const EPISODE_TIMEOUT: Duration = Duration::from_secs(180);
const EXIT_TIMEOUT: Duration = Duration::from_secs(30);

fn unique_run(tag: &str) -> Run {
    Run::new(&format!(
        "wiretest-{tag}-{}-{}",
        std::process::id(),
        wire::now_ns() % 1_000_000_000
    ))
    .unwrap()
}

fn assets_dir() -> PathBuf {
    let dir = assets::default_dir();
    assert!(
        dir.join(TASK.xml_file()).is_file(),
        "ADROIT assets missing at {} (run assets/fetch.sh)",
        dir.display()
    );
    dir
}

// ------------------------------------------------------------------ the actor process

/// A `soil-actor` child; killed (and reaped) when dropped while still running, so a failing
/// test leaves no process behind.
struct Actor {
    child: Child,
    log: tempfile::NamedTempFile,
    status: Option<ExitStatus>,
}

impl Actor {
    fn spawn(run: &Run, envs: usize, id: u32, extra: &[&str]) -> Actor {
        let log = tempfile::NamedTempFile::new().unwrap();
        let child = Command::new(env!("CARGO_BIN_EXE_soil-actor"))
            .args([
                "--run",
                run.id(),
                "--task",
                TASK.name(),
                "--envs",
                &envs.to_string(),
                "--actor-id",
                &id.to_string(),
            ])
            .arg("--assets")
            .arg(assets_dir())
            .args(extra)
            .env("RUST_LOG", "debug")
            .stdin(Stdio::null())
            .stdout(log.reopen().unwrap())
            .stderr(log.reopen().unwrap())
            .spawn()
            .expect("spawning soil-actor");
        Actor {
            child,
            log,
            status: None,
        }
    }

    fn pid(&self) -> u32 {
        self.child.id()
    }

    fn log(&self) -> String {
        std::fs::read_to_string(self.log.path()).unwrap_or_default()
    }

    fn exited(&mut self) -> Option<ExitStatus> {
        if self.status.is_none() {
            self.status = self.child.try_wait().expect("polling the actor");
        }
        self.status
    }

    fn wait_exit(&mut self, timeout: Duration) -> ExitStatus {
        let start = Instant::now();
        loop {
            if let Some(s) = self.exited() {
                return s;
            }
            if start.elapsed() > timeout {
                panic!(
                    "soil-actor did not exit within {timeout:?}; its log:\n{}",
                    self.log()
                );
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    fn terminate(&self) {
        let ok = Command::new("kill")
            .args(["-TERM", &self.pid().to_string()])
            .status()
            .expect("running kill");
        assert!(ok.success(), "kill -TERM {} failed", self.pid());
    }
}

impl Drop for Actor {
    /// Kills a child still running (a failed test) and removes what its node left behind
    /// (notes §13: tests that kill processes end with a clean-up pass).
    fn drop(&mut self) {
        if self.exited().is_none() {
            let _ = self.child.kill();
            let _ = self.child.wait();
            let pid = self.pid();
            let _ = Node::<Ipc>::list(wire::config(), |state| {
                if let NodeState::Dead(view) = state {
                    if view
                        .details()
                        .as_ref()
                        .is_some_and(|d| d.process_id().value() as u32 == pid)
                    {
                        let _ = view.try_remove_stale_resources();
                    }
                }
                CallbackProgression::Continue
            });
        }
    }
}

// ------------------------------------------------------------------ the learner's side

/// The learner's ports and what it has seen. Fields drop in order: ports, services, node.
struct Learner {
    policy_pub: Publisher<Ipc, [f64], PolicyHeader>,
    policy_ev: Notifier<Ipc>,
    req_sub: MsgSubscriber<Ipc, ActorMsg>,
    req_ev: Listener<Ipc>,
    work_pub: MsgPublisher<Ipc, Assign>,
    work_ev: Notifier<Ipc>,
    traj_sub: Subscriber<Ipc, [f32], TrajHeader>,
    traj_ev: Listener<Ipc>,
    control_pub: MsgPublisher<Ipc, Control>,
    control_ev: Notifier<Ipc>,
    policy: PolicyChannel<Ipc>,
    _requests: MsgChannel<Ipc, ActorMsg>,
    _work: MsgChannel<Ipc, Assign>,
    _trajectories: TrajChannel<Ipc>,
    _control: MsgChannel<Ipc, Control>,
    _node: Node<Ipc>,

    policy_subscribers: usize,
    /// Items to hand out on Want, with the policy version to run them with.
    queue: VecDeque<(u32, WorkItem)>,
    demand: u32,
    hellos: Vec<ActorMsg>,
    byes: Vec<u32>,
    received: Vec<(TrajHeader, Episode)>,
    traj_rings: u64,
}

impl Learner {
    fn new(run: &Run, policy_len: usize) -> Learner {
        let node = wire::node::<Ipc>("soil-test-learner").unwrap();
        let policy = run.policy(&node).unwrap();
        let requests = run.requests(&node).unwrap();
        let work = run.work(&node).unwrap();
        let trajectories = run.trajectories(&node).unwrap();
        let control = run.control(&node).unwrap();
        Learner {
            policy_pub: policy.publisher(policy_len).unwrap(),
            policy_ev: policy.notifier().unwrap(),
            req_sub: requests.subscriber().unwrap(),
            req_ev: requests.listener().unwrap(),
            work_pub: work.publisher().unwrap(),
            work_ev: work.notifier().unwrap(),
            traj_sub: trajectories.subscriber().unwrap(),
            traj_ev: trajectories.listener().unwrap(),
            control_pub: control.publisher().unwrap(),
            control_ev: control.notifier().unwrap(),
            policy,
            _requests: requests,
            _work: work,
            _trajectories: trajectories,
            _control: control,
            _node: node,
            policy_subscribers: 0,
            queue: VecDeque::new(),
            demand: 0,
            hellos: vec![],
            byes: vec![],
            received: vec![],
            traj_rings: 0,
        }
    }

    fn publish_policy(&self, policy: &GaussianPolicy, version: u32) {
        wire::send_policy(&self.policy_pub, policy, version).unwrap();
        self.policy_ev.notify().unwrap();
    }

    fn stop_all(&self) {
        self.control_pub.send(&Control::Stop).unwrap();
        self.control_ev.notify().unwrap();
    }

    /// One round of the learner loop: sleep on the trajectories doorbell (at most 50 ms),
    /// deliver the policy history to new subscribers, answer requests, collect trajectories.
    fn poll(&mut self) {
        self.traj_rings += self
            .traj_ev
            .timed_wait(|_| {}, Duration::from_millis(50))
            .unwrap();
        self.req_ev.try_wait(|_| {}).unwrap();
        let subs = self.policy.data().dynamic_config().number_of_subscribers();
        if subs != self.policy_subscribers {
            self.policy_pub.update_connections().unwrap();
            self.policy_subscribers = subs;
        }
        while let Some(msg) = self.req_sub.receive().unwrap() {
            match msg {
                ActorMsg::Hello { .. } => {
                    self.demand = 0;
                    self.hellos.push(msg);
                }
                ActorMsg::Want { n, .. } => self.demand += n,
                ActorMsg::Bye { actor } => self.byes.push(actor),
            }
        }
        while self.demand > 0 && !self.queue.is_empty() {
            let version = self.queue[0].0;
            let mut items = vec![];
            while items.len() < self.demand as usize
                && self.queue.front().is_some_and(|(v, _)| *v == version)
            {
                items.push(self.queue.pop_front().unwrap().1);
            }
            self.demand -= items.len() as u32;
            let actor = match self.hellos.last() {
                Some(ActorMsg::Hello { actor, .. }) => *actor,
                _ => panic!("Want before Hello"),
            };
            self.work_pub
                .send(&Assign {
                    actor,
                    policy_version: version,
                    items,
                })
                .unwrap();
            self.work_ev.notify().unwrap();
        }
        while let Some(sample) = self.traj_sub.receive().unwrap() {
            let header = *sample.user_header();
            let episode = wire::read_trajectory(&header, sample.payload()).unwrap();
            self.received.push((header, episode));
        }
    }

    /// Polls until `done`, failing with the actor's log if it exits or time runs out.
    fn until(
        &mut self,
        actor: &mut Actor,
        what: &str,
        timeout: Duration,
        done: impl Fn(&Learner) -> bool,
    ) {
        let start = Instant::now();
        while !done(self) {
            self.poll();
            if let Some(status) = actor.exited() {
                self.poll();
                if done(self) {
                    return;
                }
                panic!(
                    "soil-actor exited ({status}) while the learner waited for {what}; its log:\n{}",
                    actor.log()
                );
            }
            if start.elapsed() > timeout {
                panic!(
                    "no {what} within {timeout:?}: {} hellos, {} episodes received, demand {}, {} queued; actor log:\n{}",
                    self.hellos.len(),
                    self.received.len(),
                    self.demand,
                    self.queue.len(),
                    actor.log()
                );
            }
        }
    }
}

// ------------------------------------------------------------------ checks

fn bits32(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

fn assert_bit_identical(got: &Trajectory, want: &Trajectory) {
    let j = got.item.episode;
    assert_eq!(got.item, want.item);
    assert_eq!(
        (got.policy_version, got.obs_dim, got.act_dim),
        (want.policy_version, want.obs_dim, want.act_dim),
        "episode {j}"
    );
    assert_eq!(got.len(), want.len(), "episode {j}: steps");
    assert_eq!(got.terminated, want.terminated, "episode {j}: terminated");
    assert!(
        bits32(&got.observations) == bits32(&want.observations),
        "episode {j}: observations differ"
    );
    assert!(
        bits32(&got.actions) == bits32(&want.actions),
        "episode {j}: actions differ"
    );
    assert!(
        bits32(&got.rewards) == bits32(&want.rewards),
        "episode {j}: rewards differ"
    );
    assert_eq!(
        got.goal_achieved, want.goal_achieved,
        "episode {j}: goal flags"
    );
}

/// Every node of process `pid` (alive or dead) in soil's iceoryx2 domain.
fn nodes_of(pid: u32) -> Vec<String> {
    let mut found = vec![];
    Node::<Ipc>::list(wire::config(), |state| {
        let (kind, details) = match &state {
            NodeState::Alive(v) => ("alive", v.details().clone()),
            NodeState::Dead(v) => ("dead", v.details().clone()),
            NodeState::Inaccessible(_) | NodeState::Undefined(_) => {
                return CallbackProgression::Continue
            }
        };
        if let Some(d) = details.filter(|d| d.process_id().value() as u32 == pid) {
            found.push(format!("{kind} {}", d.name()));
        }
        CallbackProgression::Continue
    })
    .unwrap();
    found
}

/// Every service of `run` still in the domain.
fn services_of(run: &Run) -> Vec<String> {
    let prefix = format!("soil/{}/", run.id());
    let mut found = vec![];
    Ipc::list(wire::config(), |s| {
        let name = s.static_details.name().to_string();
        if name.starts_with(&prefix) {
            found.push(name);
        }
        CallbackProgression::Continue
    })
    .unwrap();
    found
}

fn door_policy(seed: u64) -> GaussianPolicy {
    GaussianPolicy::new(
        TASK.obs_dim(),
        TASK.act_dim(),
        &[32, 32],
        0.0,
        &mut Pcg64::seed_from_u64(seed),
    )
}

/// `base` with two inputs sent to +∞ and −∞ (in_scale + 1e-8 = 0) and every first-layer unit
/// summing them with weight 1: NaN from the first layer on, so NaN actions, which MuJoCo flags
/// (BADCTRL) in the first step: a diverged episode, deterministically.
fn poisoned(base: &GaussianPolicy) -> GaussianPolicy {
    let sizes = base.layer_sizes().to_vec();
    let mut at = 0;
    let mut layers = vec![];
    for w in sizes.windows(2) {
        let (n_in, n_out) = (w[0], w[1]);
        let mut weight = base.params()[at..at + n_in * n_out].to_vec();
        at += n_in * n_out;
        let bias = base.params()[at..at + n_out].to_vec();
        at += n_out;
        if layers.is_empty() {
            for row in weight.chunks_mut(n_in) {
                row[0] = 1.0;
                row[1] = 1.0;
            }
        }
        layers.push((weight, bias));
    }
    let (mut in_shift, mut in_scale) = (base.in_shift().to_vec(), base.in_scale().to_vec());
    in_shift[0] = -1e9;
    in_shift[1] = 1e9;
    in_scale[0] = -1e-8;
    in_scale[1] = -1e-8;
    GaussianPolicy::from_parts(
        &sizes,
        layers,
        base.log_std().to_vec(),
        base.min_log_std(),
        in_shift,
        in_scale,
        base.out_shift().to_vec(),
        base.out_scale().to_vec(),
    )
    .unwrap()
}

fn item(k: u32, j: u32, mode: Mode) -> WorkItem {
    let purpose = if mode == Mode::Train {
        Purpose::Train
    } else {
        Purpose::Eval
    };
    WorkItem {
        iteration: k,
        episode: j,
        seed: derive(2024, purpose, k as u64, j as u64),
        mode,
    }
}

// ------------------------------------------------------------------ tests

#[test]
fn the_actor_process_returns_exactly_the_in_process_rollouts_and_stops_on_request() {
    let run = unique_run("main");
    let policy = door_policy(5);
    let mut learner = Learner::new(&run, wire::policy_payload_len(&policy));
    // published before the actor exists: it must get it from the history (late joiner)
    learner.publish_policy(&policy, 3);
    let items = [
        item(3, 0, Mode::Train),
        item(3, 1, Mode::Train),
        item(3, 2, Mode::Train),
        item(3, 0, Mode::Eval),
    ];
    learner.queue.extend(items.iter().map(|&it| (3, it)));

    let mut actor = Actor::spawn(&run, 2, 7, &[]);
    learner.until(&mut actor, "Hello", EPISODE_TIMEOUT, |l| {
        !l.hellos.is_empty()
    });
    assert_eq!(
        learner.hellos[0],
        ActorMsg::Hello {
            actor: 7,
            pid: actor.pid(),
            protocol: PROTOCOL_VERSION,
            task: "door".into(),
            env: String::new(),
        }
    );
    learner.until(&mut actor, "4 trajectories", EPISODE_TIMEOUT, |l| {
        l.received.len() >= 4
    });
    assert!(
        learner.traj_rings > 0,
        "trajectories arrived without a doorbell"
    );

    let mut env = Env::new(TASK, &assets_dir()).unwrap();
    let mut scratch = Scratch::default();
    for want_item in items {
        let (header, episode) = learner
            .received
            .iter()
            .find(|(_, e)| e.item() == want_item)
            .unwrap_or_else(|| panic!("no trajectory for {want_item:?}"));
        assert_eq!(
            (header.actor, header.policy_version, header.diverged),
            (7, 3, 0)
        );
        let Episode::Done(got) = episode else {
            panic!("{want_item:?} came back as {episode:?}")
        };
        let want = rollout(&mut env, &policy, 3, want_item, &mut scratch).unwrap();
        assert_eq!(got.len(), TASK.horizon());
        assert_bit_identical(got, &want);
    }

    // a policy update reaches the running actor; its NaN actions make a diverged episode
    let bad = poisoned(&policy);
    let bad_item = item(4, 0, Mode::Train);
    match rollout(&mut env, &bad, 4, bad_item, &mut scratch) {
        Err(RolloutError::Diverged { step: 0, .. }) => {}
        other => panic!("the poisoned policy should diverge at step 0 in process: {other:?}"),
    }
    learner.publish_policy(&bad, 4);
    learner.queue.push_back((4, bad_item));
    learner.until(&mut actor, "the diverged report", EPISODE_TIMEOUT, |l| {
        l.received.len() >= 5
    });
    let (header, episode) = &learner.received[4];
    assert_eq!((header.diverged, header.steps, header.actor), (1, 0, 7));
    assert_eq!(
        *episode,
        Episode::Diverged {
            item: bad_item,
            policy_version: 4,
            obs_dim: 39,
            act_dim: 28
        }
    );

    learner.stop_all();
    let status = actor.wait_exit(EXIT_TIMEOUT);
    assert!(
        status.success(),
        "soil-actor exited with {status} on Stop; its log:\n{}",
        actor.log()
    );
    learner.until(&mut actor, "Bye", EXIT_TIMEOUT, |l| l.byes == [7]);
    assert_eq!(
        nodes_of(actor.pid()),
        Vec::<String>::new(),
        "the actor's node outlived it"
    );
    let log = actor.log();
    assert!(
        log.contains("after 4 trajectories, 1 diverged episodes (0 unheard), 2 policies"),
        "{log}"
    );

    drop(learner);
    assert_eq!(
        services_of(&run),
        Vec::<String>::new(),
        "services of the run outlived every process"
    );
}

#[test]
fn the_actor_finds_a_late_and_a_restarted_learner_and_exits_cleanly_on_sigterm() {
    let run = unique_run("late");
    let mut actor = Actor::spawn(&run, 1, 11, &[]);
    let start = Instant::now();
    while !actor.log().contains("0 learner(s) listening") {
        if let Some(s) = actor.exited() {
            panic!(
                "soil-actor exited ({s}) before the learner started; its log:\n{}",
                actor.log()
            );
        }
        assert!(
            start.elapsed() < EPISODE_TIMEOUT,
            "soil-actor did not start; its log:\n{}",
            actor.log()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let policy = door_policy(6);
    let mut learner = Learner::new(&run, wire::policy_payload_len(&policy));
    learner.publish_policy(&policy, 1);
    let it = item(1, 5, Mode::Train);
    learner.queue.push_back((1, it));
    learner.until(&mut actor, "the trajectory", EPISODE_TIMEOUT, |l| {
        !l.received.is_empty()
    });
    assert!(
        actor.log().contains("a learner appeared"),
        "{}",
        actor.log()
    );
    let Episode::Done(got) = &learner.received[0].1 else {
        panic!("{:?}", learner.received[0])
    };
    let want = rollout(
        &mut Env::new(TASK, &assets_dir()).unwrap(),
        &policy,
        1,
        it,
        &mut Scratch::default(),
    )
    .unwrap();
    assert_bit_identical(got, &want);

    // the learner goes away and another one takes over: the actor says Hello to it too
    drop(learner);
    let mut learner = Learner::new(&run, wire::policy_payload_len(&policy));
    learner.publish_policy(&policy, 2);
    let it = item(2, 0, Mode::Eval);
    learner.queue.push_back((2, it));
    learner.until(
        &mut actor,
        "a trajectory for the new learner",
        EPISODE_TIMEOUT,
        |l| !l.received.is_empty(),
    );
    assert_eq!(learner.hellos.len(), 1);
    let Episode::Done(got) = &learner.received[0].1 else {
        panic!("{:?}", learner.received[0])
    };
    let want = rollout(
        &mut Env::new(TASK, &assets_dir()).unwrap(),
        &policy,
        2,
        it,
        &mut Scratch::default(),
    )
    .unwrap();
    assert_bit_identical(got, &want);

    actor.terminate();
    let status = actor.wait_exit(EXIT_TIMEOUT);
    assert!(
        status.success(),
        "soil-actor exited with {status} on SIGTERM; its log:\n{}",
        actor.log()
    );
    learner.until(&mut actor, "Bye", EXIT_TIMEOUT, |l| l.byes == [11]);
    assert_eq!(
        nodes_of(actor.pid()),
        Vec::<String>::new(),
        "the actor's node outlived it"
    );
    drop(learner);
    assert_eq!(services_of(&run), Vec::<String>::new());
}

#[test]
fn a_process_of_another_protocol_version_is_refused() {
    let run = unique_run("proto");
    let learner = Learner::new(&run, wire::policy_payload_len(&door_policy(1)));
    let service = run.service_name(wire::ServiceKind::Policy);

    // in process: a second node speaking version 2
    let node = wire::node::<Ipc>("soil-test-v2").unwrap();
    let err = run
        .clone()
        .with_protocol(PROTOCOL_VERSION + 1)
        .policy(&node)
        .err()
        .expect("refused");
    assert_eq!(
        err,
        WireError::ProtocolMismatch {
            service: service.clone(),
            expected: PROTOCOL_VERSION + 1,
            found: PROTOCOL_VERSION.to_string()
        }
    );
    drop(node);

    // the binary: it must fail with the same message, not hang or panic
    let mut actor = Actor::spawn(
        &run,
        1,
        21,
        &["--protocol", &(PROTOCOL_VERSION + 1).to_string()],
    );
    let status = actor.wait_exit(EXIT_TIMEOUT);
    let log = actor.log();
    assert_eq!(status.code(), Some(1), "{log}");
    assert!(
        log.contains(&format!("soil-actor: error: service {service}")),
        "{log}"
    );
    assert!(
        log.contains(&format!("protocol {PROTOCOL_VERSION}"))
            && log.contains(&format!("protocol {}", PROTOCOL_VERSION + 1)),
        "{log}"
    );
    assert!(!log.contains("panicked"), "{log}");
    assert_eq!(nodes_of(actor.pid()), Vec::<String>::new());
    drop(learner);
    assert_eq!(services_of(&run), Vec::<String>::new());
}
