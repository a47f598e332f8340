//! Timing of the MLP kernels (gemm via nalgebra/matrixmultiply vs plain loops) and of the
//! policy-level operations of one NPG update, single-threaded.
//!
//! `cargo run --release -p soil-nn --example bench_mlp [-- --quick]`

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;
use soil_nn::{
    mse_step, Activation, Adam, GaussianPolicy, MatmulPath, Mlp, MlpWorkspace, MseReduction,
    MseWorkspace,
};
use std::hint::black_box;
use std::time::Instant;

/// Best wall time (ms) of `reps` runs.
fn best_ms(reps: usize, mut f: impl FnMut()) -> f64 {
    f(); // warm-up (buffers, page faults)
    (0..reps)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64() * 1e3
        })
        .fold(f64::INFINITY, f64::min)
}

fn randv(r: &mut Pcg64, n: usize) -> Vec<f64> {
    (0..n).map(|_| r.random_range(-1.0..1.0)).collect()
}

struct Row {
    fwd: f64,
    bwd: f64,
    jvp: Option<f64>,
}

fn bench_net(
    sizes: &[usize],
    act: Activation,
    batch: usize,
    path: MatmulPath,
    reps: usize,
    with_jvp: bool,
) -> Row {
    let mut r = Pcg64::seed_from_u64(1);
    let mut net = Mlp::new(sizes, act, &mut r);
    net.set_matmul_path(path);
    let x = randv(&mut r, batch * sizes[0]);
    let dout = randv(&mut r, batch * sizes[sizes.len() - 1]);
    let v = randv(&mut r, net.num_params());
    let mut g = vec![0.0; net.num_params()];
    let mut jv = vec![0.0; dout.len()];
    let mut ws = MlpWorkspace::new();
    let fwd = best_ms(reps, || {
        black_box(net.forward(&x, &mut ws));
    });
    net.forward(&x, &mut ws);
    let bwd = best_ms(reps, || net.backward(&mut ws, &dout, &mut g, None));
    let jvp = with_jvp.then(|| best_ms(reps, || net.jvp(&mut ws, &v, &mut jv)));
    black_box((&g, &jv));
    Row { fwd, bwd, jvp }
}

