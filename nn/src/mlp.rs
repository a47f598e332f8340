//! Dense networks (multilayer perceptrons) over one flat parameter vector, with batched
//! forward/backward passes and a forward-mode JVP (algorithms spec §1.1, §4, §5.2, §9.2).
//!
//! Flattening order (spec §1.1): `W¹, b¹, W², b², …` with every `Wˡ` stored (out × in)
//! row-major. Batches are row-major (batch × features). The activation is applied after every
//! layer but the last; the output layer is linear.
//!
//! [`MlpLayout`] is the architecture plus the kernels; it takes the parameters as a slice so
//! that [`crate::GaussianPolicy`] can keep its network weights and log-std in one θ vector.
//! [`Mlp`] owns its parameters (value baseline, inverse model).
//!
//! # Matrix-multiply path: measurements
//!
//! Two implementations of every product ([`MatmulPath`]):
//! * `Gemm`: nalgebra strided matrix views and `Matrix::gemm`, which hands f64 products with all
//!   dimensions > 5 to `matrixmultiply::dgemm` (packs both operands, then a register-blocked
//!   AVX-512/AVX2 micro-kernel; single-threaded);
//! * `Loops`: plain Rust loops without packing — register tiles of 4 rows × 32 columns written
//!   with AVX-512 intrinsics (masked loads/stores for edges, bias and activation-derivative
//!   factors fused into the store), with a portable/AVX2 build of the same loops as fallback.
//!
//! `cargo run --release -p soil-nn --example bench_mlp` on the development machine (2 shared
//! cores of an Intel Xeon Sapphire Rapids VM, other jobs running; single thread; best of 7;
//! milliseconds per call; `bwd` accumulates dθ without dL/dinput; batches are processed in
//! blocks of [`CHUNK_ROWS`] rows, which alone was 1.7–2× faster than whole-batch products):
//!
//! | shape | path | fwd | bwd | jvp |
//! |---|---|---|---|---|
//! | policy 39→32→32→28 tanh, batch 40 000 | Gemm (nalgebra → matrixmultiply) | 16.4 | 12.1 | 12.8 |
//! | | Loops | 8.3 | 9.1 | 7.0 |
//! | value 43→128→128→1 ReLU, minibatch 64 | Gemm | 0.068 | 0.097 | — |
//! | | Loops | 0.048 | 0.083 | — |
//! | value 43→128→128→1 ReLU, full batch 40 000 | Gemm | 50.5 | 68.2 | — |
//! | | Loops | 38.8 | 75.8 | — |
//!
//! (Before these kernels, with whole-batch products and libm `tanh`, the policy forward took
//! 19.5 ms with Gemm and 26.5 ms with naive axpy loops; libm `tanh` alone cost ≈ 46 ms per
//! 40 000-sample forward pass, hence the vectorised tanh in `kernels`.)
//!
//! Choice ([`MatmulPath::Auto`], the default): `Loops` for every product when the CPU has
//! AVX-512 — it is faster for every operation the training loop runs (the one exception above,
//! the value-net backward over 40 000 rows, is not used: the baseline is fitted at batch 64);
//! on the AVX2 and portable paths, `Gemm` for products larger than 5 in every dimension
//! (matrixmultiply's tuned kernels). The path is [`crate::cpu::kernel_path`] (`SOIL_KERNEL`
//! forces one). Results differ in the last bits
//! between paths, and on the AVX2 path also between a product of ≤ 5 rows and a larger one:
//! one row predicted alone need not equal the same row inside a batch. Single-output layers (the value head) use dot-product loops, and single
//! observations ([`MlpLayout::forward_single`], the rollout path) allocation-free
//! matrix-vector loops (≈ 1 µs for the 39-32-32-28 policy).
//!
//! Whole NPG update on door-sized data (N = 40 000 policy + M = 6 729 demo samples), as the
//! example times it: ∇ log π on N+M 23 ms, Fisher forward 9 ms, 10 Fisher-vector products
//! 143 ms (14.3 ms each), KL/log π after the step 13 ms, value fit (1 248 Adam steps at
//! batch 64, ≈ 36 µs of them per step in Adam's sqrt/division) 253 ms, one full-batch value
//! prediction 30 ms: ≈ 475–495 ms over three runs. matrixmultiply allocates a packing buffer
//! inside each call on the `Gemm` path; the `Loops` path does not allocate once the workspace
//! has grown.

use rand::distr::{Distribution, Uniform};
use rand::Rng;
use serde::{Deserialize, Serialize};
use std::ops::Range;

use crate::aligned::AlignedVec;
pub use crate::kernels::MatmulPath;
use crate::kernels::{self, mm_ab, mm_abt, mm_atb, Post};

/// Hidden-layer nonlinearity.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Activation {
    /// Hyperbolic tangent (the policy network, spec §1.1).
    Tanh,
    /// max(x, 0) (the value baseline, spec §4).
    Relu,
}

