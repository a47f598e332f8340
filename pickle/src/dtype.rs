//! Element types of numpy arrays and torch storages, and decoding raw element bytes to f64.

use std::fmt;

/// The scalar type of one array element.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ScalarKind {
    Bool,
    I8,
    I16,
    I32,
    I64,
    U8,
    U16,
    U32,
    U64,
    F16,
    BF16,
    F32,
    F64,
}

impl ScalarKind {
    /// Bytes per element.
    pub fn itemsize(self) -> usize {
        match self {
            ScalarKind::Bool | ScalarKind::I8 | ScalarKind::U8 => 1,
            ScalarKind::I16 | ScalarKind::U16 | ScalarKind::F16 | ScalarKind::BF16 => 2,
            ScalarKind::I32 | ScalarKind::U32 | ScalarKind::F32 => 4,
            ScalarKind::I64 | ScalarKind::U64 | ScalarKind::F64 => 8,
        }
    }

    /// numpy's type code without byte order ("f8", "b1", ...); "bf16" for bfloat16.
    pub fn code(self) -> &'static str {
        match self {
            ScalarKind::Bool => "b1",
            ScalarKind::I8 => "i1",
            ScalarKind::I16 => "i2",
            ScalarKind::I32 => "i4",
            ScalarKind::I64 => "i8",
            ScalarKind::U8 => "u1",
            ScalarKind::U16 => "u2",
            ScalarKind::U32 => "u4",
            ScalarKind::U64 => "u8",
            ScalarKind::F16 => "f2",
            ScalarKind::BF16 => "bf16",
            ScalarKind::F32 => "f4",
            ScalarKind::F64 => "f8",
        }
    }

    pub fn is_float(self) -> bool {
        matches!(
            self,
            ScalarKind::F16 | ScalarKind::BF16 | ScalarKind::F32 | ScalarKind::F64
        )
    }
}

/// An element type with its byte order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Dtype {
    pub kind: ScalarKind,
    pub big_endian: bool,
}

impl Dtype {
    /// A little-endian dtype.
    pub const fn le(kind: ScalarKind) -> Self {
        Dtype {
            kind,
            big_endian: false,
        }
    }

    pub fn itemsize(&self) -> usize {
        self.kind.itemsize()
    }

    /// Parse a numpy type string such as "f8", "<f4", ">i8", "|b1". Returns the kind and the
    /// explicit byte-order character, if any.
    pub(crate) fn parse_numpy(code: &str) -> Result<(ScalarKind, Option<char>), String> {
        let mut chars = code.chars();
        let mut order = None;
        let mut rest = code;
        if let Some(c @ ('<' | '>' | '=' | '|')) = chars.next() {
            order = Some(c);
            rest = &code[1..];
        }
        let kind = match rest {
            "b1" | "?" => ScalarKind::Bool,
            "i1" => ScalarKind::I8,
            "i2" => ScalarKind::I16,
            "i4" => ScalarKind::I32,
            "i8" => ScalarKind::I64,
            "u1" => ScalarKind::U8,
            "u2" => ScalarKind::U16,
            "u4" => ScalarKind::U32,
            "u8" => ScalarKind::U64,
            "f2" => ScalarKind::F16,
            "f4" => ScalarKind::F32,
            "f8" => ScalarKind::F64,
            _ => {
                return Err(format!(
                    "numpy dtype {code:?} is not supported (only bool, int, uint and float of 1-8 bytes)"
                ))
            }
        };
        Ok((kind, order))
    }

