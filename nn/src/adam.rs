//! Adam over a flat parameter slice (PyTorch `torch.optim.Adam` semantics, used by the value
//! baseline §4, BC §6.2, PPO §8 and the inverse model §9.2).

use serde::{Deserialize, Serialize};

/// Adam optimiser state and hyperparameters (serialisable for checkpoints).
///
/// One step with gradient g (PyTorch, non-AMSGrad): `g ← g + wd·θ` (classic L2, every
/// parameter including biases), `m ← β₁m + (1−β₁)g`, `v ← β₂v + (1−β₂)g²`,
/// `θ ← θ − (lr/(1−β₁ᵗ)) · m / (√v/√(1−β₂ᵗ) + ε)` (the division by √(1−β₂ᵗ) is done as a
/// multiplication by its reciprocal: ≤ 1 ulp from PyTorch's rounding, one division fewer).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Adam {
    /// Learning rate.
    pub lr: f64,
    /// β₁ (0.9).
    pub beta1: f64,
    /// β₂ (0.999).
    pub beta2: f64,
    /// ε (1e-8).
    pub eps: f64,
    /// L2 coefficient added to the gradient (mjrl `reg_coef`; 0 = none).
    pub weight_decay: f64,
    m: Vec<f64>,
    v: Vec<f64>,
    t: u64,
}

impl Adam {
    /// Adam for `num_params` parameters with betas (0.9, 0.999), ε = 1e-8, no weight decay.
    pub fn new(num_params: usize, lr: f64) -> Self {
        Self {
            lr,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            weight_decay: 0.0,
            m: vec![0.0; num_params],
            v: vec![0.0; num_params],
            t: 0,
        }
    }

    /// Set the L2 weight decay.
    pub fn with_weight_decay(mut self, weight_decay: f64) -> Self {
        self.weight_decay = weight_decay;
        self
    }

    /// Number of steps taken.
    pub fn steps(&self) -> u64 {
        self.t
    }

    /// First-moment estimate m.
    pub fn first_moment(&self) -> &[f64] {
        &self.m
    }

    /// Second-moment estimate v.
    pub fn second_moment(&self) -> &[f64] {
        &self.v
    }

    /// Number of parameters this state is for.
    pub fn num_params(&self) -> usize {
        self.m.len()
    }

    /// Forget the moments and the step count.
    pub fn reset(&mut self) {
        self.m.fill(0.0);
        self.v.fill(0.0);
        self.t = 0;
    }

    /// One update of `params` with gradient `grad` (of the loss to minimise).
    pub fn step(&mut self, params: &mut [f64], grad: &[f64]) {
        assert_eq!(params.len(), self.m.len(), "Adam: parameter length");
        assert_eq!(grad.len(), self.m.len(), "Adam: gradient length");
        self.t += 1;
        let t = self.t as i32;
        let bc1 = 1.0 - self.beta1.powi(t);
        let inv_bc2_sqrt = 1.0 / (1.0 - self.beta2.powi(t)).sqrt();
        let step = self.lr / bc1;
        let hyper = [
            self.beta1,
            self.beta2,
            self.weight_decay,
            self.eps,
            step,
            inv_bc2_sqrt,
        ];
        crate::kernels::adam_update(params, grad, &mut self.m, &mut self.v, hyper);
    }
}
