//! `soil demos record | import | info`: soil's demonstration files, made from a policy's
//! rollouts or imported from hand_dapg's pickles, and what they hold.

use crate::eval::eval_items;
use anyhow::{bail, Context, Result};
use soil_actor::runner::LocalRunner;
use soil_actor::{Env, TaskId};
use soil_nn::GaussianPolicy;
use soil_protocol::demos::{DemoEpisode, DemoHeader, DemoSet};
use soil_protocol::{EnvState, Mode};
use std::path::Path;

/// Reads hand_dapg's `<task>-v0_demos.pickle` into a [`DemoSet`] (with actions), checking the
/// dimensions against the task.
pub fn import_pickle(path: &Path, task: TaskId) -> Result<DemoSet> {
    let (bytes, name, source) = read_named(path)?;
    import_pickle_bytes(&bytes, &name, &source, task)
}

/// A demo file's bytes, the name errors call it by (its path) and the one a set's header
/// records (its file name).
fn read_named(path: &Path) -> Result<(Vec<u8>, String, String)> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    let source = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    Ok((bytes, path.display().to_string(), source))
}

/// [`import_pickle`] on a file's bytes: `name` is what errors call the file, `source` what the
/// set's header records.
pub fn import_pickle_bytes(
    bytes: &[u8],
    name: &str,
    source: &str,
    task: TaskId,
) -> Result<DemoSet> {
    let episodes = soil_pickle::hand_dapg::read_demos(bytes)
        .with_context(|| format!("{name}: not a readable hand_dapg demonstration pickle"))?;
    let mut out = Vec::with_capacity(episodes.len());
    for (i, ep) in episodes.into_iter().enumerate() {
        if ep.observations.cols != task.obs_dim() {
            bail!(
                "{name}: episode {i} has {}-dim observations, but {task} has {}",
                ep.observations.cols,
                task.obs_dim()
            );
        }
        let actions = match ep.actions {
            Some(a) if a.cols != task.act_dim() => {
                bail!(
                    "{name}: episode {i} has {}-dim actions, but {task} has {}",
                    a.cols,
                    task.act_dim()
                )
            }
            a => a.map(|a| a.data),
        };
        let init_state =
            (!ep.init_state.is_empty()).then(|| EnvState(ep.init_state.into_iter().collect()));
        out.push(DemoEpisode {
            observations: ep.observations.data,
            actions,
            rewards: ep.rewards,
            init_state,
        });
    }
    let has_actions = out.iter().all(|e| e.actions.is_some());
    if !has_actions {
        out.iter_mut().for_each(|e| e.actions = None);
    }
    let set = DemoSet {
        header: DemoHeader {
            task: task.to_string(),
            obs_dim: task.obs_dim(),
            act_dim: task.act_dim(),
            has_actions,
            source: format!("hand_dapg {source}"),
        },
        episodes: out,
    };
    set.validate()
        .map_err(|(i, why)| anyhow::anyhow!("{name}: episode {i}: {why}"))?;
    Ok(set)
}

/// Reads a demonstration file of either kind (soil's own, or a hand_dapg pickle).
pub fn load(path: &Path, task: TaskId) -> Result<DemoSet> {
    let (bytes, name, source) = read_named(path)?;
    from_bytes(&bytes, &name, &source, task)
}

/// [`load`] on a file's bytes (`name`, `source` as in [`import_pickle_bytes`]).
pub fn from_bytes(bytes: &[u8], name: &str, source: &str, task: TaskId) -> Result<DemoSet> {
    let set = if bytes.first() == Some(&0x80) {
        import_pickle_bytes(bytes, name, source, task)?
    } else {
        DemoSet::from_bytes(bytes, name)?
    };
    if set.header.task != task.name() {
        bail!(
            "{name}: demonstrations are for {}, not {task}",
            set.header.task
        );
    }
    Ok(set)
}

pub struct RecordArgs<'a> {
    pub task: TaskId,
    pub policy: &'a GaussianPolicy,
    pub policy_name: String,
    pub episodes: usize,
    pub seed: u64,
    pub only_successful: bool,
    pub with_actions: bool,
    pub threads: usize,
    pub assets: &'a Path,
    /// The environment the demonstrator acts in (`--set env.…`; the task as specified when default).
    pub variant: &'a soil_actor::EnvVariant,
}

/// What `record` did besides the set itself.
pub struct RecordReport {
    pub tried: usize,
}

