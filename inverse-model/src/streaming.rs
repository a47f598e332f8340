//! The streamed schedule (`inverse.schedule = "streaming"`, issue 18): iteration k's N_inv
//! updates run while its trajectories arrive instead of all after the last one, so that only
//! the updates of the last trajectories are left on the critical path.
//!
//! The result is a function of the data alone, not of arrival times or the number of actors:
//! with n announced trajectories (j order, diverged ones included as empty slots), update u
//! (all K members, member order) belongs to slot ⌊u·n/N_inv⌋ and runs on the buffer holding
//! exactly the earlier iterations' data and τ_0..τ_slot: trajectory j is inserted only once every
//! update of the slots before it has run, and an update of slot j only once τ_j is in. The
//! input standardisation is fitted once, at update 0 (on the buffer holding τ_0, and the demo
//! states); `inv_err_new` is measured with the model as the iteration began (a copy), as the
//! batch schedule measures it before training. Against the batch schedule (§9.5 step 3, all
//! updates on the full buffer) the early updates see fewer of iteration k's transitions.

use crate::model::InverseModel;
use crate::trainer::{InverseStats, InverseTrainer, Labels};
use crate::InverseError;
use soil_protocol::demos::DemoSet;
use soil_protocol::Trajectory;
use std::time::Instant;

/// One iteration's progress through the streamed schedule.
#[derive(Clone, Debug)]
pub struct Stream {
    /// Trajectories announced (n).
    n: usize,
    /// Slots observed so far: τ_0..τ_{observed−1} inserted (or diverged).
    observed: usize,
    /// Updates done (each for every member), counting those skipped on an empty buffer.
    done: usize,
    /// Updates that trained (the buffer held something).
    trained: usize,
    /// The model as the iteration began, for `inv_err_new`.
    before: InverseModel,
    /// Σ of the error sums and of the transitions they cover (non-diverged slots).
    err_sum: f64,
    err_count: usize,
    loss_sum: f64,
    observe_seconds: f64,
}

impl InverseTrainer {
    /// Starts iteration k's streamed schedule for `n` trajectories (replacing any unfinished
    /// one: a restarted learner sends the iteration again).
    pub fn stream_begin(&mut self, n: usize) {
        self.stream = Some(Stream {
            n,
            observed: 0,
            done: 0,
            trained: 0,
            before: self.model.clone(),
            err_sum: 0.0,
            err_count: 0,
            loss_sum: 0.0,
            observe_seconds: 0.0,
        });
    }

    /// Slots observed in the current streamed iteration (0 without one).
    pub fn stream_observed(&self) -> usize {
        self.stream.as_ref().map_or(0, |s| s.observed)
    }

    /// The slot of update u.
    fn slot(u: usize, n: usize, n_inv: usize) -> usize {
        u * n / n_inv.max(1)
    }

    /// Whether the next trajectory may be inserted now: every update of the earlier slots ran.
    pub fn stream_can_observe(&self) -> bool {
        let Some(s) = &self.stream else { return false };
        let n_inv = self.cfg.n_inv;
        s.observed < s.n && (s.done >= n_inv || Self::slot(s.done, s.n, n_inv) >= s.observed)
    }

    /// Observes slot j = [`InverseTrainer::stream_observed`]: its error with the model as the
    /// iteration began, then its insertion (`None`: a diverged episode, nothing inserted).
    /// Fails when the slot may not be observed yet or the trajectory is malformed.
    pub fn stream_observe(&mut self, traj: Option<&Trajectory>) -> Result<(), InverseError> {
        if !self.stream_can_observe() {
            return Err(InverseError::Dims(
                "streamed schedule: a trajectory before its slot is due (call stream_step)".into(),
            ));
        }
        if let Some(t) = traj {
            self.check_trajectories(std::slice::from_ref(t))?;
        }
        let t0 = Instant::now();
        let mode = self.cfg.target;
        // The `none` buffer holds the latest batch only (as `push_batch` replaces it).
        if self.stream_observed() == 0 && self.cfg.buffer == crate::BufferKind::None {
            self.buffer.clear();
        }
        let s = self.stream.as_mut().expect("checked");
        if let Some(t) = traj {
            s.err_sum += InverseTrainer::error_sum_of(&s.before, mode, &mut self.scratch, t);
            s.err_count += t.len();
            self.buffer.push(t);
        }
        s.observed += 1;
        s.observe_seconds += t0.elapsed().as_secs_f64();
        Ok(())
    }

