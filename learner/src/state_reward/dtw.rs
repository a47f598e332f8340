//! Dynamic time warping, the second state-matching variant of algorithms spec §11.1.
//!
//! Definitions (the spec only says "DTW, with the alignment cost (squared Euclidean local
//! cost) distributed along the warping path"; the details are ours):
//!
//! * local cost `C(t, j) = ‖φ(s_t) − φ(s′_j)‖²` for policy step t ∈ 0..T and demo step
//!   j ∈ 0..T_d;
//! * accumulated cost `A(0, 0) = C(0, 0)`,
//!   `A(t, j) = C(t, j) + min(A(t−1, j−1), A(t−1, j), A(t, j−1))` (cells outside the grid are
//!   +∞), so the path runs from (0, 0) to (T−1, T_d−1) with unit steps;
//!   `DTW(τ, d) = A(T−1, T_d−1)`, the raw path sum (not normalised by the path length);
//! * the closest demo `d* = argmin_d DTW(τ, d)` (lowest index on ties);
//! * the optimal path is recovered backwards from (T−1, T_d−1), preferring on ties the
//!   diagonal predecessor, then (t−1, j), then (t, j−1);
//! * every path cell (t, j) charges its local cost to **the policy step t of the cell**, and the
//!   per-step cost is divided by |τ| = T like Chamfer's forward term:
//!   `c_t = (1/T) Σ_{j : (t, j) on the path} C(t, j)`, so `Σ_t c_t = DTW(τ, d*)/T`.
//!   Every t has at least one cell on a path, so every step carries some cost; demo steps the
//!   policy lingers on or skips through are charged to the policy step where it happens.
//!
//! Because the raw path sum grows with the number of cells, which is at least max(T, T_d),
//! d* leans towards shorter demos when the demos are longer than the policy's episodes.

use super::chamfer::{sq_dist, Closest};

/// Local costs of one policy state against every demo state: `out[j] = C(t, j)`.
#[inline]
fn local_row(st: &[f64], demo: &[f64], dim: usize, out: &mut [f64]) {
    for (o, sd) in out.iter_mut().zip(demo.chunks_exact(dim)) {
        *o = sq_dist(st, sd);
    }
}

/// One row of the recursion: `cur[j] = c[j] + min(prev[j−1], prev[j], cur[j−1])`, with
/// `first` telling that there is no previous row.
#[inline]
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

/// DTW(τ, d) with two rolling rows of length T_d (`prev`, `cur` are resized as needed).
pub fn dtw_cost(traj: &[f64], demo: &[f64], dim: usize, prev: &mut Vec<f64>, cur: &mut Vec<f64>) -> f64 {
    let t_len = traj.len() / dim;
    let d_len = demo.len() / dim;
    assert!(t_len > 0 && d_len > 0, "DTW of an empty sequence");
    prev.resize(d_len, 0.0);
    // `cur` holds the local costs C(t, ·) and the new row in its two halves.
    cur.resize(2 * d_len, 0.0);
    for (t, st) in traj.chunks_exact(dim).enumerate() {
        let (c, row) = cur.split_at_mut(d_len);
        local_row(st, demo, dim, c);
        accumulate_row(c, prev, row, t == 0);
        prev.copy_from_slice(row);
    }
    prev[d_len - 1]
}

/// Fills the full accumulated-cost matrix A (T × T_d, row-major) and writes the per-step
/// path costs `c_t` (the module's definition, divided by T) into `costs`. Returns DTW(τ, d).
pub fn dtw_path_costs(traj: &[f64], demo: &[f64], dim: usize, acc: &mut Vec<f64>, costs: &mut [f64]) -> f64 {
    let t_len = traj.len() / dim;
    let d_len = demo.len() / dim;
    assert!(t_len > 0 && d_len > 0, "DTW of an empty sequence");
    assert_eq!(costs.len(), t_len, "costs length");
    acc.resize(t_len * d_len, 0.0);
    let mut c = vec![0.0; d_len];
    for t in 0..t_len {
        local_row(&traj[t * dim..(t + 1) * dim], demo, dim, &mut c);
        let (done, rest) = acc.split_at_mut(t * d_len);
        let prev = if t == 0 { &[][..] } else { &done[(t - 1) * d_len..] };
        accumulate_row(&c, prev, &mut rest[..d_len], t == 0);
    }
    let local = |t: usize, j: usize| sq_dist(&traj[t * dim..(t + 1) * dim], &demo[j * dim..(j + 1) * dim]);
    costs.fill(0.0);
    let (mut t, mut j) = (t_len - 1, d_len - 1);
    loop {
        costs[t] += local(t, j);
        match (t, j) {
            (0, 0) => break,
            (0, _) => j -= 1,
            (_, 0) => t -= 1,
            _ => {
                let diag = acc[(t - 1) * d_len + j - 1];
                let up = acc[(t - 1) * d_len + j];
                let left = acc[t * d_len + j - 1];
                if diag <= up && diag <= left {
                    t -= 1;
                    j -= 1;
                } else if up <= left {
                    t -= 1;
                } else {
                    j -= 1;
                }
            }
        }
    }
    let inv_t = 1.0 / t_len as f64;
    for c in costs.iter_mut() {
        *c *= inv_t;
    }
    acc[t_len * d_len - 1]
}

