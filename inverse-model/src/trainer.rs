//! The inverse-model trainer role (architecture "Roles"): buffer, h_φ, Adam states and RNGs,
//! with one method per step of algorithms spec §9.5 (steps 2–4).

use crate::buffer::ReplayBuffer;
use crate::config::{InverseConfig, Precision, TargetMode};
use crate::model::{InverseModel, Moments, Normalizer, PredictWorkspace, PREDICT_CHUNK};
use crate::InverseError;
use rand::SeedableRng;
use rand_pcg::Pcg64;
use serde::{Deserialize, Serialize};
use soil_nn::{mse_grad, mse_grad_f32, Adam, Mlp, MseReduction, MseWorkspace, MseWorkspaceF32};
use soil_protocol::demos::DemoSet;
use soil_protocol::seeds::mix;
use soil_protocol::Trajectory;
use std::time::Instant;

/// Demo states with their predicted actions D′ = {(s_t^d, a′_t)} (§9.3): one row per demo and
/// t = 0..T_d−2, demos in file order, so M′ = Σ_d (T_d − 1).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Labels {
    /// n.
    pub obs_dim: usize,
    /// m.
    pub act_dim: usize,
    /// M′ × n row-major: s_t^d.
    pub obs: Vec<f64>,
    /// M′ × m row-major: a′_t = h_φ(s_t^d, s_{t+1}^d).
    pub actions: Vec<f64>,
}

impl Labels {
    /// M′.
    pub fn len(&self) -> usize {
        self.obs.len() / self.obs_dim.max(1)
    }
    /// M′ = 0.
    pub fn is_empty(&self) -> bool {
        self.obs.is_empty()
    }
}

/// What one [`InverseTrainer::train`] call did.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainStats {
    /// Mean minibatch loss over the steps (and the members); NaN if no step ran.
    pub loss: f64,
    /// Adam steps per member (N_inv, or 0 with an empty buffer).
    pub steps: usize,
    /// Wall time, normalizer fit included.
    pub seconds: f64,
}

/// One iteration's log entries (§9.5 "extra logs for SOIL").
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct InverseStats {
    /// Mean L_inv over the N_inv minibatches (and the K members).
    pub inv_loss_train: f64,
    /// L_inv of the model on the new batch τ_i **before** training on it (NaN for an empty batch).
    pub inv_err_new: f64,
    /// Mean over demo pairs of ‖a′ − clip(a_true)‖² (diagnostic; None for state-only demos).
    pub inv_err_demo: Option<f64>,
    /// The same error for the mean executed demo action as every label (None likewise).
    pub inv_err_demo_const: Option<f64>,
    /// Live transitions in the buffer after inserting τ_i.
    pub buffer_size: usize,
    /// Time of inv_err_new and the insertion.
    pub observe_seconds: f64,
    /// Time of the normalizer fit and the N_inv steps.
    pub train_seconds: f64,
    /// Time of labelling the demos.
    pub label_seconds: f64,
}

/// Scratch buffers (not state: never checkpointed).
#[derive(Clone, Debug, Default)]
pub(crate) struct Scratch {
    mse: GradWorkspace,
    /// One workspace per extra gradient shard (shards 1..S; shard 0 uses `mse`).
    shard_ws: Vec<GradWorkspace>,
    grad: Vec<f64>,
    pred: PredictWorkspace,
    x: Vec<f64>,
    y: Vec<f64>,
    out: Vec<f64>,
}

/// A minibatch gradient's buffers in either [`Precision`].
#[derive(Clone, Debug, Default)]
struct GradWorkspace {
    f64: MseWorkspace,
    f32: MseWorkspaceF32,
}

impl GradWorkspace {
    /// L_inv of `net` on (x, y) and its gradient (into [`GradWorkspace::grad`]).
    fn loss_and_grad(&mut self, p: Precision, net: &Mlp, x: &[f64], y: &[f64]) -> f64 {
        match p {
            Precision::F64 => mse_grad(net, x, y, MseReduction::MeanOverBatch, &mut self.f64),
            Precision::F32 => mse_grad_f32(net, x, y, MseReduction::MeanOverBatch, &mut self.f32),
        }
    }
    fn grad(&self, p: Precision) -> &[f64] {
        match p {
            Precision::F64 => self.f64.grad(),
            Precision::F32 => self.f32.grad(),
        }
    }
}

