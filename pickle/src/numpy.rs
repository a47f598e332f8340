//! Native decoding of the numpy objects pickles contain: `_reconstruct` + BUILD (arrays),
//! `numpy.dtype` + BUILD, and `numpy.core.multiarray.scalar`.

use crate::dtype::{checked_numel, decode_contiguous, f_strides, gather, Dtype, ScalarKind};
use crate::error::PickleError;
use crate::value::NdArray;
use crate::vm::{Ctx, Id, Node, Result};

/// numpy's own dimension limit (NPY_MAXDIMS is 64 in numpy 2).
const MAX_DIMS: usize = 64;

/// `_reconstruct(numpy.ndarray, (0,), b'b')`: an empty array whose BUILD state follows.
pub(crate) fn reconstruct(ctx: &mut Ctx<'_, '_>, callable: Id, args: Id, at: usize) -> Result<Id> {
    let a = ctx.small_tuple(args, 3, 3, "numpy _reconstruct arguments", at)?;
    match ctx.node(a[0]) {
        Node::Global {
            module: "numpy",
            name: "ndarray",
        } => {}
        _ => {
            return Err(PickleError::invalid(
                at,
                format!(
                    "numpy _reconstruct of {} (only numpy.ndarray is supported)",
                    ctx.describe(a[0])
                ),
            ))
        }
    }
    ctx.add(Node::PendingArray { callable, args }, at)
}

/// `numpy.dtype(code, align, copy)`.
pub(crate) fn dtype_new(ctx: &mut Ctx<'_, '_>, args: Id, at: usize) -> Result<Id> {
    let a = ctx.small_tuple(args, 1, 3, "numpy.dtype arguments", at)?;
    let code = ctx.str_(a[0]).ok_or_else(|| {
        PickleError::invalid(
            at,
            format!(
                "numpy.dtype of {} (expected a type code)",
                ctx.describe(a[0])
            ),
        )
    })?;
    let (kind, order) = Dtype::parse_numpy(code).map_err(|m| PickleError::invalid(at, m))?;
    // Without an explicit order numpy means native; pickles always follow with a BUILD that
    // states the order, so little-endian here is only a placeholder.
    let big_endian = order == Some('>');
    ctx.add(Node::Dtype(Dtype { kind, big_endian }), at)
}

/// BUILD of a dtype: `(version, byteorder, subarray, names, fields, elsize, alignment, flags
/// [, metadata])`.
pub(crate) fn build_dtype(ctx: &mut Ctx<'_, '_>, inst: Id, state: Id, at: usize) -> Result<()> {
    let s = ctx.small_tuple(state, 8, 9, "numpy.dtype state", at)?;
    let order = ctx
        .str_(s[1])
        .ok_or_else(|| PickleError::invalid(at, "numpy.dtype state: byte order is not a str"))?;
    if !(ctx.is_none(s[2]) && ctx.is_none(s[3]) && ctx.is_none(s[4])) {
        return Err(PickleError::invalid(
            at,
            "structured or sub-array numpy dtypes are not supported",
        ));
    }
    let Node::Dtype(d) = ctx.node(inst) else {
        return Err(PickleError::invalid(
            at,
            "BUILD of a dtype on something else",
        ));
    };
    let mut d = *d;
    d.big_endian = match order {
        "<" => false,
        ">" => true,
        "|" if d.itemsize() == 1 => false,
        _ => {
            return Err(PickleError::invalid(
                at,
                format!(
                    "numpy.dtype byte order {:?} for {} (expected '<' or '>')",
                    order,
                    d.kind.code()
                ),
            ))
        }
    };
    if let Some(Node::Dtype(slot)) = ctx.node_mut(inst) {
        *slot = d;
    }
    Ok(())
}

