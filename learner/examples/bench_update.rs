//! Time one `Learner::update` (NPG step + value fit) on a door-sized batch: 200 paths × 200
//! steps, obs 39, act 28, single thread; without demos and with 6 729 demo pairs (DAPG/SOIL
//! weighting). Several updates each, to show the time stays flat (no denormal slowdown).
//!
//! `cargo run --release -p soil-learner --example bench_update [-- UPDATES] [--parallel] [--ppo] [--fvp-shards] [--fisher-f32]`
//! (`--fvp-shards` adds runs with `npg.fvp_shards = 2`: the step's Fisher products on two threads.)
//! (`--fisher-f32` adds runs with `npg.fisher_precision = "f32"`, one shard and, with
//! `--fvp-shards`, two: the Fisher products in f32.)
//! (`--ppo`: the PPO update instead of NPG; its `t_opt` is shown in the cg/npg column.)
//! (`--parallel` adds runs with `parallel_value_fit`: the value fit on a second thread; there
//! the value-fit column overlaps the vpg/npg columns, so only `total` is wall-clock time).

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;
use soil_learner::{Algorithm, DemoPairs, Learner, LearnerConfig, UpdateMetrics};
use soil_protocol::{Mode, Trajectory, WorkItem};
use std::time::Instant;

const N_OBS: usize = 39;
const N_ACT: usize = 28;
const PATHS: usize = 200;
const T: usize = 200;
const M_DEMO: usize = 6729;

/// Synthetic rollouts of `learner`'s policy in a linear-ish toy system.
fn rollouts(learner: &Learner, iter: u32, rng: &mut Pcg64) -> Vec<Trajectory> {
    let pol = learner.policy();
    (0..PATHS)
        .map(|j| {
            let mut s: Vec<f64> = (0..N_OBS).map(|_| rng.random_range(-1.0..1.0)).collect();
            let mut a = vec![0.0; N_ACT];
            let (mut obs, mut act, mut rew) = (Vec::new(), Vec::new(), Vec::new());
            for _ in 0..T {
                obs.extend(s.iter().map(|&x| x as f32));
                pol.sample(&s, rng, &mut a);
                act.extend(a.iter().map(|&x| x as f32));
                let r = -s
                    .iter()
                    .take(N_ACT)
                    .zip(&a)
                    .map(|(x, u)| (x + u.clamp(-1.0, 1.0)).powi(2))
                    .sum::<f64>();
                rew.push(r as f32);
                for (i, x) in s.iter_mut().enumerate() {
                    let u = a[i % N_ACT].clamp(-1.0, 1.0);
                    *x = (0.95 * *x + 0.05 * u + 0.01 * rng.random_range(-1.0..1.0))
                        .clamp(-3.0, 3.0);
                }
            }
            obs.extend(s.iter().map(|&x| x as f32));
            Trajectory {
                item: WorkItem {
                    iteration: iter,
                    episode: j as u32,
                    seed: 0,
                    mode: Mode::Train,
                },
                policy_version: iter,
                obs_dim: N_OBS,
                act_dim: N_ACT,
                observations: obs,
                actions: act,
                rewards: rew,
                goal_achieved: vec![false; T],
                terminated: false,
            }
        })
        .collect()
}

/// `critical`: until the policy is final (what the actors wait for); `after`: the deferred
/// rest (baseline fit and the demo_share solve) that overlaps the next iteration's sampling.
fn row(label: &str, m: &UpdateMetrics, critical: f64, after: f64) {
    let npg_or_ppo = m.time_npg.or(m.t_opt).unwrap_or(0.0);
    let other = critical - m.time_advantages - m.time_vpg.unwrap_or(0.0) - npg_or_ppo;
    println!(
        "{label:<14} {:>4} {:>9.1} {:>9.1} {:>9.1} {:>9.1} {:>9.1} {:>9.1} {:>9.1}   kl {:.4} VF {:.3}→{:.3} cg {}",
        m.iteration,
        1e3 * m.time_advantages,
        1e3 * m.time_vpg.unwrap_or(0.0),
        1e3 * npg_or_ppo,
        1e3 * other,
        1e3 * critical,
        1e3 * m.time_vf,
        1e3 * after,
        m.kl_dist,
        m.vf_error_before,
        m.vf_error_after,
        m.cg_iters.unwrap_or(0),
    );
}

