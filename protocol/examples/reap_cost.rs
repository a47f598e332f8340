//! What one look for dead nodes costs in this machine's iceoryx2 domain (`SOIL_IOX2_DOMAIN`,
//! default: the default domain): `cargo run --release -p soil-protocol --example reap_cost`.
//! It grows with the leftovers of earlier crashed processes; see `wire::REAP_EVERY`.
fn main() {
    let n = 20;
    let t = std::time::Instant::now();
    let mut dead = 0;
    for _ in 0..n {
        dead += soil_protocol::wire::reap_dead_nodes::<iceoryx2::service::ipc::Service>().len();
    }
    println!(
        "{:.2} ms per look, {} dead processes per look",
        t.elapsed().as_secs_f64() * 1e3 / n as f64,
        dead / n
    );
}
