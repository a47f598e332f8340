//! Conjugate gradient for `A x = b` with A symmetric positive definite, given as a product
//! (algorithms §5.3: x₀ = 0, at most `iters` iterations, stop when rᵀr < `tol`, no
//! preconditioner). As mjrl's `cg_solve`, the tolerance is checked after each iteration, so
//! at least one runs (unless b is exactly zero, where the first step would divide 0 by 0).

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
    if rr == 0.0 {
        return (x, 0);
    }
    for _ in 0..iters {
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
        if rr < tol {
            break;
        }
    }
    (x, done)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_tolerance_is_checked_after_an_iteration_as_in_mjrl() {
        // A tolerance every residual meets: mjrl still takes one step.
        let a = [2.0, 0.0, 0.0, 3.0];
        let apply = |v: &[f64], out: &mut [f64]| {
            out[0] = a[0] * v[0] + a[1] * v[1];
            out[1] = a[2] * v[0] + a[3] * v[1];
        };
        let (x, it) = solve(apply, &[1.0, 1.0], 10, 1e300);
        assert_eq!(it, 1);
        assert!(x.iter().all(|v| *v > 0.0));
        assert_eq!(solve(apply, &[0.0, 0.0], 10, 1e-10), (vec![0.0, 0.0], 0));
    }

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
        // A = diag(1, 4): the first step leaves a residual, the second solves exactly.
        let apply = |v: &[f64], out: &mut [f64]| {
            out[0] = v[0];
            out[1] = 4.0 * v[1];
        };
        let (_, iters) = solve(apply, &[1.0, 1.0], 10, 1e-10);
        assert_eq!(iters, 2, "stops once rᵀr < 1e-10");
        let (_, iters) = solve(apply, &[1.0, 1.0], 10, 1e30);
        assert_eq!(
            iters, 1,
            "a met tolerance still takes the first iteration (mjrl)"
        );
    }
}
