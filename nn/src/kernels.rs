//! Low-level row-major f64 kernels shared by [`crate::mlp`] and [`crate::policy`].
//!
//! Two matrix-multiply paths exist (measurements and the choice are in [`crate::mlp`]):
//! * `Gemm`: nalgebra strided views and `Matrix::gemm`, which hands dynamic-size f64 products
//!   with all dims > 5 to `matrixmultiply::dgemm` (packed, register-blocked, runtime-detected
//!   AVX2/FMA/AVX-512 micro-kernel; single-threaded since the `threading` feature is off).
//!   matrixmultiply allocates its packing buffer inside every call.
//! * `Loops`: [`blocked`], unpacked register tiles (4 rows × 32 columns with AVX-512
//!   intrinsics, or a portable 4 × 8 tile compiled for AVX2/FMA and for baseline x86-64).
//!
//! Elementwise kernels (`dispatch!`) are compiled three times (AVX-512, AVX2+FMA, baseline)
//! and chosen at run time. The `tanh` is a branch-free rational/exponential approximation
//! (max error ≈ 2 ulp against `f64::tanh` over [−40, 40]) that vectorises; libm's `tanh` costs
//! about 18 ns per call here, which made activations the largest cost of a 40 000-sample pass.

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

/// Generates `fn name(args) [-> ret]` whose body is compiled for AVX-512, for AVX2+FMA and for
/// baseline x86-64, and runs the widest variant the CPU has (shared with the learner's
/// state-reward kernels as `soil_nn::simd_dispatch!`). Inside the body `FMA` is a const bool
/// telling whether fused multiply-add is available (use [`fmadd`]); without explicit fused
/// operations every variant computes the same values (Rust does not contract `a·b + c`).
#[macro_export]
macro_rules! simd_dispatch {
    ($(#[$m:meta])* $vis:vis fn $name:ident($($arg:ident : $ty:ty),* $(,)?) $(-> $ret:ty)? $body:block) => {
        $(#[$m])*
        #[allow(clippy::too_many_arguments)]
        $vis fn $name($($arg: $ty),*) $(-> $ret)? {
            #[inline(always)]
            #[allow(clippy::too_many_arguments)]
            fn imp<const FMA: bool>($($arg: $ty),*) $(-> $ret)? $body
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f,avx2,fma")]
                #[allow(clippy::too_many_arguments)]
                unsafe fn wide($($arg: $ty),*) $(-> $ret)? { imp::<true>($($arg),*) }
                #[target_feature(enable = "avx2,fma")]
                #[allow(clippy::too_many_arguments)]
                unsafe fn fast($($arg: $ty),*) $(-> $ret)? { imp::<true>($($arg),*) }
                if $crate::cpu::has_avx512() {
                    // SAFETY: the CPU supports the features `wide` was compiled for.
                    return unsafe { wide($($arg),*) };
                }
                if $crate::cpu::has_avx2_fma() {
                    // SAFETY: the CPU supports the features `fast` was compiled for.
                    return unsafe { fast($($arg),*) };
                }
            }
            imp::<false>($($arg),*)
        }
    };
}

use crate::aligned::AlignedVec;
use crate::cpu::{has_avx2_fma, has_avx512, kernel_path, KernelPath};
use crate::simd_dispatch as dispatch;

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

/// Scalar tanh with the numerics of the batched activation (baseline, non-FMA build; within
/// 1 ulp of the vectorised one).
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
        // of the policy and value shapes when AVX-512 is available; on the other paths
        // matrixmultiply (whose AVX2, SSE2 and NEON kernels are better tuned than our loops:
        // the portable loops train the inverse model 7× slower) is used for all but tiny
        // products, with the micro-kernel it picks itself.
        MatmulPath::Auto => kernel_path() == KernelPath::Avx512 || !(m > 5 && k > 5 && n > 5),
    }
}

/// Row stride for copies of B operands: `n`, unless that is a multiple of 64 doubles (512 B),
/// whose cache-set aliasing made 128-wide products ≈ 20 % slower; then `n + 8`.
pub(crate) fn alias_free_stride(n: usize) -> usize {
    if n.is_multiple_of(64) {
        n + 8
    } else {
        n
    }
}

/// Length of a transposed (k × n) copy of an (n × k) weight, rows at [`alias_free_stride`].
pub(crate) fn transposed_len(n: usize, k: usize) -> usize {
    k * alias_free_stride(n)
}

/// `dst (k × n, row stride alias_free_stride(n)) = wᵀ` for `w` (n × k) row-major (a layer's
/// weight for the loop path, once per forward pass: 3 % of a learner update element by element,
/// hence the AVX-512 8×8 register transpose).
pub(crate) fn transpose_into(w: &[f64], n: usize, k: usize, dst: &mut [f64]) {
    #[cfg(target_arch = "x86_64")]
    if has_avx512() {
        assert_eq!(w.len(), n * k);
        assert!(dst.len() >= k * alias_free_stride(n));
        // SAFETY: the CPU has AVX-512F; the lengths were checked.
        unsafe { avx512::transpose_into(w, n, k, dst) };
        return;
    }
    transpose_into_tiles(w, n, k, dst);
}

dispatch! {
    /// [`transpose_into`] through 8×8 blocks in a local array, edges element by element.
    pub(crate) fn transpose_into_tiles(w: &[f64], n: usize, k: usize, dst: &mut [f64]) {
        const B: usize = 8;
        let ps = alias_free_stride(n);
        assert_eq!(w.len(), n * k);
        assert!(dst.len() >= k * ps);
        let (nf, kf) = (n - n % B, k - k % B);
        for j0 in (0..nf).step_by(B) {
            for p0 in (0..kf).step_by(B) {
                let mut t = [[0.0f64; B]; B];
                for (jj, src) in w[j0 * k..].chunks(k).take(B).enumerate() {
                    let src: &[f64; B] = src[p0..p0 + B].try_into().unwrap();
                    for pp in 0..B {
                        t[pp][jj] = src[pp];
                    }
                }
                for (pp, row) in t.iter().enumerate() {
                    let o = (p0 + pp) * ps + j0;
                    dst[o..o + B].copy_from_slice(row);
                }
            }
        }
        for j in 0..n {
            let (lo, row) = (if j < nf { kf } else { 0 }, &w[j * k..(j + 1) * k]);
            for p in lo..k {
                dst[p * ps + j] = row[p];
            }
        }
    }
}

