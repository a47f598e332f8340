//! `soil cluster`: a local distributed run (docs/distributed.md). The run directory is
//! prepared as `soil train` prepares it (resolved `config.toml`, demonstrations in soil's
//! format), then a tokio supervisor starts `soil-learner`, `soil-inverse` (methods with an
//! inverse model) and N `soil-actor` processes found next to the `soil` executable, prefixes
//! their output with their names, shows progress from `metrics.jsonl`, restarts crashed
//! actors, and stops everything on Ctrl-C/SIGTERM or when a learner or inverse trainer fails.

use crate::train::rundir::{check_resume, RunDir, CONFIG};
use crate::train::{serial, Method, RunConfig};
use anyhow::{anyhow, bail, Context, Result};
use indicatif::ProgressBar;
use soil_protocol::wire;
use soil_protocol::wire::frame::{Welcome, WELCOME_LINE};
use soil_protocol::wire::iceoryx2::node::{Node, NodeState, NodeView};
use soil_protocol::wire::iceoryx2::prelude::CallbackProgression;
use soil_protocol::wire::iceoryx2::service::ipc;
use std::collections::VecDeque;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::process::{ExitStatus, Stdio};
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::io::{AsyncBufReadExt, AsyncRead, BufReader};
use tokio::signal::unix::{signal, SignalKind};
use tokio::sync::mpsc;

/// Soil-format copy of pickle demonstrations, in the run directory.
pub const DEMOS: &str = "demos.soil";
/// A crashed actor is restarted at most this many times per [`RESTART_WINDOW`] (by default:
/// an actor that keeps crashing is a bug to show, not to hide).
pub const MAX_RESTARTS: usize = 3;
const RESTART_WINDOW: Duration = Duration::from_secs(60);
/// After the learner finished, the others get this long to see `Stop` and exit.
const FINISH_GRACE: Duration = Duration::from_secs(15);
/// After SIGTERM, this long before SIGKILL.
const TERM_GRACE: Duration = Duration::from_secs(10);

pub struct Options<'a> {
    pub out: &'a Path,
    pub resume: bool,
    pub actors: usize,
    /// Environments per actor process.
    pub envs: usize,
    pub quiet: bool,
    /// Restarts of one actor allowed within a minute before the run stops ([`MAX_RESTARTS`];
    /// `soil bench soak` kills actors on purpose and raises it).
    pub max_restarts: usize,
    /// Endpoints the host bridge's hub listens on for worker hosts (`soil actors`); none: no
    /// bridge, nothing listens.
    pub listen: Vec<String>,
    /// Certificates for the bridge's mutual TLS (`soil certs`).
    pub tls: Option<PathBuf>,
    /// The run id (default: a fresh one; with `listen`, the one a resumed run had).
    pub run_id: Option<String>,
    /// Plain TCP `listen` endpoints beyond loopback are allowed (a trusted network).
    pub insecure_tcp: bool,
}

/// The run id of a run that listens for worker hosts, kept in its run directory so that a
/// resumed run has the same one and the worker hosts rejoin it.
pub const RUN_ID: &str = "run-id";

/// `--actors`: a number, or `auto` (the machine's cores).
pub fn parse_actors(s: &str) -> Result<usize, String> {
    if s == "auto" {
        return Ok(std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1));
    }
    match s.parse::<usize>() {
        Ok(0) => Err("at least one actor".into()),
        Ok(n) => Ok(n),
        Err(e) => Err(format!("{e} (a number or `auto`)")),
    }
}

/// The directory the `soil-*` binaries are taken from: the running executable's.
pub(crate) fn bin_dir() -> Result<PathBuf> {
    let exe = std::env::current_exe().context("locating the soil executable")?;
    Ok(exe
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_else(|| PathBuf::from(".")))
}

/// `soil-bridge`, next to the soil executable.
pub fn bridge_binary() -> Result<PathBuf> {
    binary(&bin_dir()?, "soil-bridge")
}

