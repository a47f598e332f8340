//! Trajectories in and out of `[f32]` samples with a [`TrajHeader`].

use super::{now_ns, TrajHeader, WireError, MAX_ACT_DIM, MAX_OBS_DIM, MAX_STEPS};
use crate::{Mode, Trajectory, WorkItem};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::sample_mut::SampleMut;
use iceoryx2::sample_mut_uninit::SampleMutUninit;
use iceoryx2::service::Service;
use std::mem::MaybeUninit;

/// Payload length in f32 of a trajectory of `steps` steps.
pub const fn traj_payload_len(steps: usize, obs_dim: usize, act_dim: usize) -> usize {
    (steps + 1) * obs_dim + steps * act_dim + 2 * steps
}

/// The largest trajectory payload (the static segment of every actor's publisher).
pub const MAX_TRAJ_PAYLOAD_LEN: usize = traj_payload_len(MAX_STEPS, MAX_OBS_DIM, MAX_ACT_DIM);

fn checked_payload_len(steps: usize, obs_dim: usize, act_dim: usize) -> Option<usize> {
    let obs = steps.checked_add(1)?.checked_mul(obs_dim)?;
    let act = steps.checked_mul(act_dim)?;
    obs.checked_add(act)?.checked_add(steps.checked_mul(2)?)
}

/// What one trajectory sample carries.
#[derive(Debug, Clone, PartialEq)]
pub enum Episode {
    Done(Trajectory),
    /// MuJoCo flagged the physics of this item as broken; there is no data.
    Diverged {
        item: WorkItem,
        policy_version: u32,
        obs_dim: usize,
        act_dim: usize,
    },
}

impl Episode {
    pub fn item(&self) -> WorkItem {
        match self {
            Episode::Done(t) => t.item,
            Episode::Diverged { item, .. } => *item,
        }
    }

    pub fn policy_version(&self) -> u32 {
        match self {
            Episode::Done(t) => t.policy_version,
            Episode::Diverged { policy_version, .. } => *policy_version,
        }
    }
}

fn dim_u32(what: &str, v: usize) -> Result<u32, WireError> {
    u32::try_from(v).map_err(|_| WireError::Unsendable {
        what: "trajectory",
        detail: format!("{what} {v} exceeds u32"),
    })
}

/// The header of `traj` as sent by `actor` (`sent_ns` is stamped now).
pub fn traj_header(traj: &Trajectory, actor: u32) -> Result<TrajHeader, WireError> {
    Ok(TrajHeader {
        seed: traj.item.seed,
        sent_ns: now_ns(),
        iteration: traj.item.iteration,
        episode: traj.item.episode,
        policy_version: traj.policy_version,
        actor,
        obs_dim: dim_u32("obs_dim", traj.obs_dim)?,
        act_dim: dim_u32("act_dim", traj.act_dim)?,
        steps: dim_u32("steps", traj.len())?,
        mode: traj.item.mode as u8,
        terminated: traj.terminated as u8,
        diverged: 0,
        reserved: 0,
    })
}

fn fill(dst: &mut [MaybeUninit<f32>], src: impl ExactSizeIterator<Item = f32>) {
    debug_assert_eq!(dst.len(), src.len());
    for (d, s) in dst.iter_mut().zip(src) {
        d.write(s);
    }
}

/// Writes `traj` straight into a loaned sample of exactly [`traj_payload_len`] elements and
/// its header; the sample is ready to send.
pub fn write_trajectory<S: Service>(
    mut sample: SampleMutUninit<S, [MaybeUninit<f32>], TrajHeader>,
    traj: &Trajectory,
    actor: u32,
) -> Result<SampleMut<S, [f32], TrajHeader>, WireError> {
    traj.validate().map_err(|detail| WireError::Unsendable {
        what: "trajectory",
        detail,
    })?;
    let t = traj.len();
    let len = traj_payload_len(t, traj.obs_dim, traj.act_dim);
    let payload = sample.payload_mut();
    if payload.len() != len {
        return Err(WireError::Unsendable {
            what: "trajectory",
            detail: format!(
                "the loaned sample holds {} values, the trajectory needs {len}",
                payload.len()
            ),
        });
    }
    let (obs, rest) = payload.split_at_mut(traj.observations.len());
    let (act, rest) = rest.split_at_mut(traj.actions.len());
    let (rew, goal) = rest.split_at_mut(t);
    fill(obs, traj.observations.iter().copied());
    fill(act, traj.actions.iter().copied());
    fill(rew, traj.rewards.iter().copied());
    fill(
        goal,
        traj.goal_achieved
            .iter()
            .map(|&g| if g { 1.0 } else { 0.0 }),
    );
    *sample.user_header_mut() = traj_header(traj, actor)?;
    // SAFETY: the four segments cover the payload exactly (lengths checked above and by
    // `validate`), and every element was written.
    Ok(unsafe { sample.assume_init() })
}

