//! `soil diagnose labels`: how good the inverse model's demo labels can be, in seconds rather
//! than a training run. An inverse model (any `inverse.*` settings) is trained on rollouts of
//! a fixed source policy and labels the demos; the report puts its label error beside the
//! demo-mean constant's. Two sources answer two questions:
//! * `init`: the learner's initial policy (σ = e^init_log_std): SOIL's labels at iteration 0.
//! * `expert`: the published expert with its σ set to the agent's: the **oracle bound**, what
//!   an inverse model of this shape can reach when the agent's data covers the demo states.

use crate::consistency::{Consistency, DemoReplay};
use crate::train::config::{Method, RunConfig};
use crate::train::serial::load_demos;
use anyhow::{bail, Context, Result};
use serde::Serialize;
use soil_actor::rollout::RolloutError;
use soil_actor::runner::LocalRunner;
use soil_actor::EnvSpec;
use soil_actor::{Env, TaskId};
use soil_inverse::InverseTrainer;
use soil_learner::Learner;
use soil_nn::GaussianPolicy;
use soil_protocol::demos::DemoSet;
use soil_protocol::seeds::{derive, eval_items, train_items, Purpose};
use std::path::{Path, PathBuf};

/// Which policy generates the inverse model's training data.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Source {
    /// The learner's initial policy (SOIL at iteration 0).
    Init,
    /// The task's expert at the agent's σ (the oracle bound).
    Expert,
}

pub struct LabelArgs<'a> {
    pub cfg: RunConfig,
    pub source: Source,
    /// Expert policy file (Source::Expert).
    pub expert: Option<PathBuf>,
    /// Batches of `cfg.trajectories` episodes, each followed by one inverse-model iteration.
    pub iterations: usize,
    /// Evaluate BC warm starts on this many deterministic episodes ([`CloneEval`]).
    pub clone_eval: Option<usize>,
    /// Action dimensions (state_dims syntax) a third clone takes from the demos' own actions.
    pub clone_true_dims: Option<String>,
    /// Mean-action episodes of the same policy added to every training batch.
    pub with_mean_episodes: usize,
    pub threads: usize,
    pub assets: &'a Path,
}

/// One row per inverse-model iteration.
#[derive(Clone, Debug, Serialize)]
pub struct LabelRow {
    pub iteration: usize,
    pub buffer_size: usize,
    pub inv_loss_train: f64,
    pub inv_err_new: f64,
    /// ‖a′ − clip(a^d)‖² over the demo pairs.
    pub inv_err_demo: f64,
    /// The demo-mean constant's error on the same pairs.
    pub inv_err_demo_const: f64,
    /// Share of label entries at ±1 or beyond (saturated labels).
    pub saturated: f64,
}

/// What a BC warm start (§9.4 (b), ℓ kept) on the last labels gives before any NPG step, beside
/// the same warm start on the demos' own actions: how far the labels are from DAPG's start.
#[derive(Clone, Debug, Serialize)]
pub struct CloneEval {
    pub episodes: usize,
    pub labels_success: f64,
    pub labels_return: f64,
    pub actions_success: f64,
    pub actions_return: f64,
    /// The labels with `clone_true_dims` replaced by the demos' actions, where asked.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mixed: Option<MixedClone>,
}

/// A clone of labels whose `true_dims` are the demos' own actions.
#[derive(Clone, Debug, Serialize)]
pub struct MixedClone {
    pub true_dims: String,
    pub success: f64,
    pub ret: f64,
}

/// One actuator's share of the last labels' error: where the labels miss, by actuator. On the
/// oracle source (data covering the demo states) a label error near the constant's marks an
/// actuator whose action the observations do not identify.
#[derive(Clone, Debug, Serialize)]
pub struct ActuatorError {
    pub actuator: String,
    /// Mean (a′_j − clip(a^d_j))² over the demo pairs.
    pub label: f64,
    /// The same for the demo-mean constant.
    pub demo_mean: f64,
}

