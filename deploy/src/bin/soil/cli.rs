//! The `soil` command line's arguments (clap), and the small helpers that turn them into
//! configs; `main.rs` dispatches them.

use anyhow::Result;
use clap::{Args, Parser, Subcommand};
use soil_actor::TaskId;
use soil_deploy::{data, train};
use std::path::PathBuf;

#[derive(Parser)]
#[command(
    name = "soil",
    version,
    about = "State-only imitation learning on the ADROIT hand"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Args, Clone)]
pub struct Common {
    /// hand_dapg's `dapg/` folder (policies/, demonstrations/); default $SOIL_DATA, else ../shared/data/dapg
    #[arg(long, global = true)]
    pub data: Option<PathBuf>,
    /// ADROIT assets folder; default $SOIL_ASSETS, else assets/adroit_hand of this checkout
    #[arg(long, global = true)]
    pub assets: Option<PathBuf>,
    /// Worker threads for rollouts (default: the machine's cores)
    #[arg(long, global = true)]
    pub threads: Option<usize>,
}

impl Common {
    pub fn assets(&self) -> PathBuf {
        self.assets
            .clone()
            .unwrap_or_else(soil_actor::assets::default_dir)
    }
    pub fn threads(&self) -> usize {
        self.threads.unwrap_or_else(|| {
            std::thread::available_parallelism()
                .map(|n| n.get())
                .unwrap_or(1)
        })
    }
    /// An explicit policy path (a run directory: its best_policy.json), or the task's
    /// published expert from the data folder.
    pub fn policy_path(&self, policy: &Option<PathBuf>, task: TaskId) -> Result<PathBuf> {
        match policy {
            Some(p) if p.is_dir() => Ok(p.join("best_policy.json")),
            Some(p) => Ok(p.clone()),
            None => data::expert_policy_path(&data::data_dir(self.data.as_deref())?, task),
        }
    }
    /// The policy of [`Common::policy_path`], loaded and checked against `task`, with the
    /// file name the reports quote.
    pub fn load_policy(
        &self,
        policy: &Option<PathBuf>,
        task: TaskId,
    ) -> Result<(soil_nn::GaussianPolicy, String)> {
        let path = self.policy_path(policy, task)?;
        let p = data::load_policy_for(&path, task)?;
        let name = path.file_name().unwrap_or_default().to_string_lossy();
        Ok((p, name.into_owned()))
    }
}

/// `--set env.KEY=VALUE` for the commands that build environments but train nothing.
#[derive(Args, Clone)]
pub struct EnvArgs {
    /// The learner-side environment variant, e.g. --set env.fingers=10001 --set env.object=box
    /// (keys: docs/mismatch.md)
    #[arg(long = "set", value_name = "env.KEY=VALUE")]
    pub set: Vec<String>,
}

impl EnvArgs {
    pub fn parse(&self) -> Result<soil_actor::EnvVariant> {
        if let Some(bad) = self
            .set
            .iter()
            .find(|s| !s.trim_start().starts_with("env."))
        {
            anyhow::bail!("--set {bad}: only env.* keys apply to this command");
        }
        soil_actor::EnvVariant::from_assignments(&self.set).map_err(anyhow::Error::msg)
    }
    pub fn variant(&self, task: TaskId) -> Result<soil_actor::EnvVariant> {
        let v = self.parse()?;
        v.check(task)?;
        Ok(v)
    }
}

