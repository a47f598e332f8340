//! Baseline (§4), BC (§6.2), PPO (§8) and the batch-level returns/GAE path handling (§2, §3).

mod common;

use common::{policy_batch, random_paths, small_policy};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;
use soil_learner::baseline::{features_into, path_features, BaselineConfig, MlpBaseline};
use soil_learner::bc::{bc_pretrain, column_mean_std, BcConfig};
use soil_learner::ppo::{ppo_update, PpoConfig};
use soil_learner::returns::{discounted_returns, gae};
use soil_learner::{LearnerError, SampleBatch, Samples};
use soil_nn::Adam;
use soil_protocol::demos::{DemoEpisode, DemoHeader, DemoSet};

#[test]
fn batch_handles_time_limit_ends_as_terminal_or_bootstrap() {
    let mut paths = random_paths(3, 2, &[5, 7, 4], 1);
    paths[1].terminated = true; // e.g. a pen drop
    let values: Vec<f64> = (0..16).map(|i| 0.1 * i as f64 - 0.4).collect();
    let (g, l) = (0.9, 0.8);
    for time_limit_terminal in [true, false] {
        let mut b = SampleBatch::new(3, 2);
        b.fill(&paths, time_limit_terminal, 2).unwrap();
        assert_eq!(b.len(), 16);
        assert_eq!(b.obs.len(), 16 * 3, "s_T rows are dropped");
        assert_eq!(b.path_starts, vec![0, 5, 12, 16]);
        assert_eq!(b.obs[5 * 3], paths[1].observations[0] as f64);
        assert_eq!(b.actions[12 * 2 + 1], paths[2].actions[1] as f64);
        let (mut ret, mut adv) = (Vec::new(), Vec::new());
        b.returns_and_gae(&values, g, l, &mut ret, &mut adv);
        for (p, path) in paths.iter().enumerate() {
            let r = b.path(p);
            let rew: Vec<f64> = path.rewards.iter().map(|&x| x as f64).collect();
            let v = &values[r.clone()];
            // terminal: b_T = 0; otherwise mjrl repeats the last prediction b_{T−1} (§3.3)
            let b_end = if time_limit_terminal || path.terminated {
                0.0
            } else {
                *v.last().unwrap()
            };
            assert_eq!(
                &adv[r.clone()],
                &gae(&rew, v, b_end, g, l)[..],
                "path {p}, time_limit_terminal {time_limit_terminal}"
            );
            assert_eq!(
                &ret[r],
                &discounted_returns(&rew, g)[..],
                "MC returns never bootstrap"
            );
        }
        if !time_limit_terminal {
            // path 0 bootstraps: its last advantage is r + γ b_{T−1} − b_{T−1}
            let last = 4;
            let want = paths[0].rewards[last] as f64 + g * values[last] - values[last];
            assert!((adv[last] - want).abs() < 1e-12);
        } else {
            assert!((adv[4] - (paths[0].rewards[4] as f64 - values[4])).abs() < 1e-12);
        }
    }
    let mut b = SampleBatch::new(3, 2);
    b.fill(&paths, true, 2).unwrap();
    let want = paths.iter().filter(|p| p.goal_steps() > 2).count();
    assert_eq!(b.successes, want);
    // malformed input is refused
    let mut bad = paths.clone();
    bad[0].rewards.pop();
    assert!(matches!(
        b.fill(&bad, true, 2),
        Err(LearnerError::BadTrajectory(_))
    ));
    assert!(matches!(
        SampleBatch::new(4, 2).fill(&paths, true, 2),
        Err(LearnerError::Dims { .. })
    ));
    assert!(matches!(
        b.fill(&[], true, 2),
        Err(LearnerError::EmptyBatch)
    ));
}

