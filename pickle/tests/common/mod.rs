//! Shared test helpers: locating the reference data, and a tiny pickle writer for crafting
//! inputs (valid and hostile) opcode by opcode.
#![allow(dead_code)]

use std::path::PathBuf;

/// The hand_dapg `dapg` folder: `$SOIL_DATA`, else `../shared/data/dapg` relative to the
/// workspace (`<CARGO_MANIFEST_DIR>/../../shared/data/dapg`).
pub fn data_dir() -> PathBuf {
    match std::env::var_os("SOIL_DATA") {
        Some(d) => PathBuf::from(d),
        None => PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/dapg"),
    }
}

/// Read a data file, or print why the test is skipped and return None.
pub fn read(rel: &str) -> Option<Vec<u8>> {
    let p = data_dir().join(rel);
    match std::fs::read(&p) {
        Ok(b) => Some(b),
        Err(e) => {
            println!("SKIPPED: reference data {} not available ({e}); set SOIL_DATA to a hand_dapg `dapg` folder", p.display());
            None
        }
    }
}

pub const DOOR_DEMOS: &str = "demonstrations/door-v0_demos.pickle";
pub const TASKS: [&str; 4] = ["relocate", "pen", "door", "hammer"];

pub fn policy_path(task: &str) -> String {
    format!("policies/{task}-v0.pickle")
}

/// A pickle writer: each method appends one opcode (or a few, for composites).
#[derive(Default, Clone)]
pub struct W(pub Vec<u8>);

impl W {
    /// Starts with PROTO `p`.
    pub fn proto(p: u8) -> W {
        W(vec![0x80, p])
    }
    pub fn raw(&mut self, b: &[u8]) -> &mut Self {
        self.0.extend_from_slice(b);
        self
    }
    pub fn op(&mut self, b: u8) -> &mut Self {
        self.0.push(b);
        self
    }
    pub fn mark(&mut self) -> &mut Self {
        self.op(b'(')
    }
    pub fn stop(&mut self) -> &mut Self {
        self.op(b'.')
    }
    pub fn none(&mut self) -> &mut Self {
        self.op(b'N')
    }
    pub fn bool(&mut self, b: bool) -> &mut Self {
        self.op(if b { 0x88 } else { 0x89 })
    }
    pub fn int(&mut self, i: i64) -> &mut Self {
        if (0..256).contains(&i) {
            self.op(b'K').op(i as u8)
        } else if (0..65536).contains(&i) {
            self.op(b'M').raw(&(i as u16).to_le_bytes())
        } else if i32::try_from(i).is_ok() {
            self.op(b'J').raw(&(i as i32).to_le_bytes())
        } else {
            self.op(0x8a).op(8).raw(&i.to_le_bytes())
        }
    }
    pub fn float(&mut self, f: f64) -> &mut Self {
        self.op(b'G').raw(&f.to_be_bytes())
    }
    pub fn str_(&mut self, s: &str) -> &mut Self {
        self.op(b'X')
            .raw(&(s.len() as u32).to_le_bytes())
            .raw(s.as_bytes())
    }
    pub fn bytes(&mut self, b: &[u8]) -> &mut Self {
        self.op(b'B').raw(&(b.len() as u32).to_le_bytes()).raw(b)
    }
    pub fn global(&mut self, module: &str, name: &str) -> &mut Self {
        self.op(b'c')
            .raw(module.as_bytes())
            .op(b'\n')
            .raw(name.as_bytes())
            .op(b'\n')
    }
    pub fn put(&mut self, i: u32) -> &mut Self {
        self.op(b'r').raw(&i.to_le_bytes())
    }
    pub fn get(&mut self, i: u32) -> &mut Self {
        self.op(b'j').raw(&i.to_le_bytes())
    }
    pub fn tuple(&mut self) -> &mut Self {
        self.op(b't')
    }
    pub fn tuple_n(&mut self, n: u8) -> &mut Self {
        match n {
            0 => self.op(b')'),
            1..=3 => self.op(0x84 + n),
            _ => panic!("tuple_n"),
        }
    }
    pub fn empty_list(&mut self) -> &mut Self {
        self.op(b']')
    }
    pub fn empty_dict(&mut self) -> &mut Self {
        self.op(b'}')
    }
    pub fn appends(&mut self) -> &mut Self {
        self.op(b'e')
    }
    pub fn setitems(&mut self) -> &mut Self {
        self.op(b'u')
    }
    pub fn reduce(&mut self) -> &mut Self {
        self.op(b'R')
    }
    pub fn build(&mut self) -> &mut Self {
        self.op(b'b')
    }
    pub fn usize_tuple(&mut self, v: &[usize]) -> &mut Self {
        self.mark();
        for &x in v {
            self.int(x as i64);
        }
        self.tuple()
    }

