//! The streamed schedule (`inverse.schedule = "streaming"`, issue 18): a function of the data
//! alone, whatever the interleaving of arrivals and updates, and a model as good as the batch
//! schedule's.

mod common;
use common::LinearSystem;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;
use soil_inverse::{InverseConfig, InverseStats, InverseTrainer, Labels, Precision, Schedule};
use soil_protocol::demos::DemoSet;
use soil_protocol::Trajectory;

fn cfg() -> InverseConfig {
    InverseConfig {
        hidden_sizes: vec![32, 32],
        n_inv: 50,
        batch_size: 64,
        schedule: Schedule::Streaming,
        ..Default::default()
    }
}

/// Iteration `it`'s batch of 7 as slots, episode 3 diverged.
fn slots_of(batch: &[Trajectory]) -> Vec<Option<&Trajectory>> {
    let mut slots: Vec<Option<&Trajectory>> = batch.iter().map(Some).collect();
    slots[3] = None;
    slots
}

fn bits(l: &Labels, s: &InverseStats) -> (Vec<u64>, [u64; 3], usize) {
    (
        l.actions.iter().map(|x| x.to_bits()).collect(),
        [
            s.inv_loss_train.to_bits(),
            s.inv_err_new.to_bits(),
            s.inv_err_demo.unwrap().to_bits(),
        ],
        s.buffer_size,
    )
}

/// One iteration driven by a random interleaving: at each point either the next slot (when
/// it may be observed) or the next due update, chosen by `rng`; then `stream_finish`.
fn interleaved(
    tr: &mut InverseTrainer,
    slots: &[Option<&Trajectory>],
    demos: &DemoSet,
    rng: &mut Pcg64,
) -> (Labels, InverseStats) {
    tr.stream_begin(slots.len());
    let mut next = 0;
    while next < slots.len() {
        let observe = tr.stream_can_observe() && rng.random_bool(0.3);
        if observe {
            tr.stream_observe(slots[next]).unwrap();
            next += 1;
        } else if !tr.stream_step(demos) {
            // nothing due: the next slot must be allowed now
            tr.stream_observe(slots[next]).unwrap();
            next += 1;
        }
    }
    tr.stream_finish(demos).unwrap()
}

#[test]
fn any_interleaving_of_arrivals_and_updates_gives_the_same_bits() {
    let sys = LinearSystem::new(5, 3, 1);
    let demos = sys.demos(&[20, 31], 2);
    for precision in [Precision::F64, Precision::F32] {
        let c = InverseConfig { precision, ..cfg() };
        let mut want = vec![];
        let mut tr = InverseTrainer::new(c.clone(), 5, 3, 9).unwrap();
        for it in 0..3 {
            let batch = sys.batch(it, 7, 30, 100 + it as u64);
            let (l, s) = tr.iteration_streamed(&slots_of(&batch), &demos).unwrap();
            want.push(bits(&l, &s));
        }
        for order_seed in [1u64, 2, 3] {
            let mut rng = Pcg64::seed_from_u64(order_seed);
            let mut tr = InverseTrainer::new(c.clone(), 5, 3, 9).unwrap();
            for it in 0..3 {
                let batch = sys.batch(it, 7, 30, 100 + it as u64);
                let (l, s) = interleaved(&mut tr, &slots_of(&batch), &demos, &mut rng);
                assert_eq!(
                    bits(&l, &s),
                    want[it as usize],
                    "{precision:?}, order {order_seed}, iteration {it}"
                );
            }
        }
    }
}

#[test]
fn a_slot_before_its_updates_ran_is_refused_and_finishing_early_too() {
    let sys = LinearSystem::new(4, 2, 3);
    let demos = sys.demos(&[20], 4);
    let batch = sys.batch(0, 4, 20, 5);
    let mut tr = InverseTrainer::new(cfg(), 4, 2, 1).unwrap();
    tr.stream_begin(4);
    tr.stream_observe(Some(&batch[0])).unwrap();
    // slot 0's updates (12 of 50) are due and have not run: slot 1 must wait
    assert!(!tr.stream_can_observe());
    assert!(tr.stream_observe(Some(&batch[1])).is_err());
    assert!(tr.stream_finish(&demos).is_err(), "3 slots are missing");
    let mut steps = 0;
    while tr.stream_step(&demos) {
        steps += 1;
    }
    assert_eq!(steps, 13, "updates 0..13 belong to slot 0 (⌊u·4/50⌋ = 0)");
    tr.stream_observe(Some(&batch[1])).unwrap();
}

#[test]
fn leading_diverged_slots_skip_their_updates_and_the_rest_still_trains() {
    let sys = LinearSystem::new(4, 2, 6);
    let demos = sys.demos(&[20], 7);
    let batch = sys.batch(0, 4, 20, 8);
    let mut tr = InverseTrainer::new(cfg(), 4, 2, 1).unwrap();
    let slots = [None, None, Some(&batch[2]), Some(&batch[3])];
    let (l, s) = tr.iteration_streamed(&slots, &demos).unwrap();
    assert_eq!(s.buffer_size, 40);
    assert_eq!(
        tr.train_steps(),
        25,
        "the 25 updates of the two empty slots are skipped"
    );
    assert!(s.inv_loss_train.is_finite() && l.len() == 19);
}

#[test]
fn the_streamed_model_learns_the_linear_inverse_as_the_batch_one_does() {
    let sys = LinearSystem::new(8, 4, 11);
    let demos = sys.demos(&[60, 45, 80], 999);
    let mut errs = vec![];
    for schedule in [Schedule::Batch, Schedule::Streaming] {
        let c = InverseConfig {
            hidden_sizes: vec![64, 64],
            n_inv: 600,
            batch_size: 128,
            schedule,
            ..Default::default()
        };
        let mut tr = InverseTrainer::new(c, 8, 4, 1).unwrap();
        let mut last = f64::NAN;
        for it in 0..6 {
            let batch = sys.batch(it, 20, 50, 100 + it as u64);
            let (_, s) = match schedule {
                Schedule::Batch => tr.iteration(&batch, &demos).unwrap(),
                Schedule::Streaming => {
                    let slots: Vec<_> = batch.iter().map(Some).collect();
                    tr.iteration_streamed(&slots, &demos).unwrap()
                }
            };
            last = s.inv_err_demo.unwrap() / 4.0;
        }
        errs.push(last);
    }
    eprintln!(
        "per-element demo MSE: batch {:.2e}, streaming {:.2e}",
        errs[0], errs[1]
    );
    assert!(
        errs[1] < 1e-2 / 3.0,
        "streamed model: per-element MSE {}",
        errs[1]
    );
    assert!(
        errs[1] < 3.0 * errs[0],
        "streamed {} against batch {}",
        errs[1],
        errs[0]
    );
}
