//! Generic MSE regression step for an [`Mlp`] (value baseline §4, inverse model §9.2).
//! The baseline itself (features, minibatching) lives in the learner crate.

use crate::adam::Adam;
use crate::aligned::AlignedVec;
use crate::mlp::{Mlp, MlpWorkspace};

/// How the squared error is averaged.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MseReduction {
    /// Mean over every element (batch × outputs): PyTorch `MSELoss` (value baseline, §4).
    MeanOverElements,
    /// Sum over outputs, mean over the batch: `mean_i ‖y_i − t_i‖²` (inverse model, §9.2).
    MeanOverBatch,
}

/// Reusable buffers for [`mse_grad`] / [`mse_step`].
#[derive(Clone, Debug, Default)]
pub struct MseWorkspace {
    /// Forward/backward buffers.
    pub mlp: MlpWorkspace,
    dout: AlignedVec,
    /// Line-aligned: the backward pass stores into it with full-width vector stores.
    grad: AlignedVec,
}

impl MseWorkspace {
    /// Empty workspace.
    pub fn new() -> Self {
        Self::default()
    }
    /// Gradient of the last [`mse_grad`] / [`mse_step`] call.
    pub fn grad(&self) -> &[f64] {
        &self.grad
    }
}

/// Loss of `net` on (`input` batch × n_in, `targets` batch × n_out) and its gradient, written
/// (not accumulated) into `ws.grad()`.
pub fn mse_grad(
    net: &Mlp,
    input: &[f64],
    targets: &[f64],
    reduction: MseReduction,
    ws: &mut MseWorkspace,
) -> f64 {
    let bsz = input.len() / net.input_dim().max(1);
    let out = net.forward(input, &mut ws.mlp);
    assert_eq!(out.len(), targets.len(), "target length");
    if bsz == 0 {
        ws.grad.resize(net.num_params());
        ws.grad.fill(0.0);
        return 0.0;
    }
    let denom = match reduction {
        MseReduction::MeanOverElements => targets.len() as f64,
        MseReduction::MeanOverBatch => bsz as f64,
    };
    ws.dout.resize(out.len());
    let mut loss = 0.0;
    for ((&y, &t), dl) in out.iter().zip(targets).zip(ws.dout.iter_mut()) {
        let d = y - t;
        loss += d * d;
        *dl = 2.0 * d / denom;
    }
    ws.grad.resize(net.num_params());
    net.backward_overwrite(&mut ws.mlp, &ws.dout, &mut ws.grad, None);
    loss / denom
}

/// One optimiser step on the MSE loss; returns the loss before the step.
pub fn mse_step(
    net: &mut Mlp,
    opt: &mut Adam,
    input: &[f64],
    targets: &[f64],
    reduction: MseReduction,
    ws: &mut MseWorkspace,
) -> f64 {
    let loss = mse_grad(net, input, targets, reduction, ws);
    opt.step(net.params_mut(), &ws.grad);
    loss
}
