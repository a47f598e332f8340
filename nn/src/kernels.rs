//! Low-level row-major f64 kernels shared by [`crate::mlp`] and [`crate::policy`].
//!
//! Two matrix-multiply paths exist (see the measurements in [`crate::mlp`]):
//! * `Gemm`: nalgebra strided views and `Matrix::gemm`, which hands dynamic-size f64 products
//!   with all dims > 5 to `matrixmultiply::dgemm` (packed, register-blocked, runtime-detected
//!   AVX2/FMA/AVX-512 micro-kernel; single-threaded since the `threading` feature is off).
//!   matrixmultiply allocates its packing buffer inside every call; that is outside our control.
//! * `Loops`: plain axpy-ordered loops (contiguous inner loop, no reductions, so they
//!   auto-vectorise), compiled twice: baseline x86-64 and `avx2,fma`, chosen at run time.
//!
//! The elementwise `tanh` is a branch-free rational/exponential approximation (max error
//! ≈ 2 ulp against `f64::tanh` over [−30, 30]) that vectorises; libm's `tanh` costs about
//! 18 ns per call here, which made activations the biggest cost of a 40 000-sample pass.

use nalgebra::{Dyn, MatrixView, MatrixViewMut};

/// Which matrix-multiply implementation a network uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum MatmulPath {
    /// Per-operation choice from the measurements documented in [`crate::mlp`].
    #[default]
    Auto,
    /// nalgebra `gemm` (matrixmultiply) for every product.
    Gemm,
    /// Plain loops for every product.
    Loops,
}

