use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;
use soil_nn::GaussianPolicy;
use std::time::Instant;
fn main() {
    let mut r = Pcg64::seed_from_u64(2);
    let p = GaussianPolicy::new(39, 28, &[32, 32], 0.0, &mut r);
    let obs: Vec<f64> = (0..40000 * 39).map(|_| r.random_range(-1.0..1.0)).collect();
    let v: Vec<f64> = (0..p.num_params()).map(|_| r.random_range(-1.0..1.0)).collect();
    let mut out = vec![0.0; p.num_params()];
    let mut f = p.fisher(&obs);
    let t = Instant::now();
    for _ in 0..100 { f.apply(&v, &mut out); }
    println!("apply {:.2} ms", t.elapsed().as_secs_f64() * 10.0);
}