/// The inverse-model trainer: owns the config, the replay buffer, the K members with their Adam
/// states, one PCG64 stream per member (its initialisation, then its minibatches) and counters.
#[derive(Clone, Debug)]
pub struct InverseTrainer {
    pub(crate) cfg: InverseConfig,
    pub(crate) seed: u64,
    pub(crate) buffer: ReplayBuffer,
    pub(crate) model: InverseModel,
    pub(crate) opts: Vec<Adam>,
    pub(crate) rngs: Vec<Pcg64>,
    /// Completed [`InverseTrainer::iteration`] calls.
    pub(crate) iterations: u64,
    /// Adam steps taken per member.
    pub(crate) train_steps: u64,
    pub(crate) scratch: Scratch,
    /// The streamed schedule's state within an iteration (`crate::streaming`; never
    /// checkpointed: a restarted trainer receives the iteration's trajectories again).
    pub(crate) stream: Option<crate::streaming::Stream>,
}

/// The seed of member k's stream, derived from the trainer seed.
pub fn member_seed(seed: u64, k: usize) -> u64 {
    mix(mix(seed) ^ (k as u64))
}

fn target(mode: TargetMode, a: f32) -> f64 {
    match mode {
        TargetMode::Clip => (a as f64).clamp(-1.0, 1.0),
        TargetMode::Raw => a as f64,
    }
}

impl InverseTrainer {
    /// A fresh trainer for n-dim states and m-dim actions; everything random follows from `seed`.
    pub fn new(
        cfg: InverseConfig,
        obs_dim: usize,
        act_dim: usize,
        seed: u64,
    ) -> Result<Self, InverseError> {
        cfg.validate()?;
        if obs_dim == 0 || act_dim == 0 {
            return Err(InverseError::Dims(format!(
                "obs_dim {obs_dim} and act_dim {act_dim} must be positive"
            )));
        }
        let mut rngs: Vec<Pcg64> = (0..cfg.ensemble)
            .map(|k| Pcg64::seed_from_u64(member_seed(seed, k)))
            .collect();
        let model = InverseModel::new(&cfg, obs_dim, act_dim, &mut rngs)?;
        let opts = model
            .members
            .iter()
            .map(|m| Adam::new(m.num_params(), cfg.lr))
            .collect();
        let buffer = ReplayBuffer::new(cfg.buffer, cfg.buffer_capacity, obs_dim, act_dim);
        Ok(Self {
            cfg,
            seed,
            buffer,
            model,
            opts,
            rngs,
            iterations: 0,
            train_steps: 0,
            scratch: Scratch::default(),
            stream: None,
        })
    }

    /// Configuration.
    pub fn config(&self) -> &InverseConfig {
        &self.cfg
    }
    /// The seed given to [`InverseTrainer::new`].
    pub fn seed(&self) -> u64 {
        self.seed
    }
    /// State dimension n.
    pub fn obs_dim(&self) -> usize {
        self.model.obs_dim
    }
    /// Action dimension m.
    pub fn act_dim(&self) -> usize {
        self.model.act_dim
    }
    /// The replay buffer.
    pub fn buffer(&self) -> &ReplayBuffer {
        &self.buffer
    }
    /// The model (members and normalizer).
    pub fn model(&self) -> &InverseModel {
        &self.model
    }
    /// Completed iterations.
    pub fn iterations(&self) -> u64 {
        self.iterations
    }
    /// Adam steps taken per member.
    pub fn train_steps(&self) -> u64 {
        self.train_steps
    }

    /// Checks sizes, dimensions and finiteness of every trajectory.
    pub fn check_trajectories(&self, trajs: &[Trajectory]) -> Result<(), InverseError> {
        let (n, m) = (self.obs_dim(), self.act_dim());
        for t in trajs {
            let err = |reason: String| InverseError::Trajectory {
                iteration: t.item.iteration,
                episode: t.item.episode,
                reason,
            };
            if t.obs_dim != n || t.act_dim != m {
                return Err(err(format!(
                    "dims {}/{} but the inverse model has {n}/{m}",
                    t.obs_dim, t.act_dim
                )));
            }
            t.validate().map_err(err)?;
            if !t
                .observations
                .iter()
                .chain(&t.actions)
                .all(|x| x.is_finite())
            {
                return Err(err("holds a NaN or infinite observation or action".into()));
            }
        }
        Ok(())
    }