/// Generates `fn name(args)` that runs the body compiled with `avx512f` or `avx2,fma` when the CPU
/// has them, otherwise compiled for the baseline target. Inside the body `FMA` is a const bool telling
/// whether fused multiply-add is available (use [`fmadd`]).
macro_rules! dispatch {
    ($(#[$m:meta])* $vis:vis fn $name:ident($($arg:ident : $ty:ty),* $(,)?) $body:block) => {
        $(#[$m])*
        #[allow(clippy::too_many_arguments)]
        $vis fn $name($($arg: $ty),*) {
            #[inline(always)]
            #[allow(clippy::too_many_arguments)]
            fn imp<const FMA: bool>($($arg: $ty),*) $body
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f,avx2,fma")]
                #[allow(clippy::too_many_arguments)]
                unsafe fn wide($($arg: $ty),*) { imp::<true>($($arg),*) }
                #[target_feature(enable = "avx2,fma")]
                #[allow(clippy::too_many_arguments)]
                unsafe fn fast($($arg: $ty),*) { imp::<true>($($arg),*) }
                if has_avx512() {
                    // SAFETY: the CPU supports the features `wide` was compiled for.
                    return unsafe { wide($($arg),*) };
                }
                if has_avx2_fma() {
                    // SAFETY: the CPU supports the features `fast` was compiled for.
                    return unsafe { fast($($arg),*) };
                }
            }
            imp::<false>($($arg),*)
        }
    };
}

#[inline]
fn has_avx512() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx512f") && has_avx2_fma()
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

#[inline]
fn has_avx2_fma() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// `a*b + c`, fused when the surrounding code was compiled with FMA.
#[inline(always)]
fn fmadd<const FMA: bool>(a: f64, b: f64, c: f64) -> f64 {
    if FMA {
        a.mul_add(b, c)
    } else {
        a * b + c
    }
}

// ---------------------------------------------------------------------------------------------
// tanh

#[inline(always)]
fn tanh_generic<const FMA: bool>(x: f64) -> f64 {
    // |x| < 0.625: x + x·z·P(z)/Q(z), z = x² (Cephes' minimax rational for tanh).
    const P0: f64 = -9.643_991_794_250_523E-1;
    const P1: f64 = -9.928_772_310_019_185E1;
    const P2: f64 = -1.614_687_684_417_084_5E3;
    const Q0: f64 = 1.128_116_784_916_329_3E2;
    const Q1: f64 = 2.235_488_390_601_004_5E3;
    const Q2: f64 = 4.844_063_053_251_255E3;
    let a = x.abs();
    let z = x * x;
    let p = fmadd::<FMA>(fmadd::<FMA>(P0, z, P1), z, P2);
    let q = fmadd::<FMA>(fmadd::<FMA>(z + Q0, z, Q1), z, Q2);
    let small_num = fmadd::<FMA>(x, q, x * z * p);
    // |x| ≥ 0.625: (e − 1)/(e + 1) with e = exp(2|x|), 2|x| capped at 44 (tanh = 1 in f64).
    let t2 = 2.0 * a;
    let t = if t2 > 44.0 { 44.0 } else { t2 }; // keeps NaN
    const LOG2E: f64 = std::f64::consts::LOG2_E;
    const MAGIC: f64 = 6_755_399_441_055_744.0; // 1.5·2^52: round-to-integer trick
    let kf = fmadd::<FMA>(t, LOG2E, MAGIC);
    let ki = (kf.to_bits() as i64).wrapping_sub(MAGIC.to_bits() as i64);
    let k = kf - MAGIC;
    const LN2_HI: f64 = 6.931_471_803_691_238E-1;
    const LN2_LO: f64 = 1.908_214_929_270_587_7E-10;
    let r = fmadd::<FMA>(-k, LN2_LO, fmadd::<FMA>(-k, LN2_HI, t));
    // exp(r), |r| ≤ ln2/2: Taylor series to degree 13 (truncation < 1e-17 relative).
    let mut e = 1.0 / 6_227_020_800.0;
    e = fmadd::<FMA>(e, r, 1.0 / 479_001_600.0);
    e = fmadd::<FMA>(e, r, 1.0 / 39_916_800.0);
    e = fmadd::<FMA>(e, r, 1.0 / 3_628_800.0);
    e = fmadd::<FMA>(e, r, 1.0 / 362_880.0);
    e = fmadd::<FMA>(e, r, 1.0 / 40_320.0);
    e = fmadd::<FMA>(e, r, 1.0 / 5_040.0);
    e = fmadd::<FMA>(e, r, 1.0 / 720.0);
    e = fmadd::<FMA>(e, r, 1.0 / 120.0);
    e = fmadd::<FMA>(e, r, 1.0 / 24.0);
    e = fmadd::<FMA>(e, r, 1.0 / 6.0);
    e = fmadd::<FMA>(e, r, 0.5);
    e = fmadd::<FMA>(e, r, 1.0);
    e = fmadd::<FMA>(e, r, 1.0);
    let scale = f64::from_bits((ki.wrapping_add(1023) << 52) as u64);
    let ex = e * scale;
    let is_small = a < 0.625;
    let num = if is_small { small_num } else { ex - 1.0 };
    let den = if is_small { q } else { ex + 1.0 };
    (num / den).copysign(x)
}

/// Scalar tanh with the same numerics as [`tanh_inplace`] (baseline, non-FMA build).
#[inline]
pub fn tanh(x: f64) -> f64 {
    tanh_generic::<false>(x)
}

dispatch! {
    /// `x ← tanh(x)` elementwise.
    pub(crate) fn tanh_inplace(xs: &mut [f64]) {
        for x in xs.iter_mut() {
            *x = tanh_generic::<FMA>(*x);
        }
    }
}

dispatch! {
    /// `x ← max(x, 0)` elementwise (NaN stays NaN).
    pub(crate) fn relu_inplace(xs: &mut [f64]) {
        for x in xs.iter_mut() {
            *x = if *x < 0.0 { 0.0 } else { *x };
        }
    }
}

dispatch! {
    /// `d ← d ⊙ (1 − h²)` (tanh derivative from the activation output h).
    pub(crate) fn mul_tanh_deriv(h: &[f64], d: &mut [f64]) {
        debug_assert_eq!(h.len(), d.len());
        for (d, &h) in d.iter_mut().zip(h) {
            *d *= 1.0 - h * h;
        }
    }
}

dispatch! {
    /// `d ← d ⊙ [h > 0]` (ReLU derivative from the activation output h).
    pub(crate) fn mul_relu_deriv(h: &[f64], d: &mut [f64]) {
        debug_assert_eq!(h.len(), d.len());
        for (d, &h) in d.iter_mut().zip(h) {
            *d = if h > 0.0 { *d } else { 0.0 };
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Products. All matrices are row-major and densely packed.

fn use_loops(path: MatmulPath, m: usize, k: usize, n: usize) -> bool {
    match path {
        MatmulPath::Gemm => !(m > 5 && k > 5 && n > 5), // nalgebra's own threshold
        MatmulPath::Loops => true,
        // Measured (mlp module docs): the blocked loops beat matrixmultiply on every product
        // of the policy and value shapes when AVX-512 is available; without it matrixmultiply
        // (whose AVX2 kernel is better tuned than ours) is used for all but tiny products.
        MatmulPath::Auto => has_avx512() || !(m > 5 && k > 5 && n > 5),
    }
}

/// Row stride for padded copies: a multiple of 8 (whole vectors), avoiding multiples of 64
/// doubles (512 B), whose cache-set aliasing made 128-wide products ≈ 20 % slower.
fn pad_stride(n: usize) -> usize {
    let s = n.div_ceil(LANES) * LANES;
    if s % 64 == 0 {
        s + LANES
    } else {
        s
    }
}

/// `C (m×n) += A (m×k) · Wᵀ` where `W` is (n×k). Layer forward pass and JVP.
#[allow(clippy::too_many_arguments)]
pub(crate) fn mm_abt_acc(
    path: MatmulPath,
    m: usize,
    k: usize,
    n: usize,
    a: &[f64],
    w: &[f64],
    c: &mut [f64],
    scratch: &mut Vec<f64>,
) {
    assert_eq!(a.len(), m * k);
    assert_eq!(w.len(), n * k);
    assert_eq!(c.len(), m * n);
    if m == 0 || n == 0 || k == 0 {
        return;
    }
    if !use_loops(path, m, k, n) {
        // A: rs = k, cs = 1. Wᵀ (k×n): element (p, j) = w[j*k + p] → rs = 1, cs = k.
        gemm(m, k, n, a, (k, 1), w, (1, k), c, (n, 1));
    } else if n == 1 {
        dot_rows_acc(a, w, c);
    } else {
        // B = Wᵀ, padded rows
        let ps = pad_stride(n);
        scratch.clear();
        scratch.resize(k * ps, 0.0);
        for j in 0..n {
            for p in 0..k {
                scratch[p * ps + j] = w[j * k + p];
            }
        }
        blocked(m, k, n, a, (k, 1), scratch, ps, c, n, true);
    }
}

/// `G (n×k) += Dᵀ · H` with `D` (m×n), `H` (m×k). Weight gradient of a layer.
#[allow(clippy::too_many_arguments)]
pub(crate) fn mm_atb_acc(
    path: MatmulPath,
    m: usize,
    n: usize,
    k: usize,
    d: &[f64],
    h: &[f64],
    g: &mut [f64],
    scratch: &mut Vec<f64>,
) {
    assert_eq!(d.len(), m * n);
    assert_eq!(h.len(), m * k);
    assert_eq!(g.len(), n * k);
    if m == 0 || n == 0 || k == 0 {
        return;
    }
    if !use_loops(path, n, m, k) {
        // Dᵀ (n×m): element (j, i) = d[i*n + j] → rs = 1, cs = n.
        gemm(n, m, k, d, (1, n), h, (k, 1), g, (k, 1));
    } else if k % LANES == 0 {
        blocked(n, m, k, d, (1, n), h, k, g, k, true);
    } else {
        let ps = pad_stride(k);
        scratch.clear();
        scratch.resize(m * ps, 0.0);
        for (dst, src) in scratch.chunks_exact_mut(ps).zip(h.chunks_exact(k)) {
            dst[..k].copy_from_slice(src);
        }
        blocked(n, m, k, d, (1, n), scratch, ps, g, k, true);
    }
}

/// `O (m×k) = D (m×n) · W (n×k)`. Input gradient of a layer.
#[allow(clippy::too_many_arguments)]
pub(crate) fn mm_ab(
    path: MatmulPath,
    m: usize,
    n: usize,
    k: usize,
    d: &[f64],
    w: &[f64],
    o: &mut [f64],
    scratch: &mut Vec<f64>,
) {
    assert_eq!(d.len(), m * n);
    assert_eq!(w.len(), n * k);
    assert_eq!(o.len(), m * k);
    if m == 0 || n == 0 || k == 0 {
        o.fill(0.0);
        return;
    }
    if !use_loops(path, m, n, k) {
        o.fill(0.0);
        gemm(m, n, k, d, (n, 1), w, (k, 1), o, (k, 1));
    } else if k % LANES == 0 {
        blocked(m, n, k, d, (n, 1), w, k, o, k, false);
    } else {
        let ps = pad_stride(k);
        scratch.clear();
        scratch.resize(n * ps, 0.0);
        for (dst, src) in scratch.chunks_exact_mut(ps).zip(w.chunks_exact(k)) {
            dst[..k].copy_from_slice(src);
        }
        blocked(m, n, k, d, (n, 1), scratch, ps, o, k, false);
    }
}

/// `C (m×n) += A (m×k) · B (k×n)` through nalgebra → matrixmultiply, with explicit strides.
#[allow(clippy::too_many_arguments)]
fn gemm(
    m: usize,
    k: usize,
    n: usize,
    a: &[f64],
    (rsa, csa): (usize, usize),
    b: &[f64],
    (rsb, csb): (usize, usize),
    c: &mut [f64],
    (rsc, csc): (usize, usize),
) {
    let av = MatrixView::<f64, Dyn, Dyn, Dyn, Dyn>::from_slice_with_strides(a, m, k, rsa, csa);
    let bv = MatrixView::<f64, Dyn, Dyn, Dyn, Dyn>::from_slice_with_strides(b, k, n, rsb, csb);
    let mut cv =
        MatrixViewMut::<f64, Dyn, Dyn, Dyn, Dyn>::from_slice_with_strides_mut(c, m, n, rsc, csc);
    cv.gemm(1.0, &av, &bv, 1.0);
}

/// Lanes of one "vector" in the blocked kernel.
const LANES: usize = 8;

/// `C (m×n) (+)= A (m×k) · B (k×n)` without packing: A element (r, p) is `a[r*rsa + p*csa]`;
/// B is row-major with row stride `rsb`, and every row must be readable up to
/// `round_up(n, 8)` columns (the padding values are ignored); C is row-major with stride `rsc`.
/// `accumulate = false` overwrites C.
#[allow(clippy::too_many_arguments)]
fn blocked(
    m: usize,
    k: usize,
    n: usize,
    a: &[f64],
    (rsa, csa): (usize, usize),
    b: &[f64],
    rsb: usize,
    c: &mut [f64],
    rsc: usize,
    accumulate: bool,
) {
    if m == 0 || n == 0 {
        return;
    }
    let n_pad = n.div_ceil(LANES) * LANES;
    // Bounds for the unchecked accesses in `tile`.
    assert!(k > 0 && rsb >= n_pad && rsc >= n);
    assert!(a.len() > (m - 1) * rsa + (k - 1) * csa);
    assert!(b.len() >= (k - 1) * rsb + n_pad);
    assert!(c.len() >= (m - 1) * rsc + n);
    #[cfg(target_arch = "x86_64")]
    {
        if has_avx512() {
            // SAFETY: the CPU supports the features the function was compiled for.
            return unsafe { blocked_avx512(m, k, n, a, (rsa, csa), b, rsb, c, rsc, accumulate) };
        }
        if has_avx2_fma() {
            // SAFETY: as above.
            return unsafe { blocked_avx2(m, k, n, a, (rsa, csa), b, rsb, c, rsc, accumulate) };
        }
    }
    blocked_generic::<2, 1, false>(m, k, n, a, (rsa, csa), b, rsb, c, rsc, accumulate)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx2,fma")]
#[allow(clippy::too_many_arguments)]
unsafe fn blocked_avx512(
    m: usize,
    k: usize,
    n: usize,
    a: &[f64],
    st: (usize, usize),
    b: &[f64],
    rsb: usize,
    c: &mut [f64],
    rsc: usize,
    acc: bool,
) {
    // 4 rows × 32 columns: 16 zmm accumulators.
    blocked_generic::<4, 4, true>(m, k, n, a, st, b, rsb, c, rsc, acc)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
unsafe fn blocked_avx2(
    m: usize,
    k: usize,
    n: usize,
    a: &[f64],
    st: (usize, usize),
    b: &[f64],
    rsb: usize,
    c: &mut [f64],
    rsc: usize,
    acc: bool,
) {
    // 4 rows × 8 columns: 8 ymm accumulators.
    blocked_generic::<4, 1, true>(m, k, n, a, st, b, rsb, c, rsc, acc)
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn blocked_generic<const R: usize, const NV: usize, const FMA: bool>(
    m: usize,
    k: usize,
    n: usize,
    a: &[f64],
    (rsa, csa): (usize, usize),
    b: &[f64],
    rsb: usize,
    c: &mut [f64],
    rsc: usize,
    acc: bool,
) {
    let panel = NV * LANES;
    let mut j = 0;
    while j < n {
        let cols = panel.min(n - j);
        let nv = cols.div_ceil(LANES);
        let mut i = 0;
        while i < m {
            let rows = R.min(m - i);
            // SAFETY (all arms): `blocked` checked that rows i..i+rows of A (k columns), rows
            // 0..k of B (columns j..j+nv·8 ≤ round_up(n, 8)) and rows i..i+rows of C
            // (columns j..j+cols) are in bounds.
            unsafe {
                macro_rules! go {
                    ($r:tt, $i:expr) => {{
                        let (ar, cr) = ($i * rsa, $i * rsc + j);
                        match nv {
                            1 => tile::<$r, 1, FMA>(k, a, ar, rsa, csa, b, j, rsb, c, cr, rsc, cols, acc),
                            2 if NV >= 2 => tile::<$r, 2, FMA>(k, a, ar, rsa, csa, b, j, rsb, c, cr, rsc, cols, acc),
                            3 if NV >= 3 => tile::<$r, 3, FMA>(k, a, ar, rsa, csa, b, j, rsb, c, cr, rsc, cols, acc),
                            _ => tile::<$r, NV, FMA>(k, a, ar, rsa, csa, b, j, rsb, c, cr, rsc, cols, acc),
                        }
                    }};
                }
                if rows == R {
                    go!(R, i);
                } else {
                    for ii in i..i + rows {
                        go!(1, ii);
                    }
                }
            }
            i += rows;
        }
        j += panel;
    }
}

/// One register tile: rows (R) × (V·8) columns of C, over the whole reduction length k.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
unsafe fn tile<const R: usize, const V: usize, const FMA: bool>(
    k: usize,
    a: &[f64],
    a0: usize,
    rsa: usize,
    csa: usize,
    b: &[f64],
    b0: usize,
    rsb: usize,
    c: &mut [f64],
    c0: usize,
    rsc: usize,
    cols: usize,
    accumulate: bool,
) {
    let mut acc = [[[0.0f64; LANES]; V]; R];
    for p in 0..k {
        let bp = b0 + p * rsb;
        let mut bv = [[0.0f64; LANES]; V];
        for (v, bvv) in bv.iter_mut().enumerate() {
            for (l, x) in bvv.iter_mut().enumerate() {
                *x = *b.get_unchecked(bp + v * LANES + l);
            }
        }
        for (r, accr) in acc.iter_mut().enumerate() {
            let ar = *a.get_unchecked(a0 + r * rsa + p * csa);
            for (accv, bvv) in accr.iter_mut().zip(&bv) {
                for (x, &y) in accv.iter_mut().zip(bvv) {
                    *x = fmadd::<FMA>(ar, y, *x);
                }
            }
        }
    }
    for (r, accr) in acc.iter().enumerate() {
        let cr = c0 + r * rsc;
        if cols == V * LANES {
            for (v, accv) in accr.iter().enumerate() {
                for (l, &x) in accv.iter().enumerate() {
                    let dst = c.get_unchecked_mut(cr + v * LANES + l);
                    *dst = if accumulate { *dst + x } else { x };
                }
            }
        } else {
            let mut flat = [[0.0f64; LANES]; V];
            flat.copy_from_slice(accr);
            let flat = flat.as_flattened();
            let dst = c.get_unchecked_mut(cr..cr + cols);
            for (d, &x) in dst.iter_mut().zip(&flat[..cols]) {
                *d = if accumulate { *d + x } else { x };
            }
        }
    }
}

dispatch! {
    /// `c[i] += a_i · w` for a single output column (w has length k).
    fn dot_rows_acc(a: &[f64], w: &[f64], c: &mut [f64]) {
        let k = w.len();
        for (ci, row) in c.iter_mut().zip(a.chunks_exact(k)) {
            let mut s = [0.0f64; 8];
            let mut chunks = row.chunks_exact(8).zip(w.chunks_exact(8));
            for (x, y) in &mut chunks {
                for q in 0..8 {
                    s[q] = fmadd::<FMA>(x[q], y[q], s[q]);
                }
            }
            let tail = k - k % 8;
            let mut t = ((s[0] + s[1]) + (s[2] + s[3])) + ((s[4] + s[5]) + (s[6] + s[7]));
            for p in tail..k {
                t = fmadd::<FMA>(row[p], w[p], t);
            }
            *ci += t;
        }
    }
}

dispatch! {
    /// `acc (n) += Σ_i d[i,:]` for `d` (m×n): bias gradients (column sums).
    pub(crate) fn add_rows(n: usize, d: &[f64], acc: &mut [f64]) {
        for row in d.chunks_exact(n) {
            for (a, &v) in acc.iter_mut().zip(row) {
                *a += v;
            }
        }
    }
}

/// Single-vector layer: `z = W x + b` (W is out×in row-major). Plain loops (the rollout path).
#[inline]
pub(crate) fn matvec_bias(w: &[f64], b: &[f64], x: &[f64], z: &mut [f64]) {
    let k = x.len();
    debug_assert_eq!(w.len(), b.len() * k);
    for ((zj, &bj), wrow) in z.iter_mut().zip(b).zip(w.chunks_exact(k)) {
        let mut s = [0.0f64; 4];
        let mut it = wrow.chunks_exact(4).zip(x.chunks_exact(4));
        for (wv, xv) in &mut it {
            s[0] += wv[0] * xv[0];
            s[1] += wv[1] * xv[1];
            s[2] += wv[2] * xv[2];
            s[3] += wv[3] * xv[3];
        }
        let mut t = (s[0] + s[1]) + (s[2] + s[3]);
        for p in (k - k % 4)..k {
            t += wrow[p] * x[p];
        }
        *zj = t + bj;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_tanh_matches_libm() {
        let mut x = -40.0f64;
        let mut worst = 0.0f64;
        while x < 40.0 {
            let t = x.tanh();
            let mut v = [x];
            tanh_inplace(&mut v);
            for got in [v[0], tanh(x)] {
                let err = (got - t).abs() / t.abs().max(f64::MIN_POSITIVE);
                worst = worst.max(err);
            }
            x += 1.3e-4 * (1.0 + x.abs());
        }
        assert!(worst < 5e-16, "worst relative error {worst:e}");
        let mut special = [0.0, 1e-300, -1e-300, f64::INFINITY, f64::NEG_INFINITY, f64::NAN];
        tanh_inplace(&mut special);
        assert_eq!(&special[..5], &[0.0, 1e-300, -1e-300, 1.0, -1.0]);
        assert!(special[5].is_nan());
    }

    fn naive_abt(m: usize, k: usize, n: usize, a: &[f64], w: &[f64]) -> Vec<f64> {
        let mut c = vec![0.0; m * n];
        for i in 0..m {
            for j in 0..n {
                c[i * n + j] = (0..k).map(|p| a[i * k + p] * w[j * k + p]).sum();
            }
        }
        c
    }

    #[test]
    fn products_agree_across_paths() {
        for (m, k, n) in [(13, 9, 7), (37, 43, 70), (5, 128, 33), (64, 39, 32), (9, 3, 2), (7, 16, 64), (3, 5, 1)] {
            let a: Vec<f64> = (0..m * k).map(|i| ((i * 7 % 11) as f64 - 5.0) / 3.0).collect();
            let w: Vec<f64> = (0..n * k).map(|i| ((i * 5 % 13) as f64 - 6.0) / 4.0).collect();
            let want = naive_abt(m, k, n, &a, &w);
            for path in [MatmulPath::Gemm, MatmulPath::Loops, MatmulPath::Auto] {
                let what = format!("{path:?} m={m} k={k} n={n}");
                let mut c = vec![0.5; m * n];
                mm_abt_acc(path, m, k, n, &a, &w, &mut c, &mut Vec::new());
                for (x, y) in c.iter().zip(&want) {
                    assert!((x - 0.5 - y).abs() < 1e-11, "A·Wᵀ {what}");
                }
                // Aᵀ (k×m) · C (m×n) accumulated onto 1
                let mut g = vec![1.0; k * n];
                mm_atb_acc(path, m, k, n, &a, &c, &mut g, &mut Vec::new());
                for j in 0..k {
                    for q in 0..n {
                        let e: f64 = 1.0 + (0..m).map(|i| a[i * k + j] * c[i * n + q]).sum::<f64>();
                        assert!((g[j * n + q] - e).abs() < 1e-9 * e.abs().max(1.0), "Dᵀ·H {what}");
                    }
                }
                // C (m×n) · Wn (n×k), overwriting
                let mut o = vec![7.0; m * k];
                mm_ab(path, m, n, k, &c, &w, &mut o, &mut Vec::new());
                for i in 0..m {
                    for q in 0..k {
                        let e: f64 = (0..n).map(|j| c[i * n + j] * w[j * k + q]).sum();
                        assert!((o[i * k + q] - e).abs() < 1e-9 * e.abs().max(1.0), "D·W {what}");
                    }
                }
            }
        }
        let (m, k) = (13, 9);
        let a: Vec<f64> = (0..m * k).map(|i| ((i * 7 % 11) as f64 - 5.0) / 3.0).collect();
        let w: Vec<f64> = (0..k).map(|i| ((i * 5 % 13) as f64 - 6.0) / 4.0).collect();
        // single output column
        let w1 = &w[..k];
        let mut c = vec![0.5; m];
        mm_abt_acc(MatmulPath::Auto, m, k, 1, &a, w1, &mut c, &mut Vec::new());
        for i in 0..m {
            let e: f64 = 0.5 + (0..k).map(|p| a[i * k + p] * w1[p]).sum::<f64>();
            assert!((c[i] - e).abs() < 1e-12);
        }
    }
}
