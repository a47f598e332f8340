//! `soil train`: one training run of Algorithm 1 (algorithms §9.5) or a baseline method.

pub mod checkpoint;
pub mod config;
pub mod rundir;
pub mod serial;

pub use config::{Method, RunConfig};
