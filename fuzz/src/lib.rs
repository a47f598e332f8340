//! What the fuzz targets share: how an input's bytes become a shared-memory sample.
//!
//! A sample in an iceoryx2 segment is a `#[repr(C)]` header of plain integers and floats and a
//! slice payload; a buggy or hostile process of the same user can write any bytes there. An
//! input is therefore the header's bytes followed by the payload's, little-endian, exactly as
//! they lie in memory. [`encode_sample`] makes seeds in that layout from real samples.

/// Splits `bytes` into a header `H` (its first `size_of::<H>()` bytes) and the rest.
///
/// Only for the soil headers: `#[repr(C)]`, `Copy`, fields of integers, floats and arrays of
/// them, no padding (`soil_protocol::wire`'s headers promise this), so every bit pattern is a
/// valid `H`.
pub fn split_header<H: Copy>(bytes: &[u8]) -> Option<(H, &[u8])> {
    let n = std::mem::size_of::<H>();
    if bytes.len() < n {
        return None;
    }
    // SAFETY: `bytes` holds n readable bytes; H is plain data valid for any bit pattern (above);
    // read_unaligned copes with the input's alignment.
    let h = unsafe { std::ptr::read_unaligned(bytes.as_ptr().cast::<H>()) };
    Some((h, &bytes[n..]))
}

/// The payload as f32 values (a trailing partial value is dropped, as a slice sample cannot
/// hold one).
pub fn f32s(bytes: &[u8]) -> Vec<f32> {
    bytes
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
        .collect()
}

/// The payload as f64 values.
pub fn f64s(bytes: &[u8]) -> Vec<f64> {
    bytes
        .chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
        .collect()
}

/// The bytes of a sample: `header` as it lies in memory, then the payload values.
pub fn encode_sample<H: Copy>(
    header: &H,
    payload_le: impl IntoIterator<Item = Vec<u8>>,
) -> Vec<u8> {
    let n = std::mem::size_of::<H>();
    // SAFETY: reading n bytes of a plain-data value (no padding, see `split_header`).
    let head = unsafe { std::slice::from_raw_parts((header as *const H).cast::<u8>(), n) };
    let mut out = head.to_vec();
    for v in payload_le {
        out.extend(v);
    }
    out
}
