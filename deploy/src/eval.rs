//! `soil eval`: success rate and returns of a policy on a task.

use crate::progress;
use anyhow::Result;
use soil_actor::rollout::{EpisodeStats, RolloutError};
use soil_actor::runner::LocalRunner;
use soil_actor::{EnvSpec, EnvVariant, TaskId};
use soil_nn::GaussianPolicy;
use soil_protocol::{Mode, Trajectory, WorkItem};
use std::path::Path;
use std::time::Instant;

#[derive(Debug, serde::Serialize)]
pub struct EvalReport {
    pub task: String,
    pub policy: String,
    pub mode: &'static str,
    pub seed: u64,
    #[serde(flatten)]
    pub stats: EpisodeStats,
    pub diverged: usize,
    pub env_steps_per_s: f64,
    pub threads: usize,
}

/// The work items of an evaluation: episode j runs on `derive(seed, Eval, 0, j)`.
pub fn eval_items(seed: u64, episodes: usize, mode: Mode) -> Vec<WorkItem> {
    soil_protocol::seeds::eval_items(seed, episodes, mode)
}

pub struct EvalArgs<'a> {
    pub task: TaskId,
    pub policy: &'a GaussianPolicy,
    pub policy_name: String,
    pub episodes: usize,
    pub seed: u64,
    pub mode: Mode,
    pub threads: usize,
    pub assets: &'a Path,
    /// The environment variant (`--set env.…`).
    pub variant: &'a EnvVariant,
    pub show_progress: bool,
}

pub fn run(a: EvalArgs) -> Result<(EvalReport, Vec<Trajectory>)> {
    let spec = EnvSpec::new(a.task, a.assets).with_variant(a.variant.clone());
    let runner = LocalRunner::new(&spec, a.threads)?;
    let items = eval_items(a.seed, a.episodes, a.mode);
    let pb = progress::bar(items.len(), "episodes");
    if !a.show_progress {
        pb.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    let t0 = Instant::now();
    let results = runner.run(a.policy, 0, &items, &|_| pb.inc(1));
    let secs = t0.elapsed().as_secs_f64();
    pb.finish_and_clear();
    let mut trajs = Vec::new();
    let mut diverged = 0;
    for r in results {
        match r {
            Ok(t) => trajs.push(t),
            Err(e @ RolloutError::Diverged { .. }) => {
                tracing::warn!("{e}");
                diverged += 1;
            }
            Err(e) => return Err(e.into()),
        }
    }
    let stats = EpisodeStats::of(a.task, &trajs);
    let report = EvalReport {
        task: a.task.to_string(),
        policy: a.policy_name,
        mode: match a.mode {
            Mode::Eval => "deterministic",
            Mode::Train => "stochastic",
        },
        seed: a.seed,
        env_steps_per_s: stats.steps as f64 / secs,
        stats,
        diverged,
        threads: runner.threads(),
    };
    Ok((report, trajs))
}

impl std::fmt::Display for EvalReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let s = &self.stats;
        writeln!(
            f,
            "{} · {} · {} episodes ({}), seed {}",
            self.task, self.policy, s.episodes, self.mode, self.seed
        )?;
        writeln!(f, "  success       {:.1} %", s.success_percent)?;
        writeln!(
            f,
            "  return        {:.1} ± {:.1}  (min {:.1}, max {:.1})",
            s.return_mean, s.return_std, s.return_min, s.return_max
        )?;
        if self.diverged > 0 {
            writeln!(
                f,
                "  diverged      {} episodes (MuJoCo warnings; excluded)",
                self.diverged
            )?;
        }
        write!(
            f,
            "  env steps/s   {:.0}  ({} steps on {} threads)",
            self.env_steps_per_s, s.steps, self.threads
        )
    }
}
