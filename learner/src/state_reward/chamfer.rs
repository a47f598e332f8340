//! State matching by Chamfer distance and its nearest-neighbour variant (algorithms spec §11.1).
//!
//! Every function works on standardised features φ(s) (rows of `dim` values, row-major) and
//! squared Euclidean distances.
//!
//! The pairwise distances are computed as ‖x − y‖² = ‖x‖² + ‖y‖² − 2·x·y, with the cross terms
//! of a whole (T × T_d) block from one matrix product X·Yᵀ (nalgebra's `gemm`, i.e.
//! matrixmultiply's packed SIMD dgemm): the O(T·T_d·dim) part then runs at GEMM speed instead
//! of as T·T_d separate difference loops (about 6× faster on a door-sized batch, see
//! `learner/examples/bench_state_reward.rs`; the GEMM is then most of the time). The form
//! cancels when x ≈ y (absolute error O(ε·(‖x‖² + ‖y‖²))), so a tiny distance can come out
//! negative: distances are clamped at 0. For the minima the clamp is applied after the
//! minimum, which gives the same value because max(·, 0) is monotone. The results differ from
//! the direct difference form ([`sq_dist`]) by rounding only (and d* only where two demos tie
//! to rounding).
//!
//! [`DemoStates`] holds the demos with their squared norms, computed once, and [`Scratch`] the
//! reusable buffers (one per worker thread); the free functions with plain slices build both
//! per call.

use nalgebra::{DMatrixView, DMatrixViewMut, Dyn};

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

/// `out[i] = ‖x_i‖²` for the rows of `x` (resized to the number of rows).
pub fn sq_norms(x: &[f64], dim: usize, out: &mut Vec<f64>) {
    out.clear();
    out.extend(rows(x, dim).map(|r| r.iter().map(|v| v * v).sum::<f64>()));
}

/// `g = −2·X·Yᵀ` for the rows of `x` (n × dim) and `y` (m × dim), written row-major n × m
/// (`g.len() == n·m`). Strided views let the GEMM read the row-major inputs without copies.
pub fn neg2_cross(x: &[f64], y: &[f64], dim: usize, g: &mut [f64]) {
    let (n, m) = (x.len() / dim, y.len() / dim);
    assert_eq!(g.len(), n * m, "cross-term block size");
    // nalgebra hands a product to matrixmultiply only when all of n, m, dim exceed 5; its own
    // fallback for smaller ones indexes strided views out of bounds, so those take plain loops.
    if n <= 5 || m <= 5 || dim <= 5 {
        for (row, xi) in g.chunks_exact_mut(m.max(1)).zip(rows(x, dim)) {
            for (o, yj) in row.iter_mut().zip(rows(y, dim)) {
                *o = -2.0 * xi.iter().zip(yj).map(|(a, b)| a * b).sum::<f64>();
            }
        }
        return;
    }
    let a = DMatrixView::<f64, Dyn, Dyn>::from_slice_with_strides(x, n, dim, dim, 1);
    let b = DMatrixView::<f64, Dyn, Dyn>::from_slice_with_strides(y, dim, m, 1, dim);
    let mut c = DMatrixViewMut::<f64, Dyn, Dyn>::from_slice_with_strides_mut(g, n, m, m, 1);
    // β = 0: `g` is only written.
    c.gemm(-2.0, &a, &b, 0.0);
}

/// min(a, b) as one compare-and-select (`minsd`/`minpd`); the same as `f64::min` for the
/// non-NaN values here, without its NaN handling in the way of the vectoriser.
#[inline(always)]
pub(crate) fn min2(a: f64, b: f64) -> f64 {
    if b < a {
        b
    } else {
        a
    }
}

/// max(d, 0), the clamp of the GEMM form.
#[inline(always)]
fn clamp0(d: f64) -> f64 {
    if d > 0.0 {
        d
    } else {
        0.0
    }
}

soil_nn::simd_dispatch! {
    /// Cross terms `g` (T × n, row-major, from [`neg2_cross`]) into the distances
    /// `max(0, (‖x_t‖² + ‖y_j‖²) + g_tj)` in place.
    fn dists_from_cross(g: &mut [f64], x_norms: &[f64], y_norms: &[f64]) {
        let n = y_norms.len();
        for (row, &xn) in g.chunks_exact_mut(n).zip(x_norms) {
            for (o, &yn) in row.iter_mut().zip(y_norms) {
                *o = clamp0((xn + yn) + *o);
            }
        }
    }
}

