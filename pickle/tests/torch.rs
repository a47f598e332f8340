//! Legacy torch streams, crafted with the test writer.

mod common;

use common::{f32_bytes, f64_bytes, rebuild_tensor, storage_pid, torch_stream, W};
use soil_pickle::torch_legacy::load_from_bytes;
use soil_pickle::{loads, Dtype, Limits, ScalarKind, Value};

/// An outer pickle `_rebuild_tensor_v2(_load_from_bytes(payload), offset, size, stride, ...)`.
fn outer_tensor(payload: &[u8], offset: usize, size: &[usize], stride: &[usize]) -> Vec<u8> {
    let mut w = W::proto(3);
    rebuild_tensor(
        &mut w,
        |w| {
            w.global("torch.storage", "_load_from_bytes")
                .bytes(payload)
                .tuple_n(1)
                .reduce();
        },
        offset,
        size,
        stride,
        false,
    );
    w.stop().finish()
}

fn float_storage_payload(key: &str, vals: &[f32]) -> Vec<u8> {
    let data = f32_bytes(vals);
    torch_stream(
        |w| storage_pid(w, "FloatStorage", key, vals.len(), None),
        &[(key, vals.len() as u64, &data)],
    )
}

#[test]
fn bare_storage() {
    let p = float_storage_payload("140", &[1.0, 2.5, -3.0]);
    let v = load_from_bytes(&p, &Limits::default()).unwrap();
    let Value::Storage(s) = v else {
        panic!("{v:?}")
    };
    assert_eq!(s.dtype, Dtype::le(ScalarKind::F32));
    assert_eq!(s.data, vec![1.0, 2.5, -3.0]);
}

#[test]
fn tensor_with_offset_and_strides() {
    let vals: Vec<f32> = (0..7).map(|i| i as f32).collect();
    let p = float_storage_payload("k", &vals);
    // Storage [0..7), offset 1, a 2x3 view stored column-major: element (i, j) at 1 + i + 2j.
    let v = loads(&outer_tensor(&p, 1, &[2, 3], &[1, 2])).unwrap();
    let t = v.as_tensor().unwrap();
    assert_eq!(t.shape, vec![2, 3]);
    assert_eq!(t.data, vec![1.0, 3.0, 5.0, 2.0, 4.0, 6.0]);
    assert!(!t.is_parameter);
    // A 0-d tensor and a tensor with a size-1 dimension of arbitrary stride.
    assert_eq!(
        loads(&outer_tensor(&p, 4, &[], &[]))
            .unwrap()
            .as_tensor()
            .unwrap()
            .data,
        vec![4.0]
    );
    let t = loads(&outer_tensor(&p, 2, &[1, 2], &[1 << 40, 1])).unwrap();
    assert_eq!(t.as_tensor().unwrap().data, vec![2.0, 3.0]);
}

#[test]
fn tensor_outside_its_storage_is_refused() {
    let p = float_storage_payload("k", &[0.0; 6]);
    let e = loads(&outer_tensor(&p, 1, &[2, 3], &[3, 1]))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("reaches outside its storage of 6 elements"),
        "{e}"
    );
    let e = loads(&outer_tensor(&p, 0, &[2, 3], &[usize::MAX / 2, 1]))
        .unwrap_err()
        .to_string();
    assert!(e.contains("outside its storage"), "{e}");
}

#[test]
fn tensor_inside_the_stream_and_parameters() {
    // The object pickle itself rebuilds a parameter from a DoubleStorage whose data follows it.
    let vals = [1.0f64, 2.0, 3.0, 4.0];
    let data = f64_bytes(&vals);
    let payload = torch_stream(
        |w| {
            w.global("torch._utils", "_rebuild_parameter");
            rebuild_tensor(
                w,
                |w| storage_pid(w, "DoubleStorage", "r", 4, None),
                0,
                &[2, 2],
                &[1, 2],
                false,
            );
            w.bool(true)
                .global("collections", "OrderedDict")
                .tuple_n(0)
                .reduce()
                .tuple_n(3)
                .reduce();
        },
        &[("r", 4, &data)],
    );
    let v = load_from_bytes(&payload, &Limits::default()).unwrap();
    let t = v.as_tensor().unwrap();
    assert_eq!(t.dtype, Dtype::le(ScalarKind::F64));
    assert_eq!(t.data, vec![1.0, 3.0, 2.0, 4.0]);
    assert!(t.is_parameter && t.requires_grad);
}

#[test]
fn storage_views() {
    let vals: Vec<i64> = (10..20).collect();
    let data: Vec<u8> = vals.iter().flat_map(|v| v.to_le_bytes()).collect();
    let payload = torch_stream(
        |w| {
            w.mark();
            rebuild_tensor(
                w,
                |w| storage_pid(w, "LongStorage", "root", 10, Some(("view", 4, 3))),
                1,
                &[2],
                &[1],
                false,
            );
            // The same view again, by key.
            rebuild_tensor(
                w,
                |w| storage_pid(w, "LongStorage", "root", 10, Some(("view", 4, 3))),
                0,
                &[3],
                &[1],
                false,
            );
            w.tuple();
        },
        &[("root", 10, &data)],
    );
    let v = load_from_bytes(&payload, &Limits::default()).unwrap();
    let items = v.as_seq().unwrap();
    assert_eq!(items[0].as_tensor().unwrap().data, vec![15.0, 16.0]);
    assert_eq!(items[1].as_tensor().unwrap().data, vec![14.0, 15.0, 16.0]);
    assert_eq!(items[0].as_tensor().unwrap().dtype.kind, ScalarKind::I64);
}

