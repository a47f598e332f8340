//! Property tests: random and mutated input never panics and finishes quickly.

mod common;

use std::time::{Duration, Instant};

use proptest::collection::vec;
use proptest::prelude::*;
use proptest::test_runner::{Config, TestRunner};
use soil_pickle::{loads, read_demos, read_policy, torch_legacy, Limits};

const MAX_TIME: Duration = Duration::from_secs(2);

/// Feed `b` to every entry point; none may panic or take long.
fn all_readers(b: &[u8]) {
    let t = Instant::now();
    let _ = loads(b);
    let _ = read_demos(b);
    let _ = read_policy(b);
    let _ = torch_legacy::load_from_bytes(b, &Limits::default());
    assert!(t.elapsed() < MAX_TIME * 4, "took {:?}", t.elapsed());
}

fn runner(cases: u32) -> TestRunner {
    TestRunner::new(Config {
        cases,
        failure_persistence: None,
        ..Config::default()
    })
}

/// Bytes that look like pickle opcodes more often than uniform noise would.
fn opcode_soup() -> impl Strategy<Value = Vec<u8>> {
    let op = prop_oneof![
        4 => proptest::sample::select(b"()]}.NKMJGXBCqhrjtuesaRbQ\x80\x81\x85\x86\x87\x88\x89\x8a\x8c\x93\x94\x95".to_vec()),
        1 => any::<u8>(),
    ];
    vec(op, 0..512).prop_map(|mut v| {
        v.splice(0..0, [0x80, 3]);
        v
    })
}

proptest! {
    #![proptest_config(Config { cases: 512, failure_persistence: None, ..Config::default() })]

    #[test]
    fn random_bytes(b in vec(any::<u8>(), 0..2048)) {
        all_readers(&b);
    }

    #[test]
    fn random_opcodes(b in opcode_soup()) {
        all_readers(&b);
    }
}

/// Single-byte mutations, truncations and splices of `base`.
fn mutations(base: Vec<u8>) -> impl Strategy<Value = Vec<u8>> {
    let n = base.len();
    let b1 = base.clone();
    let b2 = base.clone();
    let b3 = base;
    prop_oneof![
        // A few byte overwrites.
        vec((0..n, any::<u8>()), 1..8).prop_map(move |muts| {
            let mut b = b1.clone();
            for (i, x) in muts {
                b[i] = x;
            }
            b
        }),
        // Truncation after a mutation.
        ((0..n), (0..n), any::<u8>()).prop_map(move |(cut, i, x)| {
            let mut b = b2.clone();
            b[i] = x;
            b.truncate(cut.max(1));
            b
        }),
        // Splice: a chunk moved elsewhere (duplicating or skipping structure).
        ((0..n), (0..n), (0..n.min(4096))).prop_map(move |(from, to, len)| {
            let mut b = b3.clone();
            let chunk: Vec<u8> = b[from..(from + len).min(n)].to_vec();
            b.splice(to..to, chunk);
            b
        }),
    ]
}

#[test]
fn mutated_demo_prefix() {
    let Some(bytes) = common::read(common::DOOR_DEMOS) else {
        return;
    };
    let prefix = bytes[..65536].to_vec();
    runner(256)
        .run(&mutations(prefix), |b| {
            let t = Instant::now();
            let _ = read_demos(&b);
            let _ = loads(&b);
            prop_assert!(t.elapsed() < MAX_TIME, "took {:?}", t.elapsed());
            Ok(())
        })
        .unwrap();
}

#[test]
fn mutated_policy() {
    let Some(bytes) = common::read(&common::policy_path("door")) else {
        return;
    };
    runner(384)
        .run(&mutations(bytes), |b| {
            let t = Instant::now();
            let _ = read_policy(&b);
            prop_assert!(t.elapsed() < MAX_TIME, "took {:?}", t.elapsed());
            Ok(())
        })
        .unwrap();
}

#[test]
fn mutated_small_demos() {
    // A complete small file, so mutations also reach the hand_dapg validation.
    runner(1024)
        .run(&mutations(common::fixtures::MINI_DEMOS.to_vec()), |b| {
            let _ = read_demos(&b);
            Ok(())
        })
        .unwrap();
}
