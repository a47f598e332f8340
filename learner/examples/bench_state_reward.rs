//! Time the state-matching costs of the §11.1 baselines on one door-sized iteration: 200 random
//! trajectories of 200 × 39 features against 25 random demos of 6 729 states in all, single
//! thread, for Chamfer, nearest neighbour and DTW; and the previous double-loop implementation
//! (kept below as `reference`) on the first `REF_TRAJS` trajectories, scaled to 200, for the
//! ratio, with the largest relative difference of the costs on those trajectories.
//!
//! `cargo run --release -p soil-learner --example bench_state_reward [-- REPS [REF_TRAJS]]`
//! (REPS timed iterations of the new code, default 3; REF_TRAJS default 20, 0 skips it).

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;
use soil_learner::state_reward::chamfer::{Closest, DemoStates, Scratch};
use std::time::Instant;

const DIM: usize = 39;
const PATHS: usize = 200;
const T: usize = 200;
const DEMOS: usize = 25;
const M_DEMO: usize = 6729;

/// The implementation before the GEMM form: T·T_d calls of `sq_dist` per (trajectory, demo).
mod reference {
    use soil_learner::state_reward::chamfer::{sq_dist, Closest};

    fn min_update(sd: &[f64], x: &[f64], dim: usize, m: &mut [f64]) -> f64 {
        let mut col_min = f64::INFINITY;
        for (st, mt) in x.chunks_exact(dim).zip(m.iter_mut()) {
            let d = sq_dist(st, sd);
            if d < *mt {
                *mt = d;
            }
            if d < col_min {
                col_min = d;
            }
        }
        col_min
    }

    pub fn chamfer_costs(traj: &[f64], demos: &[&[f64]], dim: usize, costs: &mut [f64]) -> Closest {
        let t_len = traj.len() / dim;
        let mut fwd = vec![0.0; t_len];
        let mut best = Closest {
            demo: 0,
            distance: f64::INFINITY,
        };
        let mut best_coverage = 0.0;
        for (i, demo) in demos.iter().enumerate() {
            fwd.fill(f64::INFINITY);
            let mut coverage = 0.0;
            for sd in demo.chunks_exact(dim) {
                coverage += min_update(sd, traj, dim, &mut fwd);
            }
            coverage /= (demo.len() / dim) as f64;
            let cd = fwd.iter().sum::<f64>() / t_len as f64 + coverage;
            if cd < best.distance || i == 0 {
                best = Closest {
                    demo: i,
                    distance: cd,
                };
                best_coverage = coverage;
                costs.copy_from_slice(&fwd);
            }
        }
        costs.iter_mut().for_each(|c| *c /= t_len as f64);
        costs[t_len - 1] += best_coverage;
        best
    }

    pub fn nearest_costs(traj: &[f64], demo_states: &[f64], dim: usize, costs: &mut [f64]) -> f64 {
        let t_len = traj.len() / dim;
        costs.fill(f64::INFINITY);
        for sd in demo_states.chunks_exact(dim) {
            min_update(sd, traj, dim, costs);
        }
        costs.iter_mut().for_each(|c| *c /= t_len as f64);
        costs.iter().sum()
    }

    fn local_row(st: &[f64], demo: &[f64], dim: usize, out: &mut [f64]) {
        for (o, sd) in out.iter_mut().zip(demo.chunks_exact(dim)) {
            *o = sq_dist(st, sd);
        }
    }

    fn accumulate_row(c: &[f64], prev: &[f64], cur: &mut [f64], first: bool) {
        if first {
            cur[0] = c[0];
            for j in 1..c.len() {
                cur[j] = c[j] + cur[j - 1];
            }
        } else {
            cur[0] = c[0] + prev[0];
            for j in 1..c.len() {
                cur[j] = c[j] + prev[j - 1].min(prev[j]).min(cur[j - 1]);
            }
        }
    }

    fn dtw_cost(
        traj: &[f64],
        demo: &[f64],
        dim: usize,
        prev: &mut Vec<f64>,
        cur: &mut Vec<f64>,
    ) -> f64 {
        let d_len = demo.len() / dim;
        prev.resize(d_len, 0.0);
        cur.resize(2 * d_len, 0.0);
        for (t, st) in traj.chunks_exact(dim).enumerate() {
            let (c, row) = cur.split_at_mut(d_len);
            local_row(st, demo, dim, c);
            accumulate_row(c, prev, row, t == 0);
            prev.copy_from_slice(row);
        }
        prev[d_len - 1]
    }

    /// The old local costs and recursion of the best demo, then the module's backtrack.
    fn dtw_path_costs(traj: &[f64], demo: &[f64], dim: usize, costs: &mut [f64]) {
        let (t_len, d_len) = (traj.len() / dim, demo.len() / dim);
        let (mut local, mut acc) = (vec![0.0; t_len * d_len], vec![0.0; t_len * d_len]);
        for t in 0..t_len {
            local_row(
                &traj[t * dim..(t + 1) * dim],
                demo,
                dim,
                &mut local[t * d_len..(t + 1) * d_len],
            );
            let (done, rest) = acc.split_at_mut(t * d_len);
            let prev = if t == 0 {
                &[][..]
            } else {
                &done[(t - 1) * d_len..]
            };
            accumulate_row(
                &local[t * d_len..(t + 1) * d_len],
                prev,
                &mut rest[..d_len],
                t == 0,
            );
        }
        soil_learner::state_reward::dtw::path_costs(&local, &acc, t_len, d_len, costs);
    }