/// The full squared-distance block: `out[i·m + j] = max(0, ‖x_i‖² + ‖y_j‖² − 2·x_i·y_j)`
/// (row-major n × m, resized), with the norms of the rows passed in.
pub fn sq_dist_block(
    x: &[f64],
    x_norms: &[f64],
    y: &[f64],
    y_norms: &[f64],
    dim: usize,
    out: &mut Vec<f64>,
) {
    out.resize(x_norms.len() * y_norms.len(), 0.0);
    neg2_cross(x, y, dim, out);
    if !y_norms.is_empty() {
        dists_from_cross(out, x_norms, y_norms);
    }
}

/// Lanes of the min reductions: independent minima (min is exact, so the lane split changes
/// nothing) let the loops vectorise.
const LANES: usize = 8;

/// For one row of cross terms `g_j = −2·x·y_j`: with `d_j = (‖x‖² + ‖y_j‖²) + g_j`,
/// `col_min[j] ← min(col_min[j], d_j)` if `col_min` is given; returns `min_j d_j` (unclamped).
#[inline(always)]
fn row_min(g: &[f64], xn: f64, yn: &[f64], col_min: Option<&mut [f64]>) -> f64 {
    let mut lane = [f64::INFINITY; LANES];
    let mut rest = f64::INFINITY;
    let (gc, yc) = (g.chunks_exact(LANES), yn.chunks_exact(LANES));
    let tail = g.len() - gc.remainder().len();
    for (&g1, &y1) in gc.remainder().iter().zip(yc.remainder()) {
        rest = min2(rest, (xn + y1) + g1);
    }
    match col_min {
        Some(cm) => {
            for ((g1, &y1), c1) in gc
                .remainder()
                .iter()
                .zip(yc.remainder())
                .zip(&mut cm[tail..])
            {
                *c1 = min2(*c1, (xn + y1) + g1);
            }
            for ((g8, y8), c8) in gc.zip(yc).zip(cm.chunks_exact_mut(LANES)) {
                for l in 0..LANES {
                    let d = (xn + y8[l]) + g8[l];
                    lane[l] = min2(lane[l], d);
                    c8[l] = min2(c8[l], d);
                }
            }
        }
        None => {
            for (g8, y8) in gc.zip(yc) {
                for l in 0..LANES {
                    lane[l] = min2(lane[l], (xn + y8[l]) + g8[l]);
                }
            }
        }
    }
    lane.iter().fold(rest, |a, &b| min2(a, b))
}

soil_nn::simd_dispatch! {
    /// Chamfer reduction of a block of cross terms `g` (T × n): with
    /// `d_tj = (‖x_t‖² + ‖y_j‖²) + g_tj`, `fwd[t] ← min(fwd[t], min_j d_tj)` and
    /// `col_min[j] ← min(col_min[j], min_t d_tj)` (unclamped).
    fn chamfer_block(g: &[f64], x_norms: &[f64], y_norms: &[f64], fwd: &mut [f64], col_min: &mut [f64]) {
        for ((row, &xn), f) in g.chunks_exact(y_norms.len()).zip(x_norms).zip(fwd.iter_mut()) {
            *f = min2(*f, row_min(row, xn, y_norms, Some(&mut *col_min)));
        }
    }
}

soil_nn::simd_dispatch! {
    /// As [`chamfer_block`] for the row minima only.
    fn nearest_block(g: &[f64], x_norms: &[f64], y_norms: &[f64], mins: &mut [f64]) {
        for ((row, &xn), m) in g.chunks_exact(y_norms.len()).zip(x_norms).zip(mins.iter_mut()) {
            *m = min2(*m, row_min(row, xn, y_norms, None));
        }
    }
}

/// Most demo states in one product: a T × 512 block (800 kB at T = 200) stays in L2 cache
/// between the GEMM that writes it and the pass that reduces it.
const BLOCK: usize = 512;