    /// Decode one element; `b` holds exactly `itemsize()` bytes.
    #[inline]
    pub(crate) fn decode_one(&self, b: &[u8]) -> f64 {
        let be = self.big_endian;
        match self.kind {
            ScalarKind::Bool => f64::from(u8::from(first(b) != 0)),
            ScalarKind::I8 => f64::from(first(b) as i8),
            ScalarKind::U8 => f64::from(first(b)),
            ScalarKind::I16 => {
                let a = bytes_n::<2>(b);
                f64::from(if be {
                    i16::from_be_bytes(a)
                } else {
                    i16::from_le_bytes(a)
                })
            }
            ScalarKind::U16 => f64::from(u16_of(b, be)),
            ScalarKind::F16 => f16_to_f64(u16_of(b, be)),
            ScalarKind::BF16 => f64::from(f32::from_bits(u32::from(u16_of(b, be)) << 16)),
            ScalarKind::I32 => {
                let a = bytes_n::<4>(b);
                f64::from(if be {
                    i32::from_be_bytes(a)
                } else {
                    i32::from_le_bytes(a)
                })
            }
            ScalarKind::U32 => {
                let a = bytes_n::<4>(b);
                f64::from(if be {
                    u32::from_be_bytes(a)
                } else {
                    u32::from_le_bytes(a)
                })
            }
            ScalarKind::F32 => {
                let a = bytes_n::<4>(b);
                f64::from(if be {
                    f32::from_be_bytes(a)
                } else {
                    f32::from_le_bytes(a)
                })
            }
            // 64-bit integers above 2^53 are rounded: the reader's arrays are f64.
            ScalarKind::I64 => {
                let a = bytes_n::<8>(b);
                (if be {
                    i64::from_be_bytes(a)
                } else {
                    i64::from_le_bytes(a)
                }) as f64
            }
            ScalarKind::U64 => {
                let a = bytes_n::<8>(b);
                (if be {
                    u64::from_be_bytes(a)
                } else {
                    u64::from_le_bytes(a)
                }) as f64
            }
            ScalarKind::F64 => {
                let a = bytes_n::<8>(b);
                if be {
                    f64::from_be_bytes(a)
                } else {
                    f64::from_le_bytes(a)
                }
            }
        }
    }
}

impl fmt::Display for Dtype {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let order = if self.itemsize() == 1 {
            '|'
        } else if self.big_endian {
            '>'
        } else {
            '<'
        };
        write!(f, "{order}{}", self.kind.code())
    }
}

#[inline]
fn first(b: &[u8]) -> u8 {
    b.first().copied().unwrap_or(0)
}

/// Copy up to N bytes into an array (callers pass exactly N; never panics).
#[inline]
pub(crate) fn bytes_n<const N: usize>(b: &[u8]) -> [u8; N] {
    let mut a = [0u8; N];
    let n = N.min(b.len());
    a[..n].copy_from_slice(&b[..n]);
    a
}

#[inline]
fn u16_of(b: &[u8], be: bool) -> u16 {
    let a = bytes_n::<2>(b);
    if be {
        u16::from_be_bytes(a)
    } else {
        u16::from_le_bytes(a)
    }
}

fn f16_to_f64(h: u16) -> f64 {
    let sign = if h & 0x8000 != 0 { -1.0 } else { 1.0 };
    let exp = i32::from((h >> 10) & 0x1f);
    let frac = f64::from(h & 0x3ff);
    match exp {
        0 => sign * frac * 2f64.powi(-24),
        31 if frac == 0.0 => sign * f64::INFINITY,
        31 => f64::NAN,
        e => sign * (1.0 + frac / 1024.0) * 2f64.powi(e - 15),
    }
}

/// Number of elements of `shape`, or None on overflow.
pub(crate) fn checked_numel(shape: &[usize]) -> Option<usize> {
    shape.iter().try_fold(1usize, |acc, &d| acc.checked_mul(d))
}

/// Strides with those of size-1 dimensions set to 0 (they address nothing, and torch allows any
/// value there, which would otherwise overflow index arithmetic).
pub(crate) fn normalized_strides(shape: &[usize], strides: &[usize]) -> Vec<usize> {
    shape
        .iter()
        .zip(strides)
        .map(|(&d, &s)| if d == 1 { 0 } else { s })
        .collect()
}

/// Elements of storage spanned from the start offset: 1 + sum (d-1)*s, 0 if any dimension is
/// empty; None on overflow.
pub(crate) fn checked_extent(shape: &[usize], strides: &[usize]) -> Option<usize> {
    if shape.contains(&0) {
        return Some(0);
    }
    shape.iter().zip(strides).try_fold(1usize, |acc, (&d, &s)| {
        acc.checked_add((d - 1).checked_mul(s)?)
    })
}

/// C-order (row-major) strides of `shape`, in elements.
pub(crate) fn c_strides(shape: &[usize]) -> Vec<usize> {
    let mut s = vec![0usize; shape.len()];
    let mut acc = 1usize;
    for (i, &d) in shape.iter().enumerate().rev() {
        s[i] = acc;
        acc = acc.saturating_mul(d);
    }
    s
}

