//! The small control messages, postcard-encoded in `[u8]` samples with a [`MsgHeader`].

use super::{now_ns, MsgHeader, WireError};
use crate::WorkItem;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::service::Service;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use std::marker::PhantomData;

/// The largest encoded message (the static segment of every message publisher): room for an
/// [`Assign`] of at least 190 items (an item takes at most 21 bytes). Larger messages are
/// refused at the sender.
pub const MAX_MSG_BYTES: usize = 4096;

/// Actor → learner, on `requests`.
///
/// `Hello` opens (or, after the learner went away and came back, reopens) an actor's session:
/// the learner forgets what it knew of that actor's demand. Each `Want{n}` then adds n free
/// environment slots; an actor with K environments sends `Want{K}` after `Hello` and
/// `Want{j}` whenever it has published j more episodes. `Bye` says it is leaving; the
/// learner gives its outstanding items back to the pending list.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub enum ActorMsg {
    Hello {
        actor: u32,
        pid: u32,
        protocol: u32,
        task: String,
        /// The learner-side environment variant the actor steps, as sorted `key=value` pairs
        /// joined by `,` (empty: the task as specified). The learner gives no work to an
        /// actor whose task or variant differ from the run's.
        env: String,
    },
    Want {
        actor: u32,
        n: u32,
    },
    Bye {
        actor: u32,
    },
}

/// Learner → actors, on `work` (every actor receives every message and keeps its own). The
/// items must be run with policy `policy_version`: an actor holds them until it has that
/// version; one that already holds a newer version runs them with it and reports the version
/// it used in each [`super::TrajHeader`].
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Assign {
    pub actor: u32,
    pub policy_version: u32,
    pub items: Vec<WorkItem>,
}

/// Learner → all, on `control`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Control {
    /// Finish the current step, say `Bye` and exit with status 0.
    Stop,
    /// The learner collects the `n` training episodes `0..n` of iteration `k`: the inverse
    /// trainer labels exactly those (or republishes its labels of `k` if it already has them).
    /// Appended last so that `Stop` keeps its postcard encoding.
    Iteration { k: u32, n: u32 },
}

/// A publisher of one message type `M` on a message service.
pub struct MsgPublisher<S: Service, M> {
    port: Publisher<S, [u8], MsgHeader>,
    service: String,
    _msg: PhantomData<fn(&M)>,
}

impl<S: Service, M: Serialize> MsgPublisher<S, M> {
    pub(crate) fn new(port: Publisher<S, [u8], MsgHeader>, service: String) -> Self {
        MsgPublisher {
            port,
            service,
            _msg: PhantomData,
        }
    }

    /// Encodes and sends `msg`; returns the number of subscribers it reached.
    pub fn send(&self, msg: &M) -> Result<usize, WireError> {
        let bytes = postcard::to_allocvec(msg).map_err(|e| WireError::Unsendable {
            what: "message",
            detail: format!("{}: {e}", self.service),
        })?;
        if bytes.len() > MAX_MSG_BYTES {
            return Err(WireError::Unsendable {
                what: "message",
                detail: format!(
                    "{}: {} bytes exceed the {MAX_MSG_BYTES}-byte limit",
                    self.service,
                    bytes.len()
                ),
            });
        }
        let mut sample = self
            .port
            .loan_slice_uninit(bytes.len())
            .map_err(|e| WireError::transfer(&self.service, "loan", e))?;
        *sample.user_header_mut() = MsgHeader { sent_ns: now_ns() };
        let sample = sample.write_from_slice(&bytes);
        sample
            .send()
            .map_err(|e| WireError::transfer(&self.service, "send", e))
    }

    /// The underlying iceoryx2 port (`update_connections`, ids).
    pub fn port(&self) -> &Publisher<S, [u8], MsgHeader> {
        &self.port
    }
}

/// A subscriber of one message type `M` on a message service.
pub struct MsgSubscriber<S: Service, M> {
    port: Subscriber<S, [u8], MsgHeader>,
    service: String,
    _msg: PhantomData<fn() -> M>,
}

impl<S: Service, M: DeserializeOwned> MsgSubscriber<S, M> {
    pub(crate) fn new(port: Subscriber<S, [u8], MsgHeader>, service: String) -> Self {
        MsgSubscriber {
            port,
            service,
            _msg: PhantomData,
        }
    }

    /// The next message, if any. A sample that does not decode is consumed and reported as
    /// [`WireError::Corrupt`]; the next call goes on with the following one.
    pub fn receive(&self) -> Result<Option<M>, WireError> {
        Ok(self.receive_with_header()?.map(|(_, m)| m))
    }

    /// As [`MsgSubscriber::receive`], with the sample's header (send time).
    pub fn receive_with_header(&self) -> Result<Option<(MsgHeader, M)>, WireError> {
        let Some(sample) = self
            .port
            .receive()
            .map_err(|e| WireError::transfer(&self.service, "receive", e))?
        else {
            return Ok(None);
        };
        let header = *sample.user_header();
        let msg = decode(sample.payload()).map_err(|detail| {
            WireError::corrupt("message", format!("{}: {detail}", self.service))
        })?;
        Ok(Some((header, msg)))
    }

    /// The underlying iceoryx2 port.
    pub fn port(&self) -> &Subscriber<S, [u8], MsgHeader> {
        &self.port
    }
}

/// Decodes one message sample's payload, as every [`MsgSubscriber`] does; trailing bytes are
/// an error.
pub fn decode<M: DeserializeOwned>(bytes: &[u8]) -> Result<M, String> {
    match postcard::take_from_bytes::<M>(bytes) {
        Ok((m, [])) => Ok(m),
        Ok((_, rest)) => Err(format!("{} trailing bytes after the message", rest.len())),
        Err(e) => Err(format!("{e} ({} bytes)", bytes.len())),
    }
}
