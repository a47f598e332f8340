//! Trainer behaviour: determinism, checkpoints, ensemble, labelling, inv_err_new, config.

mod common;
use common::LinearSystem;
use soil_inverse::{
    BufferKind, InputEncoding, InverseConfig, InverseError, InverseStats, InverseTrainer, Labels,
    Precision, TargetMode,
};
use soil_protocol::demos::DemoSet;

fn small_cfg() -> InverseConfig {
    InverseConfig {
        hidden_sizes: vec![32, 32],
        n_inv: 50,
        batch_size: 64,
        ..Default::default()
    }
}

/// Stats without the wall times.
fn det(s: &InverseStats) -> (u64, u64, Option<u64>, usize) {
    (
        s.inv_loss_train.to_bits(),
        s.inv_err_new.to_bits(),
        s.inv_err_demo.map(f64::to_bits),
        s.buffer_size,
    )
}

fn bits(l: &Labels) -> (Vec<u64>, Vec<u64>) {
    (
        l.obs.iter().map(|x| x.to_bits()).collect(),
        l.actions.iter().map(|x| x.to_bits()).collect(),
    )
}

fn run(
    cfg: &InverseConfig,
    seed: u64,
    iters: u32,
    sys: &LinearSystem,
    demos: &DemoSet,
) -> (InverseTrainer, Vec<(Labels, InverseStats)>) {
    let mut tr = InverseTrainer::new(cfg.clone(), sys.n, sys.m, seed).unwrap();
    let out = (0..iters)
        .map(|i| {
            tr.iteration(&sys.batch(i, 4, 30, 7 + i as u64), demos)
                .unwrap()
        })
        .collect();
    (tr, out)
}

#[test]
fn same_seed_is_bit_identical_and_different_seeds_differ() {
    let sys = LinearSystem::new(5, 3, 1);
    let demos = sys.demos(&[20, 31], 2);
    for cfg in [
        small_cfg(),
        InverseConfig {
            ensemble: 3,
            ..small_cfg()
        },
        InverseConfig {
            precision: Precision::F32,
            ..small_cfg()
        },
    ] {
        let (_, a) = run(&cfg, 42, 3, &sys, &demos);
        let (_, b) = run(&cfg, 42, 3, &sys, &demos);
        let (_, c) = run(&cfg, 43, 3, &sys, &demos);
        for ((la, sa), (lb, sb)) in a.iter().zip(&b) {
            assert_eq!(bits(la), bits(lb));
            assert_eq!(det(sa), det(sb));
        }
        assert_ne!(
            bits(&a[2].0).1,
            bits(&c[2].0).1,
            "different seeds must give different labels"
        );
    }
}

#[test]
fn checkpoint_round_trip_continues_bit_for_bit() {
    let sys = LinearSystem::new(5, 3, 3);
    let demos = sys.demos(&[25, 12], 4);
    for cfg in [
        small_cfg(),
        InverseConfig {
            ensemble: 2,
            buffer: BufferKind::Fifo,
            buffer_capacity: 150,
            ..small_cfg()
        },
        InverseConfig {
            buffer: BufferKind::None,
            target: TargetMode::Raw,
            ..small_cfg()
        },
    ] {
        let (mut a, _) = run(&cfg, 9, 2, &sys, &demos);
        let bytes = a.to_bytes();
        assert_eq!(bytes.len(), a.checkpoint_len());
        let mut b = InverseTrainer::from_bytes(&bytes).unwrap();
        assert_eq!(b.to_bytes(), bytes, "re-encoding is identical");
        assert_eq!(b.iterations(), 2);
        assert_eq!(b.buffer().len(), a.buffer().len());
        let batch = sys.batch(2, 4, 30, 9);
        let (la, sa) = a.iteration(&batch, &demos).unwrap();
        let (lb, sb) = b.iteration(&batch, &demos).unwrap();
        assert_eq!(bits(&la), bits(&lb));
        assert_eq!(det(&sa), det(&sb));
        assert_eq!(a.to_bytes(), b.to_bytes());
    }
}

