//! The learner role end to end: determinism, checkpoints, the demo counter and toy-problem
//! learning for NPG, DAPG-weighted NPG and PPO.

mod common;

use common::{bandit_demos, bandit_paths, random_paths, ACT, OBS};
use soil_learner::{Algorithm, DemoPairs, Learner, LearnerConfig, LearnerError, UpdateMetrics};

fn cfg(algorithm: Algorithm) -> LearnerConfig {
    LearnerConfig {
        algorithm,
        policy_hidden: vec![16, 16],
        ..LearnerConfig::default()
    }
}

/// `iters` bandit iterations; returns the metrics.
fn train(
    learner: &mut Learner,
    iters: usize,
    paths: usize,
    demos: Option<&DemoPairs>,
    seed: u64,
) -> Vec<UpdateMetrics> {
    (0..iters)
        .map(|i| {
            let batch = bandit_paths(learner.policy(), paths, 20, seed * 1000 + i as u64);
            learner.update(&batch, demos)
        })
        .collect()
}

fn params_of(l: &Learner) -> (Vec<f64>, Vec<f64>) {
    (
        l.policy().params().to_vec(),
        l.baseline().net().params().to_vec(),
    )
}

#[test]
fn config_defaults_are_hand_dapg_and_serde_is_strict() {
    let c = LearnerConfig::default();
    assert_eq!(
        (
            c.gamma,
            c.gae_lambda,
            c.npg.delta,
            c.npg.cg_iters,
            c.npg.damping
        ),
        (0.995, 0.97, 0.05, 10, 1e-4)
    );
    assert_eq!(
        (c.policy_hidden.clone(), c.init_log_std, c.min_log_std),
        (vec![32, 32], 0.0, -3.0)
    );
    assert_eq!(
        (
            c.baseline.lr,
            c.baseline.batch_size,
            c.baseline.epochs,
            c.baseline.reg_coef
        ),
        (1e-3, 64, 2, 1e-3)
    );
    assert_eq!(
        (c.ppo.clip, c.ppo.epochs, c.ppo.batch_size, c.ppo.lr),
        (0.2, 10, 64, 3e-4)
    );
    assert_eq!(
        (c.lam_0, c.lam_1, c.time_limit_terminal, c.algorithm),
        (0.01, 0.95, true, Algorithm::Npg)
    );
    let j = serde_json::to_string(&c).unwrap();
    assert_eq!(serde_json::from_str::<LearnerConfig>(&j).unwrap(), c);
    let partial: LearnerConfig =
        serde_json::from_str(r#"{"algorithm": "ppo", "lam_1": 0.99, "npg": {"delta": 0.1}}"#)
            .unwrap();
    assert_eq!(
        (
            partial.algorithm,
            partial.lam_1,
            partial.npg.delta,
            partial.npg.cg_iters
        ),
        (Algorithm::Ppo, 0.99, 0.1, 10)
    );
    assert!(
        serde_json::from_str::<LearnerConfig>(r#"{"lam_2": 1}"#).is_err(),
        "unknown keys are refused"
    );
    // the trainer keeps its run config as TOML
    let t = toml::to_string(&c).unwrap();
    assert_eq!(toml::from_str::<LearnerConfig>(&t).unwrap(), c, "{t}");
    let partial: LearnerConfig = toml::from_str("lam_0 = 0.1\n[ppo]\nepochs = 5\n").unwrap();
    assert_eq!(
        (partial.lam_0, partial.ppo.epochs, partial.ppo.clip),
        (0.1, 5, 0.2)
    );
    let bad = LearnerConfig {
        policy_hidden: vec![0],
        ..LearnerConfig::default()
    };
    assert!(matches!(
        Learner::try_new(bad, 3, 2, 0),
        Err(LearnerError::Config(_))
    ));
}

#[test]
fn metrics_carry_the_mjrl_keys() {
    let mut l = Learner::new(cfg(Algorithm::Npg), OBS, ACT, 1);
    let m = train(&mut l, 1, 10, None, 1).pop().unwrap();
    let v = serde_json::to_value(&m).unwrap();
    for key in [
        "stoc_pol_mean",
        "stoc_pol_std",
        "stoc_pol_max",
        "stoc_pol_min",
        "rollout_success",
        "alpha",
        "delta",
        "time_vpg",
        "time_npg",
        "kl_dist",
        "surr_improvement",
        "running_score",
        "success_rate",
        "num_samples",
        "time_VF",
        "VF_error_before",
        "VF_error_after",
        "demo_weight",
        "k",
    ] {
        assert!(v.get(key).is_some(), "missing {key}");
    }
    assert_eq!(m.num_samples, 200);
    assert_eq!(
        m.running_score, m.stoc_pol_mean,
        "running score starts at the first mean return"
    );
    assert!(m.stoc_pol_min <= m.stoc_pol_mean && m.stoc_pol_mean <= m.stoc_pol_max);
    assert_eq!(m.rollout_success, m.success_rate);
    assert!((0.0..=100.0).contains(&m.success_rate));
    // the row's log σ is the updated policy's, not the initial one
    let log_std = l.policy().log_std();
    let mean_log_std = log_std.iter().sum::<f64>() / log_std.len() as f64;
    assert_eq!(v["policy_log_std"].as_f64(), Some(mean_log_std));
    assert_ne!(mean_log_std, cfg(Algorithm::Npg).init_log_std);
    // the bandit marks a goal step when the reward exceeds −0.05; a huge threshold gives 0 %
    l.set_success_threshold(1000);
    assert_eq!(train(&mut l, 1, 10, None, 3)[0].success_rate, 0.0);
    l.set_success_threshold(0);
    let with_any_goal = train(&mut l, 1, 10, None, 3)[0].success_rate;
    assert!(with_any_goal > 0.0, "{with_any_goal}");
    let mut l = Learner::new(cfg(Algorithm::Npg), OBS, ACT, 1);
    let m = train(&mut l, 1, 10, None, 1).pop().unwrap();
    let m2 = train(&mut l, 1, 10, None, 2).pop().unwrap();
    assert!((m2.running_score - (0.9 * m.running_score + 0.1 * m2.stoc_pol_mean)).abs() < 1e-12);
    assert_eq!((m2.iteration, l.updates()), (1, 2));
}

#[test]
fn k_increments_only_with_demos() {
    let demos = bandit_demos(50, 3);
    let mut l = Learner::new(cfg(Algorithm::Npg), OBS, ACT, 2);
    let m = train(&mut l, 2, 10, None, 4);
    assert_eq!(
        (l.k(), m[1].demo_weight, m[1].num_demo_samples),
        (0, 0.0, 0)
    );
    let m = train(&mut l, 3, 10, Some(&demos), 5);
    assert_eq!(l.k(), 3);
    for (i, mi) in m.iter().enumerate() {
        assert_eq!(mi.k, i as u64);
        assert!((mi.demo_weight - 0.01 * 0.95f64.powi(i as i32)).abs() < 1e-15);
        assert_eq!(mi.num_demo_samples, 50);
    }
    train(&mut l, 1, 10, None, 6);
    assert_eq!(l.k(), 3);
    let mut ppo = Learner::new(cfg(Algorithm::Ppo), OBS, ACT, 2);
    train(&mut ppo, 2, 10, Some(&demos), 7);
    assert_eq!(ppo.k(), 2);
    let zero = LearnerConfig {
        lam_0: 0.0,
        ..cfg(Algorithm::Npg)
    };
    let mut l0 = Learner::new(zero, OBS, ACT, 2);
    train(&mut l0, 2, 10, Some(&demos), 8);
    assert_eq!(l0.k(), 0, "λ0 = 0 is the plain branch");
    // malformed pairs are refused
    let bad = DemoPairs {
        obs: vec![0.0; 5],
        actions: vec![0.0; 2],
    };
    let batch = bandit_paths(l.policy(), 2, 5, 1);
    assert!(matches!(
        l.try_update(&batch, Some(&bad)),
        Err(LearnerError::DemoShape { .. })
    ));
}

#[test]
fn same_seed_same_metrics_different_seed_different() {
    for alg in [Algorithm::Npg, Algorithm::Ppo] {
        let demos = bandit_demos(40, 1);
        let run = |seed: u64| {
            let mut l = Learner::new(cfg(alg), OBS, ACT, seed);
            let m: Vec<_> = train(&mut l, 3, 10, Some(&demos), 9)
                .into_iter()
                .map(UpdateMetrics::without_timings)
                .collect();
            (m, params_of(&l))
        };
        let (a, b, c) = (run(11), run(11), run(12));
        assert_eq!(a, b, "{alg:?}: same seed, same metrics and parameters");
        assert_ne!(a.0, c.0, "{alg:?}: another seed gives other metrics");
        assert_ne!(a.1, c.1);
    }
}

#[test]
fn checkpoint_round_trip_gives_a_bit_identical_next_update() {
    for alg in [Algorithm::Npg, Algorithm::Ppo] {
        let demos = bandit_demos(40, 2);
        let mut l = Learner::new(cfg(alg), OBS, ACT, 5);
        l.bc_pretrain(&common_demo_set()).unwrap();
        train(&mut l, 2, 10, Some(&demos), 1);
        let bytes = l.to_bytes();
        let mut r = Learner::from_bytes(&bytes).unwrap();
        assert_eq!(r.to_bytes(), bytes, "restore then save is the identity");
        assert_eq!(
            (r.k(), r.running_score(), r.updates()),
            (l.k(), l.running_score(), l.updates())
        );
        let batch = bandit_paths(l.policy(), 10, 20, 77);
        let ma = l.update(&batch, Some(&demos)).without_timings();
        let mb = r.update(&batch, Some(&demos)).without_timings();
        assert_eq!(ma, mb, "{alg:?}");
        let (pa, pb) = (params_of(&l), params_of(&r));
        assert!(
            pa.0.iter()
                .zip(&pb.0)
                .all(|(x, y)| x.to_bits() == y.to_bits()),
            "policy parameters bit-identical"
        );
        assert!(
            pa.1.iter()
                .zip(&pb.1)
                .all(|(x, y)| x.to_bits() == y.to_bits()),
            "baseline parameters bit-identical"
        );
        assert_eq!(
            l.to_bytes(),
            r.to_bytes(),
            "{alg:?}: the whole state, RNG and optimisers included"
        );
        // a third update still agrees (the RNG streams were restored too)
        let batch = bandit_paths(l.policy(), 10, 20, 78);
        assert_eq!(
            l.update(&batch, None).without_timings(),
            r.update(&batch, None).without_timings()
        );
    }
    assert!(matches!(
        Learner::from_bytes(b"garbage!"),
        Err(LearnerError::Checkpoint(_))
    ));
    // the serde form (e.g. inside a larger JSON checkpoint) holds the same state
    let l = Learner::new(cfg(Algorithm::Ppo), OBS, ACT, 6);
    let j = serde_json::to_string(&l).unwrap();
    assert_eq!(
        serde_json::from_str::<Learner>(&j).unwrap().to_bytes(),
        l.to_bytes()
    );
    let l = Learner::new(cfg(Algorithm::Npg), OBS, ACT, 5);
    let bytes = l.to_bytes();
    for cut in [9, bytes.len() / 2, bytes.len() - 1] {
        assert!(
            Learner::from_bytes(&bytes[..cut]).is_err(),
            "truncated at {cut}"
        );
    }
}

fn common_demo_set() -> soil_protocol::demos::DemoSet {
    use soil_protocol::demos::{DemoEpisode, DemoHeader, DemoSet};
    let d = bandit_demos(120, 9);
    let episodes = d
        .obs
        .chunks(40 * OBS)
        .zip(d.actions.chunks(40 * ACT))
        .map(|(o, a)| DemoEpisode {
            observations: o.to_vec(),
            actions: Some(a.to_vec()),
            rewards: vec![0.0; 40],
            init_state: None,
        })
        .collect();
    DemoSet {
        header: DemoHeader {
            task: "bandit".into(),
            obs_dim: OBS,
            act_dim: ACT,
            has_actions: true,
            source: "t".into(),
        },
        episodes,
    }
}

fn mean_return(m: &[UpdateMetrics]) -> f64 {
    m.iter().map(|x| x.stoc_pol_mean).sum::<f64>() / m.len() as f64
}

#[test]
fn npg_learns_the_bandit() {
    let mut l = Learner::new(cfg(Algorithm::Npg), OBS, ACT, 1);
    let m = train(&mut l, 15, 50, None, 21);
    let (first, last) = (mean_return(&m[..3]), mean_return(&m[12..]));
    eprintln!("NPG: {first:.2} → {last:.2}");
    assert!(
        last > 0.3 * first,
        "NPG return {first:.2} → {last:.2} (optimum 0)"
    );
    assert!(
        m.iter().all(|x| x.kl_dist > 0.01 && x.kl_dist < 0.1),
        "KL per step ≈ δ/2"
    );
    assert!(m[14].vf_error_before < m[0].vf_error_before);
}

#[test]
fn dapg_weighted_npg_learns_the_bandit() {
    let demos = bandit_demos(400, 4);
    let c = LearnerConfig {
        lam_0: 0.1,
        ..cfg(Algorithm::Npg)
    };
    let mut l = Learner::new(c.clone(), OBS, ACT, 1);
    let m = train(&mut l, 15, 50, Some(&demos), 21);
    let (first, last) = (mean_return(&m[..3]), mean_return(&m[12..]));
    eprintln!("DAPG-weighted NPG: {first:.2} → {last:.2}");
    assert!(last > 0.3 * first, "DAPG return {first:.2} → {last:.2}");
    assert_eq!(l.k(), 15);

    // The demo term itself must act: demos that ask for another action (+0.6 on every entry)
    // pull the policy's mean on the demo states towards them, against the same run with the
    // term dropped (λ0 = 0, the plain branch) on the same batches.
    let mut shifted = bandit_demos(400, 4);
    shifted.actions.iter_mut().for_each(|a| *a += 0.6);
    let gap = |lam_0: f64| {
        let mut l = Learner::new(LearnerConfig { lam_0, ..c.clone() }, OBS, ACT, 1);
        train(&mut l, 10, 50, Some(&shifted), 21);
        let mut mu = vec![0.0; shifted.actions.len()];
        l.policy().means(&shifted.obs, &mut mu);
        mu.iter()
            .zip(&shifted.actions)
            .map(|(m, a)| (m - a) * (m - a))
            .sum::<f64>()
            / mu.len() as f64
    };
    let (with, without) = (gap(0.1), gap(0.0));
    eprintln!("mean squared gap to the shifted demo actions: {with:.4} with the term, {without:.4} without");
    assert!(
        with < 0.85 * without,
        "the demo term does not act: {with} vs {without}"
    );
}

#[test]
fn ppo_learns_the_bandit() {
    let mut l = Learner::new(cfg(Algorithm::Ppo), OBS, ACT, 1);
    let m = train(&mut l, 15, 50, None, 21);
    let (first, last) = (mean_return(&m[..3]), mean_return(&m[12..]));
    eprintln!("PPO: {first:.2} → {last:.2}");
    assert!(last > 0.7 * first, "PPO return {first:.2} → {last:.2}");
    assert!(m.iter().all(|x| x.t_opt.is_some() && x.alpha.is_none()));
}

#[test]
fn update_rejects_bad_batches() {
    let mut l = Learner::new(cfg(Algorithm::Npg), OBS, ACT, 1);
    assert!(matches!(
        l.try_update(&[], None),
        Err(LearnerError::EmptyBatch)
    ));
    let wrong = random_paths(3, 1, &[4], 1);
    assert!(matches!(
        l.try_update(&wrong, None),
        Err(LearnerError::Dims { .. })
    ));
    let mut nan = random_paths(OBS, ACT, &[4], 1);
    nan[0].rewards[2] = f32::NAN;
    assert!(matches!(
        l.try_update(&nan, None),
        Err(LearnerError::BadTrajectory(_))
    ));
    assert_eq!(l.updates(), 0, "a refused batch changes nothing");
}

#[test]
fn parallel_value_fit_gives_the_serial_results() {
    for alg in [Algorithm::Npg, Algorithm::Ppo] {
        let demos = bandit_demos(40, 3);
        let run = |parallel: bool| {
            let c = LearnerConfig {
                parallel_value_fit: parallel,
                ..cfg(alg)
            };
            let mut l = Learner::new(c, OBS, ACT, 3);
            let m: Vec<_> = train(&mut l, 3, 10, Some(&demos), 4)
                .into_iter()
                .map(UpdateMetrics::without_timings)
                .collect();
            (m, params_of(&l))
        };
        assert_eq!(run(false), run(true), "{alg:?}");
    }
}

#[test]
fn policy_update_then_deferred_baseline_fit_gives_the_one_call_results() {
    for alg in [Algorithm::Npg, Algorithm::Ppo] {
        let demos = bandit_demos(40, 3);
        let mut one = Learner::new(cfg(alg), OBS, ACT, 3);
        let mut two = Learner::new(cfg(alg), OBS, ACT, 3);
        for i in 0..3 {
            let batch = bandit_paths(one.policy(), 10, 20, 4000 + i);
            let a = one.update(&batch, Some(&demos)).without_timings();
            let mut b = two.try_update_policy(&batch, Some(&demos)).unwrap();
            assert_eq!(
                one.policy().params(),
                two.policy().params(),
                "{alg:?}: the policy is final before the fit"
            );
            // The demo_share log's solve waits for the fit too (off the critical path), and
            // then gives the one-call number.
            assert_eq!(
                b.demo_share, None,
                "{alg:?}: demo_share solved before the fit"
            );
            assert_eq!(
                a.demo_share.is_some(),
                alg == Algorithm::Npg,
                "{alg:?}: {a:?}"
            );
            two.fit_baseline(&mut b);
            two.fit_baseline(&mut b); // a second call does nothing
            assert_eq!(a, b.without_timings(), "{alg:?} iteration {i}");
        }
        assert_eq!(params_of(&one), params_of(&two));
        assert_eq!(one.to_bytes(), two.to_bytes());
    }
}

#[test]
fn bc_warm_rounds_clone_the_pairs_that_many_updates_then_npg_takes_over() {
    let demos = bandit_demos(400, 4);
    let c = LearnerConfig {
        bc_warm_start: true,
        bc_warm_rounds: 2,
        lam_0: 0.1,
        init_log_std: -0.5,
        ..cfg(Algorithm::Npg)
    };
    let mut l = Learner::new(c.clone(), OBS, ACT, 1);
    let mse = |l: &Learner| l.policy().grad_mse(&demos.obs, &demos.actions).0;
    let mut fits = vec![mse(&l)];
    for (i, seed) in [3, 4].into_iter().enumerate() {
        let m = l.update(&bandit_paths(l.policy(), 10, 20, seed), Some(&demos));
        assert_eq!(
            (m.k, l.k(), m.demo_weight, m.kl_dist, m.num_demo_samples),
            (0, 0, 0.0, 0.0, 400),
            "round {i} is BC, not a policy-gradient step"
        );
        fits.push(mse(&l));
    }
    // The second round trains on from the first's clone (5 more epochs), so it fits better.
    assert!(fits[2] < fits[1] && fits[1] < 0.5 * fits[0], "{fits:?}");
    let m = l.update(&bandit_paths(l.policy(), 10, 20, 5), Some(&demos));
    assert_eq!((m.k, l.k()), (0, 1));
    assert!((m.demo_weight - 0.1).abs() < 1e-15 && m.kl_dist > 0.0);
    // Recorded in config.toml only off its default; zero rounds is refused.
    let text = |rounds| {
        toml::to_string(&LearnerConfig {
            bc_warm_rounds: rounds,
            ..c.clone()
        })
        .unwrap()
    };
    assert!(!text(1).contains("bc_warm_rounds") && text(3).contains("bc_warm_rounds = 3"));
    let zero = LearnerConfig {
        bc_warm_rounds: 0,
        ..c
    };
    assert!(zero
        .validate()
        .unwrap_err()
        .to_string()
        .contains("bc_warm_rounds"));
}

#[test]
fn bc_warm_start_replaces_the_first_policy_step_with_bc_on_the_demo_pairs() {
    let demos = bandit_demos(400, 4);
    let c = LearnerConfig {
        bc_warm_start: true,
        lam_0: 0.1,
        init_log_std: -0.5,
        ..cfg(Algorithm::Npg)
    };
    let mut warm = Learner::new(c.clone(), OBS, ACT, 1);
    let mut cold = Learner::new(
        LearnerConfig {
            bc_warm_start: false,
            ..c
        },
        OBS,
        ACT,
        1,
    );
    let mse = |l: &Learner| l.policy().grad_mse(&demos.obs, &demos.actions).0;
    let before = mse(&warm);
    let batch = bandit_paths(warm.policy(), 10, 20, 3);
    let m = warm.update(&batch, Some(&demos));
    cold.update(&batch, Some(&demos));
    assert!(
        mse(&warm) < 0.5 * before && mse(&warm) < mse(&cold),
        "BC fits the pairs: {before} → {}, cold {}",
        mse(&warm),
        mse(&cold)
    );
    assert_eq!(
        (warm.k(), m.demo_weight, m.kl_dist),
        (0, 0.0, 0.0),
        "no policy-gradient step on the warm-start batch"
    );
    assert_eq!(m.num_demo_samples, 400);
    assert!(
        warm.policy().log_std().iter().all(|&l| l == -0.5),
        "ℓ stays at init_log_std: {:?}",
        warm.policy().log_std()
    );
    assert!(
        m.vf_error_after < m.vf_error_before,
        "the baseline is fitted on the batch as usual"
    );
    // Then SOIL's weighted NPG steps, the imitation term's k counting from 0.
    let m2 = warm.update(&bandit_paths(warm.policy(), 10, 20, 4), Some(&demos));
    assert_eq!((m2.k, warm.k()), (0, 1));
    assert!((m2.demo_weight - 0.1).abs() < 1e-15 && m2.kl_dist > 0.0);
    // The run's config.toml names the key only when it is on (saved configs of older runs still match).
    let text = |on| {
        toml::to_string(&LearnerConfig {
            bc_warm_start: on,
            ..LearnerConfig::default()
        })
        .unwrap()
    };
    assert!(!text(false).contains("bc_warm_start") && text(true).contains("bc_warm_start = true"));
}
