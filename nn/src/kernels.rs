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

/// Generates `fn name(args)` that runs the body compiled with `avx2,fma` when the CPU has both,
/// otherwise compiled for the baseline target. Inside the body `FMA` is a const bool telling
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
                #[target_feature(enable = "avx2,fma")]
                #[allow(clippy::too_many_arguments)]
                unsafe fn fast($($arg: $ty),*) { imp::<true>($($arg),*) }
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

/// `C (m×n) += A (m×k) · Wᵀ` where `W` is (n×k). Used by the layer forward pass and the JVP.
/// `wt_scratch` holds Wᵀ for the loop path.
#[allow(clippy::too_many_arguments)]
pub(crate) fn mm_abt_acc(
    path: MatmulPath,
    m: usize,
    k: usize,
    n: usize,
    a: &[f64],
    w: &[f64],
    c: &mut [f64],
    wt_scratch: &mut Vec<f64>,
) {
    debug_assert_eq!(a.len(), m * k);
    debug_assert_eq!(w.len(), n * k);
    debug_assert_eq!(c.len(), m * n);
    if m == 0 || n == 0 || k == 0 {
        return;
    }
    let use_gemm = match path {
        MatmulPath::Gemm => true,
        MatmulPath::Loops => false,
        // Measured (mlp module docs): gemm wins except for tiny products and single outputs.
        MatmulPath::Auto => m > 8 && n > 5 && k > 5,
    };
    if use_gemm && m > 5 && n > 5 && k > 5 {
        // A: rs = k, cs = 1. Wᵀ (k×n): element (p, j) = w[j*k + p] → rs = 1, cs = k.
        gemm(m, k, n, a, (k, 1), w, (1, k), c, (n, 1));
    } else if n == 1 {
        dot_rows_acc(a, w, c);
    } else {
        wt_scratch.clear();
        wt_scratch.resize(k * n, 0.0);
        for j in 0..n {
            for p in 0..k {
                wt_scratch[p * n + j] = w[j * k + p];
            }
        }
        abt_loops(m, k, n, a, wt_scratch, c);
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
) {
    debug_assert_eq!(d.len(), m * n);
    debug_assert_eq!(h.len(), m * k);
    debug_assert_eq!(g.len(), n * k);
    if m == 0 || n == 0 || k == 0 {
        return;
    }
    let use_gemm = match path {
        MatmulPath::Gemm => true,
        MatmulPath::Loops => false,
        MatmulPath::Auto => m > 8 && n > 5 && k > 5,
    };
    if use_gemm && m > 5 && n > 5 && k > 5 {
        // Dᵀ (n×m): element (j, i) = d[i*n + j] → rs = 1, cs = n.
        gemm(n, m, k, d, (1, n), h, (k, 1), g, (k, 1));
    } else {
        atb_loops(m, n, k, d, h, g);
    }
}

/// `O (m×k) = D (m×n) · W (n×k)`. Input gradient of a layer.
pub(crate) fn mm_ab(
    path: MatmulPath,
    m: usize,
    n: usize,
    k: usize,
    d: &[f64],
    w: &[f64],
    o: &mut [f64],
) {
    debug_assert_eq!(d.len(), m * n);
    debug_assert_eq!(w.len(), n * k);
    debug_assert_eq!(o.len(), m * k);
    o.fill(0.0);
    if m == 0 || n == 0 || k == 0 {
        return;
    }
    let use_gemm = match path {
        MatmulPath::Gemm => true,
        MatmulPath::Loops => false,
        MatmulPath::Auto => m > 8 && n > 5 && k > 5,
    };
    if use_gemm && m > 5 && n > 5 && k > 5 {
        gemm(m, n, k, d, (n, 1), w, (k, 1), o, (k, 1));
    } else {
        ab_loops_acc(m, n, k, d, w, o);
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

dispatch! {
    /// `c[i] += a_i · w` for a single output column (w has length k).
    fn dot_rows_acc(a: &[f64], w: &[f64], c: &mut [f64]) {
        let k = w.len();
        for (ci, row) in c.iter_mut().zip(a.chunks_exact(k)) {
            let mut s = [0.0f64; 4];
            let mut chunks = row.chunks_exact(4).zip(w.chunks_exact(4));
            for (x, y) in &mut chunks {
                for q in 0..4 {
                    s[q] = fmadd::<FMA>(x[q], y[q], s[q]);
                }
            }
            let tail = k - k % 4;
            let mut t = (s[0] + s[1]) + (s[2] + s[3]);
            for p in tail..k {
                t = fmadd::<FMA>(row[p], w[p], t);
            }
            *ci += t;
        }
    }
}

dispatch! {
    /// `C += A · WT` with WT (k×n) row-major: row axpys, two rows of A at a time.
    fn abt_loops(m: usize, k: usize, n: usize, a: &[f64], wt: &[f64], c: &mut [f64]) {
        let mut i = 0;
        while i + 2 <= m {
            let (c0, c1) = c[i * n..(i + 2) * n].split_at_mut(n);
            let a0 = &a[i * k..(i + 1) * k];
            let a1 = &a[(i + 1) * k..(i + 2) * k];
            for p in 0..k {
                let (x0, x1) = (a0[p], a1[p]);
                let wrow = &wt[p * n..(p + 1) * n];
                for ((y0, y1), &wv) in c0.iter_mut().zip(c1.iter_mut()).zip(wrow) {
                    *y0 = fmadd::<FMA>(x0, wv, *y0);
                    *y1 = fmadd::<FMA>(x1, wv, *y1);
                }
            }
            i += 2;
        }
        if i < m {
            let c0 = &mut c[i * n..(i + 1) * n];
            let a0 = &a[i * k..(i + 1) * k];
            for p in 0..k {
                let x0 = a0[p];
                for (y0, &wv) in c0.iter_mut().zip(&wt[p * n..(p + 1) * n]) {
                    *y0 = fmadd::<FMA>(x0, wv, *y0);
                }
            }
        }
    }
}

dispatch! {
    /// `G (n×k) += Σ_i D[i,:]ᵀ H[i,:]`, skipping zero entries of D (ReLU sparsity).
    fn atb_loops(m: usize, n: usize, k: usize, d: &[f64], h: &[f64], g: &mut [f64]) {
        for i in 0..m {
            let hrow = &h[i * k..(i + 1) * k];
            let drow = &d[i * n..(i + 1) * n];
            for (j, &dij) in drow.iter().enumerate() {
                if dij == 0.0 {
                    continue;
                }
                for (gv, &hv) in g[j * k..(j + 1) * k].iter_mut().zip(hrow) {
                    *gv = fmadd::<FMA>(dij, hv, *gv);
                }
            }
        }
    }
}

dispatch! {
    /// `O (m×k) += D (m×n) · W (n×k)`, skipping zero entries of D.
    fn ab_loops_acc(m: usize, n: usize, k: usize, d: &[f64], w: &[f64], o: &mut [f64]) {
        for i in 0..m {
            let orow = &mut o[i * k..(i + 1) * k];
            let drow = &d[i * n..(i + 1) * n];
            for (j, &dij) in drow.iter().enumerate() {
                if dij == 0.0 {
                    continue;
                }
                for (ov, &wv) in orow.iter_mut().zip(&w[j * k..(j + 1) * k]) {
                    *ov = fmadd::<FMA>(dij, wv, *ov);
                }
            }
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
        let (m, k, n) = (13, 9, 7);
        let a: Vec<f64> = (0..m * k).map(|i| ((i * 7 % 11) as f64 - 5.0) / 3.0).collect();
        let w: Vec<f64> = (0..n * k).map(|i| ((i * 5 % 13) as f64 - 6.0) / 4.0).collect();
        let want = naive_abt(m, k, n, &a, &w);
        for path in [MatmulPath::Gemm, MatmulPath::Loops, MatmulPath::Auto] {
            let mut c = vec![0.0; m * n];
            mm_abt_acc(path, m, k, n, &a, &w, &mut c, &mut Vec::new());
            for (x, y) in c.iter().zip(&want) {
                assert!((x - y).abs() < 1e-12, "{path:?}");
            }
            // Dᵀ H with D = A (m×k as m×n'), H = C (m×n)
            let mut g = vec![0.0; k * n];
            mm_atb_acc(path, m, k, n, &a, &c, &mut g);
            for j in 0..k {
                for q in 0..n {
                    let e: f64 = (0..m).map(|i| a[i * k + j] * c[i * n + q]).sum();
                    assert!((g[j * n + q] - e).abs() < 1e-10, "{path:?}");
                }
            }
            // C (m×n) · Wn (n×k)
            let mut o = vec![1.0; m * k];
            mm_ab(path, m, n, k, &c, &w, &mut o);
            for i in 0..m {
                for q in 0..k {
                    let e: f64 = (0..n).map(|j| c[i * n + j] * w[j * k + q]).sum();
                    assert!((o[i * k + q] - e).abs() < 1e-10, "{path:?}");
                }
            }
        }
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