impl Activation {
    /// The scalar activation.
    #[inline]
    pub fn apply(self, x: f64) -> f64 {
        match self {
            Activation::Tanh => kernels::tanh(x),
            Activation::Relu => x.max(0.0),
        }
    }

    /// Name as written in policy JSON (`"tanh"`, `"relu"`).
    pub fn name(self) -> &'static str {
        match self {
            Activation::Tanh => "tanh",
            Activation::Relu => "relu",
        }
    }

    /// Inverse of [`Activation::name`].
    pub fn from_name(name: &str) -> Option<Self> {
        match name {
            "tanh" => Some(Activation::Tanh),
            "relu" => Some(Activation::Relu),
            _ => None,
        }
    }

    #[inline]
    pub(crate) fn apply_inplace(self, xs: &mut [f64]) {
        match self {
            Activation::Tanh => kernels::tanh_inplace(xs),
            Activation::Relu => kernels::relu_inplace(xs),
        }
    }
}

/// Errors building a network.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MlpError {
    /// Fewer than two layer sizes, a zero size, one above [`MAX_LAYER_SIZE`], or more
    /// parameters than memory could hold.
    #[error("invalid layer sizes {0:?}: need at least two sizes, each in 1..=2^20")]
    InvalidSizes(Vec<usize>),
    /// Parameter vector length does not match the architecture.
    #[error("parameter vector has {got} entries but layer sizes {sizes:?} need {expected}")]
    ParamLen {
        /// Layer sizes.
        sizes: Vec<usize>,
        /// Required length.
        expected: usize,
        /// Given length.
        got: usize,
    },
}

/// One layer of a parameter vector: `weight` is (n_out × n_in) row-major.
#[derive(Clone, Copy, Debug)]
pub struct LayerView<'a> {
    /// Input width.
    pub n_in: usize,
    /// Output width.
    pub n_out: usize,
    /// (n_out × n_in) row-major.
    pub weight: &'a [f64],
    /// Length n_out.
    pub bias: &'a [f64],
}

/// Architecture of a dense network plus its kernels; parameters are passed as a flat slice.
#[derive(Clone, Debug, PartialEq)]
pub struct MlpLayout {
    sizes: Vec<usize>,
    activation: Activation,
    /// Offset of `Wˡ` in the flat vector; `bˡ` follows it.
    offsets: Vec<usize>,
    num_params: usize,
    /// Offsets of the transposed weights in `Bufs::wt` and their total length.
    t_offsets: Vec<usize>,
    t_len: usize,
    path: MatmulPath,
}

/// The widest layer a network may have: far above any network here, and small enough that a
/// layer's size products cannot overflow (sizes come from checkpoints and policy files too).
pub const MAX_LAYER_SIZE: usize = 1 << 20;

impl MlpLayout {
    /// Layout for `sizes = [n_in, h1, …, n_out]`.
    pub fn new(sizes: &[usize], activation: Activation) -> Result<Self, MlpError> {
        let invalid = || MlpError::InvalidSizes(sizes.to_vec());
        if sizes.len() < 2 || sizes.iter().any(|&n| n == 0 || n > MAX_LAYER_SIZE) {
            return Err(invalid());
        }
        let mut offsets = Vec::with_capacity(sizes.len() - 1);
        let mut off = 0usize;
        for w in sizes.windows(2) {
            offsets.push(off);
            off = off.checked_add(w[0] * w[1] + w[1]).ok_or_else(invalid)?;
        }
        let mut t_offsets = Vec::with_capacity(sizes.len() - 1);
        let mut t_len = 0usize;
        for w in sizes.windows(2) {
            t_offsets.push(t_len);
            // whole cache lines, so that every layer's copy starts on one (`AlignedVec`)
            let len = kernels::transposed_len(w[1], w[0]).next_multiple_of(8);
            t_len = t_len.checked_add(len).ok_or_else(invalid)?;
        }
        Ok(Self {
            sizes: sizes.to_vec(),
            activation,
            offsets,
            num_params: off,
            t_offsets,
            t_len,
            path: MatmulPath::Auto,
        })
    }

    /// Layer sizes, input first.
    pub fn sizes(&self) -> &[usize] {
        &self.sizes
    }
    /// Hidden nonlinearity.
    pub fn activation(&self) -> Activation {
        self.activation
    }
    /// Number of affine layers (`sizes.len() − 1`).
    pub fn num_layers(&self) -> usize {
        self.sizes.len() - 1
    }
    /// Length of the flat parameter vector.
    pub fn num_params(&self) -> usize {
        self.num_params
    }
    /// Input width.
    pub fn input_dim(&self) -> usize {
        self.sizes[0]
    }
    /// Output width.
    pub fn output_dim(&self) -> usize {
        *self.sizes.last().unwrap()
    }
    /// Matrix-multiply implementation in use.
    pub fn matmul_path(&self) -> MatmulPath {
        self.path
    }
    /// Choose the matrix-multiply implementation (benchmarks; `Auto` is the default).
    pub fn set_matmul_path(&mut self, path: MatmulPath) {
        self.path = path;
    }