/// Reusable buffers of the distance computations; one per worker thread, so that nothing is
/// allocated per (trajectory, demo) pair. Any size works: buffers grow as needed.
#[derive(Clone, Debug, Default)]
pub struct Scratch {
    /// ‖x_t‖² of the policy states.
    pub(crate) x_norms: Vec<f64>,
    /// Cross terms of one block, T × ≤ [`BLOCK`].
    pub(crate) block: Vec<f64>,
    /// Per-demo-state minima over the policy states (Chamfer coverage).
    pub(crate) col_min: Vec<f64>,
    /// Per-policy-state minima over the current demo.
    pub(crate) fwd: Vec<f64>,
    /// DTW: local costs and accumulated costs of the current demo and of the best so far.
    pub(crate) local: Vec<f64>,
    pub(crate) acc: Vec<f64>,
    pub(crate) best_local: Vec<f64>,
    pub(crate) best_acc: Vec<f64>,
}

impl Scratch {
    /// Empty buffers.
    pub fn new() -> Self {
        Self::default()
    }
}

/// Demonstrations (rows of `dim` standardised features each) with the squared norms of their
/// states, computed once for a run or a batch.
#[derive(Clone, Debug)]
pub struct DemoStates<'a> {
    dim: usize,
    demos: Vec<&'a [f64]>,
    norms: Vec<Vec<f64>>,
}

