//! State matching by Chamfer distance and its nearest-neighbour variant (algorithms spec §11.1).
//!
//! Every function works on standardised features φ(s) (rows of `dim` values, row-major) and
//! squared Euclidean distances. The double loops are O(T·T_d·dim) per (trajectory, demo) pair
//! and allocate nothing per pair: each demo state is compared against all policy states while
//! both minima (per policy state and per demo state) are updated in the same pass.

/// Closest demonstration of one policy trajectory and its distance to it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Closest {
    /// Index of d* among the demos passed in (the lowest index on ties).
    pub demo: usize,
    /// The distance of τ to d* (CD for Chamfer, the DTW cost for DTW).
    pub distance: f64,
}

/// ‖a − b‖², with four accumulators (lane l sums the dims ≡ l mod 4) so that the loop
/// vectorises (f64 additions are not reassociated by the compiler on its own), then
/// `(a₀ + a₁) + (a₂ + a₃)`, then the `len mod 4` leftover dims in order.
#[inline]
pub fn sq_dist(a: &[f64], b: &[f64]) -> f64 {
    debug_assert_eq!(a.len(), b.len());
    let mut acc = [0.0f64; 4];
    let (ca, cb) = (a.chunks_exact(4), b.chunks_exact(4));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for l in 0..4 {
            let d = x[l] - y[l];
            acc[l] += d * d;
        }
    }
    let mut s = (acc[0] + acc[1]) + (acc[2] + acc[3]);
    for (x, y) in ra.iter().zip(rb) {
        let d = x - y;
        s += d * d;
    }
    s
}

/// Rows of a row-major matrix with `dim` columns (`dim > 0`).
#[inline]
fn rows(x: &[f64], dim: usize) -> std::slice::ChunksExact<'_, f64> {
    debug_assert!(dim > 0 && x.len().is_multiple_of(dim));
    x.chunks_exact(dim)
}

/// Both halves of CD(τ, d) (§11.1) in one pass over the T·T_d pairs.
///
/// Writes `fwd_min[t] = min_{s′∈d} ‖φ(s_t) − φ(s′)‖²` (length T, not divided by |τ|) and
/// returns the coverage term `(1/|d|) Σ_{s′∈d} min_{s∈τ} ‖φ(s) − φ(s′)‖²`.
/// `traj` and `demo` must be non-empty.
pub fn chamfer_terms(traj: &[f64], demo: &[f64], dim: usize, fwd_min: &mut [f64]) -> f64 {
    let t_len = traj.len() / dim;
    let d_len = demo.len() / dim;
    assert!(t_len > 0 && d_len > 0, "Chamfer distance of an empty sequence");
    assert_eq!(fwd_min.len(), t_len, "fwd_min length");
    fwd_min.fill(f64::INFINITY);
    let mut coverage = 0.0;
    for sd in rows(demo, dim) {
        coverage += min_update(sd, traj, dim, fwd_min);
    }
    coverage / d_len as f64
}

