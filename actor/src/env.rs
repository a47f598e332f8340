//! [`Env`]: one ADROIT task on its own MuJoCo instance, with the machinery the four tasks
//! share: action clipping and mapping (adroit-tasks §1.4), frame skip and the "stale
//! kinematics" step pipeline (§1.5), the reset pipeline (§1.6), horizon and warnings.

use crate::assets;
use crate::tasks::{self, Task, TaskId};
use crate::variant::{EnvVariant, VariantError};
use rand::RngCore;
use soil_mujoco::{MjError, Model, ObjKind, Sim, Warnings};
use soil_protocol::{EnvState, StateError};
use std::path::{Path, PathBuf};

/// MuJoCo substeps per environment step (0.01 s).
pub const FRAME_SKIP: usize = 5;

#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    #[error("ADROIT assets not found: {path} does not exist; {hint}")]
    AssetsMissing { path: String, hint: String },
    #[error(transparent)]
    Mujoco(#[from] MjError),
    #[error(transparent)]
    Variant(#[from] VariantError),
    #[error("{task}: {source}")]
    State { task: TaskId, source: StateError },
    #[error("{task} takes {expected}-dim actions, got {found}")]
    ActionDim {
        task: TaskId,
        expected: usize,
        found: usize,
    },
}

/// What one environment step produced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step {
    pub reward: f64,
    /// The task's per-step success flag (`goal_achieved`, §1.8).
    pub goal_achieved: bool,
    /// The task ended the episode (only pen, on a drop). The horizon is the caller's business.
    pub done: bool,
    /// MuJoCo warnings raised in this step's substeps; see [`Warnings::diverged`].
    pub warnings: Warnings,
}

/// What an environment is built from: the task, the assets folder and the learner-side
/// variant (`env.*` keys; the task as specified when default).
#[derive(Debug, Clone, PartialEq)]
pub struct EnvSpec {
    pub task: TaskId,
    pub assets: PathBuf,
    pub variant: EnvVariant,
}

impl EnvSpec {
    pub fn new(task: TaskId, assets: impl Into<PathBuf>) -> EnvSpec {
        EnvSpec {
            task,
            assets: assets.into(),
            variant: EnvVariant::default(),
        }
    }

    pub fn with_variant(mut self, variant: EnvVariant) -> EnvSpec {
        self.variant = variant;
        self
    }

    pub fn build(&self) -> Result<Env, EnvError> {
        let path = self.assets.join(self.task.xml_file());
        if !path.is_file() {
            return Err(EnvError::AssetsMissing {
                path: path.display().to_string(),
                hint: assets::missing_hint(),
            });
        }
        Env::from_model(self.task, self.variant.load(self.task, &self.assets)?)
    }
}

pub struct Env {
    sim: Sim,
    task: Box<dyn Task>,
    act_mid: Vec<f64>,
    act_half: Vec<f64>,
    obs: Vec<f64>,
}

impl Env {
    /// Loads the task's XML from `assets_dir` and applies the post-load model edits (§1.3).
    pub fn new(id: TaskId, assets_dir: &Path) -> Result<Env, EnvError> {
        EnvSpec::new(id, assets_dir).build()
    }

    /// As [`Env::new`], from the default assets folder ([`assets::default_dir`]).
    pub fn from_default_assets(id: TaskId) -> Result<Env, EnvError> {
        Env::new(id, &assets::default_dir())
    }

    /// Wraps an already loaded (possibly modified) model of task `id`.
    pub fn from_model(id: TaskId, mut model: Model) -> Result<Env, EnvError> {
        apply_actuator_edits(&mut model)?;
        let task = tasks::bind(id, &model)?;
        let range = model.actuator_ctrlrange();
        let act_mid = range.chunks(2).map(|r| 0.5 * (r[0] + r[1])).collect();
        let act_half = range.chunks(2).map(|r| 0.5 * (r[1] - r[0])).collect();
        let mut sim = Sim::new(model);
        sim.forward();
        let obs = vec![0.0; task.obs_dim()];
        let mut env = Env {
            sim,
            task,
            act_mid,
            act_half,
            obs,
        };
        env.task.init(&mut env.sim);
        env.observe();
        Ok(env)
    }