fn main() {
    let quick = std::env::args().any(|a| a == "--quick");
    let reps = if quick { 3 } else { 7 };
    println!("soil-nn bench (single thread, best of {reps}, milliseconds per call)\n");
    println!(
        "{:<44} {:>6} {:>9} {:>9} {:>9}",
        "shape", "path", "fwd", "bwd", "jvp"
    );
    let shapes: [(&str, &[usize], Activation, usize, bool); 3] = [
        (
            "policy 39-32-32-28 tanh, batch 40000",
            &[39, 32, 32, 28],
            Activation::Tanh,
            40_000,
            true,
        ),
        (
            "value 43-128-128-1 relu, batch 64",
            &[43, 128, 128, 1],
            Activation::Relu,
            64,
            false,
        ),
        (
            "value 43-128-128-1 relu, batch 40000",
            &[43, 128, 128, 1],
            Activation::Relu,
            40_000,
            false,
        ),
    ];
    for (name, sizes, act, batch, jvp) in shapes {
        let reps = if batch < 1000 { reps * 200 } else { reps };
        for path in [MatmulPath::Gemm, MatmulPath::Loops, MatmulPath::Auto] {
            let row = bench_net(sizes, act, batch, path, reps, jvp);
            let j = row.jvp.map_or("—".to_string(), |v| format!("{v:.3}"));
            println!(
                "{name:<44} {:>6} {:>9.3} {:>9.3} {:>9}",
                format!("{path:?}"),
                row.fwd,
                row.bwd,
                j
            );
        }
    }

    // ---- policy-level operations of one NPG/DAPG update (door sizes), as the learner would
    //      call them: one forward at θ_old for grad, one for the Fisher (whose means also give
    //      log π_old and KL's π_old), one inference pass at θ_new for KL and log π_new ----
    let (n, m) = (39, 28);
    let n_pol = 40_000;
    let n_demo = 6_729;
    let mut r = Pcg64::seed_from_u64(2);
    let mut p = GaussianPolicy::new(n, m, &[32, 32], 0.0, &mut r);
    let theta = randv(&mut r, p.num_params())
        .iter()
        .map(|x| 0.3 * x)
        .collect::<Vec<_>>();
    p.set_params(&theta);
    let obs = randv(&mut r, (n_pol + n_demo) * n);
    let act = randv(&mut r, (n_pol + n_demo) * m);
    let w = randv(&mut r, n_pol + n_demo);
    let pol_obs = &obs[..n_pol * n];
    let pol_act = &act[..n_pol * m];
    let old = p.clone();
    println!(
        "\npolicy operations (door 39-32-32-28, N = {n_pol} policy + M = {n_demo} demo samples)"
    );
    let t_grad = best_ms(reps, || {
        black_box(p.grad_log_likelihood(&obs, &act, &w));
    });
    println!("  grad_log_likelihood (N+M)                 {t_grad:8.2} ms");
    let v = randv(&mut r, p.num_params());
    let mut out = vec![0.0; p.num_params()];
    let t_prep = best_ms(reps, || {
        black_box(p.fisher(pol_obs));
    });
    let mut fisher = p.fisher(pol_obs);
    let t_apply = best_ms(reps, || fisher.apply(&v, &mut out));
    let mut mu_old = vec![0.0; n_pol * m];
    let t_mu_old = best_ms(reps, || fisher.means_into(&mut mu_old));
    drop(fisher);
    println!("  fisher(obs): forward at θ_old (N)         {t_prep:8.2} ms");
    println!(
        "  FisherOperator::apply (N)                 {t_apply:8.2} ms   (×10 in CG: {:.1} ms)",
        10.0 * t_apply
    );
    println!("  FisherOperator::means_into (θ_old means)  {t_mu_old:8.2} ms");
    let mut mu_new = vec![0.0; n_pol * m];
    let mut ll = vec![0.0; n_pol];
    let t_after = best_ms(reps, || {
        p.means(pol_obs, &mut mu_new);
        black_box(p.mean_kl_from_means(&mu_old, old.log_std(), &mu_new));
        p.log_likelihood_from_means(&mu_new, pol_act, &mut ll);
    });
    let t_ll_old = best_ms(reps, || {
        old.log_likelihood_from_means(&mu_old, pol_act, &mut ll)
    });
    println!("  after the step: means + KL + log π_new     {t_after:8.2} ms");
    println!("  log π_old from the cached means            {t_ll_old:8.2} ms");
    let t_kl_direct = best_ms(reps, || {
        black_box(p.mean_kl(&old, pol_obs));
    });
    println!("  (mean_kl(old, obs) with both forwards      {t_kl_direct:8.2} ms)");
    let t_policy = t_grad + t_prep + 10.0 * t_apply + t_mu_old + t_after + t_ll_old;

    // ---- value baseline: 2 epochs of (N/64 − 1) Adam steps at batch 64, and one full-batch
    //      prediction after the fit (VF_error_after; the one before reuses the GAE predictions) ----
    let mut vnet = Mlp::new(&[43, 128, 128, 1], Activation::Relu, &mut r);
    let mut opt = Adam::new(vnet.num_params(), 1e-3).with_weight_decay(1e-3);
    let feats = randv(&mut r, n_pol * 43);
    let targets = randv(&mut r, n_pol);
    let mut mws = MseWorkspace::new();
    let steps = 2 * (n_pol / 64 - 1);
    let t_fit = best_ms(if quick { 1 } else { 3 }, || {
        for s in 0..steps {
            let b = (s * 64) % (n_pol - 64);
            mse_step(
                &mut vnet,
                &mut opt,
                &feats[b * 43..(b + 64) * 43],
                &targets[b..b + 64],
                MseReduction::MeanOverElements,
                &mut mws,
            );
        }
    });
    let mut pred = vec![0.0; n_pol];
    let mut pws = MlpWorkspace::new();
    let t_pred = best_ms(reps, || vnet.predict(&feats, &mut pred, &mut pws));
    let mut gadam = vec![0.0; vnet.num_params()];
    gadam[0] = 1.0;
    let mut pa = vnet.params().to_vec();
    let t_adam = best_ms(reps * 20, || opt.step(&mut pa, &gadam));
    println!("\nvalue baseline 43-128-128-1 (N = {n_pol})");
    println!(
        "  fit: {steps} Adam steps at batch 64          {t_fit:8.2} ms  (Adam alone {:.1} µs/step)",
        t_adam * 1e3
    );
    println!("  Mlp::predict full batch                   {t_pred:8.2} ms");
    let t_value = t_fit + t_pred;
    println!(
        "\none NPG update ≈ policy {t_policy:.1} ms + value fit and error {t_value:.1} ms = {:.1} ms \
         (GAE's full-batch baseline prediction before the update: +{t_pred:.1} ms)",
        t_policy + t_value
    );

    // ---- rollout path ----
    let s = vec![0.1; n];
    let mut a = vec![0.0; m];
    let k = 200_000;
    let t = best_ms(3, || {
        for _ in 0..k {
            p.sample(black_box(&s), &mut r, &mut a);
        }
    });
    println!(
        "\nrollout: GaussianPolicy::sample (39-32-32-28) {:.0} ns/call",
        t * 1e6 / k as f64
    );
}
