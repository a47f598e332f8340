//! Returns, GAE and advantage normalization (algorithms §3).

/// `R_t = Σ_{t'≥t} γ^{t'−t} r_{t'}` within one path, no bootstrap (§3.1): the value targets.
pub fn discounted_returns(rewards: &[f64], gamma: f64) -> Vec<f64> {
    let mut out = vec![0.0; rewards.len()];
    let mut acc = 0.0;
    for t in (0..rewards.len()).rev() {
        acc = rewards[t] + gamma * acc;
        out[t] = acc;
    }
    out
}

/// The value after the last step, `b_T` (§3.3): 0 for a terminal path, else mjrl repeats the
/// last prediction (s_T is never evaluated). mjrl marks time-limit ends terminal (§2).
pub fn terminal_value(values: &[f64], terminal: bool) -> f64 {
    if terminal {
        0.0
    } else {
        values.last().copied().unwrap_or(0.0)
    }
}

/// GAE (§3.4): `δ_t = r_t + γ b_{t+1} − b_t`, `A_t = Σ_l (γλ)^l δ_{t+l}` within the path.
pub fn gae(rewards: &[f64], values: &[f64], b_end: f64, gamma: f64, lambda: f64) -> Vec<f64> {
    assert_eq!(rewards.len(), values.len());
    let mut adv = vec![0.0; rewards.len()];
    let mut acc = 0.0;
    let mut next = b_end;
    for t in (0..rewards.len()).rev() {
        let delta = rewards[t] + gamma * next - values[t];
        acc = delta + gamma * lambda * acc;
        adv[t] = acc;
        next = values[t];
    }
    adv
}

/// Mean and population standard deviation.
pub fn mean_std(x: &[f64]) -> (f64, f64) {
    let n = x.len().max(1) as f64;
    let mean = x.iter().sum::<f64>() / n;
    let var = x.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / n;
    (mean, var.sqrt())
}

/// `Â = (A − mean(A)) / (std(A) + 1e-6)` over the whole batch (§3.6).
pub fn normalize(adv: &mut [f64]) {
    let (mean, std) = mean_std(adv);
    for a in adv.iter_mut() {
        *a = (*a - mean) / (std + 1e-6);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn returns_by_hand() {
        let r = discounted_returns(&[1.0, 2.0, 3.0], 0.5);
        assert_eq!(r, vec![1.0 + 0.5 * (2.0 + 0.5 * 3.0), 2.0 + 0.5 * 3.0, 3.0]);
    }

    #[test]
    fn gae_lambda_one_is_return_minus_baseline_and_zero_is_td() {
        let (r, v) = ([1.0, -2.0, 0.5, 4.0], [0.3, 0.1, -0.2, 0.7]);
        let g = 0.9;
        let a1 = gae(&r, &v, 0.0, g, 1.0);
        let ret = discounted_returns(&r, g);
        for t in 0..4 {
            assert!((a1[t] - (ret[t] - v[t])).abs() < 1e-12);
        }
        let a0 = gae(&r, &v, 5.0, g, 0.0);
        assert!((a0[3] - (4.0 + g * 5.0 - 0.7)).abs() < 1e-12);
        assert!((a0[1] - (-2.0 + g * -0.2 - 0.1)).abs() < 1e-12);
    }

    #[test]
    fn normalized_advantages_have_zero_mean_unit_std() {
        let mut a = vec![1.0, 2.0, 3.0, 10.0];
        normalize(&mut a);
        let (m, s) = mean_std(&a);
        assert!(m.abs() < 1e-12 && (s - 1.0).abs() < 1e-5);
        assert_eq!(terminal_value(&[1.0, 2.0], true), 0.0);
        assert_eq!(terminal_value(&[1.0, 2.0], false), 2.0);
    }
}