    /// L_inv (mean over transitions of ‖h − target‖², §9.2) of the current model, with its
    /// current normalizer, on all T transitions of every trajectory. NaN if there are none.
    pub fn loss_on(&mut self, trajs: &[Trajectory]) -> Result<f64, InverseError> {
        self.check_trajectories(trajs)?;
        Ok(self.loss_unchecked(trajs))
    }

    fn loss_unchecked(&mut self, trajs: &[Trajectory]) -> f64 {
        let sums: Vec<f64> = trajs.iter().map(|t| self.error_sum_unchecked(t)).collect();
        Self::mean_error(trajs, &sums)
    }

    /// Σ_j sums_j / Σ_j T_j, added in batch order (NaN without transitions).
    fn mean_error(trajs: &[Trajectory], sums: &[f64]) -> f64 {
        let count: usize = trajs.iter().map(Trajectory::len).sum();
        if count == 0 {
            f64::NAN
        } else {
            sums.iter().sum::<f64>() / count as f64
        }
    }

    /// One trajectory's part of `inv_err_new`: Σ_t ‖h(s_t, s_{t+1}) − target(a_t)‖² with the
    /// current model and normalizer. The distributed inverse trainer computes it as each
    /// trajectory arrives (the model does not change while a batch is sampled) and hands the
    /// sums to [`InverseTrainer::iteration_with_errors`]; the serial path computes the same
    /// sums, so both give the same bits.
    pub fn error_sum(&mut self, traj: &Trajectory) -> Result<f64, InverseError> {
        self.check_trajectories(std::slice::from_ref(traj))?;
        Ok(self.error_sum_unchecked(traj))
    }

    fn error_sum_unchecked(&mut self, tr: &Trajectory) -> f64 {
        Self::error_sum_of(&self.model, self.cfg.target, &mut self.scratch, tr)
    }

    /// [`InverseTrainer::error_sum`] of `model` (the streamed schedule keeps the model as the
    /// iteration began for it).
    pub(crate) fn error_sum_of(
        model: &InverseModel,
        mode: TargetMode,
        scratch: &mut Scratch,
        tr: &Trajectory,
    ) -> f64 {
        let d = model.input_dim();
        let Scratch {
            pred, x, y, out, ..
        } = scratch;
        let mut total = 0.0f64;
        for start in (0..tr.len()).step_by(PREDICT_CHUNK) {
            x.clear();
            y.clear();
            for t in start..(start + PREDICT_CHUNK).min(tr.len()) {
                let r = x.len();
                x.resize(r + d, 0.0);
                model.encode(
                    tr.obs(t.saturating_sub(1)),
                    tr.obs(t),
                    tr.obs(t + 1),
                    &mut x[r..],
                );
                y.extend(tr.action(t).iter().map(|&a| target(mode, a)));
            }
            out.resize(y.len(), 0.0);
            model.predict_encoded(x, out, &mut pred.mlp);
            total += out
                .iter()
                .zip(y.iter())
                .map(|(o, t)| (o - t) * (o - t))
                .sum::<f64>();
        }
        total
    }

    /// §9.5 step 2: computes `inv_err_new` (L_inv on the new batch, before training on it),
    /// then inserts the batch in the order given (`none` buffer: replaces the content).
    /// Returns inv_err_new. The batch is checked first; on error nothing changes.
    pub fn observe_batch(&mut self, trajs: &[Trajectory]) -> Result<f64, InverseError> {
        self.check_trajectories(trajs)?;
        let err = self.loss_unchecked(trajs);
        self.buffer.push_batch(trajs);
        Ok(err)
    }

    /// §9.5 step 3: refits the normalizer on the buffer, then N_inv Adam steps per member, each
    /// on a minibatch drawn uniformly (with replacement) from the buffer by the member's own RNG.
    /// Does nothing with an empty buffer. (`norm_stats = buffer_and_demos` needs the demos:
    /// [`InverseTrainer::train_with_demos`]; without them the buffer's statistics are used.)
    pub fn train(&mut self) -> TrainStats {
        self.train_with_demos(None)
    }

