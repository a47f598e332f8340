//! The pickle VM on small pickles written by CPython and numpy, and on crafted ones.

mod common;

use common::fixtures::*;
use common::W;
use soil_pickle::{loads, Dtype, PickleError, ScalarKind, Unpickler, Value};

fn s(x: &str) -> Value {
    Value::Str(x.to_string())
}

#[test]
fn plain_values() {
    let v = loads(PLAIN).unwrap();
    let want = Value::List(vec![
        Value::Int(1),
        Value::Int(-2),
        Value::Int(300),
        Value::Int(70000),
        Value::Int(-70000),
        Value::Int(1 << 40),
        Value::Int(i64::MIN),
        Value::Float(1.5),
        s("h\u{e9}llo"),
        Value::Bytes(vec![0, 1]),
        Value::None,
        Value::Bool(true),
        Value::Bool(false),
        Value::Tuple(vec![]),
        Value::Tuple(vec![Value::Int(1)]),
        Value::Tuple(vec![Value::Int(1), Value::Int(2)]),
        Value::Tuple(vec![Value::Int(1), Value::Int(2), Value::Int(3)]),
        Value::Tuple(vec![
            Value::Int(1),
            Value::Int(2),
            Value::Int(3),
            Value::Int(4),
        ]),
        Value::Dict(vec![(s("a"), Value::Int(1)), (Value::Int(2), s("b"))]),
    ]);
    assert_eq!(v, want);
}

#[test]
fn memo_shares_values() {
    let one = Value::List(vec![Value::Int(1)]);
    assert_eq!(loads(SHARED).unwrap(), Value::List(vec![one.clone(), one]));
}

#[test]
fn memoized_dict_filled_later_is_seen_filled() {
    // The dict is memoized while empty, then filled by SETITEM; the BINGET must see it filled.
    let d = Value::Dict(vec![(s("k"), Value::Int(1))]);
    assert_eq!(loads(DICT_SHARED).unwrap(), Value::List(vec![d.clone(), d]));
}

#[test]
fn big_integers() {
    let v = loads(BIGINTS).unwrap();
    let items = v.as_seq().unwrap();
    let mut two_100 = vec![0u8; 12];
    two_100.push(0x10);
    assert_eq!(items[0], Value::BigInt(two_100));
    let mut neg = vec![0u8; 12];
    neg.push(0xf0);
    assert_eq!(items[1], Value::BigInt(neg));
    assert_eq!(items[2], Value::BigInt(vec![0, 0, 0, 0, 0, 0, 0, 0x80, 0]));
    assert_eq!(items[3], Value::Int(i64::MAX));
    assert_eq!(
        &items[4..],
        &[Value::Int(-1), Value::Int(255), Value::Int(256)]
    );
}

#[test]
fn protocols_2_and_4() {
    let v = loads(PROTO4).unwrap();
    assert_eq!(
        v.get("a"),
        Some(&Value::List(vec![Value::Int(1), Value::Int(2)]))
    );
    assert_eq!(v.get("b"), Some(&s(&"x".repeat(300))));
    let v = loads(PROTO2).unwrap();
    assert_eq!(
        v.get("a"),
        Some(&Value::List(vec![Value::Float(1.25), Value::None]))
    );
    assert_eq!(v.get("c"), Some(&Value::Tuple(vec![Value::Bool(true)])));
}

#[test]
fn ordered_dict_is_a_dict() {
    let v = loads(ORDERED).unwrap();
    assert_eq!(
        v,
        Value::Dict(vec![
            (s("x"), Value::Int(1)),
            (s("y"), Value::List(vec![Value::Int(2)]))
        ])
    );
}

#[test]
fn objects_are_symbolic_and_need_the_allow_list() {
    let err = loads(OBJECT).unwrap_err();
    assert!(
        matches!(&err, PickleError::GlobalNotAllowed { module, name, .. } if module == "__main__" && name == "Foo"),
        "{err}"
    );
    let v = Unpickler::new()
        .allow_global("__main__", "Foo")
        .load(OBJECT)
        .unwrap();
    assert_eq!(v.class_name(), Some(("__main__", "Foo")));
    assert_eq!(v.attr("x"), Some(&Value::Int(1)));
    assert_eq!(v.attr("name"), Some(&s("n")));
    assert!(matches!(&v, Value::Object { args, .. } if **args == Value::Tuple(vec![])));
}