/// With `bias = Some(b)`: `C (m×n) = A (m×k) · Wᵀ + 1 bᵀ`; with `None`: `C += A · Wᵀ`.
/// `W` is (n×k); `wt` is its transpose from [`transpose_into`] (used by the loop path).
/// Layer forward pass and JVP.
#[allow(clippy::too_many_arguments)]
pub(crate) fn mm_abt(
    path: MatmulPath,
    m: usize,
    k: usize,
    n: usize,
    a: &[f64],
    w: &[f64],
    wt: &[f64],
    bias: Option<&[f64]>,
    c: &mut [f64],
    post: Post<'_>,
) {
    assert_eq!(a.len(), m * k);
    assert_eq!(w.len(), n * k);
    assert_eq!(c.len(), m * n);
    if let Some(b) = bias {
        assert_eq!(b.len(), n);
    }
    if m == 0 || n == 0 {
        return;
    }
    let loops = use_loops(path, m, k, n);
    if k == 0 || !loops || n == 1 {
        if let Some(b) = bias {
            for row in c.chunks_exact_mut(n) {
                row.copy_from_slice(b);
            }
        }
    }
    if k == 0 {
        post.apply(c);
        return;
    }
    if !loops {
        // A: rs = k, cs = 1. Wᵀ (k×n): element (p, j) = w[j*k + p] → rs = 1, cs = k.
        gemm(m, k, n, a, (k, 1), w, (1, k), c, (n, 1));
        post.apply(c);
    } else if n == 1 {
        dot_rows_acc(a, w, c);
        post.apply(c);
    } else {
        let init = match bias {
            Some(b) => Init::Bias(b),
            None => Init::Accumulate,
        };
        blocked(
            m,
            k,
            n,
            a,
            (k, 1),
            wt,
            alias_free_stride(n),
            c,
            n,
            init,
            post,
        );
    }
}

/// `G (n×k) += Dᵀ · H` (or `=` when `accumulate` is false) with `D` (m×n), `H` (m×k).
/// Weight gradient of a layer.
#[allow(clippy::too_many_arguments)]
pub(crate) fn mm_atb(
    path: MatmulPath,
    m: usize,
    n: usize,
    k: usize,
    d: &[f64],
    h: &[f64],
    g: &mut [f64],
    accumulate: bool,
    scratch: &mut AlignedVec,
) {
    assert_eq!(d.len(), m * n);
    assert_eq!(h.len(), m * k);
    assert_eq!(g.len(), n * k);
    if m == 0 || n == 0 || k == 0 {
        if !accumulate {
            g.fill(0.0);
        }
        return;
    }
    let init = if accumulate {
        Init::Accumulate
    } else {
        Init::Overwrite
    };
    if !use_loops(path, n, m, k) {
        if !accumulate {
            g.fill(0.0);
        }
        // Dᵀ (n×m): element (j, i) = d[i*n + j] → rs = 1, cs = n.
        gemm(n, m, k, d, (1, n), h, (k, 1), g, (k, 1));
    } else if alias_free_stride(k) == k {
        blocked(n, m, k, d, (1, n), h, k, g, k, init, Post::None);
    } else {
        let ps = alias_free_stride(k);
        // The padding columns are never read, so a reused buffer needs no zeroing.
        scratch.grow(m * ps);
        for (dst, src) in scratch.chunks_exact_mut(ps).zip(h.chunks_exact(k)) {
            dst[..k].copy_from_slice(src);
        }
        blocked(
            n,
            m,
            k,
            d,
            (1, n),
            &scratch[..m * ps],
            ps,
            g,
            k,
            init,
            Post::None,
        );
    }
}

/// `O (m×k) = (D (m×n) · W (n×k)) ⊙ post`. Input gradient of a layer.
#[allow(clippy::too_many_arguments)]
pub(crate) fn mm_ab(
    path: MatmulPath,
    m: usize,
    n: usize,
    k: usize,
    d: &[f64],
    w: &[f64],
    o: &mut [f64],
    post: Post<'_>,
    scratch: &mut AlignedVec,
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
        post.apply(o);
    } else if alias_free_stride(k) == k {
        blocked(m, n, k, d, (n, 1), w, k, o, k, Init::Overwrite, post);
    } else {
        let ps = alias_free_stride(k);
        // The padding columns are never read, so a reused buffer needs no zeroing.
        scratch.grow(n * ps);
        for (dst, src) in scratch.chunks_exact_mut(ps).zip(w.chunks_exact(k)) {
            dst[..k].copy_from_slice(src);
        }
        blocked(
            m,
            n,
            k,
            d,
            (n, 1),
            &scratch[..n * ps],
            ps,
            o,
            k,
            Init::Overwrite,
            post,
        );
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

/// Lanes of one vector in the blocked kernel.
const LANES: usize = 8;

/// How [`blocked`] combines the product with C.
#[derive(Clone, Copy)]
enum Init<'a> {
    /// C += A·B
    Accumulate,
    /// C = A·B
    Overwrite,
    /// C = A·B + 1 bᵀ (b has n entries)
    Bias(&'a [f64]),
}

/// Elementwise factor applied to a product when it is stored: `C ← C ⊙ act'(h)` with `h` laid
/// out like C (the activation derivative written in terms of the activation output).
#[derive(Clone, Copy)]
pub(crate) enum Post<'a> {
    /// Nothing.
    None,
    /// `⊙ (1 − h²)`.
    Tanh(&'a [f64]),
    /// `⊙ [h > 0]`.
    Relu(&'a [f64]),
}

impl Post<'_> {
    /// The same factor as a separate pass (paths that do not fuse it).
    fn apply(self, c: &mut [f64]) {
        match self {
            Post::None => {}
            Post::Tanh(h) => mul_tanh_deriv(&h[..c.len()], c),
            Post::Relu(h) => mul_relu_deriv(&h[..c.len()], c),
        }
    }
}

/// `C (m×n) ∘= A (m×k) · B (k×n)` without packing ("Loops" path): A element (r, p) is
/// `a[r*rsa + p*csa]`; B and C are row-major with row strides `rsb`, `rsc`; `init` says how
/// C is combined. Register tiles of 4 rows × 32 columns (AVX-512), or a portable 4 × 8 tile.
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
    init: Init<'_>,
    post: Post<'_>,
) {
    if m == 0 || n == 0 {
        return;
    }
    if let Init::Bias(b) = init {
        assert!(b.len() >= n);
    }
    if let Post::Tanh(h) | Post::Relu(h) = post {
        assert!(h.len() >= (m - 1) * rsc + n, "post factor shaped like C");
    }
    // Bounds for the unchecked accesses below.
    assert!(k > 0 && rsb >= n && rsc >= n);
    assert!(a.len() > (m - 1) * rsa + (k - 1) * csa);
    assert!(b.len() >= (k - 1) * rsb + n);
    assert!(c.len() >= (m - 1) * rsc + n);
    #[cfg(target_arch = "x86_64")]
    {
        if has_avx512() {
            // SAFETY: the CPU supports AVX-512F; bounds checked above.
            return unsafe { avx512::blocked(m, k, n, a, (rsa, csa), b, rsb, c, rsc, init, post) };
        }
        if has_avx2_fma() {
            // SAFETY: the CPU supports the features the function was compiled for.
            return unsafe { blocked_avx2(m, k, n, a, (rsa, csa), b, rsb, c, rsc, init, post) };
        }
    }
    blocked_portable::<false>(m, k, n, a, (rsa, csa), b, rsb, c, rsc, init, post)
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
    init: Init<'_>,
    post: Post<'_>,
) {
    blocked_portable::<true>(m, k, n, a, st, b, rsb, c, rsc, init, post)
}

