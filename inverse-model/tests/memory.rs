//! Memory measured with a counting allocator: the buffer (fill 100 k transitions of a 39/28
//! task, scale to 1 M; algorithms spec §9.2: 1 M transitions must fit in ≤ 0.5 GB), and the
//! peak of loading a checkpoint (a resume must not hold the buffer twice).

mod common;
use soil_inverse::{BufferKind, InverseConfig, InverseTrainer, ReplayBuffer};
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicIsize, Ordering};
use std::sync::Mutex;

struct Counting;
static LIVE: AtomicIsize = AtomicIsize::new(0);
static PEAK: AtomicIsize = AtomicIsize::new(0);
/// The counters are process-wide: the tests measure one at a time.
static SERIAL: Mutex<()> = Mutex::new(());

fn grew(by: isize) {
    let now = LIVE.fetch_add(by, Ordering::Relaxed) + by;
    PEAK.fetch_max(now, Ordering::Relaxed);
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        grew(l.size() as isize);
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        LIVE.fetch_sub(l.size() as isize, Ordering::Relaxed);
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        grew(n as isize - l.size() as isize);
        unsafe { System.realloc(p, l, n) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn one_hundred_thousand_transitions_measured_and_scaled() {
    let _one = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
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

/// Loading a checkpoint reads the buffer straight into place: the load's peak is the loaded
/// trainer plus a small scratch, not the file and the trainer side by side (a whole-file read
/// would peak at about twice the buffer).
#[test]
fn loading_a_checkpoint_does_not_hold_the_buffer_twice() {
    let _one = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let cfg = InverseConfig {
        hidden_sizes: vec![8],
        n_inv: 1,
        batch_size: 4,
        ..Default::default()
    };
    let mut tr = InverseTrainer::new(cfg, 39, 28, 1).unwrap();
    // 200 trajectories × 200 steps: 40 k transitions, ≈ 10.8 MB of buffer.
    let trajs: Vec<_> = (0..200)
        .map(|k| {
            let obs = (0..201 * 39).map(|i| (i % 97) as f32 * 0.01).collect();
            let act = (0..200 * 28).map(|i| (i % 13) as f32 * 0.05).collect();
            common::make_traj(0, k, 39, 28, obs, act)
        })
        .collect();
    tr.observe_batch(&trajs).unwrap();
    drop(trajs);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("inverse.ckpt");
    tr.save(&path).unwrap();
    let file = std::fs::metadata(&path).unwrap().len() as isize;
    let expected = tr.to_bytes();
    drop(tr);

    let before = LIVE.load(Ordering::Relaxed);
    PEAK.store(before, Ordering::Relaxed);
    let back = InverseTrainer::load(&path).unwrap();
    let peak = PEAK.load(Ordering::Relaxed) - before;
    let kept = LIVE.load(Ordering::Relaxed) - before;
    eprintln!("file {file} B, loaded trainer {kept} B, peak while loading {peak} B");
    assert!(file > 10_000_000, "the checkpoint is {file} B");
    assert!(
        peak <= kept + (2 << 20),
        "loading peaked at {peak} B for a trainer of {kept} B (file {file} B)"
    );
    assert_eq!(
        back.to_bytes(),
        expected,
        "the streamed load is the same trainer"
    );
}
