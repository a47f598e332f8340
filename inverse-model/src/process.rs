//! The `soil-inverse` process (docs/distributed.md): the [`InverseTrainer`] role on a run's
//! services. It collects the training episodes `0..n` of the iteration the learner announces
//! (`Control::Iteration{k, n}`), deduplicated by (k, j), diverged ones dropped as
//! `deploy/src/train/serial.rs` drops them, runs [`InverseTrainer::iteration`] on them in j
//! order and publishes the labels tagged k on `labels`. It checkpoints after every iteration
//! and keeps the last labels to republish them when the learner asks for k again (a learner
//! restart, "Crash consistency" in the design).

use crate::labels_log;
use crate::stream_worker::{self, StreamWorker};
use crate::{InverseConfig, InverseStats, InverseTrainer};
use serde::{Deserialize, Serialize};
use soil_protocol::demos::DemoSet;
use soil_protocol::seeds::{derive, Purpose};
use soil_protocol::wire::iceoryx2::prelude::{CallbackProgression, WaitSetBuilder};
use soil_protocol::wire::iceoryx2::service::ipc;
use soil_protocol::wire::iceoryx2::waitset::WaitSetRunResult;
use soil_protocol::wire::{self, Control, Episode, LabelsHeader, Run, WireError};
use soil_protocol::{Mode, Trajectory};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Duration;

type Ipc = ipc::Service;

/// The housekeeping tick (signals that arrived just before a wait, dead-node cleanup).
pub const TICK: Duration = Duration::from_millis(200);
/// The inverse trainer's checkpoint, in the run directory.
pub const CHECKPOINT_FILE: &str = "inverse.bin";
/// Version 1: postcard of `InverseCheckpoint` (the trainer's bytes inside; read only).
const MAGIC_V1: &[u8; 8] = b"SOILINV1";
/// Version 2: u64 length, postcard of the last labels, then the trainer's checkpoint streamed
/// as [`InverseTrainer::write_to`] writes it (no copy of the replay buffer in memory).
const MAGIC: &[u8; 8] = b"SOILINV2";

pub type Error = Box<dyn std::error::Error + Send + Sync>;

/// The keys of the run's resolved `config.toml` this process reads (the rest belongs to the
/// learner and the launcher; deploy's `RunConfig` depends on this crate, so it cannot be used).
#[derive(Debug, Clone, Deserialize)]
pub struct RunConfigView {
    pub seed: u64,
    /// Trajectories per iteration (the streamed schedule's n).
    pub trajectories: usize,
    pub demos: Option<PathBuf>,
    #[serde(default)]
    pub inverse: InverseConfig,
}

impl RunConfigView {
    pub fn read(path: &Path) -> Result<RunConfigView, Error> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| format!("reading {}: {e}", path.display()))?;
        Ok(toml::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?)
    }
}

#[derive(Debug, Clone)]
pub struct ProcessConfig {
    pub run: String,
    pub run_dir: PathBuf,
    pub obs_dim: usize,
    pub act_dim: usize,
    /// Demonstrations in soil's format (`DemoSet::read`).
    pub demos: PathBuf,
    pub seed: u64,
    /// Trajectories per iteration (the learner announces the same n).
    pub trajectories: usize,
    pub inverse: InverseConfig,
}

/// The labels of one finished iteration, as sent.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct LastLabels {
    k: u32,
    stats: InverseStats,
    actions: Vec<f64>,
}

#[derive(Debug, Clone, Deserialize)]
struct InverseCheckpoint {
    trainer: Vec<u8>,
    last: Option<LastLabels>,
}

