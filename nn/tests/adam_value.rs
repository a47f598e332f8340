//! Adam (PyTorch semantics, optional L2 weight decay) and the MSE regression helper.

mod common;
use common::*;
use soil_nn::{mse_grad, mse_step, Activation, Adam, Mlp, MseReduction, MseWorkspace};

#[test]
fn adam_minimises_a_quadratic() {
    // f(x) = ½ Σ a_i (x_i − c_i)²
    let a = [1.0, 10.0, 0.1, 3.0];
    let c = [0.5, -2.0, 3.0, 0.0];
    let mut x = vec![0.0; 4];
    let mut opt = Adam::new(4, 0.05);
    for _ in 0..5000 {
        let g: Vec<f64> = (0..4).map(|i| a[i] * (x[i] - c[i])).collect();
        opt.step(&mut x, &g);
    }
    for i in 0..4 {
        assert!((x[i] - c[i]).abs() < 1e-3, "x[{i}] = {} vs {}", x[i], c[i]);
    }
    assert_eq!(opt.steps(), 5000);
}

#[test]
fn adam_first_steps_follow_the_pytorch_formula() {
    let mut p = vec![1.0, -2.0, 0.5];
    let g1 = [0.3, -4.0, 1e-3];
    let g2 = [-0.1, 2.0, 0.2];
    let lr = 1e-2;
    let mut opt = Adam::new(3, lr);
    opt.step(&mut p, &g1);
    // t = 1: m̂ = g, v̂ = g² → Δ = −lr·g/(|g| + ε·…) ≈ −lr·sign(g)
    let want1: Vec<f64> = [1.0, -2.0, 0.5]
        .iter()
        .zip(&g1)
        .map(|(p, g): (&f64, &f64)| {
            p - lr * 0.1 * g / 0.1 / ((0.001 * g * g).sqrt() / 0.001f64.sqrt() + 1e-8)
        })
        .collect();
    for i in 0..3 {
        assert!((p[i] - want1[i]).abs() < 1e-15, "{} vs {}", p[i], want1[i]);
        assert!((p[i] - ([1.0, -2.0, 0.5][i] - lr * g1[i].signum())).abs() < 1e-7);
    }
    opt.step(&mut p, &g2);
    for i in 0..3 {
        let m = 0.9 * (0.1 * g1[i]) + 0.1 * g2[i];
        let v = 0.999 * (0.001 * g1[i] * g1[i]) + 0.001 * g2[i] * g2[i];
        let step = lr / (1.0 - 0.81);
        let want = want1[i] - step * m / (v.sqrt() / (1.0f64 - 0.999 * 0.999).sqrt() + 1e-8);
        assert!((p[i] - want).abs() < 1e-15);
    }
}

#[test]
fn weight_decay_shrinks_parameters() {
    let start = vec![1.0, -2.0, 0.5, -0.35];
    let mut p = start.clone();
    let mut opt = Adam::new(4, 1e-2).with_weight_decay(1e-3);
    let zero = [0.0; 4];
    let mut prev = p.clone();
    // Adam's normalised step is ≈ lr per iteration: 20 steps stay on the same side of 0
    for _ in 0..20 {
        opt.step(&mut p, &zero);
        for i in 0..4 {
            assert!(
                p[i].abs() < prev[i].abs() && p[i].signum() == start[i].signum(),
                "param {i} did not shrink"
            );
        }
        prev.copy_from_slice(&p);
    }
    // without decay a zero gradient leaves the parameters alone
    let mut q = start.clone();
    let mut plain = Adam::new(4, 1e-2);
    plain.step(&mut q, &zero);
    assert_eq!(q, start);
    // decay adds wd·θ to the gradient (classic L2, not decoupled AdamW)
    let mut r1 = start.clone();
    let mut r2 = start.clone();
    let g = [0.2, 0.1, -0.3, 0.05];
    let mut o1 = Adam::new(4, 1e-2).with_weight_decay(0.1);
    let mut o2 = Adam::new(4, 1e-2);
    o1.step(&mut r1, &g);
    let g_l2: Vec<f64> = g.iter().zip(&start).map(|(g, p)| g + 0.1 * p).collect();
    o2.step(&mut r2, &g_l2);
    assert_eq!(r1, r2);
}

#[test]
fn adam_state_round_trips_through_serde() {
    let mut p = vec![0.3, -0.7];
    let mut opt = Adam::new(2, 1e-2).with_weight_decay(1e-3);
    for k in 0..7 {
        let g = [p[0] - 1.0 + k as f64 * 0.01, p[1] * 2.0];
        opt.step(&mut p, &g);
    }
    let saved = serde_json::to_string(&opt).unwrap();
    let mut restored: Adam = serde_json::from_str(&saved).unwrap();
    assert_eq!(restored, opt);
    let mut p2 = p.clone();
    let g = [0.1, -0.2];
    opt.step(&mut p, &g);
    restored.step(&mut p2, &g);
    assert_eq!(p, p2);
}

#[test]
fn mse_gradient_matches_finite_differences() {
    for (red, out) in [
        (MseReduction::MeanOverElements, 1usize),
        (MseReduction::MeanOverBatch, 3),
    ] {
        let mut r = rng(301);
        let mut net = Mlp::new(&[5, 7, out], Activation::Relu, &mut r);
        let p = uniform_vec(&mut r, net.num_params(), -1.0, 1.0);
        net.set_params(&p);
        let x = uniform_vec(&mut r, 9 * 5, -1.0, 1.0);
        let t = uniform_vec(&mut r, 9 * out, -1.0, 1.0);
        let mut ws = MseWorkspace::new();
        let loss = mse_grad(&net, &x, &t, red, &mut ws);
        let g = ws.grad().to_vec();
        let mut probe = net.clone();
        let mut ws2 = MseWorkspace::new();
        let fd = fd_grad(&p, 1e-6, |q| {
            probe.set_params(q);
            mse_grad(&probe, &x, &t, red, &mut ws2)
        });
        assert_close(&format!("{red:?}"), &g, &fd, 1e-6);
        let mut y = vec![0.0; out];
        let mut direct = 0.0;
        for i in 0..9 {
            net.forward_single(&x[i * 5..(i + 1) * 5], &mut y);
            direct += y
                .iter()
                .zip(&t[i * out..(i + 1) * out])
                .map(|(a, b)| (a - b) * (a - b))
                .sum::<f64>();
        }
        let denom = if red == MseReduction::MeanOverElements {
            (9 * out) as f64
        } else {
            9.0
        };
        assert!((loss - direct / denom).abs() < 1e-14);
    }
}

#[test]
fn mse_steps_fit_a_smooth_function() {
    let mut r = rng(311);
    let mut net = Mlp::new(&[2, 32, 32, 1], Activation::Relu, &mut r);
    let mut opt = Adam::new(net.num_params(), 3e-3).with_weight_decay(1e-4);
    let x = uniform_vec(&mut r, 256 * 2, -1.0, 1.0);
    let t: Vec<f64> = x
        .chunks_exact(2)
        .map(|v| (2.0 * v[0]).sin() + v[1] * v[1])
        .collect();
    let mut ws = MseWorkspace::new();
    let first = mse_grad(&net, &x, &t, MseReduction::MeanOverElements, &mut ws);
    let mut last = first;
    for _ in 0..1500 {
        last = mse_step(
            &mut net,
            &mut opt,
            &x,
            &t,
            MseReduction::MeanOverElements,
            &mut ws,
        );
    }
    assert!(last < 0.05 * first, "loss {first} → {last}");
}