/// BUILD of an array: `(version, shape, dtype, is_fortran, raw_bytes)` (or the 4-tuple without
/// version). The raw bytes are decoded straight into f64, in C order.
pub(crate) fn build_array(ctx: &mut Ctx<'_, '_>, inst: Id, state: Id, at: usize) -> Result<()> {
    let s = ctx.small_tuple(state, 4, 5, "numpy array state", at)?;
    let s = &s[s.len() - 4..];
    let shape = ctx.usize_tuple(s[0], MAX_DIMS, "numpy array shape", at)?;
    let dtype = match ctx.node(s[1]) {
        Node::Dtype(d) => *d,
        other => {
            return Err(PickleError::invalid(
                at,
                format!("numpy array dtype is a {}, not a numpy.dtype", other.kind()),
            ))
        }
    };
    let fortran = ctx
        .bool_(s[2])
        .ok_or_else(|| PickleError::invalid(at, "numpy array state: is_fortran is not a bool"))?;
    let raw = match ctx.node(s[3]) {
        Node::Bytes(b) => *b,
        Node::List(_) => {
            return Err(PickleError::invalid(
                at,
                "numpy object arrays are not supported",
            ))
        }
        other => {
            return Err(PickleError::invalid(
                at,
                format!("numpy array data is a {}, not bytes", other.kind()),
            ))
        }
    };
    let n = checked_numel(&shape).ok_or_else(|| {
        PickleError::invalid(at, format!("numpy array shape {shape:?} overflows"))
    })?;
    let limit = ctx.limits.max_array_elements;
    if n > limit {
        return Err(PickleError::limit(
            at,
            format!("array of {n} elements (shape {shape:?})"),
            limit,
        ));
    }
    let need = n.saturating_mul(dtype.itemsize());
    if raw.len() != need {
        return Err(PickleError::invalid(
            at,
            format!("numpy array {dtype} of shape {shape:?} needs {need} bytes of data, the pickle has {}", raw.len()),
        ));
    }
    ctx.charge(n.saturating_mul(8).saturating_add(shape.len() * 8), at)?;
    let data = if fortran && shape.len() > 1 {
        gather(dtype, raw, 0, &shape, &f_strides(&shape))
    } else {
        let mut v = Vec::with_capacity(n);
        decode_contiguous(dtype, raw, &mut v);
        v
    };
    if let Some(slot) = ctx.node_mut(inst) {
        *slot = Node::Array(NdArray { dtype, shape, data });
    }
    Ok(())
}

/// `numpy.core.multiarray.scalar(dtype, raw_bytes)`: a numpy scalar, decoded to a plain
/// bool / int / float.
pub(crate) fn scalar(ctx: &mut Ctx<'_, '_>, args: Id, at: usize) -> Result<Id> {
    let a = ctx.small_tuple(args, 2, 2, "numpy scalar arguments", at)?;
    let dtype = match ctx.node(a[0]) {
        Node::Dtype(d) => *d,
        other => {
            return Err(PickleError::invalid(
                at,
                format!("numpy scalar dtype is a {}", other.kind()),
            ))
        }
    };
    let raw = match ctx.node(a[1]) {
        Node::Bytes(b) if b.len() == dtype.itemsize() => *b,
        Node::Bytes(b) => {
            return Err(PickleError::invalid(
                at,
                format!("numpy scalar {dtype} with {} bytes of data", b.len()),
            ))
        }
        other => {
            return Err(PickleError::invalid(
                at,
                format!("numpy scalar data is a {}, not bytes", other.kind()),
            ))
        }
    };
    let le = |r: &[u8]| -> [u8; 8] {
        let mut a = [0u8; 8];
        if dtype.big_endian {
            for (i, &b) in r.iter().rev().enumerate() {
                a[i] = b;
            }
        } else {
            a[..r.len()].copy_from_slice(r);
        }
        a
    };
    let node =
        match dtype.kind {
            ScalarKind::Bool => Node::Bool(raw[0] != 0),
            k if k.is_float() => Node::Float(dtype.decode_one(raw)),
            ScalarKind::U8 | ScalarKind::U16 | ScalarKind::U32 => {
                Node::Int(u64::from_le_bytes(le(raw)) as i64)
            }
            ScalarKind::U64 => {
                let v = u64::from_le_bytes(le(raw));
                Node::Int(i64::try_from(v).map_err(|_| {
                    PickleError::invalid(at, format!("uint64 scalar {v} exceeds i64"))
                })?)
            }
            _ => {
                // Signed: sign-extend from the top byte.
                let mut a = le(raw);
                if raw.len() < 8 && a[raw.len() - 1] & 0x80 != 0 {
                    for x in &mut a[raw.len()..] {
                        *x = 0xff;
                    }
                }
                Node::Int(i64::from_le_bytes(a))
            }
        };
    ctx.add(node, at)
}
