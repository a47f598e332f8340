//! A worker host's side (`soil-bridge worker`, started by `soil actors --connect`): it joins
//! the learner host's hub, publishes the run's `policy`, `work` and `control` into this
//! host's own iceoryx2 services, and carries what the local actors publish on `requests`
//! and `trajectories` back. Local actors are the unchanged `soil-actor` processes.
//!
//! * **Joining**: a `Join` query to any hub (`soil/*/join`), so that a hub of another run or
//!   another protocol version answers with a refusal this side can show; the welcome names
//!   the task, the `env.*` keys and the actor ids to use. Until a hub answers, it keeps
//!   asking and says so every few seconds.
//! * **Dead local actors**: their node is dead in this host's iceoryx2 domain; the bridge
//!   says `Bye` for them upstream (as the learner does for its local actors).
//! * **The learner host going away**: logged; the actors keep waiting. When its hub is back
//!   (a resumed run), the bridge joins again and makes the actors announce themselves again
//!   by replacing its `requests` subscriber (actors announce on a new subscriber id).

use crate::link::{self, FrameSender, Keys, Side, Tls};
use crate::local::{self, skip_corrupt, zerr, HOUSEKEEPING};
use anyhow::{bail, Result};
use soil_protocol::wire::frame::{self, Frame, Welcome, WELCOME_LINE};
use soil_protocol::wire::iceoryx2::port::publisher::Publisher;
use soil_protocol::wire::iceoryx2::port::update_connections::UpdateConnections;
use soil_protocol::wire::iceoryx2::service::ipc;
use soil_protocol::wire::{self, ActorMsg, Control, PolicyHeader, Run, WireError};
use std::collections::BTreeMap;
use std::io::Write;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};
use zenoh::sample::{Sample, SampleKind};
use zenoh::Wait;

type Ipc = ipc::Service;

/// How long one `Join` query waits for answers.
const JOIN_TIMEOUT: Duration = Duration::from_secs(2);
/// When "still waiting for the learner host" is first said, and how often after that.
const WAIT_LOG_FIRST: Duration = Duration::from_secs(5);
const WAIT_LOG_EVERY: Duration = Duration::from_secs(10);
/// After `Stop`, how long the bridge stays for its actors to see it.
const STOP_LINGER: Duration = Duration::from_secs(3);

pub struct WorkerOptions {
    pub run: String,
    pub connect: Vec<String>,
    pub tls: Option<Tls>,
    pub host: String,
    pub actors: u32,
    /// The ids this host held before (a restarted bridge keeps them).
    pub first_actor: Option<u32>,
}

/// Asks the hubs until the one of this run welcomes us; a refusal, or only hubs of other
/// runs answering, is an error. None: `quit` was set while waiting.
fn join(
    session: &zenoh::Session,
    opt: &WorkerOptions,
    hint: Option<u32>,
    quit: Option<&AtomicBool>,
) -> Result<Option<Welcome>> {
    let ask = frame::encode(
        &opt.run,
        &opt.host,
        &Frame::Join {
            actors: opt.actors,
            first_actor: hint,
            session: session.zid().to_string(),
        },
    );
    let where_ = opt.connect.join(", ");
    let t0 = Instant::now();
    let mut next_say = WAIT_LOG_FIRST;
    loop {
        let replies = session
            .get(Keys::any_join())
            .payload(ask.clone())
            .timeout(JOIN_TIMEOUT)
            .wait()
            .map_err(zerr("asking to join"))?;
        let mut other_runs = vec![];
        while let Ok(reply) = replies.recv() {
            let Ok(sample) = reply.result() else { continue };
            let env = match frame::decode(&sample.payload().to_bytes(), None) {
                Ok(e) => e,
                Err(e) => bail!("the learner host at {where_} answered: {e}"),
            };
            if env.run != opt.run {
                other_runs.push(env.run);
                continue;
            }
            match env.frame {
                Frame::Welcome(w) => return Ok(Some(w)),
                Frame::Refused(why) => bail!(
                    "the learner host at {where_} refused host {:?}: {why}",
                    opt.host
                ),
                other => tracing::warn!("bridge: unexpected {} answer to a join", other.kind()),
            }
        }
        if !other_runs.is_empty() {
            bail!(
                "the learner host at {where_} serves run {}, not {:?} (`soil cluster` prints its run id)",
                other_runs
                    .iter()
                    .map(|r| format!("{r:?}"))
                    .collect::<Vec<_>>()
                    .join(", "),
                opt.run
            );
        }
        if t0.elapsed() > next_say {
            next_say += WAIT_LOG_EVERY;
            tracing::info!(
                "bridge: no learner host of run {} answers at {where_} yet ({} s; is it up, and are this host's certificates of its CA?); still trying",
                opt.run,
                t0.elapsed().as_secs()
            );
        }
        if quit.is_some_and(|q| q.load(Ordering::SeqCst)) {
            return Ok(None);
        }
        std::thread::sleep(Duration::from_millis(500));
    }
}

