//! `soil-learner`: the learner process of a distributed run (docs/distributed.md). The work
//! is in [`soil_learner::process::run`].

use clap::Parser;
use soil_learner::process::{self, ProcessConfig};
use soil_protocol::wire;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "soil-learner",
    version,
    about = "The learner of a distributed soil run"
)]
struct Args {
    /// The run id (services soil/<run>/...).
    #[arg(long)]
    run: String,
    /// The run's resolved config.toml (as `soil train` writes it); its folder is the run directory.
    #[arg(long)]
    config: PathBuf,
    /// Observation and action dimensions of the task: `obs,act`.
    #[arg(long, value_parser = parse_dims)]
    task_dims: (usize, usize),
    /// The task's success threshold in goal steps.
    #[arg(long)]
    success_threshold: usize,
    /// Demonstrations in soil's format [default: the config's `demos`].
    #[arg(long)]
    demos: Option<PathBuf>,
    /// Continue the run directory's checkpoint.
    #[arg(long)]
    resume: bool,
    /// Seconds an actor may stay silent while it holds work before the work goes to others
    #[arg(long, default_value_t = 60.0)]
    stall_timeout: f64,
}

fn parse_dims(s: &str) -> Result<(usize, usize), String> {
    let (a, b) = s.split_once(',').ok_or("expected obs,act")?;
    Ok((
        a.trim().parse().map_err(|e| format!("{e}"))?,
        b.trim().parse().map_err(|e| format!("{e}"))?,
    ))
}

fn main() -> ExitCode {
    wire::restrict_file_modes();
    wire::init_process_logging();
    let a = Args::parse();
    let cfg = ProcessConfig {
        run: a.run,
        config: a.config,
        obs_dim: a.task_dims.0,
        act_dim: a.task_dims.1,
        success_threshold: a.success_threshold,
        demos: a.demos,
        resume: a.resume,
        stall_timeout: std::time::Duration::from_secs_f64(a.stall_timeout),
    };
    match process::run(&cfg) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("soil-learner: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