impl<'a> DemoStates<'a> {
    /// Prepares `demos` (each T_d × `dim`, row-major; `dim > 0`).
    pub fn new(demos: &[&'a [f64]], dim: usize) -> Self {
        assert!(dim > 0, "feature dimension 0");
        let norms = demos
            .iter()
            .map(|d| {
                assert!(
                    d.len().is_multiple_of(dim),
                    "demo length is not a multiple of dim"
                );
                let mut n = Vec::new();
                sq_norms(d, dim, &mut n);
                n
            })
            .collect();
        Self {
            dim,
            demos: demos.to_vec(),
            norms,
        }
    }

    /// Feature dimension.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Number of demos.
    pub fn len(&self) -> usize {
        self.demos.len()
    }

    /// Whether there are no demos.
    pub fn is_empty(&self) -> bool {
        self.demos.is_empty()
    }

    /// Demo `i` (T_d × dim) and the squared norms of its states.
    pub fn demo(&self, i: usize) -> (&'a [f64], &[f64]) {
        (self.demos[i], &self.norms[i])
    }

    /// [`chamfer_terms`] of `traj` against demo `i`, with `s.x_norms` already holding the
    /// norms of `traj`: `fwd[t]` = the forward minima (not divided by T), returns the coverage.
    fn chamfer_pair(&self, traj: &[f64], i: usize, fwd: &mut [f64], s: &mut Scratch) -> f64 {
        let dim = self.dim;
        let (demo, yn) = self.demo(i);
        let (t_len, d_len) = (traj.len() / dim, yn.len());
        assert!(
            t_len > 0 && d_len > 0,
            "Chamfer distance of an empty sequence"
        );
        assert_eq!(fwd.len(), t_len, "fwd_min length");
        fwd.fill(f64::INFINITY);
        s.col_min.clear();
        s.col_min.resize(d_len, f64::INFINITY);
        for lo in (0..d_len).step_by(BLOCK) {
            let hi = (lo + BLOCK).min(d_len);
            let n = hi - lo;
            s.block.resize(t_len * n, 0.0);
            neg2_cross(traj, &demo[lo * dim..hi * dim], dim, &mut s.block);
            chamfer_block(
                &s.block,
                &s.x_norms,
                &yn[lo..hi],
                fwd,
                &mut s.col_min[lo..hi],
            );
        }
        fwd.iter_mut().for_each(|f| *f = clamp0(*f));
        s.col_min.iter().map(|&c| clamp0(c)).sum::<f64>() / d_len as f64
    }

    /// [`chamfer_costs`] against these demos.
    pub fn chamfer_costs(&self, traj: &[f64], costs: &mut [f64], s: &mut Scratch) -> Closest {
        let t_len = traj.len() / self.dim;
        assert!(!self.is_empty(), "no demonstrations");
        assert_eq!(costs.len(), t_len, "costs length");
        sq_norms(traj, self.dim, &mut s.x_norms);
        let mut fwd = std::mem::take(&mut s.fwd);
        fwd.resize(t_len, 0.0);
        let mut best = Closest {
            demo: 0,
            distance: f64::INFINITY,
        };
        let mut best_coverage = 0.0;
        for i in 0..self.len() {
            let coverage = self.chamfer_pair(traj, i, &mut fwd, s);
            let cd = fwd.iter().sum::<f64>() / t_len as f64 + coverage;
            // Strict `<` keeps the first demo on ties; `i == 0` also takes a non-finite first CD.
            if cd < best.distance || i == 0 {
                best = Closest {
                    demo: i,
                    distance: cd,
                };
                best_coverage = coverage;
                costs.copy_from_slice(&fwd);
            }
        }
        s.fwd = fwd;
        let inv_t = 1.0 / t_len as f64;
        for c in costs.iter_mut() {
            *c *= inv_t;
        }
        costs[t_len - 1] += best_coverage;
        best
    }

    /// [`nearest_costs`] against the union of these demos' states.
    pub fn nearest_costs(&self, traj: &[f64], costs: &mut [f64], s: &mut Scratch) -> f64 {
        let dim = self.dim;
        let t_len = traj.len() / dim;
        assert!(
            self.norms.iter().any(|n| !n.is_empty()),
            "no demonstration states"
        );
        assert_eq!(costs.len(), t_len, "costs length");
        sq_norms(traj, dim, &mut s.x_norms);
        costs.fill(f64::INFINITY);
        for (demo, yn) in self.demos.iter().zip(&self.norms) {
            for lo in (0..yn.len()).step_by(BLOCK) {
                let hi = (lo + BLOCK).min(yn.len());
                let n = hi - lo;
                s.block.resize(t_len * n, 0.0);
                neg2_cross(traj, &demo[lo * dim..hi * dim], dim, &mut s.block);
                nearest_block(&s.block, &s.x_norms, &yn[lo..hi], costs);
            }
        }
        let inv_t = 1.0 / t_len as f64;
        let mut total = 0.0;
        for c in costs.iter_mut() {
            *c = clamp0(*c) * inv_t;
            total += *c;
        }
        total
    }
}

/// Both halves of CD(τ, d) (§11.1) from one distance block.
///
/// Writes `fwd_min[t] = min_{s′∈d} ‖φ(s_t) − φ(s′)‖²` (length T, not divided by |τ|) and
/// returns the coverage term `(1/|d|) Σ_{s′∈d} min_{s∈τ} ‖φ(s) − φ(s′)‖²`.
/// `traj` and `demo` must be non-empty.
pub fn chamfer_terms(traj: &[f64], demo: &[f64], dim: usize, fwd_min: &mut [f64]) -> f64 {
    let mut s = Scratch::new();
    sq_norms(traj, dim, &mut s.x_norms);
    DemoStates::new(&[demo], dim).chamfer_pair(traj, 0, fwd_min, &mut s)
}

/// CD(τ, d) of §11.1 (allocates its buffers; for tests and diagnostics).
pub fn chamfer_distance(traj: &[f64], demo: &[f64], dim: usize) -> f64 {
    let mut fwd = vec![0.0; traj.len() / dim];
    let coverage = chamfer_terms(traj, demo, dim, &mut fwd);
    fwd.iter().sum::<f64>() / fwd.len() as f64 + coverage
}

/// The per-step Chamfer costs of §11.1 against the closest demo d* = argmin_d CD(τ, d).
///
/// `costs[t] = (1/|τ|) min_{s′∈d*} ‖φ(s_t) − φ(s′)‖²`, and the coverage term of d* is added to
/// the last step, so `Σ_t costs[t] = CD(τ, d*)` (up to rounding of the two summation orders).
/// `costs` has length T; `demos` must be non-empty and hold no empty demo. Computes the demo
/// norms and buffers per call: batches use [`DemoStates::chamfer_costs`].
pub fn chamfer_costs(traj: &[f64], demos: &[&[f64]], dim: usize, costs: &mut [f64]) -> Closest {
    DemoStates::new(demos, dim).chamfer_costs(traj, costs, &mut Scratch::new())
}

/// The nearest-neighbour variant of §11.1: the forward term only, against the union of all
/// demo states, `costs[t] = (1/|τ|) min_{s′∈∪d} ‖φ(s_t) − φ(s′)‖²`.
///
/// The 1/|τ| factor is kept (the spec leaves it open) so that the per-step scale matches
/// Chamfer's and β0 means the same for both. Returns `Σ_t costs[t]`.
/// `demo_states` is all demo states stacked (M × dim), non-empty. Computes the demo norms and
/// buffers per call: batches use [`DemoStates::nearest_costs`].
pub fn nearest_costs(traj: &[f64], demo_states: &[f64], dim: usize, costs: &mut [f64]) -> f64 {
    assert!(!demo_states.is_empty(), "no demonstration states");
    DemoStates::new(&[demo_states], dim).nearest_costs(traj, costs, &mut Scratch::new())
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64;

    /// The straightforward double loops of [`sq_dist`] (the implementation before the GEMM
    /// form), to check the GEMM form against.
    pub(crate) mod reference {
        use super::super::{sq_dist, Closest};

        /// (forward minima, coverage) of CD(τ, d).
        pub fn chamfer_terms(traj: &[f64], demo: &[f64], dim: usize) -> (Vec<f64>, f64) {
            let mut fwd = vec![f64::INFINITY; traj.len() / dim];
            let mut coverage = 0.0;
            for sd in demo.chunks_exact(dim) {
                let mut col = f64::INFINITY;
                for (st, f) in traj.chunks_exact(dim).zip(fwd.iter_mut()) {
                    let d = sq_dist(st, sd);
                    *f = f.min(d);
                    col = col.min(d);
                }
                coverage += col;
            }
            (fwd, coverage / (demo.len() / dim) as f64)
        }

        pub fn chamfer_costs(traj: &[f64], demos: &[&[f64]], dim: usize) -> (Vec<f64>, Closest) {
            let t_len = traj.len() / dim;
            let mut best = (
                Vec::new(),
                Closest {
                    demo: 0,
                    distance: f64::INFINITY,
                },
            );
            let mut best_cov = 0.0;
            for (i, d) in demos.iter().enumerate() {
                let (fwd, cov) = chamfer_terms(traj, d, dim);
                let cd = fwd.iter().sum::<f64>() / t_len as f64 + cov;
                if cd < best.1.distance || i == 0 {
                    best = (
                        fwd,
                        Closest {
                            demo: i,
                            distance: cd,
                        },
                    );
                    best_cov = cov;
                }
            }
            best.0.iter_mut().for_each(|c| *c /= t_len as f64);
            best.0[t_len - 1] += best_cov;
            best
        }

        pub fn nearest_costs(traj: &[f64], demo_states: &[f64], dim: usize) -> Vec<f64> {
            let t_len = traj.len() / dim;
            traj.chunks_exact(dim)
                .map(|st| {
                    demo_states
                        .chunks_exact(dim)
                        .map(|sd| sq_dist(st, sd))
                        .fold(f64::INFINITY, f64::min)
                        / t_len as f64
                })
                .collect()
        }
    }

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
    /// CD = 23/6. (Small integers: the GEMM form is exact here too.)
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

    /// Standard-normal-ish rows (sum of 12 uniforms − 6) around `mean`.
    pub(crate) fn gaussian(rng: &mut Pcg64, rows: usize, dim: usize, mean: f64) -> Vec<f64> {
        (0..rows * dim)
            .map(|_| mean + (0..12).map(|_| rng.random::<f64>()).sum::<f64>() - 6.0)
            .collect()
    }

    pub(crate) fn rel_close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol * a.abs().max(b.abs()).max(1e-300)
    }

