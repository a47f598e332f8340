use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;
use soil_nn::{Activation, Mlp, MlpWorkspace};
use std::time::Instant;
fn main() {
    let mut r = Pcg64::seed_from_u64(1);
    let net = Mlp::new(&[39, 32, 32, 28], Activation::Tanh, &mut r);
    let x: Vec<f64> = (0..40000 * 39).map(|_| r.random_range(-1.0..1.0)).collect();
    let d: Vec<f64> = (0..40000 * 28).map(|_| r.random_range(-1.0..1.0)).collect();
    let mut ws = MlpWorkspace::new();
    let mut g = vec![0.0; net.num_params()];
    net.forward(&x, &mut ws);
    let t = Instant::now();
    for _ in 0..50 { net.backward(&mut ws, &d, &mut g, None); }
    println!("bwd {:.2} ms", t.elapsed().as_secs_f64() * 20.0);
}
