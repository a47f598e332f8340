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
//!
//! Computation: the local costs of a (trajectory, demo) pair come as one T × T_d block from the
//! GEMM form of [`super::chamfer`] (‖x‖² + ‖y‖² − 2·x·y, clamped at 0; see there why). The
//! recursion is then swept over strips of four rows along a skewed front, so that several
//! independent `min` + `+` chains are in flight instead of one; every cell still adds the same
//! operands, so A is exactly that of the row-by-row recursion on the same local costs.

use super::chamfer::{min2, sq_dist_block, sq_norms, Closest, DemoStates, Scratch};

/// Rows per strip of the skewed sweep: four chains overlap the latency of `min` + `+` (≈ 8
/// cycles) well enough (measured 0.7 ns/cell against 1.1 with two); more rows gain nothing
/// and spill registers on 16-register targets.
const STRIP: usize = 4;

/// One interior cell (t ≥ 1, j ≥ 1) of the recursion at flat index `k` of the row-major A.
#[inline(always)]
fn cell(c: &[f64], a: &mut [f64], d_len: usize, k: usize) {
    let u = k - d_len;
    a[k] = c[k] + min2(min2(a[u - 1], a[u]), a[k - 1]);
}

soil_nn::simd_dispatch! {
    /// The accumulated-cost matrix A (T × T_d, row-major) from the local costs `c` (same shape).
    fn accumulate(c: &[f64], t_len: usize, d_len: usize, a: &mut [f64]) {
        debug_assert!(c.len() == t_len * d_len && a.len() == t_len * d_len);
        a[0] = c[0];
        for j in 1..d_len {
            a[j] = c[j] + a[j - 1];
        }
        let mut t = 1;
        if d_len > STRIP {
            while t + STRIP <= t_len {
                strip(c, a, t, d_len);
                t += STRIP;
            }
        }
        for t in t..t_len {
            let r = t * d_len;
            a[r] = c[r] + a[r - d_len];
            for k in r + 1..r + d_len {
                cell(c, a, d_len, k);
            }
        }
    }
}

/// Rows t..t+STRIP of A (t ≥ 1, T_d > STRIP). At sweep step i, row r computes column i − r:
/// its left neighbour is its own previous result and its upper neighbours were computed by row
/// r − 1 one and two steps before, so the rows' dependency chains overlap.
#[inline(always)]
fn strip(c: &[f64], a: &mut [f64], t: usize, d_len: usize) {
    const R: usize = STRIP;
    let at = |r: usize, j: usize| (t + r) * d_len + j;
    for r in 0..R {
        let k = at(r, 0);
        a[k] = c[k] + a[k - d_len];
    }
    // Front entering: steps 1..R, the rows whose column i − r is ≥ 1.
    for i in 1..R {
        for r in 0..i {
            cell(c, a, d_len, at(r, i - r));
        }
    }
    // Steady state, steps i = R..T_d (row r at columns R − r..T_d − r), with the chains in
    // registers: l[r] = row r's last value (its left neighbour, and row r + 1's up), g[r] = row
    // r's diagonal (row r − 1's value one step earlier).
    let n = d_len - R;
    let mut l: [f64; R] = std::array::from_fn(|r| a[at(r, R - 1 - r)]);
    let mut g: [f64; R] =
        std::array::from_fn(|r| if r == 0 { 0.0 } else { a[at(r - 1, R - 1 - r)] });
    {
        let (done, rest) = a.split_at_mut(at(0, 0));
        let p = &done[at(0, 0) - d_len..];
        let (p_diag, p_up) = (&p[R - 1..R - 1 + n], &p[R..R + n]);
        let mut rows = rest.chunks_exact_mut(d_len);
        let out: [&mut [f64]; R] =
            std::array::from_fn(|r| &mut rows.next().expect("R rows")[R - r..R - r + n]);
        let cs: [&[f64]; R] = std::array::from_fn(|r| &c[at(r, R - r)..at(r, R - r) + n]);
        for k in 0..n {
            // Rows in reverse so that l[r − 1] is still the previous step's value.
            for r in (1..R).rev() {
                let v = cs[r][k] + min2(min2(g[r], l[r - 1]), l[r]);
                g[r] = l[r - 1];
                l[r] = v;
                out[r][k] = v;
            }
            let v = cs[0][k] + min2(min2(p_diag[k], p_up[k]), l[0]);
            l[0] = v;
            out[0][k] = v;
        }
    }
    // Front leaving: the rows whose column i − r is still ≤ T_d − 1.
    for i in d_len..d_len + R - 1 {
        for r in i + 1 - d_len..R {
            cell(c, a, d_len, at(r, i - r));
        }
    }
}