    /// [`InverseTrainer::train`] with the demos whose states enter the standardisation's
    /// statistics under `norm_stats = buffer_and_demos` (ignored otherwise).
    pub fn train_with_demos(&mut self, demos: Option<&DemoSet>) -> TrainStats {
        let start = Instant::now();
        if self.buffer.is_empty() {
            return TrainStats {
                loss: f64::NAN,
                steps: 0,
                seconds: start.elapsed().as_secs_f64(),
            };
        }
        self.fit_normalizer(demos);
        let steps = self.cfg.n_inv;
        let mut loss_sum = 0.0;
        for k in 0..self.model.members.len() {
            for _ in 0..steps {
                loss_sum += self.member_step(k);
            }
        }
        self.train_steps += steps as u64;
        let denom = (steps * self.model.members.len()) as f64;
        let loss = if steps == 0 {
            f64::NAN
        } else {
            loss_sum / denom
        };
        TrainStats {
            loss,
            steps,
            seconds: start.elapsed().as_secs_f64(),
        }
    }

    /// Refits the input standardisation on the buffer (and the demo states, per
    /// `norm_stats`).
    pub(crate) fn fit_normalizer(&mut self, demos: Option<&DemoSet>) {
        let demo_moments = demos.map(|d| {
            let eps: Vec<&[f64]> = d.episodes.iter().map(|e| &e.observations[..]).collect();
            Moments::of_states(self.obs_dim(), &eps)
        });
        self.model.normalizer =
            Normalizer::fit_config(&self.cfg, &self.buffer, demo_moments.as_ref());
    }

    /// One Adam step of member k on a minibatch its RNG draws from the buffer (non-empty);
    /// returns the minibatch loss before the step.
    pub(crate) fn member_step(&mut self, k: usize) -> f64 {
        let (d, m, bsz) = (self.model.input_dim(), self.act_dim(), self.cfg.batch_size);
        let mode = self.cfg.target;
        let shards = self.cfg.grad_shards.clamp(1, bsz);
        let precision = self.cfg.precision;
        let Scratch {
            mse,
            shard_ws,
            grad,
            x,
            y,
            ..
        } = &mut self.scratch;
        x.resize(bsz * d, 0.0);
        y.resize(bsz * m, 0.0);
        shard_ws.resize_with(shards - 1, GradWorkspace::default);
        let model = &mut self.model;
        let rng = &mut self.rngs[k];
        for b in 0..bsz {
            let tr = self.buffer.sample(rng);
            model.encode(tr.s_prev, tr.s, tr.s_next, &mut x[b * d..(b + 1) * d]);
            for (o, &a) in y[b * m..(b + 1) * m].iter_mut().zip(tr.a) {
                *o = target(mode, a);
            }
        }
        if shards == 1 {
            let loss = mse.loss_and_grad(precision, &model.members[k], x, y);
            self.opts[k].step(model.members[k].params_mut(), mse.grad(precision));
            loss
        } else {
            let net = &model.members[k];
            let loss = sharded_grad(precision, net, x, y, bsz, shards, mse, shard_ws, grad);
            self.opts[k].step(model.members[k].params_mut(), grad);
            loss
        }
    }

    /// §9.3: a′_t = h_φ(s_t^d, s_{t+1}^d) for every demo and t = 0..T_d−2 (clipped to [−1, 1]
    /// when `label_clip`). The demo set must match the model's dimensions.
    pub fn label(&self, demos: &DemoSet) -> Result<Labels, InverseError> {
        let (n, m, d) = (self.obs_dim(), self.act_dim(), self.model.input_dim());
        check_demos(demos, n, m)?;
        // Pairs per demo: the labels' rows, and the windows of `label_smooth`.
        let lens: Vec<usize> = demos
            .episodes
            .iter()
            .map(|e| e.len().saturating_sub(1))
            .collect();
        let total: usize = lens.iter().sum();
        let mut obs = Vec::with_capacity(total * n);
        let mut x = Vec::with_capacity(total * d);
        for (ep, &len) in demos.episodes.iter().zip(&lens) {
            for t in 0..len {
                let row = |i: usize| &ep.observations[i * n..(i + 1) * n];
                let (s0, s, s1) = (row(t.saturating_sub(1)), row(t), row(t + 1));
                obs.extend_from_slice(s);
                let r = x.len();
                x.resize(r + d, 0.0);
                self.model.encode(s0, s, s1, &mut x[r..]);
            }
        }
        let mut actions = vec![0.0; total * m];
        self.model
            .predict_encoded(&x, &mut actions, &mut Default::default());
        if self.cfg.label_clip {
            for a in &mut actions {
                *a = a.clamp(-1.0, 1.0);
            }
        }
        if self.cfg.label_smooth > 1 {
            actions = smooth_along_episodes(&actions, m, &lens, self.cfg.label_smooth / 2);
        }
        Ok(Labels {
            obs_dim: n,
            act_dim: m,
            obs,
            actions,
        })
    }