    pub fn id(&self) -> TaskId {
        self.task.id()
    }
    pub fn obs_dim(&self) -> usize {
        self.obs.len()
    }
    pub fn act_dim(&self) -> usize {
        self.act_mid.len()
    }
    pub fn horizon(&self) -> usize {
        self.id().horizon()
    }
    pub fn sim(&self) -> &Sim {
        &self.sim
    }
    /// For variants and tests that edit the model or the state directly.
    pub fn sim_mut(&mut self) -> &mut Sim {
        &mut self.sim
    }

    /// The observation of the current state, as the task reads it from `mjData` (§1.5).
    pub fn observation(&self) -> &[f64] {
        &self.obs
    }

    fn observe(&mut self) {
        self.task.observe(&self.sim, &mut self.obs);
    }

    /// `mj_resetData`, the task's randomization of model fields (drawn from `rng` in the task's
    /// fixed order), `mj_forward`; returns the first observation (§1.6).
    pub fn reset(&mut self, rng: &mut dyn RngCore) -> &[f64] {
        self.sim.reset();
        self.task.randomize(self.sim.model_mut(), rng);
        self.sim.forward();
        self.observe();
        &self.obs
    }

    /// A full reset, then the given state: how demonstrations are restored (§7.5).
    pub fn reset_to(&mut self, state: &EnvState) -> Result<&[f64], EnvError> {
        self.sim.reset();
        self.set_state(state)?;
        Ok(&self.obs)
    }

    /// hand_dapg's `get_env_state`.
    pub fn state(&self) -> EnvState {
        self.task.get_state(&self.sim)
    }

    /// hand_dapg's `set_env_state`: qpos, qvel and the task's model fields, then `mj_forward`.
    /// ctrl, time and warmstart are left as they are, as in both references.
    pub fn set_state(&mut self, state: &EnvState) -> Result<(), EnvError> {
        let id = self.id();
        let (nq, nv) = (self.sim.model().nq(), self.sim.model().nv());
        let qpos = state
            .get("qpos", nq)
            .map_err(|source| EnvError::State { task: id, source })?;
        let qvel = state
            .get("qvel", nv)
            .map_err(|source| EnvError::State { task: id, source })?;
        self.task
            .set_model_state(self.sim.model_mut(), state)
            .map_err(|source| EnvError::State { task: id, source })?;
        self.sim.qpos_mut().copy_from_slice(qpos);
        self.sim.qvel_mut().copy_from_slice(qvel);
        self.sim.forward();
        self.observe();
        Ok(())
    }

    /// Clips `action` to [−1, 1], maps it onto the control ranges, holds it for 5 substeps and
    /// reads observation, reward and success straight from the data, without `mj_forward`.
    pub fn step(&mut self, action: &[f64]) -> Result<Step, EnvError> {
        if action.len() != self.act_dim() {
            return Err(EnvError::ActionDim {
                task: self.id(),
                expected: self.act_dim(),
                found: action.len(),
            });
        }
        let ctrl = self.sim.ctrl_mut();
        for i in 0..action.len() {
            // NaN clips to NaN; MuJoCo then flags BADCTRL and the episode is reported diverged.
            ctrl[i] = self.act_mid[i] + action[i].clamp(-1.0, 1.0) * self.act_half[i];
        }
        let warnings = self.sim.step(FRAME_SKIP);
        self.observe();
        let o = self.task.evaluate(&self.sim);
        Ok(Step {
            reward: o.reward,
            goal_achieved: o.goal_achieved,
            done: o.done,
            warnings,
        })
    }
}

/// adroit-tasks §1.3: wrist gains (10, −10) and finger gains (1, −1), over the actuator index
/// ranges given by name. No-ops with these assets, applied for fidelity to the references.
fn apply_actuator_edits(model: &mut Model) -> Result<(), MjError> {
    for (first, last, gain) in [("A_WRJ1", "A_WRJ0", 10.0), ("A_FFJ3", "A_THJ0", 1.0)] {
        let (a, b) = (
            model.id(ObjKind::Actuator, first)?,
            model.id(ObjKind::Actuator, last)?,
        );
        for i in a..=b {
            model.gainprm_of(i)[..3].copy_from_slice(&[gain, 0.0, 0.0]);
            model.biasprm_of(i)[..3].copy_from_slice(&[0.0, -gain, 0.0]);
        }
    }
    Ok(())
}