/// Per-step DTW costs against the closest demo d* (module docs): one rolling-row pass per
/// demo to find d*, then the full matrix and the path for d* only.
/// `Closest::distance` is the raw DTW(τ, d*); `Σ_t costs[t] = DTW(τ, d*)/T`.
pub fn dtw_costs(traj: &[f64], demos: &[&[f64]], dim: usize, costs: &mut [f64]) -> Closest {
    assert!(!demos.is_empty(), "no demonstrations");
    let (mut prev, mut cur) = (Vec::new(), Vec::new());
    let mut best = Closest { demo: 0, distance: f64::INFINITY };
    for (i, demo) in demos.iter().enumerate() {
        let cost = dtw_cost(traj, demo, dim, &mut prev, &mut cur);
        if cost < best.distance || i == 0 {
            best = Closest { demo: i, distance: cost };
        }
    }
    let mut acc = Vec::new();
    let full = dtw_path_costs(traj, demos[best.demo], dim, &mut acc, costs);
    assert_eq!(full.to_bits(), best.distance.to_bits(), "both DTW passes add in the same order");
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    /// 1-D: τ = (0, 1, 2), d = (0, 2). Local costs C(t, j):
    ///   t=0: (0, 4); t=1: (1, 1); t=2: (4, 0).
    /// A: row 0: (0, 4); row 1: (1, min(0, 4, 1) + 1 = 1); row 2: (5, min(1, 1, 5) + 0 = 1).
    /// DTW = 1. Path back from (2,1): diag A(1,0)=1 ties up A(1,1)=1 → diagonal to (1,0),
    /// then (0,0). Cells (0,0), (1,0), (2,1) with costs 0, 1, 0 → c = (0, 1, 0)/3.
    #[test]
    fn dtw_hand_example() {
        let traj = [0.0, 1.0, 2.0];
        let demo = [0.0, 2.0];
        let (mut p, mut c) = (Vec::new(), Vec::new());
        assert_eq!(dtw_cost(&traj, &demo, 1, &mut p, &mut c), 1.0);
        let mut acc = Vec::new();
        let mut costs = [0.0; 3];
        assert_eq!(dtw_path_costs(&traj, &demo, 1, &mut acc, &mut costs), 1.0);
        assert_eq!(acc, vec![0.0, 4.0, 1.0, 1.0, 5.0, 1.0]);
        assert_eq!(costs, [0.0, 1.0 / 3.0, 0.0]);
    }

    /// 1-D: τ = (0, 3), d = (0, 1, 2, 3). C: t=0: (0, 1, 4, 9); t=1: (9, 4, 1, 0).
    /// A row 0: (0, 1, 5, 14); row 1: (9, min(0,1,9)+4 = 4, min(1,5,4)+1 = 2, min(5,14,2)+0 = 2).
    /// DTW = 2. Path from (1,3): diag A(0,2)=5, up A(0,3)=14, left A(1,2)=2 → left to (1,2);
    /// there diag A(0,1)=1, up A(0,2)=5, left A(1,1)=4 → diagonal to (0,1); then left to (0,0).
    /// Cells (0,0) 0, (0,1) 1, (1,2) 1, (1,3) 0 → per policy step (1, 1)/2.
    #[test]
    fn dtw_charges_demo_moves_to_the_policy_step() {
        let traj = [0.0, 3.0];
        let demo = [0.0, 1.0, 2.0, 3.0];
        let mut acc = Vec::new();
        let mut costs = [0.0; 2];
        assert_eq!(dtw_path_costs(&traj, &demo, 1, &mut acc, &mut costs), 2.0);
        assert_eq!(costs, [0.5, 0.5]);
    }
}
