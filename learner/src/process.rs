//! The `soil-learner` process (docs/distributed.md): the [`Learner`] role on a run's services.
//! It does what `deploy/src/train/serial.rs` does, in the same order and with the same seeds,
//! files and metrics rows; only the rollouts are work items that actors pull:
//!
//! 1. policy k is published; iteration k's training items (`seeds::train_items`) are queued
//!    with version k and `Control::Iteration{k, n}` tells the inverse trainer what to label;
//! 2. episodes 0..n of iteration k are collected, deduplicated by (k, j), in j order,
//!    diverged ones dropped (serial.rs `collect`);
//! 3. SOIL: the inverse trainer's labels of k are awaited;
//! 4. `Learner::update`; policy k+1 is published (evaluation needs it) and the queue gets
//!    iteration k's evaluation items (`seeds::eval_items`, version k+1) and k+1's training items;
//! 5. the evaluation episodes are collected; the metrics row, `policy.json`, `best_policy.json`
//!    and the checkpoint are written; only then is `Iteration{k+1}` announced, so the inverse
//!    trainer is never more than one labelling ahead of the learner's last checkpoint.
//!
//! Work is handed out on `Want{n}` (pull model); what an actor holds comes back to the queue
//! when it says `Bye` or its node turns up dead in iceoryx2's node list (notes §8), checked on
//! every housekeeping tick. Each metrics row is also published, as JSON text, on `metrics`.

use crate::checkpoint::Checkpoint;
use crate::rundir::{RunDir, CHECKPOINT, CONFIG};
use crate::state_reward::{report_true_returns, shape_into_row, StateReward, StateRewardConfig};
use crate::{DemoPairs, Learner, LearnerConfig};
use anyhow::{bail, Context, Result};
use serde::Deserialize;
use serde_json::{json, Map, Value};
use soil_protocol::demos::DemoSet;
use soil_protocol::seeds::{derive, eval_items, train_items, Purpose};
use soil_protocol::wire::iceoryx2::port::update_connections::UpdateConnections;
use soil_protocol::wire::iceoryx2::prelude::{CallbackProgression, PortFactory, WaitSetBuilder};
use soil_protocol::wire::iceoryx2::service::ipc;
use soil_protocol::wire::iceoryx2::waitset::WaitSetRunResult;
use soil_protocol::wire::{self, ActorMsg, Assign, Control, Episode, LabelsHeader, Run, WireError};
use soil_protocol::{Mode, Trajectory, WorkItem};
use std::collections::{BTreeMap, BTreeSet, HashMap, VecDeque};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

type Ipc = ipc::Service;

/// The housekeeping tick: dead actors, late policy subscribers, signals.
pub const TICK: Duration = Duration::from_millis(200);
/// Waiting for labels longer than this is logged (and the request repeated).
pub const LABELS_PATIENCE: Duration = Duration::from_secs(5);
/// The most items one `Assign` carries (fits `MAX_MSG_BYTES`).
const MAX_ASSIGN: usize = 128;

/// The keys of the run's resolved `config.toml` the learner reads (deploy's `RunConfig`
/// depends on the actor crate; this one must not).
#[derive(Debug, Clone, Deserialize)]
pub struct RunConfigView {
    pub task: String,
    pub method: String,
    pub seed: u64,
    pub iterations: usize,
    pub trajectories: usize,
    pub eval_episodes: usize,
    pub demos: Option<PathBuf>,
    pub checkpoint_every: usize,
    pub learner: LearnerConfig,
    /// The §11 baselines' reward model (methods chamfer, nearest, dtw, density).
    #[serde(default)]
    pub state_reward: Option<StateRewardConfig>,
    /// The learner-side environment variant (`env.*`); empty for the task as specified.
    #[serde(default)]
    pub env: toml::Table,
}

impl RunConfigView {
    /// The variant as an actor's `Hello` names it: sorted `key=value` pairs joined by `,`.
    pub fn env_canonical(&self) -> String {
        self.env
            .iter()
            .map(|(k, v)| format!("{k}={v}"))
            .collect::<Vec<_>>()
            .join(",")
    }