#[test]
fn numpy_arrays() {
    let v = loads(NP_F4_2X3).unwrap();
    let a = v.as_array().unwrap();
    assert_eq!(a.dtype, Dtype::le(ScalarKind::F32));
    assert_eq!(a.shape, vec![2, 3]);
    assert_eq!(a.data, vec![0.0, 0.25, 0.5, 0.75, 1.0, 1.25]);

    let a = loads(NP_I8_BE).unwrap().as_array().unwrap().clone();
    assert_eq!(
        a.dtype,
        Dtype {
            kind: ScalarKind::I64,
            big_endian: true
        }
    );
    assert_eq!(a.data, vec![1.0, -2.0, 3.0]);

    let a = loads(NP_BOOL).unwrap().as_array().unwrap().clone();
    assert_eq!(a.dtype.kind, ScalarKind::Bool);
    assert_eq!(a.data, vec![1.0, 0.0, 1.0]);

    // Fortran order is converted to C order.
    let a = loads(NP_FORTRAN).unwrap().as_array().unwrap().clone();
    assert_eq!(a.shape, vec![2, 3]);
    assert_eq!(a.data, vec![0.0, 1.0, 2.0, 3.0, 4.0, 5.0]);

    let v = loads(NP_MISC).unwrap();
    let items = v.as_seq().unwrap();
    let u2 = items[0].as_array().unwrap();
    assert_eq!(
        (u2.dtype.kind, u2.data.as_slice()),
        (ScalarKind::U16, &[1.0, 65535.0][..])
    );
    let zero_d = items[1].as_array().unwrap();
    assert_eq!(
        (zero_d.shape.as_slice(), zero_d.data.as_slice()),
        (&[][..], &[-5.0][..])
    );
    let empty = items[2].as_array().unwrap();
    assert_eq!((empty.shape.as_slice(), empty.data.len()), (&[0, 3][..], 0));
    let half = items[3].as_array().unwrap();
    assert_eq!(
        (half.dtype.kind, half.data.as_slice()),
        (ScalarKind::F16, &[1.5, -2.0][..])
    );
}

#[test]
fn numpy_scalars() {
    let v = loads(NP_SCALARS).unwrap();
    assert_eq!(
        v,
        Value::List(vec![
            Value::Float(2.5),
            Value::Int(-7),
            Value::Float(0.25),
            Value::Bool(true),
            Value::Int(200),
            Value::Int(-3)
        ])
    );
}

#[test]
fn unsupported_numpy_kinds_are_refused_clearly() {
    let e = loads(NP_OBJECT).unwrap_err().to_string();
    assert!(e.contains("dtype \"O8\" is not supported"), "{e}");
    let e = loads(NP_STRUCT).unwrap_err().to_string();
    assert!(e.contains("not supported"), "{e}");
    let e = loads(NP_COMPLEX).unwrap_err().to_string();
    assert!(e.contains("\"c16\""), "{e}");
}

#[test]
fn unsupported_opcode_is_named_with_offset() {
    // Protocol 0 starts with MARK, then LIST at byte 1.
    let e = loads(PROTO0).unwrap_err();
    assert_eq!(
        e,
        PickleError::UnsupportedOpcode {
            opcode: b'l',
            name: "LIST",
            offset: 1
        }
    );
    assert_eq!(e.to_string(), "unsupported opcode 0x6c (LIST) at byte 1");
    let e = loads(b"\x80\x03\xff").unwrap_err();
    assert_eq!(
        e.to_string(),
        "unsupported opcode 0xff (not a pickle opcode) at byte 2"
    );
}

#[test]
fn strict_framing() {
    let e = loads(b"\x80\x03N.junk").unwrap_err().to_string();
    assert!(e.contains("4 trailing bytes after STOP"), "{e}");
    let e = loads(b"\x80\x03NN.").unwrap_err().to_string();
    assert!(e.contains("STOP with 2 items"), "{e}");
    let e = loads(b"\x80\x03(N.").unwrap_err().to_string();
    assert!(e.contains("unclosed MARK"), "{e}");
    let e = loads(b"\x80\x03.").unwrap_err().to_string();
    assert!(e.contains("STOP with 0 items"), "{e}");
    let e = loads(b"\x80\x09N.").unwrap_err().to_string();
    assert!(e.contains("protocol 9"), "{e}");
    assert!(loads(b"")
        .unwrap_err()
        .to_string()
        .contains("truncated at byte 0 while reading opcode"));
}