    /// Range of `Wˡ` (layer `l`, 0-based) in the flat vector.
    pub fn weight_range(&self, l: usize) -> Range<usize> {
        let o = self.offsets[l];
        o..o + self.sizes[l] * self.sizes[l + 1]
    }
    /// Range of `bˡ` (layer `l`, 0-based) in the flat vector.
    pub fn bias_range(&self, l: usize) -> Range<usize> {
        let o = self.offsets[l] + self.sizes[l] * self.sizes[l + 1];
        o..o + self.sizes[l + 1]
    }
    /// View of layer `l` (0-based) of `params`.
    pub fn layer<'a>(&self, params: &'a [f64], l: usize) -> LayerView<'a> {
        LayerView {
            n_in: self.sizes[l],
            n_out: self.sizes[l + 1],
            weight: &params[self.weight_range(l)],
            bias: &params[self.bias_range(l)],
        }
    }

    fn max_hidden_width(&self) -> usize {
        self.sizes[1..self.sizes.len() - 1]
            .iter()
            .copied()
            .max()
            .unwrap_or(0)
    }

    /// PyTorch `nn.Linear` default init: every `W` and `b` ~ U(−1/√fan_in, 1/√fan_in), drawn in
    /// flat order; then the last layer (W and b) is multiplied by `last_layer_scale` (spec §1.2).
    pub fn init_params<R: Rng + ?Sized>(
        &self,
        params: &mut [f64],
        last_layer_scale: f64,
        rng: &mut R,
    ) {
        assert_eq!(params.len(), self.num_params, "parameter vector length");
        let nl = self.num_layers();
        for l in 0..nl {
            let bound = 1.0 / (self.sizes[l] as f64).sqrt();
            let dist = Uniform::new(-bound, bound).expect("finite bound");
            let r = self.weight_range(l).start..self.bias_range(l).end;
            for p in &mut params[r] {
                *p = dist.sample(rng);
            }
        }
        let r = self.weight_range(nl - 1).start..self.bias_range(nl - 1).end;
        if last_layer_scale != 1.0 {
            for p in &mut params[r] {
                *p *= last_layer_scale;
            }
        }
    }

    /// Forward pass for one input vector, writing the network output into `out`.
    /// Allocation-free when every hidden layer has at most 256 units (the stack scratch).
    pub fn forward_single(&self, params: &[f64], input: &[f64], out: &mut [f64]) {
        const STACK: usize = 256;
        assert_eq!(params.len(), self.num_params, "parameter vector length");
        assert_eq!(input.len(), self.input_dim(), "input length");
        assert_eq!(out.len(), self.output_dim(), "output length");
        let w = self.max_hidden_width();
        if w <= STACK {
            let mut a = [0.0f64; STACK];
            let mut b = [0.0f64; STACK];
            self.single_impl(params, input, out, &mut a, &mut b);
        } else {
            let mut a = vec![0.0; w];
            let mut b = vec![0.0; w];
            self.single_impl(params, input, out, &mut a, &mut b);
        }
    }

    fn single_impl(
        &self,
        params: &[f64],
        input: &[f64],
        out: &mut [f64],
        a: &mut [f64],
        b: &mut [f64],
    ) {
        let nl = self.num_layers();
        if nl == 1 {
            let lv = self.layer(params, 0);
            kernels::matvec_bias(lv.weight, lv.bias, input, out);
            return;
        }
        let (mut cur, mut nxt) = (a, b);
        let lv = self.layer(params, 0);
        kernels::matvec_bias(lv.weight, lv.bias, input, &mut cur[..lv.n_out]);
        self.activation.apply_inplace(&mut cur[..lv.n_out]);
        for l in 1..nl - 1 {
            let lv = self.layer(params, l);
            kernels::matvec_bias(lv.weight, lv.bias, &cur[..lv.n_in], &mut nxt[..lv.n_out]);
            self.activation.apply_inplace(&mut nxt[..lv.n_out]);
            std::mem::swap(&mut cur, &mut nxt);
        }
        let lv = self.layer(params, nl - 1);
        kernels::matvec_bias(lv.weight, lv.bias, &cur[..lv.n_in], out);
    }

    /// Batched forward pass over `input` (batch × n_in, row-major). Keeps every layer's output
    /// in `ws` for [`MlpLayout::backward`] / [`MlpLayout::jvp`] and returns the network output
    /// (batch × n_out). Reuses the workspace buffers (no allocation once they are large enough).
    pub fn forward<'w>(
        &self,
        params: &[f64],
        input: &[f64],
        ws: &'w mut MlpWorkspace,
    ) -> &'w [f64] {
        let n0 = self.input_dim();
        assert_eq!(
            input.len() % n0,
            0,
            "input length {} is not a multiple of {n0}",
            input.len()
        );
        let batch = input.len() / n0;
        ws.input_mut(self, batch).copy_from_slice(input);
        self.forward_prepared(params, ws)
    }

    /// Forward pass on the input already written through [`MlpWorkspace::input_mut`].
    ///
    /// The batch is processed in blocks of [`CHUNK_ROWS`] rows, all layers per block, so a
    /// block's activations are still in cache when the next layer reads them.
    pub fn forward_prepared<'w>(&self, params: &[f64], ws: &'w mut MlpWorkspace) -> &'w [f64] {
        assert_eq!(params.len(), self.num_params, "parameter vector length");
        assert!(
            ws.sizes == self.sizes,
            "workspace was prepared for another layout"
        );
        let bsz = ws.batch;
        let nl = self.num_layers();
        let mut bufs = ws.take_bufs(0);
        self.transpose_all(params, &mut bufs.wt);
        for (r0, rows) in chunks(bsz) {
            for l in 0..nl {
                let lv = self.layer(params, l);
                let (prev, rest) = ws.acts.split_at_mut(l + 1);
                let h = &prev[l][r0 * lv.n_in..(r0 + rows) * lv.n_in];
                let z = &mut rest[0][r0 * lv.n_out..(r0 + rows) * lv.n_out];
                let wt = &bufs.wt[self.t_offsets[l]..];
                mm_abt(
                    self.path,
                    rows,
                    lv.n_in,
                    lv.n_out,
                    h,
                    lv.weight,
                    wt,
                    Some(lv.bias),
                    z,
                    Post::None,
                );
                if l + 1 < nl {
                    self.activation.apply_inplace(z);
                }
            }
        }
        ws.put_bufs(bufs);
        ws.forward_done = true;
        ws.output()
    }

    /// Inference-only batched forward: writes the network output (batch × n_out) into `out`
    /// without keeping activations (block-sized scratch only). Use when no backward pass follows.
    pub fn predict(&self, params: &[f64], input: &[f64], out: &mut [f64], ws: &mut MlpWorkspace) {
        let n0 = self.input_dim();
        assert_eq!(
            input.len() % n0,
            0,
            "input length {} is not a multiple of {n0}",
            input.len()
        );
        let batch = input.len() / n0;
        self.predict_with(params, batch, out, ws, |r0, block| {
            block.copy_from_slice(&input[r0 * n0..r0 * n0 + block.len()]);
        });
    }

    /// As [`MlpLayout::predict`], with the input produced block by block: `fill(first_row,
    /// block)` must write rows `first_row..first_row + block.len()/n_in` of the input.
    pub fn predict_with(
        &self,
        params: &[f64],
        batch: usize,
        out: &mut [f64],
        ws: &mut MlpWorkspace,
        mut fill: impl FnMut(usize, &mut [f64]),
    ) {
        assert_eq!(params.len(), self.num_params, "parameter vector length");
        let (n0, nout) = (self.input_dim(), self.output_dim());
        assert_eq!(out.len(), batch * nout, "output length");
        let nl = self.num_layers();
        let mut bufs = ws.take_bufs(batch.min(CHUNK_ROWS) * self.max_width());
        self.transpose_all(params, &mut bufs.wt);
        for (r0, rows) in chunks(batch) {
            fill(r0, &mut bufs.c[..rows * n0]);
            let (mut cur, mut nxt) = (&mut bufs.a, &mut bufs.b);
            for l in 0..nl {
                let lv = self.layer(params, l);
                let h: &[f64] = if l == 0 {
                    &bufs.c[..rows * n0]
                } else {
                    &cur[..rows * lv.n_in]
                };
                let z: &mut [f64] = if l + 1 == nl {
                    &mut out[r0 * nout..(r0 + rows) * nout]
                } else {
                    &mut nxt[..rows * lv.n_out]
                };
                let wt = &bufs.wt[self.t_offsets[l]..];
                mm_abt(
                    self.path,
                    rows,
                    lv.n_in,
                    lv.n_out,
                    h,
                    lv.weight,
                    wt,
                    Some(lv.bias),
                    z,
                    Post::None,
                );
                if l + 1 < nl {
                    self.activation.apply_inplace(z);
                    std::mem::swap(&mut cur, &mut nxt);
                }
            }
        }
        ws.put_bufs(bufs);
    }

    /// Transposes of every layer's weight (`Wˡᵀ`, see `kernels::transpose_into`) into `dst`.
    fn transpose_all(&self, params: &[f64], dst: &mut AlignedVec) {
        dst.grow(self.t_len);
        for l in 0..self.num_layers() {
            let lv = self.layer(params, l);
            kernels::transpose_into(lv.weight, lv.n_out, lv.n_in, &mut dst[self.t_offsets[l]..]);
        }
    }

    fn check_pass(&self, params: &[f64], ws: &MlpWorkspace, what: &str) {
        assert!(
            ws.forward_done && ws.sizes == self.sizes,
            "{what} needs a forward pass of this layout in the workspace"
        );
        assert_eq!(params.len(), self.num_params, "parameter vector length");
    }

    /// Backward pass for the last forward pass in `ws`: given `dout` = dL/d(output)
    /// (batch × n_out), ADDS dL/dθ into `grad` (length `num_params`) and, if `dinput` is given,
    /// writes dL/d(input) (batch × n_in) into it. `params` must be those of the forward pass.
    pub fn backward(
        &self,
        params: &[f64],
        ws: &mut MlpWorkspace,
        dout: &[f64],
        grad: &mut [f64],
        dinput: Option<&mut [f64]>,
    ) {
        self.backward_impl(params, ws, dout, grad, dinput, true);
    }

    /// As [`MlpLayout::backward`], but OVERWRITES `grad` with dL/dθ (saves zeroing it).
    pub fn backward_overwrite(
        &self,
        params: &[f64],
        ws: &mut MlpWorkspace,
        dout: &[f64],
        grad: &mut [f64],
        dinput: Option<&mut [f64]>,
    ) {
        self.backward_impl(params, ws, dout, grad, dinput, false);
    }

    fn backward_impl(
        &self,
        params: &[f64],
        ws: &mut MlpWorkspace,
        dout: &[f64],
        grad: &mut [f64],
        mut dinput: Option<&mut [f64]>,
        accumulate: bool,
    ) {
        self.check_pass(params, ws, "backward");
        assert_eq!(grad.len(), self.num_params, "gradient vector length");
        let bsz = ws.batch;
        let (n0, nout) = (self.input_dim(), self.output_dim());
        assert_eq!(dout.len(), bsz * nout, "dout length");
        if let Some(dx) = dinput.as_deref() {
            assert_eq!(dx.len(), bsz * n0, "dinput length");
        }
        if bsz == 0 {
            if !accumulate {
                grad.fill(0.0);
            }
            return;
        }
        let mut bufs = ws.take_bufs(bsz.min(CHUNK_ROWS) * self.max_width());
        for (r0, rows) in chunks(bsz) {
            let dx = dinput
                .as_deref_mut()
                .map(|d| &mut d[r0 * n0..(r0 + rows) * n0]);
            let acc = accumulate || r0 > 0;
            self.backward_block(
                params,
                &ws.acts,
                r0,
                rows,
                &dout[r0 * nout..(r0 + rows) * nout],
                grad,
                acc,
                dx,
                &mut bufs,
            );
        }
        ws.put_bufs(bufs);
    }

    /// Forward-mode JVP (spec §5.2 (a)): the tangent of the network output for the parameter
    /// tangent `tangent` (same layout as `params`), inputs held constant, at the last forward
    /// pass in `ws`. Writes (batch × n_out) into `out`:
    /// `dz¹ = V¹x + c¹`, `dhˡ = act'(zˡ) ⊙ dzˡ`, `dzˡ⁺¹ = Vˡ⁺¹hˡ + Wˡ⁺¹dhˡ + cˡ⁺¹`.
    pub fn jvp(&self, params: &[f64], ws: &mut MlpWorkspace, tangent: &[f64], out: &mut [f64]) {
        self.check_pass(params, ws, "jvp");
        assert_eq!(tangent.len(), self.num_params, "tangent vector length");
        let bsz = ws.batch;
        let nout = self.output_dim();
        assert_eq!(out.len(), bsz * nout, "out length");
        let mut bufs = ws.take_bufs(bsz.min(CHUNK_ROWS) * self.max_width());
        self.transpose_all(params, &mut bufs.wt);
        self.transpose_all(tangent, &mut bufs.vt);
        for (r0, rows) in chunks(bsz) {
            self.jvp_block(
                params,
                &ws.acts,
                r0,
                rows,
                tangent,
                &mut out[r0 * nout..(r0 + rows) * nout],
                &mut bufs,
            );
        }
        ws.put_bufs(bufs);
    }

    /// Fused Gauss–Newton product `grad += Jᵀ S(J v)`: per block of rows, the JVP `J v`
    /// (see [`MlpLayout::jvp`]) is handed to `scale(first_row, block)` (block: rows × n_out,
    /// modified in place) and then backpropagated as dL/d(output) into `grad`. Same result as
    /// `jvp` + scaling + `backward`, without leaving the cache between the steps.
    pub fn jvp_backward(
        &self,
        params: &[f64],
        ws: &mut MlpWorkspace,
        tangent: &[f64],
        grad: &mut [f64],
        mut scale: impl FnMut(usize, &mut [f64]),
    ) {
        self.check_pass(params, ws, "jvp_backward");
        assert_eq!(tangent.len(), self.num_params, "tangent vector length");
        assert_eq!(grad.len(), self.num_params, "gradient vector length");
        let bsz = ws.batch;
        let nout = self.output_dim();
        let mut bufs = ws.take_bufs(bsz.min(CHUNK_ROWS) * self.max_width());
        self.transpose_all(params, &mut bufs.wt);
        self.transpose_all(tangent, &mut bufs.vt);
        for (r0, rows) in chunks(bsz) {
            let mut q = std::mem::take(&mut bufs.c);
            self.jvp_block(
                params,
                &ws.acts,
                r0,
                rows,
                tangent,
                &mut q[..rows * nout],
                &mut bufs,
            );
            scale(r0, &mut q[..rows * nout]);
            self.backward_block(
                params,
                &ws.acts,
                r0,
                rows,
                &q[..rows * nout],
                grad,
                true,
                None,
                &mut bufs,
            );
            bufs.c = q;
        }
        ws.put_bufs(bufs);
    }

    /// The activation derivative at outputs `h`, as a store-time factor.
    fn post<'h>(&self, h: &'h [f64]) -> Post<'h> {
        match self.activation {
            Activation::Tanh => Post::Tanh(h),
            Activation::Relu => Post::Relu(h),
        }
    }

    fn max_width(&self) -> usize {
        self.sizes.iter().copied().max().unwrap()
    }

    /// Backward for rows r0..r0+rows; `dout` and `dinput` are those rows only. `accumulate`
    /// false overwrites `grad`.
    #[allow(clippy::too_many_arguments)]
    fn backward_block(
        &self,
        params: &[f64],
        acts: &[AlignedVec],
        r0: usize,
        rows: usize,
        dout: &[f64],
        grad: &mut [f64],
        accumulate: bool,
        dinput: Option<&mut [f64]>,
        bufs: &mut Bufs,
    ) {
        let nl = self.num_layers();
        let (a, b) = (&mut bufs.a, &mut bufs.b);
        let scratch = &mut bufs.scratch;
        // Which buffer holds δ of the current layer: None = dout, Some(true) = a, Some(false) = b.
        let mut cur: Option<bool> = None;
        let mut dinput = dinput;
        for l in (0..nl).rev() {
            let (n_in, n_out) = (self.sizes[l], self.sizes[l + 1]);
            let (delta, other): (&[f64], &mut AlignedVec) = match cur {
                None => (dout, &mut *a),
                Some(true) => (&a[..rows * n_out], &mut *b),
                Some(false) => (&b[..rows * n_out], &mut *a),
            };
            let h = &acts[l][r0 * n_in..(r0 + rows) * n_in];
            let wr = self.weight_range(l);
            mm_atb(
                self.path,
                rows,
                n_out,
                n_in,
                delta,
                h,
                &mut grad[wr.clone()],
                accumulate,
                scratch,
            );
            if accumulate {
                kernels::add_rows(n_out, delta, &mut grad[self.bias_range(l)]);
            } else {
                kernels::sum_rows(n_out, delta, &mut grad[self.bias_range(l)]);
            }
            if l > 0 {
                // δˡ⁻¹ = (δˡ Wˡ) ⊙ act'(hˡ⁻¹), the factor fused into the product's store
                let prev = &mut other[..rows * n_in];
                mm_ab(
                    self.path,
                    rows,
                    n_out,
                    n_in,
                    delta,
                    &params[wr],
                    prev,
                    self.post(h),
                    scratch,
                );
                cur = Some(!matches!(cur, Some(true)));
            } else if let Some(dx) = dinput.as_deref_mut() {
                mm_ab(
                    self.path,
                    rows,
                    n_out,
                    n_in,
                    delta,
                    &params[wr],
                    dx,
                    Post::None,
                    scratch,
                );
            }
        }
    }

    /// JVP for rows r0..r0+rows into `out` (those rows only); `bufs.wt`/`bufs.vt` hold the
    /// transposed weights of `params`/`tangent`.
    #[allow(clippy::too_many_arguments)]
    fn jvp_block(
        &self,
        params: &[f64],
        acts: &[AlignedVec],
        r0: usize,
        rows: usize,
        tangent: &[f64],
        out: &mut [f64],
        bufs: &mut Bufs,
    ) {
        let nl = self.num_layers();
        let (mut dh_prev, mut next) = (&mut bufs.a, &mut bufs.b);
        for l in 0..nl {
            let (n_in, n_out) = (self.sizes[l], self.sizes[l + 1]);
            let tv = self.layer(tangent, l);
            let h = &acts[l][r0 * n_in..(r0 + rows) * n_in];
            let target: &mut [f64] = if l + 1 == nl {
                &mut out[..]
            } else {
                &mut next[..rows * n_out]
            };
            let off = self.t_offsets[l];
            // dhˡ = act'(zˡ) ⊙ dzˡ (hidden layers), fused into the store of the last product
            let post = if l + 1 < nl {
                self.post(&acts[l + 1][r0 * n_out..(r0 + rows) * n_out])
            } else {
                Post::None
            };
            let first_post = if l == 0 { post } else { Post::None };
            mm_abt(
                self.path,
                rows,
                n_in,
                n_out,
                h,
                tv.weight,
                &bufs.vt[off..],
                Some(tv.bias),
                target,
                first_post,
            );
            if l > 0 {
                let w = &params[self.weight_range(l)];
                mm_abt(
                    self.path,
                    rows,
                    n_in,
                    n_out,
                    &dh_prev[..rows * n_in],
                    w,
                    &bufs.wt[off..],
                    None,
                    target,
                    post,
                );
            }
            if l + 1 < nl {
                std::mem::swap(&mut dh_prev, &mut next);
            }
        }
    }
}

