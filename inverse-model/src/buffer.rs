//! Replay buffer R of the agent's own transitions (s_t, a_t, s_{t+1}) (algorithms spec §9.2, §9.5
//! step 2).
//!
//! Layout: one segment per trajectory holding its T+1 observation rows and T action rows in
//! f32 (the trajectory's own precision), so s_{t+1} of one transition is s_t of the next and no
//! state is stored twice. 1 M transitions of a 39/28 task with T = 200 take
//! ≈ 1 M·(201/200·39 + 28)·4 B ≈ 269 MB (see [`ReplayBuffer::layout_bytes`]).
//! Actions are stored as sampled (unclipped); the trainer applies the target clip.
//!
//! Every transition gets a global id, counted from 0 in insertion order. The live transitions are
//! the ids `head..tail`. FIFO eviction is **per transition**: when over capacity, `head` advances
//! to `tail − capacity`, and segments that lie wholly before `head` are dropped. So the buffer
//! always holds exactly the newest `min(capacity, inserted)` transitions; at most one segment,
//! the oldest, is partly evicted (its dead prefix, < T rows, stays allocated until it goes).

use crate::config::BufferKind;
use rand::Rng;
use soil_protocol::Trajectory;
use std::collections::VecDeque;

/// One trajectory's data.
#[derive(Clone, Debug)]
pub(crate) struct Segment {
    /// Global id of this trajectory's transition t = 0.
    pub(crate) first: u64,
    /// T: number of transitions (the trajectory's length).
    pub(crate) steps: usize,
    /// (T+1) × obs_dim.
    pub(crate) obs: Box<[f32]>,
    /// T × act_dim.
    pub(crate) act: Box<[f32]>,
}

impl Segment {
    fn end(&self) -> u64 {
        self.first + self.steps as u64
    }
}

/// One stored transition, borrowed from the buffer.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Transition<'a> {
    /// s_{t−1} (s_0 for t = 0: an episode starts at rest).
    pub s_prev: &'a [f32],
    /// s_t.
    pub s: &'a [f32],
    /// a_t as sampled (unclipped).
    pub a: &'a [f32],
    /// s_{t+1}.
    pub s_next: &'a [f32],
}

/// The replay buffer (see the module docs for layout and eviction).
#[derive(Clone, Debug)]
pub struct ReplayBuffer {
    pub(crate) kind: BufferKind,
    pub(crate) capacity: usize,
    pub(crate) obs_dim: usize,
    pub(crate) act_dim: usize,
    pub(crate) segs: VecDeque<Segment>,
    /// Global id of the oldest live transition.
    pub(crate) head: u64,
    /// One past the newest transition's global id (= transitions ever inserted).
    pub(crate) tail: u64,
}

impl ReplayBuffer {
    /// Empty buffer; `capacity` only matters for [`BufferKind::Fifo`].
    pub fn new(kind: BufferKind, capacity: usize, obs_dim: usize, act_dim: usize) -> Self {
        Self {
            kind,
            capacity,
            obs_dim,
            act_dim,
            segs: VecDeque::new(),
            head: 0,
            tail: 0,
        }
    }

    /// Buffer policy.
    pub fn kind(&self) -> BufferKind {
        self.kind
    }
    /// FIFO capacity in transitions.
    pub fn capacity(&self) -> usize {
        self.capacity
    }
    /// State dimension n.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }
    /// Action dimension m.
    pub fn act_dim(&self) -> usize {
        self.act_dim
    }
    /// Live transitions.
    pub fn len(&self) -> usize {
        (self.tail - self.head) as usize
    }
    /// No live transitions.
    pub fn is_empty(&self) -> bool {
        self.tail == self.head
    }
    /// Trajectories with at least one live transition.
    pub fn num_trajectories(&self) -> usize {
        self.segs.len()
    }
    /// Transitions inserted since creation (evicted ones included).
    pub fn total_inserted(&self) -> u64 {
        self.tail
    }

    /// Drops everything (the global id counter keeps running).
    pub fn clear(&mut self) {
        self.segs.clear();
        self.head = self.tail;
    }

