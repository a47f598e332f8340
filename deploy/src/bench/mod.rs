//! `soil bench`: release-build benchmarks whose claims are ratios against a baseline measured
//! in the same run.
//!
//! * [`sim`]: env steps/s of each task against bare `mj_step` on the same model.
//! * [`cluster`]: the distributed runtime against the serial trainer and `mj_step`: sampling
//!   throughput with 1..N actors, the iteration's time split, publish → receive latency, idle
//!   CPU of waiting processes, and each process's peak resident and shared memory.
//! * [`soak`]: a cluster run under random SIGKILLs against the same run without faults.

pub mod cluster;
mod procfs;
pub mod render;
mod sim;
pub mod soak;

pub use sim::{sim, SimBench};
