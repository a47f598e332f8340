//! The legacy (pre-zip, torch < 1.6) `torch.save` format, as embedded in pickles through
//! `torch.storage._load_from_bytes(payload)`.
//!
//! A payload is: a pickled magic number, a pickled protocol version (1001), a pickled
//! `sys_info` dict, the object pickle (whose storages are persistent ids
//! `('storage', torch.FloatStorage, key, location, numel[, view_metadata])`), a pickled list of
//! storage keys, then for each key in that order a little-endian i64 element count followed by
//! the raw little-endian elements. Tensors (`torch._utils._rebuild_tensor_v2(storage, offset,
//! size, stride, requires_grad, hooks)`) are rebuilt natively: their data is gathered from the
//! storage bytes with offset and strides applied, into contiguous f64.

use std::collections::HashMap;

use crate::dtype::{checked_extent, checked_numel, normalized_strides, Dtype, ScalarKind};
use crate::error::PickleError;
use crate::limits::Limits;
use crate::value::Value;
use crate::vm::{
    truncate, Ctx, Id, Machine, Materializer, Mode, Node, Result, StorageNode, TensorNode,
};

/// 0x1950a86a20f9469cfc6c, little-endian, as LONG1 pickles it.
const MAGIC: [u8; 10] = [0x6c, 0xfc, 0x9c, 0x46, 0xf9, 0x20, 0x6a, 0xa8, 0x50, 0x19];
const PROTOCOL_VERSION: i64 = 1001;
const MAX_DIMS: usize = 64;

/// Decode a `_load_from_bytes` payload on its own (typically to a [`Value::Storage`]). Only
/// the torch globals of the default allow-list are accepted inside.
pub fn load_from_bytes(payload: &[u8], limits: &Limits) -> std::result::Result<Value, PickleError> {
    if payload.len() > limits.max_input_bytes {
        return Err(PickleError::InputTooLarge {
            len: payload.len(),
            limit: limits.max_input_bytes,
        });
    }
    let allowed = crate::globals::default_allow_list();
    let mut ctx = Ctx::new(payload, *limits, &allowed);
    let id = load_embedded(&mut ctx, payload, 0)?;
    Materializer::new(&ctx).value(id)
}

/// The element type of a `torch.*Storage` class.
fn storage_kind(name: &str) -> Option<ScalarKind> {
    Some(match name {
        "FloatStorage" => ScalarKind::F32,
        "DoubleStorage" => ScalarKind::F64,
        "HalfStorage" => ScalarKind::F16,
        "BFloat16Storage" => ScalarKind::BF16,
        "LongStorage" => ScalarKind::I64,
        "IntStorage" => ScalarKind::I32,
        "ShortStorage" => ScalarKind::I16,
        "CharStorage" => ScalarKind::I8,
        "ByteStorage" => ScalarKind::U8,
        "BoolStorage" => ScalarKind::Bool,
        _ => return None,
    })
}

/// REDUCE of `torch.storage._load_from_bytes(payload)` in the outer pickle.
pub(crate) fn call_load_from_bytes(ctx: &mut Ctx<'_, '_>, args: Id, at: usize) -> Result<Id> {
    let a = ctx.small_tuple(args, 1, 1, "torch.storage._load_from_bytes arguments", at)?;
    let payload = match ctx.node(a[0]) {
        Node::Bytes(b) => *b,
        other => {
            return Err(PickleError::invalid(
                at,
                format!(
                    "torch.storage._load_from_bytes of a {}, not bytes",
                    other.kind()
                ),
            ))
        }
    };
    if let Some(&r) = ctx.bytes_cache.get(&a[0]) {
        return Ok(r);
    }
    let base = ctx.offset_of(payload);
    let r = load_embedded(ctx, payload, base)?;
    ctx.bytes_cache.insert(a[0], r);
    Ok(r)
}

