//! The f32 MSE gradient (`mse_grad_f32`, the inverse model's training) against the f64 one.
//! Run under every kernel path (`SOIL_KERNEL`, see `deploy/test.sh`): the tolerance holds for
//! whichever build the CPU or the variable picks.

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;
use soil_nn::{
    mse_grad, mse_grad_f32, Activation, Mlp, MseReduction, MseWorkspace, MseWorkspaceF32,
};

fn randv(r: &mut Pcg64, n: usize, scale: f64) -> Vec<f64> {
    (0..n).map(|_| r.random_range(-scale..scale)).collect()
}

/// Max |a − b| / max |b|.
fn rel_err(a: &[f64], b: &[f64]) -> f64 {
    let scale = b.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
        / scale.max(1e-300)
}

fn check(sizes: &[usize], act: Activation, bsz: usize, reduction: MseReduction, seed: u64) {
    let mut r = Pcg64::seed_from_u64(seed);
    let net = Mlp::new(sizes, act, &mut r);
    let (n0, nout) = (sizes[0], *sizes.last().unwrap());
    let x = randv(&mut r, bsz * n0, 2.0);
    let y = randv(&mut r, bsz * nout, 1.0);
    let mut ws64 = MseWorkspace::new();
    let l64 = mse_grad(&net, &x, &y, reduction, &mut ws64);
    let mut ws32 = MseWorkspaceF32::new();
    let l32 = mse_grad_f32(&net, &x, &y, reduction, &mut ws32);
    let what = format!("{sizes:?} {act:?} batch {bsz} {reduction:?}");
    assert!(
        ((l32 - l64) / l64).abs() < 1e-5,
        "{what}: loss {l32} against {l64}"
    );
    let e = rel_err(ws32.grad(), ws64.grad());
    assert!(
        e < 1e-4,
        "{what}: gradient off by {e:e} of its largest entry"
    );
    // and again with the same workspace (buffers reused, nothing left over)
    let again = mse_grad_f32(&net, &x, &y, reduction, &mut ws32);
    assert_eq!(
        again.to_bits(),
        l32.to_bits(),
        "{what}: a second call differs"
    );
}

#[test]
fn the_f32_gradient_is_the_f64_one_to_f32_precision() {
    // Widths off every tile size (4 rows; 16 and 32 columns), the inverse model's two sizes,
    // a linear model and one sample.
    for (i, sizes) in [
        vec![90, 64, 64, 30],
        vec![117, 256, 256, 28],
        vec![7, 33, 17, 5],
        vec![5, 3],
        vec![1, 1, 1],
    ]
    .iter()
    .enumerate()
    {
        for act in [Activation::Tanh, Activation::Relu] {
            for bsz in [1, 3, 37, 256] {
                check(
                    sizes,
                    act,
                    bsz,
                    MseReduction::MeanOverBatch,
                    i as u64 * 10 + bsz as u64,
                );
            }
        }
    }
    check(
        &[9, 20, 4],
        Activation::Tanh,
        50,
        MseReduction::MeanOverElements,
        99,
    );
}

#[test]
fn an_f32_step_breaks_if_the_backward_pass_is_wrong() {
    // The same check must catch a wrong gradient: perturb one weight's gradient on purpose by
    // comparing against a net whose last layer differs.
    let mut r = Pcg64::seed_from_u64(5);
    let net = Mlp::new(&[6, 8, 3], Activation::Tanh, &mut r);
    let mut other = net.clone();
    other.params_mut()[0] += 0.5;
    let x = randv(&mut r, 10 * 6, 1.0);
    let y = randv(&mut r, 10 * 3, 1.0);
    let mut ws64 = MseWorkspace::new();
    mse_grad(&other, &x, &y, MseReduction::MeanOverBatch, &mut ws64);
    let mut ws32 = MseWorkspaceF32::new();
    mse_grad_f32(&net, &x, &y, MseReduction::MeanOverBatch, &mut ws32);
    assert!(rel_err(ws32.grad(), ws64.grad()) > 1e-3);
}

#[test]
fn an_empty_batch_gives_zero_loss_and_gradient() {
    let mut r = Pcg64::seed_from_u64(1);
    let net = Mlp::new(&[4, 5, 2], Activation::Relu, &mut r);
    let mut ws = MseWorkspaceF32::new();
    assert_eq!(
        mse_grad_f32(&net, &[], &[], MseReduction::MeanOverBatch, &mut ws),
        0.0
    );
    assert!(ws.grad().iter().all(|&g| g == 0.0) && ws.grad().len() == net.num_params());
}
