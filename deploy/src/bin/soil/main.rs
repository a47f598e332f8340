//! `soil`: the command line of the soil system.

mod bench_cmd;
mod cli;

use anyhow::{Context, Result};
use clap::Parser;
use soil_deploy::{bench, data, demos, eval, train};
use soil_protocol::Mode;
use std::path::PathBuf;
use std::process::ExitCode;

use cli::*;

fn figure(f: FigureCommand) -> Result<()> {
    let (out, img) = match f {
        FigureCommand::Qualitative {
            task,
            rows,
            frames,
            seed,
            out,
        } => {
            let mut policies = Vec::new();
            for row in &rows {
                let (label, what) = row
                    .split_once('=')
                    .with_context(|| format!("--row {row}: expected LABEL=POLICY"))?;
                let given = (what != "expert").then(|| PathBuf::from(what));
                let path = out.common.policy_path(&given, task)?;
                policies.push((label.to_string(), data::load_policy_for(&path, task)?));
            }
            let img = soil_deploy::figure::qualitative(
                task,
                &policies,
                frames,
                seed,
                (out.width, out.height),
                &out.common.assets(),
            )?;
            (out.out, img)
        }
        FigureCommand::Variants {
            task,
            variants,
            step,
            out,
        } => {
            let expert = data::load_policy_for(&out.common.policy_path(&None, task)?, task)?;
            let mut envs = Vec::new();
            for v in &variants {
                let (label, keys) = v.split_once('=').unwrap_or((v.as_str(), ""));
                let env = EnvArgs {
                    set: keys
                        .split(',')
                        .filter(|k| !k.is_empty())
                        .map(String::from)
                        .collect(),
                };
                let variant = env
                    .variant(task)
                    .with_context(|| format!("--variant {v}"))?;
                envs.push((label.to_string(), variant));
            }
            let img = soil_deploy::figure::variant_thumbnails(
                task,
                &expert,
                &envs,
                step,
                (out.width, out.height),
                &out.common.assets(),
            )?;
            (out.out, img)
        }
    };
    soil_deploy::render::write_png(&out, &img)?;
    println!("wrote {} ({}×{})", out.display(), img.width, img.height);
    Ok(())
}

/// `soil experiment figures`, also run after `soil experiment run`.
fn figures(file: &std::path::Path, finished_only: bool) -> Result<()> {
    let (written, skipped) = soil_deploy::experiment::figures(file, finished_only)?;
    for f in written {
        println!("{}", f.display());
    }
    if !skipped.is_empty() {
        println!("no runs with metrics yet for: {}", skipped.join(", "));
    }
    Ok(())
}