pub(crate) fn binary(dir: &Path, name: &str) -> Result<PathBuf> {
    let p = dir.join(name);
    if !p.is_file() {
        bail!(
            "{name} not found next to soil ({}); build it with `cargo build --release` (it builds soil-learner, soil-inverse and soil-actor too)",
            p.display()
        );
    }
    Ok(p)
}

/// Removes the stale resources of dead iceoryx2 nodes (all of them, or only those of `pids`);
/// returns the nodes of `pids` still found (alive or not removable).
pub fn clean_dead_nodes(pids: Option<&[u32]>) -> Vec<String> {
    let left = clean_pass(pids, None);
    // A second look at the nodes that only iceoryx2's leftover tags kept
    // (wire::remove_blocking_tags).
    let unblocked: Vec<u128> = left
        .iter()
        .filter(|(_, _, blocked)| *blocked)
        .map(|&(id, _, _)| id)
        .filter(|&id| wire::remove_blocking_tags(id) > 0)
        .collect();
    let still: Vec<u128> = if unblocked.is_empty() {
        vec![]
    } else {
        clean_pass(pids, Some(&unblocked))
            .into_iter()
            .map(|(id, _, _)| id)
            .collect()
    };
    left.into_iter()
        .filter(|(id, _, _)| !unblocked.contains(id) || still.contains(id))
        .map(|(_, s, _)| s)
        .collect()
}

/// One listing: removes the dead nodes (of `pids`, or all; of `only`, where given) and
/// returns the ids and descriptions of those left ("dead <name>", and "alive <name>" of
/// `pids`), and whether leftover tags may be what keeps a dead one
/// (`wire::blocked_by_leftovers`).
fn clean_pass(pids: Option<&[u32]>, only: Option<&[u128]>) -> Vec<(u128, String, bool)> {
    let mut left = vec![];
    let _ = Node::<ipc::Service>::list(wire::config(), |state| {
        let (alive, details, id) = match &state {
            NodeState::Alive(v) => (true, v.details().clone(), v.id().value()),
            NodeState::Dead(v) => (false, v.details().clone(), v.id().value()),
            _ => return CallbackProgression::Continue,
        };
        if only.is_some_and(|ids| !ids.contains(&id)) {
            return CallbackProgression::Continue;
        }
        let pid = details.as_ref().map(|d| d.process_id().value() as u32);
        let ours = match (pids, pid) {
            (None, _) => true,
            (Some(ps), Some(p)) => ps.contains(&p),
            (Some(_), None) => false,
        };
        if !ours {
            return CallbackProgression::Continue;
        }
        let name = details.map(|d| d.name().to_string()).unwrap_or_default();
        if let NodeState::Dead(v) = state {
            if let Err(e) = v.try_remove_stale_resources() {
                left.push((id, format!("dead {name}"), wire::blocked_by_leftovers(&e)));
            }
        } else if alive && pids.is_some() {
            left.push((id, format!("alive {name}"), false));
        }
        CallbackProgression::Continue
    });
    left
}

/// The processes read soil's demo format only: a hand_dapg pickle is converted to `soil_copy`
/// and that path returned (for `--demos`); a soil-format file is read from the config (None).
pub(crate) fn demos_for_processes(cfg: &RunConfig, soil_copy: &Path) -> Result<Option<PathBuf>> {
    if !cfg.method.uses_demos() {
        return Ok(None);
    }
    let Some(path) = &cfg.demos else {
        bail!(
            "method {} needs demonstrations (--demos FILE)",
            cfg.method.name()
        );
    };
    let set = serial::load_demos(cfg)?.expect("method uses demos");
    let is_pickle = std::fs::read(path)
        .map(|b| b.first() == Some(&0x80))
        .unwrap_or(false);
    if !is_pickle {
        return Ok(None);
    }
    set.write(soil_copy)
        .with_context(|| format!("writing {}", soil_copy.display()))?;
    Ok(Some(soil_copy.to_path_buf()))
}