/// Rows per block in batched passes (see [`MlpLayout::forward_prepared`]). Measured on the
/// development machine: 256–500 rows are fastest for both the policy and the value network
/// (≈1.7–2× faster than whole-batch products at 40 000 rows).
pub const CHUNK_ROWS: usize = 256;

fn chunks(bsz: usize) -> impl Iterator<Item = (usize, usize)> {
    (0..bsz)
        .step_by(CHUNK_ROWS)
        .map(move |r0| (r0, CHUNK_ROWS.min(bsz - r0)))
}

/// Block-sized scratch buffers.
#[derive(Clone, Debug, Default)]
struct Bufs {
    a: AlignedVec,
    b: AlignedVec,
    c: AlignedVec,
    /// Transposed weights of the pass's parameters.
    wt: AlignedVec,
    /// Transposed weights of the JVP tangent.
    vt: AlignedVec,
    /// Alias-free copies of B operands.
    scratch: AlignedVec,
}

/// Buffers of a batched pass: every layer's output (what backward and the JVP need) and
/// block-sized scratch space. Buffers only grow, so after the first call of the largest batch
/// no call allocates.
#[derive(Clone, Debug, Default)]
pub struct MlpWorkspace {
    batch: usize,
    sizes: Vec<usize>,
    /// acts[0] = input, acts[l] = output of layer l (post-activation; the last is linear).
    acts: Vec<AlignedVec>,
    bufs: Bufs,
    forward_done: bool,
}