/// Decode a whole legacy torch stream that starts at absolute offset `base`.
pub(crate) fn load_embedded<'a>(
    ctx: &mut Ctx<'a, '_>,
    payload: &'a [u8],
    base: usize,
) -> Result<Id> {
    if payload.starts_with(b"PK\x03\x04") {
        return Err(PickleError::invalid(
            base,
            "zip-format torch payload (torch >= 1.6) is not supported, only the legacy format",
        ));
    }
    // Header: magic number, protocol version, sys_info.
    let (magic, pos) = Machine::new(ctx, payload, base, 0, Mode::Plain).run()?;
    if !matches!(ctx.node(magic), Node::BigInt(b) if *b == MAGIC) {
        return Err(PickleError::invalid(
            base,
            "not a legacy torch stream (bad magic number)",
        ));
    }
    let (version, pos) = Machine::new(ctx, payload, base, pos, Mode::Plain).run()?;
    if ctx.int(version) != Some(PROTOCOL_VERSION) {
        return Err(PickleError::invalid(
            base + pos,
            format!(
                "legacy torch stream protocol {} (expected {PROTOCOL_VERSION})",
                ctx.describe(version)
            ),
        ));
    }
    let (sys_info, pos) = Machine::new(ctx, payload, base, pos, Mode::Plain).run()?;
    check_sys_info(ctx, sys_info, base + pos)?;

    // The object pickle; its storages are registered by key, still without data.
    let mut m = Machine::new(ctx, payload, base, pos, Mode::TorchObject);
    let (result, pos) = m.run()?;
    let storages: HashMap<&'a str, Id> = std::mem::take(&mut m.storages);

    // The storage keys, then each storage's data in that order.
    let (keys, mut pos) = Machine::new(ctx, payload, base, pos, Mode::Plain).run()?;
    let key_ids = match ctx.node(keys) {
        Node::List(v) | Node::Tuple(v) => v.clone(),
        other => {
            return Err(PickleError::invalid(
                base + pos,
                format!("torch storage keys are a {}, not a list", other.kind()),
            ))
        }
    };
    for k in key_ids {
        let at = base + pos;
        let key = ctx
            .str_(k)
            .ok_or_else(|| PickleError::invalid(at, "torch storage key is not a str"))?;
        let Some(&sid) = storages.get(key) else {
            return Err(PickleError::invalid(
                at,
                format!(
                    "torch storage key {:?} lists a storage the object never used",
                    truncate(key, 64)
                ),
            ));
        };
        let (dtype, len) = match ctx.node(sid) {
            Node::Storage(s) if s.root.is_none() && s.data.is_none() => (s.dtype, s.len),
            Node::Storage(s) if s.root.is_none() => {
                return Err(PickleError::invalid(
                    at,
                    format!("torch storage {:?} listed twice", truncate(s.key, 64)),
                ))
            }
            _ => {
                return Err(PickleError::invalid(
                    at,
                    format!(
                        "torch storage key {:?} is a view, not a root",
                        truncate(key, 64)
                    ),
                ))
            }
        };
        let count = payload.get(pos..pos + 8).ok_or(PickleError::Truncated {
            offset: at,
            what: "torch storage element count",
            needed: 8,
            available: payload.len().saturating_sub(pos),
        })?;
        let count = i64::from_le_bytes(crate::dtype::bytes_n(count));
        pos += 8;
        if usize::try_from(count).ok() != Some(len) {
            return Err(PickleError::invalid(
                at,
                format!(
                    "torch storage {:?} has {count} elements, its id says {len}",
                    truncate(key, 64)
                ),
            ));
        }
        let nbytes = len.saturating_mul(dtype.itemsize());
        let available = payload.len().saturating_sub(pos);
        if nbytes > available {
            return Err(PickleError::Truncated {
                offset: base + pos,
                what: "torch storage data",
                needed: nbytes as u64,
                available,
            });
        }
        let data = &payload[pos..pos + nbytes];
        pos += nbytes;
        if let Some(Node::Storage(s)) = ctx.node_mut(sid) {
            s.data = Some(data);
        }
    }
    if pos != payload.len() {
        return Err(PickleError::invalid(
            base + pos,
            format!(
                "{} trailing bytes after torch storage data",
                payload.len() - pos
            ),
        ));
    }
    for &sid in storages.values() {
        if let Node::Storage(s) = ctx.node(sid) {
            if s.root.is_none() && s.data.is_none() {
                return Err(PickleError::invalid(
                    base + pos,
                    format!("torch storage {:?} has no data", truncate(s.key, 64)),
                ));
            }
        }
    }
    Ok(result)
}