/// Prepares the run directory and runs the cluster until the learner is done.
pub fn run(cfg: RunConfig, opt: Options) -> Result<()> {
    let bins = bin_dir()?;
    let learner = binary(&bins, "soil-learner")?;
    let inverse = if cfg.method.inverse_model() {
        Some(binary(&bins, "soil-inverse")?)
    } else {
        None
    };
    let actor = binary(&bins, "soil-actor")?;
    let dir = RunDir::create(opt.out)?;
    let toml = cfg.to_toml();
    let resume = dir.has_checkpoint();
    if resume {
        if !opt.resume {
            bail!(
                "{} already holds a run; pass --resume to continue it, or choose another --out",
                opt.out.display()
            );
        }
        let saved = std::fs::read_to_string(dir.path(CONFIG)).unwrap_or_default();
        check_resume(opt.out, &saved, &toml)?;
    }
    // The learner process reads the run's config from here (and checks it against its checkpoint).
    dir.write(CONFIG, toml.as_bytes())?;
    let demos_arg = demos_for_processes(&cfg, &dir.path(DEMOS))?;

    let saved_id = std::fs::read_to_string(dir.path(RUN_ID))
        .ok()
        .map(|s| s.trim().to_string())
        // on --resume, even one stopped before its first checkpoint: the worker hosts wait
        // for this id
        .filter(|s| opt.resume && !s.is_empty() && !opt.listen.is_empty());
    let run_id = match (&opt.run_id, saved_id) {
        (Some(id), _) => id.clone(),
        (None, Some(id)) => id,
        (None, None) => format!(
            "{}-{}-s{}-{}",
            cfg.task,
            cfg.method.name(),
            cfg.seed,
            wire::now_ns() % 1_000_000_000_000
        ),
    };
    wire::Run::new(&run_id).map_err(|e| anyhow!("--run-id: {e}"))?;
    dir.write(RUN_ID, format!("{run_id}\n").as_bytes())?;
    let config = dir.path(CONFIG);
    let task = cfg.task;
    let dims = format!("{},{}", task.obs_dim(), task.act_dim());
    let mut specs = vec![];
    {
        let mut a: Vec<String> = vec![
            "--run".into(),
            run_id.clone(),
            "--task-dims".into(),
            dims.clone(),
        ];
        a.extend([
            "--success-threshold".into(),
            task.success_threshold().to_string(),
        ]);
        a.extend(["--config".into(), config.display().to_string()]);
        if let Some(d) = &demos_arg {
            a.extend(["--demos".into(), d.display().to_string()]);
        }
        if resume {
            a.push("--resume".into());
        }
        specs.push(Spec {
            name: "learner".into(),
            role: Role::Learner,
            program: learner,
            args: a,
        });
    }
    if let Some(inv) = inverse {
        let mut a: Vec<String> = vec![
            "--run".into(),
            run_id.clone(),
            "--task-dims".into(),
            dims.clone(),
        ];
        a.extend(["--config".into(), config.display().to_string()]);
        if let Some(d) = &demos_arg {
            a.extend(["--demos".into(), d.display().to_string()]);
        }
        specs.push(Spec {
            name: "inverse".into(),
            role: Role::Inverse,
            program: inv,
            args: a,
        });
    }
    // The learner-side variant travels to every actor as its `env.*` keys.
    let env_args: Vec<String> = cfg
        .env
        .to_assignments()
        .into_iter()
        .flat_map(|kv| ["--env".to_string(), kv])
        .collect();
    if !opt.listen.is_empty() {
        let mut a: Vec<String> = vec![
            "hub".into(),
            "--run".into(),
            run_id.clone(),
            "--task".into(),
            task.name().to_string(),
        ];
        for ep in &opt.listen {
            a.extend(["--listen".into(), ep.clone()]);
        }
        for kv in cfg.env.to_assignments() {
            a.extend(["--env".into(), kv]);
        }
        if let Some(t) = &opt.tls {
            a.extend(["--tls".into(), t.display().to_string()]);
        }
        if opt.insecure_tcp {
            a.push("--insecure-tcp".into());
        }
        specs.push(Spec {
            name: "bridge".into(),
            role: Role::Bridge,
            program: binary(&bins, "soil-bridge")?,
            args: a,
        });
    }
    for i in 0..opt.actors {
        let mut a = vec![
            "--run".into(),
            run_id.clone(),
            "--task".into(),
            task.name().to_string(),
            "--actor-id".into(),
            i.to_string(),
            "--envs".into(),
            opt.envs.to_string(),
        ];
        a.extend(env_args.iter().cloned());
        specs.push(Spec {
            name: format!("actor-{i}"),
            role: Role::Actor,
            program: actor.clone(),
            args: a,
        });
    }
    eprintln!("run id {run_id} (run directory {})", opt.out.display());
    if let Some(ep) = opt.listen.first() {
        eprintln!(
            "worker hosts join with: soil actors --connect {ep} --run {run_id} --actors <N>{}",
            if opt.tls.is_some() {
                " --tls <DIR with ca.pem and the host's certificate>"
            } else {
                ""
            }
        );
    }
    eprintln!(
        "join from another shell with: {} --run {run_id} --task {} --actor-id <N ≥ {}> --envs 1{}",
        actor.display(),
        task.name(),
        opt.actors,
        env_args
            .iter()
            .map(|a| if a == "--env" {
                " --env".to_string()
            } else {
                format!(" '{a}'")
            })
            .collect::<String>()
    );
    let iterations = if cfg.method == Method::Bc {
        1
    } else {
        cfg.iterations
    };
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("starting the tokio runtime")?;
    let out = opt.out.to_path_buf();
    let quiet = opt.quiet;
    rt.block_on(supervise(
        specs,
        Until::Learner {
            metrics: dir.path("metrics.jsonl"),
            iterations,
            out,
        },
        quiet,
        opt.max_restarts,
    ))
}

