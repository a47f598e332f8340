//! The `history_delta` input on a system whose state hides its velocity, as door's observation
//! does: x_{t+1} = x_t + v_{t+1}, v_{t+1} = 0.8 v_t + B a_t, observed x only (semi-implicit
//! Euler, MuJoCo's order). From (x_t, x_{t+1}) alone a_t is ambiguous (v_t is unseen); with
//! x_{t−1} it is exactly B⁻¹[(x_{t+1} − x_t) − 0.8 (x_t − x_{t−1})], linear in the encoding.

mod common;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;
use soil_inverse::{InputEncoding, InverseConfig, InverseTrainer};
use soil_protocol::demos::{DemoEpisode, DemoSet};
use soil_protocol::Trajectory;

const N: usize = 3;

fn episode(steps: usize, rng: &mut Pcg64) -> (Vec<f32>, Vec<f32>) {
    let b = [[1.0, 0.3, 0.0], [0.0, 0.8, -0.2], [0.1, 0.0, 0.9]];
    let (mut x, mut v) = ([0.0f64; N], [0.0f64; N]);
    let (mut obs, mut act) = (vec![], vec![]);
    obs.extend(x.iter().map(|&q| q as f32));
    for _ in 0..steps {
        let a: [f64; N] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
        for i in 0..N {
            v[i] = 0.8 * v[i] + (0..N).map(|j| b[i][j] * a[j]).sum::<f64>() * 0.1;
            x[i] += v[i];
        }
        obs.extend(x.iter().map(|&q| q as f32));
        act.extend(a.iter().map(|&u| u as f32));
    }
    (obs, act)
}

fn batch(k: u32, rng: &mut Pcg64) -> Vec<Trajectory> {
    (0..10)
        .map(|j| {
            let (o, a) = episode(40, rng);
            common::make_traj(k, j, N, N, o, a)
        })
        .collect()
}

fn demos(rng: &mut Pcg64) -> DemoSet {
    let episodes = (0..3)
        .map(|_| {
            let (o, a) = episode(30, rng);
            DemoEpisode {
                observations: o.iter().map(|&x| x as f64).collect(),
                actions: Some(a.iter().map(|&x| x as f64).collect()),
                rewards: vec![0.0; 30],
                init_state: None,
            }
        })
        .map(|mut e| {
            e.observations.truncate(30 * N);
            e
        })
        .collect();
    DemoSet {
        header: common::demo_header(N, N, true),
        episodes,
    }
}

fn demo_error(input: InputEncoding) -> f64 {
    let mut rng = Pcg64::seed_from_u64(7);
    let demos = demos(&mut rng);
    // A linear model: the history encoding makes the inverse exactly linear.
    let cfg = InverseConfig {
        input,
        hidden_sizes: vec![],
        n_inv: 1500,
        batch_size: 64,
        lr: 3e-3,
        ..Default::default()
    };
    let mut tr = InverseTrainer::new(cfg, N, N, 1).unwrap();
    let mut err = f64::NAN;
    for k in 0..4 {
        let (_, stats) = tr.iteration(&batch(k, &mut rng), &demos).unwrap();
        err = stats.inv_err_demo.unwrap();
    }
    err / N as f64
}

#[test]
fn the_previous_state_resolves_the_hidden_velocity() {
    let pair = demo_error(InputEncoding::ConcatDelta);
    let history = demo_error(InputEncoding::HistoryDelta);
    eprintln!("per-element demo MSE: concat_delta {pair:.5}, history_delta {history:.5}");
    assert!(
        history < 5e-3,
        "history_delta per-element MSE {history} (U[-1,1] variance: 0.33)"
    );
    assert!(
        pair > 20.0 * history,
        "concat_delta {pair} vs history_delta {history}"
    );
}