/// The stream records the byte order of the machine that wrote it; the data is raw native.
fn check_sys_info(ctx: &Ctx<'_, '_>, id: Id, at: usize) -> Result<()> {
    let Node::Dict(pairs) = ctx.node(id) else {
        return Err(PickleError::invalid(
            at,
            "legacy torch stream sys_info is not a dict",
        ));
    };
    for &(k, v) in pairs {
        if ctx.str_(k) == Some("little_endian") && ctx.bool_(v) != Some(true) {
            return Err(PickleError::invalid(
                at,
                "big-endian legacy torch streams are not supported",
            ));
        }
    }
    Ok(())
}

/// BINPERSID in a torch object pickle: `('storage', storage_type, key, location, numel,
/// view_metadata)`; view_metadata is None or `(view_key, offset, size)`.
pub(crate) fn persistent_load<'a>(m: &mut Machine<'a, '_, '_>, pid: Id, at: usize) -> Result<Id> {
    let ctx = &mut *m.ctx;
    let t = ctx.small_tuple(pid, 5, 6, "torch persistent id", at)?;
    match ctx.str_(t[0]) {
        Some("storage") => {}
        _ => {
            return Err(PickleError::invalid(
                at,
                format!(
                    "torch persistent id of type {} (only 'storage' is supported)",
                    ctx.describe(t[0])
                ),
            ))
        }
    }
    let kind = match ctx.node(t[1]) {
        Node::Global {
            module: "torch",
            name,
        } => storage_kind(name),
        _ => None,
    }
    .ok_or_else(|| {
        PickleError::invalid(
            at,
            format!("unknown torch storage type {}", ctx.describe(t[1])),
        )
    })?;
    let dtype = Dtype::le(kind);
    let key = ctx
        .str_(t[2])
        .ok_or_else(|| PickleError::invalid(at, "torch storage key is not a str"))?;
    let numel = ctx
        .usize_(t[4])
        .ok_or_else(|| PickleError::invalid(at, "torch storage size is not a non-negative int"))?;
    let limit = ctx.limits.max_array_elements;
    if numel > limit {
        return Err(PickleError::limit(
            at,
            format!("torch storage of {numel} elements"),
            limit,
        ));
    }
    let root = match m.storages.get(key) {
        Some(&r) => match ctx.node(r) {
            Node::Storage(s) if s.root.is_none() && s.dtype == dtype && s.len == numel => r,
            _ => {
                return Err(PickleError::invalid(
                    at,
                    format!(
                        "torch storage {:?} redeclared differently",
                        truncate(key, 64)
                    ),
                ))
            }
        },
        None => {
            let r = ctx.add(
                Node::Storage(StorageNode {
                    dtype,
                    key,
                    root: None,
                    offset: 0,
                    len: numel,
                    data: None,
                }),
                at,
            )?;
            m.storages.insert(key, r);
            r
        }
    };
    let view = t.get(5).copied().filter(|&v| !ctx.is_none(v));
    let Some(view) = view else { return Ok(root) };
    let v = ctx.small_tuple(view, 3, 3, "torch storage view metadata", at)?;
    let view_key = ctx
        .str_(v[0])
        .ok_or_else(|| PickleError::invalid(at, "torch storage view key is not a str"))?;
    let (Some(offset), Some(len)) = (ctx.usize_(v[1]), ctx.usize_(v[2])) else {
        return Err(PickleError::invalid(
            at,
            "torch storage view offset/size are not non-negative ints",
        ));
    };
    if offset.checked_add(len).is_none_or(|end| end > numel) {
        return Err(PickleError::invalid(
            at,
            format!("torch storage view [{offset}, +{len}) outside a storage of {numel}"),
        ));
    }
    if let Some(&existing) = m.storages.get(view_key) {
        return Ok(existing);
    }
    let id = ctx.add(
        Node::Storage(StorageNode {
            dtype,
            key: view_key,
            root: Some(root),
            offset,
            len,
            data: None,
        }),
        at,
    )?;
    m.storages.insert(view_key, id);
    Ok(id)
}