/// Runs the worker bridge until SIGINT/SIGTERM, or until `Stop` was passed on.
pub fn run(opt: &WorkerOptions) -> Result<()> {
    let run = Run::new(&opt.run)?;
    crate::link::check_host_name(&opt.host)?;
    let keys = Keys::new(run.id());
    let session = link::open(&Side::Connect(opt.connect.clone()), opt.tls.as_ref())?;
    // everything from the learner host, through zenoh's callbacks, in arrival order
    let (tx, rx) = mpsc::channel::<Incoming>();
    let tx_down = tx.clone();
    let _down = session
        .declare_subscriber(keys.down())
        .callback(move |s| drop(tx_down.send(Incoming::Down(s))))
        .wait()
        .map_err(zerr("subscribing to the learner host"))?;
    let up = FrameSender::declare(&session, keys.up(&opt.host), run.id(), &opt.host)?;
    let welcome = join(&session, opt, opt.first_actor, None)?.expect("no quit flag");
    tracing::info!(
        "bridge: host {} joined run {} (task {}, actors {}..{})",
        opt.host,
        run.id(),
        welcome.task,
        welcome.first_actor,
        welcome.first_actor + opt.actors - 1
    );
    {
        let mut out = std::io::stdout().lock();
        writeln!(out, "{WELCOME_LINE} {}", serde_json::to_string(&welcome)?)?;
        out.flush()?;
    }
    // after the join, so that its history (the hub there now) is not a comeback
    let _hub_token = session
        .liveliness()
        .declare_subscriber(keys.hub_alive())
        .history(true)
        .callback(move |s| drop(tx.send(Incoming::HubToken(s))))
        .wait()
        .map_err(zerr("watching the learner host"))?;
    let _token = session
        .liveliness()
        .declare_token(keys.host_alive(&opt.host, &session.zid().to_string()))
        .wait()
        .map_err(zerr("declaring this host's liveliness token"))?;
    let shared = Shared::default();
    let result = std::thread::scope(|scope| {
        let upstream = scope.spawn(|| {
            let r = upstream(&run, opt, &up, &shared);
            shared.quit.store(true, Ordering::SeqCst);
            r
        });
        let r = downstream(&run, opt, &session, welcome, &rx, &shared);
        shared.quit.store(true, Ordering::SeqCst);
        let u = upstream.join().expect("the upstream thread panicked");
        r.and(u)
    });
    drop(session);
    result
}

/// What the two directions share.
#[derive(Default)]
struct Shared {
    /// Set by the downstream side when the actors must announce themselves again (the
    /// upstream side replaces its `requests` subscriber).
    reannounce: AtomicBool,
    quit: AtomicBool,
}

/// What arrives from the learner host, through zenoh's callbacks.
enum Incoming {
    Down(Sample),
    HubToken(Sample),
}

