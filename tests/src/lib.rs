//! End-to-end tests across real processes, in `tests/`: `cluster.rs` (the `soil cluster`
//! launcher supervising learner, inverse trainer and actors; crash restarts; what `iox2` shows;
//! exit codes and log files) and `distributed.rs` (the distributed runtime gives the serial
//! trainer's bytes with any number of actors, through SIGKILLed, stalled and paused
//! processes). They run the release binaries of the other crates, which
//! `cargo test --workspace --release` builds first; run alone, a test whose binaries are
//! missing says so and is skipped. The library itself is empty.