#[test]
fn checkpoint_files_round_trip() {
    let sys = LinearSystem::new(4, 2, 5);
    let demos = sys.demos(&[10], 6);
    let (a, _) = run(&small_cfg(), 1, 1, &sys, &demos);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("inv.ckpt");
    a.save(&path).unwrap();
    assert_eq!(std::fs::read(&path).unwrap(), a.to_bytes());
    assert_eq!(
        InverseTrainer::load(&path).unwrap().to_bytes(),
        a.to_bytes()
    );
    assert_eq!(
        std::fs::read_dir(dir.path()).unwrap().count(),
        1,
        "no temporary file left"
    );
    std::fs::write(&path, b"junk").unwrap();
    let e = InverseTrainer::load(&path).unwrap_err().to_string();
    assert!(e.contains("inv.ckpt"), "{e}");
}

#[test]
fn garbage_and_truncated_checkpoints_are_errors() {
    let sys = LinearSystem::new(4, 2, 5);
    let demos = sys.demos(&[10], 6);
    let (a, _) = run(&small_cfg(), 1, 1, &sys, &demos);
    let bytes = a.to_bytes();
    for cut in (0..bytes.len()).step_by(97).chain([bytes.len() - 1]) {
        assert!(
            InverseTrainer::from_bytes(&bytes[..cut]).is_err(),
            "cut at {cut} accepted"
        );
    }
    for i in (0..bytes.len()).step_by(61) {
        let mut b = bytes.clone();
        b[i] ^= 0x10;
        assert!(
            InverseTrainer::from_bytes(&b).is_err(),
            "flip at {i} accepted"
        );
    }
    let mut b = bytes.clone();
    b.push(0);
    assert!(
        InverseTrainer::from_bytes(&b).is_err(),
        "trailing byte accepted"
    );
    assert!(matches!(
        InverseTrainer::from_bytes(b"hello"),
        Err(InverseError::Checkpoint(_))
    ));
    let noise: Vec<u8> = (0..5000u32)
        .map(|i| (i.wrapping_mul(2654435761) >> 13) as u8)
        .collect();
    assert!(InverseTrainer::from_bytes(&noise).is_err());
    let mut wrong_version = bytes.clone();
    wrong_version[8] = 7;
    let e = InverseTrainer::from_bytes(&wrong_version)
        .unwrap_err()
        .to_string();
    assert!(e.contains("version 7"), "{e}");
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig::with_cases(64))]
    #[test]
    fn random_mutations_never_panic(pos in 0usize..100_000, byte in 0u8..=255, cut in 0usize..100_000) {
        let sys = LinearSystem::new(3, 2, 8);
        let cfg = InverseConfig { hidden_sizes: vec![4], n_inv: 2, batch_size: 4, ..Default::default() };
        let mut tr = InverseTrainer::new(cfg, 3, 2, 0).unwrap();
        tr.observe_batch(&sys.batch(0, 2, 5, 1)).unwrap();
        let mut bytes = tr.to_bytes();
        let i = pos % bytes.len();
        bytes[i] = byte;
        let _ = InverseTrainer::from_bytes(&bytes);
        let _ = InverseTrainer::from_bytes(&bytes[..cut % bytes.len()]);
    }
}

#[test]
fn ensemble_prediction_is_the_member_mean_and_members_differ() {
    let sys = LinearSystem::new(5, 3, 12);
    let demos = sys.demos(&[40], 13);
    let cfg = InverseConfig {
        ensemble: 5,
        ..small_cfg()
    };
    let (tr, out) = run(&cfg, 5, 2, &sys, &demos);
    let model = tr.model();
    assert_eq!(model.members().len(), 5);
    for i in 0..5 {
        for j in i + 1..5 {
            assert_ne!(
                model.members()[i].params(),
                model.members()[j].params(),
                "members {i} and {j}"
            );
        }
    }
    let n = 5;
    let ep = &demos.episodes[0];
    let rows = ep.len() - 1;
    let (s, s1) = (
        &ep.observations[..rows * n],
        &ep.observations[n..(rows + 1) * n],
    );
    let mut mean = vec![0.0; rows * 3];
    let mut per = vec![vec![0.0; rows * 3]; 5];
    for (k, p) in per.iter_mut().enumerate() {
        model.predict_member(k, s, s1, p);
        for (a, b) in mean.iter_mut().zip(p.iter()) {
            *a += b / 5.0;
        }
    }
    assert_ne!(per[0], per[1], "member predictions differ");
    let mut pred = vec![0.0; rows * 3];
    model.predict(s, s1, &mut pred);
    for (a, b) in pred.iter().zip(&mean) {
        assert!((a - b).abs() < 1e-12, "{a} vs {b}");
    }
    // The labels are this mean prediction (up to the kernel's rounding, see `assert_close`).
    assert_close(&out[1].0.actions[..pred.len()], &pred, "ensemble labels");
}

