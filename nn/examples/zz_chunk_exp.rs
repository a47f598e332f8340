use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;
use soil_nn::{Activation, Mlp, MlpWorkspace};
use std::time::Instant;
fn main() {
    let mut r = Pcg64::seed_from_u64(1);
    for (sizes, act) in [(vec![39usize, 32, 32, 28], Activation::Tanh), (vec![43, 128, 128, 1], Activation::Relu), (vec![39, 32, 32, 28], Activation::Relu)] {
        let net = Mlp::new(&sizes, act, &mut r);
        let total = 40000;
        let x: Vec<f64> = (0..total * sizes[0]).map(|_| r.random_range(-1.0..1.0)).collect();
        let dout: Vec<f64> = (0..total * sizes[3]).map(|_| r.random_range(-1.0..1.0)).collect();
        for chunk in [40000usize, 4000, 1000, 500, 256, 128, 64] {
            let mut ws = MlpWorkspace::new();
            let mut g = vec![0.0; net.num_params()];
            let mut best = (f64::INFINITY, f64::INFINITY);
            for _ in 0..5 {
                let t = Instant::now();
                for c in (0..total).step_by(chunk) {
                    let e = (c + chunk).min(total);
                    net.forward(&x[c * sizes[0]..e * sizes[0]], &mut ws);
                }
                let f = t.elapsed().as_secs_f64() * 1e3;
                let t = Instant::now();
                for c in (0..total).step_by(chunk) {
                    let e = (c + chunk).min(total);
                    net.forward(&x[c * sizes[0]..e * sizes[0]], &mut ws);
                    net.backward(&mut ws, &dout[c * sizes[3]..e * sizes[3]], &mut g, None);
                }
                let fb = t.elapsed().as_secs_f64() * 1e3;
                best = (best.0.min(f), best.1.min(fb));
            }
            println!("{sizes:?} {act:?} chunk {chunk:6}: fwd {:7.2} ms  fwd+bwd {:7.2} ms", best.0, best.1);
        }
    }
}
