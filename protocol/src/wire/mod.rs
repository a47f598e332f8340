//! The shared-memory wire between soil's processes (docs/distributed.md): iceoryx2 service
//! names and QoS, the `#[repr(C)]` headers of the zero-copy payloads, the postcard control
//! messages, and the functions that move a [`Trajectory`](crate::Trajectory) or a
//! [`GaussianPolicy`](soil_nn::GaussianPolicy) in and out of a loaned sample.
//!
//! Every process of a run opens its services through [`Run`], so they all use the same names
//! (`soil/<run>/<service>` plus `soil/<run>/<service>/ev`, its doorbell), the same QoS and the
//! same attributes: each service is created with `soil.protocol = PROTOCOL_VERSION` and
//! `soil.run = <run id>` and opened with an `AttributeVerifier` that requires both, so a
//! process of another build or another run is refused with a [`WireError`] that names the
//! service and both versions. All nodes are built with [`config`], one in-code iceoryx2
//! configuration, so the current directory (iceoryx2 looks for `./config/iceoryx2.toml`) can
//! never put two processes of a run in different domains.
//!
//! | service | payload | publisher → subscribers |
//! |---|---|---|
//! | `policy` | [`PolicyHeader`] + `[f64]` (θ, in_shift, in_scale, out_shift, out_scale); history 1 | learner → actors |
//! | `requests` | postcard [`ActorMsg`] | actors → learner |
//! | `work` | postcard [`Assign`] | learner → actors |
//! | `trajectories` | [`TrajHeader`] + `[f32]` (obs (T+1)×n, actions T×m, rewards T, goal flags T) | actors → learner, inverse |
//! | `labels` | [`LabelsHeader`] + `[f64]` | inverse → learner |
//! | `control` | postcard [`Control`] | learner → all |
//! | `metrics` | postcard rows (the learner's type) | learner → supervisor, `iox2` |
//!
//! Between hosts, the host bridge carries `policy`, `work`, `control`, `requests` and
//! `trajectories` as [`frame`] envelopes over zenoh.
//!
//! What the notes (`shared/spec/iceoryx2-notes.md`) made us do, and where:
//! * QoS sized for [`MAX_ACTORS`] (iceoryx2's defaults allow 2 publishers and 20 nodes), in
//!   [`ServiceKind::qos`];
//! * no service ever blocks a sender indefinitely: lossless services refuse overflow and give
//!   a stuck receiver [`BACKPRESSURE_TIMEOUT`] before its sample is dropped (§5, §8);
//! * static data segments sized for the largest payload, so queued samples survive their
//!   publisher (§4);
//! * a doorbell event service beside every data service, with [`DEAD_NOTIFIER_EVENT`] sent to
//!   listeners when a dead notifier is cleaned up (§7, §8).
//!
//! History is only delivered by the publisher, on `send` or `update_connections` (§6): the
//! policy publisher must call `update_connections()` when the number of policy subscribers
//! changes, or a late actor waits for the next version.

mod error;
pub mod frame;
mod headers;
mod labels;
mod msg;
mod policy;
mod services;
mod traj;

#[cfg(test)]
mod tests;

pub use error::WireError;
pub use headers::{LabelsHeader, MsgHeader, PolicyHeader, TrajHeader, MAX_POLICY_LAYERS};
pub use labels::{read_labels, send_labels};
pub use msg::{
    decode as decode_message, ActorMsg, Assign, Control, MsgPublisher, MsgSubscriber, MAX_MSG_BYTES,
};
pub use policy::{
    policy_header, policy_payload_len, read_policy, send_policy, write_policy, ACTIVATION_RELU,
    ACTIVATION_TANH,
};
pub use services::{
    Channel, LabelsChannel, MsgChannel, PolicyChannel, Qos, Run, ServiceKind, TrajChannel,
    ATTR_PROTOCOL, ATTR_RUN, MAX_RUN_ID_LEN,
};
pub use traj::{
    read_trajectory, send_diverged, send_trajectory, traj_header, traj_payload_len,
    write_trajectory, Episode, MAX_TRAJ_PAYLOAD_LEN,
};

/// Re-exported so that every crate of soil names the same iceoryx2.
pub use iceoryx2;

use iceoryx2::config::Config;
use iceoryx2::node::{Node, NodeBuilder};
use iceoryx2::prelude::{LogLevel, NodeName};
use iceoryx2::service::Service;
use std::sync::OnceLock;
use std::time::Duration;

