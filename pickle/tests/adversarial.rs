//! Hostile and broken input: refused globals, truncation at every cut point, lengths that lie,
//! nesting and memo bombs, and the limits.

mod common;

use std::time::{Duration, Instant};

use common::fixtures::{EVAL_P4, OS_SYSTEM, OS_SYSTEM_CALL};
use common::W;
use soil_pickle::{loads, read_demos, read_policy, Limits, PickleError, Unpickler};

/// Run `f`, asserting it finishes within `max`.
fn timed<T>(max: Duration, f: impl FnOnce() -> T) -> T {
    let t = Instant::now();
    let r = f();
    assert!(t.elapsed() < max, "took {:?}", t.elapsed());
    r
}

fn limit_err(e: &PickleError, what: &str) {
    assert!(
        matches!(e, PickleError::LimitExceeded { what: w, .. } if w.contains(what)),
        "expected limit on {what:?}, got: {e}"
    );
}

#[test]
fn dangerous_globals_are_refused_by_name() {
    let mut w = W::proto(3);
    w.global("os", "system")
        .str_("echo pwned")
        .tuple_n(1)
        .reduce()
        .stop();
    let e = loads(&w.finish()).unwrap_err();
    assert_eq!(
        e,
        PickleError::GlobalNotAllowed {
            module: "os".into(),
            name: "system".into(),
            offset: 2
        }
    );
    assert_eq!(e.to_string(), "global not allowed: os.system (at byte 2)");

    // As CPython writes them (os.system pickles as posix.system), and STACK_GLOBAL.
    for (bytes, want) in [
        (OS_SYSTEM, "posix.system"),
        (OS_SYSTEM_CALL, "posix.system"),
        (EVAL_P4, "builtins.eval"),
    ] {
        let e = loads(bytes).unwrap_err().to_string();
        assert!(e.contains(&format!("global not allowed: {want}")), "{e}");
    }
    // The allow-list is exact: allowed modules do not open other names in them.
    let mut w = W::proto(3);
    w.global("builtins", "exec").stop();
    assert!(loads(&w.finish())
        .unwrap_err()
        .to_string()
        .contains("global not allowed: builtins.exec"));
    let mut w = W::proto(3);
    w.global("numpy", "load").stop();
    assert!(loads(&w.finish())
        .unwrap_err()
        .to_string()
        .contains("global not allowed: numpy.load"));
    // Even allowed callables are never executed: getattr stays a symbolic call.
    let mut w = W::proto(3);
    w.global("builtins", "getattr")
        .global("torch._C", "_VariableFunctions")
        .str_("system")
        .tuple_n(2)
        .reduce()
        .stop();
    let v = loads(&w.finish()).unwrap();
    assert_eq!(v.class_name(), Some(("builtins", "getattr")));
}

#[test]
fn lying_lengths_fail_cheaply() {
    // BINBYTES claiming 2^31 bytes in a 12-byte file; with an allocation budget of 4 KiB to
    // show nothing of that size is allocated.
    let tiny = Limits {
        max_alloc_bytes: 4096,
        ..Limits::default()
    };
    let bomb = b"\x80\x03B\x00\x00\x00\x80xyz.";
    let e = timed(Duration::from_millis(50), || {
        Unpickler::new().with_limits(tiny).load(bomb)
    })
    .unwrap_err();
    assert_eq!(
        e,
        PickleError::Truncated {
            offset: 7,
            what: "BINBYTES",
            needed: 1 << 31,
            available: 4
        }
    );
    assert_eq!(
        e.to_string(),
        "truncated at byte 7 while reading BINBYTES: needs 2147483648 bytes, 4 left"
    );
    for bomb in [
        &b"\x80\x03X\xff\xff\xff\xffab."[..],
        b"\x80\x03\x8a\xffab",
        b"\x80\x03C\xff",
        b"\x80\x03\x8c\xff",
    ] {
        let e = Unpickler::new().with_limits(tiny).load(bomb).unwrap_err();
        assert!(matches!(e, PickleError::Truncated { .. }), "{e}");
    }
    // A GLOBAL line without a newline.
    let mut long = b"\x80\x03c".to_vec();
    long.extend(std::iter::repeat_n(b'a', 100_000));
    assert!(loads(&long)
        .unwrap_err()
        .to_string()
        .contains("line longer than 1024 bytes"));
}

