//! `soil bench soak` and `soil bench cluster`: run the benchmark, write its report, print it.

use anyhow::Result;
use soil_actor::TaskId;
use soil_deploy::{bench, data, train};
use std::path::PathBuf;

use crate::cli::{BenchClusterArgs, BenchSoakArgs};

pub fn default_bench_out(kind: &str, task: TaskId) -> PathBuf {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    PathBuf::from(format!("runs/bench/{kind}-{task}-{secs}"))
}

impl BenchSoakArgs {
    pub fn run(&self) -> Result<()> {
        let mut o = vec![
            format!("iterations={}", self.iterations),
            format!("trajectories={}", self.trajectories),
            format!("eval_episodes={}", self.eval_episodes),
            // A replay buffer that is full after warm-up (25 iterations of 8 pen episodes), so
            // that the inverse trainer's memory can be flat; --set overrides it.
            "inverse.buffer_capacity=20000".into(),
        ];
        if self.method.uses_demos() {
            let demos = self
                .demos
                .clone()
                .unwrap_or_else(|| PathBuf::from(format!("runs/{}-expert.demos", self.task)));
            soil_deploy::demos::ensure_standard(&demos, self.task, &self.common.assets(), 2)?;
            o.push(format!("demos={:?}", demos.display().to_string()));
        }
        o.extend(self.overrides.iter().cloned());
        let cfg = train::RunConfig::resolve(None, Some(self.task), Some(self.method), &o)?;
        let out = self
            .out
            .clone()
            .unwrap_or_else(|| default_bench_out("soak", self.task));
        let report = bench::soak::run(bench::soak::Options {
            cfg,
            out: &out,
            actors: self.actors,
            actor_every: self.kill_actor_every,
            learner_every: self.kill_learner_every,
            inverse_every: self.kill_inverse_every,
            seed: self.chaos_seed,
        })?;
        std::fs::write(
            out.join("report.json"),
            serde_json::to_string_pretty(&report)?,
        )?;
        print_report(self.json, &report, || bench::soak::markdown(&report), &out)?;
        if !(report.rows_equal && report.policy_equal) {
            anyhow::bail!("the run under faults differs from the run without them");
        }
        Ok(())
    }
}

impl BenchClusterArgs {
    pub fn run(&self) -> Result<()> {
        eprintln!("kernel path: {}", soil_nn::cpu::kernel_path());
        if cfg!(debug_assertions) {
            tracing::warn!(
                "debug build: numbers are not representative; use `cargo run --release`"
            );
        }
        let demos = match (&self.demos, self.method.uses_demos()) {
            (Some(d), _) => Some(d.clone()),
            (None, true) => Some(data::demos_pickle_path(
                &data::data_dir(self.common.data.as_deref())?,
                self.task,
            )),
            (None, false) => None,
        };
        let mut o = vec![
            format!("iterations={}", self.iterations),
            format!("trajectories={}", self.trajectories),
            format!("eval_episodes={}", self.eval_episodes),
        ];
        if let Some(d) = demos {
            o.push(format!("demos={:?}", d.display().to_string()));
        }
        o.extend(self.overrides.iter().cloned());
        let cfg = train::RunConfig::resolve(None, Some(self.task), Some(self.method), &o)?;
        let out = self
            .out
            .clone()
            .unwrap_or_else(|| default_bench_out("cluster", self.task));
        let assets = self.common.assets();
        let report = bench::cluster::run(bench::cluster::Options {
            cfg,
            actors: self.actors.clone(),
            out: &out,
            assets: &assets,
            idle_seconds: self.idle_seconds,
        })?;
        print_report(
            self.json,
            &report,
            || bench::cluster::markdown(&report),
            &out,
        )?;
        Ok(())
    }
}

/// One JSON line (`--json`), or the markdown report and where its `report.json` is.
fn print_report<R: serde::Serialize>(
    json: bool,
    report: &R,
    markdown: impl FnOnce() -> String,
    out: &std::path::Path,
) -> Result<()> {
    if json {
        println!("{}", serde_json::to_string(report)?);
    } else {
        print!("{}", markdown());
        println!("\n(report: {})", out.join("report.json").display());
    }
    Ok(())
}