/// `soil actors`: a worker host of a run on another host.
pub struct ActorsOptions {
    pub connect: Vec<String>,
    pub run: String,
    pub actors: usize,
    pub envs: usize,
    pub tls: Option<PathBuf>,
    /// This host's name (default: the machine's).
    pub host: Option<String>,
    pub max_restarts: usize,
}

/// Starts the worker bridge, and this host's actors once the learner host has welcomed it;
/// restarts crashed actors and a crashed bridge; ends when the run's `Stop` has ended the
/// actors, or on Ctrl-C.
pub fn actors(opt: ActorsOptions) -> Result<()> {
    if opt.actors == 0 || opt.actors > 100 {
        bail!("--actors: 1 to 100 actors per host");
    }
    let bins = bin_dir()?;
    let bridge = binary(&bins, "soil-bridge")?;
    let actor = binary(&bins, "soil-actor")?;
    let mut a: Vec<String> = vec![
        "worker".into(),
        "--run".into(),
        opt.run.clone(),
        "--actors".into(),
        opt.actors.to_string(),
    ];
    for ep in &opt.connect {
        a.extend(["--connect".into(), ep.clone()]);
    }
    if let Some(t) = &opt.tls {
        a.extend(["--tls".into(), t.display().to_string()]);
    }
    if let Some(h) = &opt.host {
        a.extend(["--host".into(), h.clone()]);
    }
    let specs = vec![Spec {
        name: "bridge".into(),
        role: Role::Bridge,
        program: bridge,
        args: a,
    }];
    let (run, n, envs) = (opt.run.clone(), opt.actors, opt.envs);
    let make = move |w: &Welcome| -> Vec<Spec> {
        (0..n)
            .map(|i| {
                let id = w.first_actor + i as u32;
                let mut a = vec![
                    "--run".to_string(),
                    run.clone(),
                    "--task".into(),
                    w.task.clone(),
                    "--actor-id".into(),
                    id.to_string(),
                    "--envs".into(),
                    envs.to_string(),
                ];
                for kv in &w.env {
                    a.extend(["--env".into(), kv.clone()]);
                }
                Spec {
                    name: format!("actor-{id}"),
                    role: Role::Actor,
                    program: actor.clone(),
                    args: a,
                }
            })
            .collect()
    };
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("starting the tokio runtime")?;
    rt.block_on(supervise(
        specs,
        Until::Actors {
            make: Box::new(make),
        },
        true,
        opt.max_restarts,
    ))
}

