//! Finite-difference checks of the MLP backward pass and JVP, and agreement between paths.

mod common;
use common::*;
use soil_nn::{Activation, MatmulPath, Mlp, MlpWorkspace};

const PATHS: [MatmulPath; 3] = [MatmulPath::Auto, MatmulPath::Gemm, MatmulPath::Loops];

/// Random net with all parameters ~ U(−1, 1) (so no layer is near-linear or near-zero).
fn random_net(sizes: &[usize], act: Activation, seed: u64) -> Mlp {
    let mut r = rng(seed);
    let mut net = Mlp::new(sizes, act, &mut r);
    let p = uniform_vec(&mut r, net.num_params(), -1.0, 1.0);
    net.set_params(&p);
    net
}

/// L(θ, x) = Σ C ⊙ y(θ, x).
fn loss(net: &Mlp, x: &[f64], c: &[f64]) -> f64 {
    let mut ws = MlpWorkspace::new();
    net.forward(x, &mut ws)
        .iter()
        .zip(c)
        .map(|(y, c)| y * c)
        .sum()
}

fn check_backward(sizes: &[usize], act: Activation, batch: usize, seed: u64) {
    for path in PATHS {
        let mut net = random_net(sizes, act, seed);
        net.set_matmul_path(path);
        let mut r = rng(seed + 1);
        let x = uniform_vec(&mut r, batch * sizes[0], -1.5, 1.5);
        let c = uniform_vec(&mut r, batch * sizes[sizes.len() - 1], -1.0, 1.0);
        let mut ws = MlpWorkspace::new();
        net.forward(&x, &mut ws);
        let mut g = vec![0.0; net.num_params()];
        let mut dx = vec![0.0; x.len()];
        net.backward(&mut ws, &c, &mut g, Some(&mut dx));

        let p0 = net.params().to_vec();
        let mut probe = net.clone();
        let fd = fd_grad(&p0, 1e-6, |p| {
            probe.set_params(p);
            loss(&probe, &x, &c)
        });
        assert_close(&format!("dL/dθ {act:?} {path:?} {sizes:?}"), &g, &fd, 1e-6);
        let fdx = fd_grad(&x, 1e-6, |xx| loss(&net, xx, &c));
        assert_close(
            &format!("dL/dx {act:?} {path:?} {sizes:?}"),
            &dx,
            &fdx,
            1e-6,
        );

        // backward accumulates
        net.backward(&mut ws, &c, &mut g, None);
        let twice: Vec<f64> = fd.iter().map(|v| 2.0 * v).collect();
        assert_close("accumulated gradient", &g, &twice, 1e-6);
    }
}

#[test]
fn backward_matches_finite_differences_tanh() {
    check_backward(&[4, 5, 3, 2], Activation::Tanh, 7, 11);
    // wide enough for the gemm path to engage (all dims > 5, batch > 8)
    check_backward(&[7, 9, 8, 6], Activation::Tanh, 20, 12);
    check_backward(&[3, 2], Activation::Tanh, 5, 13);
}

#[test]
fn backward_matches_finite_differences_relu() {
    check_backward(&[4, 6, 5, 3], Activation::Relu, 9, 21);
    check_backward(&[7, 9, 8, 1], Activation::Relu, 20, 22);
}

#[test]
fn jvp_matches_finite_differences() {
    for act in [Activation::Tanh, Activation::Relu] {
        for (sizes, batch) in [(&[3usize, 3, 2][..], 5usize), (&[7, 9, 8, 6][..], 20)] {
            for path in PATHS {
                let mut net = random_net(sizes, act, 31);
                net.set_matmul_path(path);
                let mut r = rng(32);
                let x = uniform_vec(&mut r, batch * sizes[0], -1.5, 1.5);
                let v = uniform_vec(&mut r, net.num_params(), -1.0, 1.0);
                let mut ws = MlpWorkspace::new();
                net.forward(&x, &mut ws);
                let mut jv = vec![0.0; batch * sizes[sizes.len() - 1]];
                net.jvp(&mut ws, &v, &mut jv);
                let h = 1e-6;
                let p0 = net.params().to_vec();
                let mut probe = net.clone();
                let mut eval = |s: f64| {
                    let p: Vec<f64> = p0.iter().zip(&v).map(|(p, v)| p + s * v).collect();
                    probe.set_params(&p);
                    let mut w = MlpWorkspace::new();
                    probe.forward(&x, &mut w).to_vec()
                };
                let (yp, ym) = (eval(h), eval(-h));
                let fd: Vec<f64> = yp
                    .iter()
                    .zip(&ym)
                    .map(|(a, b)| (a - b) / (2.0 * h))
                    .collect();
                assert_close(&format!("JVP {act:?} {path:?} {sizes:?}"), &jv, &fd, 1e-6);
            }
        }
    }
}

