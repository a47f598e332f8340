//! The inverse model's minibatch gradient in f64 (`mse_grad`) against f32 (`mse_grad_f32`),
//! single thread, at the spec's 256 × 256 ReLU and the fidelity setting's 64 × 64 tanh, batch
//! 256 (issue 18). Every kernel path the CPU has, each in a child process.
//!
//! `cargo run --release -p soil-nn --example bench_mse32`

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;
use soil_nn::{
    mse_grad, mse_grad_f32, Activation, Mlp, MseReduction, MseWorkspace, MseWorkspaceF32,
};
use std::time::Instant;

/// Best of `reps` mean times (µs) of `n` calls.
fn best_us(reps: usize, n: usize, mut f: impl FnMut()) -> f64 {
    f();
    (0..reps)
        .map(|_| {
            let t = Instant::now();
            for _ in 0..n {
                f();
            }
            t.elapsed().as_secs_f64() * 1e6 / n as f64
        })
        .fold(f64::INFINITY, f64::min)
}

fn main() {
    if soil_nn::cpu::rerun_on_every_path() {
        return;
    }
    let mut r = Pcg64::seed_from_u64(1);
    println!("| network | batch | f64 µs | f32 µs | f64 / f32 |");
    println!("|---|---:|---:|---:|---:|");
    for (sizes, act, name) in [
        (
            vec![117, 256, 256, 28],
            Activation::Relu,
            "door 117→256→256→28 ReLU",
        ),
        (
            vec![90, 64, 64, 30],
            Activation::Tanh,
            "relocate hand 90→64→64→30 tanh",
        ),
    ] {
        let bsz = 256;
        let net = Mlp::new(&sizes, act, &mut r);
        let x: Vec<f64> = (0..bsz * sizes[0])
            .map(|_| r.random_range(-2.0..2.0))
            .collect();
        let y: Vec<f64> = (0..bsz * sizes[3])
            .map(|_| r.random_range(-1.0..1.0))
            .collect();
        let (mut w64, mut w32) = (MseWorkspace::new(), MseWorkspaceF32::new());
        let t64 = best_us(5, 50, || {
            std::hint::black_box(mse_grad(
                &net,
                &x,
                &y,
                MseReduction::MeanOverBatch,
                &mut w64,
            ));
        });
        let t32 = best_us(5, 50, || {
            std::hint::black_box(mse_grad_f32(
                &net,
                &x,
                &y,
                MseReduction::MeanOverBatch,
                &mut w32,
            ));
        });
        println!(
            "| {name} | {bsz} | {t64:.0} | {t32:.0} | {:.2} |",
            t64 / t32
        );
    }
}
