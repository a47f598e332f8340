//! State-only baseline rewards (algorithms spec §11): hand-computed matching costs, the
//! Σ c_t identities, the closest-demo choice, the discriminator on a separable toy problem,
//! checkpoint round trips and configuration checks.

// Inside `mod state_reward` so that `cargo test -p soil-learner state_reward` selects these too.
mod state_reward {
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64;
    use soil_learner::state_reward::chamfer::{chamfer_costs, chamfer_distance, nearest_costs};
    use soil_learner::state_reward::dtw::{dtw_cost, dtw_costs};
    use soil_learner::state_reward::{
        hand_object_dims, write_rewards, DensityReward, Features, RewardKind, StateReward,
        StateRewardConfig,
    };
    use soil_learner::LearnerError;
    use soil_protocol::{Mode, Trajectory, WorkItem};

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol * (1.0 + a.abs().max(b.abs()))
    }

    /// A trajectory whose states s_0..s_{T−1} are `states` (T × dim); s_T repeats the last state.
    fn traj(states: &[f64], dim: usize, rewards: &[f32]) -> Trajectory {
        let t = states.len() / dim;
        assert_eq!(rewards.len(), t);
        let mut obs: Vec<f32> = states.iter().map(|&x| x as f32).collect();
        obs.extend_from_within((t - 1) * dim..t * dim);
        Trajectory {
            item: WorkItem {
                iteration: 0,
                episode: 0,
                seed: 0,
                mode: Mode::Train,
            },
            policy_version: 0,
            obs_dim: dim,
            act_dim: 1,
            observations: obs,
            actions: vec![0.0; t],
            rewards: rewards.to_vec(),
            goal_achieved: vec![false; t],
            terminated: false,
        }
    }

    fn gaussian(rng: &mut Pcg64, rows: usize, dim: usize, mean: f64, sd: f64) -> Vec<f64> {
        // Sum of 12 uniforms − 6: an approximately standard normal, enough for a toy problem.
        (0..rows * dim)
            .map(|_| mean + sd * ((0..12).map(|_| rng.random::<f64>()).sum::<f64>() - 6.0))
            .collect()
    }

    fn cfg(kind: RewardKind) -> StateRewardConfig {
        StateRewardConfig {
            kind,
            threads: 1,
            ..StateRewardConfig::default()
        }
    }

    /// 1-D, τ = (0, 1, 5), d0 = (0, 2), d1 = (4, 5, 6).
    /// CD(τ, d0): forward mins 0, 1, 9 → 10/3; coverage: 0→0: 0, 2→1: 1 → 1/2; CD = 23/6.
    /// CD(τ, d1): forward 0→4: 16, 1→4: 9, 5→5: 0 → 25/3; coverage 4→5: 1, 5: 0, 6→5: 1 → 2/3; CD = 9.
    /// d* = d0; c = (0, 1, 9)/3, plus the coverage 1/2 at the last step → (0, 1/3, 3.5), Σ = 23/6.
    #[test]
    fn chamfer_hand_computed_picks_closest_demo() {
        let tau = [0.0, 1.0, 5.0];
        let (d0, d1) = ([0.0, 2.0], [4.0, 5.0, 6.0]);
        assert!(close(chamfer_distance(&tau, &d0, 1), 23.0 / 6.0, 1e-15));
        assert!(close(chamfer_distance(&tau, &d1, 1), 9.0, 1e-15));
        let mut c = [0.0; 3];
        let best = chamfer_costs(&tau, &[&d0, &d1], 1, &mut c);
        assert_eq!(best.demo, 0);
        assert!(close(best.distance, 23.0 / 6.0, 1e-15));
        assert_eq!(c, [0.0, 1.0 / 3.0, 3.5]);

        // τ = (4, 5, 7): CD(τ, d0) = (4 + 9 + 25)/3 + (16 + 4)/2 = 68/3;
        // CD(τ, d1) = (0 + 0 + 1)/3 + (0 + 0 + 1)/3 = 2/3 → d* = d1, c = (0, 0, 1/3 + 1/3).
        let tau = [4.0, 5.0, 7.0];
        assert!(close(chamfer_distance(&tau, &d0, 1), 68.0 / 3.0, 1e-15));
        let best = chamfer_costs(&tau, &[&d0, &d1], 1, &mut c);
        assert_eq!(best.demo, 1);
        assert!(close(best.distance, 2.0 / 3.0, 1e-15));
        assert!(c[0] == 0.0 && c[1] == 0.0 && close(c[2], 2.0 / 3.0, 1e-15));
    }

    /// Nearest neighbour over all demo states {0, 2, 4, 5, 6}: τ = (0, 1, 5) → mins 0, 1, 0,
    /// c = (0, 1/3, 0), Σ = 1/3. 2-D: τ = ((0,0), (3,4)), demo states {(0,1), (3,0)}:
    /// (0,0): min(1, 9) = 1; (3,4): min(9+9, 16) = 16 → c = (1/2, 8).
    #[test]
    fn nearest_neighbour_hand_computed() {
        let all = [0.0, 2.0, 4.0, 5.0, 6.0];
        let mut c = [0.0; 3];
        let total = nearest_costs(&[0.0, 1.0, 5.0], &all, 1, &mut c);
        assert_eq!(c, [0.0, 1.0 / 3.0, 0.0]);
        assert!(close(total, 1.0 / 3.0, 1e-15));
        let mut c2 = [0.0; 2];
        nearest_costs(&[0.0, 0.0, 3.0, 4.0], &[0.0, 1.0, 3.0, 0.0], 2, &mut c2);
        assert_eq!(c2, [0.5, 8.0]);
    }

    /// 1-D, τ = (0, 1, 2), d0 = (0, 2), d1 = (5, 6).
    /// d0: C rows (0, 4), (1, 1), (4, 0); A rows (0, 4), (1, 1), (5, 1) → DTW = 1; path
    /// (0,0) → (1,0) → (2,1) with costs 0, 1, 0 → c = (0, 1/3, 0).
    /// d1: C rows (25, 36), (16, 25), (9, 16); A rows (25, 61), (41, 50), (50, 57) → DTW = 57.
    /// d* = d0, Σ c = 1/3 = DTW/T.
    #[test]
    fn dtw_hand_computed_picks_closest_demo() {
        let tau = [0.0, 1.0, 2.0];
        let (d0, d1) = ([0.0, 2.0], [5.0, 6.0]);
        let (mut p, mut q) = (Vec::new(), Vec::new());
        assert_eq!(dtw_cost(&tau, &d0, 1, &mut p, &mut q), 1.0);
        assert_eq!(dtw_cost(&tau, &d1, 1, &mut p, &mut q), 57.0);
        let mut c = [0.0; 3];
        let best = dtw_costs(&tau, &[&d1, &d0], 1, &mut c);
        assert_eq!(best.demo, 1);
        assert_eq!(best.distance, 1.0);
        assert_eq!(c, [0.0, 1.0 / 3.0, 0.0]);
    }

    /// Random 5-D data: Σ_t c_t = CD(τ, d*) with d* the argmin of CD over the demos, and
    /// Σ_t c_t = DTW(τ, d*)/T with d* the argmin of DTW.
    #[test]
    fn sum_of_step_costs_is_the_distance_to_the_closest_demo() {
        let mut rng = Pcg64::seed_from_u64(7);
        let dim = 5;
        let demos: Vec<Vec<f64>> = (0..6)
            .map(|i| gaussian(&mut rng, 20 + 7 * i, dim, i as f64 * 0.3, 1.0))
            .collect();
        let refs: Vec<&[f64]> = demos.iter().map(|d| d.as_slice()).collect();
        for trial in 0..5 {
            let tau = gaussian(&mut rng, 30, dim, trial as f64 * 0.4, 1.0);
            let mut c = vec![0.0; 30];

            let best = chamfer_costs(&tau, &refs, dim, &mut c);
            let cds: Vec<f64> = refs
                .iter()
                .map(|d| chamfer_distance(&tau, d, dim))
                .collect();
            let argmin = (0..cds.len())
                .min_by(|&a, &b| cds[a].total_cmp(&cds[b]))
                .unwrap();
            assert_eq!(best.demo, argmin);
            assert!(close(best.distance, cds[argmin], 1e-12));
            assert!(close(c.iter().sum::<f64>(), cds[argmin], 1e-12));

            let best = dtw_costs(&tau, &refs, dim, &mut c);
            let (mut p, mut q) = (Vec::new(), Vec::new());
            let costs: Vec<f64> = refs
                .iter()
                .map(|d| dtw_cost(&tau, d, dim, &mut p, &mut q))
                .collect();
            let argmin = (0..costs.len())
                .min_by(|&a, &b| costs[a].total_cmp(&costs[b]))
                .unwrap();
            assert_eq!(best.demo, argmin);
            assert!(close(c.iter().sum::<f64>(), costs[argmin] / 30.0, 1e-12));
            assert!(
                c.iter().all(|&x| x > 0.0),
                "every policy step lies on the path"
            );
        }
    }

    /// Through `StateReward`: standardisation by the demo mean/std, β_k = β0·λ1^k, s_0..s_{T−1}.
    /// Demo states {0, 2} and {4, 5, 6}: mean 3.4, population variance 23.2/5 = 4.64, so every
    /// squared distance is divided by 4.64. τ = (0, 1, 5) with s_T = 5 (unused): the raw costs
    /// above (0, 1/3, 3.5) become (0, 1/3, 3.5)/4.64; β0 = 2, λ1 = 0.5, k = 1 → β = 1.
    #[test]
    fn shape_standardises_and_anneals() {
        let (d0, d1) = ([0.0, 2.0], [4.0, 5.0, 6.0]);
        let c = StateRewardConfig {
            beta_0: 2.0,
            lam_1: 0.5,
            ..cfg(RewardKind::Chamfer)
        };
        let mut sr = StateReward::new(c, &[&d0, &d1], 1, "toy", 0).unwrap();
        let (mean, std) = sr.standardisation();
        assert!(close(mean[0], 3.4, 1e-15) && close(std[0] * std[0], 4.64, 1e-14));
        let tr = traj(&[0.0, 1.0, 5.0], 1, &[1.0, 2.0, 3.0]);
        let (shaped, stats) = sr.shape(1, std::slice::from_ref(&tr)).unwrap();
        assert_eq!(stats.beta, 1.0);
        let expect = [1.0, 2.0 - (1.0 / 3.0) / 4.64, 3.0 - 3.5 / 4.64];
        for (a, b) in shaped[0].iter().zip(expect) {
            assert!(close(*a, b, 1e-12), "{a} vs {b}");
        }
        assert_eq!(stats.closest_demo, vec![0]);
        assert!(close(
            stats.mean_distance.unwrap(),
            23.0 / 6.0 / 4.64,
            1e-12
        ));
        assert!(close(stats.mean_shaping, -(23.0 / 6.0 / 4.64) / 3.0, 1e-12));
        assert!(close(
            stats.mean_shaped_return,
            6.0 - 23.0 / 6.0 / 4.64,
            1e-12
        ));
        let keys: Vec<&str> = stats.metrics().iter().map(|(k, _)| *k).collect();
        assert_eq!(
            keys,
            [
                "sr_beta",
                "sr_shaping",
                "sr_shaped_return",
                "sr_distance",
                "sr_distinct_closest"
            ]
        );

        // kind = none leaves the rewards alone.
        let mut none = StateReward::new(cfg(RewardKind::None), &[&d0], 1, "toy", 0).unwrap();
        let (shaped, _) = none.shape(0, std::slice::from_ref(&tr)).unwrap();
        assert_eq!(shaped, vec![vec![1.0, 2.0, 3.0]]);

        let mut trs = vec![tr];
        write_rewards(&mut trs, &[vec![0.5, 0.25, -1.0]]);
        assert_eq!(trs[0].rewards, vec![0.5, 0.25, -1.0]);
    }

    /// The matching kinds give the same numbers on one thread and on several.
    #[test]
    fn matching_is_independent_of_thread_count() {
        let mut rng = Pcg64::seed_from_u64(11);
        let dim = 4;
        let demos: Vec<Vec<f64>> = (0..4)
            .map(|_| gaussian(&mut rng, 25, dim, 0.0, 1.0))
            .collect();
        let refs: Vec<&[f64]> = demos.iter().map(|d| d.as_slice()).collect();
        let trajs: Vec<Trajectory> = (0..7)
            .map(|j| {
                traj(
                    &gaussian(&mut rng, 10 + j, dim, 0.5, 1.0),
                    dim,
                    &vec![0.0; 10 + j],
                )
            })
            .collect();
        for kind in [RewardKind::Chamfer, RewardKind::Nearest, RewardKind::Dtw] {
            let one = StateReward::new(cfg(kind), &refs, dim, "toy", 0)
                .unwrap()
                .shape(3, &trajs)
                .unwrap();
            let c = StateRewardConfig {
                threads: 3,
                ..cfg(kind)
            };
            let three = StateReward::new(c, &refs, dim, "toy", 0)
                .unwrap()
                .shape(3, &trajs)
                .unwrap();
            assert_eq!(one, three, "{kind:?}");
        }
    }

    /// Excluded dims do not change the costs: relocate's target dims (33–38).
    #[test]
    fn hand_object_features_drop_goal_dims() {
        assert_eq!(hand_object_dims("relocate", 39).unwrap().len(), 33);
        assert_eq!(
            hand_object_dims("pen", 45).unwrap(),
            (0..36).chain(39..42).collect::<Vec<_>>()
        );
        assert_eq!(hand_object_dims("door", 39).unwrap().len(), 39);
        assert!(hand_object_dims("relocate", 45).is_none());
        let mut rng = Pcg64::seed_from_u64(3);
        let demo = gaussian(&mut rng, 12, 39, 0.0, 1.0);
        let mut a = gaussian(&mut rng, 8, 39, 0.2, 1.0);
        let c = StateRewardConfig {
            features: Features::HandObject,
            ..cfg(RewardKind::Chamfer)
        };
        let mut sr = StateReward::new(c, &[&demo], 39, "relocate", 0).unwrap();
        assert_eq!(sr.feature_dims().len(), 33);
        let (r1, _) = sr.shape(0, &[traj(&a, 39, &[0.0; 8])]).unwrap();
        for row in a.chunks_exact_mut(39) {
            row[33..].iter_mut().for_each(|x| *x += 100.0);
        }
        let (r2, _) = sr.shape(0, &[traj(&a, 39, &[0.0; 8])]).unwrap();
        assert_eq!(r1, r2);
    }

    fn density_setup(reward: DensityReward) -> (StateReward, Vec<Trajectory>) {
        let mut rng = Pcg64::seed_from_u64(5);
        let dim = 3;
        let demos: Vec<Vec<f64>> = (0..4)
            .map(|_| gaussian(&mut rng, 100, dim, 2.0, 0.5))
            .collect();
        let refs: Vec<&[f64]> = demos.iter().map(|d| d.as_slice()).collect();
        let mut c = cfg(RewardKind::Density);
        c.density.reward = reward;
        let sr = StateReward::new(c, &refs, dim, "toy", 42).unwrap();
        let trajs: Vec<Trajectory> = (0..4)
            .map(|_| traj(&gaussian(&mut rng, 50, dim, -2.0, 0.5), dim, &[0.0; 50]))
            .collect();
        (sr, trajs)
    }

    /// Two far-apart Gaussians in 3-D (demo mean +2, policy mean −2, sd 0.5): after a few
    /// iterations the discriminator separates them (balanced accuracy > 0.95) and rewards
    /// demo-like states more than policy-like ones, in both reward forms.
    #[test]
    fn discriminator_learns_separable_states() {
        for form in [DensityReward::NegLogOneMinusD, DensityReward::Logit] {
            let (mut sr, trajs) = density_setup(form);
            let mut last = None;
            for k in 0..10 {
                let (_, stats) = sr.shape(k, &trajs).unwrap();
                last = Some(stats);
            }
            let stats = last.unwrap();
            assert!(
                stats.disc_acc.unwrap() > 0.95,
                "{form:?}: accuracy {:?}",
                stats.disc_acc
            );
            assert!(stats.disc_d_demo.unwrap() > stats.disc_d_policy.unwrap());
            assert!(stats.disc_loss.unwrap() < 0.6, "loss {:?}", stats.disc_loss);
            assert!(close(stats.beta, 0.99f64.powi(9), 1e-12));
            assert_eq!(sr.discriminator().unwrap().steps_taken(), 500);
            // Demo-like states (a fresh draw around +2) against the policy's (−2).
            let mut rng = Pcg64::seed_from_u64(99);
            let demo_like = traj(&gaussian(&mut rng, 40, 3, 2.0, 0.5), 3, &[0.0; 40]);
            let u = sr.terms(&[demo_like, trajs[0].clone()]).unwrap();
            let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
            assert!(
                mean(&u[0]) > mean(&u[1]) + 0.5,
                "{form:?}: {} vs {}",
                mean(&u[0]),
                mean(&u[1])
            );
            if form == DensityReward::NegLogOneMinusD {
                assert!(u.iter().flatten().all(|&x| (0.0..=18.5).contains(&x)));
            }
        }
    }

    /// A restored model continues bit for bit (density: network, Adam moments, RNG).
    #[test]
    fn save_restore_continues_identically() {
        let (mut sr, trajs) = density_setup(DensityReward::NegLogOneMinusD);
        sr.shape(0, &trajs).unwrap();
        sr.shape(1, &trajs).unwrap();
        let bytes = sr.to_bytes();
        let mut restored = StateReward::from_bytes(&bytes).unwrap();
        assert_eq!(restored, sr);
        for k in 2..4 {
            let a = sr.shape(k, &trajs).unwrap();
            let b = restored.shape(k, &trajs).unwrap();
            assert_eq!(a, b);
            let bits =
                |v: &Vec<Vec<f64>>| v.iter().flatten().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&a.0), bits(&b.0));
        }
        assert_eq!(sr.to_bytes(), restored.to_bytes());

        // Matching kinds round-trip too.
        let demo = [0.0, 2.0, 4.0];
        let mut m = StateReward::new(cfg(RewardKind::Dtw), &[&demo], 1, "toy", 0).unwrap();
        let mut m2 = StateReward::from_bytes(&m.to_bytes()).unwrap();
        let t = [traj(&[0.5, 1.5, 3.0, 4.0], 1, &[0.0; 4])];
        assert_eq!(m.shape(5, &t).unwrap(), m2.shape(5, &t).unwrap());

        // Garbage is refused.
        assert!(matches!(
            StateReward::from_bytes(b"nope"),
            Err(LearnerError::Checkpoint(_))
        ));
        let mut cut = bytes.clone();
        cut.truncate(bytes.len() / 2);
        assert!(matches!(
            StateReward::from_bytes(&cut),
            Err(LearnerError::Checkpoint(_))
        ));
        let mut extra = bytes;
        extra.push(0);
        assert!(StateReward::from_bytes(&extra).is_err());
    }

    /// Invalid settings and inputs are refused with a message naming the problem.
    #[test]
    fn bad_config_and_inputs_are_refused() {
        let demo = [0.0, 1.0];
        let msg = |c: StateRewardConfig| match StateReward::new(c, &[&demo], 1, "toy", 0) {
            Err(LearnerError::Config(m)) => m,
            other => panic!("expected a config error, got {other:?}"),
        };
        let base = cfg(RewardKind::Chamfer);
        assert!(msg(StateRewardConfig {
            beta_0: -1.0,
            ..base.clone()
        })
        .contains("beta_0"));
        assert!(msg(StateRewardConfig {
            beta_0: f64::NAN,
            ..base.clone()
        })
        .contains("beta_0"));
        assert!(msg(StateRewardConfig {
            lam_1: 1.5,
            ..base.clone()
        })
        .contains("lam_1"));
        assert!(msg(StateRewardConfig {
            std_floor: 0.0,
            ..base.clone()
        })
        .contains("std_floor"));
        let mut c = base.clone();
        c.density.batch_size = 255;
        assert!(msg(c).contains("batch_size"));
        let mut c = base.clone();
        c.density.hidden = vec![64, 0];
        assert!(msg(c).contains("hidden"));
        let mut c = base.clone();
        c.density.lr = 0.0;
        assert!(msg(c).contains("lr"));
        let c = StateRewardConfig {
            features: Features::HandObject,
            ..base.clone()
        };
        assert!(msg(c).contains("hand_object"));
        assert!(StateRewardConfig::default().validate().is_ok());

        // TOML: the defaults are filled in, unknown keys are refused.
        let c: StateRewardConfig =
            toml::from_str("kind = \"dtw\"\n[density]\nreward = \"logit\"\n").unwrap();
        assert_eq!(c.kind, RewardKind::Dtw);
        assert_eq!(c.density.reward, DensityReward::Logit);
        assert_eq!(c.density.steps, 50);
        assert!(toml::from_str::<StateRewardConfig>("beta = 1.0\n").is_err());
        assert!(toml::from_str::<StateRewardConfig>("kind = \"gail\"\n").is_err());
        assert!(toml::from_str::<StateRewardConfig>("[density]\nstep = 3\n").is_err());

        // Inputs.
        assert!(matches!(
            StateReward::new(base.clone(), &[], 1, "toy", 0),
            Err(LearnerError::BadDemos(_))
        ));
        assert!(matches!(
            StateReward::new(base.clone(), &[&[1.0, f64::NAN]], 1, "toy", 0),
            Err(LearnerError::BadDemos(_))
        ));
        assert!(matches!(
            StateReward::new(base.clone(), &[&[1.0, 2.0, 3.0]], 2, "toy", 0),
            Err(LearnerError::BadDemos(_))
        ));
        let mut sr = StateReward::new(base, &[&demo], 1, "toy", 0).unwrap();
        let wrong_dim = traj(&[0.0, 1.0], 2, &[0.0]);
        assert!(matches!(
            sr.shape(0, &[wrong_dim]),
            Err(LearnerError::BadTrajectory(_))
        ));
        let nan = traj(&[0.0, f64::NAN], 1, &[0.0, 0.0]);
        assert!(matches!(
            sr.shape(0, &[nan]),
            Err(LearnerError::BadTrajectory(_))
        ));
    }

    /// Door-sized timing (not a check): 200 trajectories × 200 steps against 25 demos of
    /// 270 states, 39 dims. `cargo test --release -p soil-learner state_reward -- --ignored --nocapture`
    #[test]
    #[ignore]
    fn door_sized_timing() {
        let mut rng = Pcg64::seed_from_u64(1);
        let dim = 39;
        let demos: Vec<Vec<f64>> = (0..25)
            .map(|_| gaussian(&mut rng, 270, dim, 0.0, 1.0))
            .collect();
        let refs: Vec<&[f64]> = demos.iter().map(|d| d.as_slice()).collect();
        let trajs: Vec<Trajectory> = (0..200)
            .map(|_| traj(&gaussian(&mut rng, 200, dim, 0.3, 1.0), dim, &[0.0; 200]))
            .collect();
        for kind in [
            RewardKind::Chamfer,
            RewardKind::Nearest,
            RewardKind::Dtw,
            RewardKind::Density,
        ] {
            for threads in [1, 2] {
                let c = StateRewardConfig {
                    threads,
                    ..cfg(kind)
                };
                let mut sr = StateReward::new(c, &refs, dim, "door", 0).unwrap();
                let t0 = std::time::Instant::now();
                let (_, stats) = sr.shape(0, &trajs).unwrap();
                println!(
                    "{kind:?} threads {threads}: {:.3} s  {:?}",
                    t0.elapsed().as_secs_f64(),
                    stats.metrics()
                );
            }
        }
    }
}
