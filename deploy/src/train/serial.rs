//! The serial trainer: Algorithm 1 in one process. It wires the same role types the
//! distributed runtime uses — the actor's rollouts (here on local threads), the inverse-model
//! trainer and the learner — so the two give the same numbers for the same seed.

use super::checkpoint::Checkpoint;
use super::config::{Method, RunConfig};
use super::rundir::{RunDir, CHECKPOINT, CONFIG};
use crate::demos;
use anyhow::{bail, Context, Result};
use serde_json::{json, Map, Value};
use soil_actor::rollout::{EpisodeStats, RolloutError};
use soil_actor::runner::LocalRunner;
use soil_actor::EnvSpec;
use soil_inverse::{labels_log, InverseTrainer, Schedule};
use soil_learner::state_reward::{report_true_returns, shape_into_row, StateReward};
use soil_learner::{DemoPairs, Learner};
use soil_protocol::demos::DemoSet;
use soil_protocol::seeds::{derive, Purpose};
use soil_protocol::{Mode, Trajectory, WorkItem};
use std::path::Path;
use std::time::Instant;

/// The training work items of iteration `k`: episode j runs on `derive(seed, Train, k, j)`.
pub fn train_items(seed: u64, k: usize, n: usize) -> Vec<WorkItem> {
    soil_protocol::seeds::train_items(seed, k, n)
}

/// Loads the run's demonstrations and checks they fit the method.
pub fn load_demos(cfg: &RunConfig) -> Result<Option<DemoSet>> {
    let Some(path) = &cfg.demos else {
        return Ok(None);
    };
    if !cfg.method.uses_demos() {
        return Ok(None);
    }
    let set = demos::load(path, cfg.task)?;
    if cfg.method.needs_demo_actions() && !set.header.has_actions {
        bail!(
            "{}: method {} needs demonstrations with actions, but this file is state-only ({})",
            path.display(),
            cfg.method.name(),
            set.header.source
        );
    }
    Ok(Some(set))
}

pub struct Options<'a> {
    pub assets: &'a Path,
    pub threads: usize,
    pub resume: bool,
    pub quiet: bool,
    /// Stop (checkpointed) after this many iterations in this invocation, as an interruption would.
    pub stop_after: Option<usize>,
}

/// Splits results into trajectories and diverged episodes (dropped, counted, logged); any
/// other error ends the run.
fn collect(results: Vec<Result<Trajectory, RolloutError>>) -> Result<(Vec<Trajectory>, usize)> {
    let mut ok = Vec::with_capacity(results.len());
    let mut diverged = 0;
    for r in results {
        match r {
            Ok(t) => ok.push(t),
            Err(e @ RolloutError::Diverged { .. }) => {
                tracing::warn!("{e}; episode dropped from the batch");
                diverged += 1;
            }
            Err(e) => return Err(e.into()),
        }
    }
    Ok((ok, diverged))
}

