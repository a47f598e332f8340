//! Timing of one inverse-model iteration at the spec's defaults (algorithms spec §9.2):
//! 256×256 ReLU, batch 256, N_inv = 500, a 39/28 task (door), 200 × 200 = 40 000 new
//! transitions per iteration, 25 demos of 6 729 states (M′ = 6 704); f64 and f32
//! (`precision`), one and two gradient shards.
//! Also the memory of a 1 M-transition buffer and the checkpoint time of a full buffer.
//!
//! `cargo run --release -p soil-inverse --example bench_inverse [-- --iters N] [-- --no-1m]`

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;
use soil_inverse::{InverseConfig, InverseTrainer, Precision, ReplayBuffer};
use soil_protocol::demos::{DemoEpisode, DemoHeader, DemoSet};
use soil_protocol::{Mode, Trajectory, WorkItem};
use std::time::Instant;

const N: usize = 39;
const M: usize = 28;
const H: usize = 200;

/// A random walk standing in for rollouts (values do not affect the timing).
fn trajectory(iteration: u32, episode: u32, rng: &mut Pcg64) -> Trajectory {
    let mut s: Vec<f32> = (0..N).map(|_| rng.random_range(-1.0..1.0)).collect();
    let mut obs = s.clone();
    let mut act = Vec::with_capacity(H * M);
    for _ in 0..H {
        for _ in 0..M {
            act.push(rng.random_range(-1.5f32..1.5));
        }
        for x in &mut s {
            *x += rng.random_range(-0.05f32..0.05);
        }
        obs.extend_from_slice(&s);
    }
    Trajectory {
        item: WorkItem {
            iteration,
            episode,
            seed: 0,
            mode: Mode::Train,
        },
        policy_version: iteration,
        obs_dim: N,
        act_dim: M,
        observations: obs,
        actions: act,
        rewards: vec![0.0; H],
        goal_achieved: vec![false; H],
        terminated: false,
    }
}

fn demos(rng: &mut Pcg64) -> DemoSet {
    // Door: 25 demos, 6 729 states in total.
    let mut lengths = vec![223usize, 300, 266];
    lengths.extend(std::iter::repeat_n(270, 22));
    let episodes = lengths
        .iter()
        .map(|&t| DemoEpisode {
            observations: (0..t * N).map(|_| rng.random_range(-1.0..1.0)).collect(),
            actions: Some((0..t * M).map(|_| rng.random_range(-1.0..1.0)).collect()),
            rewards: vec![0.0; t],
            init_state: None,
        })
        .collect();
    let header = DemoHeader {
        task: "door".into(),
        obs_dim: N,
        act_dim: M,
        has_actions: true,
        source: "bench".into(),
    };
    DemoSet { header, episodes }
}

fn main() {
    // Every kernel path this CPU has, each in a child process (the path is fixed per process).
    if soil_nn::cpu::rerun_on_every_path() {
        return;
    }
    let args: Vec<String> = std::env::args().collect();
    let iters = args
        .iter()
        .position(|a| a == "--iters")
        .and_then(|i| args.get(i + 1))
        .and_then(|s| s.parse().ok())
        .unwrap_or(3u32);
    let skip_1m = args.iter().any(|a| a == "--no-1m");
    let mut rng = Pcg64::seed_from_u64(0);
    let demos = demos(&mut rng);
    println!(
        "demos: {} episodes, {} states",
        demos.episodes.len(),
        demos.total_steps()
    );

    // grad_shards 1 (one thread) and the default 2 (two threads), in f64 and f32, same data,
    // in one run.
    let mut tr = InverseTrainer::new(InverseConfig::default(), N, M, 1).unwrap();
    for (shards, precision) in [
        (1, Precision::F64),
        (2, Precision::F64),
        (1, Precision::F32),
        (2, Precision::F32),
    ] {
        let cfg = InverseConfig {
            grad_shards: shards,
            precision,
            ..Default::default()
        };
        tr = InverseTrainer::new(cfg, N, M, 1).unwrap();
        let mut rng = Pcg64::seed_from_u64(0);
        for it in 0..iters {
            let batch: Vec<Trajectory> = (0..200).map(|j| trajectory(it, j, &mut rng)).collect();
            let t = Instant::now();
            let (labels, s) = tr.iteration(&batch, &demos).unwrap();
            let total = t.elapsed().as_secs_f64();
            println!(
                "{precision:?} grad_shards {shards}, iteration {it}: {total:.3} s total (inv_err_new on 40k {:.3} s, train {} steps {:.3} s, \
                 label {} pairs {:.4} s); buffer {} transitions; loss {:.4}",
                s.observe_seconds,
                tr.config().n_inv,
                s.train_seconds,
                labels.len(),
                s.label_seconds,
                s.buffer_size,
                s.inv_loss_train
            );
        }
    }
    let t = Instant::now();
    let reps = 10;
    for _ in 0..reps {
        std::hint::black_box(tr.label(&demos).unwrap());
    }
    println!(
        "label() alone, 6 704 pairs: {:.4} s (mean of {reps})",
        t.elapsed().as_secs_f64() / reps as f64
    );

    println!(
        "buffer layout estimate, 1M transitions of 39/28 (T = 200): {:.1} MB",
        ReplayBuffer::layout_bytes(1_000_000, H, N, M) as f64 / 1e6
    );
    if skip_1m {
        return;
    }
    // Fill a trainer's buffer with 1 M transitions (25 iterations of 200 × 200).
    let mut full = InverseTrainer::new(
        InverseConfig {
            n_inv: 0,
            ..Default::default()
        },
        N,
        M,
        2,
    )
    .unwrap();
    for it in 0..25 {
        let batch: Vec<Trajectory> = (0..200).map(|j| trajectory(it, j, &mut rng)).collect();
        full.observe_batch(&batch).unwrap();
    }
    let b = full.buffer();
    println!(
        "buffer with {} transitions: memory_bytes = {:.1} MB",
        b.len(),
        b.memory_bytes() as f64 / 1e6
    );
    let t = Instant::now();
    full.train();
    println!(
        "normalizer fit over 1M transitions: {:.3} s",
        t.elapsed().as_secs_f64()
    );
    let t = Instant::now();
    let bytes = full.to_bytes();
    let enc = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let back = InverseTrainer::from_bytes(&bytes).unwrap();
    let dec = t.elapsed().as_secs_f64();
    assert_eq!(back.buffer().len(), full.buffer().len());
    println!(
        "checkpoint of the 1M buffer: {:.1} MB, to_bytes {enc:.3} s, from_bytes {dec:.3} s",
        bytes.len() as f64 / 1e6
    );
    let dir = std::env::temp_dir().join(format!("bench-inverse-{}", std::process::id()));
    let t = Instant::now();
    full.save(&dir.join("inverse.bin")).unwrap();
    println!(
        "save() to {} (write + fsync + rename): {:.3} s",
        dir.display(),
        t.elapsed().as_secs_f64()
    );
    let _ = std::fs::remove_dir_all(&dir);
}
