//! Dense networks, Adam and the Gaussian MLP policy (algorithms spec §1), in f64.
//!
//! * [`mlp`]: [`Mlp`] / [`MlpLayout`] — flat parameters, batched forward/backward, JVP.
//! * [`adam`]: [`Adam`] with optional L2 weight decay.
//! * [`policy`]: [`GaussianPolicy`] (§1), likelihoods, KL, ∇ log π, Fisher-vector product (§5.2),
//!   BC gradients (§6.2), the expert JSON format.
//! * [`value`]: an MSE regression step for an [`Mlp`].

pub mod adam;
mod kernels;
pub mod mlp;
pub mod policy;
pub mod value;

pub use adam::Adam;
pub use mlp::{Activation, LayerView, MatmulPath, Mlp, MlpError, MlpLayout, MlpWorkspace};
pub use policy::{FisherOperator, GaussianPolicy, LayerJson, PolicyError, PolicyJson};
pub use value::{mse_grad, mse_step, MseReduction, MseWorkspace};

/// Vectorised tanh used by the networks (≈ 2 ulp from `f64::tanh`).
pub use kernels::tanh;