/// The version of this wire contract: service layout, QoS, header layouts and message
/// encodings. Bump it (and the `.vN` of a changed header's type name) on any change.
pub const PROTOCOL_VERSION: u32 = 2;

/// The largest number of actor processes of one run the services are sized for.
pub const MAX_ACTORS: usize = 64;
/// Room for the learner, the inverse trainer, a supervisor and `iox2` tools.
pub const SPARE_NODES: usize = 8;
/// `max_nodes` of every service.
pub const MAX_NODES: usize = MAX_ACTORS + SPARE_NODES;

/// The largest episode, observation and action sizes of the four tasks (trajectory segments
/// are static, sized for these).
pub const MAX_STEPS: usize = 200;
pub const MAX_OBS_DIM: usize = 46;
pub const MAX_ACT_DIM: usize = 30;

/// The event id every doorbell service delivers to its listeners when a dead notifier (a
/// crashed process) is cleaned up.
pub const DEAD_NOTIFIER_EVENT: usize = 254;

/// How long a sender of a lossless service retries for a receiver whose buffer is full before
/// it drops that receiver's copy (notes §5: "bounded retry").
pub const BACKPRESSURE_TIMEOUT: Duration = Duration::from_millis(200);

/// The environment variable naming the iceoryx2 domain of a process (see [`config`]).
pub const DOMAIN_ENV: &str = "SOIL_IOX2_DOMAIN";

/// The iceoryx2 configuration of every soil process: the built-in defaults, built in code so
/// that no config file (`./config/iceoryx2.toml`, `~/.config/iceoryx2/`, `/etc/iceoryx2/`)
/// is consulted and processes started from different directories share one domain.
///
/// `SOIL_IOX2_DOMAIN=<name>` ([`DOMAIN_ENV`]) puts a process in its own domain: file prefix
/// `soil_<name>_` and root path `/tmp/iceoryx2/soil-<name>/`, so it shares no segment,
/// service or node with processes of another domain. That is how one machine plays several
/// hosts (the host bridge's tests, docs/distributed.md); an invalid name is reported and the
/// default domain used. [`domain`] says which one a process is in.
pub fn config() -> &'static Config {
    static CONFIG: OnceLock<Config> = OnceLock::new();
    CONFIG.get_or_init(|| {
        let mut cfg = Config::default();
        if let Some(name) = domain() {
            if let Err(e) = apply_domain(&mut cfg, &name) {
                eprintln!("{DOMAIN_ENV}={name:?}: {e}; using the default domain");
            }
        }
        cfg
    })
}

/// The domain named by [`DOMAIN_ENV`], if any (empty means none).
pub fn domain() -> Option<String> {
    std::env::var(DOMAIN_ENV).ok().filter(|s| !s.is_empty())
}

fn apply_domain(cfg: &mut Config, name: &str) -> Result<(), String> {
    use iceoryx2::prelude::{FileName, Path, SemanticString};
    if name.len() > 32 || !name.chars().all(|c| c.is_ascii_alphanumeric() || c == '-') {
        return Err("a domain name is at most 32 ASCII letters, digits and '-'".into());
    }
    let prefix = format!("soil_{name}_");
    cfg.global.prefix = FileName::new(prefix.as_bytes()).map_err(|e| format!("prefix: {e:?}"))?;
    let root = format!("/tmp/iceoryx2/soil-{name}/");
    cfg.global
        .set_root_path(&Path::new(root.as_bytes()).map_err(|e| format!("root path: {e:?}"))?);
    Ok(())
}

/// iceoryx2's own log level: `IOX2_LOG_LEVEL` if set, else warnings and errors only.
pub fn init_logging() {
    iceoryx2::prelude::set_log_level_from_env_or(LogLevel::Warn);
}

/// Whether log lines on stderr may carry ANSI colour: only on a terminal, and not when
/// `NO_COLOR` is set to anything non-empty (no-color.org). A child of the launcher writes
/// to a pipe, so its lines (and the log files made from them) stay plain text.
pub fn stderr_color() -> bool {
    use std::io::IsTerminal;
    std::env::var_os("NO_COLOR").is_none_or(|v| v.is_empty()) && std::io::stderr().is_terminal()
}

