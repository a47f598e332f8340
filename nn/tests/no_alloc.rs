//! The rollout path (`mean`, `sample`, `Mlp::forward_single`) and warmed-up batched passes
//! do not allocate. A counting global allocator tracks allocations per thread.

use rand::SeedableRng;
use rand_pcg::Pcg64;
use soil_nn::{Activation, GaussianPolicy, MatmulPath, Mlp, MlpWorkspace};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

struct Counting;

thread_local! {
    static ALLOCS: Cell<usize> = const { Cell::new(0) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        let _ = ALLOCS.try_with(|c| c.set(c.get() + 1));
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        let _ = ALLOCS.try_with(|c| c.set(c.get() + 1));
        unsafe { System.realloc(p, l, n) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocations(f: impl FnOnce()) -> usize {
    let before = ALLOCS.with(Cell::get);
    f();
    ALLOCS.with(Cell::get) - before
}

#[test]
fn rollout_path_does_not_allocate() {
    // The kernel path is chosen once per process, reading SOIL_KERNEL (an allocation); what
    // must not allocate is every call after that.
    soil_nn::cpu::kernel_path();
    let mut rng = Pcg64::seed_from_u64(1);
    let p = GaussianPolicy::new(45, 24, &[64, 64], 0.0, &mut rng);
    let obs = vec![0.3; 45];
    let mut a = vec![0.0; 24];
    let n = allocations(|| {
        for _ in 0..100 {
            p.sample(&obs, &mut rng, &mut a);
            p.mean(&obs, &mut a);
        }
    });
    assert_eq!(n, 0, "sample/mean allocated {n} times");
    let net = Mlp::new(&[92, 256, 256, 24], Activation::Relu, &mut rng);
    let x = vec![0.1; 92];
    let n = allocations(|| net.forward_single(&x, &mut a));
    assert_eq!(n, 0);
}

#[test]
fn warmed_up_batched_passes_reuse_the_workspace() {
    // The loop path has no allocation of its own (the gemm path's only allocations are
    // matrixmultiply's internal packing buffers, outside this crate's control).
    let mut rng = Pcg64::seed_from_u64(2);
    let mut net = Mlp::new(&[39, 32, 32, 28], Activation::Tanh, &mut rng);
    net.set_matmul_path(MatmulPath::Loops);
    let x = vec![0.2; 500 * 39];
    let dout = vec![0.1; 500 * 28];
    let tangent = vec![0.01; net.num_params()];
    let mut g = vec![0.0; net.num_params()];
    let mut dx = vec![0.0; x.len()];
    let mut jv = vec![0.0; 500 * 28];
    let mut ws = MlpWorkspace::new();
    let mut run = |ws: &mut MlpWorkspace, batch: usize| {
        net.forward(&x[..batch * 39], ws);
        net.backward(ws, &dout[..batch * 28], &mut g, Some(&mut dx[..batch * 39]));
        net.jvp(ws, &tangent, &mut jv[..batch * 28]);
    };
    run(&mut ws, 500); // warm-up at the largest batch
    let n = allocations(|| {
        for batch in [500, 64, 500, 1, 333] {
            run(&mut ws, batch);
        }
    });
    assert_eq!(n, 0, "batched passes allocated {n} times after warm-up");
}

#[test]
fn policy_batched_passes_reuse_their_workspace() {
    let mut rng = Pcg64::seed_from_u64(3);
    let mut p = GaussianPolicy::new(39, 28, &[32, 32], 0.0, &mut rng);
    p.set_matmul_path(MatmulPath::Loops);
    let obs = vec![0.2; 300 * 39];
    let act = vec![0.1; 300 * 28];
    let w = vec![1.0; 300];
    let mut g = vec![0.0; p.num_params()];
    let mut fv = vec![0.0; p.num_params()];
    let v = vec![0.01; p.num_params()];
    p.accumulate_grad_log_likelihood(&obs, &act, &w, &mut g);
    p.fisher(&obs).apply(&v, &mut fv);
    let n = allocations(|| {
        p.accumulate_grad_log_likelihood(&obs, &act, &w, &mut g);
        p.accumulate_grad_mse(&obs, &act, &mut g);
    });
    assert_eq!(n, 0, "gradient passes allocated {n} times after warm-up");
    let mut fisher = p.fisher(&obs);
    let n = allocations(|| {
        for _ in 0..10 {
            fisher.apply(&v, &mut fv);
        }
    });
    assert_eq!(n, 0, "Fisher applications allocated {n} times");
}