/// Rolls out the policy's mean action (seeded episodes) and keeps the states, as the paper's
/// state-only demonstrations; with `only_successful`, failed episodes are skipped until
/// `episodes` successful ones are collected (at most 20× as many tries).
pub fn record(a: RecordArgs) -> Result<(DemoSet, RecordReport)> {
    let spec = soil_actor::EnvSpec::new(a.task, a.assets).with_variant(a.variant.clone());
    let runner = LocalRunner::new(&spec, a.threads)?;
    let mut probe = spec.build()?;
    let threshold = a.task.success_threshold();
    let pb = crate::progress::bar(a.episodes, "demos");
    let mut kept = Vec::new();
    let mut tried = 0;
    let all_items = eval_items(a.seed, a.episodes * 20, Mode::Eval);
    while kept.len() < a.episodes {
        if tried >= all_items.len() {
            bail!(
                "only {} of {} tries succeeded; the policy is not good enough to record from",
                kept.len(),
                tried
            );
        }
        let want = (a.episodes - kept.len()).max(a.threads);
        let chunk = &all_items[tried..(tried + want).min(all_items.len())];
        tried += chunk.len();
        for (item, r) in chunk.iter().zip(runner.run(a.policy, 0, chunk, &|_| {})) {
            let t = r?;
            if kept.len() == a.episodes || (a.only_successful && !t.succeeded(threshold)) {
                continue;
            }
            // The state the episode started from: replaying the reset of the same seed.
            let init = initial_state(&mut probe, item.seed);
            let n = t.len();
            kept.push(DemoEpisode {
                observations: t.observations[..n * t.obs_dim]
                    .iter()
                    .map(|&x| x as f64)
                    .collect(),
                actions: a
                    .with_actions
                    .then(|| t.actions.iter().map(|&x| x as f64).collect()),
                rewards: t.rewards.iter().map(|&r| r as f64).collect(),
                init_state: Some(init),
            });
            pb.inc(1);
        }
    }
    pb.finish_and_clear();
    let set = DemoSet {
        header: DemoHeader {
            task: a.task.to_string(),
            obs_dim: a.task.obs_dim(),
            act_dim: a.task.act_dim(),
            has_actions: a.with_actions,
            source: format!(
                "recorded: {} mean action, seed {}, {}",
                a.policy_name,
                a.seed,
                if a.only_successful {
                    "successful episodes only"
                } else {
                    "all episodes"
                }
            ),
        },
        episodes: kept,
    };
    Ok((set, RecordReport { tried }))
}

fn initial_state(env: &mut Env, seed: u64) -> EnvState {
    // Same keyed stream as `rollout` uses for the reset.
    use rand::SeedableRng;
    let mut rng = rand_pcg::Pcg64::seed_from_u64(soil_protocol::seeds::mix(seed ^ 0x5eed_0001));
    env.reset(&mut rng);
    env.state()
}

/// Summary of a demonstration set, with success by the task's own criterion.
#[derive(Debug, serde::Serialize)]
pub struct DemoInfo {
    pub task: String,
    pub source: String,
    pub episodes: usize,
    pub steps: usize,
    pub len_min: usize,
    pub len_max: usize,
    pub obs_dim: usize,
    pub act_dim: usize,
    pub has_actions: bool,
    /// Goal steps per episode, from the recorded observations.
    pub goal_steps: Vec<usize>,
    /// Episodes with more goal steps than the task's threshold, from the observations.
    pub successes: usize,
    pub total_reward: f64,
    /// Replaying the recorded actions from the recorded initial states (when asked).
    pub replay: Option<Replay>,
}

#[derive(Debug, serde::Serialize)]
pub struct Replay {
    pub goal_steps: Vec<usize>,
    pub successes: usize,
    pub returns: Vec<f64>,
}

pub fn info(set: &DemoSet, task: TaskId, replay_assets: Option<&Path>) -> Result<DemoInfo> {
    let n = set.header.obs_dim;
    let goal_steps: Vec<usize> = set
        .episodes
        .iter()
        .map(|e| {
            e.observations
                .chunks(n)
                .filter(|o| task.goal_from_observation(o))
                .count()
        })
        .collect();
    let threshold = task.success_threshold();
    let replay = match replay_assets {
        Some(assets) => Some(replay(set, task, assets)?),
        None => None,
    };
    Ok(DemoInfo {
        task: set.header.task.clone(),
        source: set.header.source.clone(),
        episodes: set.episodes.len(),
        steps: set.total_steps(),
        len_min: set.episodes.iter().map(DemoEpisode::len).min().unwrap_or(0),
        len_max: set.episodes.iter().map(DemoEpisode::len).max().unwrap_or(0),
        obs_dim: n,
        act_dim: set.header.act_dim,
        has_actions: set.header.has_actions,
        successes: goal_steps.iter().filter(|&&g| g > threshold).count(),
        goal_steps,
        total_reward: set.episodes.iter().flat_map(|e| &e.rewards).sum(),
        replay,
    })
}

/// One demonstration from its initial state by its `m`-dim actions, calling `watch(env, t)`
/// after the restore (t = 0) and after each step; returns (return, goal steps).
pub fn replay_episode(
    env: &mut Env,
    init: &soil_protocol::EnvState,
    actions: &[f64],
    m: usize,
    watch: &mut dyn FnMut(&mut Env, usize),
) -> Result<(f64, usize)> {
    env.reset_to(init).context("initial state")?;
    watch(env, 0);
    let (mut ret, mut goals) = (0.0, 0);
    for (t, a) in actions.chunks(m).enumerate() {
        let s = env.step(a)?;
        ret += s.reward;
        goals += s.goal_achieved as usize;
        watch(env, t + 1);
    }
    Ok((ret, goals))
}

