//! `soil-actor`: one actor process of a distributed run (docs/distributed.md). All the work
//! is in [`soil_actor::worker::Worker`]; this wires it to the command line.

use clap::Parser;
use soil_actor::worker::{Worker, WorkerConfig};
use soil_actor::{assets, TaskId};
use soil_protocol::wire::{self, iceoryx2::service::ipc};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "soil-actor",
    version,
    about = "Runs work items of a soil run on K environments and publishes the trajectories"
)]
struct Args {
    /// The run id (services soil/<run>/...).
    #[arg(long)]
    run: String,
    /// relocate, pen, door or hammer.
    #[arg(long)]
    task: TaskId,
    /// Environments: episodes run at once, and items asked for.
    #[arg(long, default_value_t = 1)]
    envs: usize,
    /// This actor's id (node soil-actor-<id>); unique within the run.
    #[arg(long)]
    actor_id: u32,
    /// The ADROIT assets folder [default: $SOIL_ASSETS, else assets/adroit_hand of the checkout].
    #[arg(long)]
    assets: Option<PathBuf>,
    /// The environment variant, as the run's `env.*` keys (repeatable), e.g. --env fingers=10001
    #[arg(long = "env", value_name = "KEY=VALUE")]
    env: Vec<String>,
    /// Speak another wire protocol version (tests of the version check only).
    #[arg(long, hide = true, default_value_t = wire::PROTOCOL_VERSION)]
    protocol: u32,
}

fn main() -> ExitCode {
    wire::restrict_file_modes();
    wire::init_process_logging();
    let args = Args::parse();
    let variant = match soil_actor::EnvVariant::from_assignments(&args.env) {
        Ok(v) => v,
        Err(e) => {
            eprintln!("soil-actor: error: {e}");
            return ExitCode::from(2);
        }
    };
    let cfg = WorkerConfig {
        run: args.run,
        task: args.task,
        envs: args.envs,
        actor: args.actor_id,
        assets: args.assets.unwrap_or_else(assets::default_dir),
        variant,
        protocol: args.protocol,
    };
    let result = Worker::<ipc::Service>::new(&cfg).and_then(|mut worker| {
        let reason = worker.run()?;
        let s = worker.stats();
        tracing::info!(
            "actor {}: stopping ({reason:?}) after {} trajectories, {} diverged episodes ({} unheard), {} policies",
            cfg.actor,
            s.trajectories,
            s.diverged,
            s.unheard,
            s.policies
        );
        Ok(())
    });
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("soil-actor: error: {e}");
            ExitCode::FAILURE
        }
    }
}
