//! Work items and the trajectories they produce.

use serde::{Deserialize, Serialize};

/// How the policy acts during an episode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[repr(u8)]
pub enum Mode {
    /// Stochastic actions a = μ(s) + σ⊙ε (training rollouts, algorithms §1.4).
    Train = 0,
    /// The mean action μ(s) (evaluation, demonstration recording).
    Eval = 1,
}

/// One episode to run: a trajectory is a pure function of the task, the policy weights and
/// `seed` (reset randomization and action noise are both drawn from it).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct WorkItem {
    pub iteration: u32,
    pub episode: u32,
    pub seed: u64,
    pub mode: Mode,
}

/// A finished episode of T steps. Observations hold T+1 rows: row T is the state after the
/// last action, which mjrl drops and SOIL's inverse model needs (algorithms §9.2).
/// Stored in f32, the precision of the shared-memory payload, so that the serial trainer and
/// the distributed runtime learn from identical numbers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Trajectory {
    pub item: WorkItem,
    pub policy_version: u32,
    pub obs_dim: usize,
    pub act_dim: usize,
    /// (T+1) × obs_dim, row-major.
    pub observations: Vec<f32>,
    /// T × act_dim: the unclipped sample (the environment executed its clipped copy).
    pub actions: Vec<f32>,
    pub rewards: Vec<f32>,
    /// The task's per-step success flag (adroit-tasks §1.8).
    pub goal_achieved: Vec<bool>,
    /// True when the task ended the episode (pen drop). Time-limit ends are false here;
    /// the learner decides how to treat them (algorithms §2: as terminal, like mjrl).
    pub terminated: bool,
}

impl Trajectory {
    pub fn len(&self) -> usize {
        self.rewards.len()
    }

    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }

    pub fn obs(&self, t: usize) -> &[f32] {
        &self.observations[t * self.obs_dim..(t + 1) * self.obs_dim]
    }

    pub fn action(&self, t: usize) -> &[f32] {
        &self.actions[t * self.act_dim..(t + 1) * self.act_dim]
    }

    pub fn total_reward(&self) -> f64 {
        self.rewards.iter().map(|&r| r as f64).sum()
    }

    pub fn goal_steps(&self) -> usize {
        self.goal_achieved.iter().filter(|&&g| g).count()
    }

    /// DAPG's episode success: strictly more than `threshold` goal steps (adroit-tasks §1.8).
    pub fn succeeded(&self, threshold: usize) -> bool {
        self.goal_steps() > threshold
    }

    /// Checks the array sizes against each other, so a corrupt payload is caught at the border.
    pub fn validate(&self) -> Result<(), String> {
        let t = self.rewards.len();
        if self.observations.len() != (t + 1) * self.obs_dim {
            return Err(format!(
                "trajectory {}/{}: {} observation values for {} steps of dim {}",
                self.item.iteration,
                self.item.episode,
                self.observations.len(),
                t,
                self.obs_dim
            ));
        }
        if self.actions.len() != t * self.act_dim || self.goal_achieved.len() != t {
            return Err(format!(
                "trajectory {}/{}: {} action values and {} goal flags for {} steps of dim {}",
                self.item.iteration,
                self.item.episode,
                self.actions.len(),
                self.goal_achieved.len(),
                t,
                self.act_dim
            ));
        }
        Ok(())
    }
}