/// Loans, writes and sends `traj`; returns the number of subscribers it reached.
pub fn send_trajectory<S: Service>(
    publisher: &Publisher<S, [f32], TrajHeader>,
    traj: &Trajectory,
    actor: u32,
) -> Result<usize, WireError> {
    const SERVICE: &str = "trajectories";
    let len = traj_payload_len(traj.len(), traj.obs_dim, traj.act_dim);
    let sample = publisher
        .loan_slice_uninit(len)
        .map_err(|e| WireError::transfer(SERVICE, "loan", e))?;
    let sample = write_trajectory(sample, traj, actor)?;
    sample
        .send()
        .map_err(|e| WireError::transfer(SERVICE, "send", e))
}

/// Sends the diverged-episode report of `item`: a header with `diverged = 1`, no steps, no data.
pub fn send_diverged<S: Service>(
    publisher: &Publisher<S, [f32], TrajHeader>,
    item: WorkItem,
    policy_version: u32,
    obs_dim: usize,
    act_dim: usize,
    actor: u32,
) -> Result<usize, WireError> {
    const SERVICE: &str = "trajectories";
    let mut sample = publisher
        .loan_slice_uninit(0)
        .map_err(|e| WireError::transfer(SERVICE, "loan", e))?;
    *sample.user_header_mut() = TrajHeader {
        seed: item.seed,
        sent_ns: now_ns(),
        iteration: item.iteration,
        episode: item.episode,
        policy_version,
        actor,
        obs_dim: dim_u32("obs_dim", obs_dim)?,
        act_dim: dim_u32("act_dim", act_dim)?,
        steps: 0,
        mode: item.mode as u8,
        terminated: 0,
        diverged: 1,
        reserved: 0,
    };
    // SAFETY: the payload has no elements.
    let sample = unsafe { sample.assume_init() };
    sample
        .send()
        .map_err(|e| WireError::transfer(SERVICE, "send", e))
}

fn flag(what: &str, v: u8) -> Result<bool, WireError> {
    match v {
        0 => Ok(false),
        1 => Ok(true),
        _ => Err(WireError::corrupt(
            "trajectory",
            format!("{what} flag is {v}, not 0 or 1"),
        )),
    }
}

/// Reads a received trajectory sample back (`sample.user_header()`, `sample.payload()`),
/// checking the header against the payload.
pub fn read_trajectory(header: &TrajHeader, payload: &[f32]) -> Result<Episode, WireError> {
    let h = header;
    let mode = match h.mode {
        0 => Mode::Train,
        1 => Mode::Eval,
        m => {
            return Err(WireError::corrupt(
                "trajectory",
                format!("mode {m} is neither 0 (train) nor 1 (eval)"),
            ))
        }
    };
    let item = WorkItem {
        iteration: h.iteration,
        episode: h.episode,
        seed: h.seed,
        mode,
    };
    let at = || format!("item {}/{} from actor {}", h.iteration, h.episode, h.actor);
    let terminated = flag("terminated", h.terminated)?;
    let (n, m, t) = (h.obs_dim as usize, h.act_dim as usize, h.steps as usize);
    if flag("diverged", h.diverged)? {
        if t != 0 || !payload.is_empty() || terminated {
            return Err(WireError::corrupt(
                "trajectory",
                format!(
                    "{}: diverged with {t} steps, {} values, terminated {terminated}",
                    at(),
                    payload.len()
                ),
            ));
        }
        return Ok(Episode::Diverged {
            item,
            policy_version: h.policy_version,
            obs_dim: n,
            act_dim: m,
        });
    }
    if n == 0 || m == 0 {
        return Err(WireError::corrupt(
            "trajectory",
            format!("{}: obs_dim {n}, act_dim {m}", at()),
        ));
    }
    let expected = checked_payload_len(t, n, m);
    if expected != Some(payload.len()) {
        return Err(WireError::corrupt(
            "trajectory",
            format!(
                "{}: {} values for {t} steps of obs {n}, act {m} (expected {expected:?})",
                at(),
                payload.len()
            ),
        ));
    }
    let (obs, rest) = payload.split_at((t + 1) * n);
    let (act, rest) = rest.split_at(t * m);
    let (rew, goal) = rest.split_at(t);
    let goal_achieved = goal
        .iter()
        .enumerate()
        .map(|(i, &g)| match g {
            0.0 => Ok(false),
            1.0 => Ok(true),
            _ => Err(WireError::corrupt(
                "trajectory",
                format!("{}: goal flag {i} is {g}, not 0 or 1", at()),
            )),
        })
        .collect::<Result<Vec<bool>, _>>()?;
    Ok(Episode::Done(Trajectory {
        item,
        policy_version: h.policy_version,
        obs_dim: n,
        act_dim: m,
        observations: obs.to_vec(),
        actions: act.to_vec(),
        rewards: rew.to_vec(),
        goal_achieved,
        terminated,
    }))
}
