//! Label consistency (issue 13 item 3): where actions are not identifiable from observations,
//! what matters is whether a label *does* what the demonstrator did. Each demo is replayed from
//! its recorded initial state by its own actions; at every pair the label is executed from the
//! true simulator state and the next observation compared with the demo's own.
//!
//! [`DemoReplay`] walks the demos' path once (the demo-mean and the demo's own action are
//! scored on the way); scoring a set of labels is then one step per pair. `soil diagnose
//! consistency RUN` scores every iteration a run saved (`inverse.save_labels_every`) and writes
//! `consistency.csv` beside its metrics, which `soil plot` reads with them.

use crate::train::config::RunConfig;
use anyhow::{bail, Context, Result};
use serde::Serialize;
use soil_actor::{Env, EnvSpec, TaskId};
use soil_inverse::{labels_log, InverseTrainer};
use soil_protocol::demos::DemoSet;
use soil_protocol::EnvState;
use std::path::Path;

/// The file `soil diagnose consistency` writes into the run directory.
pub const CSV: &str = "consistency.csv";

/// Label consistency of one set of labels, beside the bars it is read against.
#[derive(Clone, Debug, Serialize)]
pub struct Consistency {
    /// Mean ‖obs(step(s_t, a′_t)) − obs_{t+1}‖² over the pairs.
    pub label: f64,
    /// The same for the demo's own action: the replay's floor (0 up to set_state's rounding).
    pub demo_action: f64,
    /// The same for the mean executed demo action as every label.
    pub demo_mean: f64,
    /// The same for the hand's joint dimensions only (`TaskId::hand_dims`): label, demo mean.
    pub hand_label: f64,
    pub hand_demo_mean: f64,
}

/// The demos' true path: the simulator state before every labelled pair and the demo's next
/// observation, with the label-independent scores.
pub struct DemoReplay {
    spec: EnvSpec,
    n: usize,
    m: usize,
    /// Each demo's initial state and its first row: resetting to it sets the model fields the
    /// task randomises per episode (door's frame, relocate's target), which qpos and qvel omit.
    episodes: Vec<(EnvState, usize)>,
    /// (qpos, qvel) at s_t of every pair, in the labels' row order.
    starts: Vec<(Vec<f64>, Vec<f64>)>,
    /// obs_{t+1} of every pair, rows × n.
    next: Vec<f64>,
    hand: Vec<usize>,
    demo_action: f64,
    demo_mean: (f64, f64),
}

/// Squared distance between observations over `dims`.
fn sq_err(o: &[f64], next: &[f64], dims: impl Iterator<Item = usize>) -> f64 {
    dims.map(|d| (o[d] - next[d]) * (o[d] - next[d])).sum()
}

/// Executes `a` from (qpos, qvel) and returns the observation after the step. Only qpos and
/// qvel are set: the task's set_state rewrites model fields (relocate's v0 ball position into
/// body_pos, adroit-tasks §2 caveat 1), which mid-episode would move the ball twice.
fn step_from(env: &mut Env, state: &(Vec<f64>, Vec<f64>), a: &[f64]) -> Result<Vec<f64>> {
    let sim = env.sim_mut();
    sim.qpos_mut().copy_from_slice(&state.0);
    sim.qvel_mut().copy_from_slice(&state.1);
    sim.forward();
    env.step(a)?;
    Ok(env.observation().to_vec())
}

impl DemoReplay {
    /// None when an episode lacks its initial state or its actions (imported state-only demos).
    pub fn new(demos: &DemoSet, spec: &EnvSpec) -> Result<Option<DemoReplay>> {
        let task = spec.task;
        let (n, m) = (demos.header.obs_dim, demos.header.act_dim);
        if demos
            .episodes
            .iter()
            .any(|e| e.init_state.is_none() || e.actions.is_none())
        {
            return Ok(None);
        }
        let Some(mean) = InverseTrainer::demo_mean_action(demos) else {
            return Ok(None);
        };
        let hand = soil_inverse::dims_within("hand_dims", task.hand_dims(), n)?;
        let mut env = spec.build()?;
        let (mut episodes, mut starts, mut next) = (Vec::new(), Vec::new(), Vec::new());
        let (mut demo_action, mut mean_all, mut mean_hand) = (0.0, 0.0, 0.0);
        for (i, ep) in demos.episodes.iter().enumerate() {
            let acts = ep.actions.as_ref().expect("checked");
            let init = ep.init_state.as_ref().expect("checked");
            env.reset_to(init)
                .with_context(|| format!("demo {i}: initial state"))?;
            episodes.push((init.clone(), starts.len()));
            for t in 0..ep.len().saturating_sub(1) {
                let state = (env.sim().qpos().to_vec(), env.sim().qvel().to_vec());
                let obs1 = &ep.observations[(t + 1) * n..(t + 2) * n];
                let o = step_from(&mut env, &state, &mean)?;
                mean_all += sq_err(&o, obs1, 0..n);
                mean_hand += sq_err(&o, obs1, hand.iter().copied());
                // Last the demo's own action, which leaves the replay on the demo's path.
                let o = step_from(&mut env, &state, &acts[t * m..(t + 1) * m])?;
                demo_action += sq_err(&o, obs1, 0..n);
                starts.push(state);
                next.extend_from_slice(obs1);
            }
        }
        let r = starts.len().max(1) as f64;
        Ok(Some(DemoReplay {
            spec: spec.clone(),
            n,
            m,
            episodes,
            starts,
            next,
            hand,
            demo_action: demo_action / r,
            demo_mean: (mean_all / r, mean_hand / r),
        }))
    }

