//! One iteration's policy samples in f64, and the per-sample quantities of §3 computed on them.
//!
//! The f32 [`Trajectory`] payload is converted once per batch into contiguous row-major
//! matrices: observations (N × n, rows s_0..s_{T−1} of every path; s_T is dropped, as the
//! policy update never reads it), actions (N × m, the unclipped samples, §13.3) and rewards.

use soil_protocol::Trajectory;

use crate::returns;
use crate::LearnerError;

/// Contiguous f64 samples of a batch of paths. The buffers are reused from batch to batch.
#[derive(Clone, Debug, Default)]
pub struct SampleBatch {
    /// Observation dimension n.
    pub obs_dim: usize,
    /// Action dimension m.
    pub act_dim: usize,
    /// N × n: s_t of every step, path after path.
    pub obs: Vec<f64>,
    /// N × m: the unclipped sampled actions.
    pub actions: Vec<f64>,
    /// N rewards.
    pub rewards: Vec<f64>,
    /// Path p covers samples `path_starts[p]..path_starts[p+1]` (P + 1 entries).
    pub path_starts: Vec<usize>,
    /// Whether `b_T = 0` for each path (§3.3): the task ended it, or it hit the time limit and
    /// time-limit ends are treated as terminal (§2, §13.1).
    pub terminal: Vec<bool>,
    /// Undiscounted return of each path (`stoc_pol_*`, `running_score`).
    pub path_returns: Vec<f64>,
    /// Paths with strictly more than the success threshold goal steps (§0).
    pub successes: usize,
}

impl SampleBatch {
    /// Empty batch for the given dimensions.
    pub fn new(obs_dim: usize, act_dim: usize) -> Self {
        Self {
            obs_dim,
            act_dim,
            ..Self::default()
        }
    }

    /// Number of samples N.
    pub fn len(&self) -> usize {
        self.rewards.len()
    }

    /// Whether the batch holds no samples.
    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }

    /// Number of paths.
    pub fn num_paths(&self) -> usize {
        self.path_starts.len().saturating_sub(1)
    }

    /// Sample range of path `p`.
    pub fn path(&self, p: usize) -> std::ops::Range<usize> {
        self.path_starts[p]..self.path_starts[p + 1]
    }

    /// Refill from trajectories (validated against the dimensions). `time_limit_terminal`
    /// marks every path end terminal (mjrl under gym's TimeLimit, §2); otherwise only paths
    /// the task ended (`terminated`) are.
    pub fn fill(
        &mut self,
        paths: &[Trajectory],
        time_limit_terminal: bool,
        success_threshold: usize,
    ) -> Result<(), LearnerError> {
        let (n, m) = (self.obs_dim, self.act_dim);
        if paths.is_empty() {
            return Err(LearnerError::EmptyBatch);
        }
        let total: usize = paths.iter().map(Trajectory::len).sum();
        if total == 0 {
            return Err(LearnerError::EmptyBatch);
        }
        self.obs.clear();
        self.actions.clear();
        self.rewards.clear();
        self.path_starts.clear();
        self.terminal.clear();
        self.path_returns.clear();
        self.successes = 0;
        self.obs.reserve(total * n);
        self.actions.reserve(total * m);
        self.rewards.reserve(total);
        self.path_starts.push(0);
        for (p, tr) in paths.iter().enumerate() {
            if tr.obs_dim != n || tr.act_dim != m {
                return Err(LearnerError::Dims {
                    what: format!("trajectory {p}"),
                    expected: (n, m),
                    got: (tr.obs_dim, tr.act_dim),
                });
            }
            tr.validate().map_err(LearnerError::BadTrajectory)?;
            let t = tr.len();
            self.obs
                .extend(tr.observations[..t * n].iter().map(|&x| x as f64));
            self.actions.extend(tr.actions.iter().map(|&x| x as f64));
            self.rewards.extend(tr.rewards.iter().map(|&x| x as f64));
            self.path_starts.push(self.rewards.len());
            self.terminal.push(tr.terminated || time_limit_terminal);
            self.path_returns.push(tr.total_reward());
            if tr.succeeded(success_threshold) {
                self.successes += 1;
            }
        }
        // No early exit, so that the check vectorises.
        let finite = |v: &[f64]| v.iter().fold(true, |ok, x| ok & x.is_finite());
        if !finite(&self.obs) || !finite(&self.actions) || !finite(&self.rewards) {
            return Err(LearnerError::BadTrajectory(
                "batch holds a NaN or infinite value".into(),
            ));
        }
        Ok(())
    }

    /// §3.1–3.4 on every path: MC returns `R` (value targets, no bootstrap) and GAE advantages
    /// `A` from the baseline predictions `values` (N, the current baseline), with `b_T` per
    /// §3.3. Written into `ret` and `adv` (resized to N). Not normalised.
    pub fn returns_and_gae(
        &self,
        values: &[f64],
        gamma: f64,
        lambda: f64,
        ret: &mut Vec<f64>,
        adv: &mut Vec<f64>,
    ) {
        assert_eq!(
            values.len(),
            self.len(),
            "one baseline prediction per sample"
        );
        ret.clear();
        adv.clear();
        for p in 0..self.num_paths() {
            let r = self.path(p);
            let (rew, v) = (&self.rewards[r.clone()], &values[r]);
            ret.extend(returns::discounted_returns(rew, gamma));
            let b_end = returns::terminal_value(v, self.terminal[p]);
            adv.extend(returns::gae(rew, v, b_end, gamma, lambda));
        }
    }
}