#[test]
fn single_and_batched_forward_agree_and_match_a_naive_loop() {
    let sizes = [7, 9, 8, 6];
    let net = random_net(&sizes, Activation::Tanh, 41);
    let mut r = rng(42);
    let batch = 23;
    let x = uniform_vec(&mut r, batch * 7, -2.0, 2.0);
    let mut ws = MlpWorkspace::new();
    let y = net.forward(&x, &mut ws).to_vec();
    for i in 0..batch {
        // naive evaluation with libm tanh
        let mut h = x[i * 7..(i + 1) * 7].to_vec();
        for l in 0..net.num_layers() {
            let lv = net.layer(l);
            let mut z: Vec<f64> = (0..lv.n_out)
                .map(|o| {
                    lv.bias[o]
                        + (0..lv.n_in)
                            .map(|k| lv.weight[o * lv.n_in + k] * h[k])
                            .sum::<f64>()
                })
                .collect();
            if l + 1 < net.num_layers() {
                z.iter_mut().for_each(|v| *v = v.tanh());
            }
            h = z;
        }
        let mut single = vec![0.0; 6];
        net.forward_single(&x[i * 7..(i + 1) * 7], &mut single);
        for j in 0..6 {
            assert!((single[j] - h[j]).abs() < 1e-12, "single vs naive");
            assert!((y[i * 6 + j] - h[j]).abs() < 1e-12, "batched vs naive");
        }
    }
    // workspace reuse with a different batch size gives the same rows
    let y2 = net.forward(&x[..5 * 7], &mut ws).to_vec();
    assert_eq!(ws.batch(), 5);
    for k in 0..y2.len() {
        assert!((y2[k] - y[k]).abs() < 1e-13);
    }
}

#[test]
fn layer_views_follow_spec_flattening_order() {
    let net = random_net(&[3, 4, 2], Activation::Tanh, 51);
    let p = net.params();
    assert_eq!(net.num_params(), 3 * 4 + 4 + 4 * 2 + 2);
    assert_eq!(net.weight(0), &p[0..12]);
    assert_eq!(net.bias(0), &p[12..16]);
    assert_eq!(net.weight(1), &p[16..24]);
    assert_eq!(net.bias(1), &p[24..26]);
    // W¹ row-major (out × in): output 1 of layer 1 uses p[3..6]
    let x = [0.3, -0.2, 0.7];
    let mut ws = MlpWorkspace::new();
    net.forward(&x, &mut ws);
    let h1 = ws.activation(1)[1];
    let want = (p[12 + 1] + p[3] * x[0] + p[4] * x[1] + p[5] * x[2]).tanh();
    assert!((h1 - want).abs() < 1e-15);
}

#[test]
fn init_is_pytorch_default_with_last_layer_scale() {
    let mut r = rng(61);
    let net = Mlp::new_with_last_layer_scale(&[39, 32, 32, 28], Activation::Tanh, 0.01, &mut r);
    let b0 = 1.0 / 39f64.sqrt();
    let b1 = 1.0 / 32f64.sqrt();
    let l0 = net.weight(0).iter().chain(net.bias(0));
    assert!(l0.clone().all(|w| w.abs() <= b0));
    assert!(
        l0.map(|w| w.abs()).fold(0.0, f64::max) > 0.9 * b0,
        "uses the full range"
    );
    assert!(net.weight(1).iter().all(|w| w.abs() <= b1));
    let last = net.weight(2).iter().chain(net.bias(2));
    assert!(last.clone().all(|w| w.abs() <= 0.01 * b1));
    assert!(last.map(|w| w.abs()).fold(0.0, f64::max) > 0.009 * b1);
    // deterministic for a seed
    let again =
        Mlp::new_with_last_layer_scale(&[39, 32, 32, 28], Activation::Tanh, 0.01, &mut rng(61));
    assert_eq!(net.params(), again.params());
}

#[test]
fn serde_round_trip_and_validation() {
    let net = random_net(&[5, 4, 3], Activation::Relu, 71);
    let s = serde_json::to_string(&net).unwrap();
    let back: Mlp = serde_json::from_str(&s).unwrap();
    assert_eq!(back, net);
    let bad = s.replace("[5,4,3]", "[5,4,4]");
    let err = serde_json::from_str::<Mlp>(&bad).unwrap_err().to_string();
    assert!(err.contains("need 44") && err.contains("39"), "{err}");
    assert!(Mlp::from_params(&[3], Activation::Tanh, vec![]).is_err());
}