    /// `inv_err_demo`: mean over labelled pairs of ‖a′_t − clip(a_t^d, −1, 1)‖² (sum over
    /// action dims), a′ as in `labels` (after any label clip). The demo action is clipped
    /// because that is what the environment executed: beyond ±1 no inverse model can tell
    /// actions apart (20.7 % of pen's expert entries lie outside, which held the unclipped
    /// error above 1.86). None when the demos carry no actions or there are no pairs.
    /// Diagnostic only (§9.5).
    pub fn demo_error(demos: &DemoSet, labels: &Labels) -> Option<f64> {
        if labels.is_empty() {
            return None;
        }
        Self::demo_action_error(demos, &labels.actions, labels.act_dim)
    }

    /// [`InverseTrainer::demo_error`] of label rows alone (M′ × m, the labels' row order), as
    /// a run's saved labels hold them. None when the demos carry no actions, the dimensions
    /// disagree or the row count is not the demos' pair count.
    pub fn demo_action_error(demos: &DemoSet, actions: &[f64], m: usize) -> Option<f64> {
        if m == 0 || demos.header.act_dim != m {
            return None;
        }
        let (mut total, mut row) = (0.0, 0usize);
        for ep in &demos.episodes {
            let acts = ep.actions.as_ref()?;
            for t in 0..ep.len().saturating_sub(1) {
                let pred = actions.get(row * m..(row + 1) * m)?;
                let truth = acts.get(t * m..(t + 1) * m)?;
                total += sq_dist_clipped(pred, truth);
                row += 1;
            }
        }
        (row > 0 && row * m == actions.len()).then(|| total / row as f64)
    }

    /// The executed (clipped) demo actions of the labelled pairs, in the labels' row order
    /// (t = 0..T_d−2 of every demo, M′ × m row-major). None when the demos carry no actions.
    pub fn executed_demo_actions(demos: &DemoSet) -> Option<Vec<f64>> {
        let m = demos.header.act_dim;
        let mut out = Vec::new();
        for ep in &demos.episodes {
            let acts = ep.actions.as_ref()?;
            let pairs = ep.len().saturating_sub(1);
            out.extend(acts.get(..pairs * m)?.iter().map(|x| x.clamp(-1.0, 1.0)));
        }
        Some(out)
    }

    /// The mean executed (clipped) demo action over the labelled pairs (t = 0..T_d−2 of every
    /// demo): the best constant label. None when the demos carry no actions or no pairs.
    pub fn demo_mean_action(demos: &DemoSet) -> Option<Vec<f64>> {
        let m = demos.header.act_dim;
        let acts = Self::executed_demo_actions(demos)?;
        let mut sum = vec![0.0; m];
        for row in acts.chunks_exact(m.max(1)) {
            for (s, x) in sum.iter_mut().zip(row) {
                *s += x;
            }
        }
        let rows = acts.len() / m.max(1);
        (rows > 0).then(|| sum.iter().map(|s| s / rows as f64).collect())
    }

    /// `inv_err_demo_const`: [`InverseTrainer::demo_error`] of the best constant label
    /// ([`InverseTrainer::demo_mean_action`]) on the same pairs: the bar a useful inverse
    /// model clears. None when the demos carry no actions or there are no pairs.
    pub fn demo_constant_error(demos: &DemoSet) -> Option<f64> {
        let m = demos.header.act_dim;
        let mean = Self::demo_mean_action(demos)?;
        let (mut total, mut rows) = (0.0, 0usize);
        for ep in &demos.episodes {
            let acts = ep.actions.as_ref()?;
            for t in 0..ep.len().saturating_sub(1) {
                total += sq_dist_clipped(&mean, &acts[t * m..(t + 1) * m]);
                rows += 1;
            }
        }
        Some(total / rows as f64)
    }

    /// One iteration in the paper's order (§9.5 steps 2–4): observe τ_i (inv_err_new, insert),
    /// train, relabel all demos. Inputs are checked before anything changes.
    pub fn iteration(
        &mut self,
        trajs: &[Trajectory],
        demos: &DemoSet,
    ) -> Result<(Labels, InverseStats), InverseError> {
        self.iteration_impl(trajs, None, demos)
    }

