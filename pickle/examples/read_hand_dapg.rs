//! Read the hand_dapg demonstrations and policies and report timings.
//!
//! `cargo run --release -p soil-pickle --example read_hand_dapg [DAPG_DIR]`
//! (default: `$SOIL_DATA`, else `../shared/data/dapg` relative to the workspace).

use std::path::PathBuf;
use std::time::Instant;

fn main() {
    let dir = std::env::args()
        .nth(1)
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("SOIL_DATA").map(PathBuf::from))
        .unwrap_or_else(|| {
            PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/dapg")
        });
    let demos = dir.join("demonstrations/door-v0_demos.pickle");
    match std::fs::read(&demos) {
        Err(e) => eprintln!("skipping {}: {e}", demos.display()),
        Ok(bytes) => {
            let mut times = Vec::new();
            let mut n = 0;
            for _ in 0..21 {
                let t = Instant::now();
                let eps = soil_pickle::read_demos(&bytes).expect("demos");
                times.push(t.elapsed().as_secs_f64() * 1e3);
                n = eps.iter().map(|e| e.observations.rows).sum::<usize>();
            }
            times.sort_by(f64::total_cmp);
            println!(
                "{}: {} bytes, {n} steps, 21 reads: min {:.2} ms, median {:.2} ms, max {:.2} ms",
                demos.display(),
                bytes.len(),
                times[0],
                times[10],
                times[20]
            );
        }
    }
    for task in ["relocate", "pen", "door", "hammer"] {
        let p = dir.join(format!("policies/{task}-v0.pickle"));
        let Ok(bytes) = std::fs::read(&p) else {
            continue;
        };
        let t = Instant::now();
        let w = soil_pickle::read_policy(&bytes).expect("policy");
        println!(
            "{}: layers {:?}, {:.2} ms",
            p.display(),
            w.layer_sizes(),
            t.elapsed().as_secs_f64() * 1e3
        );
    }
}