#[test]
fn huge_array_claims_fail_before_allocating() {
    let tiny = Limits {
        max_alloc_bytes: 1 << 20,
        ..Limits::default()
    };
    let un = Unpickler::new().with_limits(tiny);
    let mut w = W::proto(3);
    w.np_array("f8", "<", &[1_000_000, 1_000_000], false, &[0; 16])
        .stop();
    let e = un.load(&w.finish()).unwrap_err();
    assert!(
        e.to_string().contains(
            "array of 1000000000000 elements (shape [1000000, 1000000]) exceeds the limit"
        ),
        "{e}"
    );
    let mut w = W::proto(3);
    w.np_array("f8", "<", &[1 << 40, 1 << 40], false, &[0; 16])
        .stop();
    assert!(un
        .load(&w.finish())
        .unwrap_err()
        .to_string()
        .contains("overflows"));
    // Within the element limit but over the allocation budget.
    let mut w = W::proto(3);
    w.np_array("u1", "|", &[1 << 20], false, &vec![0; 1 << 20])
        .stop();
    limit_err(&un.load(&w.finish()).unwrap_err(), "total allocation");
}

#[test]
fn nesting_bombs_hit_the_depth_limit() {
    // MARK / EMPTY_LIST nesting.
    let mut b = b"\x80\x03".to_vec();
    for _ in 0..100_000 {
        b.extend_from_slice(b"(]");
    }
    let e = timed(Duration::from_secs(1), || loads(&b)).unwrap_err();
    limit_err(&e, "MARK nesting depth");

    // Lists nested without MARKs: N lists, then N-1 APPENDs.
    let mut b = b"\x80\x03".to_vec();
    b.extend(std::iter::repeat_n(b']', 100_000));
    b.extend(std::iter::repeat_n(b'a', 99_999));
    b.push(b'.');
    let e = timed(Duration::from_secs(1), || loads(&b)).unwrap_err();
    limit_err(&e, "nesting depth of the result");

    // A chain of TUPLE1 (no stack growth at all).
    let mut b = b"\x80\x03N".to_vec();
    b.extend(std::iter::repeat_n(0x85u8, 1_000_000));
    b.push(b'.');
    let e = timed(Duration::from_secs(2), || loads(&b)).unwrap_err();
    limit_err(&e, "nesting depth of the result");

    // A list that contains itself (a cycle), as CPython pickles it.
    let e = loads(common::fixtures::SELF_LIST).unwrap_err();
    limit_err(&e, "a cycle");
}

#[test]
fn memo_amplification_hits_a_limit() {
    // A list appended to itself through the memo many times: a cycle, caught by depth.
    let mut b = b"\x80\x03]q\x00(".to_vec();
    for _ in 0..100_000 {
        b.extend_from_slice(b"h\x00");
    }
    b.extend_from_slice(b"e.");
    let e = timed(Duration::from_secs(1), || loads(&b)).unwrap_err();
    limit_err(&e, "nesting depth");

    // A DAG that doubles at each of 60 levels (2^60 nodes if expanded): t_i = (t_{i-1}, t_{i-1}).
    let mut w = W::proto(3);
    w.empty_list().mark().empty_list().put(0);
    for i in 1..=60 {
        w.get(i - 1).get(i - 1).tuple_n(2).put(i);
    }
    w.appends().stop();
    let b = w.finish();
    let e = timed(Duration::from_secs(5), || loads(&b)).unwrap_err();
    limit_err(&e, "number of objects in the result");
    // With a tight allocation budget it is the budget that stops it.
    let tiny = Limits {
        max_alloc_bytes: 1 << 20,
        ..Limits::default()
    };
    let e = Unpickler::new().with_limits(tiny).load(&b).unwrap_err();
    limit_err(&e, "total allocation");

    // Array data amplified through the memo: one 8 MB bytes object BUILT into arrays 1000
    // times would be 64 GB of f64; the budget (1 GiB by default, 64 MiB here to keep the test
    // light) stops it.
    let mut w = W::proto(3);
    w.empty_list().mark();
    let raw = vec![0u8; 8 << 20];
    w.bytes(&raw).put(0);
    w.np_dtype("u1", "|").put(1);
    for _ in 0..1000 {
        w.global("numpy.core.multiarray", "_reconstruct")
            .global("numpy", "ndarray")
            .int(0)
            .tuple_n(1)
            .op(b'C')
            .op(1)
            .op(b'b')
            .tuple_n(3)
            .reduce();
        w.mark()
            .int(1)
            .usize_tuple(&[8 << 20])
            .get(1)
            .bool(false)
            .get(0)
            .tuple()
            .build();
    }
    w.appends().stop();
    let b = w.finish();
    let budget = Limits {
        max_alloc_bytes: 64 << 20,
        ..Limits::default()
    };
    let e = timed(Duration::from_secs(5), || {
        Unpickler::new().with_limits(budget).load(&b)
    })
    .unwrap_err();
    limit_err(&e, "total allocation");
}