    /// [`InverseTrainer::iteration`] with each trajectory's [`InverseTrainer::error_sum`]
    /// already computed (same order as `trajs`, by this trainer in its current state).
    pub fn iteration_with_errors(
        &mut self,
        trajs: &[Trajectory],
        error_sums: &[f64],
        demos: &DemoSet,
    ) -> Result<(Labels, InverseStats), InverseError> {
        if error_sums.len() != trajs.len() {
            return Err(InverseError::Dims(format!(
                "{} error sums for {} trajectories",
                error_sums.len(),
                trajs.len()
            )));
        }
        self.iteration_impl(trajs, Some(error_sums), demos)
    }

    fn iteration_impl(
        &mut self,
        trajs: &[Trajectory],
        error_sums: Option<&[f64]>,
        demos: &DemoSet,
    ) -> Result<(Labels, InverseStats), InverseError> {
        check_demos(demos, self.obs_dim(), self.act_dim())?;
        let t0 = Instant::now();
        let inv_err_new = match error_sums {
            None => self.observe_batch(trajs)?,
            Some(sums) => {
                self.check_trajectories(trajs)?;
                self.buffer.push_batch(trajs);
                Self::mean_error(trajs, sums)
            }
        };
        let observe_seconds = t0.elapsed().as_secs_f64();
        let train = self.train_with_demos(Some(demos));
        let t1 = Instant::now();
        let labels = self.label(demos)?;
        let inv_err_demo = Self::demo_error(demos, &labels);
        let inv_err_demo_const = inv_err_demo.and_then(|_| Self::demo_constant_error(demos));
        let label_seconds = t1.elapsed().as_secs_f64();
        self.iterations += 1;
        let stats = InverseStats {
            inv_loss_train: train.loss,
            inv_err_new,
            inv_err_demo,
            inv_err_demo_const,
            buffer_size: self.buffer.len(),
            observe_seconds,
            train_seconds: train.seconds,
            label_seconds,
        };
        tracing::debug!(
            iteration = self.iterations,
            ?stats,
            "inverse model iteration"
        );
        Ok((labels, stats))
    }
}

/// ‖p − clip(a, −1, 1)‖².
fn sq_dist_clipped(p: &[f64], a: &[f64]) -> f64 {
    p.iter()
        .zip(a)
        .map(|(p, a)| {
            let d = p - a.clamp(-1.0, 1.0);
            d * d
        })
        .sum()
}

fn check_demos(demos: &DemoSet, n: usize, m: usize) -> Result<(), InverseError> {
    let h = &demos.header;
    if h.obs_dim != n || h.act_dim != m {
        return Err(InverseError::Dims(format!(
            "demos have dims {}/{} but the inverse model {n}/{m}",
            h.obs_dim, h.act_dim
        )));
    }
    demos
        .validate()
        .map_err(|(episode, reason)| InverseError::Demo { episode, reason })
}

/// The minibatch's L_inv and its gradient (into `grad`), computed as `shards` contiguous row
/// shards in parallel threads and combined in shard order, weighted by their row counts: the
/// same numbers whatever the machine (`grad_shards` is part of the config, not a thread count).
#[allow(clippy::too_many_arguments)]
fn sharded_grad(
    precision: Precision,
    net: &Mlp,
    x: &[f64],
    y: &[f64],
    bsz: usize,
    shards: usize,
    ws0: &mut GradWorkspace,
    rest: &mut [GradWorkspace],
    grad: &mut Vec<f64>,
) -> f64 {
    let (d, m) = (x.len() / bsz, y.len() / bsz);
    let bounds: Vec<usize> = (0..=shards).map(|s| s * bsz / shards).collect();
    let part = |s: usize| {
        (
            &x[bounds[s] * d..bounds[s + 1] * d],
            &y[bounds[s] * m..bounds[s + 1] * m],
        )
    };
    let mut losses = vec![0.0; shards];
    std::thread::scope(|scope| {
        let handles: Vec<_> = rest
            .iter_mut()
            .enumerate()
            .map(|(i, ws)| {
                let (xs, ys) = part(i + 1);
                scope.spawn(move || ws.loss_and_grad(precision, net, xs, ys))
            })
            .collect();
        let (xs, ys) = part(0);
        losses[0] = ws0.loss_and_grad(precision, net, xs, ys);
        for (i, h) in handles.into_iter().enumerate() {
            losses[i + 1] = h.join().expect("inverse-model gradient shard panicked");
        }
    });
    let w = |s: usize| (bounds[s + 1] - bounds[s]) as f64 / bsz as f64;
    grad.clear();
    grad.extend(ws0.grad(precision).iter().map(|g| w(0) * g));
    for (s, ws) in rest.iter().enumerate() {
        for (a, g) in grad.iter_mut().zip(ws.grad(precision)) {
            *a += w(s + 1) * g;
        }
    }
    (0..shards).map(|s| w(s) * losses[s]).sum()
}

