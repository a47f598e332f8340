//! The pure function at the centre of the design (architecture §1):
//! `rollout(task, policy, work item) → trajectory`. Reset randomization and action noise are
//! drawn from two streams keyed by the item's seed, so who runs an item, and how often,
//! cannot change what it produces.

use crate::{Env, EnvError, TaskId};
use rand::SeedableRng;
use rand_pcg::Pcg64;
use soil_mujoco::Warnings;
use soil_nn::GaussianPolicy;
use soil_protocol::seeds::mix;
use soil_protocol::{Mode, Trajectory, WorkItem};

#[derive(Debug, thiserror::Error)]
pub enum RolloutError {
    #[error(transparent)]
    Env(#[from] EnvError),
    /// MuJoCo flagged the physics as broken; the trajectory must not reach the learner.
    #[error("{task} episode {episode} (iteration {iteration}, seed {seed}) diverged at step {step}: MuJoCo warning {warnings}")]
    Diverged {
        task: TaskId,
        iteration: u32,
        episode: u32,
        seed: u64,
        step: usize,
        warnings: Warnings,
    },
    #[error("policy expects {policy_obs}-dim observations and {policy_act}-dim actions; {task} has {obs} and {act}")]
    PolicyShape {
        task: TaskId,
        policy_obs: usize,
        policy_act: usize,
        obs: usize,
        act: usize,
    },
}

/// Warnings that make a step's physics untrustworthy (lost constraints or a reset by MuJoCo).
fn harmful(w: Warnings) -> bool {
    w.names().any(|n| n != "VGEOMFULL")
}

/// Scratch buffers kept between episodes so the step loop does not allocate.
#[derive(Default)]
pub struct Scratch {
    obs: Vec<f64>,
    action: Vec<f64>,
}

/// The stream an item's reset randomisation is drawn from.
pub fn reset_rng(item: &WorkItem) -> Pcg64 {
    Pcg64::seed_from_u64(mix(item.seed ^ 0x5eed_0001))
}

/// What the reset of `item` randomised, without running the episode: the task's model fields
/// of `get_env_state` (hammer's `board_pos`, relocate's `obj_pos` and `target_pos`, ...), one
/// value per coordinate (`board_pos[2]`); the joint state (qpos, qvel, hand_qpos) is left out.
/// It lets a success rate be read against the conditions each episode started from.
pub fn reset_conditions(env: &mut Env, item: &WorkItem) -> Vec<(String, f64)> {
    env.reset(&mut reset_rng(item));
    let state = env.state();
    let mut out = Vec::new();
    for (key, values) in &state.0 {
        if matches!(key.as_str(), "qpos" | "qvel" | "hand_qpos") {
            continue;
        }
        out.extend(
            values
                .iter()
                .enumerate()
                .map(|(i, &v)| (format!("{key}[{i}]"), v)),
        );
    }
    out
}

/// Runs one episode of at most the task's horizon.
///
/// The action recorded is the f32-rounded policy sample, unclipped; the environment executes
/// that same rounded value, clipped (algorithms §1.4), so the stored (s, a, s′) triple is exactly
/// what happened, which SOIL's inverse model relies on.
pub fn rollout(
    env: &mut Env,
    policy: &GaussianPolicy,
    policy_version: u32,
    item: WorkItem,
    scratch: &mut Scratch,
) -> Result<Trajectory, RolloutError> {
    rollout_watched(env, policy, policy_version, item, scratch, &mut |_, _| {})
}

/// [`rollout`], calling `watch(env, t)` on the state after the reset (t = 0) and after each
/// step t + 1: what `soil render` draws, the very episode evaluation runs.
pub fn rollout_watched(
    env: &mut Env,
    policy: &GaussianPolicy,
    policy_version: u32,
    item: WorkItem,
    scratch: &mut Scratch,
    watch: &mut dyn FnMut(&mut Env, usize),
) -> Result<Trajectory, RolloutError> {
    let (n, m) = (env.obs_dim(), env.act_dim());
    if policy.obs_dim() != n || policy.act_dim() != m {
        return Err(RolloutError::PolicyShape {
            task: env.id(),
            policy_obs: policy.obs_dim(),
            policy_act: policy.act_dim(),
            obs: n,
            act: m,
        });
    }
    let horizon = env.horizon();
    let mut reset_rng = reset_rng(&item);
    let mut noise_rng = Pcg64::seed_from_u64(mix(item.seed ^ 0x5eed_0002));
    let mut traj = Trajectory {
        item,
        policy_version,
        obs_dim: n,
        act_dim: m,
        observations: Vec::with_capacity((horizon + 1) * n),
        actions: Vec::with_capacity(horizon * m),
        rewards: Vec::with_capacity(horizon),
        goal_achieved: Vec::with_capacity(horizon),
        terminated: false,
    };
    scratch.obs.resize(n, 0.0);
    scratch.action.resize(m, 0.0);
    scratch.obs.copy_from_slice(env.reset(&mut reset_rng));
    watch(env, 0);
    traj.observations
        .extend(scratch.obs.iter().map(|&x| x as f32));
    for t in 0..horizon {
        match item.mode {
            Mode::Train => policy.sample(&scratch.obs, &mut noise_rng, &mut scratch.action),
            Mode::Eval => policy.mean(&scratch.obs, &mut scratch.action),
        }
        for a in scratch.action.iter_mut() {
            let a32 = *a as f32;
            traj.actions.push(a32);
            *a = a32 as f64;
        }
        let step = env.step(&scratch.action)?;
        if harmful(step.warnings) || !step.reward.is_finite() {
            return Err(RolloutError::Diverged {
                task: env.id(),
                iteration: item.iteration,
                episode: item.episode,
                seed: item.seed,
                step: t,
                warnings: step.warnings,
            });
        }
        scratch.obs.copy_from_slice(env.observation());
        watch(env, t + 1);
        traj.observations
            .extend(scratch.obs.iter().map(|&x| x as f32));
        traj.rewards.push(step.reward as f32);
        traj.goal_achieved.push(step.goal_achieved);
        if step.done {
            traj.terminated = true;
            break;
        }
    }
    Ok(traj)
}

/// Success rate and return statistics of a set of episodes, by the task's own criterion.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct EpisodeStats {
    pub episodes: usize,
    /// Percentage of episodes with more goal steps than the task's threshold (§1.8).
    pub success_percent: f64,
    pub return_mean: f64,
    pub return_std: f64,
    pub return_min: f64,
    pub return_max: f64,
    pub steps: usize,
}

impl EpisodeStats {
    pub fn of(task: TaskId, trajs: &[Trajectory]) -> EpisodeStats {
        let returns: Vec<f64> = trajs.iter().map(Trajectory::total_reward).collect();
        let k = returns.len().max(1) as f64;
        let mean = returns.iter().sum::<f64>() / k;
        let var = returns.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / k;
        let successes = trajs
            .iter()
            .filter(|t| t.succeeded(task.success_threshold()))
            .count();
        EpisodeStats {
            episodes: trajs.len(),
            success_percent: 100.0 * successes as f64 / k,
            return_mean: mean,
            return_std: var.sqrt(),
            return_min: returns.iter().cloned().fold(f64::INFINITY, f64::min),
            return_max: returns.iter().cloned().fold(f64::NEG_INFINITY, f64::max),
            steps: trajs.iter().map(Trajectory::len).sum(),
        }
    }
}