#[derive(Subcommand)]
pub enum Command {
    /// Evaluate a policy: success %, return mean ± std, env steps/s
    Eval {
        #[arg(long)]
        task: TaskId,
        /// Policy file (soil/expert JSON or mjrl pickle); default: the task's expert
        #[arg(long)]
        policy: Option<PathBuf>,
        #[arg(long, default_value_t = 100)]
        episodes: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Sample actions instead of taking the mean
        #[arg(long)]
        stochastic: bool,
        /// Print one JSON object instead of the summary
        #[arg(long)]
        json: bool,
        /// Also write one CSV row per episode: success, return, steps and what its reset
        /// randomised (hammer's board_pos, relocate's obj_pos and target_pos, ...)
        #[arg(long, value_name = "FILE")]
        episodes_csv: Option<PathBuf>,
        #[command(flatten)]
        env: EnvArgs,
        #[command(flatten)]
        common: Common,
    },
    /// Draw episodes headless (MuJoCo's renderer, OSMesa): PNG frames, a GIF, or MP4 (ffmpeg)
    Render {
        #[arg(long)]
        task: TaskId,
        /// Policy file, or a run directory (its best_policy.json); default: the task's expert
        #[arg(long, conflicts_with = "demos")]
        policy: Option<PathBuf>,
        /// Play back a demonstration instead (its initial state and recorded actions)
        #[arg(long)]
        demos: Option<PathBuf>,
        /// Which demonstration of --demos
        #[arg(long, default_value_t = 0, requires = "demos")]
        episode: usize,
        #[arg(long, default_value_t = 1)]
        episodes: usize,
        /// Episodes are seeded as `soil eval --seed` seeds them
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Sample actions instead of taking the mean
        #[arg(long)]
        stochastic: bool,
        /// `free` (beside the hand, facing it), or a camera of the model: fixed, vil_camera
        /// (behind the arm), pen also view_1..view_5
        #[arg(long, default_value = "free")]
        camera: String,
        #[arg(long, default_value_t = 640)]
        width: u32,
        #[arg(long, default_value_t = 480)]
        height: u32,
        /// Output frames per second (simulated time runs at 100 steps per second)
        #[arg(long, default_value_t = 25.0)]
        fps: f64,
        /// X.gif, X.mp4 (needs ffmpeg), X.png with --strip, or a folder for PNG frames
        #[arg(long)]
        out: PathBuf,
        /// One PNG of this many frames at evenly spaced times, side by side
        #[arg(long)]
        strip: Option<usize>,
        /// Print one JSON object instead of the summary
        #[arg(long)]
        json: bool,
        #[command(flatten)]
        env: EnvArgs,
        #[command(flatten)]
        common: Common,
    },
    /// Pictures of rendered episodes: the paper's qualitative figure and variant thumbnails
    #[command(subcommand)]
    Figure(FigureCommand),
    /// Demonstration files: record from a policy, import hand_dapg pickles, inspect
    #[command(subcommand)]
    Demos(DemosCommand),
    /// Train a policy (Algorithm 1 for soil; npg, bc, bcrl, dapg and PPO variants too)
    Train(TrainArgs),
    /// A local distributed run: soil-learner, soil-inverse and N soil-actor processes
    Cluster(RunArgs),
    /// Join a run on another host with this host's actors (that host runs `soil cluster --listen`)
    Actors(ActorsArgs),
    /// A CA and certificates for the host bridges' mutual TLS (`--tls DIR` of cluster and actors)
    ///
    /// `soil-bridge certs` does it (rcgen lives with the bridge); its options, `--help` included,
    /// are passed on: --out DIR [--hub-name NAME]... [--worker NAME]...
    #[command(disable_help_flag = true)]
    Certs {
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<String>,
    },
    /// Markdown table of run directories (last-10, final and best success, steps, wall time)
    Summarize {
        runs: Vec<PathBuf>,
        /// Success threshold (%) whose first iteration is reported
        #[arg(long, default_value_t = soil_deploy::summarize::DEFAULT_THRESHOLD)]
        threshold: f64,
        #[arg(long)]
        json: bool,
        /// One row per setting (runs whose configs differ only in the seed): mean ± std over seeds
        #[arg(long)]
        by_setting: bool,
        /// Two methods side by side per task and learner environment (`[env]`), e.g. soil,dapg:
        /// last-10 success over seeds and whether the first beats the second
        #[arg(long, value_name = "A,B")]
        versus: Option<String>,
    },
    /// Regenerate the `<!-- soil summarize ... -->` tables of a markdown report from their run directories
    Report {
        file: PathBuf,
        /// Change nothing; fail if a table is stale
        #[arg(long)]
        check: bool,
    },
    /// Learning curves of run directories as <out>.png and <out>.svg (mean ± std over seeds)
    Plot {
        runs: Vec<PathBuf>,
        /// metrics.csv column on the y axis
        #[arg(long, default_value = "eval_success")]
        metric: String,
        /// A second metric, drawn as a panel to the right (e.g. inv_err_demo beside eval_score)
        #[arg(long)]
        second: Option<String>,
        #[arg(long, value_enum, default_value_t = soil_deploy::plot::XAxis::Iterations)]
        x: soil_deploy::plot::XAxis,
        /// One curve per method (seeds aggregated) or per run directory
        #[arg(long, value_enum, default_value_t = soil_deploy::plot::GroupBy::Method)]
        group_by: soil_deploy::plot::GroupBy,
        /// Config key whose value joins the curve label, e.g. learner.lam_1 (repeatable)
        #[arg(long)]
        label: Vec<String>,
        /// Logarithmic y axis (panels with values ≤ 0 stay linear)
        #[arg(long)]
        log_y: bool,
        #[arg(long)]
        title: Option<String>,
        /// Output path without extension
        #[arg(long)]
        out: PathBuf,
    },
    /// Grids of runs from one TOML file: run them (resumable) and show their status
    #[command(subcommand)]
    Experiment(ExperimentCommand),
    /// Benchmarks (run with a release build)
    #[command(subcommand)]
    Bench(BenchCommand),
    /// The kernel paths of this CPU and the one in use (SOIL_KERNEL=portable|avx2|avx512 forces one)
    Kernels {
        /// Print only the path in use
        #[arg(long)]
        picked: bool,
        /// Print only the paths this CPU can run, narrowest first
        #[arg(long, conflicts_with = "picked")]
        available: bool,
    },
    /// Diagnostics that decide settings in seconds rather than a training run
    #[command(subcommand)]
    Diagnose(DiagnoseCommand),
}