    /// The GEMM form against the double loops, on door-like shapes: T = 50, 3 demos of 40–70
    /// states, dim 39 (a block boundary is crossed with a long fourth demo).
    #[test]
    fn gemm_form_matches_double_loops() {
        let mut rng = Pcg64::seed_from_u64(5);
        let dim = 39;
        let demos: Vec<Vec<f64>> = [40, 55, 70, BLOCK + 37]
            .iter()
            .enumerate()
            .map(|(i, &n)| gaussian(&mut rng, n, dim, 0.1 * i as f64))
            .collect();
        let stacked: Vec<f64> = demos.concat();
        for (trial, n_demos) in [(0, 3), (1, 3), (2, 4)] {
            let refs: Vec<&[f64]> = demos[..n_demos].iter().map(|d| d.as_slice()).collect();
            let tau = gaussian(&mut rng, 50, dim, 0.2 * trial as f64);
            let mut c = vec![0.0; 50];
            let best = chamfer_costs(&tau, &refs, dim, &mut c);
            let (c_ref, best_ref) = reference::chamfer_costs(&tau, &refs, dim);
            assert_eq!(best.demo, best_ref.demo);
            assert!(rel_close(best.distance, best_ref.distance, 1e-9));
            for (a, b) in c.iter().zip(&c_ref) {
                assert!(rel_close(*a, *b, 1e-9), "chamfer {a} vs {b}");
            }
            for d in &refs {
                let mut fwd = vec![0.0; 50];
                let cov = chamfer_terms(&tau, d, dim, &mut fwd);
                let (fwd_ref, cov_ref) = reference::chamfer_terms(&tau, d, dim);
                assert!(rel_close(cov, cov_ref, 1e-9));
                assert!(fwd
                    .iter()
                    .zip(&fwd_ref)
                    .all(|(a, b)| rel_close(*a, *b, 1e-9)));
            }

            let all = &stacked[..refs.iter().map(|d| d.len()).sum::<usize>()];
            let total = nearest_costs(&tau, all, dim, &mut c);
            let c_ref = reference::nearest_costs(&tau, all, dim);
            for (a, b) in c.iter().zip(&c_ref) {
                assert!(rel_close(*a, *b, 1e-9), "nearest {a} vs {b}");
            }
            assert!(rel_close(total, c_ref.iter().sum(), 1e-9));
            // Per-demo blocks give the same minima as the stacked states.
            let mut c2 = vec![0.0; 50];
            DemoStates::new(&refs, dim).nearest_costs(&tau, &mut c2, &mut Scratch::new());
            assert!(c.iter().zip(&c2).all(|(a, b)| rel_close(*a, *b, 1e-12)));
        }
    }