#[test]
fn malformed_streams_are_refused() {
    let lim = Limits::default();
    let good = float_storage_payload("k", &[1.0, 2.0]);
    assert!(load_from_bytes(&good, &lim).is_ok());

    let mut bad_magic = good.clone();
    bad_magic[5] ^= 1;
    let e = load_from_bytes(&bad_magic, &lim).unwrap_err().to_string();
    assert!(e.contains("bad magic number"), "{e}");

    let e = load_from_bytes(b"PK\x03\x04rest", &lim)
        .unwrap_err()
        .to_string();
    assert!(e.contains("zip-format"), "{e}");

    let mut trailing = good.clone();
    trailing.push(0);
    let e = load_from_bytes(&trailing, &lim).unwrap_err().to_string();
    assert!(
        e.contains("1 trailing bytes after torch storage data"),
        "{e}"
    );

    // Element count that disagrees with the persistent id.
    let data = f32_bytes(&[1.0, 2.0, 3.0]);
    let p = torch_stream(
        |w| storage_pid(w, "FloatStorage", "k", 2, None),
        &[("k", 3, &data)],
    );
    let e = load_from_bytes(&p, &lim).unwrap_err().to_string();
    assert!(e.contains("has 3 elements, its id says 2"), "{e}");

    // A storage whose data is never written.
    let p = torch_stream(|w| storage_pid(w, "FloatStorage", "k", 2, None), &[]);
    let e = load_from_bytes(&p, &lim).unwrap_err().to_string();
    assert!(e.contains("has no data"), "{e}");

    // A key the object never used.
    let p = torch_stream(
        |w| storage_pid(w, "FloatStorage", "k", 0, None),
        &[("k", 0, &[]), ("zz", 0, &[])],
    );
    let e = load_from_bytes(&p, &lim).unwrap_err().to_string();
    assert!(e.contains("never used"), "{e}");

    // Unknown storage class (allowed global, not a storage) and non-storage persistent ids.
    let p = torch_stream(
        |w| {
            w.mark()
                .str_("storage")
                .global("torch._utils", "_rebuild_tensor")
                .str_("k")
                .str_("cpu")
                .int(1)
                .none()
                .tuple()
                .op(b'Q');
        },
        &[],
    );
    let e = load_from_bytes(&p, &lim).unwrap_err().to_string();
    assert!(e.contains("unknown torch storage type"), "{e}");
    let p = torch_stream(
        |w| {
            w.mark()
                .str_("module")
                .none()
                .none()
                .none()
                .none()
                .tuple()
                .op(b'Q');
        },
        &[],
    );
    let e = load_from_bytes(&p, &lim).unwrap_err().to_string();
    assert!(e.contains("only 'storage' is supported"), "{e}");

    // A storage claiming 10^12 elements fails on the limit, before anything is allocated.
    let p = torch_stream(
        |w| storage_pid(w, "DoubleStorage", "k", 1_000_000_000_000, None),
        &[],
    );
    let e = load_from_bytes(&p, &lim).unwrap_err().to_string();
    assert!(
        e.contains("torch storage of 1000000000000 elements exceeds the limit"),
        "{e}"
    );

    // No nested _load_from_bytes.
    let p = torch_stream(
        |w| {
            w.global("torch.storage", "_load_from_bytes")
                .bytes(&good)
                .tuple_n(1)
                .reduce();
        },
        &[],
    );
    let e = load_from_bytes(&p, &lim).unwrap_err().to_string();
    assert!(e.contains("nested"), "{e}");

    // Header pickles may not name globals at all.
    let mut w = W::default();
    w.raw(&[0x80, 2])
        .global("collections", "OrderedDict")
        .stop();
    let e = load_from_bytes(&w.finish(), &lim).unwrap_err().to_string();
    assert!(
        e.contains("global not allowed: collections.OrderedDict"),
        "{e}"
    );
}

#[test]
fn payload_errors_report_outer_offsets() {
    let mut p = float_storage_payload("k", &[1.0, 2.0]);
    p.push(7);
    let outer = outer_tensor(&p, 0, &[2], &[1]);
    let e = loads(&outer).unwrap_err();
    // The payload starts after the GLOBALs and the BINBYTES header.
    let start = outer
        .windows(4)
        .position(|w| w == [0x80, 2, 0x8a, 10])
        .unwrap();
    assert_eq!(e.offset(), start + p.len() - 1, "{e}");
}

#[test]
fn repeated_payloads_are_decoded_once() {
    // 10 000 tensors on one memoized payload: cheap, because the decode is cached.
    let p = float_storage_payload("k", &[1.0; 64]);
    let mut w = W::proto(3);
    w.empty_list().mark();
    w.global("torch.storage", "_load_from_bytes")
        .put(0)
        .bytes(&p)
        .put(1)
        .tuple_n(1)
        .reduce()
        .put(2);
    for _ in 0..10_000 {
        w.get(0).get(1).tuple_n(1).reduce();
    }
    w.appends().stop();
    let t = std::time::Instant::now();
    let v = loads(&w.finish()).unwrap();
    assert_eq!(v.as_seq().unwrap().len(), 10_001);
    assert!(t.elapsed().as_secs_f64() < 2.0, "{:?}", t.elapsed());
}