#[test]
fn stack_discipline_respects_marks() {
    // APPEND may not reach below the last MARK.
    let e = loads(b"\x80\x03](a.").unwrap_err().to_string();
    assert!(e.contains("stack underflow in APPEND"), "{e}");
    let e = loads(b"\x80\x03h\x05.").unwrap_err().to_string();
    assert!(e.contains("memo key 5 was never stored"), "{e}");
    let e = loads(b"\x80\x03Ne.").unwrap_err().to_string();
    assert!(e.contains("APPENDS without a preceding MARK"), "{e}");
    let e = loads(b"\x80\x03N(Ne.").unwrap_err().to_string();
    assert!(e.contains("APPEND(S) to a None"), "{e}");
    let e = loads(b"\x80\x03}(]Nu.").unwrap_err().to_string();
    assert!(e.contains("unhashable dict key (list)"), "{e}");
}

#[test]
fn duplicate_keys_keep_first_position_last_value() {
    let mut w = W::proto(3);
    w.empty_dict()
        .mark()
        .str_("a")
        .int(1)
        .str_("b")
        .int(2)
        .str_("a")
        .int(3)
        .setitems()
        .stop();
    let v = loads(&w.finish()).unwrap();
    assert_eq!(
        v,
        Value::Dict(vec![(s("a"), Value::Int(3)), (s("b"), Value::Int(2))])
    );
}

#[test]
fn invalid_utf8_is_refused() {
    let e = loads(b"\x80\x03X\x02\x00\x00\x00\xff\xfe.")
        .unwrap_err()
        .to_string();
    assert!(e.contains("invalid UTF-8"), "{e}");
}

#[test]
fn frame_and_memoize_and_stack_global() {
    // Protocol 4 STACK_GLOBAL of an allowed global.
    let mut w = W::proto(4);
    w.op(0x8c)
        .op(11)
        .raw(b"collections")
        .op(0x94)
        .op(0x8c)
        .op(11)
        .raw(b"OrderedDict")
        .op(0x94)
        .op(0x93);
    w.op(0x94).tuple_n(0).reduce().op(0x94).stop();
    assert_eq!(loads(&w.finish()).unwrap(), Value::Dict(vec![]));
    // A FRAME longer than the input is truncation.
    let e = loads(b"\x80\x04\x95\xff\x00\x00\x00\x00\x00\x00\x00N.").unwrap_err();
    assert!(
        matches!(e, PickleError::Truncated { what: "FRAME", .. }),
        "{e}"
    );
}

#[test]
fn persistent_ids_outside_torch_are_symbolic() {
    let v = loads(b"\x80\x03X\x03\x00\x00\x00pidQ.").unwrap();
    assert_eq!(v, Value::PersistentId(Box::new(s("pid"))));
}

#[test]
fn crafted_numpy_arrays() {
    // Fortran order in 3-D.
    let shape = [2usize, 3, 2];
    let c: Vec<f64> = (0..12).map(f64::from).collect();
    // Column-major layout of the C-order values.
    let mut f = vec![0.0; 12];
    for i in 0..2 {
        for j in 0..3 {
            for k in 0..2 {
                f[i + 2 * j + 6 * k] = c[i * 6 + j * 2 + k];
            }
        }
    }
    let mut w = W::proto(3);
    w.np_array("f8", "<", &shape, true, &common::f64_bytes(&f))
        .stop();
    let a = loads(&w.finish()).unwrap().as_array().unwrap().clone();
    assert_eq!(a.data, c);

    // Wrong data length.
    let mut w = W::proto(3);
    w.np_array("f8", "<", &[2, 2], false, &[0u8; 24]).stop();
    let e = loads(&w.finish()).unwrap_err().to_string();
    assert!(
        e.contains("needs 32 bytes of data, the pickle has 24"),
        "{e}"
    );

    // Native byte order in the dtype state is ambiguous and refused.
    let mut w = W::proto(3);
    w.np_array("f8", "=", &[1], false, &[0u8; 8]).stop();
    let e = loads(&w.finish()).unwrap_err().to_string();
    assert!(e.contains("byte order \"=\""), "{e}");
}

#[test]
fn deep_but_legal_nesting_is_fine() {
    // 900 nested lists (under the default depth limit of 1000): decoded and dropped without
    // exhausting the stack, in any build profile.
    let mut b = b"\x80\x03".to_vec();
    b.extend(std::iter::repeat_n(b']', 900));
    b.extend(std::iter::repeat_n(b'a', 899));
    b.push(b'.');
    let mut v = &loads(&b).unwrap();
    let mut depth = 1;
    while let Value::List(items) = v {
        match items.first() {
            Some(x) => {
                v = x;
                depth += 1;
            }
            None => break,
        }
    }
    assert_eq!(depth, 900);
}