#[derive(Subcommand)]
pub enum FigureCommand {
    /// One row per policy: frames at evenly spaced times of one evaluation episode (Fig. 6)
    Qualitative {
        #[arg(long)]
        task: TaskId,
        /// LABEL=POLICY: a policy file, a run directory (its best_policy.json) or `expert`;
        /// repeat, one per row
        #[arg(long = "row", value_name = "LABEL=POLICY", required = true)]
        rows: Vec<String>,
        #[arg(long, default_value_t = 5)]
        frames: usize,
        /// The evaluation episode drawn (as `soil eval --seed`)
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[command(flatten)]
        out: FigureOut,
    },
    /// One frame per environment variant, the expert acting in each (Fig. 8's thumbnails)
    Variants {
        #[arg(long, default_value = "relocate")]
        task: TaskId,
        /// LABEL=KEY=VALUE[,KEY=VALUE...] with env.* keys (`LABEL=` alone: the task as
        /// specified); repeat, one per thumbnail
        #[arg(
            long = "variant",
            value_name = "LABEL=env.KEY=VALUE,...",
            required = true
        )]
        variants: Vec<String>,
        /// The environment step drawn
        #[arg(long, default_value_t = 40)]
        step: usize,
        #[command(flatten)]
        out: FigureOut,
    },
}

/// Where a figure goes and the size of each of its frames.
#[derive(Args)]
pub struct FigureOut {
    #[arg(long, default_value_t = 240)]
    pub width: u32,
    #[arg(long, default_value_t = 180)]
    pub height: u32,
    /// A PNG file
    #[arg(long)]
    pub out: PathBuf,
    #[command(flatten)]
    pub common: Common,
}

