//! `soil-inverse`: the inverse-model trainer process of a distributed run
//! (docs/distributed.md). The work is in [`soil_inverse::process::run`].

use clap::Parser;
use soil_inverse::process::{self, ProcessConfig, RunConfigView};
use soil_protocol::wire;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "soil-inverse",
    version,
    about = "Trains the inverse model of a soil run and publishes the demo labels"
)]
struct Args {
    /// The run id (services soil/<run>/...).
    #[arg(long)]
    run: String,
    /// The run's resolved config.toml; its seed, demos and [inverse] are read. Its folder is
    /// the run directory (the checkpoint inverse.bin goes there).
    #[arg(long)]
    config: PathBuf,
    /// Observation and action dimensions of the task: `obs,act`.
    #[arg(long, value_parser = parse_dims)]
    task_dims: (usize, usize),
    /// Demonstrations in soil's format [default: the config's `demos`].
    #[arg(long)]
    demos: Option<PathBuf>,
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
    let args = Args::parse();
    let result = RunConfigView::read(&args.config).and_then(|view| {
        let demos = args
            .demos
            .or(view.demos)
            .ok_or("no demonstrations (--demos or demos in the config)")?;
        let run_dir = args
            .config
            .parent()
            .map(PathBuf::from)
            .unwrap_or_else(|| PathBuf::from("."));
        process::run(&ProcessConfig {
            run: args.run,
            run_dir,
            obs_dim: args.task_dims.0,
            act_dim: args.task_dims.1,
            demos,
            seed: view.seed,
            trajectories: view.trajectories,
            inverse: view.inverse,
        })
    });
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("soil-inverse: error: {e}");
            ExitCode::FAILURE
        }
    }
}
