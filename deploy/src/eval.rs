//! `soil eval`: success rate and returns of a policy on a task.

use crate::progress;
use anyhow::{Context, Result};
use soil_actor::rollout::{reset_conditions, EpisodeStats, RolloutError};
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
    /// Also write one row per episode here (`--episodes-csv`; [`write_episodes_csv`]).
    pub episodes_csv: Option<&'a Path>,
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
    if let Some(path) = a.episodes_csv {
        write_episodes_csv(path, &spec, &items, &trajs)?;
    }
    Ok((report, trajs))
}

/// One row per episode of an evaluation (`soil eval --episodes-csv`): its index and seed, how
/// it went (success 1/0, return, steps; empty where it diverged) and what its reset randomised
/// (`rollout::reset_conditions`), so that a success rate can be read against the conditions,
/// e.g. hammer's board height.
fn write_episodes_csv(
    path: &Path,
    spec: &EnvSpec,
    items: &[WorkItem],
    trajs: &[Trajectory],
) -> Result<()> {
    let mut env = spec.build()?;
    let threshold = spec.task.success_threshold();
    let mut out = String::new();
    for (j, item) in items.iter().enumerate() {
        let conditions = reset_conditions(&mut env, item);
        if j == 0 {
            out += "episode,seed,success,return,steps";
            for (k, _) in &conditions {
                out += &format!(",{k}");
            }
            out += "\n";
        }
        out += &format!("{},{}", item.episode, item.seed);
        match trajs.iter().find(|t| t.item == *item) {
            Some(t) => {
                let success = t.succeeded(threshold) as u8;
                out += &format!(",{success},{},{}", t.total_reward(), t.len())
            }
            None => out += ",,,",
        }
        for (_, v) in &conditions {
            out += &format!(",{v}");
        }
        out += "\n";
    }
    std::fs::write(path, out).with_context(|| format!("{}: cannot write", path.display()))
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

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    /// The CSV has one row per episode, its outcomes are the report's, and its conditions are
    /// the task's (hammer's board height within the reset range).
    #[test]
    fn episodes_csv_rows_agree_with_the_report() {
        let task = TaskId::Hammer;
        let assets = soil_actor::assets::default_dir();
        let mut rng = rand_pcg::Pcg64::seed_from_u64(5);
        let policy = GaussianPolicy::new(task.obs_dim(), task.act_dim(), &[8], -1.0, &mut rng);
        let (episodes, seed) = (6, 9);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("episodes.csv");
        let (report, _) = run(EvalArgs {
            task,
            policy: &policy,
            policy_name: "random".into(),
            episodes,
            seed,
            mode: Mode::Eval,
            threads: 2,
            assets: &assets,
            variant: &Default::default(),
            show_progress: false,
            episodes_csv: Some(&path),
        })
        .unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        let mut lines = text.lines();
        let header: Vec<&str> = lines.next().unwrap().split(',').collect();
        let rows: Vec<Vec<f64>> = lines
            .map(|l| l.split(',').map(|x| x.parse().unwrap()).collect())
            .collect();
        assert_eq!(rows.len(), episodes);
        let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
        let mean_return = rows.iter().map(|r| r[col("return")]).sum::<f64>() / episodes as f64;
        assert!((mean_return - report.stats.return_mean).abs() < 1e-9 * (1.0 + mean_return.abs()));
        let successes = rows.iter().map(|r| r[col("success")]).sum::<f64>();
        assert_eq!(
            100.0 * successes / episodes as f64,
            report.stats.success_percent
        );
        let z: Vec<f64> = rows.iter().map(|r| r[col("board_pos[2]")]).collect();
        assert!(z.iter().all(|z| (0.1..0.25).contains(z)), "{z:?}");
        assert!(z.windows(2).any(|w| w[0] != w[1]), "{z:?}");
    }
}