/// The per-step path costs `c_t` (the module's definition, divided by T) from the local costs
/// `c` and A (both T × T_d, row-major).
pub fn path_costs(c: &[f64], acc: &[f64], t_len: usize, d_len: usize, costs: &mut [f64]) {
    costs.fill(0.0);
    let (mut t, mut j) = (t_len - 1, d_len - 1);
    loop {
        costs[t] += c[t * d_len + j];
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
}

/// Local costs of `traj` against `demo` into `local` and A into `acc` (both resized to T·T_d).
fn local_and_acc(
    traj: &[f64],
    demo: &[f64],
    dim: usize,
    local: &mut Vec<f64>,
    acc: &mut Vec<f64>,
) -> (usize, usize) {
    let t_len = traj.len() / dim;
    let d_len = demo.len() / dim;
    assert!(t_len > 0 && d_len > 0, "DTW of an empty sequence");
    let (mut xn, mut yn) = (Vec::new(), Vec::new());
    sq_norms(traj, dim, &mut xn);
    sq_norms(demo, dim, &mut yn);
    sq_dist_block(traj, &xn, demo, &yn, dim, local);
    acc.resize(t_len * d_len, 0.0);
    accumulate(local, t_len, d_len, acc);
    (t_len, d_len)
}

/// DTW(τ, d). `local` and `acc` are scratch buffers (the local costs and A, T·T_d each),
/// resized as needed.
pub fn dtw_cost(
    traj: &[f64],
    demo: &[f64],
    dim: usize,
    local: &mut Vec<f64>,
    acc: &mut Vec<f64>,
) -> f64 {
    let (t_len, d_len) = local_and_acc(traj, demo, dim, local, acc);
    acc[t_len * d_len - 1]
}

/// Fills the full accumulated-cost matrix A (T × T_d, row-major) and writes the per-step
/// path costs `c_t` (the module's definition, divided by T) into `costs`. Returns DTW(τ, d).
pub fn dtw_path_costs(
    traj: &[f64],
    demo: &[f64],
    dim: usize,
    acc: &mut Vec<f64>,
    costs: &mut [f64],
) -> f64 {
    assert_eq!(costs.len(), traj.len() / dim, "costs length");
    let mut local = Vec::new();
    let (t_len, d_len) = local_and_acc(traj, demo, dim, &mut local, acc);
    path_costs(&local, acc, t_len, d_len, costs);
    acc[t_len * d_len - 1]
}

/// Per-step DTW costs against the closest demo d* (module docs). Computes the demo norms and
/// buffers per call: batches use [`DemoStates::dtw_costs`].
/// `Closest::distance` is the raw DTW(τ, d*); `Σ_t costs[t] = DTW(τ, d*)/T`.
pub fn dtw_costs(traj: &[f64], demos: &[&[f64]], dim: usize, costs: &mut [f64]) -> Closest {
    DemoStates::new(demos, dim).dtw_costs(traj, costs, &mut Scratch::new())
}

impl DemoStates<'_> {
    /// [`dtw_costs`] against these demos: the full A of every demo, keeping that of the best
    /// so far (buffers swapped, not copied) for the path of d*.
    pub fn dtw_costs(&self, traj: &[f64], costs: &mut [f64], s: &mut Scratch) -> Closest {
        let dim = self.dim();
        let t_len = traj.len() / dim;
        assert!(!self.is_empty(), "no demonstrations");
        assert_eq!(costs.len(), t_len, "costs length");
        sq_norms(traj, dim, &mut s.x_norms);
        let mut best = Closest {
            demo: 0,
            distance: f64::INFINITY,
        };
        let mut best_len = 0;
        for i in 0..self.len() {
            let (demo, yn) = self.demo(i);
            let d_len = yn.len();
            assert!(t_len > 0 && d_len > 0, "DTW of an empty sequence");
            sq_dist_block(traj, &s.x_norms, demo, yn, dim, &mut s.local);
            s.acc.resize(t_len * d_len, 0.0);
            accumulate(&s.local, t_len, d_len, &mut s.acc);
            let cost = s.acc[t_len * d_len - 1];
            if cost < best.distance || i == 0 {
                best = Closest {
                    demo: i,
                    distance: cost,
                };
                best_len = d_len;
                std::mem::swap(&mut s.local, &mut s.best_local);
                std::mem::swap(&mut s.acc, &mut s.best_acc);
            }
        }
        path_costs(&s.best_local, &s.best_acc, t_len, best_len, costs);
        best
    }
}