fn main() {
    // Every kernel path this CPU has, each in a child process (the path is fixed per process).
    if soil_nn::cpu::rerun_on_every_path() {
        return;
    }
    let updates: usize = std::env::args()
        .skip(1)
        .find_map(|s| s.parse().ok())
        .unwrap_or(6);
    let mut rng = Pcg64::seed_from_u64(7);
    let demos = DemoPairs {
        obs: (0..M_DEMO * N_OBS)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect(),
        actions: (0..M_DEMO * N_ACT)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect(),
    };
    println!("batch {PATHS} paths × {T} steps = {} samples, obs {N_OBS}, act {N_ACT}, demo pairs {M_DEMO}", PATHS * T);
    println!("times in ms; 'other' = KL/surrogate logging and bookkeeping; 'critical' = until");
    println!("the policy is final (try_update_policy, as the distributed learner publishes it);");
    println!("'deferred' = fit_baseline: the value fit and the demo_share solve, beside sampling");
    println!("(‖VF variants: one `update` call, the fit beside the step, so 'critical' is all)");
    println!(
        "{:<14} {:>4} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9}",
        "variant",
        "it",
        "advant.",
        "vpg",
        "cg/npg|ppo",
        "other",
        "critical",
        "value fit",
        "deferred"
    );
    let parallel = std::env::args().any(|a| a == "--parallel");
    let ppo = std::env::args().any(|a| a == "--ppo");
    let shards = std::env::args().any(|a| a == "--fvp-shards");
    let f32_products = std::env::args().any(|a| a == "--fisher-f32");
    let mut variants = vec![(false, false, 1, false), (true, false, 1, false)];
    if parallel {
        variants.extend([(false, true, 1, false), (true, true, 1, false)]);
    }
    if shards {
        variants.extend([(false, false, 2, false), (true, false, 2, false)]);
    }
    if f32_products {
        variants.extend([(false, false, 1, true), (true, false, 1, true)]);
        if shards {
            variants.extend([(false, false, 2, true), (true, false, 2, true)]);
        }
    }
    let algorithm = if ppo { Algorithm::Ppo } else { Algorithm::Npg };
    for (with_demos, par, fvp_shards, f32_fisher) in variants {
        let mut cfg = LearnerConfig {
            parallel_value_fit: par,
            algorithm,
            ..LearnerConfig::default()
        };
        cfg.npg.fvp_shards = fvp_shards;
        if f32_fisher {
            cfg.npg.fisher_precision = soil_learner::npg::FisherPrecision::F32;
        }
        let mut learner = Learner::new(cfg, N_OBS, N_ACT, 123);
        let name = if ppo { "PPO" } else { "NPG" };
        let label = format!(
            "{name}{}{}{}{}",
            if with_demos { "+demos" } else { "" },
            if par { " ‖VF" } else { "" },
            if fvp_shards > 1 { " 2sh" } else { "" },
            if f32_fisher { " f32F" } else { "" }
        );
        let label = label.as_str();
        let mut totals = Vec::new();
        for it in 0..updates {
            let batch = rollouts(&learner, it as u32, &mut rng);
            let demos = with_demos.then_some(&demos);
            let t = Instant::now();
            let (m, critical, after) = if par {
                let m = learner.update(&batch, demos);
                (m, t.elapsed().as_secs_f64(), 0.0)
            } else {
                let mut m = learner.try_update_policy(&batch, demos).unwrap();
                let critical = t.elapsed().as_secs_f64();
                let t = Instant::now();
                learner.fit_baseline(&mut m);
                (m, critical, t.elapsed().as_secs_f64())
            };
            row(label, &m, critical, after);
            totals.push(critical + after);
        }
        let subnormal = |v: &[f64]| v.iter().filter(|x| x.is_subnormal()).count();
        let b = learner.baseline();
        println!(
            "{label}: subnormal values in policy params {}, baseline params {}, baseline Adam m {}, v {}",
            subnormal(learner.policy().params()),
            subnormal(b.net().params()),
            subnormal(b.optimizer().first_moment()),
            subnormal(b.optimizer().second_moment())
        );
        let best = totals.iter().copied().fold(f64::INFINITY, f64::min);
        let last = *totals.last().unwrap();
        println!(
            "{label}: total best {:.1} ms, last {:.1} ms (last/best {:.2})",
            1e3 * best,
            1e3 * last,
            last / best
        );
    }
}