pub fn run(cfg: RunConfig, dir: &RunDir, opt: Options) -> Result<()> {
    let config_toml = cfg.to_toml();
    let task = cfg.task;
    let demos = load_demos(&cfg)?;
    let spec = EnvSpec::new(task, opt.assets).with_variant(cfg.env.clone());
    let runner = LocalRunner::new(&spec, opt.threads)?;
    let (n, m) = (task.obs_dim(), task.act_dim());

    // Fresh start or resume.
    let (mut learner, mut inverse, mut state_reward, start, mut best_score, mut best_policy) =
        if let Some(ck) = dir.resume_from(opt.resume, &config_toml)? {
            // The config being run; the next checkpoint carries it too.
            dir.write(CONFIG, config_toml.as_bytes())?;
            let name = dir.path(CHECKPOINT).display().to_string();
            let (learner, state_reward) = ck.learner_side(&name)?;
            let inverse = match &ck.inverse {
                Some(b) => Some(
                    InverseTrainer::from_bytes(b)
                        .with_context(|| format!("{name}: inverse-model state"))?,
                ),
                None => None,
            };
            (
                learner,
                inverse,
                state_reward,
                ck.iterations_done,
                ck.best_eval_score,
                ck.best_policy_json,
            )
        } else {
            dir.write(CONFIG, config_toml.as_bytes())?;
            dir.write_rows(&[])?;
            let mut learner = Learner::new(
                cfg.learner.clone(),
                n,
                m,
                derive(cfg.seed, Purpose::Learner, 0, 0),
            );
            learner.set_success_threshold(task.success_threshold());
            learner.start_from_demos(cfg.method.bc_pretrain(), demos.as_ref())?;
            let inverse = match cfg.method.inverse_model() {
                true => Some(InverseTrainer::new(
                    cfg.inverse.clone(),
                    n,
                    m,
                    derive(cfg.seed, Purpose::Inverse, 0, 0),
                )?),
                false => None,
            };
            let state_reward = new_state_reward(&cfg, demos.as_ref())?;
            (learner, inverse, state_reward, 0, f64::NEG_INFINITY, None)
        };

    let dapg_pairs = match (
        &demos,
        cfg.method.demo_term() && !cfg.method.inverse_model(),
    ) {
        (Some(set), true) => Some(DemoPairs::from_demo_set(set)?), // every (s, a) of every demo (§6.1)
        _ => None,
    };
    let eval_items = crate::eval::eval_items(cfg.seed, cfg.eval_episodes, Mode::Eval);
    let iterations = if cfg.method == Method::Bc {
        1
    } else {
        cfg.iterations
    };
    let mut rows = dir.rows()?;
    let pb = crate::progress::bar(iterations, "iterations");
    pb.set_position(start as u64);
    if opt.quiet {
        pb.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }

    let end = opt
        .stop_after
        .map_or(iterations, |n| (start + n).min(iterations));
    for k in start..end {
        let t_iter = Instant::now();
        let mut row = Map::new();
        row.insert("iteration".into(), json!(k));

        // 1. Sample (§2).
        let t0 = Instant::now();
        let items = train_items(cfg.seed, k, cfg.trajectories);
        let (batch, diverged) = if cfg.method == Method::Bc {
            (Vec::new(), 0)
        } else {
            let pbs = &pb;
            collect(runner.run(learner.policy(), k as u32, &items, &|_| pbs.tick()))?
        };
        let time_sampling = t0.elapsed().as_secs_f64();
        row.insert("time_sampling".into(), json!(time_sampling));
        row.insert("num_diverged".into(), json!(diverged));
        row.insert(
            "env_steps".into(),
            json!(batch.iter().map(Trajectory::len).sum::<usize>()),
        );

        // 2–4. Inverse model: buffer, N_inv updates, relabel all demos (§9.5).
        let soil_pairs = match (&mut inverse, &demos) {
            (Some(inv), Some(set)) => {
                let (labels, stats) = match inv.config().schedule {
                    Schedule::Batch => inv.iteration(&batch, set)?,
                    // Slot j is episode j, or None where it diverged (as `soil-inverse` sees it).
                    Schedule::Streaming => {
                        let mut it = batch.iter().peekable();
                        let slots: Vec<Option<&Trajectory>> = (0..cfg.trajectories as u32)
                            .map(|j| it.next_if(|t| t.item.episode == j))
                            .collect();
                        inv.iteration_streamed(&slots, set)?
                    }
                };
                merge_into(&mut row, serde_json::to_value(&stats)?);
                if labels_log::due(inv.config().save_labels_every, k as u32) {
                    labels_log::write(dir.root(), k as u32, labels.act_dim, &labels.actions)?;
                }
                Some(DemoPairs {
                    obs: labels.obs,
                    actions: labels.actions,
                })
            }
            _ => None,
        };

        // §11 baselines: the learner sees the shaped rewards.
        let shaped = shape_into_row(state_reward.as_mut(), k as u64, &batch, &mut row)?;

        // 5–7. Advantages, policy update, baseline fit (§3–6).
        if cfg.method != Method::Bc {
            let pairs = soil_pairs.as_ref().or(dapg_pairs.as_ref());
            let metrics = learner.update(shaped.as_deref().unwrap_or(&batch), pairs);
            merge_into(&mut row, serde_json::to_value(&metrics)?);
            if shaped.is_some() {
                report_true_returns(&mut row, metrics.stoc_pol_mean, &batch);
            }
        }

        // 8. Evaluate on the fixed seeds (§7.1 step 7).
        let t0 = Instant::now();
        let (eval, eval_div) =
            collect(runner.run(learner.policy(), k as u32 + 1, &eval_items, &|_| {}))?;
        let stats = EpisodeStats::of(task, &eval);
        row.insert("eval_score".into(), json!(stats.return_mean));
        row.insert("eval_success".into(), json!(stats.success_percent));
        row.insert("eval_diverged".into(), json!(eval_div));
        row.insert(
            "eval_env_steps".into(),
            json!(eval.iter().map(Trajectory::len).sum::<usize>()),
        );
        row.insert("time_eval".into(), json!(t0.elapsed().as_secs_f64()));
        row.insert(
            "time_iteration".into(),
            json!(t_iter.elapsed().as_secs_f64()),
        );

        if stats.return_mean > best_score && !eval.is_empty() {
            best_score = stats.return_mean;
            best_policy = Some(learner.policy().to_json_string());
        }
        let summary = summary_line(&row);
        dir.append_row(&mut rows, row)?;
        dir.write("policy.json", learner.policy().to_json_string().as_bytes())?;
        if let Some(b) = &best_policy {
            dir.write("best_policy.json", b.as_bytes())?;
        }
        if (k + 1) % cfg.checkpoint_every.max(1) == 0 || k + 1 == end {
            let ck = Checkpoint {
                iterations_done: k + 1,
                learner: learner.to_bytes(),
                inverse: inverse.as_ref().map(InverseTrainer::to_bytes),
                state_reward: state_reward.as_ref().map(StateReward::to_bytes),
                best_eval_score: best_score,
                best_policy_json: best_policy.clone(),
                config_toml: config_toml.clone(),
            };
            dir.write(CHECKPOINT, &ck.to_bytes())?;
        }
        pb.inc(1);
        if opt.quiet || pb.is_hidden() {
            eprintln!("{summary}");
        } else {
            pb.println(summary);
        }
    }
    pb.finish_and_clear();
    Ok(())
}

