//! h_φ recovers the inverse of a known linear system s' = A s + B a (algorithms spec §9.2).

mod common;
use common::LinearSystem;
use soil_inverse::{InverseConfig, InverseTrainer, Precision};

#[test]
fn recovers_the_inverse_of_a_linear_system() {
    recovers(Precision::F64);
}

/// The f32 training pass (issue 18) learns the same inverse to the same accuracy.
#[test]
fn recovers_the_inverse_of_a_linear_system_in_f32() {
    recovers(Precision::F32);
}

fn recovers(precision: Precision) {
    let sys = LinearSystem::new(8, 4, 11);
    let cfg = InverseConfig {
        hidden_sizes: vec![64, 64],
        n_inv: 600,
        batch_size: 128,
        precision,
        ..Default::default()
    };
    let mut tr = InverseTrainer::new(cfg, 8, 4, 1).unwrap();
    let demos = sys.demos(&[60, 45, 80], 999); // held out: never in the buffer
    let mut last = None;
    for it in 0..6 {
        let batch = sys.batch(it, 20, 50, 100 + it as u64);
        let (labels, stats) = tr.iteration(&batch, &demos).unwrap();
        eprintln!("iteration {it}: {stats:?}");
        last = Some((labels, stats));
    }
    let (labels, stats) = last.unwrap();
    assert_eq!(labels.len(), 59 + 44 + 79);
    // Per-element MSE against the true actions vs the action variance (U[−1,1]: 1/3).
    let mse = stats.inv_err_demo.unwrap() / 4.0;
    assert!(mse < 1e-2 / 3.0, "per-element MSE {mse}");
    // The same held-out error computed directly from the labels.
    let mut direct = 0.0;
    let mut row = 0;
    for ep in &demos.episodes {
        let a = ep.actions.as_ref().unwrap();
        for t in 0..ep.len() - 1 {
            for j in 0..4 {
                direct += (labels.actions[row * 4 + j] - a[t * 4 + j]).powi(2);
            }
            row += 1;
        }
    }
    assert!((direct / (row * 4) as f64 - mse).abs() < 1e-12);
}