fn save(dir: &Path, trainer: &InverseTrainer, last: &Option<LastLabels>) -> Result<(), Error> {
    use std::io::Write;
    // Before the checkpoint: a crash between the two repeats iteration k, which rewrites
    // the same labels; the other order could lose them.
    if let Some(l) = last.as_ref() {
        if labels_log::due(trainer.config().save_labels_every, l.k) {
            labels_log::write(dir, l.k, trainer.act_dim(), &l.actions)?;
        }
    }
    let p = dir.join(CHECKPOINT_FILE);
    let tmp = dir.join(format!(".{CHECKPOINT_FILE}.tmp{}", std::process::id()));
    let result = (|| -> std::io::Result<()> {
        let mut w = std::io::BufWriter::with_capacity(1 << 20, std::fs::File::create(&tmp)?);
        let labels = postcard::to_allocvec(last).map_err(std::io::Error::other)?;
        w.write_all(MAGIC)?;
        w.write_all(&(labels.len() as u64).to_le_bytes())?;
        w.write_all(&labels)?;
        trainer.write_to(&mut w)?;
        w.into_inner().map_err(|e| e.into_error())?.sync_all()?;
        std::fs::rename(&tmp, &p)
    })();
    if let Err(e) = result {
        let _ = std::fs::remove_file(&tmp);
        return Err(format!("writing {}: {e}", p.display()).into());
    }
    Ok(())
}

fn load(path: &Path) -> Result<(InverseTrainer, Option<LastLabels>), Error> {
    use std::io::Read;
    let bad = |what: &str| -> Error { format!("{}: {what}", path.display()).into() };
    let io = |e: std::io::Error| -> Error { format!("reading {}: {e}", path.display()).into() };
    let mut f = std::fs::File::open(path).map_err(io)?;
    let len = f.metadata().map_err(io)?.len();
    if len < 8 {
        return Err(bad("not a soil inverse-trainer checkpoint"));
    }
    let mut magic = [0u8; 8];
    f.read_exact(&mut magic).map_err(io)?;
    if &magic == MAGIC_V1 {
        let mut rest = Vec::new();
        f.read_to_end(&mut rest).map_err(io)?;
        let ck: InverseCheckpoint = postcard::from_bytes(&rest).map_err(|e| bad(&e.to_string()))?;
        let t = InverseTrainer::from_bytes(&ck.trainer).map_err(|e| bad(&e.to_string()))?;
        return Ok((t, ck.last));
    }
    if &magic != MAGIC {
        return Err(bad("not a soil inverse-trainer checkpoint"));
    }
    // The labels, then the trainer streamed from the file: the replay buffer is read once,
    // straight into place (a whole-file read would hold it twice while decoding).
    let mut n = [0u8; 8];
    f.read_exact(&mut n)
        .map_err(|_| bad("truncated checkpoint"))?;
    let n = u64::from_le_bytes(n);
    if n > len - 16 {
        return Err(bad("truncated checkpoint"));
    }
    let mut labels = vec![0u8; n as usize];
    f.read_exact(&mut labels).map_err(io)?;
    let last: Option<LastLabels> =
        postcard::from_bytes(&labels).map_err(|e| bad(&e.to_string()))?;
    let trainer = InverseTrainer::read_from(&mut f, len - 16 - n, &path.display().to_string())
        .map_err(|e| match e {
            e @ crate::InverseError::Io { .. } => Error::from(e.to_string()), // names the file
            e => bad(&e.to_string()),
        })?;
    Ok((trainer, last))
}

fn header(k: u32, stats: &InverseStats, pairs: usize, act_dim: usize) -> LabelsHeader {
    LabelsHeader {
        sent_ns: 0,
        inv_loss_train: stats.inv_loss_train,
        inv_err_new: stats.inv_err_new,
        inv_err_demo: stats.inv_err_demo.unwrap_or(f64::NAN),
        inv_err_demo_const: stats.inv_err_demo_const.unwrap_or(f64::NAN),
        observe_seconds: stats.observe_seconds,
        train_seconds: stats.train_seconds,
        label_seconds: stats.label_seconds,
        buffer_size: stats.buffer_size as u64,
        iteration: k,
        pairs: pairs as u32,
        act_dim: act_dim as u32,
        has_inv_err_demo: stats.inv_err_demo.is_some() as u32,
    }
}

/// The statistics a [`LabelsHeader`] carries, as the serial trainer writes them to its row.
pub fn stats_of(h: &LabelsHeader) -> InverseStats {
    InverseStats {
        inv_loss_train: h.inv_loss_train,
        inv_err_new: h.inv_err_new,
        inv_err_demo: (h.has_inv_err_demo == 1).then_some(h.inv_err_demo),
        inv_err_demo_const: (h.has_inv_err_demo == 1).then_some(h.inv_err_demo_const),
        buffer_size: h.buffer_size as usize,
        observe_seconds: h.observe_seconds,
        train_seconds: h.train_seconds,
        label_seconds: h.label_seconds,
    }
}

