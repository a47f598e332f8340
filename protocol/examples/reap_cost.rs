//! What one look for dead nodes costs in this machine's iceoryx2 domain (`SOIL_IOX2_DOMAIN`,
//! default: the default domain), before and after the looks have finished the leftovers that
//! iceoryx2 alone cannot remove (`wire::remove_blocking_tags`):
//! `cargo run --release -p soil-protocol --example reap_cost`. See `wire::Reaper`.
use iceoryx2::prelude::SemanticString;
use iceoryx2::service::ipc::Service;
use soil_protocol::wire;
use std::time::Instant;

fn entries() -> usize {
    let dir = wire::config().global.node_dir();
    let dir = String::from_utf8_lossy(dir.as_bytes()).into_owned();
    std::fs::read_dir(dir).map(|d| d.count()).unwrap_or(0)
}

fn main() {
    let before = entries();
    let t = Instant::now();
    wire::reap_dead_nodes::<Service>();
    let first = t.elapsed();
    // the second look removes the nodes the first one unblocked
    wire::reap_dead_nodes::<Service>();
    let after = entries();
    let n = 20;
    let t = Instant::now();
    for _ in 0..n {
        wire::reap_dead_nodes::<Service>();
    }
    println!(
        "{before} node entries, first look {:.2} ms; after two looks {after} entries, {:.2} ms per look",
        first.as_secs_f64() * 1e3,
        t.elapsed().as_secs_f64() * 1e3 / n as f64
    );
}