    /// Inserts one batch τ_i in the order given (the caller orders it by episode index).
    /// With [`BufferKind::None`] the batch replaces the content. Trajectories must match the
    /// buffer's dimensions (checked by the trainer; panics here otherwise).
    pub fn push_batch(&mut self, trajs: &[Trajectory]) {
        if self.kind == BufferKind::None {
            self.clear();
        }
        for t in trajs {
            self.push(t);
        }
    }

    /// Appends one trajectory's T transitions (nothing for T = 0), then evicts (FIFO).
    pub fn push(&mut self, traj: &Trajectory) {
        assert!(
            traj.obs_dim == self.obs_dim && traj.act_dim == self.act_dim,
            "trajectory dims {}/{} vs buffer {}/{}",
            traj.obs_dim,
            traj.act_dim,
            self.obs_dim,
            self.act_dim
        );
        let steps = traj.len();
        if steps == 0 {
            return;
        }
        assert_eq!(
            traj.observations.len(),
            (steps + 1) * self.obs_dim,
            "observation rows"
        );
        assert_eq!(traj.actions.len(), steps * self.act_dim, "action rows");
        self.segs.push_back(Segment {
            first: self.tail,
            steps,
            obs: Box::from(&traj.observations[..]),
            act: Box::from(&traj.actions[..]),
        });
        self.tail += steps as u64;
        if self.kind == BufferKind::Fifo && self.len() > self.capacity {
            self.head = self.tail - self.capacity as u64;
            while self.segs.front().is_some_and(|s| s.end() <= self.head) {
                self.segs.pop_front();
            }
        }
    }

    /// Segment index and step of live transition `i` (0 = oldest).
    fn locate(&self, i: usize) -> (usize, usize) {
        assert!(i < self.len(), "transition {i} of {}", self.len());
        let g = self.head + i as u64;
        let k = self.segs.partition_point(|s| s.end() <= g);
        (k, (g - self.segs[k].first) as usize)
    }

    /// Live transition `i`, 0 = oldest.
    pub fn get(&self, i: usize) -> Transition<'_> {
        let (k, t) = self.locate(i);
        let s = &self.segs[k];
        let (n, m) = (self.obs_dim, self.act_dim);
        let p = t.saturating_sub(1);
        Transition {
            s_prev: &s.obs[p * n..(p + 1) * n],
            s: &s.obs[t * n..(t + 1) * n],
            a: &s.act[t * m..(t + 1) * m],
            s_next: &s.obs[(t + 1) * n..(t + 2) * n],
        }
    }

    /// A transition drawn uniformly from the live ones (panics when empty).
    pub fn sample<R: Rng + ?Sized>(&self, rng: &mut R) -> Transition<'_> {
        self.get(rng.random_range(0..self.len()))
    }

    /// All live transitions, oldest first.
    pub fn iter(&self) -> impl Iterator<Item = Transition<'_>> + '_ {
        (0..self.len()).map(move |i| self.get(i))
    }

    /// Calls `f` on every state row that belongs to a live transition (each s_t, and each
    /// trajectory's last s_{t+1}), each row once, oldest first.
    pub fn for_each_state(&self, mut f: impl FnMut(&[f32])) {
        let n = self.obs_dim;
        for s in &self.segs {
            let t0 = self.head.saturating_sub(s.first) as usize;
            for row in s.obs[t0 * n..].chunks_exact(n) {
                f(row);
            }
        }
    }

    /// Heap and inline bytes held by the buffer, from its actual allocations.
    pub fn memory_bytes(&self) -> usize {
        let data: usize = self
            .segs
            .iter()
            .map(|s| (s.obs.len() + s.act.len()) * size_of::<f32>())
            .sum();
        size_of::<Self>() + self.segs.capacity() * size_of::<Segment>() + data
    }

    /// Bytes this layout needs for `transitions` transitions in trajectories of `horizon` steps
    /// (whole trajectories; the VecDeque's spare capacity not counted).
    pub fn layout_bytes(
        transitions: usize,
        horizon: usize,
        obs_dim: usize,
        act_dim: usize,
    ) -> usize {
        let trajs = transitions.div_ceil(horizon.max(1));
        let per_traj =
            ((horizon + 1) * obs_dim + horizon * act_dim) * size_of::<f32>() + size_of::<Segment>();
        size_of::<Self>() + trajs * per_traj
    }
}
