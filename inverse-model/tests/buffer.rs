//! Replay buffer: FIFO eviction order and capacity, `none`, `unbounded`, uniform sampling,
//! memory layout (algorithms spec §9.2 "Replay buffer", §10).

mod common;
use common::tagged_traj;
use rand::SeedableRng;
use rand_pcg::Pcg64;
use soil_inverse::{BufferKind, ReplayBuffer};

fn tag_of(x: f32) -> (u32, u32) {
    let v = x as u32;
    (v / 1000, v % 1000)
}

#[test]
fn fifo_evicts_oldest_transitions_first_and_keeps_capacity() {
    let mut b = ReplayBuffer::new(BufferKind::Fifo, 10, 2, 1);
    b.push_batch(&[tagged_traj(1, 4, 2, 1), tagged_traj(2, 4, 2, 1)]);
    assert_eq!(b.len(), 8);
    b.push(&tagged_traj(3, 4, 2, 1));
    assert_eq!(b.len(), 10, "capacity");
    assert_eq!(b.total_inserted(), 12);
    // The two oldest transitions (tag 1, t = 0, 1) are gone; order is insertion order.
    let order: Vec<(u32, u32)> = b.iter().map(|tr| tag_of(tr.s[0])).collect();
    let expect: Vec<(u32, u32)> = [(1, 2), (1, 3)]
        .into_iter()
        .chain((0..4).map(|t| (2, t)))
        .chain((0..4).map(|t| (3, t)))
        .collect();
    assert_eq!(order, expect);
    // Transitions stay consistent: s_{t+1} is the next row, a_t the matching action.
    for tr in b.iter() {
        let (tag, t) = tag_of(tr.s[0]);
        assert_eq!(tag_of(tr.s_next[0]), (tag, t + 1));
        assert_eq!(tr.a[0], (tag * 1000 + t) as f32 + 0.5);
    }
    assert_eq!(b.num_trajectories(), 3);
    b.push(&tagged_traj(4, 4, 2, 1));
    assert_eq!(b.len(), 10);
    assert_eq!(b.num_trajectories(), 3, "trajectory 1 dropped entirely");
    assert_eq!(tag_of(b.get(0).s[0]), (2, 2));
    assert_eq!(tag_of(b.get(9).s[0]), (4, 3));
    // A single trajectory longer than the capacity keeps its newest transitions.
    b.push(&tagged_traj(5, 25, 2, 1));
    assert_eq!(b.len(), 10);
    assert_eq!(b.num_trajectories(), 1);
    assert_eq!(tag_of(b.get(0).s[0]), (5, 15));
}

#[test]
fn none_keeps_only_the_latest_batch() {
    let mut b = ReplayBuffer::new(BufferKind::None, 0, 2, 1);
    b.push_batch(&[tagged_traj(1, 5, 2, 1), tagged_traj(2, 5, 2, 1)]);
    assert_eq!(b.len(), 10);
    b.push_batch(&[tagged_traj(3, 3, 2, 1)]);
    assert_eq!(b.len(), 3);
    assert!(b.iter().all(|tr| tag_of(tr.s[0]).0 == 3));
}

#[test]
fn unbounded_grows() {
    let mut b = ReplayBuffer::new(BufferKind::Unbounded, 5, 2, 1);
    for k in 0..20 {
        b.push_batch(&[tagged_traj(k, 7, 2, 1)]);
        assert_eq!(b.len(), 7 * (k as usize + 1));
    }
    assert_eq!(tag_of(b.get(0).s[0]), (0, 0));
}

#[test]
fn empty_trajectories_are_skipped() {
    let mut b = ReplayBuffer::new(BufferKind::Fifo, 100, 2, 1);
    b.push(&tagged_traj(1, 0, 2, 1));
    assert!(b.is_empty());
    assert_eq!(b.num_trajectories(), 0);
}

#[test]
fn sampling_is_uniform_over_transitions() {
    // Trajectories of very different lengths: uniform over transitions, not over trajectories.
    let mut b = ReplayBuffer::new(BufferKind::Fifo, 1000, 1, 1);
    b.push_batch(&[
        tagged_traj(1, 2, 1, 1),
        tagged_traj(2, 30, 1, 1),
        tagged_traj(3, 8, 1, 1),
    ]);
    let len = b.len();
    let mut counts = vec![0usize; len];
    let mut rng = Pcg64::seed_from_u64(3);
    let draws = 400_000;
    let index: std::collections::HashMap<(u32, u32), usize> = b
        .iter()
        .enumerate()
        .map(|(i, tr)| (tag_of(tr.s[0]), i))
        .collect();
    for _ in 0..draws {
        counts[index[&tag_of(b.sample(&mut rng).s[0])]] += 1;
    }
    let expect = draws as f64 / len as f64;
    let chi2: f64 = counts
        .iter()
        .map(|&c| (c as f64 - expect).powi(2) / expect)
        .sum();
    // 39 degrees of freedom: the 99.99 % quantile is ≈ 80.
    assert!(chi2 < 80.0, "chi² = {chi2}, counts {counts:?}");
}

#[test]
fn memory_layout_of_one_million_door_transitions_is_under_half_a_gigabyte() {
    let bytes = ReplayBuffer::layout_bytes(1_000_000, 200, 39, 28);
    assert!(bytes <= 500_000_000, "{bytes} bytes");
    // f32, no duplicated s′: ≈ (201/200·39 + 28)·4 B per transition.
    let ideal = 1_000_000.0 * (201.0 / 200.0 * 39.0 + 28.0) * 4.0;
    assert!((bytes as f64) < ideal * 1.01, "{bytes} vs {ideal}");
    // The actual allocations of a 20k buffer agree with the layout formula.
    let mut b = ReplayBuffer::new(BufferKind::Fifo, 1_000_000, 39, 28);
    for k in 0..100 {
        b.push(&common::make_traj(
            0,
            k,
            39,
            28,
            vec![0.5; 201 * 39],
            vec![0.1; 200 * 28],
        ));
    }
    let est = ReplayBuffer::layout_bytes(20_000, 200, 39, 28) as f64;
    let real = b.memory_bytes() as f64;
    assert!(
        (real - est).abs() / est < 0.02,
        "memory_bytes {real} vs layout {est}"
    );
}