    /// Runs the next update if it is due (its slot observed); false when none is. The first
    /// that trains fits the input standardisation; one due on an empty buffer (every slot so
    /// far diverged) is skipped, as the batch schedule trains nothing on an empty buffer.
    pub fn stream_step(&mut self, demos: &DemoSet) -> bool {
        let n_inv = self.cfg.n_inv;
        let Some(s) = &self.stream else { return false };
        if s.done >= n_inv || Self::slot(s.done, s.n, n_inv) >= s.observed {
            return false;
        }
        let (first, empty) = (s.trained == 0, self.buffer.is_empty());
        let mut loss = 0.0;
        if !empty {
            if first {
                self.fit_normalizer(Some(demos));
            }
            for k in 0..self.model.members.len() {
                loss += self.member_step(k);
            }
        }
        let s = self.stream.as_mut().expect("checked");
        s.loss_sum += loss;
        s.done += 1;
        s.trained += usize::from(!empty);
        true
    }

    /// After all n slots are observed: the updates left, the labels of every demo, the stats.
    /// `train_seconds` is the time of those last updates (what the critical path waits for).
    pub fn stream_finish(
        &mut self,
        demos: &DemoSet,
    ) -> Result<(Labels, InverseStats), InverseError> {
        let (observed, n) = self.stream.as_ref().map_or((0, 1), |s| (s.observed, s.n));
        if observed < n {
            return Err(InverseError::Dims(format!(
                "streamed schedule: finishing after {observed} of {n} trajectories"
            )));
        }
        let t0 = Instant::now();
        while self.stream_step(demos) {}
        let train_seconds = t0.elapsed().as_secs_f64();
        let t1 = Instant::now();
        let labels = self.label(demos)?;
        let inv_err_demo = Self::demo_error(demos, &labels);
        let inv_err_demo_const = inv_err_demo.and_then(|_| Self::demo_constant_error(demos));
        let label_seconds = t1.elapsed().as_secs_f64();
        let s = self.stream.take().expect("checked");
        self.iterations += 1;
        self.train_steps += s.trained as u64;
        let members = self.model.members.len();
        Ok((
            labels,
            InverseStats {
                inv_loss_train: if s.trained == 0 {
                    f64::NAN
                } else {
                    s.loss_sum / (s.trained * members) as f64
                },
                inv_err_new: if s.err_count == 0 {
                    f64::NAN
                } else {
                    s.err_sum / s.err_count as f64
                },
                inv_err_demo,
                inv_err_demo_const,
                buffer_size: self.buffer.len(),
                observe_seconds: s.observe_seconds,
                train_seconds,
                label_seconds,
            },
        ))
    }

    /// One whole streamed iteration on a complete batch in j order (`None`: a diverged
    /// episode), as the serial trainer runs it: the same numbers as the distributed trainer's
    /// [`InverseTrainer::stream_observe`]/[`InverseTrainer::stream_step`] calls, whenever they
    /// happen.
    pub fn iteration_streamed(
        &mut self,
        slots: &[Option<&Trajectory>],
        demos: &DemoSet,
    ) -> Result<(Labels, InverseStats), InverseError> {
        self.stream_begin(slots.len());
        for t in slots {
            while !self.stream_can_observe() && self.stream_step(demos) {}
            self.stream_observe(*t)?;
        }
        self.stream_finish(demos)
    }
}