/// Labels and single-row predictions are the same function of the same inputs but need not be
/// the same bits: on the AVX2 kernel path a product of ≤ 5 rows runs the blocked loops and a
/// larger one matrixmultiply, which round differently (`soil_nn::mlp`, "Choice"). 1e-12
/// relative is far below any difference a misaligned row makes (the test checks that too).
fn assert_close(a: &[f64], b: &[f64], what: &str) {
    for (x, y) in a.iter().zip(b) {
        assert!(
            (x - y).abs() <= 1e-12 * x.abs().max(y.abs()).max(1.0),
            "{what}: {x} vs {y}"
        );
    }
    assert_eq!(a.len(), b.len(), "{what}: lengths");
}

#[test]
fn labels_count_and_alignment() {
    let sys = LinearSystem::new(6, 2, 20);
    let lengths = [1usize, 2, 17, 30];
    let demos = sys.demos(&lengths, 21);
    for input in [
        InputEncoding::ConcatDelta,
        InputEncoding::Concat,
        InputEncoding::HistoryDelta,
    ] {
        let cfg = InverseConfig {
            input,
            ..small_cfg()
        };
        let (tr, out) = run(&cfg, 3, 1, &sys, &demos);
        let labels = &out[0].0;
        let m_prime: usize = lengths.iter().map(|t| t - 1).sum();
        assert_eq!(labels.len(), m_prime);
        assert_eq!(labels.obs.len(), m_prime * 6);
        assert_eq!(labels.actions.len(), m_prime * 2);
        let mut row = 0;
        let mut misaligned = 0usize;
        for ep in &demos.episodes {
            let state = |t: usize| &ep.observations[t * 6..(t + 1) * 6];
            for t in 0..ep.len() - 1 {
                let (s_prev, s, s1) = (state(t.saturating_sub(1)), state(t), state(t + 1));
                assert_eq!(
                    &labels.obs[row * 6..(row + 1) * 6],
                    s,
                    "{input:?} row {row} is s_t"
                );
                let got = &labels.actions[row * 2..(row + 1) * 2];
                let mut a = [0.0; 2];
                tr.model().predict_history(s_prev, s, s1, &mut a);
                assert_close(
                    got,
                    &a,
                    &format!("{input:?} row {row} is h(s_t−1, s_t, s_t+1)"),
                );
                // A history shifted by one step must give another label (else this test could
                // not see a misalignment).
                if input == InputEncoding::HistoryDelta && t >= 2 {
                    let mut b = [0.0; 2];
                    tr.model().predict_history(state(t - 2), s, s1, &mut b);
                    if got.iter().zip(&b).any(|(x, y)| (x - y).abs() > 1e-6) {
                        misaligned += 1;
                    }
                }
                row += 1;
            }
        }
        if input == InputEncoding::HistoryDelta {
            assert!(
                misaligned > 30,
                "the history block changes the labels ({misaligned})"
            );
        }
        // label() alone gives the same labels as iteration().
        assert_eq!(&tr.label(&demos).unwrap(), labels);
    }
}

#[test]
fn door_sized_demos_give_6704_labels() {
    // 25 demos with 6 729 states in total (door, algorithms spec §0) → M′ = 6 704 (§9.3).
    let mut lengths = vec![223usize, 300, 266];
    lengths.extend(std::iter::repeat_n(270, 22));
    assert_eq!(lengths.iter().sum::<usize>(), 6729);
    let sys = LinearSystem::new(39, 28, 1);
    let demos = sys.demos(&lengths, 2);
    let tr = InverseTrainer::new(
        InverseConfig {
            hidden_sizes: vec![8],
            ..Default::default()
        },
        39,
        28,
        0,
    )
    .unwrap();
    assert_eq!(tr.label(&demos).unwrap().len(), 6704);
}