/// When a supervised set of processes is done.
enum Until {
    /// `soil cluster`: when the learner exits; progress from its metrics rows.
    Learner {
        metrics: PathBuf,
        iterations: usize,
        out: PathBuf,
    },
    /// `soil actors`: the actors start when the bridge is welcomed, and the set is done when
    /// they have all exited cleanly (the learner's `Stop`).
    Actors { make: MakeActors },
}

/// The actor processes of a worker host, once its welcome says what they run.
type MakeActors = Box<dyn Fn(&Welcome) -> Vec<Spec>>;

#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Role {
    Learner,
    Inverse,
    Actor,
    /// The host bridge (`soil-bridge`): restarted like an actor.
    Bridge,
}

struct Spec {
    name: String,
    role: Role,
    program: PathBuf,
    args: Vec<String>,
}

/// Where lines go: above the progress bar when there is one.
#[derive(Clone)]
struct Out(Option<ProgressBar>);

impl Out {
    fn line(&self, s: &str) {
        match &self.0 {
            Some(pb) => pb.println(s),
            None => eprintln!("{s}"),
        }
    }
}

struct Running {
    pid: Option<u32>,
    /// When this child was last (re)started by a crash, oldest first.
    restarts: VecDeque<Instant>,
}

/// Where a child's exit and (the bridge's) welcome line go.
struct Channels {
    exits: mpsc::UnboundedSender<(usize, std::io::Result<ExitStatus>)>,
    welcome: mpsc::UnboundedSender<String>,
}

fn spawn(i: usize, spec: &Spec, out: &Out, ch: &Channels) -> Result<u32> {
    let mut child = tokio::process::Command::new(&spec.program)
        .args(&spec.args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .kill_on_drop(true)
        .spawn()
        .with_context(|| format!("starting {} ({})", spec.name, spec.program.display()))?;
    let pid = child
        .id()
        .ok_or_else(|| anyhow!("{} exited at once", spec.name))?;
    let prefix: Arc<str> = format!("[{}]", spec.name).into();
    fn pump<R: AsyncRead + Unpin + Send + 'static>(
        r: R,
        prefix: Arc<str>,
        out: Out,
        welcome: Option<mpsc::UnboundedSender<String>>,
    ) -> tokio::task::JoinHandle<()> {
        tokio::spawn(async move {
            let mut lines = BufReader::new(r).lines();
            while let Ok(Some(l)) = lines.next_line().await {
                if let (Some(tx), Some(json)) = (&welcome, l.strip_prefix(WELCOME_LINE)) {
                    let _ = tx.send(json.trim().to_string());
                }
                out.line(&format!("{prefix} {l}"));
            }
        })
    }
    let welcome = (spec.role == Role::Bridge).then(|| ch.welcome.clone());
    let h1 = child
        .stdout
        .take()
        .map(|s| pump(s, prefix.clone(), out.clone(), welcome));
    let h2 = child
        .stderr
        .take()
        .map(|s| pump(s, prefix.clone(), out.clone(), None));
    let tx = ch.exits.clone();
    tokio::spawn(async move {
        let s = child.wait().await;
        // the last lines before the exit is reported
        for h in [h1, h2].into_iter().flatten() {
            let _ = tokio::time::timeout(Duration::from_secs(2), h).await;
        }
        let _ = tx.send((i, s));
    });
    out.line(&format!("[soil] started {} (pid {pid})", spec.name));
    Ok(pid)
}