/// Centred moving mean of `rows` (row-major, `m` columns) within consecutive episodes of
/// `lens` rows each: row t becomes the mean of rows t − w..=t + w of its own episode, the
/// window cut at the episode's ends (`inverse.label_smooth`).
pub fn smooth_along_episodes(rows: &[f64], m: usize, lens: &[usize], w: usize) -> Vec<f64> {
    let mut out = vec![0.0; rows.len()];
    let mut start = 0;
    for &len in lens {
        let ep = &rows[start * m..(start + len) * m];
        for t in 0..len {
            let (lo, hi) = (t.saturating_sub(w), (t + w).min(len - 1));
            let o = &mut out[(start + t) * m..(start + t + 1) * m];
            for row in ep[lo * m..(hi + 1) * m].chunks_exact(m) {
                for (o, x) in o.iter_mut().zip(row) {
                    *o += x;
                }
            }
            let k = (hi - lo + 1) as f64;
            o.iter_mut().for_each(|o| *o /= k);
        }
        start += len;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    #[test]
    fn sharded_gradient_is_the_minibatch_gradient() {
        let mut rng = Pcg64::seed_from_u64(3);
        let net = soil_nn::Mlp::new(&[6, 16, 16, 3], soil_nn::Activation::Relu, &mut rng);
        let bsz = 37; // uneven shards
        let x: Vec<f64> = (0..bsz * 6).map(|_| rng.random_range(-1.0..1.0)).collect();
        let y: Vec<f64> = (0..bsz * 3).map(|_| rng.random_range(-1.0..1.0)).collect();
        for precision in [Precision::F64, Precision::F32] {
            let mut ws = GradWorkspace::default();
            let full_loss = ws.loss_and_grad(precision, &net, &x, &y);
            let full = ws.grad(precision).to_vec();
            for shards in [2, 3, 5] {
                let (mut ws0, mut rest, mut grad) = (
                    GradWorkspace::default(),
                    vec![GradWorkspace::default(); shards - 1],
                    vec![],
                );
                let loss = sharded_grad(
                    precision, &net, &x, &y, bsz, shards, &mut ws0, &mut rest, &mut grad,
                );
                // f32 shards sum their rows in another order than the whole batch
                let tol = if precision == Precision::F64 {
                    1e-12
                } else {
                    1e-5
                };
                assert!(
                    (loss - full_loss).abs() < tol * full_loss.abs().max(1.0),
                    "{shards} shards: loss {loss} vs {full_loss}"
                );
                let err = grad
                    .iter()
                    .zip(&full)
                    .map(|(a, b)| (a - b).abs())
                    .fold(0.0, f64::max);
                let scale = full.iter().map(|g| g.abs()).fold(0.0, f64::max);
                assert!(
                    err < tol * scale,
                    "{shards} shards: max gradient difference {err} (scale {scale})"
                );
                // and the same bits every time
                let mut again = vec![];
                sharded_grad(
                    precision, &net, &x, &y, bsz, shards, &mut ws0, &mut rest, &mut again,
                );
                assert_eq!(grad, again);
            }
        }
    }

    #[test]
    fn smoothing_averages_within_each_episode_only() {
        // Two episodes (3 and 2 rows), two columns; w = 1.
        let rows = [0.0, 10.0, 3.0, 13.0, 6.0, 16.0, 100.0, 0.0, 200.0, 2.0];
        let out = smooth_along_episodes(&rows, 2, &[3, 2], 1);
        // Ends average over the rows the window keeps; the second episode never sees the first.
        assert_eq!(
            out,
            [1.5, 11.5, 3.0, 13.0, 4.5, 14.5, 150.0, 1.0, 150.0, 1.0]
        );
        // w = 0 is the identity.
        assert_eq!(smooth_along_episodes(&rows, 2, &[3, 2], 0), rows);
    }
}