#[test]
fn label_clip_and_state_only_demos() {
    let sys = LinearSystem::new(4, 2, 30);
    let mut demos = sys.demos(&[30], 31);
    // Inputs far from the training distribution give labels outside [−1, 1].
    for x in &mut demos.episodes[0].observations {
        *x *= 50.0;
    }
    let cfg = InverseConfig {
        label_clip: false,
        ..small_cfg()
    };
    let (tr, _) = run(&cfg, 1, 1, &sys, &demos);
    let raw = tr.label(&demos).unwrap();
    assert!(
        raw.actions.iter().any(|a| a.abs() > 1.0),
        "test needs labels beyond ±1"
    );
    let (trc, _) = run(
        &InverseConfig {
            label_clip: true,
            ..cfg.clone()
        },
        1,
        1,
        &sys,
        &demos,
    );
    let clipped = trc.label(&demos).unwrap();
    for (c, r) in clipped.actions.iter().zip(&raw.actions) {
        assert_eq!(*c, r.clamp(-1.0, 1.0));
    }
    // `label_smooth` averages each demo's clipped labels over its own window, after the clip.
    let two = sys.demos(&[12, 9], 32);
    let (trs, _) = run(
        &InverseConfig {
            label_smooth: 5,
            ..cfg.clone()
        },
        1,
        1,
        &sys,
        &two,
    );
    let (tr1, _) = run(&cfg, 1, 1, &sys, &two);
    let (smoothed, plain) = (trs.label(&two).unwrap(), tr1.label(&two).unwrap());
    let lens: Vec<usize> = two.episodes.iter().map(|e| e.len() - 1).collect();
    assert_eq!(
        smoothed.actions,
        soil_inverse::smooth_along_episodes(&plain.actions, 2, &lens, 2)
    );
    assert_ne!(smoothed.actions, plain.actions);
    // Without demo actions there is no inv_err_demo.
    let mut so = demos.clone();
    so.header.has_actions = false;
    so.episodes[0].actions = None;
    let (_, out) = run(&small_cfg(), 1, 1, &sys, &so);
    assert_eq!(out[0].1.inv_err_demo, None);
}

#[test]
fn inv_err_new_is_measured_before_training_on_the_batch() {
    let sys = LinearSystem::new(6, 3, 40);
    let demos = sys.demos(&[10], 41);
    let mut tr = InverseTrainer::new(
        InverseConfig {
            n_inv: 300,
            ..small_cfg()
        },
        6,
        3,
        2,
    )
    .unwrap();
    let batch = sys.batch(0, 10, 40, 42);
    let before = tr.loss_on(&batch).unwrap();
    let (_, s1) = tr.iteration(&batch, &demos).unwrap();
    assert_eq!(
        s1.inv_err_new.to_bits(),
        before.to_bits(),
        "inv_err_new = loss of the untrained model"
    );
    assert!(s1.inv_err_new > 0.3, "untrained error {}", s1.inv_err_new);
    assert!(s1.inv_loss_train < s1.inv_err_new);
    // The same data again: now the model has trained on it.
    let after = tr.loss_on(&batch).unwrap();
    let (_, s2) = tr.iteration(&batch, &demos).unwrap();
    assert_eq!(s2.inv_err_new.to_bits(), after.to_bits());
    assert!(
        s2.inv_err_new < 0.5 * s1.inv_err_new,
        "{} vs {}",
        s2.inv_err_new,
        s1.inv_err_new
    );
    assert_eq!(s2.buffer_size, 800);
    assert_eq!(tr.train_steps(), 600);
}