    /// A numpy array the way numpy pickles it.
    pub fn np_array(
        &mut self,
        code: &str,
        order: &str,
        shape: &[usize],
        fortran: bool,
        raw: &[u8],
    ) -> &mut Self {
        self.global("numpy.core.multiarray", "_reconstruct")
            .global("numpy", "ndarray")
            .int(0)
            .tuple_n(1)
            .op(b'C')
            .op(1)
            .op(b'b')
            .tuple_n(3)
            .reduce();
        self.mark().int(1).usize_tuple(shape);
        self.np_dtype(code, order);
        self.bool(fortran).bytes(raw).tuple().build()
    }

    pub fn np_dtype(&mut self, code: &str, order: &str) -> &mut Self {
        self.global("numpy", "dtype")
            .str_(code)
            .int(0)
            .int(1)
            .tuple_n(3)
            .reduce();
        self.mark()
            .int(3)
            .str_(order)
            .none()
            .none()
            .none()
            .int(-1)
            .int(-1)
            .int(0)
            .tuple()
            .build()
    }

    pub fn np_f64(&mut self, shape: &[usize], data: &[f64]) -> &mut Self {
        let raw: Vec<u8> = data.iter().flat_map(|v| v.to_le_bytes()).collect();
        self.np_array("f8", "<", shape, false, &raw)
    }

    pub fn finish(&mut self) -> Vec<u8> {
        std::mem::take(&mut self.0)
    }
}

/// A legacy `torch.save` stream: header pickles, the object pickle written by `object` (which
/// refers to storages by persistent ids), the key list, then each storage's data.
pub fn torch_stream(object: impl FnOnce(&mut W), storages: &[(&str, u64, &[u8])]) -> Vec<u8> {
    let mut w = W::default();
    w.raw(&[
        0x80, 2, 0x8a, 10, 0x6c, 0xfc, 0x9c, 0x46, 0xf9, 0x20, 0x6a, 0xa8, 0x50, 0x19, b'.',
    ]);
    w.raw(&[0x80, 2]).int(1001).stop();
    w.raw(&[0x80, 2])
        .empty_dict()
        .mark()
        .str_("protocol_version")
        .int(1001)
        .str_("little_endian")
        .bool(true)
        .setitems()
        .stop();
    w.raw(&[0x80, 2]);
    object(&mut w);
    w.stop();
    w.raw(&[0x80, 2]).empty_list().mark();
    for (k, _, _) in storages {
        w.str_(k);
    }
    w.appends().stop();
    for (_, n, data) in storages {
        w.raw(&n.to_le_bytes()).raw(data);
    }
    w.finish()
}

/// Push a storage persistent id `('storage', torch.<ty>, key, 'cpu', numel, view)`.
pub fn storage_pid(
    w: &mut W,
    ty: &str,
    key: &str,
    numel: usize,
    view: Option<(&str, usize, usize)>,
) {
    w.mark()
        .str_("storage")
        .global("torch", ty)
        .str_(key)
        .str_("cpu")
        .int(numel as i64);
    match view {
        None => w.none(),
        Some((k, o, n)) => w.str_(k).int(o as i64).int(n as i64).tuple_n(3),
    };
    w.tuple().op(b'Q');
}

/// Push `_rebuild_tensor_v2(<storage pushed by f>, offset, size, stride, requires_grad, OrderedDict())`.
pub fn rebuild_tensor(
    w: &mut W,
    storage: impl FnOnce(&mut W),
    offset: usize,
    size: &[usize],
    stride: &[usize],
    grad: bool,
) {
    w.global("torch._utils", "_rebuild_tensor_v2").mark();
    storage(w);
    w.int(offset as i64)
        .usize_tuple(size)
        .usize_tuple(stride)
        .bool(grad);
    w.global("collections", "OrderedDict").tuple_n(0).reduce();
    w.tuple().reduce();
}

pub fn f32_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

pub fn f64_bytes(v: &[f64]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}
pub mod fixtures;
