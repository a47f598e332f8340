//! Seeds derived from one run seed by a keyed hash, never drawn from a shared stream, so that
//! the work of iteration k is the same whoever runs it, in whatever order (architecture §1).

use crate::{Mode, WorkItem};

/// SplitMix64's finalizer: a bijective 64-bit mix with full avalanche.
pub const fn mix(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// What a seed is for; distinct purposes never share seeds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u64)]
pub enum Purpose {
    /// Training rollout `j` of iteration `k`.
    Train = 1,
    /// Evaluation episode `j` (the same every iteration: `k` is ignored).
    Eval = 2,
    /// Network initialization and learner-side randomness (minibatches).
    Learner = 3,
    /// The inverse model's initialization and minibatches.
    Inverse = 4,
    /// Recording demonstrations.
    Demo = 5,
}

/// `seed = f(run_seed, purpose, k, j)`.
pub fn derive(run_seed: u64, purpose: Purpose, k: u64, j: u64) -> u64 {
    let k = if purpose == Purpose::Eval { 0 } else { k };
    mix(mix(mix(mix(run_seed) ^ purpose as u64) ^ k) ^ j)
}

/// The training work items of iteration `k`: episode j runs on `derive(seed, Train, k, j)`
/// (the serial trainer and the distributed learner both use these).
pub fn train_items(seed: u64, k: usize, n: usize) -> Vec<WorkItem> {
    (0..n as u32)
        .map(|j| WorkItem {
            iteration: k as u32,
            episode: j,
            seed: derive(seed, Purpose::Train, k as u64, j as u64),
            mode: Mode::Train,
        })
        .collect()
}

/// The fixed evaluation items (the same every iteration; `iteration` is 0).
pub fn eval_items(seed: u64, episodes: usize, mode: Mode) -> Vec<WorkItem> {
    (0..episodes as u32)
        .map(|j| WorkItem {
            iteration: 0,
            episode: j,
            seed: derive(seed, Purpose::Eval, 0, j as u64),
            mode,
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seeds_differ_across_every_coordinate() {
        let base = derive(123, Purpose::Train, 4, 7);
        assert_ne!(base, derive(124, Purpose::Train, 4, 7));
        assert_ne!(base, derive(123, Purpose::Eval, 4, 7));
        assert_ne!(base, derive(123, Purpose::Train, 5, 7));
        assert_ne!(base, derive(123, Purpose::Train, 4, 8));
        assert_ne!(
            derive(1, Purpose::Train, 0, 1),
            derive(1, Purpose::Train, 1, 0)
        );
        assert_eq!(
            derive(9, Purpose::Eval, 3, 2),
            derive(9, Purpose::Eval, 0, 2)
        );
    }
}