    pub fn dtw_costs(traj: &[f64], demos: &[&[f64]], dim: usize, costs: &mut [f64]) -> Closest {
        let (mut prev, mut cur) = (Vec::new(), Vec::new());
        let mut best = Closest {
            demo: 0,
            distance: f64::INFINITY,
        };
        for (i, demo) in demos.iter().enumerate() {
            let cost = dtw_cost(traj, demo, dim, &mut prev, &mut cur);
            if cost < best.distance || i == 0 {
                best = Closest {
                    demo: i,
                    distance: cost,
                };
            }
        }
        dtw_path_costs(traj, demos[best.demo], dim, costs);
        best
    }
}

fn gaussian(rng: &mut Pcg64, rows: usize, mean: f64) -> Vec<f64> {
    (0..rows * DIM)
        .map(|_| mean + (0..12).map(|_| rng.random::<f64>()).sum::<f64>() - 6.0)
        .collect()
}

#[derive(Clone, Copy, PartialEq)]
enum Kind {
    Chamfer,
    Nearest,
    Dtw,
}

/// Costs of one trajectory, new implementation.
fn new_costs(
    kind: Kind,
    demos: &DemoStates,
    x: &[f64],
    c: &mut [f64],
    s: &mut Scratch,
) -> Option<Closest> {
    match kind {
        Kind::Chamfer => Some(demos.chamfer_costs(x, c, s)),
        Kind::Nearest => {
            demos.nearest_costs(x, c, s);
            None
        }
        Kind::Dtw => Some(demos.dtw_costs(x, c, s)),
    }
}

fn ref_costs(
    kind: Kind,
    demos: &[&[f64]],
    stacked: &[f64],
    x: &[f64],
    c: &mut [f64],
) -> Option<Closest> {
    match kind {
        Kind::Chamfer => Some(reference::chamfer_costs(x, demos, DIM, c)),
        Kind::Nearest => {
            reference::nearest_costs(x, stacked, DIM, c);
            None
        }
        Kind::Dtw => Some(reference::dtw_costs(x, demos, DIM, c)),
    }
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let reps: usize = args.first().map_or(3, |a| a.parse().expect("REPS"));
    let ref_trajs: usize = args
        .get(1)
        .map_or(20, |a| a.parse().expect("REF_TRAJS"))
        .min(PATHS);
    let mut rng = Pcg64::seed_from_u64(1);
    // 25 demos of 229..309 states (door's lengths vary around 270), 6 729 in all.
    let mut lens: Vec<usize> = (0..DEMOS).map(|i| 229 + (i * 37) % 81).collect();
    let short = M_DEMO as isize - lens.iter().sum::<usize>() as isize;
    lens[0] = (lens[0] as isize + short) as usize;
    let demo_data: Vec<Vec<f64>> = lens.iter().map(|&n| gaussian(&mut rng, n, 0.0)).collect();
    let demos: Vec<&[f64]> = demo_data.iter().map(|d| d.as_slice()).collect();
    let stacked = demo_data.concat();
    let trajs: Vec<Vec<f64>> = (0..PATHS)
        .map(|j| gaussian(&mut rng, T, 0.3 * (j % 5) as f64))
        .collect();
    println!("{PATHS} trajectories × {T} steps × {DIM} dims against {DEMOS} demos, {} states; single thread", stacked.len() / DIM);
    println!(
        "{:<8} {:>12} {:>12} {:>8} {:>12} {:>10}",
        "kind", "new ms/iter", "old ms/iter", "ratio", "max rel diff", "same d*"
    );

    for kind in [Kind::Chamfer, Kind::Nearest, Kind::Dtw] {
        let name = match kind {
            Kind::Chamfer => "chamfer",
            Kind::Nearest => "nearest",
            Kind::Dtw => "dtw",
        };
        // New: the whole iteration as the learner runs it (norms once, one scratch).
        let mut times = Vec::new();
        let mut new_c = vec![vec![0.0; T]; PATHS];
        let mut new_best = vec![None; PATHS];
        for _ in 0..reps.max(1) {
            let t0 = Instant::now();
            let prepared = DemoStates::new(&demos, DIM);
            let mut s = Scratch::new();
            for (j, x) in trajs.iter().enumerate() {
                new_best[j] = new_costs(kind, &prepared, x, &mut new_c[j], &mut s);
            }
            times.push(t0.elapsed().as_secs_f64() * 1e3);
        }
        let new_ms = times.iter().copied().fold(f64::INFINITY, f64::min);

        let (mut old_ms, mut max_rel, mut same) = (f64::NAN, f64::NAN, String::from("-"));
        if ref_trajs > 0 {
            let mut c = vec![0.0; T];
            let (mut rel, mut n_same) = (0.0f64, 0);
            let t0 = Instant::now();
            let mut bests = Vec::new();
            let mut all_c = Vec::new();
            for x in &trajs[..ref_trajs] {
                bests.push(ref_costs(kind, &demos, &stacked, x, &mut c));
                all_c.push(c.clone());
            }
            old_ms = t0.elapsed().as_secs_f64() * 1e3 * PATHS as f64 / ref_trajs as f64;
            for j in 0..ref_trajs {
                for (a, b) in new_c[j].iter().zip(&all_c[j]) {
                    rel = rel.max((a - b).abs() / a.abs().max(b.abs()).max(1e-300));
                }
                n_same += (new_best[j].map(|b| b.demo) == bests[j].map(|b| b.demo)) as usize;
            }
            max_rel = rel;
            same = format!("{n_same}/{ref_trajs}");
        }
        println!(
            "{name:<8} {new_ms:>12.1} {old_ms:>12.1} {:>7.1}× {max_rel:>12.1e} {same:>10}",
            old_ms / new_ms
        );
    }
}