/// `tracing` to stderr for every soil binary: filter from `RUST_LOG` (default info), colour
/// as [`stderr_color`] says.
pub fn init_tracing() {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .with_ansi(stderr_color())
        .with_target(false)
        .init();
}

/// Everything a soil process sets up for logging: [`init_tracing`] and iceoryx2's own level
/// ([`init_logging`]).
pub fn init_process_logging() {
    init_tracing();
    init_logging();
}

/// Every soil process calls this first: whatever the user's umask, nothing it creates (run
/// directories, checkpoints, logs, demo files) is group- or world-writable. iceoryx2's own
/// segments and service files are owner-only already (0600; shared/spec/iceoryx2-notes.md §13).
pub fn restrict_file_modes() {
    // SAFETY: umask(2) cannot fail and has no memory effects; called before any thread starts.
    unsafe {
        let old = libc::umask(0o022);
        libc::umask(old | 0o022);
    }
}

/// Nanoseconds since the Unix epoch (send timestamps; comparable across processes of a host).
pub fn now_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

/// How often a process looks for dead nodes ([`Reaper`]) at most. The listing walks
/// iceoryx2's node directory: 0.01 ms in a clean domain, 280 ms with ~580 leftovers of earlier
/// crashed processes (measured on a 2-core EPYC), so it is not done at every wake-up.
pub const REAP_EVERY: std::time::Duration = std::time::Duration::from_secs(1);

/// The longest wait between two looks, however slow the listing: a dead actor's episodes go
/// to the others at most this late.
pub const REAP_AT_LEAST_EVERY: std::time::Duration = std::time::Duration::from_secs(10);

/// The share of one core the looks may take: after a look that took `c`, the next waits
/// `c / REAP_SHARE` (within [`REAP_EVERY`], [`REAP_AT_LEAST_EVERY`]).
pub const REAP_SHARE: f64 = 0.01;

/// Paces [`reap_dead_nodes`] for a process's loop. Leftovers of crashed processes that
/// cannot be removed are listed again at every look (before [`remove_blocking_tags`] a domain
/// here held ~950), so a fixed 1 s pace took 9 % of a core from a learner waiting on its
/// actors; the pace keeps it within [`REAP_SHARE`] whatever is left.
#[derive(Debug, Default)]
pub struct Reaper {
    next: Option<std::time::Instant>,
}

impl Reaper {
    pub fn new() -> Self {
        Self::default()
    }

    /// The pids of dead nodes whose process is gone, when a look is due (the first call
    /// always looks); `None` otherwise.
    pub fn poll<S: Service>(&mut self) -> Option<Vec<u32>> {
        let start = std::time::Instant::now();
        if self.next.is_some_and(|t| start < t) {
            return None;
        }
        let pids = reap_dead_nodes::<S>();
        let end = std::time::Instant::now();
        self.next = Some(end + Self::pause_after(end - start));
        Some(pids)
    }

    /// The wait after a look that took `took`.
    pub fn pause_after(took: std::time::Duration) -> std::time::Duration {
        took.div_f64(REAP_SHARE)
            .clamp(REAP_EVERY, REAP_AT_LEAST_EVERY)
    }
}

/// Removes the stale resources of this domain's dead nodes (crashed processes, notes §8) and
/// returns the pids of those whose process is gone. A dead node whose resources could not be
/// removed is listed again at every call, and by then its pid may be a live process's: a new
/// actor given the same pid must not be taken for dead.
pub fn reap_dead_nodes<S: Service>() -> Vec<u32> {
    use iceoryx2::node::{NodeState, NodeView};
    use iceoryx2::prelude::CallbackProgression;
    let mut pids = vec![];
    let mut blocked = vec![];
    let _ = Node::<S>::list(config(), |state| {
        if let NodeState::Dead(view) = state {
            if let Some(d) = view.details().as_ref() {
                let pid = d.process_id().value() as u32;
                if !process_running(pid) {
                    pids.push(pid);
                }
            }
            let id = view.id().value();
            if view
                .try_remove_stale_resources()
                .is_err_and(|e| blocked_by_leftovers(&e))
            {
                blocked.push(id);
            }
        }
        CallbackProgression::Continue
    });
    // The next look finishes what these block.
    for id in blocked {
        remove_blocking_tags(id);
    }
    pids
}