    /// Labelled pairs (rows a label set must have).
    pub fn pairs(&self) -> usize {
        self.starts.len()
    }

    /// [`Consistency`] of `labels` (rows as `InverseTrainer::label` orders them).
    pub fn score(&self, labels: &[f64]) -> Result<Consistency> {
        let (n, m) = (self.n, self.m);
        if labels.len() != self.pairs() * m {
            bail!(
                "{} label values, the demos have {} pairs × {m}",
                labels.len(),
                self.pairs()
            );
        }
        let mut env = self.spec.build()?;
        let (mut all, mut hand) = (0.0, 0.0);
        let mut episodes = self.episodes.iter().peekable();
        for (row, state) in self.starts.iter().enumerate() {
            // `while`: a demo without pairs shares its first row with the next one.
            while let Some((init, _)) = episodes.next_if(|(_, first)| *first == row) {
                env.reset_to(init)?;
            }
            let o = step_from(&mut env, state, &labels[row * m..(row + 1) * m])?;
            let obs1 = &self.next[row * n..(row + 1) * n];
            all += sq_err(&o, obs1, 0..n);
            hand += sq_err(&o, obs1, self.hand.iter().copied());
        }
        let r = self.pairs().max(1) as f64;
        Ok(Consistency {
            label: all / r,
            demo_action: self.demo_action,
            demo_mean: self.demo_mean.0,
            hand_label: hand / r,
            hand_demo_mean: self.demo_mean.1,
        })
    }
}

