//! Conjugate gradient for `A x = b` with A symmetric positive definite, given as a product
//! (algorithms §5.3: x₀ = 0, at most `iters` iterations, stop when rᵀr < `tol`, no
//! preconditioner).

pub fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Returns x and the number of iterations run.
pub fn solve(
    mut apply: impl FnMut(&[f64], &mut [f64]),
    b: &[f64],
    iters: usize,
    tol: f64,
) -> (Vec<f64>, usize) {
    let n = b.len();
    let mut x = vec![0.0; n];
    let mut r = b.to_vec();
    let mut p = b.to_vec();
    let mut z = vec![0.0; n];
    let mut rr = dot(&r, &r);
    let mut done = 0;
    for _ in 0..iters {
        if rr < tol {
            break;
        }
        apply(&p, &mut z);
        let alpha = rr / dot(&p, &z);
        for i in 0..n {
            x[i] += alpha * p[i];
            r[i] -= alpha * z[i];
        }
        let rr_new = dot(&r, &r);
        let mu = rr_new / rr;
        for i in 0..n {
            p[i] = r[i] + mu * p[i];
        }
        rr = rr_new;
        done += 1;
    }
    (x, done)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_a_dense_solve() {
        // A = Mᵀ M + I (SPD), 6×6; CG in exact arithmetic converges in n steps.
        let n = 6;
        let m: Vec<f64> = (0..n * n)
            .map(|i| ((i * 7919) % 13) as f64 / 13.0 - 0.4)
            .collect();
        let mut a = vec![0.0; n * n];
        for i in 0..n {
            for j in 0..n {
                a[i * n + j] = (0..n).map(|k| m[k * n + i] * m[k * n + j]).sum::<f64>()
                    + if i == j { 1.0 } else { 0.0 };
            }
        }
        let b: Vec<f64> = (0..n).map(|i| i as f64 - 2.5).collect();
        let (x, _) = solve(
            |v, out| {
                for i in 0..n {
                    out[i] = (0..n).map(|j| a[i * n + j] * v[j]).sum();
                }
            },
            &b,
            50,
            1e-20,
        );
        let dense = nalgebra::DMatrix::from_row_slice(n, n, &a)
            .lu()
            .solve(&nalgebra::DVector::from_column_slice(&b))
            .unwrap();
        for i in 0..n {
            assert!((x[i] - dense[i]).abs() < 1e-9, "{x:?} vs {dense}");
        }
    }

    #[test]
    fn stops_on_the_absolute_tolerance() {
        let (x, iters) = solve(|v, out| out.copy_from_slice(v), &[1e-6, 0.0], 10, 1e-10);
        assert_eq!(
            iters, 0,
            "rᵀr = 1e-12 < 1e-10 stops before the first iteration"
        );
        assert_eq!(x, vec![0.0, 0.0]);
    }
}