/// The §11 baseline's reward model for a fresh run (None for the other methods).
pub fn new_state_reward(cfg: &RunConfig, demos: Option<&DemoSet>) -> Result<Option<StateReward>> {
    match (&cfg.state_reward, demos) {
        (Some(sc), Some(set)) if cfg.method.state_reward().is_some() => Ok(Some(
            StateReward::from_demo_set(sc.clone(), set, derive(cfg.seed, Purpose::Learner, 0, 2))?,
        )),
        _ => Ok(None),
    }
}

fn merge_into(row: &mut Map<String, Value>, v: Value) {
    if let Value::Object(m) = v {
        for (k, v) in m {
            row.insert(k, v);
        }
    }
}

fn summary_line(row: &Map<String, Value>) -> String {
    let f = |k: &str| row.get(k).and_then(Value::as_f64);
    let mut s = format!("iter {:>3}", row["iteration"]);
    if let Some(v) = f("stoc_pol_mean") {
        s += &format!("  return {v:>8.1}");
    }
    if let (Some(sc), Some(su)) = (f("eval_score"), f("eval_success")) {
        s += &format!("  eval {sc:>8.1} ({su:>5.1} %)");
    }
    if let Some(v) = f("inv_loss_train") {
        s += &format!("  inv {v:.4}");
    }
    if let Some(v) = f("kl_dist") {
        s += &format!("  kl {v:.4}");
    }
    if let Some(v) = f("time_iteration") {
        s += &format!("  {v:.1}s");
    }
    s
}