/// The last labels' error over one phase of the demos ([`per_phase`]).
#[derive(Clone, Debug, Serialize)]
pub struct PhaseError {
    pub phase: &'static str,
    /// Labelled pairs in the phase.
    pub pairs: usize,
    /// Mean ‖a′ − clip(a^d)‖² over them.
    pub label: f64,
    /// The same for the demo-mean constant (the mean over all pairs, as `inv_err_demo_const`).
    pub demo_mean: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct LabelReport {
    pub task: String,
    pub source: Source,
    pub log_std: f64,
    pub rows: Vec<LabelRow>,
    /// After the last iteration; None where the demos carry no initial states.
    pub consistency: Option<Consistency>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub clone: Option<CloneEval>,
    /// The last labels' error per actuator, in the model's actuator order.
    pub per_actuator: Vec<ActuatorError>,
    /// The last labels' error before and after the object first moves.
    pub per_phase: Vec<PhaseError>,
}

/// Runs the diagnostic; the demos must carry actions (to score the labels).
pub fn labels(a: LabelArgs) -> Result<LabelReport> {
    let cfg = &a.cfg;
    let task: TaskId = cfg.task;
    let demos = load_demos(cfg)?.context("diagnose labels needs --demos")?;
    if !demos.header.has_actions {
        bail!(
            "{}: the demos carry no actions, so their labels cannot be scored",
            cfg.demos
                .as_ref()
                .map_or(String::new(), |p| p.display().to_string())
        );
    }
    let (n, m) = (task.obs_dim(), task.act_dim());
    // A bad spec fails here, not after the rollouts and two clones.
    let true_dims = match &a.clone_true_dims {
        Some(spec) => Some((
            spec.clone(),
            soil_inverse::dims_within("--clone-true-dims", spec, m).with_context(|| {
                format!("--clone-true-dims lists action dimensions; {task} has {m}")
            })?,
        )),
        None => None,
    };
    let log_std = cfg.learner.init_log_std;
    let initial = Learner::new(
        cfg.learner.clone(),
        n,
        m,
        derive(cfg.seed, Purpose::Learner, 0, 0),
    )
    .policy()
    .clone();
    let policy: GaussianPolicy = match a.source {
        Source::Init => initial.clone(),
        Source::Expert => {
            let path = a
                .expert
                .as_ref()
                .context("the expert source needs a policy file")?;
            let mut p = crate::data::load_policy_for(path, task)?;
            p.set_log_std(&vec![log_std; m]);
            p
        }
    };
    let mut inverse = InverseTrainer::new(
        cfg.inverse.clone(),
        n,
        m,
        derive(cfg.seed, Purpose::Inverse, 0, 0),
    )?;
    let spec = EnvSpec::new(task, a.assets).with_variant(cfg.env.clone());
    let runner = LocalRunner::new(&spec, a.threads)?;
    let mut rows = Vec::new();
    let mut last_labels = None;
    let pb = crate::progress::bar(a.iterations, "batches");
    for k in 0..a.iterations {
        let items = train_items(cfg.seed, k, cfg.trajectories);
        // The mean-action episodes: seeded per batch, apart from the training items.
        let mean_items = eval_items(
            derive(cfg.seed, Purpose::Eval, k as u64, 1),
            a.with_mean_episodes,
            soil_protocol::Mode::Eval,
        );
        let mut batch = Vec::with_capacity(items.len() + mean_items.len());
        let rollouts = runner.run(&policy, k as u32, &items, &|_| pb.tick());
        let mean_rollouts = runner.run(&policy, k as u32, &mean_items, &|_| pb.tick());
        for r in rollouts.into_iter().chain(mean_rollouts) {
            match r {
                Ok(t) => batch.push(t),
                Err(RolloutError::Diverged { .. }) => {}
                Err(e) => return Err(e.into()),
            }
        }
        let (labels, stats) = inverse.iteration(&batch, &demos)?;
        let sat = labels.actions.iter().filter(|a| a.abs() >= 1.0).count();
        rows.push(LabelRow {
            iteration: k,
            buffer_size: stats.buffer_size,
            inv_loss_train: stats.inv_loss_train,
            inv_err_new: stats.inv_err_new,
            inv_err_demo: stats.inv_err_demo.unwrap_or(f64::NAN),
            inv_err_demo_const: stats.inv_err_demo_const.unwrap_or(f64::NAN),
            saturated: sat as f64 / labels.actions.len().max(1) as f64,
        });
        last_labels = Some(labels);
        pb.inc(1);
    }
    pb.finish_and_clear();
    let consistency = match (&last_labels, DemoReplay::new(&demos, &spec)?) {
        (Some(l), Some(replay)) => Some(replay.score(&l.actions)?),
        _ => None,
    };
    let clone = match (a.clone_eval, &last_labels) {
        (Some(episodes), Some(l)) => Some(clone_eval(
            cfg,
            &initial,
            l,
            &demos,
            episodes,
            true_dims.as_ref(),
            &a,
        )?),
        _ => None,
    };
    let per_actuator = match &last_labels {
        Some(l) => per_actuator(&demos, &l.actions, task, a.assets)?,
        None => Vec::new(),
    };
    let per_phase = match &last_labels {
        Some(l) => per_phase(&demos, &l.actions, task.object_motion_dims(), OBJECT_MOVED),
        None => Vec::new(),
    };
    Ok(LabelReport {
        task: task.to_string(),
        source: a.source,
        log_std,
        rows,
        consistency,
        clone,
        per_actuator,
        per_phase,
    })
}

/// [`ActuatorError`] of `labels` (rows as `InverseTrainer::label` orders them), named from
/// the task's model.
pub fn per_actuator(
    demos: &DemoSet,
    labels: &[f64],
    task: TaskId,
    assets: &Path,
) -> Result<Vec<ActuatorError>> {
    let m = demos.header.act_dim;
    let Some((actions, mean)) = executed_and_mean(demos) else {
        return Ok(Vec::new());
    };
    if actions.len() != labels.len() {
        bail!("the demos' actions do not match their labelled pairs");
    }
    let env = Env::new(task, assets)?;
    let rows = (labels.len() / m.max(1)).max(1) as f64;
    fn col(x: &[f64], j: usize, m: usize) -> impl Iterator<Item = &f64> {
        x.iter().skip(j).step_by(m)
    }
    Ok((0..m)
        .map(|j| {
            let label = col(labels, j, m)
                .zip(col(&actions, j, m))
                .map(|(l, a)| (l - a) * (l - a))
                .sum::<f64>();
            let demo_mean = col(&actions, j, m)
                .map(|a| (mean[j] - a) * (mean[j] - a))
                .sum::<f64>();
            ActuatorError {
                actuator: env
                    .sim()
                    .model()
                    .name(soil_mujoco::ObjKind::Actuator, j)
                    .unwrap_or_else(|| format!("actuator {j}")),
                label: label / rows,
                demo_mean: demo_mean / rows,
            }
        })
        .collect())
}

/// The demos' executed (clipped) actions over the labelled pairs and their mean, the scores'
/// references; None when the demos carry no actions or no pairs.
fn executed_and_mean(demos: &DemoSet) -> Option<(Vec<f64>, Vec<f64>)> {
    Some((
        InverseTrainer::executed_demo_actions(demos)?,
        InverseTrainer::demo_mean_action(demos)?,
    ))
}

/// How far (Euclidean, in the observation's units: metres or radians) the object's dimensions
/// must leave their first values for the object to count as moved.
pub const OBJECT_MOVED: f64 = 0.01;

/// [`PhaseError`] of `labels` (rows as `InverseTrainer::label` orders them: pairs t = 0..T−2
/// of each demo) before and after the first step t at which `dims` of s_t lie more than
/// `moved` from the episode's s_0. Where the error sits tells what the labels miss: on
/// relocate the demo-mean constant is a good label while the hand holds the ball (the
/// expert's grip is much the same in every demo), and labels learned from data that does not
/// hold the ball as the demos do are far worse than it there.
pub fn per_phase(
    demos: &DemoSet,
    labels: &[f64],
    dims: std::ops::RangeInclusive<usize>,
    moved: f64,
) -> Vec<PhaseError> {
    let (n, m) = (demos.header.obs_dim, demos.header.act_dim);
    let Some((actions, mean)) = executed_and_mean(demos) else {
        return Vec::new();
    };
    if actions.len() != labels.len() || *dims.end() >= n {
        return Vec::new();
    }
    // [pairs, label, demo_mean] for before, after.
    let mut acc = [[0.0; 3]; 2];
    let mut row = 0;
    for ep in &demos.episodes {
        let obs = &ep.observations;
        let start = &obs[dims.clone()];
        let mut after = false;
        for t in 0..ep.len().saturating_sub(1) {
            let now = &obs[t * n..][dims.clone()];
            let d2: f64 = now.iter().zip(start).map(|(x, x0)| (x - x0).powi(2)).sum();
            after |= d2.sqrt() > moved;
            let (l, a) = (&labels[row * m..][..m], &actions[row * m..][..m]);
            let sq = |x: &[f64]| x.iter().zip(a).map(|(x, a)| (x - a).powi(2)).sum::<f64>();
            let cell = &mut acc[after as usize];
            cell[0] += 1.0;
            cell[1] += sq(l);
            cell[2] += sq(&mean);
            row += 1;
        }
    }
    ["before the object moves", "once it has moved"]
        .into_iter()
        .zip(acc)
        .map(|(phase, [k, l, c])| PhaseError {
            phase,
            pairs: k as usize,
            label: l / k.max(1.0),
            demo_mean: c / k.max(1.0),
        })
        .collect()
}

/// [`CloneEval`]: the same BC (the learner's `bc` settings, ℓ kept, one seeded stream) from
/// the same initial policy, once on the labels and once on the demos' executed actions for
/// the same pairs.
fn clone_eval(
    cfg: &RunConfig,
    initial: &GaussianPolicy,
    labels: &soil_inverse::Labels,
    demos: &DemoSet,
    episodes: usize,
    true_dims: Option<&(String, Vec<usize>)>,
    a: &LabelArgs,
) -> Result<CloneEval> {
    use rand::SeedableRng;
    let actions = InverseTrainer::executed_demo_actions(demos)
        .filter(|a| a.len() == labels.actions.len())
        .context("the demos' actions do not match their labelled pairs")?;
    let score = |act: &[f64]| -> Result<(f64, f64)> {
        let mut p = initial.clone();
        let mut rng = rand_pcg::Pcg64::seed_from_u64(derive(cfg.seed, Purpose::Learner, 1, 0));
        soil_learner::bc::bc_on_samples(
            &mut p,
            &labels.obs,
            act,
            soil_learner::bc::LogStd::Keep,
            &cfg.learner.bc,
            &mut rng,
        );
        let (r, _) = crate::eval::run(crate::eval::EvalArgs {
            task: cfg.task,
            policy: &p,
            policy_name: String::new(),
            episodes,
            seed: cfg.seed,
            mode: soil_protocol::Mode::Eval,
            threads: a.threads,
            assets: a.assets,
            variant: &cfg.env,
            show_progress: false,
            episodes_csv: None,
        })?;
        Ok((r.stats.success_percent, r.stats.return_mean))
    };
    let (labels_success, labels_return) = score(&labels.actions)?;
    let (actions_success, actions_return) = score(&actions)?;
    let mixed = match true_dims {
        Some((spec, dims)) => {
            let m = demos.header.act_dim;
            let mut mixed = labels.actions.clone();
            for (row, truth) in mixed.chunks_exact_mut(m).zip(actions.chunks_exact(m)) {
                for &d in dims {
                    row[d] = truth[d];
                }
            }
            let (success, ret) = score(&mixed)?;
            Some(MixedClone {
                true_dims: spec.clone(),
                success,
                ret,
            })
        }
        None => None,
    };
    Ok(CloneEval {
        episodes,
        labels_success,
        labels_return,
        actions_success,
        actions_return,
        mixed,
    })
}

/// The report as a markdown table.
pub fn markdown(r: &LabelReport) -> String {
    let mut s = format!(
        "labels of {} demos, inverse model trained on {:?} rollouts at log σ = {}\n\n\
         | iteration | buffer | train loss | error on new batch | label error | demo-mean error | saturated |\n\
         |---:|---:|---:|---:|---:|---:|---:|\n",
        r.task, r.source, r.log_std
    );
    for row in &r.rows {
        s += &format!(
            "| {} | {} | {:.3} | {:.3} | {:.3} | {:.3} | {:.1} % |\n",
            row.iteration,
            row.buffer_size,
            row.inv_loss_train,
            row.inv_err_new,
            row.inv_err_demo,
            row.inv_err_demo_const,
            100.0 * row.saturated
        );
    }
    if let Some(c) = &r.consistency {
        s += &format!(
            "\nlabel consistency (next-state error from the demo's true state, mean ‖Δobs‖²): \
             label {:.3e}, demo-mean action {:.3e}, the demo's own action {:.3e}; \
             hand joints only: label {:.3e}, demo mean {:.3e}\n",
            c.label, c.demo_mean, c.demo_action, c.hand_label, c.hand_demo_mean
        );
    }
    if !r.per_actuator.is_empty() {
        let mut v: Vec<&ActuatorError> = r.per_actuator.iter().collect();
        v.sort_by(|a, b| b.label.total_cmp(&a.label));
        let list: Vec<String> = v
            .iter()
            .map(|e| format!("{} {:.3}/{:.3}", e.actuator, e.label, e.demo_mean))
            .collect();
        s += &format!(
            "\nper actuator (label error / demo-mean error; worst first): {}\n",
            list.join(", ")
        );
    }
    if !r.per_phase.is_empty() {
        let list: Vec<String> = r
            .per_phase
            .iter()
            .map(|p| {
                format!(
                    "{} ({} pairs) {:.3}/{:.3}",
                    p.phase, p.pairs, p.label, p.demo_mean
                )
            })
            .collect();
        s += &format!(
            "\nper phase (label error / demo-mean error): {}\n",
            list.join("; ")
        );
    }
    if let Some(c) = &r.clone {
        s += &format!(
            "\nBC warm start, {} deterministic episodes: on the labels {:.1} % (return {:.1}); \
             on the demos' own actions {:.1} % (return {:.1})\n",
            c.episodes, c.labels_success, c.labels_return, c.actions_success, c.actions_return
        );
        if let Some(x) = &c.mixed {
            s += &format!(
                "on the labels with action dimensions {} from the demos: {:.1} % (return {:.1})\n",
                x.true_dims, x.success, x.ret
            );
        }
    }
    s
}

/// The run configuration of a diagnostic: SOIL's defaults for the task, then the file and
/// the overrides, as `soil train` resolves them.
pub fn config(
    file: Option<&Path>,
    task: TaskId,
    demos: &Path,
    sets: &[String],
) -> Result<RunConfig> {
    let mut sets = sets.to_vec();
    sets.insert(0, format!("demos={:?}", demos.display().to_string()));
    RunConfig::resolve(file, Some(task), Some(Method::Soil), &sets)
}

#[cfg(test)]
mod tests {
    use super::*;
    use soil_protocol::demos::{DemoEpisode, DemoHeader};

