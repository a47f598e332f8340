//! Buffer memory measured with a counting allocator: fill 100 k transitions of a 39/28 task,
//! scale to 1 M (algorithms spec §9.2: 1 M transitions must fit in ≤ 0.5 GB).

mod common;
use soil_inverse::{BufferKind, ReplayBuffer};
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicIsize, Ordering};

struct Counting;
static LIVE: AtomicIsize = AtomicIsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        LIVE.fetch_add(l.size() as isize, Ordering::Relaxed);
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        LIVE.fetch_sub(l.size() as isize, Ordering::Relaxed);
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        LIVE.fetch_add(n as isize - l.size() as isize, Ordering::Relaxed);
        unsafe { System.realloc(p, l, n) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn one_hundred_thousand_transitions_measured_and_scaled() {
    let trajs: Vec<_> = (0..500)
        .map(|k| common::make_traj(0, k, 39, 28, vec![0.25; 201 * 39], vec![0.5; 200 * 28]))
        .collect();
    let before = LIVE.load(Ordering::Relaxed);
    let mut b = ReplayBuffer::new(BufferKind::Fifo, 1_000_000, 39, 28);
    b.push_batch(&trajs);
    let used = (LIVE.load(Ordering::Relaxed) - before) as f64;
    assert_eq!(b.len(), 100_000);
    let per_million = used * 10.0;
    eprintln!(
        "measured {used} B for 100k transitions -> {:.1} MB per 1M",
        per_million / 1e6
    );
    assert!(per_million <= 0.5e9, "{per_million} B per 1M transitions");
    let reported = b.memory_bytes() as f64;
    assert!(
        (reported - used).abs() / used < 0.02,
        "memory_bytes {reported} vs measured {used}"
    );
}