fn main() -> ExitCode {
    soil_protocol::wire::restrict_file_modes();
    soil_protocol::wire::init_tracing();
    let cli = Cli::parse();
    // A bad SOIL_KERNEL is a clean error here, not a panic inside the first kernel.
    let kernel = match soil_nn::cpu::kernel_from_env() {
        Ok(k) => k,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    };
    tracing::debug!("kernel path: {kernel}");
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => match soil_deploy::interrupt::exit_code(&e) {
            1 => {
                eprintln!("error: {e:#}");
                ExitCode::FAILURE
            }
            signal_code => {
                eprintln!("[soil] {e:#}");
                ExitCode::from(signal_code)
            }
        },
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Eval {
            task,
            policy,
            episodes,
            seed,
            stochastic,
            json,
            episodes_csv,
            env,
            common,
        } => {
            let variant = env.variant(task)?;
            let (p, policy_name) = common.load_policy(&policy, task)?;
            let assets = common.assets();
            let (report, _) = eval::run(eval::EvalArgs {
                task,
                policy: &p,
                policy_name,
                episodes,
                seed,
                mode: if stochastic { Mode::Train } else { Mode::Eval },
                threads: common.threads(),
                assets: &assets,
                variant: &variant,
                show_progress: !json,
                episodes_csv: episodes_csv.as_deref(),
            })?;
            if json {
                println!("{}", serde_json::to_string(&report)?)
            } else {
                println!("{report}")
            }
        }
        Command::Render {
            task,
            policy,
            demos,
            episode,
            episodes,
            seed,
            stochastic,
            camera,
            width,
            height,
            fps,
            out,
            strip,
            json,
            env,
            common,
        } => {
            let variant = env.variant(task)?;
            let assets = common.assets();
            let camera = match camera.as_str() {
                "free" => soil_deploy::render::free_camera(task),
                name => soil_mujoco::render::Camera::Named(name.to_string()),
            };
            let (policy_file, set);
            let source = match &demos {
                Some(file) => {
                    set = demos::load(file, task)?;
                    soil_deploy::render::Source::Demo { set: &set, episode }
                }
                None => {
                    let path = common.policy_path(&policy, task)?;
                    policy_file = data::load_policy_for(&path, task)?;
                    soil_deploy::render::Source::Policy {
                        policy: &policy_file,
                        episodes,
                        seed,
                        mode: if stochastic { Mode::Train } else { Mode::Eval },
                    }
                }
            };
            let report = soil_deploy::render::run(soil_deploy::render::RenderArgs {
                task,
                source,
                assets: &assets,
                variant: &variant,
                camera,
                width,
                height,
                fps,
                out: Some(&out),
                strip,
                show_progress: !json,
            })?;
            if json {
                println!("{}", serde_json::to_string(&report)?);
            } else {
                println!(
                    "wrote {} frames ({}×{}, {} fps, {}) to {}: {:.1} frames/s rendered",
                    report.frames,
                    report.width,
                    report.height,
                    report.fps,
                    report.format,
                    report.out,
                    report.render_fps
                );
                for (i, (ret, ok)) in report.episodes.iter().enumerate() {
                    println!(
                        "  episode {i}: return {ret:.1}, {}",
                        if *ok { "success" } else { "no success" }
                    );
                }
            }
        }
        Command::Figure(f) => figure(f)?,
        Command::Demos(DemosCommand::Record {
            task,
            policy,
            episodes,
            seed,
            keep_failures,
            state_only,
            out,
            env,
            common,
        }) => {
            let variant = env.variant(task)?;
            let (p, policy_name) = common.load_policy(&policy, task)?;
            let assets = common.assets();
            let (set, rep) = demos::record(demos::RecordArgs {
                task,
                policy: &p,
                policy_name,
                episodes,
                seed,
                only_successful: !keep_failures,
                with_actions: !state_only,
                threads: common.threads(),
                assets: &assets,
                variant: &variant,
            })?;
            set.write(&out)?;
            println!(
                "wrote {} episodes ({} steps, {} tried) to {}",
                set.episodes.len(),
                set.total_steps(),
                rep.tried,
                out.display()
            );
        }
        Command::Demos(DemosCommand::Import {
            task,
            input,
            out,
            common,
        }) => {
            let input = match input {
                Some(p) => p,
                None => data::demos_pickle_path(&data::data_dir(common.data.as_deref())?, task),
            };
            let set = demos::import_pickle(&input, task)?;
            set.write(&out)?;
            println!(
                "imported {} episodes ({} steps) from {} to {}",
                set.episodes.len(),
                set.total_steps(),
                input.display(),
                out.display()
            );
        }
        Command::Demos(DemosCommand::Info {
            file,
            task,
            replay,
            json,
            common,
        }) => {
            let set = demos::load(&file, task)?;
            let assets = common.assets();
            let info = demos::info(&set, task, replay.then_some(assets.as_path()))
                .with_context(|| format!("{}", file.display()))?;
            if json {
                println!("{}", serde_json::to_string(&info)?)
            } else {
                println!("{info}")
            }
        }
        Command::Train(TrainArgs {
            serial,
            stop_after,
            run: a,
        }) => {
            if !serial {
                if stop_after.is_some() {
                    anyhow::bail!("--stop-after needs --serial (a distributed run stops on Ctrl-C and continues with --resume)");
                }
                return a.cluster();
            }
            let (cfg, out) = a.resolve()?;
            let dir = train::rundir::RunDir::create(&out)?;
            eprintln!("run directory {}", out.display());
            train::serial::run(
                cfg,
                &dir,
                train::serial::Options {
                    assets: &a.common.assets(),
                    threads: a.common.threads(),
                    resume: a.resume,
                    quiet: a.quiet,
                    stop_after,
                },
            )?;
        }
        Command::Cluster(a) => a.cluster()?,
        Command::Actors(a) => soil_deploy::cluster::actors(soil_deploy::cluster::ActorsOptions {
            connect: a.connect,
            run: a.run,
            actors: a.actors,
            envs: a.envs,
            tls: a.tls,
            host: a.host,
            max_restarts: a.max_restarts,
        })?,
        Command::Certs { args } => {
            let bridge = soil_deploy::cluster::bridge_binary()?;
            let status = std::process::Command::new(bridge)
                .arg("certs")
                .args(&args)
                .status()
                .context("running soil-bridge certs")?;
            if !status.success() {
                anyhow::bail!("soil-bridge certs exited with {status}");
            }
        }
        Command::Summarize {
            runs,
            threshold,
            json,
            by_setting,
            versus,
        } => {
            let versus = versus
                .map(|v| soil_deploy::summarize::parse_versus(&v))
                .transpose()?;
            let rows = runs
                .iter()
                .map(|r| soil_deploy::summarize::summarize(r, threshold))
                .collect::<Result<Vec<_>>>()?;
            if json {
                println!("{}", serde_json::to_string(&rows)?)
            } else if let Some((a, b)) = versus {
                print!("{}", soil_deploy::summarize::markdown_versus(&rows, &a, &b))
            } else if by_setting {
                print!("{}", soil_deploy::summarize::markdown_by_setting(&rows))
            } else {
                print!("{}", soil_deploy::summarize::markdown(&rows, threshold))
            }
        }
        Command::Report { file, check } => {
            let changed = soil_deploy::report::update(&file, check)?;
            println!(
                "{}: {}",
                file.display(),
                if changed {
                    "tables regenerated"
                } else {
                    "tables up to date"
                }
            );
        }
        Command::Plot {
            runs,
            metric,
            second,
            x,
            group_by,
            label,
            log_y,
            title,
            out,
        } => {
            let spec = soil_deploy::plot::PlotSpec {
                metric,
                second,
                x,
                log_y,
                group_by,
                label_keys: label,
                title,
                out,
                ..Default::default()
            };
            for f in soil_deploy::plot::plot_runs(&runs, &spec)? {
                println!("{}", f.display());
            }
        }
        Command::Experiment(ExperimentCommand::Run {
            file,
            dry_run,
            only,
            parallel,
            actors,
            common,
        }) => {
            let opts = soil_deploy::experiment::RunOptions {
                dry_run,
                only,
                parallel,
                actors,
                assets: common.assets(),
                handle_signals: true,
                ..Default::default()
            };
            let report = soil_deploy::experiment::run_grid(&file, &opts)?;
            print!("{}", report.summary());
            if !dry_run {
                figures(&file, false)?;
            }
        }
        Command::Experiment(ExperimentCommand::Figures { file, finished }) => {
            figures(&file, finished)?
        }
        Command::Experiment(ExperimentCommand::Status { file, json }) => {
            let s = soil_deploy::experiment::status(&file)?;
            if json {
                println!("{}", serde_json::to_string(&s)?)
            } else {
                print!("{}", soil_deploy::experiment::status_table(&s))
            }
        }
        Command::Diagnose(DiagnoseCommand::Labels {
            task,
            demos,
            source,
            policy,
            iterations,
            clone_eval,
            clone_true_dims,
            with_mean_episodes,
            config,
            set,
            json,
            common,
        }) => {
            let cfg = soil_deploy::diagnose::config(config.as_deref(), task, &demos, &set)?;
            let expert = match source {
                soil_deploy::diagnose::Source::Expert => Some(common.policy_path(&policy, task)?),
                soil_deploy::diagnose::Source::Init => None,
            };
            let report = soil_deploy::diagnose::labels(soil_deploy::diagnose::LabelArgs {
                cfg,
                source,
                expert,
                iterations,
                clone_eval,
                clone_true_dims,
                with_mean_episodes,
                threads: common.threads(),
                assets: &common.assets(),
            })?;
            if json {
                println!("{}", serde_json::to_string(&report)?);
            } else {
                print!("{}", soil_deploy::diagnose::markdown(&report));
            }
        }
        Command::Diagnose(DiagnoseCommand::Consistency {
            run,
            demos,
            json,
            common,
        }) => {
            let report = soil_deploy::consistency::run(
                &run,
                demos.as_deref(),
                &common.assets(),
                common.threads(),
            )?;
            if json {
                println!("{}", serde_json::to_string(&report)?);
            } else {
                print!("{}", soil_deploy::consistency::markdown(&report));
            }
        }
        Command::Kernels { picked, available } => {
            use soil_nn::cpu::{kernel_path, KernelPath};
            let names =
                |v: Vec<KernelPath>| v.iter().map(|k| k.name()).collect::<Vec<_>>().join(" ");
            if picked {
                println!("{}", kernel_path());
            } else if available {
                println!("{}", names(KernelPath::available()));
            } else {
                println!(
                    "kernel path in use: {} (SOIL_KERNEL={}); this CPU has: {}",
                    kernel_path(),
                    std::env::var("SOIL_KERNEL").unwrap_or_else(|_| "unset".into()),
                    names(KernelPath::available())
                );
            }
        }
        Command::Bench(BenchCommand::Cluster(a)) => a.run()?,
        Command::Bench(BenchCommand::Soak(a)) => a.run()?,
        Command::Bench(BenchCommand::Render {
            tasks,
            width,
            height,
            frames,
            json,
            common,
        }) => {
            if cfg!(debug_assertions) {
                tracing::warn!(
                    "debug build: numbers are not representative; use `cargo run --release`"
                );
            }
            let mut rows = Vec::new();
            for task in tasks {
                rows.push(bench::render::render(
                    task,
                    width,
                    height,
                    frames,
                    &common.assets(),
                )?);
            }
            if json {
                println!("{}", serde_json::to_string(&rows)?);
            } else {
                println!(
                    "{:<9} {:>11} {:>10} {:>13} {:>9}",
                    "task", "resolution", "frames/s", "env steps/s", "setup s"
                );
                for r in rows {
                    println!(
                        "{:<9} {:>11} {:>10.1} {:>13.0} {:>9.2}",
                        r.task,
                        format!("{}×{}", r.width, r.height),
                        r.frames_per_s,
                        r.env_steps_per_s,
                        r.setup_s
                    );
                }
            }
        }
        Command::Bench(BenchCommand::Sim {
            tasks,
            steps,
            rounds,
            json,
            env,
            common,
        }) => {
            let variant = env.parse()?;
            eprintln!("kernel path: {}", soil_nn::cpu::kernel_path());
            if cfg!(debug_assertions) {
                tracing::warn!(
                    "debug build: numbers are not representative; use `cargo run --release`"
                );
            }
            let rows = bench::sim(&tasks, steps, rounds, &common.assets(), &variant)?;
            if json {
                println!("{}", serde_json::to_string(&rows)?);
            } else {
                println!(
                    "{:<9} {:>14} {:>14} {:>7}",
                    "task", "raw steps/s", "env steps/s", "ratio"
                );
                for r in rows {
                    println!(
                        "{:<9} {:>14.0} {:>14.0} {:>7.3}",
                        r.task, r.raw_steps_per_s, r.env_steps_per_s, r.ratio
                    );
                }
            }
        }
    }
    Ok(())
}
