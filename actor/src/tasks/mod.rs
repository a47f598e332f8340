//! The four ADROIT tasks (adroit-tasks §2–5), one file each behind the [`Task`] trait. A new
//! task is a new file: bind its names, randomize, observe, evaluate, get/set its state.

mod door;
mod hammer;
mod pen;
mod relocate;

use rand::RngCore;
use soil_mujoco::{MjError, Model, Sim};
use soil_protocol::{EnvState, StateError};
use std::fmt;
use std::str::FromStr;

/// The reward and success of the state reached by a step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Outcome {
    pub reward: f64,
    pub goal_achieved: bool,
    pub done: bool,
}

/// What distinguishes one task from another; [`crate::Env`] does the rest.
pub trait Task: Send {
    fn id(&self) -> TaskId;
    fn obs_dim(&self) -> usize;
    /// Once after loading, with the model at its reference pose (pen measures its lengths).
    fn init(&mut self, _sim: &mut Sim) {}
    /// Writes the reset randomization into the model, drawing from `rng` in the task's order.
    fn randomize(&self, model: &mut Model, rng: &mut dyn RngCore);
    /// Builds the observation from the data as it is (no `mj_forward`, §1.5).
    fn observe(&self, sim: &Sim, out: &mut [f64]);
    /// Dense v0 reward, per-step success and early termination of the current state.
    fn evaluate(&self, sim: &Sim) -> Outcome;
    fn get_state(&self, sim: &Sim) -> EnvState;
    /// The model part of `set_env_state` (qpos/qvel are written by the caller).
    fn set_model_state(&self, model: &mut Model, state: &EnvState) -> Result<(), StateError>;
}

#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum TaskId {
    Relocate,
    Pen,
    Door,
    Hammer,
}

impl TaskId {
    pub const ALL: [TaskId; 4] = [TaskId::Relocate, TaskId::Pen, TaskId::Door, TaskId::Hammer];

    pub fn name(self) -> &'static str {
        match self {
            TaskId::Relocate => "relocate",
            TaskId::Pen => "pen",
            TaskId::Door => "door",
            TaskId::Hammer => "hammer",
        }
    }

    pub fn xml_file(self) -> String {
        format!("adroit_{}.xml", self.name())
    }

    /// hand_dapg's file stem, e.g. `door-v0` (policies, demonstrations).
    pub fn v0_name(self) -> String {
        format!("{}-v0", self.name())
    }

    /// v0 `max_episode_steps` (§1.9).
    pub fn horizon(self) -> usize {
        match self {
            TaskId::Pen => 100,
            _ => 200,
        }
    }

    /// An episode succeeds with strictly more goal steps than this (§1.8).
    pub fn success_threshold(self) -> usize {
        match self {
            TaskId::Pen => 20,
            _ => 25,
        }
    }

    /// The observation's hand joint positions as inclusive ranges (`inverse.state_dims =
    /// "hand"`): relocate qpos[0:30] (arm + hand), door qpos[1:28] (ARTz is not observed),
    /// pen's 24 hand joints, hammer ARRx, ARRy and the 24 hand joints (spec §2–§5 tables).
    pub fn hand_dims(self) -> &'static str {
        match self {
            TaskId::Relocate => "0-29",
            TaskId::Door => "0-26",
            TaskId::Pen => "0-23",
            TaskId::Hammer => "0-25",
        }
    }

    /// The observation's dimensions that move when the object does (spec §2–§5 tables):
    /// relocate O − T (the target stays put within an episode), door the latch and hinge,
    /// pen O, hammer O. `soil diagnose labels` splits each demo where these first leave their
    /// starting values: reaching and grasping before, holding and moving the object after.
    pub fn object_motion_dims(self) -> std::ops::RangeInclusive<usize> {
        match self {
            TaskId::Relocate => 36..=38,
            TaskId::Door => 27..=28,
            TaskId::Pen => 24..=26,
            TaskId::Hammer => 36..=38,
        }
    }

    /// The observation's dimensions after the hand's joints (`"object"`: the object, the
    /// target and their relations), as an inclusive range.
    pub fn object_dims(self) -> String {
        let first = self.hand_dims().rsplit('-').next().map_or(0, |h| {
            h.parse::<usize>().expect("hand_dims ends in a number") + 1
        });
        format!("{first}-{}", self.obs_dim() - 1)
    }

    pub fn obs_dim(self) -> usize {
        match self {
            TaskId::Relocate | TaskId::Door => 39,
            TaskId::Pen => 45,
            TaskId::Hammer => 46,
        }
    }

    /// The per-step success flag recomputed from an observation row, for state-only
    /// demonstrations that carry no flags. Exact for relocate (‖O − T‖), pen (‖O − E‖ and u·v)
    /// and door (hinge); hammer's nail-to-goal distance is 0.091 − nail_dir along the nail's
    /// axis (§5), read from the nail joint instead of the one-substep-stale site positions.
    pub fn goal_from_observation(self, obs: &[f64]) -> bool {
        let norm3 = |v: &[f64]| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        match self {
            TaskId::Relocate => norm3(&obs[36..39]) < 0.1,
            TaskId::Pen => {
                let c: f64 = (0..3).map(|i| obs[33 + i] * obs[36 + i]).sum();
                norm3(&obs[39..42]) < 0.075 && c > 0.95
            }
            TaskId::Door => obs[28] >= 1.35,
            TaskId::Hammer => (0.091 - obs[26]).abs() < 0.01,
        }
    }

    pub fn act_dim(self) -> usize {
        match self {
            TaskId::Relocate => 30,
            TaskId::Pen => 24,
            TaskId::Door => 28,
            TaskId::Hammer => 26,
        }
    }
}