/// Portable blocked kernel: 4 rows × 8 columns per tile, safe indexing.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn blocked_portable<const FMA: bool>(
    m: usize,
    k: usize,
    n: usize,
    a: &[f64],
    (rsa, csa): (usize, usize),
    b: &[f64],
    rsb: usize,
    c: &mut [f64],
    rsc: usize,
    init: Init<'_>,
    post: Post<'_>,
) {
    const R: usize = 4;
    let mut j = 0;
    while j < n {
        let cols = LANES.min(n - j);
        let mut i = 0;
        while i < m {
            let rows = R.min(m - i);
            let mut acc = [[0.0f64; LANES]; R];
            if let Init::Bias(bias) = init {
                for accr in &mut acc {
                    accr[..cols].copy_from_slice(&bias[j..j + cols]);
                }
            }
            for p in 0..k {
                let brow = &b[p * rsb + j..p * rsb + j + cols];
                let mut bv = [0.0f64; LANES];
                bv[..cols].copy_from_slice(brow);
                for (r, accr) in acc.iter_mut().enumerate().take(rows) {
                    let ar = a[(i + r) * rsa + p * csa];
                    for (x, &y) in accr.iter_mut().zip(&bv) {
                        *x = fmadd::<FMA>(ar, y, *x);
                    }
                }
            }
            for (r, accr) in acc.iter().enumerate().take(rows) {
                let dst = &mut c[(i + r) * rsc + j..(i + r) * rsc + j + cols];
                let accumulate = matches!(init, Init::Accumulate);
                for (d, &x) in dst.iter_mut().zip(accr) {
                    *d = if accumulate { *d + x } else { x };
                }
                let o = (i + r) * rsc + j;
                match post {
                    Post::None => {}
                    Post::Tanh(h) => mul_tanh_deriv(&h[o..o + cols], dst),
                    Post::Relu(h) => mul_relu_deriv(&h[o..o + cols], dst),
                }
            }
            i += rows;
        }
        j += LANES;
    }
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use super::{Init, Post, LANES};
    use std::arch::x86_64::{
        __m512d, __mmask8, _mm512_add_pd, _mm512_fmadd_pd, _mm512_mask_cmp_pd_mask,
        _mm512_mask_storeu_pd, _mm512_maskz_loadu_pd, _mm512_maskz_mov_pd, _mm512_mul_pd,
        _mm512_set1_pd, _mm512_setzero_pd, _mm512_sub_pd, _CMP_GT_OQ,
    };

    /// See [`super::blocked`]; the caller checked the bounds and the CPU features.
    #[target_feature(enable = "avx512f,avx2,fma")]
    #[allow(clippy::too_many_arguments)]
    pub(super) unsafe fn blocked(
        m: usize,
        k: usize,
        n: usize,
        a: &[f64],
        (rsa, csa): (usize, usize),
        b: &[f64],
        rsb: usize,
        c: &mut [f64],
        rsc: usize,
        init: Init<'_>,
        post: Post<'_>,
    ) {
        const R: usize = 4;
        const PANEL: usize = 4 * LANES;
        let (ap, bp, cp) = (a.as_ptr(), b.as_ptr(), c.as_mut_ptr());
        let mut j = 0;
        while j < n {
            let cols = PANEL.min(n - j);
            let mut i = 0;
            while i < m {
                let rows = R.min(m - i);
                macro_rules! go {
                    ($r:tt, $i:expr) => {{
                        let (a0, c0) = (ap.add($i * rsa), cp.add($i * rsc + j));
                        let b0 = bp.add(j);
                        let (mode, bias) = match init {
                            Init::Accumulate => (Mode::Accumulate, std::ptr::null()),
                            Init::Overwrite => (Mode::Overwrite, std::ptr::null()),
                            Init::Bias(b) => (Mode::Bias, b.as_ptr().add(j)),
                        };
                        let (pm, ph) = match post {
                            Post::None => (PostMode::None, std::ptr::null()),
                            Post::Tanh(h) => (PostMode::Tanh, h.as_ptr().add($i * rsc + j)),
                            Post::Relu(h) => (PostMode::Relu, h.as_ptr().add($i * rsc + j)),
                        };
                        let st = Store {
                            mode,
                            bias,
                            post: pm,
                            h: ph,
                        };
                        match cols.div_ceil(LANES) {
                            1 => tile::<$r, 1>(k, a0, rsa, csa, b0, rsb, c0, rsc, cols, st),
                            2 => tile::<$r, 2>(k, a0, rsa, csa, b0, rsb, c0, rsc, cols, st),
                            3 => tile::<$r, 3>(k, a0, rsa, csa, b0, rsb, c0, rsc, cols, st),
                            _ => tile::<$r, 4>(k, a0, rsa, csa, b0, rsb, c0, rsc, cols, st),
                        }
                    }};
                }
                // (6-row tiles measured slower: 0.53 s against 0.515 s per learner update)
                if rows == R {
                    go!(R, i);
                } else {
                    for ii in i..i + rows {
                        go!(1, ii);
                    }
                }
                i += rows;
            }
            j += PANEL;
        }
    }

    /// See [`super::transpose_into`]; the caller checked the lengths. Full 8×8 blocks: rows
    /// interleaved in pairs, then quads, then halves (24 shuffles per 64 elements).
    #[target_feature(enable = "avx512f,avx2,fma")]
    pub(super) unsafe fn transpose_into(w: &[f64], n: usize, k: usize, dst: &mut [f64]) {
        use std::arch::x86_64::*;
        const B: usize = 8;
        let ps = super::alias_free_stride(n);
        let (nf, kf) = (n - n % B, k - k % B);
        let (wp, dp) = (w.as_ptr(), dst.as_mut_ptr());
        let (lo4, hi4) = (
            _mm512_setr_epi64(0, 1, 8, 9, 4, 5, 12, 13),
            _mm512_setr_epi64(2, 3, 10, 11, 6, 7, 14, 15),
        );
        let (lo8, hi8) = (
            _mm512_setr_epi64(0, 1, 2, 3, 8, 9, 10, 11),
            _mm512_setr_epi64(4, 5, 6, 7, 12, 13, 14, 15),
        );
        for j0 in (0..nf).step_by(B) {
            for p0 in (0..kf).step_by(B) {
                let a: [__m512d; B] =
                    std::array::from_fn(|r| _mm512_loadu_pd(wp.add((j0 + r) * k + p0)));
                // b: pairs of rows interleaved (even / odd columns)
                let b = [
                    _mm512_unpacklo_pd(a[0], a[1]),
                    _mm512_unpackhi_pd(a[0], a[1]),
                    _mm512_unpacklo_pd(a[2], a[3]),
                    _mm512_unpackhi_pd(a[2], a[3]),
                    _mm512_unpacklo_pd(a[4], a[5]),
                    _mm512_unpackhi_pd(a[4], a[5]),
                    _mm512_unpacklo_pd(a[6], a[7]),
                    _mm512_unpackhi_pd(a[6], a[7]),
                ];
                // c[q]: columns {q', q'+4} of rows 0–3 (q < 4) or 4–7, q' = [0, 2, 1, 3][q % 4]
                let c = [
                    _mm512_permutex2var_pd(b[0], lo4, b[2]),
                    _mm512_permutex2var_pd(b[0], hi4, b[2]),
                    _mm512_permutex2var_pd(b[1], lo4, b[3]),
                    _mm512_permutex2var_pd(b[1], hi4, b[3]),
                    _mm512_permutex2var_pd(b[4], lo4, b[6]),
                    _mm512_permutex2var_pd(b[4], hi4, b[6]),
                    _mm512_permutex2var_pd(b[5], lo4, b[7]),
                    _mm512_permutex2var_pd(b[5], hi4, b[7]),
                ];
                // (column, c index of rows 0–3, low or high half)
                for (col, q, hi) in [
                    (0, 0, false),
                    (4, 0, true),
                    (2, 1, false),
                    (6, 1, true),
                    (1, 2, false),
                    (5, 2, true),
                    (3, 3, false),
                    (7, 3, true),
                ] {
                    let v = _mm512_permutex2var_pd(c[q], if hi { hi8 } else { lo8 }, c[q + 4]);
                    _mm512_storeu_pd(dp.add((p0 + col) * ps + j0), v);
                }
            }
        }
        for j in 0..n {
            let (lo, row) = (if j < nf { kf } else { 0 }, &w[j * k..(j + 1) * k]);
            for p in lo..k {
                dst[p * ps + j] = row[p];
            }
        }
    }

    /// See [`super::adam_update`]; `grad`, `m`, `v` are at least as long as `params`.
    #[target_feature(enable = "avx512f,avx2,fma")]
    pub(super) unsafe fn adam_update(
        params: &mut [f64],
        grad: &[f64],
        m: &mut [f64],
        v: &mut [f64],
        hyper: [f64; 6],
    ) {
        use std::arch::x86_64::*;
        let [b1, b2, wd, eps, step, inv_bc2_sqrt] = hyper;
        let n = params.len();
        let (vb1, vb2, vwd, veps, vstep, vc) = (
            _mm512_set1_pd(b1),
            _mm512_set1_pd(b2),
            _mm512_set1_pd(wd),
            _mm512_set1_pd(eps),
            _mm512_set1_pd(step),
            _mm512_set1_pd(inv_bc2_sqrt),
        );
        let (vb1c, vb2c) = (_mm512_set1_pd(1.0 - b1), _mm512_set1_pd(1.0 - b2));
        let (one, half, three_halves) = (
            _mm512_set1_pd(1.0),
            _mm512_set1_pd(0.5),
            _mm512_set1_pd(1.5),
        );
        let tiny = _mm512_set1_pd(f64::MIN_POSITIVE);
        let (pp, gp, mp, vp) = (
            params.as_mut_ptr(),
            grad.as_ptr(),
            m.as_mut_ptr(),
            v.as_mut_ptr(),
        );
        let mut i = 0;
        while i < n {
            let k: __mmask8 = if n - i >= LANES {
                0xFF
            } else {
                ((1u32 << (n - i)) - 1) as __mmask8
            };
            let p = _mm512_maskz_loadu_pd(k, pp.add(i));
            let g = _mm512_add_pd(_mm512_maskz_loadu_pd(k, gp.add(i)), _mm512_mul_pd(vwd, p));
            let mi = _mm512_add_pd(
                _mm512_mul_pd(vb1, _mm512_maskz_loadu_pd(k, mp.add(i))),
                _mm512_mul_pd(vb1c, g),
            );
            let vi = _mm512_add_pd(
                _mm512_mul_pd(vb2, _mm512_maskz_loadu_pd(k, vp.add(i))),
                _mm512_mul_pd(_mm512_mul_pd(vb2c, g), g),
            );
            // √v: r ≈ v^(−1/2), r ← r(3/2 − (v/2)r²) twice; √v = v·r. Zero and subnormal v
            // (no useful estimate) take the exact instruction.
            let sq = if _mm512_mask_cmp_pd_mask::<_CMP_LT_OQ>(k, vi, tiny) != 0 {
                _mm512_sqrt_pd(vi)
            } else {
                let h = _mm512_mul_pd(half, vi);
                let mut r = _mm512_rsqrt14_pd(vi);
                r = _mm512_mul_pd(r, _mm512_fnmadd_pd(h, _mm512_mul_pd(r, r), three_halves));
                r = _mm512_mul_pd(r, _mm512_fnmadd_pd(h, _mm512_mul_pd(r, r), three_halves));
                _mm512_mul_pd(vi, r)
            };
            // 1/d: q ≈ 1/d, q ← q + q(1 − dq) twice.
            let d = _mm512_add_pd(_mm512_mul_pd(sq, vc), veps);
            let mut q = _mm512_rcp14_pd(d);
            q = _mm512_fmadd_pd(q, _mm512_fnmadd_pd(d, q, one), q);
            q = _mm512_fmadd_pd(q, _mm512_fnmadd_pd(d, q, one), q);
            let newp = _mm512_sub_pd(p, _mm512_mul_pd(_mm512_mul_pd(vstep, mi), q));
            _mm512_mask_storeu_pd(mp.add(i), k, mi);
            _mm512_mask_storeu_pd(vp.add(i), k, vi);
            _mm512_mask_storeu_pd(pp.add(i), k, newp);
            i += LANES;
        }
    }

    #[derive(Clone, Copy, PartialEq)]
    enum Mode {
        Accumulate,
        Overwrite,
        Bias,
    }

    #[derive(Clone, Copy, PartialEq)]
    enum PostMode {
        None,
        Tanh,
        Relu,
    }

    /// How a tile starts and is stored: `bias` points at the panel's first bias entry,
    /// `h` at the tile's first element of the post factor (laid out like C).
    #[derive(Clone, Copy)]
    struct Store {
        mode: Mode,
        bias: *const f64,
        post: PostMode,
        h: *const f64,
    }

    /// R rows × V vectors of C over the whole reduction; the last vector is masked to `cols`.
    /// With `Mode::Bias`, `bias` points at the panel's first bias entry.
    #[inline]
    #[target_feature(enable = "avx512f,avx2,fma")]
    #[allow(clippy::too_many_arguments)]
    unsafe fn tile<const R: usize, const V: usize>(
        k: usize,
        a: *const f64,
        rsa: usize,
        csa: usize,
        b: *const f64,
        rsb: usize,
        c: *mut f64,
        rsc: usize,
        cols: usize,
        st: Store,
    ) {
        let Store {
            mode,
            bias,
            post,
            h,
        } = st;
        let tail = cols - (V - 1) * LANES; // 1..=8 columns in the last vector
        let last: __mmask8 = if tail == LANES {
            0xFF
        } else {
            ((1u32 << tail) - 1) as __mmask8
        };
        let mask = |v: usize| if v + 1 == V { last } else { 0xFF };
        let mut acc: [[__m512d; V]; R] = [[_mm512_setzero_pd(); V]; R];
        if mode == Mode::Bias {
            for v in 0..V {
                let bv = _mm512_maskz_loadu_pd(mask(v), bias.add(v * LANES));
                for accr in acc.iter_mut() {
                    accr[v] = bv;
                }
            }
        }
        for p in 0..k {
            let brow = b.add(p * rsb);
            let mut bv: [__m512d; V] = [_mm512_setzero_pd(); V];
            for (v, x) in bv.iter_mut().enumerate() {
                *x = _mm512_maskz_loadu_pd(mask(v), brow.add(v * LANES));
            }
            for (r, accr) in acc.iter_mut().enumerate() {
                let ar = _mm512_set1_pd(*a.add(r * rsa + p * csa));
                for (x, &y) in accr.iter_mut().zip(&bv) {
                    *x = _mm512_fmadd_pd(ar, y, *x);
                }
            }
        }
        for (r, accr) in acc.iter().enumerate() {
            for (v, &x) in accr.iter().enumerate() {
                let dst = c.add(r * rsc + v * LANES);
                let mut val = if mode == Mode::Accumulate {
                    _mm512_add_pd(_mm512_maskz_loadu_pd(mask(v), dst), x)
                } else {
                    x
                };
                if post != PostMode::None {
                    let hv = _mm512_maskz_loadu_pd(mask(v), h.add(r * rsc + v * LANES));
                    val = if post == PostMode::Tanh {
                        // x · (1 − h·h), rounded like `mul_tanh_deriv`
                        _mm512_mul_pd(
                            val,
                            _mm512_sub_pd(_mm512_set1_pd(1.0), _mm512_mul_pd(hv, hv)),
                        )
                    } else {
                        _mm512_maskz_mov_pd(
                            _mm512_mask_cmp_pd_mask::<_CMP_GT_OQ>(mask(v), hv, _mm512_setzero_pd()),
                            val,
                        )
                    };
                }
                _mm512_mask_storeu_pd(dst, mask(v), val);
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

/// `acc (n) = Σ_i d[i,:]` (overwrite variant of [`add_rows`]).
pub(crate) fn sum_rows(n: usize, d: &[f64], acc: &mut [f64]) {
    acc.fill(0.0);
    add_rows(n, d, acc);
}

dispatch! {
    /// `acc (n) += Σ_i d[i,:]` for `d` (m×n): bias gradients (column sums). Column blocks of
    /// 32 are summed in registers over all rows (the rows in order, so every sum is the plain
    /// row-by-row one), instead of reloading and storing `acc` for each row.
    pub(crate) fn add_rows(n: usize, d: &[f64], acc: &mut [f64]) {
        const C: usize = 32;
        let acc = &mut acc[..n];
        let mut c0 = 0;
        while c0 + C <= n {
            let mut s: [f64; C] = acc[c0..c0 + C].try_into().unwrap();
            for row in d.chunks_exact(n) {
                let r: &[f64; C] = row[c0..c0 + C].try_into().unwrap();
                for q in 0..C {
                    s[q] += r[q];
                }
            }
            acc[c0..c0 + C].copy_from_slice(&s);
            c0 += C;
        }
        if c0 < n {
            for row in d.chunks_exact(n) {
                for (a, &v) in acc[c0..].iter_mut().zip(&row[c0..]) {
                    *a += v;
                }
            }
        }
    }
}

/// One Adam update (see [`crate::Adam::step`]). With AVX-512 the square root and the division
/// come from the 14-bit hardware estimates refined by two Newton steps each (≤ 2 ulp from the
/// correctly rounded `sqrt` and `/`, measured in the tests): those two instructions were a
/// fifth of the value fit, and Adam's step needs no last-bit agreement with PyTorch.
pub(crate) fn adam_update(
    params: &mut [f64],
    grad: &[f64],
    m: &mut [f64],
    v: &mut [f64],
    hyper: [f64; 6],
) {
    #[cfg(target_arch = "x86_64")]
    if has_avx512() {
        assert!(grad.len() >= params.len() && m.len() >= params.len() && v.len() >= params.len());
        // SAFETY: the CPU has AVX-512F; the lengths were checked.
        unsafe { avx512::adam_update(params, grad, m, v, hyper) };
        return;
    }
    adam_update_exact(params, grad, m, v, hyper);
}

dispatch! {
    /// [`adam_update`] with the correctly rounded `sqrt` and division.
    pub(crate) fn adam_update_exact(
        params: &mut [f64],
        grad: &[f64],
        m: &mut [f64],
        v: &mut [f64],
        hyper: [f64; 6], // β₁, β₂, weight decay, ε, lr/(1−β₁ᵗ), 1/√(1−β₂ᵗ)
    ) {
        let [b1, b2, wd, eps, step, inv_bc2_sqrt] = hyper;
        let n = params.len();
        let (grad, m, v) = (&grad[..n], &mut m[..n], &mut v[..n]);
        for i in 0..n {
            let p = params[i];
            let g = grad[i] + wd * p;
            let mi = b1 * m[i] + (1.0 - b1) * g;
            let vi = b2 * v[i] + (1.0 - b2) * g * g;
            m[i] = mi;
            v[i] = vi;
            params[i] = p - step * mi / (vi.sqrt() * inv_bc2_sqrt + eps);
        }
    }
}

dispatch! {
    /// Rows of `x = (s − shift) ⊘ div` (the policy input transform, spec §1.1).
    pub(crate) fn input_transform(obs: &[f64], shift: &[f64], div: &[f64], out: &mut [f64]) {
        let n = shift.len();
        for (xr, sr) in out.chunks_exact_mut(n).zip(obs.chunks_exact(n)) {
            for j in 0..n {
                xr[j] = (sr[j] - shift[j]) / div[j];
            }
        }
    }
}

dispatch! {
    /// Rows of `z ← scale ⊙ z + shift` (the policy output transform).
    pub(crate) fn output_transform(z: &mut [f64], scale: &[f64], shift: &[f64]) {
        let m = scale.len();
        for row in z.chunks_exact_mut(m) {
            for j in 0..m {
                row[j] = scale[j] * row[j] + shift[j];
            }
        }
    }
}

dispatch! {
    /// Score-function pieces of Σ_i w_i ∇ log π (spec §1.5): for μ = scale ⊙ z + shift,
    /// `dout_ij = w_i (a_ij − μ_ij) σ_j⁻² scale_j` and `gl_j += w_i ((a_ij − μ_ij)² σ_j⁻² − 1)`.
    pub(crate) fn score_terms(
        z: &[f64],
        act: &[f64],
        weights: &[f64],
        scale: &[f64],
        shift: &[f64],
        inv_var: &[f64],
        dout: &mut [f64],
        gl: &mut [f64],
    ) {
        let m = scale.len();
        for (((drow, zrow), arow), &w) in dout.chunks_exact_mut(m).zip(z.chunks_exact(m)).zip(act.chunks_exact(m)).zip(weights) {
            for j in 0..m {
                let mu = scale[j] * zrow[j] + shift[j];
                let d = arow[j] - mu;
                drow[j] = w * d * inv_var[j] * scale[j];
                gl[j] += w * (d * d * inv_var[j] - 1.0);
            }
        }
    }
}

/// Single-vector layer: `z = W x + b` (W is out×in row-major). Plain loops (the rollout path;
/// ≈ 1 µs for the 39-32-32-28 policy, negligible next to a simulator step).
#[inline]
pub(crate) fn matvec_bias(w: &[f64], b: &[f64], x: &[f64], z: &mut [f64]) {
    let k = x.len();
    assert_eq!(w.len(), b.len() * k);
    assert_eq!(z.len(), b.len());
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
        let mut special = [
            0.0,
            1e-300,
            -1e-300,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NAN,
        ];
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

    /// The AVX2 and portable builds of the blocked kernel (used on CPUs without AVX-512) agree
    /// with the dispatched one for every store mode.
    #[test]
    fn the_register_transpose_matches_the_element_copy() {
        for (n, k) in [
            (8, 8),
            (128, 43),
            (43, 128),
            (128, 128),
            (1, 128),
            (28, 32),
            (13, 5),
            (64, 24),
        ] {
            let w: Vec<f64> = (0..n * k).map(|i| i as f64 + 0.25).collect();
            let len = transposed_len(n, k);
            let (mut a, mut b) = (vec![-1.0; len], vec![-1.0; len]);
            transpose_into(&w, n, k, &mut a);
            transpose_into_tiles(&w, n, k, &mut b);
            assert_eq!(a, b, "{n}×{k}");
            let ps = alias_free_stride(n);
            assert!(
                (0..n).all(|j| (0..k).all(|p| a[p * ps + j] == w[j * k + p])),
                "{n}×{k}"
            );
        }
    }

    #[test]
    fn fast_adam_is_within_a_few_ulp_of_the_exact_update() {
        use rand::{Rng, SeedableRng};
        let mut r = rand_pcg::Pcg64::seed_from_u64(5);
        let n = 1003; // a masked tail
        let g: Vec<f64> = (0..n)
            .map(|i| match i {
                0 => 0.0,    // v = 0: the exact-sqrt branch
                9 => 1e-160, // v subnormal
                _ => r.random_range(-1.0..1.0) * 10f64.powi(r.random_range(-12..3)),
            })
            .collect();
        let m0: Vec<f64> = (0..n)
            .map(|i| {
                if i == 0 || i == 9 {
                    0.0
                } else {
                    r.random_range(-0.1..0.1)
                }
            })
            .collect();
        let v0: Vec<f64> = (0..n)
            .map(|i| {
                if i == 0 || i == 9 {
                    0.0
                } else {
                    r.random_range(0.0..0.01)
                }
            })
            .collect();
        let theta: Vec<f64> = (0..n).map(|_| r.random_range(-2.0..2.0)).collect();
        for t in [1, 2, 50, 5000] {
            for (p0, wd) in [(vec![0.0; n], 0.0), (theta.clone(), 1e-3)] {
                let hyper = [
                    0.9,
                    0.999,
                    wd,
                    1e-8,
                    1e-3 / (1.0 - 0.9f64.powi(t)),
                    1.0 / (1.0 - 0.999f64.powi(t)).sqrt(),
                ];
                let (mut pa, mut ma, mut va) = (p0.clone(), m0.clone(), v0.clone());
                let (mut pb, mut mb, mut vb) = (p0.clone(), m0.clone(), v0.clone());
                adam_update(&mut pa, &g, &mut ma, &mut va, hyper);
                adam_update_exact(&mut pb, &g, &mut mb, &mut vb, hyper);
                assert_eq!((ma, va), (mb, vb), "the moments are exact");
                if !has_avx512() {
                    assert_eq!(pa, pb, "without AVX-512 the update is the exact one");
                }
                for i in 0..n {
                    if wd == 0.0 {
                        // θ = 0: the new θ is minus the step itself
                        let ulps = (pa[i] - pb[i]).abs()
                            / (pb[i].abs() * f64::EPSILON).max(f64::MIN_POSITIVE);
                        assert!(
                            ulps <= 3.0,
                            "t {t} i {i}: step {:e} vs {:e} ({ulps} ulp)",
                            pa[i],
                            pb[i]
                        );
                    } else {
                        // one rounding of θ plus the step's own error
                        let tol = f64::EPSILON * (pb[i].abs() + 3.0 * (p0[i] - pb[i]).abs());
                        assert!(
                            (pa[i] - pb[i]).abs() <= tol,
                            "t {t} i {i}: θ {:e} vs {:e}",
                            pa[i],
                            pb[i]
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn blocked_fallbacks_agree() {
        for (m, k, n) in [(13, 9, 7), (37, 43, 70), (5, 128, 33), (9, 3, 2), (4, 8, 8)] {
            let a: Vec<f64> = (0..m * k)
                .map(|i| ((i * 7 % 11) as f64 - 5.0) / 3.0)
                .collect();
            let b: Vec<f64> = (0..k * n)
                .map(|i| ((i * 5 % 13) as f64 - 6.0) / 4.0)
                .collect();
            let bias: Vec<f64> = (0..n).map(|j| j as f64 * 0.1).collect();
            let h: Vec<f64> = (0..m * n)
                .map(|i| ((i * 3 % 7) as f64 - 3.0) / 4.0)
                .collect();
            let inits = [Init::Accumulate, Init::Overwrite, Init::Bias(&bias)];
            let posts = [Post::None, Post::Tanh(&h), Post::Relu(&h)];
            for (ii, init) in inits.iter().enumerate() {
                for (pi, post) in posts.iter().enumerate() {
                    let run = |which: usize| {
                        let mut c: Vec<f64> = (0..m * n).map(|i| i as f64 * 0.01).collect();
                        match which {
                            0 => blocked(m, k, n, &a, (k, 1), &b, n, &mut c, n, *init, *post),
                            1 => blocked_portable::<false>(
                                m,
                                k,
                                n,
                                &a,
                                (k, 1),
                                &b,
                                n,
                                &mut c,
                                n,
                                *init,
                                *post,
                            ),
                            _ => {
                                #[cfg(target_arch = "x86_64")]
                                if has_avx2_fma() {
                                    // SAFETY: feature checked.
                                    unsafe {
                                        blocked_avx2(
                                            m,
                                            k,
                                            n,
                                            &a,
                                            (k, 1),
                                            &b,
                                            n,
                                            &mut c,
                                            n,
                                            *init,
                                            *post,
                                        )
                                    };
                                    return c;
                                }
                                blocked_portable::<false>(
                                    m,
                                    k,
                                    n,
                                    &a,
                                    (k, 1),
                                    &b,
                                    n,
                                    &mut c,
                                    n,
                                    *init,
                                    *post,
                                )
                            }
                        }
                        c
                    };
                    let (want, p, f) = (run(0), run(1), run(2));
                    for q in 0..m * n {
                        let tol = 1e-12 * want[q].abs().max(1.0);
                        assert!(
                            (p[q] - want[q]).abs() < tol,
                            "portable init {ii} post {pi} m={m} k={k} n={n}"
                        );
                        assert!(
                            (f[q] - want[q]).abs() < tol,
                            "avx2 init {ii} post {pi} m={m} k={k} n={n}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn products_agree_across_paths() {
        for (m, k, n) in [
            (13, 9, 7),
            (37, 43, 70),
            (5, 128, 33),
            (64, 39, 32),
            (9, 3, 2),
            (7, 16, 64),
            (3, 5, 1),
        ] {
            let a: Vec<f64> = (0..m * k)
                .map(|i| ((i * 7 % 11) as f64 - 5.0) / 3.0)
                .collect();
            let w: Vec<f64> = (0..n * k)
                .map(|i| ((i * 5 % 13) as f64 - 6.0) / 4.0)
                .collect();
            let want = naive_abt(m, k, n, &a, &w);
            for path in [MatmulPath::Gemm, MatmulPath::Loops, MatmulPath::Auto] {
                let what = format!("{path:?} m={m} k={k} n={n}");
                let mut wt = vec![0.0; transposed_len(n, k)];
                transpose_into(&w, n, k, &mut wt);
                let mut c = vec![0.5; m * n];
                mm_abt(path, m, k, n, &a, &w, &wt, None, &mut c, Post::None);
                for (x, y) in c.iter().zip(&want) {
                    assert!((x - 0.5 - y).abs() < 1e-11, "A·Wᵀ {what}");
                }
                let bias: Vec<f64> = (0..n).map(|j| j as f64 * 0.25 - 1.0).collect();
                let mut cb = vec![f64::NAN; m * n];
                mm_abt(path, m, k, n, &a, &w, &wt, Some(&bias), &mut cb, Post::None);
                for (q, (x, y)) in cb.iter().zip(&want).enumerate() {
                    assert!((x - bias[q % n] - y).abs() < 1e-11, "A·Wᵀ + b {what}");
                }
                // Aᵀ (k×m) · C (m×n) accumulated onto 1
                let mut g0 = vec![f64::NAN; k * n];
                mm_atb(
                    path,
                    m,
                    k,
                    n,
                    &a,
                    &c,
                    &mut g0,
                    false,
                    &mut AlignedVec::default(),
                );
                let mut g = vec![1.0; k * n];
                mm_atb(
                    path,
                    m,
                    k,
                    n,
                    &a,
                    &c,
                    &mut g,
                    true,
                    &mut AlignedVec::default(),
                );
                for (x, y) in g.iter().zip(&g0) {
                    assert!(
                        (x - 1.0 - y).abs() < 1e-9 * y.abs().max(1.0),
                        "Dᵀ·H overwrite {what}"
                    );
                }
                for j in 0..k {
                    for q in 0..n {
                        let e: f64 = 1.0 + (0..m).map(|i| a[i * k + j] * c[i * n + q]).sum::<f64>();
                        assert!(
                            (g[j * n + q] - e).abs() < 1e-9 * e.abs().max(1.0),
                            "Dᵀ·H {what}"
                        );
                    }
                }
                // C (m×n) · Wn (n×k), overwriting
                let mut o = vec![7.0; m * k];
                mm_ab(
                    path,
                    m,
                    n,
                    k,
                    &c,
                    &w,
                    &mut o,
                    Post::None,
                    &mut AlignedVec::default(),
                );
                for i in 0..m {
                    for q in 0..k {
                        let e: f64 = (0..n).map(|j| c[i * n + j] * w[j * k + q]).sum();
                        assert!(
                            (o[i * k + q] - e).abs() < 1e-9 * e.abs().max(1.0),
                            "D·W {what}"
                        );
                    }
                }
            }
        }
        let (m, k) = (13, 9);
        let a: Vec<f64> = (0..m * k)
            .map(|i| ((i * 7 % 11) as f64 - 5.0) / 3.0)
            .collect();
        let w: Vec<f64> = (0..k).map(|i| ((i * 5 % 13) as f64 - 6.0) / 4.0).collect();
        // single output column
        let w1 = &w[..k];
        let mut c = vec![0.5; m];
        mm_abt(
            MatmulPath::Auto,
            m,
            k,
            1,
            &a,
            w1,
            &[],
            None,
            &mut c,
            Post::None,
        );
        for i in 0..m {
            let e: f64 = 0.5 + (0..k).map(|p| a[i * k + p] * w1[p]).sum::<f64>();
            assert!((c[i] - e).abs() < 1e-12);
        }
    }
}

// ---------------------------------------------------------------------------------------------
// f32 (the inverse model's training, `crate::mse32`).

/// `C (m×n) = [C +] A (m×k) · B (k×n)` in f32 through `matrixmultiply::sgemm` (packed,
/// register-blocked; its micro-kernel — AVX-512, AVX2+FMA, AVX or portable — is chosen by the
/// crate from the CPU's features, not by `SOIL_KERNEL`, as for the f64 `Gemm` path). A element
/// (r, p) is `a[r*rsa + p*csa]`, B element (p, c) is `b[p*rsb + c*csb]`, C is row-major with
/// row stride `rsc`.
/// Measured on the inverse model's gradient (`nn/examples/bench_mse32.rs`): a tiled f32 version
/// of this crate's `Loops` kernels ran at half the f64 speed, sgemm at 1.2–2.1× it.
#[allow(clippy::too_many_arguments)]
pub(crate) fn gemm32(
    m: usize,
    k: usize,
    n: usize,
    a: &[f32],
    (rsa, csa): (usize, usize),
    b: &[f32],
    (rsb, csb): (usize, usize),
    c: &mut [f32],
    rsc: usize,
    accumulate: bool,
) {
    if m == 0 || n == 0 {
        return;
    }
    assert!(rsc >= n, "gemm32: row stride of C");
    assert!(
        k == 0 || a.len() > (m - 1) * rsa + (k - 1) * csa,
        "gemm32: A too short"
    );
    assert!(
        k == 0 || b.len() > (k - 1) * rsb + (n - 1) * csb,
        "gemm32: B too short"
    );
    assert!(c.len() >= (m - 1) * rsc + n, "gemm32: C too short");
    // SAFETY: every element sgemm reads or writes lies inside the slices (checked above).
    unsafe {
        matrixmultiply::sgemm(
            m,
            k,
            n,
            1.0,
            a.as_ptr(),
            rsa as isize,
            csa as isize,
            b.as_ptr(),
            rsb as isize,
            csb as isize,
            if accumulate { 1.0 } else { 0.0 },
            c.as_mut_ptr(),
            rsc as isize,
            1,
        )
    };
}

dispatch! {
    /// `x ← tanh(x)` elementwise in f32, through the f64 approximation (exact to f32 rounding).
    pub(crate) fn tanh_inplace_f32(xs: &mut [f32]) {
        for x in xs.iter_mut() {
            *x = tanh_generic::<FMA>(*x as f64) as f32;
        }
    }
}

dispatch! {
    /// `x ← max(x, 0)` elementwise in f32 (NaN stays NaN).
    pub(crate) fn relu_inplace_f32(xs: &mut [f32]) {
        for x in xs.iter_mut() {
            *x = if *x < 0.0 { 0.0 } else { *x };
        }
    }
}

dispatch! {
    /// `d ← d ⊙ (1 − h²)` in f32.
    pub(crate) fn mul_tanh_deriv_f32(h: &[f32], d: &mut [f32]) {
        debug_assert_eq!(h.len(), d.len());
        for (d, &h) in d.iter_mut().zip(h) {
            *d *= 1.0 - h * h;
        }
    }
}

dispatch! {
    /// `d ← d ⊙ [h > 0]` in f32.
    pub(crate) fn mul_relu_deriv_f32(h: &[f32], d: &mut [f32]) {
        debug_assert_eq!(h.len(), d.len());
        for (d, &h) in d.iter_mut().zip(h) {
            *d = if h > 0.0 { *d } else { 0.0 };
        }
    }
}