#[test]
fn baseline_features_and_fit() {
    let paths = random_paths(5, 1, &[300, 250, 450], 2);
    let mut b = SampleBatch::new(5, 1);
    b.fill(&paths, true, 25).unwrap();
    let mut feats = Vec::new();
    features_into(&b.obs, 5, &b.path_starts, &mut feats);
    let n = b.len();
    assert_eq!(feats.len(), n * 9);
    assert_eq!(
        &feats[300 * 9..301 * 9],
        &path_features(&paths[1])[..9],
        "t restarts at 0 in every path"
    );
    let row = 310; // path 1, t = 10
    let t = 0.01;
    assert_eq!(
        &feats[row * 9 + 5..row * 9 + 9],
        &[t, t * t, t * t * t, t * t * t * t]
    );
    assert_eq!(feats[row * 9], b.obs[row * 5].clamp(-10.0, 10.0) / 10.0);

    // a smooth target of the state and time
    let target: Vec<f64> = (0..n)
        .map(|i| 3.0 * feats[i * 9] - 2.0 * feats[i * 9 + 1] + 50.0 * feats[i * 9 + 5] + 1.0)
        .collect();
    let mut rng = Pcg64::seed_from_u64(3);
    let mut vf = MlpBaseline::new(5, &BaselineConfig::default(), &mut rng);
    assert_eq!(vf.steps_per_epoch(n), n / 64 - 1);
    let (mut first, mut last) = (None, 0.0);
    for it in 0..15 {
        let (before, after) = vf.fit(&feats, &target, &mut rng);
        assert!(after < before, "fit {it}: {before} → {after}");
        first.get_or_insert(before);
        last = after;
        assert_eq!(
            vf.optimizer().steps() as usize,
            (it + 1) * 2 * (n / 64 - 1),
            "2 epochs of floor(N/64) − 1 steps"
        );
    }
    assert!(
        first.unwrap() > 0.5 && last < 0.05,
        "VF error {} → {last}",
        first.unwrap()
    );
    // predictions of the network itself
    let v = vf.predict(&feats);
    assert!((soil_learner::baseline::vf_error(&target, &v) - last).abs() < 1e-12);
    let per_path = vf.predict_paths(&paths);
    assert_eq!(&per_path[2][..], &v[550..]);
}

fn demo_set(n: usize, m: usize, has_actions: bool, seed: u64) -> (DemoSet, Vec<f64>) {
    // known linear teacher a = W s + c (+ small noise)
    let mut rng = Pcg64::seed_from_u64(seed);
    let w: Vec<f64> = (0..m * n).map(|_| rng.random_range(-0.6..0.6)).collect();
    let c: Vec<f64> = (0..m).map(|_| rng.random_range(-0.5..0.5)).collect();
    let episodes = (0..6)
        .map(|_| {
            let t = 200;
            let obs: Vec<f64> = (0..t * n)
                .map(|i| rng.random_range(-1.0..1.0) * (1.0 + (i % n) as f64) + (i % n) as f64)
                .collect();
            let mut act = Vec::new();
            for s in obs.chunks(n) {
                for j in 0..m {
                    act.push(
                        c[j] + (0..n)
                            .map(|k| w[j * n + k] * s[k] / (1.0 + k as f64))
                            .sum::<f64>()
                            + 0.01 * rng.random_range(-1.0..1.0),
                    );
                }
            }
            DemoEpisode {
                observations: obs,
                actions: has_actions.then_some(act),
                rewards: vec![0.0; t],
                init_state: None,
            }
        })
        .collect();
    let header = DemoHeader {
        task: "toy".into(),
        obs_dim: n,
        act_dim: m,
        has_actions,
        source: "test".into(),
    };
    (DemoSet { header, episodes }, w)
}

#[test]
fn bc_sets_transforms_and_reduces_the_mse() {
    let (n, m) = (4, 2);
    let (demos, _) = demo_set(n, m, true, 5);
    let mut p = small_policy(n, m, &[32, 32], 6);
    let mut rng = Pcg64::seed_from_u64(7);
    let stats = bc_pretrain(&mut p, &demos, &BcConfig::default(), &mut rng).unwrap();
    assert_eq!(stats.num_samples, 1200);
    assert_eq!(stats.steps, 5 * (1200 / 32));
    assert!(
        stats.loss_after < 0.3 * stats.loss_before,
        "BC MSE {} → {}",
        stats.loss_before,
        stats.loss_after
    );

    let obs: Vec<f64> = demos
        .episodes
        .iter()
        .flat_map(|e| e.observations.clone())
        .collect();
    let act: Vec<f64> = demos
        .episodes
        .iter()
        .flat_map(|e| e.actions.clone().unwrap())
        .collect();
    let (om, os) = column_mean_std(&obs, n);
    let (am, as_) = column_mean_std(&act, m);
    assert_eq!(p.in_shift(), &om[..]);
    assert_eq!(p.in_scale(), &os[..]);
    assert_eq!(p.out_shift(), &am[..]);
    assert_eq!(p.out_scale(), &as_[..]);
    // population std (ddof 0), by hand for one column
    let col: Vec<f64> = obs.chunks(n).map(|r| r[2]).collect();
    let mu = col.iter().sum::<f64>() / col.len() as f64;
    let sd = (col.iter().map(|x| (x - mu) * (x - mu)).sum::<f64>() / col.len() as f64).sqrt();
    assert!((os[2] - sd).abs() < 1e-12 * sd);
    // ℓ = log(std(a) + 1e-12), untouched by the MSE training
    for (l, s) in p.log_std().iter().zip(&as_) {
        assert!((l - (s + 1e-12).ln().max(-3.0)).abs() < 1e-15);
    }
    assert!((stats.loss_after - p.grad_mse(&obs, &act).0).abs() < 1e-15);
}