/// iceoryx2 0.10.0 can leave tag files in a dead node's directory that its own cleanup never
/// removes: port tags, and service tags of services that no longer exist (both seen here, from
/// killed processes; cf. eclipse-iceoryx/iceoryx2#1967). The cleanup then removes the node's
/// details but fails on the non-empty directory, at every later attempt too, so the node stays
/// listed as dead for good and every listing walks it again (~950 such entries here, 280 ms per
/// listing). This removes those tags of node `node_id`, and only when nothing else is left
/// ([`blocking_tags`]), so that iceoryx2's next attempt removes the node. Returns how many.
pub fn remove_blocking_tags(node_id: u128) -> usize {
    use iceoryx2::prelude::SemanticString;
    let g = &config().global;
    let text = |b: &[u8]| String::from_utf8_lossy(b).into_owned();
    let dir = std::path::Path::new(&text(g.node_dir().as_bytes())).join(node_id.to_string());
    let layout = TagLayout {
        prefix: text(g.prefix.as_bytes()),
        port_tag: text(g.node.port_tag_suffix.as_bytes()),
        service_tag: text(g.node.service_tag_suffix.as_bytes()),
        services: std::path::PathBuf::from(text(g.service_dir().as_bytes())),
        service_config: text(g.service.static_config_storage_suffix.as_bytes()),
    };
    blocking_tags(&dir, &layout)
        .iter()
        .filter(|t| std::fs::remove_file(t).is_ok())
        .count()
}

/// Whether a failed cleanup may be one that only leftover tags block: the directory removal
/// fails as an internal error. Not while another process is cleaning the node up (its tags
/// are still in use there).
pub fn blocked_by_leftovers(e: &iceoryx2::node::NodeCleanupFailure) -> bool {
    matches!(e, iceoryx2::node::NodeCleanupFailure::InternalError)
}

/// The names of iceoryx2's files that [`blocking_tags`] reads.
pub struct TagLayout {
    pub prefix: String,
    /// `.port_tag`
    pub port_tag: String,
    /// `.service_tag`
    pub service_tag: String,
    /// Where a service's static config lives, `<services>/<prefix><hash><service_config>`.
    pub services: std::path::PathBuf,
    /// `.service`
    pub service_config: String,
}

/// The tag files that alone keep dead node directory `dir` from being removed: all its files,
/// if every one is a port tag or a service tag of a service whose static config is gone; none
/// otherwise (node details still there, a tag of a live service, anything else, or an empty
/// or unreadable directory).
pub fn blocking_tags(dir: &std::path::Path, l: &TagLayout) -> Vec<std::path::PathBuf> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return vec![];
    };
    let mut tags = vec![];
    for e in entries {
        let Ok(e) = e else { return vec![] };
        let name = e.file_name().to_string_lossy().into_owned();
        let Some(stem) = name.strip_prefix(&l.prefix) else {
            return vec![];
        };
        let is_file = e.file_type().is_ok_and(|t| t.is_file());
        let stale = if stem.ends_with(&l.port_tag) {
            true
        } else if let Some(hash) = stem.strip_suffix(&l.service_tag) {
            let config = format!("{}{hash}{}", l.prefix, l.service_config);
            !l.services.join(config).exists()
        } else {
            false
        };
        if !(is_file && stale) {
            return vec![];
        }
        tags.push(e.path());
    }
    tags
}

/// Whether process `pid` exists and has not exited: a zombie (exited, not yet waited for by
/// its parent) counts as gone. Linux: `/proc/<pid>/stat`'s state field.
pub fn process_running(pid: u32) -> bool {
    let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
        return false;
    };
    // "pid (comm) S ...": comm may hold spaces and parentheses, so the state follows the last ')'.
    match stat
        .rfind(')')
        .and_then(|i| stat[i + 1..].split_whitespace().next())
    {
        Some(state) => !matches!(state, "Z" | "X" | "x"),
        None => false,
    }
}

/// A node named `name` with soil's [`config`].
pub fn node<S: Service>(name: &str) -> Result<Node<S>, WireError> {
    let err = |detail: String| WireError::Node {
        name: name.to_string(),
        detail,
    };
    let node_name = NodeName::new(name).map_err(|e| err(format!("invalid node name: {e:?}")))?;
    NodeBuilder::new()
        .name(&node_name)
        .config(config())
        .create::<S>()
        .map_err(|e| err(format!("{e:?}")))
}