#[derive(Subcommand)]
pub enum DiagnoseCommand {
    /// Train an inverse model on rollouts of a fixed policy and score its demo labels against
    /// the demos' own (executed) actions and the demo-mean constant
    Labels {
        #[arg(long)]
        task: TaskId,
        /// Demos with actions (their actions only score the labels)
        #[arg(long)]
        demos: PathBuf,
        /// init: the learner's initial policy (SOIL's iteration 0); expert: the published
        /// expert at the agent's σ (the oracle bound)
        #[arg(long, value_enum, default_value_t = soil_deploy::diagnose::Source::Init)]
        source: soil_deploy::diagnose::Source,
        /// Expert policy file (default: the task's expert from the data folder)
        #[arg(long)]
        policy: Option<PathBuf>,
        /// Batches of `trajectories` episodes, each followed by one inverse-model iteration
        #[arg(long, default_value_t = 1)]
        iterations: usize,
        /// Also clone the last labels into the initial policy (SOIL's BC warm start) and, beside
        /// it, the demos' own actions (a warm start with perfect labels); evaluate both on this
        /// many deterministic episodes
        #[arg(long, value_name = "EPISODES")]
        clone_eval: Option<usize>,
        /// With --clone-eval, a third clone: the labels with these action dimensions (state_dims
        /// syntax, e.g. "0-5") replaced by the demos' own actions, to find which dimensions'
        /// label errors keep the clone from succeeding
        #[arg(long, value_name = "DIMS", requires = "clone_eval")]
        clone_true_dims: Option<String>,
        /// Add this many mean-action (σ = 0) episodes of the same policy to every batch the
        /// inverse model trains on: does noise-free data of the same policy teach what the
        /// noisy batch does not (relocate's grip)?
        #[arg(long, value_name = "EPISODES", default_value_t = 0)]
        with_mean_episodes: usize,
        /// TOML config; --set overrides it (inverse.*, learner.init_log_std, trajectories, seed)
        #[arg(long)]
        config: Option<PathBuf>,
        #[arg(long = "set", value_name = "KEY=VALUE")]
        set: Vec<String>,
        /// Print one JSON object instead of the table
        #[arg(long)]
        json: bool,
        #[command(flatten)]
        common: Common,
    },
    /// Label consistency over a run: every iteration it saved labels of
    /// (`inverse.save_labels_every`), executed from the demos' true states; writes
    /// consistency.csv into the run directory (`soil plot --metric consistency` reads it)
    Consistency {
        /// The run directory
        run: PathBuf,
        /// Demos with actions and initial states [default: the run's]
        #[arg(long)]
        demos: Option<PathBuf>,
        /// Print one JSON object instead of the table
        #[arg(long)]
        json: bool,
        #[command(flatten)]
        common: Common,
    },
}

#[derive(Args)]
pub struct TrainArgs {
    /// Run learner, inverse trainer and rollouts in this one process (default: as `soil cluster`)
    #[arg(long)]
    pub serial: bool,
    /// Stop after this many iterations (checkpointed; continue later with --resume); --serial only
    #[arg(long)]
    pub stop_after: Option<usize>,
    #[command(flatten)]
    pub run: RunArgs,
}