impl MlpWorkspace {
    /// Empty workspace.
    pub fn new() -> Self {
        Self::default()
    }

    /// Shape the buffers for `layout` and `batch` rows and return the input slot
    /// (batch × n_in) to fill before [`MlpLayout::forward_prepared`].
    pub fn input_mut(&mut self, layout: &MlpLayout, batch: usize) -> &mut [f64] {
        if self.sizes != layout.sizes {
            self.sizes.clear();
            self.sizes.extend_from_slice(&layout.sizes);
        }
        self.acts.resize_with(self.sizes.len(), AlignedVec::default);
        for (v, &n) in self.acts.iter_mut().zip(&self.sizes) {
            v.grow(batch * n);
        }
        self.batch = batch;
        self.forward_done = false;
        &mut self.acts[0][..batch * self.sizes[0]]
    }

    /// Block scratch, grown to `n` entries per buffer.
    fn take_bufs(&mut self, n: usize) -> Bufs {
        let mut b = std::mem::take(&mut self.bufs);
        b.a.grow(n);
        b.b.grow(n);
        b.c.grow(n);
        b
    }

    fn put_bufs(&mut self, b: Bufs) {
        self.bufs = b;
    }

    /// Rows in the current batch.
    pub fn batch(&self) -> usize {
        self.batch
    }