#[test]
fn none_buffer_trains_on_the_latest_batch_only() {
    let sys = LinearSystem::new(4, 2, 50);
    let demos = sys.demos(&[10], 51);
    let (tr, out) = run(
        &InverseConfig {
            buffer: BufferKind::None,
            ..small_cfg()
        },
        1,
        3,
        &sys,
        &demos,
    );
    assert!(out.iter().all(|(_, s)| s.buffer_size == 120));
    assert_eq!(tr.buffer().len(), 120);
    let (_, out) = run(
        &InverseConfig {
            buffer: BufferKind::Unbounded,
            ..small_cfg()
        },
        1,
        3,
        &sys,
        &demos,
    );
    assert_eq!(
        out.iter().map(|(_, s)| s.buffer_size).collect::<Vec<_>>(),
        [120, 240, 360]
    );
}

#[test]
fn normalizer_is_refit_on_the_buffer_states() {
    let sys = LinearSystem::new(3, 2, 60);
    let mut tr = InverseTrainer::new(small_cfg(), 3, 2, 0).unwrap();
    assert_eq!(tr.model().normalizer().std(), &[1.0; 3]);
    let mut batch = sys.batch(0, 3, 10, 61);
    // Dimension 2 constant: its std is floored.
    for t in &mut batch {
        for row in t.observations.chunks_exact_mut(3) {
            row[2] = 0.7;
        }
    }
    tr.observe_batch(&batch).unwrap();
    tr.train();
    let states: Vec<&[f32]> = batch
        .iter()
        .flat_map(|t| t.observations.chunks_exact(3))
        .collect();
    let mean0 = states.iter().map(|r| r[0] as f64).sum::<f64>() / states.len() as f64;
    let var0 = states
        .iter()
        .map(|r| (r[0] as f64 - mean0).powi(2))
        .sum::<f64>()
        / states.len() as f64;
    let nz = tr.model().normalizer();
    assert!((nz.mean()[0] - mean0).abs() < 1e-12);
    assert!((nz.std()[0] - var0.sqrt()).abs() < 1e-12);
    assert_eq!(nz.std()[2], 1e-3);
    assert!((nz.mean()[2] - 0.7f32 as f64).abs() < 1e-12);
}

#[test]
fn bad_inputs_are_errors_and_change_nothing() {
    let sys = LinearSystem::new(4, 2, 70);
    let demos = sys.demos(&[10], 71);
    let mut tr = InverseTrainer::new(small_cfg(), 4, 2, 0).unwrap();
    let mut batch = sys.batch(0, 2, 10, 72);
    batch[1].actions[3] = f32::NAN;
    assert!(matches!(
        tr.observe_batch(&batch),
        Err(InverseError::Trajectory { episode: 1, .. })
    ));
    batch[1].actions.pop();
    assert!(tr.observe_batch(&batch).is_err());
    assert!(tr.buffer().is_empty());
    let other = LinearSystem::new(5, 2, 1).batch(0, 1, 5, 1);
    assert!(tr.observe_batch(&other).is_err());
    let wrong = LinearSystem::new(5, 2, 1).demos(&[5], 1);
    assert!(matches!(
        tr.iteration(&sys.batch(0, 1, 5, 1), &wrong),
        Err(InverseError::Dims(_))
    ));
    assert!(tr.buffer().is_empty(), "a failed iteration inserts nothing");
    assert!(tr.label(&wrong).is_err());
    assert!(tr.label(&demos).is_ok());
    for bad in [
        InverseConfig {
            batch_size: 0,
            ..small_cfg()
        },
        InverseConfig {
            ensemble: 0,
            ..small_cfg()
        },
        InverseConfig {
            lr: -1.0,
            ..small_cfg()
        },
        InverseConfig {
            std_floor: 0.0,
            ..small_cfg()
        },
        InverseConfig {
            hidden_sizes: vec![0],
            ..small_cfg()
        },
        InverseConfig {
            buffer_capacity: 0,
            ..small_cfg()
        },
        InverseConfig {
            label_smooth: 4,
            ..small_cfg()
        },
    ] {
        assert!(matches!(
            InverseTrainer::new(bad, 4, 2, 0),
            Err(InverseError::Config(_))
        ));
    }
    assert!(InverseTrainer::new(small_cfg(), 0, 2, 0).is_err());
    // An empty buffer trains nothing.
    let mut empty = InverseTrainer::new(small_cfg(), 4, 2, 0).unwrap();
    let st = empty.train();
    assert_eq!(st.steps, 0);
    assert!(st.loss.is_nan());
}