    pub fn parse(text: &str, name: &str) -> Result<RunConfigView> {
        toml::from_str(text).with_context(|| format!("{name}: invalid run config"))
    }
    fn uses_demos(&self) -> bool {
        !matches!(self.method.as_str(), "npg" | "ppo")
    }
    fn bc_pretrain(&self) -> bool {
        matches!(self.method.as_str(), "bc" | "bcrl" | "dapg" | "ppo-dapg")
    }
    fn demo_term(&self) -> bool {
        matches!(
            self.method.as_str(),
            "dapg" | "soil" | "ppo-dapg" | "ppo-soil"
        )
    }
    /// Labels come from the `soil-inverse` process.
    pub fn inverse_model(&self) -> bool {
        matches!(self.method.as_str(), "soil" | "ppo-soil")
    }
    fn is_bc(&self) -> bool {
        self.method == "bc"
    }
}

#[derive(Debug, Clone)]
pub struct ProcessConfig {
    pub run: String,
    /// The run's resolved config.toml; its folder is the run directory.
    pub config: PathBuf,
    pub obs_dim: usize,
    pub act_dim: usize,
    /// The task's success threshold (goal steps, §1.8).
    pub success_threshold: usize,
    /// Demonstrations in soil's format [default: the config's `demos`].
    pub demos: Option<PathBuf>,
    /// Continue a run directory that holds a checkpoint.
    pub resume: bool,
    /// An actor silent this long while it holds work gives the work back (to the others).
    pub stall_timeout: Duration,
}

/// Where an item is: (mode, iteration, episode, policy version). Evaluation items all have
/// iteration 0 (the same seeds every iteration); the version tells iterations apart.
type Key = (u8, u32, u32, u32);

fn key(item: &WorkItem, version: u32) -> Key {
    (item.mode as u8, item.iteration, item.episode, version)
}

#[derive(Debug)]
struct ActorView {
    pid: u32,
    want: u32,
    /// The last message or trajectory from it, or work handed to it, whichever is later.
    heard: Instant,
}

impl Default for ActorView {
    fn default() -> Self {
        Self {
            pid: 0,
            want: 0,
            heard: Instant::now(),
        }
    }
}

/// The work queue and who holds what.
#[derive(Debug, Default)]
struct Queue {
    pending: VecDeque<(u32, WorkItem)>,
    outstanding: HashMap<Key, (u32, u32, WorkItem)>,
    actors: BTreeMap<u32, ActorView>,
    /// Publish → receive latency (µs) of each trajectory sample received since the last row.
    latencies_us: Vec<f64>,
}

impl Queue {
    fn give_back(&mut self, actor: u32, why: &str) {
        let mut back: Vec<(u32, WorkItem)> = vec![];
        self.outstanding.retain(|_, &mut (a, v, item)| {
            if a == actor {
                back.push((v, item));
            }
            a != actor
        });
        if !back.is_empty() {
            tracing::warn!(
                "learner: actor {actor} {why}; {} items back to the queue",
                back.len()
            );
        }
        back.sort_by_key(|&(v, i)| (v, i.mode as u8, i.iteration, i.episode));
        for b in back.into_iter().rev() {
            self.pending.push_front(b);
        }
    }
}

/// The serial trainer's eval statistics (soil-actor `EpisodeStats::of`): mean return and
/// success percentage.
/// Median and maximum (NaN, NaN for none); sorts `xs`.
fn median_and_max(xs: &mut [f64]) -> (f64, f64) {
    if xs.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    xs.sort_by(f64::total_cmp);
    (xs[xs.len() / 2], xs[xs.len() - 1])
}

fn eval_stats(trajs: &[Trajectory], threshold: usize) -> (f64, f64) {
    let k = trajs.len().max(1) as f64;
    let mean = trajs.iter().map(Trajectory::total_reward).sum::<f64>() / k;
    let ok = trajs.iter().filter(|t| t.succeeded(threshold)).count();
    (mean, 100.0 * ok as f64 / k)
}