    /// Output of the last forward pass (batch × n_out).
    pub fn output(&self) -> &[f64] {
        let l = self.sizes.len() - 1;
        &self.acts[l][..self.batch * self.sizes[l]]
    }

    /// Layer `l` values of the last forward pass: `l = 0` is the input, `l = L` the output.
    pub fn activation(&self, l: usize) -> &[f64] {
        &self.acts[l][..self.batch * self.sizes[l]]
    }
}

/// A dense network that owns its flat parameter vector.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "MlpRepr", into = "MlpRepr")]
pub struct Mlp {
    layout: MlpLayout,
    params: Vec<f64>,
}

#[derive(Serialize, Deserialize)]
struct MlpRepr {
    sizes: Vec<usize>,
    activation: Activation,
    params: Vec<f64>,
}

impl TryFrom<MlpRepr> for Mlp {
    type Error = MlpError;
    fn try_from(r: MlpRepr) -> Result<Self, MlpError> {
        Mlp::from_params(&r.sizes, r.activation, r.params)
    }
}

impl From<Mlp> for MlpRepr {
    fn from(m: Mlp) -> Self {
        MlpRepr {
            sizes: m.layout.sizes,
            activation: m.layout.activation,
            params: m.params,
        }
    }
}

impl Mlp {
    /// Network with PyTorch-default initialisation (see [`MlpLayout::init_params`]).
    /// Panics on invalid sizes (fewer than two, or a zero).
    pub fn new<R: Rng + ?Sized>(sizes: &[usize], activation: Activation, rng: &mut R) -> Self {
        Self::new_with_last_layer_scale(sizes, activation, 1.0, rng)
    }