/// One saved iteration of a run, scored.
#[derive(Clone, Debug, Serialize)]
pub struct RunRow {
    pub iteration: u32,
    /// ‖a′ − clip(a^d)‖² over the demo pairs (`inv_err_demo`, from the saved f32 labels).
    pub inv_err_demo: f64,
    pub consistency: f64,
    pub consistency_hand: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct RunReport {
    pub run: String,
    pub task: String,
    /// The demo-mean constant's error and consistency, and the demo's own action's.
    pub inv_err_demo_const: f64,
    pub consistency_demo_mean: f64,
    pub consistency_demo_mean_hand: f64,
    pub consistency_demo_action: f64,
    pub rows: Vec<RunRow>,
}

/// Scores every iteration `run_dir` saved labels of, on the run's demos (or `demos`) in the
/// run's environment, over `threads` threads; writes [`CSV`] into the run directory.
pub fn run(
    run_dir: &Path,
    demos: Option<&Path>,
    assets: &Path,
    threads: usize,
) -> Result<RunReport> {
    let cfg_path = run_dir.join(crate::train::rundir::CONFIG);
    if !cfg_path.is_file() {
        bail!("{}: missing (not a run directory?)", cfg_path.display());
    }
    let cfg = RunConfig::resolve(Some(&cfg_path), None, None, &[])?;
    let task: TaskId = cfg.task;
    let demo_path = demos
        .map(Path::to_path_buf)
        .or(cfg.demos.clone())
        .with_context(|| {
            format!(
                "{}: the run names no demos; pass --demos",
                cfg_path.display()
            )
        })?;
    let set = crate::demos::load(&demo_path, task)?;
    let Some(const_err) = InverseTrainer::demo_constant_error(&set) else {
        bail!(
            "{}: the demos carry no actions; consistency replays the demos by their own actions",
            demo_path.display()
        );
    };
    let spec = EnvSpec::new(task, assets).with_variant(cfg.env.clone());
    let replay = DemoReplay::new(&set, &spec)?.with_context(|| {
        format!(
            "{}: the demos carry no initial simulator states (record them with `soil demos record`)",
            demo_path.display()
        )
    })?;
    let files = labels_log::list(run_dir)?;
    if files.is_empty() {
        bail!(
            "{}: no saved labels (run with --set inverse.save_labels_every=N)",
            run_dir.join(labels_log::DIR).display()
        );
    }
    // Read and check every file before the (slow) replays.
    let mut saved = Vec::with_capacity(files.len());
    for f in &files {
        let s = labels_log::read(f)?;
        if s.act_dim != replay.m || s.rows() != replay.pairs() {
            bail!(
                "{}: {} rows × {}, but {} has {} pairs × {}",
                f.display(),
                s.rows(),
                s.act_dim,
                demo_path.display(),
                replay.pairs(),
                replay.m
            );
        }
        saved.push(s);
    }
    let pb = crate::progress::bar(saved.len(), "saved iterations");
    let next = std::sync::atomic::AtomicUsize::new(0);
    let mut results: Vec<Option<Result<RunRow>>> = (0..saved.len()).map(|_| None).collect();
    std::thread::scope(|sc| {
        let handles: Vec<_> = (0..threads.clamp(1, saved.len()))
            .map(|_| {
                sc.spawn(|| {
                    let mut out = Vec::new();
                    loop {
                        let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                        let Some(s) = saved.get(i) else { break };
                        let row = replay.score(&s.actions).map(|c| RunRow {
                            iteration: s.k,
                            inv_err_demo: InverseTrainer::demo_action_error(
                                &set, &s.actions, replay.m,
                            )
                            .expect("rows checked against the demos"),
                            consistency: c.label,
                            consistency_hand: c.hand_label,
                        });
                        out.push((i, row));
                        pb.inc(1);
                    }
                    out
                })
            })
            .collect();
        for h in handles {
            for (i, r) in h.join().expect("a scoring thread panicked") {
                results[i] = Some(r);
            }
        }
    });
    pb.finish_and_clear();
    let rows = results
        .into_iter()
        .zip(&files)
        .map(|(r, f)| {
            r.expect("every file scored")
                .with_context(|| f.display().to_string())
        })
        .collect::<Result<Vec<_>>>()?;
    let report = RunReport {
        run: run_dir.display().to_string(),
        task: task.to_string(),
        inv_err_demo_const: const_err,
        consistency_demo_mean: replay.demo_mean.0,
        consistency_demo_mean_hand: replay.demo_mean.1,
        consistency_demo_action: replay.demo_action,
        rows,
    };
    write_csv(run_dir, &report)?;
    Ok(report)
}

/// `consistency.csv`: one row per saved iteration, the constants repeated on every row so
/// that `soil plot` can draw them beside the labels' curve.
fn write_csv(run_dir: &Path, r: &RunReport) -> Result<()> {
    let mut s = String::from(
        "iteration,consistency,consistency_hand,consistency_demo_mean,\
         consistency_demo_mean_hand,consistency_demo_action,inv_err_demo_saved\n",
    );
    for row in &r.rows {
        s += &format!(
            "{},{:e},{:e},{:e},{:e},{:e},{}\n",
            row.iteration,
            row.consistency,
            row.consistency_hand,
            r.consistency_demo_mean,
            r.consistency_demo_mean_hand,
            r.consistency_demo_action,
            row.inv_err_demo
        );
    }
    let path = run_dir.join(CSV);
    soil_protocol::demos::write_atomic(&path, s.as_bytes())
        .with_context(|| format!("writing {}", path.display()))
}

/// The report as a markdown table.
pub fn markdown(r: &RunReport) -> String {
    let mut s = format!(
        "label consistency of {} ({}): next-state error from the demos' true states, mean ‖Δobs‖² \
         (×10⁻³)\n\nthe demo-mean action: {:.3} (hand joints {:.3}), label error {:.3}; \
         the demo's own action: {:.3}\n\n\
         | iteration | label error | consistency | hand joints |\n|---:|---:|---:|---:|\n",
        r.run,
        r.task,
        1e3 * r.consistency_demo_mean,
        1e3 * r.consistency_demo_mean_hand,
        r.inv_err_demo_const,
        1e3 * r.consistency_demo_action
    );
    for row in &r.rows {
        s += &format!(
            "| {} | {:.3} | {:.3} | {:.3} |\n",
            row.iteration,
            row.inv_err_demo,
            1e3 * row.consistency,
            1e3 * row.consistency_hand
        );
    }
    s
}
