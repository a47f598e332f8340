//! [`WireError`]: iceoryx2's failures turned into messages that say which service, what was
//! expected and what was found.

/// Everything that can go wrong on the wire. iceoryx2's own error values are kept as their
/// `Debug` names in `detail` (they are plain enums; the name is the useful part).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum WireError {
    #[error("invalid run id {run:?}: {reason}")]
    InvalidRun { run: String, reason: String },

    /// The service was created by a process of another soil protocol version.
    #[error(
        "service {service}: created by a process speaking soil wire protocol {found}, but this \
         process speaks protocol {expected}; every process of a run must come from the same soil build"
    )]
    ProtocolMismatch {
        service: String,
        expected: u32,
        found: String,
    },

    /// The service's `soil.run` attribute names another run.
    #[error("service {service}: belongs to run {found:?}, not to run {expected:?}")]
    RunMismatch {
        service: String,
        expected: String,
        found: String,
    },

    /// Opening or creating a service failed for another reason.
    #[error("service {service}: cannot open or create it: {detail}")]
    Open { service: String, detail: String },

    /// Creating a port (publisher, subscriber, notifier, listener) failed.
    #[error("service {service}: cannot create its {port}: {detail}")]
    Port {
        service: String,
        port: &'static str,
        detail: String,
    },

    /// Loaning, sending, receiving or notifying failed.
    #[error("service {service}: {op} failed: {detail}")]
    Transfer {
        service: String,
        op: &'static str,
        detail: String,
    },

    #[error("cannot create the iceoryx2 node {name:?}: {detail}")]
    Node { name: String, detail: String },

    /// A sample whose header and payload disagree, or whose values are out of range: caught at
    /// the border, never a panic.
    #[error("corrupt {what}: {detail}")]
    Corrupt { what: &'static str, detail: String },

    /// A value that the wire cannot carry (too large, an unsupported network shape).
    #[error("cannot send {what}: {detail}")]
    Unsendable { what: &'static str, detail: String },
}

impl WireError {
    pub(crate) fn corrupt(what: &'static str, detail: impl Into<String>) -> WireError {
        WireError::Corrupt {
            what,
            detail: detail.into(),
        }
    }

    /// A failed loan/send/receive of iceoryx2 (`e` is kept by its `Debug` name).
    pub fn transfer(service: &str, op: &'static str, e: impl std::fmt::Debug) -> WireError {
        WireError::Transfer {
            service: service.to_string(),
            op,
            detail: format!("{e:?}"),
        }
    }
}

/// A readable explanation of the open failures that mean "not the same build" or "not the
/// same limits", with iceoryx2's variant name kept for searching.
pub(crate) fn explain_open_failure(debug: &str) -> String {
    let hint = if debug.contains("IncompatibleTypes") {
        "its payload or header types (type name, size or alignment) differ from this build's"
    } else if debug.contains("DoesNotSupport") {
        "it was created with smaller limits (publishers, subscribers, nodes, buffers or history) than this build requires"
    } else if debug.contains("IncompatibleOverflowBehavior") {
        "it was created with another overflow behaviour than this build's"
    } else if debug.contains("IncompatibleNotifier") || debug.contains("IncompatibleDeadline") {
        "its event settings differ from this build's"
    } else if debug.contains("IncompatibleMessagingPattern") {
        "a service of another messaging pattern has this name"
    } else if debug.contains("VersionMismatch") {
        "it was created by a process linked against another iceoryx2 version"
    } else if debug.contains("InsufficientPermissions") {
        "insufficient permissions (run every process of a run as the same user)"
    } else if debug.contains("ExceedsMaxNumberOfNodes") {
        "it already has as many nodes as it supports"
    } else {
        ""
    };
    if hint.is_empty() {
        debug.to_string()
    } else {
        format!("{hint} ({debug})")
    }
}