/// Learner host → local services: policy, work, control; the hub's comings and goings.
fn downstream(
    run: &Run,
    opt: &WorkerOptions,
    session: &zenoh::Session,
    mut welcome: Welcome,
    rx: &mpsc::Receiver<Incoming>,
    shared: &Shared,
) -> Result<()> {
    let node = wire::node::<Ipc>(&format!("soil-bridge-{}-down", opt.host))?;
    let policy = run.policy(&node)?;
    let work = run.work(&node)?;
    let control = run.control(&node)?;
    let mut policy_pub: Option<Publisher<Ipc, [f64], PolicyHeader>> = None;
    let policy_bell = policy.notifier()?;
    let (work_pub, work_bell) = (work.publisher()?, work.notifier()?);
    let (control_pub, control_bell) = (control.publisher()?, control.notifier()?);
    let mut hub_gone = false;
    let mut stop_at: Option<Instant> = None;
    let mut known_policy_subs = None;
    let mut housekeeping = Instant::now();
    loop {
        if local::signalled(&node) {
            tracing::info!("bridge: stopping (signal)");
            return Ok(());
        }
        if shared.quit.load(Ordering::SeqCst) {
            return Ok(());
        }
        if stop_at.is_some_and(|t| t.elapsed() > STOP_LINGER) {
            tracing::info!("bridge: the learner said Stop; done");
            return Ok(());
        }
        let first = match rx.recv_timeout(HOUSEKEEPING) {
            Ok(m) => Some(m),
            Err(mpsc::RecvTimeoutError::Timeout) => None,
            Err(mpsc::RecvTimeoutError::Disconnected) => return Ok(()),
        };
        let mut rang = [false; 3];
        for m in first.into_iter().chain(rx.try_iter()) {
            match m {
                Incoming::Down(sample) => {
                    let bytes = sample.payload().to_bytes();
                    let env = match frame::decode(&bytes, Some(run.id())) {
                        Ok(e) => e,
                        Err(e) => {
                            tracing::warn!("bridge: dropping a frame from the learner host: {e}");
                            continue;
                        }
                    };
                    match env.frame {
                        Frame::Policy { header, payload } => {
                            if policy_pub.is_none() {
                                policy_pub = Some(policy.publisher(payload.len())?);
                            }
                            let port = policy_pub.as_ref().expect("made above");
                            frame::send_raw(port, policy.name(), &header, &payload)?;
                            rang[0] = true;
                        }
                        Frame::Work(a) => {
                            work_pub.send(&a)?;
                            rang[1] = true;
                        }
                        Frame::Control(c) => {
                            if c == Control::Stop && stop_at.is_none() {
                                stop_at = Some(Instant::now());
                            }
                            control_pub.send(&c)?;
                            rang[2] = true;
                        }
                        Frame::LearnerEpoch(_) => shared.reannounce.store(true, Ordering::SeqCst),
                        other => tracing::warn!(
                            "bridge: unexpected {} frame from the learner host",
                            other.kind()
                        ),
                    }
                }
                Incoming::HubToken(s) => match s.kind() {
                    SampleKind::Delete => {
                        hub_gone = true;
                        tracing::warn!(
                            "bridge: the learner host is gone; the actors wait for it to come back (a resumed run joins them again)"
                        );
                    }
                    SampleKind::Put if hub_gone => {
                        hub_gone = false;
                        let Some(w) =
                            join(session, opt, Some(welcome.first_actor), Some(&shared.quit))?
                        else {
                            return Ok(());
                        };
                        if w.first_actor != welcome.first_actor {
                            // the actors run with the old ids: two hosts would share them
                            bail!(
                                "the learner host now gives this host actor ids from {}, but its actors run with ids from {}; start `soil actors` again",
                                w.first_actor,
                                welcome.first_actor
                            );
                        }
                        welcome = w;
                        tracing::info!("bridge: the learner host is back; joined again");
                        shared.reannounce.store(true, Ordering::SeqCst);
                    }
                    SampleKind::Put => {}
                },
            }
        }
        for (r, bell, what) in [
            (rang[0], &policy_bell, "policy"),
            (rang[1], &work_bell, "work"),
            (rang[2], &control_bell, "control"),
        ] {
            if r {
                bell.notify()
                    .map_err(|e| WireError::transfer(what, "notify", e))?;
            }
        }
        if housekeeping.elapsed() >= HOUSEKEEPING {
            housekeeping = Instant::now();
            // late policy subscribers get the history only on update_connections (notes §6)
            // (ids, not a count: a restarted actor can leave the count as it was)
            let subs = Some(policy.subscriber_ids());
            if let (true, Some(p)) = (subs != known_policy_subs, &policy_pub) {
                p.update_connections()
                    .map_err(|e| WireError::transfer("policy", "update_connections", e))?;
                policy_bell
                    .notify()
                    .map_err(|e| WireError::transfer("policy", "notify", e))?;
                known_policy_subs = subs;
            }
        }
    }
}

/// Local actors → learner host: requests and trajectories; dead local actors as `Bye`.
fn upstream(run: &Run, opt: &WorkerOptions, up: &FrameSender, shared: &Shared) -> Result<()> {
    let node = wire::node::<Ipc>(&format!("soil-bridge-{}-up", opt.host))?;
    let requests = run.requests(&node)?;
    let trajectories = run.trajectories(&node)?;
    let mut req_sub = requests.subscriber()?;
    let traj_sub = trajectories.subscriber()?;
    let (req_ev, traj_ev) = (requests.listener()?, trajectories.listener()?);
    let bells = [&req_ev, &traj_ev];
    let ws = local::waitset()?;
    let _attached = local::attach(&ws, &bells)?;
    // pid → actor id of the local actors that said Hello (dead-node detection)
    let mut actors: BTreeMap<u32, u32> = BTreeMap::new();
    let mut reaper = wire::Reaper::new();
    loop {
        if !local::wait(&ws, &bells, &node, HOUSEKEEPING)? {
            tracing::info!("bridge: stopping (signal)");
            return Ok(());
        }
        if shared.quit.load(Ordering::SeqCst) {
            return Ok(());
        }
        while let Some(m) = skip_corrupt(|| req_sub.receive())? {
            match &m {
                ActorMsg::Hello { actor, pid, .. } => {
                    // a restarted actor: its old pid must not later say Bye for it
                    actors.retain(|_, a| a != actor);
                    actors.insert(*pid, *actor);
                }
                ActorMsg::Bye { actor } => actors.retain(|_, a| a != actor),
                ActorMsg::Want { .. } => {}
            }
            up.send(&Frame::Request(m))?;
        }
        while let Some(s) = traj_sub
            .receive()
            .map_err(|e| WireError::transfer("trajectories", "receive", e))?
        {
            up.send(&Frame::Trajectory {
                header: *s.user_header(),
                payload: s.payload().to_vec(),
            })?;
        }
        if shared.reannounce.swap(false, Ordering::SeqCst) {
            // a new subscriber id on `requests`: every local actor says Hello again
            req_sub = requests.subscriber()?;
        }
        if let Some(dead) = reaper.poll::<Ipc>() {
            for pid in dead {
                if let Some(actor) = actors.remove(&pid) {
                    tracing::warn!(
                        "bridge: actor {actor} (pid {pid}) died; its episodes go to the others"
                    );
                    up.send(&Frame::Request(ActorMsg::Bye { actor }))?;
                }
            }
        }
    }
}