/// For one demo state `sd`: `m[t] ← min(m[t], ‖x_t − sd‖²)` over the rows x_t of `x`
/// (the T policy rows stay in cache across demo states); returns `min_t ‖x_t − sd‖²`.
#[inline]
fn min_update(sd: &[f64], x: &[f64], dim: usize, m: &mut [f64]) -> f64 {
    let mut col_min = f64::INFINITY;
    for (st, mt) in rows(x, dim).zip(m.iter_mut()) {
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

/// CD(τ, d) of §11.1 (allocates one row of T minima; for tests and diagnostics).
pub fn chamfer_distance(traj: &[f64], demo: &[f64], dim: usize) -> f64 {
    let mut fwd = vec![0.0; traj.len() / dim];
    let coverage = chamfer_terms(traj, demo, dim, &mut fwd);
    fwd.iter().sum::<f64>() / fwd.len() as f64 + coverage
}

/// The per-step Chamfer costs of §11.1 against the closest demo d* = argmin_d CD(τ, d).
///
/// `costs[t] = (1/|τ|) min_{s′∈d*} ‖φ(s_t) − φ(s′)‖²`, and the coverage term of d* is added to
/// the last step, so `Σ_t costs[t] = CD(τ, d*)` (up to rounding of the two summation orders).
/// `costs` has length T; `demos` must be non-empty and hold no empty demo.
pub fn chamfer_costs(traj: &[f64], demos: &[&[f64]], dim: usize, costs: &mut [f64]) -> Closest {
    let t_len = traj.len() / dim;
    assert!(!demos.is_empty(), "no demonstrations");
    assert_eq!(costs.len(), t_len, "costs length");
    let mut fwd = vec![0.0; t_len];
    let mut best = Closest { demo: 0, distance: f64::INFINITY };
    let mut best_coverage = 0.0;
    for (i, demo) in demos.iter().enumerate() {
        let coverage = chamfer_terms(traj, demo, dim, &mut fwd);
        let cd = fwd.iter().sum::<f64>() / t_len as f64 + coverage;
        // Strict `<` keeps the first demo on ties; `i == 0` also takes a non-finite first CD.
        if cd < best.distance || i == 0 {
            best = Closest { demo: i, distance: cd };
            best_coverage = coverage;
            costs.copy_from_slice(&fwd);
        }
    }
    let inv_t = 1.0 / t_len as f64;
    for c in costs.iter_mut() {
        *c *= inv_t;
    }
    costs[t_len - 1] += best_coverage;
    best
}

/// The nearest-neighbour variant of §11.1: the forward term only, against the union of all
/// demo states, `costs[t] = (1/|τ|) min_{s′∈∪d} ‖φ(s_t) − φ(s′)‖²`.
///
/// The 1/|τ| factor is kept (the spec leaves it open) so that the per-step scale matches
/// Chamfer's and β0 means the same for both. Returns `Σ_t costs[t]`.
/// `demo_states` is all demo states stacked (M × dim), non-empty.
pub fn nearest_costs(traj: &[f64], demo_states: &[f64], dim: usize, costs: &mut [f64]) -> f64 {
    let t_len = traj.len() / dim;
    assert!(!demo_states.is_empty(), "no demonstration states");
    assert_eq!(costs.len(), t_len, "costs length");
    costs.fill(f64::INFINITY);
    for sd in rows(demo_states, dim) {
        min_update(sd, traj, dim, costs);
    }
    let inv_t = 1.0 / t_len as f64;
    let mut total = 0.0;
    for c in costs.iter_mut() {
        *c *= inv_t;
        total += *c;
    }
    total
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sq_dist_matches_naive_sum() {
        for n in [1, 3, 4, 11, 39] {
            let a: Vec<f64> = (0..n).map(|i| i as f64 * 0.5).collect();
            let b: Vec<f64> = (0..n).map(|i| (i * i) as f64 * 0.1 - 0.3).collect();
            let naive: f64 = a.iter().zip(&b).map(|(x, y)| (x - y) * (x - y)).sum();
            assert!((sq_dist(&a, &b) - naive).abs() <= 1e-12 * naive);
        }
    }

    /// 1-D: τ = (0, 1, 5), d = (0, 2).
    /// Forward mins: 0→0: 0; 1→0 or 2: 1; 5→2: 9 → mean (0+1+9)/3 = 10/3.
    /// Coverage: 0→τ: 0; 2→τ (nearest 1): 1 → mean 1/2.
    /// CD = 10/3 + 1/2 = 23/6.
    #[test]
    fn chamfer_hand_example() {
        let traj = [0.0, 1.0, 5.0];
        let demo = [0.0, 2.0];
        let mut fwd = [0.0; 3];
        let cov = chamfer_terms(&traj, &demo, 1, &mut fwd);
        assert_eq!(fwd, [0.0, 1.0, 9.0]);
        assert_eq!(cov, 0.5);
        assert!((chamfer_distance(&traj, &demo, 1) - 23.0 / 6.0).abs() < 1e-15);
    }
}