    /// obs = [x, y, object]; one action.
    fn episode(object: &[f64], actions: &[f64]) -> DemoEpisode {
        DemoEpisode {
            observations: object.iter().flat_map(|&o| [0.0, 0.0, o]).collect(),
            actions: Some(actions.to_vec()),
            rewards: vec![0.0; object.len()],
            init_state: None,
        }
    }

    #[test]
    fn per_phase_splits_each_demo_where_its_object_first_moves() {
        let demos = DemoSet {
            header: DemoHeader {
                task: "relocate".into(),
                obs_dim: 3,
                act_dim: 1,
                has_actions: true,
                source: "test".into(),
            },
            episodes: vec![
                // Moves at t = 2 and comes back at t = 3: still "moved" from t = 2 on.
                episode(&[0.0, 0.0, 0.5, 0.0, 0.0], &[1.0, 1.0, -1.0, -3.0, 9.0]),
                // Within the threshold all along.
                episode(&[0.0, 0.005, 0.0], &[0.0, 0.0, 9.0]),
            ],
        };
        // Pairs: ep 0 t = 0..3, ep 1 t = 0..1; executed actions 1, 1, −1, −1 (clipped), 0, 0:
        // their mean is 0.
        let labels = [1.0, 1.0, 1.0, 1.0, 0.0, 0.0];
        let p = per_phase(&demos, &labels, 2..=2, OBJECT_MOVED);
        assert_eq!(p.len(), 2);
        assert_eq!((p[0].pairs, p[1].pairs), (4, 2));
        assert_eq!((p[0].label, p[0].demo_mean), (0.0, 0.5));
        assert_eq!((p[1].label, p[1].demo_mean), (4.0, 1.0));
        // Labels that do not match the pairs give no split rather than a wrong one.
        assert!(per_phase(&demos, &labels[..5], 2..=2, OBJECT_MOVED).is_empty());
    }
}