#[test]
fn other_limits() {
    let l = Limits::default();
    let e = Unpickler::new()
        .with_limits(Limits {
            max_input_bytes: 3,
            ..l
        })
        .load(b"\x80\x03N.")
        .unwrap_err();
    assert_eq!(e, PickleError::InputTooLarge { len: 4, limit: 3 });

    let mut b = b"\x80\x03".to_vec();
    b.extend(std::iter::repeat_n(b'N', 2000));
    limit_err(
        &Unpickler::new()
            .with_limits(Limits {
                max_stack: 1000,
                ..l
            })
            .load(&b)
            .unwrap_err(),
        "stack size",
    );

    let mut w = W::proto(3);
    w.none();
    for i in 0..2000 {
        w.put(i);
    }
    w.stop();
    limit_err(
        &Unpickler::new()
            .with_limits(Limits {
                max_memo: 1000,
                ..l
            })
            .load(&w.finish())
            .unwrap_err(),
        "memo size",
    );

    let mut w = W::proto(3);
    w.empty_list().mark();
    for i in 0..2000 {
        w.int(i);
    }
    w.appends().stop();
    limit_err(
        &Unpickler::new()
            .with_limits(Limits {
                max_nodes: 1000,
                ..l
            })
            .load(&w.finish())
            .unwrap_err(),
        "number of objects",
    );

    // The real demo file does not fit in 1 MiB of allocation.
    if let Some(bytes) = common::read(common::DOOR_DEMOS) {
        let e = soil_pickle::hand_dapg::read_demos_with(
            &bytes,
            &Limits {
                max_alloc_bytes: 1 << 20,
                ..l
            },
        )
        .unwrap_err();
        assert!(e.to_string().contains("total allocation"), "{e}");
    }
}

/// Cut points: every one in the first `dense` bytes, then about `sampled` more spread evenly.
fn cut_points(len: usize, dense: usize, sampled: usize) -> impl Iterator<Item = usize> {
    let step = (len.saturating_sub(dense) / sampled.max(1)).max(1);
    (0..dense.min(len)).chain((dense..len).step_by(step))
}

#[test]
fn truncated_demos_are_errors() {
    let Some(bytes) = common::read(common::DOOR_DEMOS) else {
        return;
    };
    timed(Duration::from_secs(60), || {
        for cut in cut_points(bytes.len(), 4096, 150) {
            assert!(read_demos(&bytes[..cut]).is_err(), "cut at {cut}");
        }
    });
    assert!(read_demos(&bytes).is_ok());
}

#[test]
fn truncated_policies_are_errors() {
    for task in common::TASKS {
        let Some(bytes) = common::read(&common::policy_path(task)) else {
            return;
        };
        for cut in cut_points(bytes.len(), 8192, 2000) {
            assert!(read_policy(&bytes[..cut]).is_err(), "{task}: cut at {cut}");
        }
        assert!(read_policy(&bytes).is_ok());
    }
}

#[test]
fn truncated_torch_payloads_are_errors() {
    let Some(bytes) = common::read(&common::policy_path("door")) else {
        return;
    };
    // The first embedded payload: BINBYTES <len> then the torch magic pickle.
    let start = bytes
        .windows(4)
        .position(|w| w == [0x80, 2, 0x8a, 10])
        .unwrap();
    let len = u32::from_le_bytes(bytes[start - 4..start].try_into().unwrap()) as usize;
    let payload = &bytes[start..start + len];
    let l = Limits::default();
    let v = soil_pickle::torch_legacy::load_from_bytes(payload, &l).unwrap();
    assert!(matches!(&v, soil_pickle::Value::Storage(s) if s.data.len() == 32 * 39));
    for cut in 0..payload.len() {
        assert!(
            soil_pickle::torch_legacy::load_from_bytes(&payload[..cut], &l).is_err(),
            "cut at {cut}"
        );
    }
    // Every single-byte corruption of the payload's pickles (the rest is float data) inside the
    // file: an error or a value, never a panic.
    for i in 0..400 {
        for x in [0x00u8, 0xff, 0x80] {
            let mut b = bytes.clone();
            b[start + i] = x;
            let _ = read_policy(&b);
        }
    }
}