impl fmt::Display for TaskId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

#[derive(Debug, thiserror::Error)]
#[error("unknown task '{0}': expected one of relocate, pen, door, hammer")]
pub struct UnknownTask(pub String);

impl FromStr for TaskId {
    type Err = UnknownTask;
    fn from_str(s: &str) -> Result<TaskId, UnknownTask> {
        let base = s.trim().to_ascii_lowercase();
        let base = base.strip_suffix("-v0").unwrap_or(&base);
        TaskId::ALL
            .into_iter()
            .find(|t| t.name() == base)
            .ok_or_else(|| UnknownTask(s.to_string()))
    }
}

pub(crate) fn bind(id: TaskId, model: &Model) -> Result<Box<dyn Task>, MjError> {
    Ok(match id {
        TaskId::Relocate => Box::new(relocate::Relocate::bind(model)?),
        TaskId::Pen => Box::new(pen::Pen::bind(model)?),
        TaskId::Door => Box::new(door::Door::bind(model)?),
        TaskId::Hammer => Box::new(hammer::Hammer::bind(model)?),
    })
}

/// `lo + (hi − lo)·U`, U uniform in [0, 1) with 53 random bits (§1.6's draw rule).
pub(crate) fn uniform(rng: &mut dyn RngCore, lo: f64, hi: f64) -> f64 {
    let u = (rng.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64);
    lo + (hi - lo) * u
}

pub(crate) fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

pub(crate) fn norm(v: [f64; 3]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

pub(crate) fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    norm(sub(a, b))
}

/// Sequential writer for observation layouts.
pub(crate) struct ObsWriter<'a> {
    out: &'a mut [f64],
    at: usize,
}

impl<'a> ObsWriter<'a> {
    pub fn new(out: &'a mut [f64]) -> Self {
        ObsWriter { out, at: 0 }
    }
    pub fn put(&mut self, values: &[f64]) -> &mut Self {
        self.out[self.at..self.at + values.len()].copy_from_slice(values);
        self.at += values.len();
        self
    }
    pub fn done(&self) {
        debug_assert_eq!(
            self.at,
            self.out.len(),
            "observation layout does not fill obs_dim"
        );
    }
}