/// The trainer of the batch schedule (the streamed one's lives on its thread).
fn batch_trainer(t: &mut Option<InverseTrainer>) -> Result<&mut InverseTrainer, Error> {
    t.as_mut()
        .ok_or_else(|| "inverse: the streamed schedule's trainer is on its thread".into())
}

/// Runs until `Control::Stop`, SIGINT or SIGTERM.
pub fn run(cfg: &ProcessConfig) -> Result<(), Error> {
    let demos = DemoSet::read(&cfg.demos).map_err(|e| format!("{}: {e}", cfg.demos.display()))?;
    let (n, m) = (cfg.obs_dim, cfg.act_dim);
    let ck_path = cfg.run_dir.join(CHECKPOINT_FILE);
    let (trainer, mut last) = if ck_path.is_file() {
        let (t, last) = load(&ck_path)?;
        tracing::info!(
            "inverse: resuming from {} after {} iterations",
            ck_path.display(),
            t.iterations()
        );
        (t, last)
    } else {
        // The serial trainer's seed (serial.rs).
        (
            InverseTrainer::new(
                cfg.inverse.clone(),
                n,
                m,
                derive(cfg.seed, Purpose::Inverse, 0, 0),
            )?,
            None,
        )
    };
    if trainer.obs_dim() != n || trainer.act_dim() != m {
        return Err(format!(
            "{}: dims {}/{} but the task has {n}/{m}",
            ck_path.display(),
            trainer.obs_dim(),
            trainer.act_dim()
        )
        .into());
    }
    // The streamed schedule's thread owns the trainer while the actors sample; the batch
    // schedule keeps it here.
    let demos = std::sync::Arc::new(demos);
    let mut streamed: std::collections::BTreeSet<(u32, u32)> = Default::default();
    let mut trainer = Some(trainer);
    let worker = (cfg.inverse.schedule == crate::Schedule::Streaming).then(|| {
        let w = StreamWorker::start(demos.clone());
        let mut t = Box::new(trainer.take().expect("just made"));
        t.stream_begin(cfg.trajectories);
        w.take(t);
        w
    });
    let pairs: usize = demos
        .episodes
        .iter()
        .map(|e| e.len().saturating_sub(1))
        .sum();

    let run = Run::new(&cfg.run)?;
    let node = wire::node::<Ipc>("soil-inverse")?;
    let _ = node.wait(Duration::ZERO); // installs the signal handlers now (notes §7)
    let traj = run.trajectories(&node)?;
    let control = run.control(&node)?;
    let labels = run.labels(&node)?;
    let traj_sub = traj.subscriber()?;
    let traj_ev = traj.listener()?;
    let control_sub = control.subscriber()?;
    let control_ev = control.listener()?;
    // Created after the subscribers: a labels publisher tells the learner that the
    // trajectories of iteration 0 will reach this process.
    let labels_pub = labels.publisher(pairs * m)?;
    let labels_ev = labels.notifier()?;

    let io_err =
        |what: &str, e: &dyn std::fmt::Debug| -> Error { format!("inverse: {what}: {e:?}").into() };
    let ws = WaitSetBuilder::new()
        .create::<Ipc>()
        .map_err(|e| io_err("creating the WaitSet", &e))?;
    let _g = (
        ws.attach_notification(&traj_ev)
            .map_err(|e| io_err("attaching", &e))?,
        ws.attach_notification(&control_ev)
            .map_err(|e| io_err("attaching", &e))?,
        ws.attach_interval(TICK)
            .map_err(|e| io_err("attaching the tick", &e))?,
    );

    // (k, j) → episode (None: diverged) with its inv_err_new part once computed; only
    // iterations not yet labelled.
    let mut episodes: BTreeMap<(u32, u32), Option<(Trajectory, Option<f64>)>> = BTreeMap::new();
    let mut want: Option<(u32, u32)> = None;
    let next_k = |last: &Option<LastLabels>| last.as_ref().map_or(0, |l| l.k + 1);
    let publish = |l: &LastLabels| -> Result<(), Error> {
        wire::send_labels(&labels_pub, header(l.k, &l.stats, pairs, m), &l.actions)?;
        labels_ev.notify().map_err(|e| io_err("notify", &e))?;
        Ok(())
    };
    tracing::info!(
        "inverse: run {} ready at iteration {} ({pairs} demo pairs)",
        cfg.run,
        next_k(&last)
    );

    loop {
        traj_ev
            .try_wait(|_| {})
            .map_err(|e| io_err("traj doorbell", &e))?;
        control_ev
            .try_wait(|_| {})
            .map_err(|e| io_err("control doorbell", &e))?;
        if node.wait(Duration::ZERO).is_err() {
            break;
        }
        let mut stop = false;
        loop {
            match control_sub.receive() {
                Ok(None) => break,
                Ok(Some(Control::Stop)) => stop = true,
                Ok(Some(Control::Iteration { k, n: count })) => {
                    let next = next_k(&last);
                    match &last {
                        Some(l) if l.k == k => {
                            tracing::info!("inverse: iteration {k} asked again; republishing its labels");
                            publish(l)?;
                        }
                        _ if k == next => want = Some((k, count)),
                        _ => {
                            return Err(format!(
                                "inverse: the learner asks for iteration {k}, but this trainer's next is {next} \
                                 (its checkpoint {} belongs to another point of the run)",
                                ck_path.display()
                            )
                            .into())
                        }
                    }
                }
                Err(e @ WireError::Corrupt { .. }) => tracing::warn!("inverse: skipping {e}"),
                Err(e) => return Err(e.into()),
            }
        }
        if stop {
            tracing::info!("inverse: stop requested by the learner");
            break;
        }
        let next = next_k(&last);
        while let Some(s) = traj_sub
            .receive()
            .map_err(|e| WireError::transfer("trajectories", "receive", e))?
        {
            let ep = match wire::read_trajectory(s.user_header(), s.payload()) {
                Ok(ep) => ep,
                Err(e) => {
                    tracing::warn!("inverse: skipping {e}");
                    continue;
                }
            };
            let item = ep.item();
            if item.mode != Mode::Train || item.iteration < next {
                continue; // evaluation episodes and stale duplicates
            }
            if let (Some(w), true) = (&worker, item.iteration == next) {
                if streamed.insert((item.iteration, item.episode)) {
                    w.slot(
                        item.episode,
                        match ep {
                            Episode::Done(t) => Some(t),
                            Episode::Diverged { .. } => None,
                        },
                    );
                }
                continue;
            }
            let std::collections::btree_map::Entry::Vacant(slot) =
                episodes.entry((item.iteration, item.episode))
            else {
                continue; // a duplicate
            };
            slot.insert(match ep {
                // Its share of inv_err_new now, while the actors sample the rest: the model
                // only changes once the batch is complete (off the iteration's critical path).
                Episode::Done(t) if item.iteration == next => {
                    let sum = batch_trainer(&mut trainer)?.error_sum(&t)?;
                    Some((t, Some(sum)))
                }
                Episode::Done(t) => Some((t, None)),
                Episode::Diverged { .. } => None,
            });
        }

        if let (Some((k, count)), Some(w)) = (want, &worker) {
            if (0..count).all(|j| streamed.contains(&(k, j))) {
                if count as usize != cfg.trajectories {
                    return Err(format!(
                        "inverse: iteration {k} has {count} trajectories, the config {}",
                        cfg.trajectories
                    )
                    .into());
                }
                // The trainer back from the streaming thread; the rest at normal priority.
                let mut back = w.give();
                let (labels, stats) = stream_worker::finish(&mut back, &demos)?;
                let l = LastLabels {
                    k,
                    stats,
                    actions: labels.actions,
                };
                save(&cfg.run_dir, &back.trainer, &Some(l.clone()))?;
                publish(&l)?;
                tracing::info!(
                    "inverse: iteration {k}: {count} episodes streamed, loss {:.4}",
                    l.stats.inv_loss_train
                );
                back.trainer.stream_begin(cfg.trajectories);
                w.take(back.trainer);
                last = Some(l);
                want = None;
                streamed.retain(|&(i, _)| i > k);
                // Episodes of the next iteration that came early.
                let next = k + 1;
                for ((i, j), e) in std::mem::take(&mut episodes) {
                    if i == next && streamed.insert((i, j)) {
                        w.slot(j, e.map(|(t, _)| t));
                    } else if i > next {
                        episodes.insert((i, j), e);
                    }
                }
                continue;
            }
        }
        if let Some((k, count)) = want {
            if (0..count).all(|j| episodes.contains_key(&(k, j))) {
                // j order, diverged dropped (serial.rs `collect`).
                let (mut batch, mut sums) = (vec![], vec![]);
                for (t, sum) in (0..count).filter_map(|j| episodes.remove(&(k, j)).flatten()) {
                    sums.push(match sum {
                        Some(s) => s,
                        None => batch_trainer(&mut trainer)?.error_sum(&t)?,
                    });
                    batch.push(t);
                }
                let tr = batch_trainer(&mut trainer)?;
                let (labels, stats) = tr.iteration_with_errors(&batch, &sums, &demos)?;
                let l = LastLabels {
                    k,
                    stats,
                    actions: labels.actions,
                };
                // Checkpoint before publishing: labels the learner saw are always recoverable.
                save(&cfg.run_dir, tr, &Some(l.clone()))?;
                publish(&l)?;
                tracing::info!(
                    "inverse: iteration {k}: {} episodes, loss {:.4}",
                    batch.len(),
                    l.stats.inv_loss_train
                );
                last = Some(l);
                want = None;
                episodes.retain(|&(i, _), _| i > k);
                continue;
            }
        }

        match ws.wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, TICK) {
            Ok(WaitSetRunResult::TerminationRequest) => break,
            // EINTR (e.g. SIGCONT after SIGSTOP); a real SIGINT/SIGTERM is a TerminationRequest next call.
            Ok(WaitSetRunResult::Interrupt) => {}
            Ok(_) => {}
            Err(e) => return Err(io_err("waiting", &e)),
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The run directory's checkpoint (labels, then the trainer streamed) reads back as written;
    /// a damaged or cut one is an error naming the file.
    #[test]
    fn checkpoint_round_trips_and_damage_names_the_file() {
        let cfg = InverseConfig {
            hidden_sizes: vec![4],
            n_inv: 1,
            batch_size: 2,
            ..Default::default()
        };
        let tr = InverseTrainer::new(cfg, 3, 2, 7).unwrap();
        let stats = InverseStats {
            inv_loss_train: 0.5,
            inv_err_new: 0.25,
            inv_err_demo: None,
            inv_err_demo_const: Some(1.0),
            buffer_size: 0,
            observe_seconds: 0.0,
            train_seconds: 0.0,
            label_seconds: 0.0,
        };
        let last = Some(LastLabels {
            k: 4,
            stats: stats.clone(),
            actions: vec![0.5, -0.25],
        });
        let dir = tempfile::tempdir().unwrap();
        save(dir.path(), &tr, &last).unwrap();
        let path = dir.path().join(CHECKPOINT_FILE);
        let (back, back_last) = load(&path).unwrap();
        assert_eq!(back.to_bytes(), tr.to_bytes());
        let back_last = back_last.unwrap();
        assert_eq!((back_last.k, back_last.actions), (4, vec![0.5, -0.25]));
        assert_eq!(back_last.stats, stats);

        let bytes = std::fs::read(&path).unwrap();
        for cut in [0, 5, 12, 40, bytes.len() - 9, bytes.len() - 1] {
            std::fs::write(&path, &bytes[..cut]).unwrap();
            let e = load(&path)
                .err()
                .expect("a cut checkpoint is refused")
                .to_string();
            assert!(e.contains(CHECKPOINT_FILE), "cut at {cut}: {e}");
        }
        let mut flipped = bytes.clone();
        let at = bytes.len() - 20;
        flipped[at] ^= 1;
        std::fs::write(&path, &flipped).unwrap();
        let e = load(&path).err().unwrap().to_string();
        assert!(e.contains("checksum"), "{e}");
    }
}