/// Restores each episode's initial state after a full reset and steps its recorded actions,
/// for the full recorded length (adroit-tasks §8).
pub fn replay(set: &DemoSet, task: TaskId, assets: &Path) -> Result<Replay> {
    if !set.header.has_actions {
        bail!("demonstrations are state-only: nothing to replay");
    }
    let mut env = Env::new(task, assets)?;
    let m = set.header.act_dim;
    let (mut goal_steps, mut returns) = (Vec::new(), Vec::new());
    for (i, ep) in set.episodes.iter().enumerate() {
        let init = ep
            .init_state
            .as_ref()
            .with_context(|| format!("episode {i} has no initial state"))?;
        let actions = ep.actions.as_ref().expect("has_actions");
        let (ret, goals) = replay_episode(&mut env, init, actions, m, &mut |_, _| {})
            .with_context(|| format!("episode {i}"))?;
        goal_steps.push(goals);
        returns.push(ret);
    }
    let threshold = task.success_threshold();
    Ok(Replay {
        successes: goal_steps.iter().filter(|&&g| g > threshold).count(),
        goal_steps,
        returns,
    })
}

impl std::fmt::Display for DemoInfo {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(f, "{} demonstrations · {}", self.task, self.source)?;
        writeln!(
            f,
            "  episodes      {} ({} steps; lengths {}..{})",
            self.episodes, self.steps, self.len_min, self.len_max
        )?;
        writeln!(
            f,
            "  dims          obs {} · act {} · {}",
            self.obs_dim,
            self.act_dim,
            if self.has_actions {
                "with actions"
            } else {
                "state-only"
            }
        )?;
        writeln!(
            f,
            "  successes     {}/{} by the recorded observations",
            self.successes, self.episodes
        )?;
        write!(f, "  total reward  {:.3}", self.total_reward)?;
        if let Some(r) = &self.replay {
            write!(
                f,
                "\n  replayed      {}/{} successes from the initial states",
                r.successes, self.episodes
            )?;
        }
        Ok(())
    }
}

/// The command that makes the standard demo file `path` of `task`, by its name as the grids
/// use it: `<task>-human.demos` imports hand_dapg's pickle, `<task>-expert.demos` records 25
/// episodes from the published expert (seed 1, docs/experiments.md). None for other names.
pub fn standard_command(path: &Path, task: TaskId) -> Option<String> {
    let name = path.file_name()?.to_str()?;
    let out = path.display();
    if name == format!("{}-human.demos", task.name()) {
        Some(format!("soil demos import --task {task} --out {out}"))
    } else if name == format!("{}-expert.demos", task.name()) {
        Some(format!(
            "soil demos record --task {task} --episodes 25 --out {out}"
        ))
    } else {
        None
    }
}

/// Makes the standard demo file `path` (see [`standard_command`]) if it is missing, from the
/// data folder's pickle or expert policy. Fails, naming the command that would make it (or
/// saying that none does), when it cannot.
pub fn ensure_standard(path: &Path, task: TaskId, assets: &Path, threads: usize) -> Result<()> {
    if path.is_file() {
        return Ok(());
    }
    let Some(cmd) = standard_command(path, task) else {
        bail!(
            "{}: demo file not found, and its name is not one soil makes \
             (<task>-human.demos, <task>-expert.demos); make it with `soil demos record` or `soil demos import`",
            path.display()
        );
    };
    let data = crate::data::data_dir(None)
        .with_context(|| format!("{}: not found; make it with `{cmd}`", path.display()))?;
    let set = if cmd.starts_with("soil demos import") {
        import_pickle(&crate::data::demos_pickle_path(&data, task), task)
    } else {
        let policy_path = crate::data::expert_policy_path(&data, task)?;
        let policy = crate::data::load_policy_for(&policy_path, task)?;
        record(RecordArgs {
            task,
            policy: &policy,
            policy_name: policy_path
                .file_name()
                .unwrap_or_default()
                .to_string_lossy()
                .into_owned(),
            episodes: 25,
            seed: 1,
            only_successful: true,
            with_actions: true,
            threads,
            assets,
            // The standard demos: always the demonstrator's own environment.
            variant: &soil_actor::EnvVariant::default(),
        })
        .map(|(set, _)| set)
    }
    .with_context(|| format!("{}: not found, and `{cmd}` failed", path.display()))?;
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    set.write(path)
        .with_context(|| format!("writing {}", path.display()))?;
    eprintln!("[experiment] made {} (`{cmd}`)", path.display());
    Ok(())
}
