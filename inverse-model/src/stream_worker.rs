//! The `soil-inverse` process's side of the streamed schedule (`crate::streaming`): while the
//! actors sample, a thread at nice 19 inserts the iteration's trajectories in j order and runs
//! the updates that are due, in the CPU the actors leave idle (a nice-19 thread gets ≈ 1.5 % of
//! a contended core). When the batch is complete the process thread takes the trainer back
//! and finishes at normal priority: the remaining slots, the last updates, the labels.
//! Ownership moves with the messages, so the trainer is never shared.

use crate::{InverseError, InverseTrainer};
use soil_protocol::demos::DemoSet;
use soil_protocol::Trajectory;
use std::collections::BTreeMap;
use std::sync::mpsc::{channel, Receiver, Sender};
use std::sync::Arc;
use std::thread::JoinHandle;

enum Cmd {
    /// The trainer, its streamed iteration begun.
    Take(Box<InverseTrainer>),
    /// Slot j of the current iteration (None: diverged).
    Slot(u32, Option<Trajectory>),
    /// Give the trainer back, with the slots it has not observed yet.
    Give,
    Stop,
}

/// The trainer and the slots received but not yet observed.
pub struct Returned {
    pub trainer: Box<InverseTrainer>,
    pub pending: BTreeMap<u32, Option<Trajectory>>,
    /// The first error of a slot observation (the trainer is unchanged by it).
    pub error: Option<InverseError>,
}

pub struct StreamWorker {
    tx: Sender<Cmd>,
    rx: Receiver<Returned>,
    handle: Option<JoinHandle<()>>,
}

/// This thread's nice value to 19 (Linux: per thread); best effort.
fn lower_priority() {
    // SAFETY: plain syscalls on the calling thread.
    unsafe {
        let tid = libc::syscall(libc::SYS_gettid) as libc::id_t;
        if libc::setpriority(libc::PRIO_PROCESS, tid, 19) != 0 {
            tracing::warn!("inverse: could not lower the streaming thread's priority");
        }
    }
}

impl StreamWorker {
    pub fn start(demos: Arc<DemoSet>) -> StreamWorker {
        let (tx, rx_cmd) = channel::<Cmd>();
        let (tx_back, rx) = channel::<Returned>();
        let handle = std::thread::Builder::new()
            .name("inverse-stream".into())
            .spawn(move || {
                lower_priority();
                let mut trainer: Option<Box<InverseTrainer>> = None;
                let mut pending: BTreeMap<u32, Option<Trajectory>> = BTreeMap::new();
                let mut error: Option<InverseError> = None;
                loop {
                    // Work first, a message between every unit; block only when idle.
                    let worked = match trainer.as_mut() {
                        Some(t) if error.is_none() => unit(t, &mut pending, &demos, &mut error),
                        _ => false,
                    };
                    let cmd = if worked {
                        match rx_cmd.try_recv() {
                            Ok(c) => c,
                            Err(_) => continue,
                        }
                    } else {
                        match rx_cmd.recv() {
                            Ok(c) => c,
                            Err(_) => return,
                        }
                    };
                    match cmd {
                        Cmd::Take(t) => trainer = Some(t),
                        Cmd::Slot(j, t) => {
                            pending.insert(j, t);
                        }
                        Cmd::Give => {
                            let Some(t) = trainer.take() else { continue };
                            let back = Returned {
                                trainer: t,
                                pending: std::mem::take(&mut pending),
                                error: error.take(),
                            };
                            if tx_back.send(back).is_err() {
                                return;
                            }
                        }
                        Cmd::Stop => return,
                    }
                }
            })
            .expect("spawning the inverse-stream thread");
        StreamWorker {
            tx,
            rx,
            handle: Some(handle),
        }
    }

    /// Hands the trainer (its iteration begun) to the thread.
    pub fn take(&self, trainer: Box<InverseTrainer>) {
        let _ = self.tx.send(Cmd::Take(trainer));
    }

    /// Slot j of the current iteration.
    pub fn slot(&self, j: u32, t: Option<Trajectory>) {
        let _ = self.tx.send(Cmd::Slot(j, t));
    }

    /// The trainer back, after the unit in progress.
    pub fn give(&self) -> Returned {
        self.tx
            .send(Cmd::Give)
            .expect("the inverse-stream thread is gone");
        self.rx.recv().expect("the inverse-stream thread is gone")
    }
}

impl Drop for StreamWorker {
    /// Tells the thread to stop but does not wait: at nice 19 on busy cores its current unit
    /// can take a while, and nothing it holds needs saving (the checkpoint is written at the
    /// end of every iteration, on the process thread).
    fn drop(&mut self) {
        let _ = self.tx.send(Cmd::Stop);
        drop(self.handle.take());
    }
}

/// One unit: observe the next slot if it is due and here, else one due update. False when
/// nothing can be done now.
fn unit(
    t: &mut InverseTrainer,
    pending: &mut BTreeMap<u32, Option<Trajectory>>,
    demos: &DemoSet,
    error: &mut Option<InverseError>,
) -> bool {
    let j = t.stream_observed() as u32;
    if t.stream_can_observe() {
        if let Some(slot) = pending.remove(&j) {
            if let Err(e) = t.stream_observe(slot.as_ref()) {
                pending.insert(j, slot);
                *error = Some(e);
                return false;
            }
            return true;
        }
    }
    t.stream_step(demos)
}

/// Finishes the iteration on the calling thread: the slots not yet observed (all must be in
/// `pending`), then the last updates and the labels.
pub fn finish(
    r: &mut Returned,
    demos: &DemoSet,
) -> Result<(crate::Labels, crate::InverseStats), InverseError> {
    if let Some(e) = r.error.take() {
        return Err(e);
    }
    let t = &mut r.trainer;
    loop {
        let j = t.stream_observed() as u32;
        match r.pending.remove(&j) {
            Some(slot) => {
                while !t.stream_can_observe() && t.stream_step(demos) {}
                t.stream_observe(slot.as_ref())?;
            }
            None => break,
        }
    }
    t.stream_finish(demos)
}