#[cfg(test)]
mod tests {
    use super::super::chamfer::sq_dist;
    use super::super::chamfer::tests::{gaussian, rel_close};
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64;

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

    /// The straightforward implementation before the GEMM form: local costs by [`sq_dist`],
    /// the recursion row by row; returns (A, DTW).
    fn reference_acc(traj: &[f64], demo: &[f64], dim: usize) -> (Vec<f64>, f64) {
        let (t_len, d_len) = (traj.len() / dim, demo.len() / dim);
        let c: Vec<f64> = traj
            .chunks_exact(dim)
            .flat_map(|st| demo.chunks_exact(dim).map(|sd| sq_dist(st, sd)))
            .collect();
        let a = reference_recursion(&c, t_len, d_len);
        let last = a[t_len * d_len - 1];
        (a, last)
    }

    /// The recursion of the module docs, row by row.
    fn reference_recursion(c: &[f64], t_len: usize, d_len: usize) -> Vec<f64> {
        let mut a = vec![0.0f64; t_len * d_len];
        for t in 0..t_len {
            for j in 0..d_len {
                let k = t * d_len + j;
                a[k] = c[k]
                    + match (t, j) {
                        (0, 0) => 0.0,
                        (0, _) => a[k - 1],
                        (_, 0) => a[k - d_len],
                        _ => a[k - d_len - 1].min(a[k - d_len]).min(a[k - 1]),
                    };
            }
        }
        a
    }

    /// The strip sweep gives bit for bit the row-by-row recursion, for every shape around the
    /// strip size (partial strips, T_d < 4).
    #[test]
    fn strip_sweep_is_the_row_by_row_recursion() {
        let mut rng = Pcg64::seed_from_u64(2);
        for t_len in 1..12 {
            for d_len in 1..10 {
                let c: Vec<f64> = (0..t_len * d_len).map(|_| rng.random::<f64>()).collect();
                let mut a = vec![0.0; t_len * d_len];
                accumulate(&c, t_len, d_len, &mut a);
                assert_eq!(
                    a,
                    reference_recursion(&c, t_len, d_len),
                    "T {t_len}, T_d {d_len}"
                );
            }
        }
    }

    /// The GEMM form against the double loop on door-like shapes (T = 50, 3 demos of 40–70
    /// states, dim 39): DTW per demo, d*, and the per-step path costs.
    #[test]
    fn gemm_form_matches_double_loop() {
        let mut rng = Pcg64::seed_from_u64(8);
        let dim = 39;
        let demos: Vec<Vec<f64>> = [40, 55, 70]
            .iter()
            .enumerate()
            .map(|(i, &n)| gaussian(&mut rng, n, dim, 0.1 * i as f64))
            .collect();
        let refs: Vec<&[f64]> = demos.iter().map(|d| d.as_slice()).collect();
        for trial in 0..3 {
            let tau = gaussian(&mut rng, 50, dim, 0.2 * trial as f64);
            let (mut l, mut a) = (Vec::new(), Vec::new());
            let mut ref_costs = Vec::new();
            for d in &refs {
                let (a_ref, cost_ref) = reference_acc(&tau, d, dim);
                let cost = dtw_cost(&tau, d, dim, &mut l, &mut a);
                assert!(rel_close(cost, cost_ref, 1e-9), "{cost} vs {cost_ref}");
                assert!(a.iter().zip(&a_ref).all(|(x, y)| rel_close(*x, *y, 1e-9)));
                ref_costs.push(cost_ref);
            }
            let argmin = (0..refs.len())
                .min_by(|&i, &j| ref_costs[i].total_cmp(&ref_costs[j]))
                .unwrap();
            let mut c = vec![0.0; 50];
            let best = dtw_costs(&tau, &refs, dim, &mut c);
            assert_eq!(best.demo, argmin);
            assert!(rel_close(best.distance, ref_costs[argmin], 1e-9));
            // Path costs of the reference: the same backtracking on the reference A and C.
            let (a_ref, _) = reference_acc(&tau, refs[argmin], dim);
            let d = refs[argmin];
            let c_ref: Vec<f64> = tau
                .chunks_exact(dim)
                .flat_map(|st| d.chunks_exact(dim).map(|sd| sq_dist(st, sd)))
                .collect();
            let mut costs_ref = vec![0.0; 50];
            path_costs(&c_ref, &a_ref, 50, d.len() / dim, &mut costs_ref);
            for (x, y) in c.iter().zip(&costs_ref) {
                assert!(rel_close(*x, *y, 1e-9), "{x} vs {y}");
            }
        }
    }
}