#[test]
fn config_defaults_and_serde() {
    let c = InverseConfig::default();
    assert_eq!(c.hidden_sizes, [256, 256]);
    assert_eq!(
        (c.lr, c.batch_size, c.n_inv, c.buffer_capacity, c.ensemble),
        (1e-3, 256, 500, 1_000_000, 1)
    );
    assert_eq!(
        (c.std_floor, c.target, c.buffer, c.label_clip, c.grad_shards),
        (1e-3, TargetMode::Clip, BufferKind::Fifo, true, 2)
    );
    let json = serde_json_like(&c);
    assert!(
        json.contains("\"concat_delta\"") && json.contains("\"relu\"") && json.contains("\"fifo\""),
        "{json}"
    );
    let partial: InverseConfig = serde_json::from_str(
        r#"{"buffer": "none", "ensemble": 5, "input": "concat", "target": "raw"}"#,
    )
    .unwrap();
    assert_eq!(
        partial,
        InverseConfig {
            buffer: BufferKind::None,
            ensemble: 5,
            input: soil_inverse::InputEncoding::Concat,
            target: TargetMode::Raw,
            ..c.clone()
        }
    );
    assert!(
        serde_json::from_str::<InverseConfig>(r#"{"n_inverse": 3}"#).is_err(),
        "unknown keys rejected"
    );
    let back: InverseConfig = serde_json::from_str(&json).unwrap();
    assert_eq!(back, c);
}

fn serde_json_like(c: &InverseConfig) -> String {
    serde_json::to_string(c).unwrap()
}

#[test]
fn stats_and_labels_serialize() {
    let sys = LinearSystem::new(3, 2, 80);
    let demos = sys.demos(&[6], 81);
    let (_, out) = run(&small_cfg(), 0, 1, &sys, &demos);
    let s = serde_json::to_string(&out[0].1).unwrap();
    for key in [
        "inv_loss_train",
        "inv_err_new",
        "inv_err_demo",
        "buffer_size",
        "train_seconds",
        "label_seconds",
    ] {
        assert!(s.contains(key), "{s}");
    }
    let bytes = postcard::to_allocvec(&out[0].0).unwrap();
    assert_eq!(postcard::from_bytes::<Labels>(&bytes).unwrap(), out[0].0);
}

#[test]
fn per_trajectory_errors_computed_early_give_the_same_iteration() {
    // The distributed trainer sums each trajectory's error on arrival; the result must be the
    // serial iteration's, bit for bit.
    let sys = common::LinearSystem::new(5, 3, 11);
    let demos = sys.demos(&[12, 9], 1);
    let batches: Vec<Vec<soil_protocol::Trajectory>> =
        (0..2).map(|k| sys.batch(k, 5, 9, 40 + k as u64)).collect();
    let cfg = soil_inverse::InverseConfig {
        n_inv: 7,
        batch_size: 16,
        hidden_sizes: vec![8],
        ..Default::default()
    };
    let mut a = soil_inverse::InverseTrainer::new(cfg.clone(), 5, 3, 5).unwrap();
    let mut b = soil_inverse::InverseTrainer::new(cfg, 5, 3, 5).unwrap();
    for batch in &batches {
        let (la, sa) = a.iteration(batch, &demos).unwrap();
        let sums: Vec<f64> = batch.iter().map(|t| b.error_sum(t).unwrap()).collect();
        let (lb, sb) = b.iteration_with_errors(batch, &sums, &demos).unwrap();
        assert_eq!(la, lb);
        assert_eq!(sa.inv_err_new.to_bits(), sb.inv_err_new.to_bits());
        assert_eq!(sa.inv_loss_train.to_bits(), sb.inv_loss_train.to_bits());
    }
    assert_eq!(a.to_bytes(), b.to_bytes());
    assert!(
        b.iteration_with_errors(&batches[0], &[1.0], &demos)
            .is_err(),
        "wrong number of sums"
    );
}
