//! Synthetic data: trajectories and demos of a known linear system s' = A s + B a (+ noise).
#![allow(dead_code)]

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;
use soil_protocol::demos::{DemoEpisode, DemoHeader, DemoSet};
use soil_protocol::{Mode, Trajectory, WorkItem};

pub struct LinearSystem {
    pub n: usize,
    pub m: usize,
    /// n × n.
    pub a: Vec<f64>,
    /// n × m.
    pub b: Vec<f64>,
    pub noise: f64,
}

impl LinearSystem {
    /// A = 0.9 I + small random (stable), B random (full column rank with probability 1).
    pub fn new(n: usize, m: usize, seed: u64) -> Self {
        let mut rng = Pcg64::seed_from_u64(seed);
        let mut a = vec![0.0; n * n];
        for i in 0..n {
            for j in 0..n {
                a[i * n + j] = if i == j { 0.9 } else { 0.0 } + rng.random_range(-0.05..0.05);
            }
        }
        let b = (0..n * m).map(|_| rng.random_range(-1.0..1.0)).collect();
        Self {
            n,
            m,
            a,
            b,
            noise: 1e-4,
        }
    }

    pub fn step(&self, s: &[f64], act: &[f64], rng: &mut impl Rng) -> Vec<f64> {
        (0..self.n)
            .map(|i| {
                let mut v = 0.0;
                for (a, x) in self.a[i * self.n..(i + 1) * self.n].iter().zip(s) {
                    v += a * x;
                }
                for (b, u) in self.b[i * self.m..(i + 1) * self.m].iter().zip(act) {
                    v += b * u;
                }
                v + self.noise * rng.random_range(-1.0..1.0)
            })
            .collect()
    }

    /// States s_0..s_steps (steps+1 rows) and actions a_0..a_{steps-1}, actions ~ U[-amax, amax].
    pub fn rollout(&self, steps: usize, amax: f64, rng: &mut impl Rng) -> (Vec<f64>, Vec<f64>) {
        let mut s: Vec<f64> = (0..self.n).map(|_| rng.random_range(-1.0..1.0)).collect();
        let mut obs = s.clone();
        let mut acts = Vec::new();
        for _ in 0..steps {
            let a: Vec<f64> = (0..self.m).map(|_| rng.random_range(-amax..amax)).collect();
            s = self.step(&s, &a, rng);
            obs.extend_from_slice(&s);
            acts.extend_from_slice(&a);
        }
        (obs, acts)
    }

    pub fn trajectory(
        &self,
        iteration: u32,
        episode: u32,
        steps: usize,
        amax: f64,
        rng: &mut impl Rng,
    ) -> Trajectory {
        let (obs, acts) = self.rollout(steps, amax, rng);
        make_traj(
            iteration,
            episode,
            self.n,
            self.m,
            obs.iter().map(|&x| x as f32).collect(),
            acts.iter().map(|&x| x as f32).collect(),
        )
    }

    pub fn batch(&self, iteration: u32, count: usize, steps: usize, seed: u64) -> Vec<Trajectory> {
        let mut rng = Pcg64::seed_from_u64(seed);
        (0..count)
            .map(|j| self.trajectory(iteration, j as u32, steps, 1.0, &mut rng))
            .collect()
    }

    /// Demos of the given lengths (T_d states each; action t leads from state t to t+1).
    pub fn demos(&self, lengths: &[usize], seed: u64) -> DemoSet {
        let mut rng = Pcg64::seed_from_u64(seed);
        let episodes = lengths
            .iter()
            .map(|&t| {
                let (mut obs, mut acts) = self.rollout(t, 1.0, &mut rng);
                obs.truncate(t * self.n);
                acts.truncate(t * self.m);
                DemoEpisode {
                    observations: obs,
                    actions: Some(acts),
                    rewards: vec![0.0; t],
                    init_state: None,
                }
            })
            .collect();
        DemoSet {
            header: demo_header(self.n, self.m, true),
            episodes,
        }
    }
}

pub fn demo_header(n: usize, m: usize, has_actions: bool) -> DemoHeader {
    DemoHeader {
        task: "synthetic".into(),
        obs_dim: n,
        act_dim: m,
        has_actions,
        source: "test".into(),
    }
}

pub fn make_traj(
    iteration: u32,
    episode: u32,
    n: usize,
    m: usize,
    observations: Vec<f32>,
    actions: Vec<f32>,
) -> Trajectory {
    let t = actions.len() / m;
    assert_eq!(observations.len(), (t + 1) * n);
    Trajectory {
        item: WorkItem {
            iteration,
            episode,
            seed: 0,
            mode: Mode::Train,
        },
        policy_version: iteration,
        obs_dim: n,
        act_dim: m,
        observations,
        actions,
        rewards: vec![0.0; t],
        goal_achieved: vec![false; t],
        terminated: false,
    }
}

/// A trajectory whose values encode (tag, t): obs row t = tag*1000 + t in every dim,
/// action row t = tag*1000 + t + 0.5.
pub fn tagged_traj(tag: u32, steps: usize, n: usize, m: usize) -> Trajectory {
    let obs = (0..=steps)
        .flat_map(|t| std::iter::repeat_n((tag * 1000 + t as u32) as f32, n))
        .collect();
    let act = (0..steps)
        .flat_map(|t| std::iter::repeat_n((tag * 1000 + t as u32) as f32 + 0.5, m))
        .collect();
    make_traj(0, tag, n, m, obs, act)
}
