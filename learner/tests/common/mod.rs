//! Shared test helpers: a contextual-bandit toy environment producing `Trajectory` values, and
//! synthetic policy batches.
#![allow(dead_code)]

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;
use soil_learner::DemoPairs;
use soil_nn::GaussianPolicy;
use soil_protocol::{Mode, Trajectory, WorkItem};

/// Toy task (a contextual bandit): observation `x ~ U(−1, 1)^OBS`, drawn afresh each step;
/// reward `−(a − a*(x))²` with the optimal action `a*(x) = 0.5x₀ − 0.3x₁ + 0.2x₂ + 0.3`.
pub const OBS: usize = 4;
pub const ACT: usize = 1;

pub fn optimal(x: &[f64]) -> f64 {
    0.5 * x[0] - 0.3 * x[1] + 0.2 * x[2] + 0.3
}

pub fn bandit_paths(
    policy: &GaussianPolicy,
    paths: usize,
    horizon: usize,
    seed: u64,
) -> Vec<Trajectory> {
    let mut rng = Pcg64::seed_from_u64(seed);
    let mut a = [0.0];
    let draw =
        |rng: &mut Pcg64| -> [f64; OBS] { std::array::from_fn(|_| rng.random_range(-1.0..1.0)) };
    (0..paths)
        .map(|j| {
            let (mut obs, mut act, mut rew) = (Vec::new(), Vec::new(), Vec::new());
            let mut x = draw(&mut rng);
            for _ in 0..horizon {
                obs.extend(x.iter().map(|&v| v as f32));
                policy.sample(&x, &mut rng, &mut a);
                act.push(a[0] as f32);
                rew.push(-((a[0] - optimal(&x)).powi(2)) as f32);
                x = draw(&mut rng);
            }
            obs.extend(x.iter().map(|&v| v as f32));
            Trajectory {
                item: WorkItem {
                    iteration: 0,
                    episode: j as u32,
                    seed,
                    mode: Mode::Train,
                },
                policy_version: 0,
                obs_dim: OBS,
                act_dim: ACT,
                observations: obs,
                actions: act,
                goal_achieved: rew.iter().map(|&r| r > -0.05).collect(),
                rewards: rew,
                terminated: false,
            }
        })
        .collect()
}

/// Demo pairs of the bandit with the optimal actions.
pub fn bandit_demos(m: usize, seed: u64) -> DemoPairs {
    let mut rng = Pcg64::seed_from_u64(seed);
    let mut d = DemoPairs::default();
    for _ in 0..m {
        let x: [f64; OBS] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
        d.obs.extend(x);
        d.actions.push(optimal(&x));
    }
    d
}

/// Random trajectories with given dims and lengths (values from `seed`).
pub fn random_paths(n: usize, m: usize, lens: &[usize], seed: u64) -> Vec<Trajectory> {
    let mut rng = Pcg64::seed_from_u64(seed);
    lens.iter()
        .enumerate()
        .map(|(j, &t)| Trajectory {
            item: WorkItem {
                iteration: 0,
                episode: j as u32,
                seed,
                mode: Mode::Train,
            },
            policy_version: 0,
            obs_dim: n,
            act_dim: m,
            observations: (0..(t + 1) * n)
                .map(|_| rng.random_range(-1.0f32..1.0))
                .collect(),
            actions: (0..t * m).map(|_| rng.random_range(-1.5f32..1.5)).collect(),
            rewards: (0..t).map(|_| rng.random_range(-1.0f32..1.0)).collect(),
            goal_achieved: (0..t).map(|_| rng.random_bool(0.5)).collect(),
            terminated: false,
        })
        .collect()
}

/// A synthetic policy batch: N random states, actions sampled from `policy`, advantages that
/// favour actions above the mean in dimension 0 (so the gradient is informative), normalised.
pub fn policy_batch(
    policy: &GaussianPolicy,
    n: usize,
    seed: u64,
) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let mut rng = Pcg64::seed_from_u64(seed);
    let (od, ad) = (policy.obs_dim(), policy.act_dim());
    let obs: Vec<f64> = (0..n * od).map(|_| rng.random_range(-1.0..1.0)).collect();
    let mut act = vec![0.0; n * ad];
    let mut mu = vec![0.0; ad];
    let mut adv = vec![0.0; n];
    for i in 0..n {
        let s = &obs[i * od..(i + 1) * od];
        policy.sample(s, &mut rng, &mut act[i * ad..(i + 1) * ad]);
        policy.mean(s, &mut mu);
        adv[i] = (act[i * ad] - mu[0]) * (1.0 + s[0]) + 0.3 * rng.random_range(-1.0..1.0);
    }
    soil_learner::returns::normalize(&mut adv);
    (obs, act, adv)
}

pub fn small_policy(n: usize, m: usize, hidden: &[usize], seed: u64) -> GaussianPolicy {
    let mut rng = Pcg64::seed_from_u64(seed);
    GaussianPolicy::new(n, m, hidden, 0.0, &mut rng)
}