#[derive(Args)]
pub struct RunArgs {
    #[arg(long)]
    pub task: Option<TaskId>,
    #[arg(long, value_enum)]
    pub method: Option<train::Method>,
    /// Demonstrations (soil format or a hand_dapg pickle)
    #[arg(long)]
    pub demos: Option<PathBuf>,
    #[arg(long)]
    pub seed: Option<u64>,
    #[arg(long)]
    pub iterations: Option<usize>,
    /// Trajectories per iteration
    #[arg(long)]
    pub trajectories: Option<usize>,
    #[arg(long)]
    pub eval_episodes: Option<usize>,
    /// TOML config (see configs/); command-line options override it
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Override any config key, e.g. --set learner.lam_0=0.1 --set inverse.n_inv=2000
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
    /// Run directory (default runs/<task>-<method>-s<seed>)
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Continue the run in --out from its last checkpoint (a fresh start when it has none); with a
    /// larger --iterations than the run was made with, extend it (a finished run too)
    #[arg(long)]
    pub resume: bool,
    /// No progress bar; one log line per iteration
    #[arg(long)]
    pub quiet: bool,
    /// Actor processes (distributed runs): a number or `auto` (the machine's cores)
    #[arg(long, default_value = "auto", value_parser = soil_deploy::cluster::parse_actors)]
    pub actors: usize,
    /// Environments per actor process (distributed runs)
    #[arg(long, default_value_t = 1)]
    pub envs: usize,
    /// Restarts of one crashed actor allowed within a minute before a distributed run stops
    #[arg(long, default_value_t = soil_deploy::cluster::MAX_RESTARTS)]
    pub max_restarts: usize,
    /// Let actors on other hosts join (`soil actors --connect`): the host bridge listens here,
    /// tcp/<addr>:<port> or, with --tls, tls/<addr>:<port> (repeatable). Without it nothing listens
    #[arg(long, value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// Certificates from `soil certs` (ca.pem, hub.pem, hub.key): the bridge's link is mutual TLS
    #[arg(long, value_name = "DIR")]
    pub tls: Option<PathBuf>,
    /// The run id actors join by (default: a fresh one; a resumed run that listens keeps its own)
    #[arg(long)]
    pub run_id: Option<String>,
    /// Allow --listen tcp/ beyond loopback without --tls (unauthenticated: a trusted network only)
    #[arg(long)]
    pub insecure_tcp: bool,
    #[command(flatten)]
    pub common: Common,
}

#[derive(clap::Args)]
pub struct ActorsArgs {
    /// The learner host's endpoint, as its `soil cluster --listen` printed it (repeatable)
    #[arg(long, required = true, value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// The run id `soil cluster` printed
    #[arg(long)]
    pub run: String,
    /// Actor processes on this host
    #[arg(long, default_value = "auto", value_parser = soil_deploy::cluster::parse_actors)]
    pub actors: usize,
    /// Environments per actor process
    #[arg(long, default_value_t = 1)]
    pub envs: usize,
    /// Certificates from `soil certs`: ca.pem and this host's <host>.pem/.key (else worker.pem/.key)
    #[arg(long, value_name = "DIR")]
    pub tls: Option<PathBuf>,
    /// This host's name in the run (default: the machine's host name)
    #[arg(long)]
    pub host: Option<String>,
    /// Restarts of one crashed actor (or the bridge) allowed within a minute
    #[arg(long, default_value_t = soil_deploy::cluster::MAX_RESTARTS)]
    pub max_restarts: usize,
}

impl RunArgs {
    /// The resolved config and the run directory (as `soil train` and `soil cluster` share them).
    pub fn resolve(&self) -> Result<(train::RunConfig, PathBuf)> {
        let mut overrides = self.overrides.clone();
        let mut put = |k: &str, v: Option<String>| {
            if let Some(v) = v {
                overrides.insert(0, format!("{k}={v}"));
            }
        };
        put("seed", self.seed.map(|v| v.to_string()));
        put("iterations", self.iterations.map(|v| v.to_string()));
        put("trajectories", self.trajectories.map(|v| v.to_string()));
        put("eval_episodes", self.eval_episodes.map(|v| v.to_string()));
        put(
            "demos",
            self.demos
                .as_ref()
                .map(|p| format!("{:?}", p.display().to_string())),
        );
        let cfg =
            train::RunConfig::resolve(self.config.as_deref(), self.task, self.method, &overrides)?;
        let out = self.out.clone().unwrap_or_else(|| {
            PathBuf::from("runs").join(format!("{}-{}-s{}", cfg.task, cfg.method.name(), cfg.seed))
        });
        Ok((cfg, out))
    }