#[test]
fn bc_refuses_demos_without_actions() {
    let (demos, _) = demo_set(3, 2, false, 1);
    let mut p = small_policy(3, 2, &[8], 1);
    let before = p.params().to_vec();
    let err = bc_pretrain(
        &mut p,
        &demos,
        &BcConfig::default(),
        &mut Pcg64::seed_from_u64(0),
    )
    .unwrap_err();
    assert!(matches!(err, LearnerError::DemosWithoutActions { .. }));
    assert!(err.to_string().contains("without actions"), "{err}");
    assert_eq!(p.params(), &before[..], "the policy is untouched");
    let mut wrong = small_policy(5, 2, &[8], 1);
    let (demos, _) = demo_set(3, 2, true, 1);
    assert!(matches!(
        bc_pretrain(
            &mut wrong,
            &demos,
            &BcConfig::default(),
            &mut Pcg64::seed_from_u64(0)
        ),
        Err(LearnerError::Dims { .. })
    ));
}

#[test]
fn ppo_improves_the_clipped_surrogate_and_keeps_kl_small() {
    for seed in [1u64, 2] {
        let mut p = small_policy(4, 2, &[16, 16], seed);
        let (obs, act, adv) = policy_batch(&p, 3000, seed + 5);
        let mut adam = Adam::new(p.num_params(), 3e-4);
        let mut rng = Pcg64::seed_from_u64(seed);
        let cfg = PpoConfig::default();
        let s = ppo_update(
            &mut p,
            &mut adam,
            Samples::new(&obs, &act),
            &adv,
            None,
            &cfg,
            &mut rng,
        );
        assert_eq!(s.steps, 10 * (3000 / 64));
        assert_eq!(
            adam.steps() as usize,
            s.steps,
            "the optimiser persists and counted every step"
        );
        assert!(
            s.clipped_surr_improvement > 0.0,
            "clipped surrogate {}",
            s.clipped_surr_improvement
        );
        assert!(s.surr_improvement > 0.0);
        // PPO bounds the ratio, not the KL: compare with the same optimisation unclipped
        let mut q = small_policy(4, 2, &[16, 16], seed);
        let unclipped = PpoConfig {
            clip: 1e9,
            ..PpoConfig::default()
        };
        let mut adam_q = Adam::new(q.num_params(), 3e-4);
        let u = ppo_update(
            &mut q,
            &mut adam_q,
            Samples::new(&obs, &act),
            &adv,
            None,
            &unclipped,
            &mut Pcg64::seed_from_u64(seed),
        );
        assert!(s.kl_dist > 0.0 && s.kl_dist < 0.15, "KL {}", s.kl_dist);
        assert!(
            s.kl_dist < 0.2 * u.kl_dist,
            "clipping keeps the KL small: {} vs unclipped {}",
            s.kl_dist,
            u.kl_dist
        );
        // a second update continues from the same Adam state
        let s2 = ppo_update(
            &mut p,
            &mut adam,
            Samples::new(&obs, &act),
            &adv,
            None,
            &cfg,
            &mut rng,
        );
        assert_eq!(adam.steps() as usize, 2 * s.steps);
        assert!(s2.kl_dist < 0.15);
    }
}

#[test]
fn ppo_demo_term_pulls_the_mean_toward_demo_actions() {
    let p0 = small_policy(3, 1, &[16], 3);
    let (obs, act, _) = policy_batch(&p0, 1000, 1);
    let adv = vec![0.0; 1000]; // no RL signal: only the demo term acts
    let dobs: Vec<f64> = obs[..300 * 3].to_vec();
    let dact = vec![0.8; 300];
    let mut p = p0.clone();
    let mut adam = Adam::new(p.num_params(), 3e-4);
    let demo = soil_learner::ppo::PpoDemo {
        samples: Samples::new(&dobs, &dact),
        weight: 1.0,
    };
    ppo_update(
        &mut p,
        &mut adam,
        Samples::new(&obs, &act),
        &adv,
        Some(demo),
        &PpoConfig::default(),
        &mut Pcg64::seed_from_u64(2),
    );
    let (mut before, mut after) = ([0.0], [0.0]);
    p0.mean(&dobs[..3], &mut before);
    p.mean(&dobs[..3], &mut after);
    assert!(
        (after[0] - 0.8).abs() < (before[0] - 0.8).abs() - 0.05,
        "mean {} → {}",
        before[0],
        after[0]
    );
}
