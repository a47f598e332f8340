//! The `soil` command line: evaluation, demonstrations, benchmarks (and, as they land,
//! training, the local cluster, experiments and plots). Each subcommand is a module; this
//! library is also what the end-to-end tests drive.

pub mod bench;
pub mod cluster;
pub mod consistency;
pub mod data;
pub mod demos;
pub mod diagnose;
pub mod eval;
pub mod experiment;
pub mod figure;
pub mod interrupt;
pub mod plot;
pub mod progress;
pub mod render;
pub mod report;
pub mod summarize;
pub mod train;