/// Batches larger than one block (CHUNK_ROWS) give the same results as block-by-block calls,
/// for forward, predict, backward, JVP and the fused JVP→backward.
#[test]
fn multi_block_batches_match_separate_blocks() {
    let rows = 3 * soil_nn::mlp::CHUNK_ROWS + 37;
    for (sizes, act) in [
        (&[7usize, 9, 8, 6][..], Activation::Tanh),
        (&[5, 12, 1][..], Activation::Relu),
    ] {
        for path in PATHS {
            let mut net = random_net(sizes, act, 81);
            net.set_matmul_path(path);
            let (n0, nl) = (sizes[0], sizes[sizes.len() - 1]);
            let mut r = rng(82);
            let x = uniform_vec(&mut r, rows * n0, -1.5, 1.5);
            let dout = uniform_vec(&mut r, rows * nl, -1.0, 1.0);
            let v = uniform_vec(&mut r, net.num_params(), -1.0, 1.0);
            let mut ws = MlpWorkspace::new();
            let y = net.forward(&x, &mut ws).to_vec();
            let mut g = vec![0.0; net.num_params()];
            let mut dx = vec![0.0; x.len()];
            net.backward(&mut ws, &dout, &mut g, Some(&mut dx));
            let mut g_over = vec![f64::NAN; net.num_params()];
            net.backward_overwrite(&mut ws, &dout, &mut g_over, None);
            assert_eq!(g_over, g, "backward_overwrite = backward into zeros");
            let mut jv = vec![0.0; rows * nl];
            net.jvp(&mut ws, &v, &mut jv);
            let mut gn = vec![0.0; net.num_params()];
            let mut scaled_rows = 0;
            net.layout()
                .jvp_backward(net.params(), &mut ws, &v, &mut gn, |r0, block| {
                    assert_eq!(r0, scaled_rows);
                    scaled_rows += block.len() / nl;
                    for q in block.iter_mut() {
                        *q *= 0.5;
                    }
                });
            assert_eq!(scaled_rows, rows);
            let mut pred = vec![0.0; rows * nl];
            net.predict(&x, &mut pred, &mut MlpWorkspace::new());
            assert_eq!(pred, y, "predict = forward");

            // reference: 10 separate small batches
            let (mut g2, mut gn2) = (vec![0.0; net.num_params()], vec![0.0; net.num_params()]);
            let step = 101;
            for s0 in (0..rows).step_by(step) {
                let s1 = (s0 + step).min(rows);
                let mut w = MlpWorkspace::new();
                let yb = net.forward(&x[s0 * n0..s1 * n0], &mut w).to_vec();
                for (a, b) in yb.iter().zip(&y[s0 * nl..s1 * nl]) {
                    assert!((a - b).abs() < 1e-13);
                }
                let mut dxb = vec![0.0; (s1 - s0) * n0];
                net.backward(&mut w, &dout[s0 * nl..s1 * nl], &mut g2, Some(&mut dxb));
                for (a, b) in dxb.iter().zip(&dx[s0 * n0..s1 * n0]) {
                    assert!((a - b).abs() < 1e-12);
                }
                let mut jb = vec![0.0; (s1 - s0) * nl];
                net.jvp(&mut w, &v, &mut jb);
                for (a, b) in jb.iter().zip(&jv[s0 * nl..s1 * nl]) {
                    assert!((a - b).abs() < 1e-12);
                }
                let half: Vec<f64> = jb.iter().map(|q| 0.5 * q).collect();
                net.backward(&mut w, &half, &mut gn2, None);
            }
            assert_close(&format!("multi-block backward {path:?}"), &g, &g2, 1e-12);
            assert_close(&format!("fused jvp_backward {path:?}"), &gn, &gn2, 1e-12);
        }
    }
}

/// Layer sizes come from checkpoints and policy files: sizes whose products overflow a usize
/// (found by the fuzzer in a learner checkpoint's baseline) are refused, not wrapped.
#[test]
fn layer_sizes_that_overflow_are_refused() {
    use soil_nn::{Activation, MlpError, MlpLayout};
    for sizes in [
        vec![1usize << 33, 1 << 32],
        vec![usize::MAX, 2],
        vec![3, (1 << 20) + 1],
    ] {
        assert!(matches!(
            MlpLayout::new(&sizes, Activation::Tanh),
            Err(MlpError::InvalidSizes(_))
        ));
        assert!(soil_nn::Mlp::from_params(&sizes, Activation::Tanh, vec![0.0; 4]).is_err());
    }
    assert!(MlpLayout::new(&[1 << 20, 1], Activation::Tanh).is_ok());
}