/// Fortran-order (column-major) strides of `shape`, in elements.
pub(crate) fn f_strides(shape: &[usize]) -> Vec<usize> {
    let mut s = vec![0usize; shape.len()];
    let mut acc = 1usize;
    for (i, &d) in shape.iter().enumerate() {
        s[i] = acc;
        acc = acc.saturating_mul(d);
    }
    s
}

/// Decode a run of contiguous elements.
pub(crate) fn decode_contiguous(dtype: Dtype, bytes: &[u8], out: &mut Vec<f64>) {
    let isz = dtype.itemsize();
    out.reserve(bytes.len() / isz);
    match (dtype.kind, dtype.big_endian) {
        // The common cases get a loop the compiler can vectorize.
        (ScalarKind::F64, false) => out.extend(
            bytes
                .chunks_exact(8)
                .map(|c| f64::from_le_bytes(bytes_n::<8>(c))),
        ),
        (ScalarKind::F32, false) => out.extend(
            bytes
                .chunks_exact(4)
                .map(|c| f64::from(f32::from_le_bytes(bytes_n::<4>(c)))),
        ),
        _ => out.extend(bytes.chunks_exact(isz).map(|c| dtype.decode_one(c))),
    }
}

/// Gather `shape` elements starting at element `offset` with element `strides` into a C-order
/// vector. The caller has checked `offset + checked_extent(shape, strides) <= data.len() /
/// itemsize`; out-of-range reads (which cannot happen then) would yield zeros, not a panic.
pub(crate) fn gather(
    dtype: Dtype,
    data: &[u8],
    offset: usize,
    shape: &[usize],
    strides: &[usize],
) -> Vec<f64> {
    let n = checked_numel(shape).unwrap_or(0);
    let mut out = Vec::with_capacity(n);
    if n == 0 || strides.len() != shape.len() {
        return out;
    }
    let isz = dtype.itemsize();
    let strides = normalized_strides(shape, strides);
    if strides == normalized_strides(shape, &c_strides(shape)) {
        let start = offset.saturating_mul(isz);
        let end = start.saturating_add(n.saturating_mul(isz));
        decode_contiguous(dtype, data.get(start..end).unwrap_or(&[]), &mut out);
        return out;
    }
    let mut idx = vec![0usize; shape.len()];
    let mut lin = offset;
    loop {
        let at = lin.saturating_mul(isz);
        out.push(dtype.decode_one(data.get(at..at.saturating_add(isz)).unwrap_or(&[])));
        // Odometer increment, last dimension fastest.
        let mut d = shape.len();
        loop {
            if d == 0 {
                return out;
            }
            d -= 1;
            idx[d] += 1;
            lin = lin.wrapping_add(strides[d]);
            if idx[d] < shape[d] {
                break;
            }
            lin = lin.wrapping_sub(strides[d].wrapping_mul(shape[d]));
            idx[d] = 0;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn half_precision() {
        assert_eq!(f16_to_f64(0x3c00), 1.0);
        assert_eq!(f16_to_f64(0xc000), -2.0);
        assert_eq!(f16_to_f64(0x0001), 2f64.powi(-24));
        assert!(f16_to_f64(0x7e00).is_nan());
        assert_eq!(f16_to_f64(0x7c00), f64::INFINITY);
    }

    #[test]
    fn gather_transposed() {
        // 2x3 stored column-major: [[1,2,3],[4,5,6]] -> bytes 1,4,2,5,3,6
        let vals = [1.0f64, 4.0, 2.0, 5.0, 3.0, 6.0];
        let bytes: Vec<u8> = vals.iter().flat_map(|v| v.to_le_bytes()).collect();
        let out = gather(
            Dtype::le(ScalarKind::F64),
            &bytes,
            0,
            &[2, 3],
            &f_strides(&[2, 3]),
        );
        assert_eq!(out, vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
    }

    #[test]
    fn dtype_codes() {
        assert_eq!(
            Dtype::parse_numpy("<f8").unwrap(),
            (ScalarKind::F64, Some('<'))
        );
        assert_eq!(Dtype::parse_numpy("b1").unwrap(), (ScalarKind::Bool, None));
        assert!(Dtype::parse_numpy("O8").is_err());
        assert!(Dtype::parse_numpy("c16").is_err());
        assert_eq!(Dtype::le(ScalarKind::F32).to_string(), "<f4");
    }
}