fn send_signal(pid: u32, sig: libc::c_int) {
    // SAFETY: kill(2) on a child we spawned and have not yet seen exit.
    unsafe {
        libc::kill(pid as libc::pid_t, sig);
    }
}

fn describe(s: &std::io::Result<ExitStatus>) -> String {
    match s {
        Ok(s) => s.to_string(),
        Err(e) => format!("an unknown status ({e})"),
    }
}

/// Tails `metrics.jsonl`: the rows not shown yet.
struct Tail {
    path: PathBuf,
    shown: usize,
}

impl Tail {
    fn new_rows(&mut self) -> Vec<serde_json::Value> {
        let Ok(text) = std::fs::read_to_string(&self.path) else {
            return vec![];
        };
        let complete: Vec<&str> = text
            .split_inclusive('\n')
            .filter(|l| l.ends_with('\n'))
            .collect();
        if complete.len() < self.shown {
            self.shown = complete.len(); // a resume truncated rows past the checkpoint
        }
        let rows = complete[self.shown..]
            .iter()
            .filter_map(|l| serde_json::from_str(l.trim()).ok())
            .collect();
        self.shown = complete.len();
        rows
    }
}

async fn supervise(
    mut specs: Vec<Spec>,
    until: Until,
    quiet: bool,
    max_restarts: usize,
) -> Result<()> {
    let (metrics, iterations, out_dir) = match &until {
        Until::Learner {
            metrics,
            iterations,
            out,
        } => (Some(metrics.clone()), *iterations, Some(out.clone())),
        Until::Actors { .. } => (None, 0, None),
    };
    let bar = if !quiet && metrics.is_some() && std::io::stderr().is_terminal() {
        let pb = crate::progress::bar(iterations, "iterations");
        Some(pb)
    } else {
        None
    };
    let out = Out(bar.clone());
    let stale = clean_dead_nodes(None);
    if !stale.is_empty() {
        // Most are nameless leftovers of killed processes; the count is what costs (every
        // look for dead nodes lists them, wire::Reaper paces the looks).
        let named: Vec<&String> = stale
            .iter()
            .filter(|s| s.trim() != "dead")
            .take(5)
            .collect();
        tracing::warn!(
            "{} stale iceoryx2 node entries of crashed processes could not be removed{}",
            stale.len(),
            if named.is_empty() {
                String::new()
            } else {
                format!(", e.g. {named:?}")
            }
        );
    }
    // On resume, the rows already there are not shown again.
    let mut tail = metrics.map(|path| Tail { path, shown: 0 });
    let done = tail.as_mut().map(|t| t.new_rows().len()).unwrap_or(0);
    if let Some(pb) = &bar {
        pb.set_position(done as u64);
    }
    let (tx, mut rx) = mpsc::unbounded_channel();
    let (wtx, mut welcome_rx) = mpsc::unbounded_channel();
    let ch = Channels {
        exits: tx,
        welcome: wtx,
    };
    let mut running: Vec<Running> = vec![];
    let mut all_pids: Vec<u32> = vec![];
    let mut failure: Option<String> = None;
    for (i, s) in specs.iter().enumerate() {
        match spawn(i, s, &out, &ch) {
            Ok(pid) => {
                all_pids.push(pid);
                running.push(Running {
                    pid: Some(pid),
                    restarts: VecDeque::new(),
                });
            }
            Err(e) => {
                failure = Some(format!("{e:#}"));
                break;
            }
        }
    }
    let mut tick = tokio::time::interval(Duration::from_millis(500));
    let mut sigint = signal(SignalKind::interrupt()).context("installing the SIGINT handler")?;
    let mut sigterm = signal(SignalKind::terminate()).context("installing the SIGTERM handler")?;
    let mut interrupted: Option<libc::c_int> = None;
    let mut finished = false;
    let show = |tail: &mut Option<Tail>| {
        let Some(tail) = tail else { return };
        for r in tail.new_rows() {
            let f = |k: &str| r.get(k).and_then(|v| v.as_f64()).unwrap_or(f64::NAN);
            let k = r.get("iteration").and_then(|v| v.as_u64()).unwrap_or(0);
            let line = format!(
                "[soil] iteration {k}: eval success {:.1} %, eval score {:.2}",
                f("eval_success"),
                f("eval_score")
            );
            match &bar {
                Some(pb) => {
                    pb.set_position(k + 1);
                    pb.println(line);
                }
                None => eprintln!("{line}"),
            }
        }
    };
    let actors_started = |specs: &[Spec]| specs.iter().any(|s| s.role == Role::Actor);

    if failure.is_none() {
        loop {
            tokio::select! {
                _ = tick.tick() => show(&mut tail),
                _ = sigint.recv() => { interrupted = Some(libc::SIGINT); out.line("[soil] interrupted; stopping"); break; }
                _ = sigterm.recv() => { interrupted = Some(libc::SIGTERM); out.line("[soil] terminated; stopping"); break; }
                Some(json) = welcome_rx.recv() => {
                    let Until::Actors { make } = &until else { continue };
                    if actors_started(&specs) {
                        continue; // a restarted bridge: the actors keep running
                    }
                    let w: Welcome = match serde_json::from_str(&json) {
                        Ok(w) => w,
                        Err(e) => { failure = Some(format!("the bridge's welcome {json:?}: {e}")); break; }
                    };
                    out.line(&format!("[soil] joined: task {}, actor ids {}..", w.task, w.first_actor));
                    // a restarted bridge asks for the same ids
                    if let Some(b) = specs.iter_mut().find(|s| s.role == Role::Bridge) {
                        b.args.extend(["--first-actor".into(), w.first_actor.to_string()]);
                    }
                    for spec in make(&w) {
                        let i = specs.len();
                        specs.push(spec);
                        match spawn(i, &specs[i], &out, &ch) {
                            Ok(pid) => {
                                all_pids.push(pid);
                                running.push(Running { pid: Some(pid), restarts: VecDeque::new() });
                            }
                            Err(e) => { failure = Some(format!("{e:#}")); break; }
                        }
                    }
                    if failure.is_some() { break; }
                }
                Some((i, status)) = rx.recv() => {
                    running[i].pid = None;
                    let spec = &specs[i];
                    let ok = matches!(&status, Ok(s) if s.success());
                    match spec.role {
                        Role::Learner if ok => { finished = true; break; }
                        Role::Learner | Role::Inverse if !ok => {
                            failure = Some(format!("soil-{} exited with {}", spec.name, describe(&status)));
                            break;
                        }
                        Role::Learner | Role::Inverse => out.line("[soil] inverse exited (0) before the learner"),
                        // soil actors: the bridge ends cleanly only after the run's Stop (or a
                        // signal); crashed actors are not restarted after that
                        Role::Bridge if ok && matches!(until, Until::Actors { .. }) => {
                            out.line("[soil] bridge exited (0): the run is over for this host");
                            finished = true;
                            break;
                        }
                        Role::Actor | Role::Bridge if ok => {
                            out.line(&format!("[soil] {} exited (0)", spec.name));
                            // soil actors: the run's Stop ended every actor
                            let actors_left = specs.iter().zip(&running)
                                .any(|(s, r)| s.role == Role::Actor && r.pid.is_some());
                            if matches!(until, Until::Actors { .. }) && actors_started(&specs) && !actors_left {
                                finished = true;
                                break;
                            }
                        }
                        Role::Actor | Role::Bridge => {
                            let now = Instant::now();
                            let r = &mut running[i].restarts;
                            while r.front().is_some_and(|t| now.duration_since(*t) > RESTART_WINDOW) {
                                r.pop_front();
                            }
                            if r.len() >= max_restarts {
                                failure = Some(format!(
                                    "soil-{} exited with {} ({} restarts within {}s already)",
                                    spec.name, describe(&status), max_restarts, RESTART_WINDOW.as_secs()
                                ));
                                break;
                            }
                            r.push_back(now);
                            out.line(&format!("[soil] {} exited with {}; restarting it", spec.name, describe(&status)));
                            match spawn(i, spec, &out, &ch) {
                                Ok(pid) => { all_pids.push(pid); running[i].pid = Some(pid); }
                                Err(e) => { failure = Some(format!("{e:#}")); break; }
                            }
                        }
                    }
                }
            }
        }
    }

    // Stop the others: after the learner is done they see Stop and exit on their own.
    let mut stop_failure: Option<String> = None;
    let live = |running: &[Running]| running.iter().filter(|r| r.pid.is_some()).count();
    if finished && live(&running) > 0 {
        stop_failure = wait_for(&specs, &mut running, &mut rx, FINISH_GRACE)
            .await
            .or(stop_failure);
    }
    if live(&running) > 0 {
        for r in &running {
            if let Some(pid) = r.pid {
                send_signal(pid, libc::SIGTERM);
            }
        }
        stop_failure = wait_for(&specs, &mut running, &mut rx, TERM_GRACE)
            .await
            .or(stop_failure);
    }
    if live(&running) > 0 {
        for (i, r) in running.iter().enumerate() {
            if let Some(pid) = r.pid {
                out.line(&format!(
                    "[soil] {} did not stop; killing it",
                    specs[i].name
                ));
                send_signal(pid, libc::SIGKILL);
            }
        }
        let _ = wait_for(&specs, &mut running, &mut rx, TERM_GRACE).await;
    }
    show(&mut tail);
    if let Some(pb) = &bar {
        pb.finish_and_clear();
    }
    let left = clean_dead_nodes(Some(&all_pids));
    if !left.is_empty() {
        tracing::warn!("iceoryx2 nodes left behind: {left:?}");
    }
    let resume_hint = match &out_dir {
        Some(d) => format!(
            "continue with `soil cluster --resume --out {}` and the same options",
            d.display()
        ),
        None => "start `soil actors` again to rejoin".to_string(),
    };
    if let Some(f) = failure {
        let what = if out_dir.is_some() {
            "the run"
        } else {
            "this host's actors"
        };
        bail!("{f}; stopped {what} ({resume_hint})");
    }
    if let Some(f) = stop_failure {
        bail!("{f}");
    }
    if let Some(signal) = interrupted {
        return Err(crate::interrupt::Interrupted {
            signal,
            message: format!("stopped by a signal; {resume_hint}"),
        }
        .into());
    }
    match &out_dir {
        Some(d) => eprintln!("[soil] run finished: {}", d.display()),
        None => eprintln!("[soil] the run said Stop; this host's actors are done"),
    }
    Ok(())
}