fn merge_into(row: &mut Map<String, Value>, v: Value) {
    if let Value::Object(m) = v {
        for (k, v) in m {
            row.insert(k, v);
        }
    }
}

/// The inverse statistics of a labels header, as serial.rs merges `InverseStats` (same keys,
/// same order).
fn inverse_stats_json(h: &LabelsHeader) -> Value {
    json!({
        "inv_loss_train": h.inv_loss_train,
        "inv_err_new": h.inv_err_new,
        "inv_err_demo": (h.has_inv_err_demo == 1).then_some(h.inv_err_demo),
        "inv_err_demo_const": (h.has_inv_err_demo == 1).then_some(h.inv_err_demo_const),
        "buffer_size": h.buffer_size,
        "observe_seconds": h.observe_seconds,
        "train_seconds": h.train_seconds,
        "label_seconds": h.label_seconds,
    })
}

/// The demo states of the labels, in `InverseTrainer::label`'s order: every demo, t = 0..T−2.
fn label_states(demos: &DemoSet) -> Vec<f64> {
    let n = demos.header.obs_dim;
    let mut obs = vec![];
    for ep in &demos.episodes {
        let t = ep.len().saturating_sub(1);
        obs.extend_from_slice(&ep.observations[..t * n]);
    }
    obs
}