/// `_rebuild_tensor_v2(storage, storage_offset, size, stride, requires_grad, backward_hooks
/// [, metadata])` or `_rebuild_tensor(storage, storage_offset, size, stride)`.
pub(crate) fn rebuild_tensor(ctx: &mut Ctx<'_, '_>, v2: bool, args: Id, at: usize) -> Result<Id> {
    let a = if v2 {
        ctx.small_tuple(args, 6, 7, "torch._utils._rebuild_tensor_v2 arguments", at)?
    } else {
        ctx.small_tuple(args, 4, 4, "torch._utils._rebuild_tensor arguments", at)?
    };
    let storage_len = match ctx.node(a[0]) {
        Node::Storage(s) => s.len,
        other => {
            return Err(PickleError::invalid(
                at,
                format!("tensor storage is a {}, not a torch storage", other.kind()),
            ))
        }
    };
    let offset = ctx.usize_(a[1]).ok_or_else(|| {
        PickleError::invalid(at, "tensor storage offset is not a non-negative int")
    })?;
    let shape = ctx.usize_tuple(a[2], MAX_DIMS, "tensor size", at)?;
    let strides = ctx.usize_tuple(a[3], MAX_DIMS, "tensor stride", at)?;
    if strides.len() != shape.len() {
        return Err(PickleError::invalid(
            at,
            format!("tensor size {shape:?} and stride {strides:?} differ in length"),
        ));
    }
    let requires_grad = if v2 {
        ctx.bool_(a[4])
            .ok_or_else(|| PickleError::invalid(at, "tensor requires_grad is not a bool"))?
    } else {
        false
    };
    let n = checked_numel(&shape)
        .ok_or_else(|| PickleError::invalid(at, format!("tensor size {shape:?} overflows")))?;
    let limit = ctx.limits.max_array_elements;
    if n > limit {
        return Err(PickleError::limit(
            at,
            format!("tensor of {n} elements (size {shape:?})"),
            limit,
        ));
    }
    let strides = normalized_strides(&shape, &strides);
    let fits = checked_extent(&shape, &strides)
        .and_then(|e| {
            if e == 0 {
                Some(0)
            } else {
                offset.checked_add(e)
            }
        })
        .is_some_and(|end| end <= storage_len);
    if !fits {
        return Err(PickleError::invalid(
            at,
            format!("tensor (offset {offset}, size {shape:?}, stride {strides:?}) reaches outside its storage of {storage_len} elements"),
        ));
    }
    let heap = (shape.len() + strides.len()) * 8;
    ctx.add_sized(
        Node::Tensor(TensorNode {
            storage: a[0],
            offset,
            shape,
            strides,
            requires_grad,
            is_parameter: false,
        }),
        heap,
        at,
    )
}

/// `_rebuild_parameter(tensor, requires_grad, backward_hooks)`: the tensor, marked as a
/// parameter.
pub(crate) fn rebuild_parameter(ctx: &mut Ctx<'_, '_>, args: Id, at: usize) -> Result<Id> {
    let a = ctx.small_tuple(args, 3, 3, "torch._utils._rebuild_parameter arguments", at)?;
    let mut t = match ctx.node(a[0]) {
        Node::Tensor(t) => t.clone(),
        other => {
            return Err(PickleError::invalid(
                at,
                format!("parameter of a {}, not a tensor", other.kind()),
            ))
        }
    };
    t.requires_grad = ctx
        .bool_(a[1])
        .ok_or_else(|| PickleError::invalid(at, "parameter requires_grad is not a bool"))?;
    t.is_parameter = true;
    let heap = (t.shape.len() + t.strides.len()) * 8;
    ctx.add_sized(Node::Tensor(t), heap, at)
}
