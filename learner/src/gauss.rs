//! Gaussian formulas of §1.5 evaluated on precomputed mean actions, so that the logging after
//! an update (likelihood ratio, CPI surrogate, KL(old‖new)) needs one forward pass per policy
//! instead of one per quantity. They mirror `GaussianPolicy::log_likelihood` / `mean_kl`
//! (tested against them).

use soil_nn::policy::KL_EPS;
use soil_nn::GaussianPolicy;

/// Borrowed policy samples: `obs` (N × n) and `actions` (N × m), row-major.
#[derive(Clone, Copy, Debug)]
pub struct Samples<'a> {
    /// N × n.
    pub obs: &'a [f64],
    /// N × m.
    pub actions: &'a [f64],
}

impl<'a> Samples<'a> {
    /// Samples from row-major slices.
    pub fn new(obs: &'a [f64], actions: &'a [f64]) -> Self {
        Self { obs, actions }
    }
    /// Number of rows, given the action dimension.
    pub fn len(&self, act_dim: usize) -> usize {
        self.actions.len() / act_dim.max(1)
    }
}

/// The policy's mean actions, ℓ and log π on `s` (§1.5), at its current θ.
#[derive(Clone, Debug, Default)]
pub struct Snapshot {
    /// N × m mean actions.
    pub means: Vec<f64>,
    /// ℓ.
    pub log_std: Vec<f64>,
    /// N log-likelihoods of the sampled actions.
    pub log_lik: Vec<f64>,
}

impl Snapshot {
    /// Evaluate `policy` on the samples (one batched forward pass).
    pub fn take(policy: &GaussianPolicy, s: Samples<'_>) -> Self {
        let mut snap = Snapshot::default();
        snap.retake(policy, s);
        snap
    }

    /// As [`Snapshot::take`], reusing the buffers.
    pub fn retake(&mut self, policy: &GaussianPolicy, s: Samples<'_>) {
        let m = policy.act_dim();
        let n = s.len(m);
        self.means.resize(n * m, 0.0);
        policy.means(s.obs, &mut self.means);
        self.fill_from_means(policy.log_std(), s.actions);
    }

    /// With `means` already set (e.g. from a cached forward pass): ℓ and log π of `actions`.
    pub fn fill_from_means(&mut self, log_std: &[f64], actions: &[f64]) {
        self.log_std.clear();
        self.log_std.extend_from_slice(log_std);
        self.log_lik
            .resize(self.means.len() / log_std.len().max(1), 0.0);
        log_lik_from_means(&self.means, &self.log_std, actions, &mut self.log_lik);
    }
}

/// `log π(a|s) = −½ Σ_j ((a_j − μ_j)/σ_j)² − Σ_j ℓ_j − (m/2) log 2π` for every row (§1.5).
pub fn log_lik_from_means(means: &[f64], log_std: &[f64], actions: &[f64], out: &mut [f64]) {
    let m = log_std.len();
    let sigma: Vec<f64> = log_std.iter().map(|l| l.exp()).collect();
    let c = log_std.iter().sum::<f64>() + 0.5 * m as f64 * (2.0 * std::f64::consts::PI).ln();
    for ((o, mu), a) in out
        .iter_mut()
        .zip(means.chunks_exact(m))
        .zip(actions.chunks_exact(m))
    {
        let mut q = 0.0;
        for j in 0..m {
            let u = (a[j] - mu[j]) / sigma[j];
            q += u * u;
        }
        *o = -0.5 * q - c;
    }
}

/// mean_i KL(π_old ‖ π_new) with the §1.5 formula
/// `Σ_j [((μ_old − μ_new)² + σ_old² − σ_new²)/(2σ_new² + 1e-8) + ℓ_new − ℓ_old]`.
pub fn mean_kl(old: &Snapshot, new: &Snapshot) -> f64 {
    let m = old.log_std.len();
    let n = old.means.len() / m.max(1);
    if n == 0 {
        return 0.0;
    }
    let var_old: Vec<f64> = old.log_std.iter().map(|l| l.exp() * l.exp()).collect();
    let var_new: Vec<f64> = new.log_std.iter().map(|l| l.exp() * l.exp()).collect();
    let mut total = 0.0;
    for (mo, mn) in old.means.chunks_exact(m).zip(new.means.chunks_exact(m)) {
        let mut kl = 0.0;
        for j in 0..m {
            let d = mo[j] - mn[j];
            kl += (d * d + var_old[j] - var_new[j]) / (2.0 * var_new[j] + KL_EPS) + new.log_std[j]
                - old.log_std[j];
        }
        total += kl;
    }
    total / n as f64
}

/// CPI surrogate (§5.1) `(1/N) Σ_i LR_i Â_i`, `LR = exp(log π_new − log π_old)`.
pub fn cpi_surrogate(old: &Snapshot, new: &Snapshot, adv: &[f64]) -> f64 {
    let n = adv.len();
    if n == 0 {
        return 0.0;
    }
    let s: f64 = old
        .log_lik
        .iter()
        .zip(&new.log_lik)
        .zip(adv)
        .map(|((lo, ln), a)| (ln - lo).exp() * a)
        .sum();
    s / n as f64
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64;

    #[test]
    fn match_the_policy_log_likelihood_and_kl() {
        let mut rng = Pcg64::seed_from_u64(3);
        let mut p = GaussianPolicy::new(4, 3, &[8, 8], -0.2, &mut rng);
        p.set_transforms(
            &[0.1, 0.0, -0.3, 0.2],
            &[1.0, 0.5, 2.0, 1.0],
            &[0.1, -0.1, 0.0],
            &[0.5, 1.5, 1.0],
        )
        .unwrap();
        let obs: Vec<f64> = (0..50 * 4).map(|_| rng.random_range(-1.0..1.0)).collect();
        let act: Vec<f64> = (0..50 * 3).map(|_| rng.random_range(-1.0..1.0)).collect();
        let s = Samples::new(&obs, &act);
        let old = Snapshot::take(&p, s);
        let ll = p.log_likelihood(&obs, &act);
        for (a, b) in old.log_lik.iter().zip(&ll) {
            assert!((a - b).abs() < 1e-12 * b.abs().max(1.0));
        }
        let old_params = p.params().to_vec();
        let th: Vec<f64> = old_params
            .iter()
            .map(|x| x + 0.05 * rng.random_range(-1.0..1.0))
            .collect();
        p.set_params(&th);
        let new = Snapshot::take(&p, s);
        let want = p.mean_kl_from_params(&old_params, &obs);
        let got = mean_kl(&old, &new);
        assert!(
            want > 0.0 && (got - want).abs() < 1e-12 * want,
            "{got} vs {want}"
        );
        assert!((cpi_surrogate(&old, &old, &[1.0; 50]) - 1.0).abs() < 1e-15);
    }
}