type Exits = mpsc::UnboundedReceiver<(usize, std::io::Result<ExitStatus>)>;

/// Waits up to `d` for the running children to exit; a failure other than dying of our
/// SIGTERM/SIGKILL is returned.
async fn wait_for(
    specs: &[Spec],
    running: &mut [Running],
    rx: &mut Exits,
    d: Duration,
) -> Option<String> {
    let deadline = tokio::time::Instant::now() + d;
    let mut failed = None;
    while running.iter().any(|r| r.pid.is_some()) {
        match tokio::time::timeout_at(deadline, rx.recv()).await {
            Ok(Some((i, s))) => {
                running[i].pid = None;
                if !matches!(&s, Ok(s) if s.success()) && !stop_failure_ok(&s) {
                    failed = Some(format!(
                        "soil-{} exited with {} while stopping",
                        specs[i].name,
                        describe(&s)
                    ));
                }
            }
            _ => break,
        }
    }
    failed
}

/// A child that died of SIGTERM/SIGKILL while we were stopping it.
fn stop_failure_ok(s: &std::io::Result<ExitStatus>) -> bool {
    use std::os::unix::process::ExitStatusExt;
    matches!(s, Ok(s) if matches!(s.signal(), Some(libc::SIGTERM) | Some(libc::SIGKILL)))
}