/// Runs the whole run (or until SIGINT/SIGTERM); sends `Control::Stop` at the end.
pub fn run(cfg: &ProcessConfig) -> Result<()> {
    let config_toml = std::fs::read_to_string(&cfg.config)
        .with_context(|| format!("reading {}", cfg.config.display()))?;
    let rc = RunConfigView::parse(&config_toml, &cfg.config.display().to_string())?;
    let root = cfg
        .config
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_else(|| PathBuf::from("."));
    let dir = RunDir::create(&root)?;
    let (n, m) = (cfg.obs_dim, cfg.act_dim);
    let demos = match (cfg.demos.as_ref().or(rc.demos.as_ref()), rc.uses_demos()) {
        (Some(p), true) => {
            Some(DemoSet::read(p).with_context(|| format!("reading demos {}", p.display()))?)
        }
        (None, true) => bail!(
            "method {} needs demonstrations (demos in the config or --demos)",
            rc.method
        ),
        _ => None,
    };

    // Fresh start or resume (serial.rs).
    let (mut learner, mut state_reward, start, mut best_score, mut best_policy) =
        if let Some(ck) = dir.resume_from(cfg.resume, &config_toml)? {
            let (learner, state_reward) =
                ck.learner_side(&dir.path(CHECKPOINT).display().to_string())?;
            (
                learner,
                state_reward,
                ck.iterations_done,
                ck.best_eval_score,
                ck.best_policy_json,
            )
        } else {
            if !dir.path(CONFIG).is_file() {
                dir.write(CONFIG, config_toml.as_bytes())?;
            }
            dir.write_rows(&[])?;
            let mut learner = Learner::try_new(
                rc.learner.clone(),
                n,
                m,
                derive(rc.seed, Purpose::Learner, 0, 0),
            )?;
            learner.set_success_threshold(cfg.success_threshold);
            learner.start_from_demos(rc.bc_pretrain(), demos.as_ref())?;
            // The serial trainer's seed for the baseline (deploy/src/train/serial.rs).
            let state_reward = match (&rc.state_reward, &demos) {
                (Some(sc), Some(set)) => Some(StateReward::from_demo_set(
                    sc.clone(),
                    set,
                    derive(rc.seed, Purpose::Learner, 0, 2),
                )?),
                _ => None,
            };
            (learner, state_reward, 0, f64::NEG_INFINITY, None)
        };
    let dapg_pairs = match (&demos, rc.demo_term() && !rc.inverse_model()) {
        (Some(set), true) => Some(DemoPairs::from_demo_set(set)?),
        _ => None,
    };
    let soil_states = match (&demos, rc.inverse_model()) {
        (Some(set), true) => Some(label_states(set)),
        _ => None,
    };
    let evals = eval_items(rc.seed, rc.eval_episodes, Mode::Eval);
    let end = if rc.is_bc() { 1 } else { rc.iterations };
    let mut rows = dir.rows()?;

    // ------------------------------------------------------------------ services
    let run = Run::new(&cfg.run)?;
    let node = wire::node::<Ipc>("soil-learner")?;
    let _ = node.wait(Duration::ZERO); // installs the signal handlers now (notes §7)
    let policy_ch = run.policy(&node)?;
    let requests = run.requests(&node)?;
    let work = run.work(&node)?;
    let traj = run.trajectories(&node)?;
    let labels = run.labels(&node)?;
    let control = run.control(&node)?;
    let policy_pub = policy_ch.publisher(wire::policy_payload_len(learner.policy()))?;
    let policy_ev = policy_ch.notifier()?;
    let req_sub = requests.subscriber()?;
    let req_ev = requests.listener()?;
    let work_pub = work.publisher()?;
    let work_ev = work.notifier()?;
    let traj_sub = traj.subscriber()?;
    let traj_ev = traj.listener()?;
    let labels_sub = labels.subscriber()?;
    let labels_ev = labels.listener()?;
    let metrics = run.metrics::<Ipc, String>(&node)?;
    let metrics_pub = metrics.publisher()?;
    let metrics_ev = metrics.notifier()?;
    let control_pub = control.publisher()?;
    let control_ev = control.notifier()?;
    let ioerr = |what: &str, e: &dyn std::fmt::Debug| anyhow::anyhow!("learner: {what}: {e:?}");
    let ws = WaitSetBuilder::new()
        .create::<Ipc>()
        .map_err(|e| ioerr("creating the WaitSet", &e))?;
    let _g = (
        ws.attach_notification(&req_ev)
            .map_err(|e| ioerr("attaching", &e))?,
        ws.attach_notification(&traj_ev)
            .map_err(|e| ioerr("attaching", &e))?,
        ws.attach_notification(&labels_ev)
            .map_err(|e| ioerr("attaching", &e))?,
        ws.attach_interval(TICK)
            .map_err(|e| ioerr("attaching the tick", &e))?,
    );

    let mut q = Queue::default();
    // Actors of another task or environment variant: heard, logged once, given no work.
    let (want_task, want_env) = (rc.task.clone(), rc.env_canonical());
    let mut refused: BTreeSet<u32> = BTreeSet::new();
    let mut known_policy_subs = usize::MAX;
    let mut train: BTreeMap<(u32, u32), Option<Trajectory>> = BTreeMap::new();
    let mut eval: BTreeMap<u32, Option<Trajectory>> = BTreeMap::new();
    let mut got_labels: BTreeMap<u32, (LabelsHeader, Vec<f64>)> = BTreeMap::new();

    let mut reaper = wire::Reaper::new();
    // One look around: drain everything, hand out work, housekeeping. false: stop (signal).
    let mut pump = |q: &mut Queue,
                    train: &mut BTreeMap<(u32, u32), Option<Trajectory>>,
                    eval: &mut BTreeMap<u32, Option<Trajectory>>,
                    got_labels: &mut BTreeMap<u32, (LabelsHeader, Vec<f64>)>,
                    min_k: u32,
                    eval_version: u32|
     -> Result<bool> {
        match ws.wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, TICK) {
            Ok(WaitSetRunResult::TerminationRequest) => return Ok(false),
            // EINTR: any signal, e.g. SIGCONT after a SIGSTOP (which once ended a run here as
            // if finished). A real SIGINT/SIGTERM is a TerminationRequest on the next call.
            Ok(WaitSetRunResult::Interrupt) => {}
            Ok(_) => {}
            Err(e) => return Err(ioerr("waiting", &e)),
        }
        for l in [&req_ev, &traj_ev, &labels_ev] {
            l.try_wait(|_| {}).map_err(|e| ioerr("doorbell", &e))?;
        }
        if node.wait(Duration::ZERO).is_err() {
            return Ok(false);
        }
        loop {
            match req_sub.receive() {
                Ok(None) => break,
                Ok(Some(ActorMsg::Hello {
                    actor, task, env, ..
                })) if task != want_task || env != want_env => {
                    if refused.insert(actor) {
                        tracing::error!(
                            "learner: actor {actor} runs {task} [{env}] but this run is {want_task} [{want_env}]; it gets no work (start it with the run's --task and --env keys)"
                        );
                    }
                    q.actors.remove(&actor);
                }
                Ok(Some(ActorMsg::Want { actor, .. })) if refused.contains(&actor) => {}
                Ok(Some(ActorMsg::Hello { actor, pid, .. })) => {
                    refused.remove(&actor);
                    // The same actor id from a new process (restarted after a crash, maybe
                    // before its death was noticed): the old process's items go back.
                    if q.actors.get(&actor).is_some_and(|v| v.pid != pid) {
                        q.give_back(actor, "restarted");
                    }
                    // A (re)announcing actor: its demand starts over (msg.rs); its Want follows.
                    q.actors.insert(
                        actor,
                        ActorView {
                            pid,
                            want: 0,
                            heard: Instant::now(),
                        },
                    );
                }
                Ok(Some(ActorMsg::Want { actor, n })) => {
                    let v = q.actors.entry(actor).or_default();
                    v.want += n;
                    v.heard = Instant::now();
                }
                Ok(Some(ActorMsg::Bye { actor })) => {
                    q.actors.remove(&actor);
                    q.give_back(actor, "left");
                }
                Err(e @ WireError::Corrupt { .. }) => tracing::warn!("learner: skipping {e}"),
                Err(e) => return Err(e.into()),
            }
        }
        while let Some(s) = traj_sub
            .receive()
            .map_err(|e| WireError::transfer("trajectories", "receive", e))?
        {
            q.latencies_us
                .push(wire::now_ns().saturating_sub(s.user_header().sent_ns) as f64 / 1e3);
            if let Some(v) = q.actors.get_mut(&s.user_header().actor) {
                v.heard = Instant::now();
            }
            let ep = match wire::read_trajectory(s.user_header(), s.payload()) {
                Ok(ep) => ep,
                Err(e) => {
                    tracing::warn!("learner: skipping {e}");
                    continue;
                }
            };
            let (item, version) = (ep.item(), ep.policy_version());
            q.outstanding.remove(&key(&item, version));
            let value = match ep {
                Episode::Done(t) => Some(t),
                Episode::Diverged { .. } => None,
            };
            match item.mode {
                Mode::Train if item.iteration >= min_k => {
                    train.entry((item.iteration, item.episode)).or_insert(value);
                }
                Mode::Eval if version == eval_version => {
                    eval.entry(item.episode).or_insert(value);
                }
                _ => {} // stale duplicates
            }
        }
        while let Some(s) = labels_sub
            .receive()
            .map_err(|e| WireError::transfer("labels", "receive", e))?
        {
            let h = *s.user_header();
            match wire::read_labels(&h, s.payload()) {
                Ok(a) if h.iteration >= min_k => {
                    got_labels.insert(h.iteration, (h, a));
                }
                Ok(_) => {}
                Err(e) => tracing::warn!("learner: skipping {e}"),
            }
        }
        // Dead actors (notes §8): their items go back; their resources are removed. Paced by
        // wire::Reaper, not at every wake-up: at every trajectory's doorbell the listing took
        // half a core from the sampling actors.
        if let Some(dead_pids) = reaper.poll::<Ipc>() {
            let dead: Vec<u32> = q
                .actors
                .iter()
                .filter(|(_, v)| dead_pids.contains(&v.pid))
                .map(|(&a, _)| a)
                .collect();
            for a in dead {
                q.actors.remove(&a);
                q.give_back(a, "died");
            }
        }
        // Stalled actors (alive but silent, e.g. stopped or swapped out): their items go to
        // the others; it may still deliver them (duplicates are dropped) or ask again.
        let stalled: Vec<(u32, u64)> = q
            .actors
            .iter()
            .filter(|(a, v)| {
                v.heard.elapsed() > cfg.stall_timeout && q.outstanding.values().any(|o| o.0 == **a)
            })
            .map(|(&a, v)| (a, v.heard.elapsed().as_secs()))
            .collect();
        for (a, secs) in stalled {
            q.give_back(
                a,
                &format!(
                    "silent for {secs} s with work outstanding (stall timeout {:?})",
                    cfg.stall_timeout
                ),
            );
            if let Some(v) = q.actors.get_mut(&a) {
                v.want = 0;
            }
        }
        // Late policy subscribers get the history only on update_connections (notes §6).
        let subs = policy_ch.data().dynamic_config().number_of_subscribers();
        if subs != known_policy_subs {
            policy_pub
                .update_connections()
                .map_err(|e| ioerr("update_connections", &e))?;
            policy_ev.notify().map_err(|e| ioerr("notify", &e))?;
            known_policy_subs = subs;
        }
        // Pull model: answer every Want from the front of the queue.
        let mut sent = false;
        for (&actor, view) in q.actors.iter_mut() {
            while view.want > 0 && !q.pending.is_empty() {
                let version = q.pending[0].0;
                let mut items = vec![];
                while items.len() < (view.want as usize).min(MAX_ASSIGN)
                    && q.pending.front().is_some_and(|p| p.0 == version)
                {
                    let (_, item) = q.pending.pop_front().expect("checked");
                    q.outstanding
                        .insert(key(&item, version), (actor, version, item));
                    items.push(item);
                }
                view.want -= items.len() as u32;
                view.heard = Instant::now(); // the stall clock runs from the hand-out
                work_pub.send(&Assign {
                    actor,
                    policy_version: version,
                    items,
                })?;
                sent = true;
            }
        }
        if sent {
            work_ev.notify().map_err(|e| ioerr("notify", &e))?;
        }
        Ok(true)
    };

    let publish_policy = |learner: &Learner, version: u32| -> Result<()> {
        wire::send_policy(&policy_pub, learner.policy(), version)?;
        policy_ev.notify().map_err(|e| ioerr("notify", &e))?;
        Ok(())
    };
    let announce = |k: u32, count: u32| -> Result<()> {
        control_pub.send(&Control::Iteration { k, n: count })?;
        control_ev.notify().map_err(|e| ioerr("notify", &e))?;
        Ok(())
    };

    if rc.inverse_model() {
        // The inverse trainer subscribes to trajectories before it creates its labels
        // publisher: once that exists, no episode of iteration `start` can miss it.
        let t0 = Instant::now();
        let mut logged = false;
        while labels.data().dynamic_config().number_of_publishers() == 0 {
            if !pump(
                &mut q,
                &mut train,
                &mut eval,
                &mut got_labels,
                start as u32,
                u32::MAX,
            )? {
                return Ok(());
            }
            if !logged && t0.elapsed() > LABELS_PATIENCE {
                tracing::info!(
                    "learner: waiting for the soil-inverse process of run {}",
                    cfg.run
                );
                logged = true;
            }
        }
    }

    let train_n = if rc.is_bc() { 0 } else { rc.trajectories };
    publish_policy(&learner, start as u32)?;
    q.pending.extend(
        train_items(rc.seed, start, train_n)
            .into_iter()
            .map(|i| (start as u32, i)),
    );
    if rc.inverse_model() {
        announce(start as u32, train_n as u32)?;
    }
    tracing::info!("learner: run {} from iteration {start} to {end}", cfg.run);

    let mut t_sampling = Instant::now();
    let t_run = t_sampling;
    for k in start..end {
        let ku = k as u32;
        let t_iter = t_sampling;
        let mut row = Map::new();
        row.insert("iteration".into(), json!(k));

        train.retain(|&(i, _), _| i >= ku); // reruns of earlier iterations
                                            // 1. Sample: episodes 0..N of iteration k, in j order.
        while !(0..train_n as u32).all(|j| train.contains_key(&(ku, j))) {
            if !pump(&mut q, &mut train, &mut eval, &mut got_labels, ku, u32::MAX)? {
                return Ok(());
            }
        }
        let mut batch = vec![];
        let mut diverged = 0;
        for j in 0..train_n as u32 {
            match train.remove(&(ku, j)).flatten() {
                Some(t) => batch.push(t),
                None => {
                    tracing::warn!("learner: episode {k}/{j} diverged; dropped from the batch");
                    diverged += 1;
                }
            }
        }
        row.insert(
            "time_sampling".into(),
            json!(t_sampling.elapsed().as_secs_f64()),
        );
        row.insert("num_diverged".into(), json!(diverged));
        row.insert(
            "env_steps".into(),
            json!(batch.iter().map(Trajectory::len).sum::<usize>()),
        );
        let (lat_p50, lat_max) = median_and_max(&mut q.latencies_us);
        q.latencies_us.clear();
        row.insert("time_latency_p50_us".into(), json!(lat_p50));
        row.insert("time_latency_max_us".into(), json!(lat_max));

        // 2–4. The inverse trainer's labels of k.
        let t_labels = Instant::now();
        let soil_pairs = match &soil_states {
            Some(states) => {
                let t0 = Instant::now();
                let mut last_log = t0;
                while !got_labels.contains_key(&ku) {
                    if !pump(&mut q, &mut train, &mut eval, &mut got_labels, ku, u32::MAX)? {
                        return Ok(());
                    }
                    if last_log.elapsed() > LABELS_PATIENCE {
                        tracing::info!(
                            "learner: waiting {:.0} s for the labels of iteration {k} from soil-inverse; asking again",
                            t0.elapsed().as_secs_f64()
                        );
                        // A restarted inverse trainer missed the episodes: they are a pure
                        // function of the item and policy k, so the actors simply run them
                        // again (the learner drops the copies, the inverse trainer dedupes).
                        if q.pending.is_empty() && q.outstanding.is_empty() {
                            q.pending.extend(
                                train_items(rc.seed, k, train_n)
                                    .into_iter()
                                    .map(|i| (ku, i)),
                            );
                        }
                        announce(ku, train_n as u32)?;
                        last_log = Instant::now();
                    }
                }
                let (h, actions) = got_labels.remove(&ku).expect("checked");
                q.pending
                    .retain(|(_, i)| !(i.mode == Mode::Train && i.iteration <= ku)); // unneeded reruns
                got_labels.retain(|&i, _| i > ku);
                merge_into(&mut row, inverse_stats_json(&h));
                row.insert(
                    "time_wait_labels".into(),
                    json!(t_labels.elapsed().as_secs_f64()),
                );
                if actions.len() / m.max(1) != states.len() / n.max(1) {
                    bail!(
                        "labels of iteration {k}: {} pairs, the demos have {}",
                        actions.len() / m.max(1),
                        states.len() / n.max(1)
                    );
                }
                Some(DemoPairs {
                    obs: states.clone(),
                    actions,
                })
            }
            None => None,
        };

        // §11 baselines: the learner sees the shaped rewards.
        let shaped = shape_into_row(state_reward.as_mut(), k as u64, &batch, &mut row)?;

        // 5–6. Policy update; the baseline fit (7) waits until policy k+1 is out.
        let mut metrics = None;
        if !rc.is_bc() {
            let pairs = soil_pairs.as_ref().or(dapg_pairs.as_ref());
            metrics = Some(learner.try_update_policy(shaped.as_deref().unwrap_or(&batch), pairs)?);
        }

        // Policy k+1 out; evaluation of k and sampling of k+1 share the queue.
        let v_next = ku + 1;
        publish_policy(&learner, v_next)?;
        // Consecutive values give the iteration period (sampling through the next policy).
        row.insert(
            "time_policy_published".into(),
            json!(t_run.elapsed().as_secs_f64()),
        );
        let t_eval = Instant::now();
        q.pending.extend(evals.iter().map(|&i| (v_next, i)));
        if k + 1 < end {
            q.pending.extend(
                train_items(rc.seed, k + 1, train_n)
                    .into_iter()
                    .map(|i| (v_next, i)),
            );
        }
        t_sampling = Instant::now();

        // 7. The baseline fit on a second thread while 8. the evaluation (and k+1's sampling)
        // runs: V is first needed by k+1's advantages, so the actors need not wait for it.
        eval.clear();
        let (fitted, pumped) = std::thread::scope(|scope| {
            let fit = scope.spawn(|| {
                if let Some(m) = metrics.as_mut() {
                    learner.fit_baseline(m);
                }
            });
            let pumped = (|| -> Result<bool> {
                while eval.len() < evals.len() {
                    if !pump(
                        &mut q,
                        &mut train,
                        &mut eval,
                        &mut got_labels,
                        ku + 1,
                        v_next,
                    )? {
                        return Ok(false);
                    }
                }
                Ok(true)
            })();
            (fit.join(), pumped)
        });
        if fitted.is_err() {
            bail!("learner: the baseline fit of iteration {k} panicked");
        }
        if !pumped? {
            return Ok(());
        }
        if let Some(m) = &metrics {
            merge_into(&mut row, serde_json::to_value(m)?);
            if shaped.is_some() {
                report_true_returns(&mut row, m.stoc_pol_mean, &batch);
            }
        }
        let mut done = vec![];
        let mut eval_div = 0;
        for (_, e) in std::mem::take(&mut eval) {
            match e {
                Some(t) => done.push(t),
                None => eval_div += 1,
            }
        }
        let (score, success) = eval_stats(&done, cfg.success_threshold);
        row.insert("eval_score".into(), json!(score));
        row.insert("eval_success".into(), json!(success));
        row.insert("eval_diverged".into(), json!(eval_div));
        row.insert(
            "eval_env_steps".into(),
            json!(done.iter().map(Trajectory::len).sum::<usize>()),
        );
        row.insert("time_eval".into(), json!(t_eval.elapsed().as_secs_f64()));
        row.insert(
            "time_iteration".into(),
            json!(t_iter.elapsed().as_secs_f64()),
        );

        if score > best_score && !done.is_empty() {
            best_score = score;
            best_policy = Some(learner.policy().to_json_string());
        }
        // The row as JSON on `metrics`, for a supervisor or `iox2`; best effort.
        if let Err(e) = serde_json::to_string(&row)
            .map_err(anyhow::Error::from)
            .and_then(|j| Ok(metrics_pub.send(&j)?))
            .and_then(|_| {
                metrics_ev
                    .notify()
                    .map(|_| ())
                    .map_err(|e| ioerr("notify", &e))
            })
        {
            tracing::warn!("learner: metrics row {k} not published: {e}");
        }
        dir.append_row(&mut rows, row)?;
        dir.write("policy.json", learner.policy().to_json_string().as_bytes())?;
        if let Some(b) = &best_policy {
            dir.write("best_policy.json", b.as_bytes())?;
        }
        // Every iteration, whatever `checkpoint_every` says: the inverse trainer moves on to
        // k+1 once announced, and it can only go back one labelling (crash consistency).
        {
            let ck = Checkpoint {
                iterations_done: k + 1,
                learner: learner.to_bytes(),
                inverse: None, // the inverse trainer keeps its own (inverse.bin)
                state_reward: state_reward.as_ref().map(StateReward::to_bytes),
                best_eval_score: best_score,
                best_policy_json: best_policy.clone(),
                config_toml: config_toml.clone(),
            };
            dir.write(CHECKPOINT, &ck.to_bytes())?;
        }
        tracing::info!("learner: iteration {k} done: eval {score:.1} ({success:.1} %)");
        if rc.inverse_model() && k + 1 < end {
            announce(ku + 1, train_n as u32)?;
        }
    }
    control_pub.send(&Control::Stop)?;
    control_ev.notify().map_err(|e| ioerr("notify", &e))?;
    tracing::info!("learner: run {} finished; Stop sent", cfg.run);
    Ok(())
}