    pub fn cluster(&self) -> Result<()> {
        let (cfg, out) = self.resolve()?;
        soil_deploy::cluster::run(
            cfg,
            soil_deploy::cluster::Options {
                out: &out,
                resume: self.resume,
                actors: self.actors,
                envs: self.envs,
                quiet: self.quiet,
                max_restarts: self.max_restarts,
                listen: self.listen.clone(),
                tls: self.tls.clone(),
                run_id: self.run_id.clone(),
                insecure_tcp: self.insecure_tcp,
            },
        )
    }
}

#[derive(Subcommand)]
pub enum DemosCommand {
    /// Roll out a policy's mean action and save the states (and actions) as demonstrations
    Record {
        #[arg(long)]
        task: TaskId,
        #[arg(long)]
        policy: Option<PathBuf>,
        #[arg(long, default_value_t = 25)]
        episodes: usize,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Keep failed episodes too (default: only successful ones)
        #[arg(long)]
        keep_failures: bool,
        /// Drop the actions (a strictly state-only file)
        #[arg(long)]
        state_only: bool,
        #[arg(long)]
        out: PathBuf,
        #[command(flatten)]
        env: EnvArgs,
        #[command(flatten)]
        common: Common,
    },
    /// Convert hand_dapg's <task>-v0_demos.pickle into soil's format
    Import {
        #[arg(long)]
        task: TaskId,
        /// The pickle; default: <data>/demonstrations/<task>-v0_demos.pickle
        #[arg(long)]
        input: Option<PathBuf>,
        #[arg(long)]
        out: PathBuf,
        #[command(flatten)]
        common: Common,
    },
    /// Episodes, lengths, dims and success of a demonstration file (soil's or a pickle)
    Info {
        file: PathBuf,
        #[arg(long)]
        task: TaskId,
        /// Also replay the recorded actions from the recorded initial states
        #[arg(long)]
        replay: bool,
        #[arg(long)]
        json: bool,
        #[command(flatten)]
        common: Common,
    },
}

#[derive(Subcommand)]
pub enum ExperimentCommand {
    /// Run every unfinished run of a grid file; the same command again continues after a stop
    Run {
        /// The grid file (TOML: tasks, methods, seeds, overrides; see docs/experiments.md)
        file: PathBuf,
        /// List the runs and what would run; start nothing, write nothing
        #[arg(long)]
        dry_run: bool,
        /// Only the runs whose id matches PATTERN (`*` for any text, e.g. "pen-*-s124");
        /// repeat for several. The others are left as they are
        #[arg(long, value_name = "PATTERN")]
        only: Vec<String>,
        /// Runs side by side, instead of the grid's `parallel` (the curves stay the same)
        #[arg(long, value_name = "N")]
        parallel: Option<usize>,
        /// Actors per run, instead of the grid's `actors` (the curves stay the same)
        #[arg(long, value_name = "N")]
        actors: Option<usize>,
        #[command(flatten)]
        common: Common,
    },
    /// Draw the grid's [[figures]] (one per task) from the runs so far, into <out>/<name>/figures/
    Figures {
        file: PathBuf,
        /// Only runs that have all their iterations (here or collected), not those in progress
        #[arg(long)]
        finished: bool,
    },
    /// Each run's state (done, running, partial, left), seconds per iteration and an estimate
    Status {
        file: PathBuf,
        /// Print one JSON object instead of the table
        #[arg(long)]
        json: bool,
    },
}