    /// Products with a dimension ≤ 5 (plain loops) and just above (GEMM) agree with the double
    /// loops too.
    #[test]
    fn small_shapes_match_double_loops() {
        let mut rng = Pcg64::seed_from_u64(6);
        for (t_len, d_len, dim) in [
            (3, 4, 1),
            (5, 9, 2),
            (6, 6, 6),
            (7, 12, 5),
            (9, 5, 8),
            (6, 7, 6),
        ] {
            let demo = gaussian(&mut rng, d_len, dim, 0.0);
            let tau = gaussian(&mut rng, t_len, dim, 0.3);
            let mut c = vec![0.0; t_len];
            let best = chamfer_costs(&tau, &[&demo], dim, &mut c);
            let (c_ref, best_ref) = reference::chamfer_costs(&tau, &[&demo], dim);
            assert!(rel_close(best.distance, best_ref.distance, 1e-12));
            assert!(
                c.iter().zip(&c_ref).all(|(a, b)| rel_close(*a, *b, 1e-12)),
                "{t_len} {d_len} {dim}"
            );
            nearest_costs(&tau, &demo, dim, &mut c);
            let c_ref = reference::nearest_costs(&tau, &demo, dim);
            assert!(
                c.iter().zip(&c_ref).all(|(a, b)| rel_close(*a, *b, 1e-12)),
                "{t_len} {d_len} {dim}"
            );
        }
    }

    /// Identical states cancel to (almost) 0 in the GEMM form; the clamp keeps it ≥ 0.
    #[test]
    fn distances_are_clamped_at_zero() {
        let mut rng = Pcg64::seed_from_u64(9);
        let dim = 39;
        let demo = gaussian(&mut rng, 20, dim, 30.0);
        let tau: Vec<f64> = demo[5 * dim..15 * dim].to_vec();
        let mut fwd = vec![0.0; 10];
        chamfer_terms(&tau, &demo, dim, &mut fwd);
        assert!(fwd.iter().all(|&f| (0.0..1e-9).contains(&f)), "{fwd:?}");
        let mut block = Vec::new();
        let (mut xn, mut yn) = (Vec::new(), Vec::new());
        sq_norms(&tau, dim, &mut xn);
        sq_norms(&demo, dim, &mut yn);
        // Unclamped, the diagonal of identical states cancels to ±O(ε·‖x‖²), some of it < 0.
        let mut raw = vec![0.0; 10 * 20];
        neg2_cross(&tau, &demo, dim, &mut raw);
        let diag: Vec<f64> = (0..10)
            .map(|t| (xn[t] + yn[t + 5]) + raw[t * 20 + t + 5])
            .collect();
        assert!(diag.iter().any(|&d| d < 0.0), "{diag:?}");
        sq_dist_block(&tau, &xn, &demo, &yn, dim, &mut block);
        assert!(block.iter().all(|&d| d >= 0.0));
    }
}