    /// As [`Mlp::new`], with the last layer multiplied by `last_layer_scale` (policy: 0.01).
    pub fn new_with_last_layer_scale<R: Rng + ?Sized>(
        sizes: &[usize],
        activation: Activation,
        last_layer_scale: f64,
        rng: &mut R,
    ) -> Self {
        let layout = MlpLayout::new(sizes, activation).expect("valid layer sizes");
        let mut params = vec![0.0; layout.num_params()];
        layout.init_params(&mut params, last_layer_scale, rng);
        Self { layout, params }
    }

    /// Network with the given flat parameters (spec flattening order).
    pub fn from_params(
        sizes: &[usize],
        activation: Activation,
        params: Vec<f64>,
    ) -> Result<Self, MlpError> {
        let layout = MlpLayout::new(sizes, activation)?;
        if params.len() != layout.num_params() {
            return Err(MlpError::ParamLen {
                sizes: sizes.to_vec(),
                expected: layout.num_params(),
                got: params.len(),
            });
        }
        Ok(Self { layout, params })
    }

    /// Architecture and kernels.
    pub fn layout(&self) -> &MlpLayout {
        &self.layout
    }
    /// Layer sizes, input first.
    pub fn sizes(&self) -> &[usize] {
        self.layout.sizes()
    }
    /// Hidden nonlinearity.
    pub fn activation(&self) -> Activation {
        self.layout.activation()
    }
    /// Input width.
    pub fn input_dim(&self) -> usize {
        self.layout.input_dim()
    }
    /// Output width.
    pub fn output_dim(&self) -> usize {
        self.layout.output_dim()
    }
    /// Number of affine layers.
    pub fn num_layers(&self) -> usize {
        self.layout.num_layers()
    }
    /// Length of the flat parameter vector.
    pub fn num_params(&self) -> usize {
        self.params.len()
    }
    /// Flat parameters.
    pub fn params(&self) -> &[f64] {
        &self.params
    }
    /// Flat parameters, mutable (optimiser steps).
    pub fn params_mut(&mut self) -> &mut [f64] {
        &mut self.params
    }
    /// Overwrite the flat parameters (panics on a length mismatch).
    pub fn set_params(&mut self, params: &[f64]) {
        self.params.copy_from_slice(params);
    }
    /// Layer `l` (0-based).
    pub fn layer(&self, l: usize) -> LayerView<'_> {
        self.layout.layer(&self.params, l)
    }
    /// `Wˡ` (out × in, row-major) of layer `l`.
    pub fn weight(&self, l: usize) -> &[f64] {
        &self.params[self.layout.weight_range(l)]
    }
    /// `bˡ` of layer `l`.
    pub fn bias(&self, l: usize) -> &[f64] {
        &self.params[self.layout.bias_range(l)]
    }
    /// Mutable `Wˡ`.
    pub fn weight_mut(&mut self, l: usize) -> &mut [f64] {
        let r = self.layout.weight_range(l);
        &mut self.params[r]
    }
    /// Mutable `bˡ`.
    pub fn bias_mut(&mut self, l: usize) -> &mut [f64] {
        let r = self.layout.bias_range(l);
        &mut self.params[r]
    }
    /// Choose the matrix-multiply implementation (benchmarks).
    pub fn set_matmul_path(&mut self, path: MatmulPath) {
        self.layout.set_matmul_path(path);
    }

    /// Single input → output, allocation-free for hidden widths ≤ 256.
    pub fn forward_single(&self, input: &[f64], out: &mut [f64]) {
        self.layout.forward_single(&self.params, input, out);
    }
    /// Batched forward (see [`MlpLayout::forward`]).
    pub fn forward<'w>(&self, input: &[f64], ws: &'w mut MlpWorkspace) -> &'w [f64] {
        self.layout.forward(&self.params, input, ws)
    }
    /// Inference-only batched forward into `out` (see [`MlpLayout::predict`]).
    pub fn predict(&self, input: &[f64], out: &mut [f64], ws: &mut MlpWorkspace) {
        self.layout.predict(&self.params, input, out, ws);
    }
    /// Batched backward, overwriting `grad` (see [`MlpLayout::backward_overwrite`]).
    pub fn backward_overwrite(
        &self,
        ws: &mut MlpWorkspace,
        dout: &[f64],
        grad: &mut [f64],
        dinput: Option<&mut [f64]>,
    ) {
        self.layout
            .backward_overwrite(&self.params, ws, dout, grad, dinput);
    }
    /// Batched backward, accumulating into `grad` (see [`MlpLayout::backward`]).
    pub fn backward(
        &self,
        ws: &mut MlpWorkspace,
        dout: &[f64],
        grad: &mut [f64],
        dinput: Option<&mut [f64]>,
    ) {
        self.layout.backward(&self.params, ws, dout, grad, dinput);
    }
    /// Forward-mode JVP (see [`MlpLayout::jvp`]).
    pub fn jvp(&self, ws: &mut MlpWorkspace, tangent: &[f64], out: &mut [f64]) {
        self.layout.jvp(&self.params, ws, tangent, out);
    }
}