#[derive(Subcommand)]
pub enum BenchCommand {
    /// Env steps/s per task against raw mj_step on the same model
    Sim {
        #[arg(long, value_delimiter = ',', default_values_t = TaskId::ALL.to_vec())]
        tasks: Vec<TaskId>,
        #[arg(long, default_value_t = 4000)]
        steps: usize,
        #[arg(long, default_value_t = 3)]
        rounds: usize,
        #[arg(long)]
        json: bool,
        #[command(flatten)]
        env: EnvArgs,
        #[command(flatten)]
        common: Common,
    },
    /// Frames/s of the offscreen renderer beside env steps/s, per task
    Render {
        #[arg(long, value_delimiter = ',', default_values_t = TaskId::ALL.to_vec())]
        tasks: Vec<TaskId>,
        #[arg(long, default_value_t = 640)]
        width: u32,
        #[arg(long, default_value_t = 480)]
        height: u32,
        #[arg(long, default_value_t = 100)]
        frames: usize,
        #[arg(long)]
        json: bool,
        #[command(flatten)]
        common: Common,
    },
    /// The local cluster with 1..N actors against the serial trainer and mj_step: throughput,
    /// iteration time split, latency, idle CPU, memory (writes OUT/report.json)
    Cluster(BenchClusterArgs),
    /// A cluster run under random SIGKILLs (actors every few seconds, the learner and inverse
    /// trainer now and then, resumed from their checkpoint) against the same run without
    /// faults: kills, restarts, requeued episodes, memory, /dev/shm, equality of metrics and
    /// final policy (writes OUT/report.json)
    Soak(BenchSoakArgs),
}

#[derive(Args)]
pub struct BenchSoakArgs {
    #[arg(long, default_value = "pen")]
    pub task: TaskId,
    #[arg(long, value_enum, default_value = "soil")]
    pub method: train::Method,
    /// Demonstrations; default runs/<task>-expert.demos (recorded from the expert if missing)
    #[arg(long)]
    pub demos: Option<PathBuf>,
    #[arg(long, default_value_t = 300)]
    pub iterations: usize,
    #[arg(long, default_value_t = 8)]
    pub trajectories: usize,
    #[arg(long, default_value_t = 2)]
    pub eval_episodes: usize,
    #[arg(long, default_value_t = 4)]
    pub actors: usize,
    /// Mean seconds between SIGKILLs of a random actor (0: never)
    #[arg(long, default_value_t = 3.0)]
    pub kill_actor_every: f64,
    /// Mean seconds between SIGKILLs of the learner (0: never)
    #[arg(long, default_value_t = 60.0)]
    pub kill_learner_every: f64,
    /// Mean seconds between SIGKILLs of the inverse trainer (0: never)
    #[arg(long, default_value_t = 45.0)]
    pub kill_inverse_every: f64,
    /// Seeds the chaos (which process, when)
    #[arg(long, default_value_t = 1)]
    pub chaos_seed: u64,
    /// Override any config key, as in `soil train`
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
    /// Output directory (must be new or empty); default runs/bench/soak-<task>-<unix time>
    #[arg(long)]
    pub out: Option<PathBuf>,
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub common: Common,
}

/// `runs/bench/<kind>-<task>-<unix time>`: a new folder for each benchmark run.
#[derive(Args)]
pub struct BenchClusterArgs {
    #[arg(long, default_value = "door")]
    pub task: TaskId,
    #[arg(long, value_enum, default_value = "soil")]
    pub method: train::Method,
    /// Demonstrations (soil format or a hand_dapg pickle); default: the task's human demos
    /// from the data folder
    #[arg(long)]
    pub demos: Option<PathBuf>,
    /// Iterations per run (iteration 0 is a warm-up, left out of the cluster figures)
    #[arg(long, default_value_t = 4)]
    pub iterations: usize,
    #[arg(long, default_value_t = 200)]
    pub trajectories: usize,
    #[arg(long, default_value_t = 25)]
    pub eval_episodes: usize,
    /// Actor counts to measure
    #[arg(long, value_delimiter = ',', default_values_t = vec![1usize, 2])]
    pub actors: Vec<usize>,
    /// Override any config key, as in `soil train`
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
    /// Seconds over which each waiting process's CPU is measured
    #[arg(long, default_value_t = 5.0)]
    pub idle_seconds: f64,
    /// Output directory (must be new or empty); default runs/bench/cluster-<task>-<unix time>
    #[arg(long)]
    pub out: Option<PathBuf>,
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub common: Common,
}
