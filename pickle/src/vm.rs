//! The pickle virtual machine.
//!
//! Objects live in an arena (`Ctx::nodes`) and the stack, memo and containers hold indices
//! into it. That gives Python's sharing semantics (a dict memoized while still empty and filled
//! later is seen filled through the memo) at O(1) per BINGET, and makes cycles representable
//! without leaks. The arena is converted into an owned [`Value`] tree at the end, under the
//! depth and node limits, which is where cycles and memo amplification are caught.

use std::collections::HashMap;

use crate::dtype::{gather, Dtype};
use crate::error::PickleError;
use crate::limits::Limits;
use crate::value::{NdArray, Storage, Tensor, Value};
use crate::{numpy, torch_legacy};

pub(crate) type Id = u32;
pub(crate) type Result<T> = std::result::Result<T, PickleError>;

/// A torch storage: a root (its data is read from the stream after the object pickle) or a
/// view into a root.
#[derive(Debug)]
pub(crate) struct StorageNode<'a> {
    pub dtype: Dtype,
    pub key: &'a str,
    /// The root storage for views; None for a root.
    pub root: Option<Id>,
    /// Element offset into the root (0 for a root).
    pub offset: usize,
    /// Number of elements.
    pub len: usize,
    /// Raw little-endian element bytes (roots only), once read.
    pub data: Option<&'a [u8]>,
}

#[derive(Debug, Clone)]
pub(crate) struct TensorNode {
    pub storage: Id,
    pub offset: usize,
    pub shape: Vec<usize>,
    pub strides: Vec<usize>,
    pub requires_grad: bool,
    pub is_parameter: bool,
}

/// One object in the arena. Strings and bytes borrow from the input.
#[derive(Debug)]
pub(crate) enum Node<'a> {
    None,
    Bool(bool),
    Int(i64),
    BigInt(&'a [u8]),
    Float(f64),
    Str(&'a str),
    Bytes(&'a [u8]),
    List(Vec<Id>),
    Tuple(Vec<Id>),
    Dict(Vec<(Id, Id)>),
    Global {
        module: &'a str,
        name: &'a str,
    },
    Reduce {
        callable: Id,
        args: Id,
        state: Option<Id>,
    },
    Object {
        class: Id,
        args: Id,
        state: Option<Id>,
    },
    PersistentId(Id),
    Dtype(Dtype),
    /// `numpy.core.multiarray._reconstruct(...)` waiting for its BUILD.
    PendingArray {
        callable: Id,
        args: Id,
    },
    Array(NdArray),
    Storage(StorageNode<'a>),
    Tensor(TensorNode),
}

impl Node<'_> {
    pub(crate) fn kind(&self) -> &'static str {
        match self {
            Node::None => "None",
            Node::Bool(_) => "bool",
            Node::Int(_) | Node::BigInt(_) => "int",
            Node::Float(_) => "float",
            Node::Str(_) => "str",
            Node::Bytes(_) => "bytes",
            Node::List(_) => "list",
            Node::Tuple(_) => "tuple",
            Node::Dict(_) => "dict",
            Node::Global { .. } => "global",
            Node::Reduce { .. } => "call result",
            Node::Object { .. } => "object",
            Node::PersistentId(_) => "persistent id",
            Node::Dtype(_) => "numpy dtype",
            Node::PendingArray { .. } => "numpy array without BUILD state",
            Node::Array(_) => "numpy array",
            Node::Storage(_) => "torch storage",
            Node::Tensor(_) => "torch tensor",
        }
    }
}

/// State shared by the outer machine and the machines for embedded torch streams: the arena,
/// the allocation budget and the allow-list.
pub(crate) struct Ctx<'a, 'p> {
    /// The whole input, to turn embedded slices into absolute offsets for errors.
    root: &'a [u8],
    pub limits: Limits,
    allowed: &'p [(String, String)],
    pub nodes: Vec<Node<'a>>,
    /// Byte offset of the opcode that created each node.
    pos: Vec<usize>,
    alloc: usize,
    /// `_load_from_bytes` results by the bytes object they decoded: the same payload reached
    /// again through the memo is decoded once (otherwise a few bytes of BINGET/REDUCE could
    /// repeat an expensive decode without bound).
    pub bytes_cache: HashMap<Id, Id>,
    none: Id,
    true_: Id,
    false_: Id,
}

impl<'a, 'p> Ctx<'a, 'p> {
    pub(crate) fn new(root: &'a [u8], limits: Limits, allowed: &'p [(String, String)]) -> Self {
        let nodes = vec![Node::None, Node::Bool(true), Node::Bool(false)];
        let alloc = nodes.len() * std::mem::size_of::<Node>();
        Ctx {
            root,
            limits,
            allowed,
            nodes,
            pos: vec![0; 3],
            alloc,
            bytes_cache: HashMap::new(),
            none: 0,
            true_: 1,
            false_: 2,
        }
    }

    /// Count `bytes` against the allocation budget.
    pub(crate) fn charge(&mut self, bytes: usize, at: usize) -> Result<()> {
        self.alloc = self.alloc.saturating_add(bytes);
        if self.alloc > self.limits.max_alloc_bytes {
            return Err(PickleError::limit(
                at,
                format!("total allocation ({} bytes so far)", self.alloc),
                self.limits.max_alloc_bytes,
            ));
        }
        Ok(())
    }

    /// Add a node to the arena; `heap` is the heap memory it owns, for the budget.
    pub(crate) fn add_sized(&mut self, node: Node<'a>, heap: usize, at: usize) -> Result<Id> {
        let max = self.limits.max_nodes.min(Id::MAX as usize);
        if self.nodes.len() >= max {
            return Err(PickleError::limit(at, "number of objects", max));
        }
        self.charge(
            std::mem::size_of::<Node>() + std::mem::size_of::<usize>() + heap,
            at,
        )?;
        let id = self.nodes.len() as Id;
        self.nodes.push(node);
        self.pos.push(at);
        Ok(id)
    }

    pub(crate) fn add(&mut self, node: Node<'a>, at: usize) -> Result<Id> {
        self.add_sized(node, 0, at)
    }

    pub(crate) fn node(&self, id: Id) -> &Node<'a> {
        // Ids are only ever created by `add`, so they are in range; None is a harmless fallback.
        self.nodes.get(id as usize).unwrap_or(&Node::None)
    }

    pub(crate) fn node_mut(&mut self, id: Id) -> Option<&mut Node<'a>> {
        self.nodes.get_mut(id as usize)
    }

    /// Absolute offset of a slice of the input.
    pub(crate) fn offset_of(&self, s: &[u8]) -> usize {
        (s.as_ptr() as usize).wrapping_sub(self.root.as_ptr() as usize)
    }

    fn is_allowed(&self, module: &str, name: &str) -> bool {
        self.allowed.iter().any(|(m, n)| m == module && n == name)
    }

    // Typed accessors used by the numpy and torch handlers.

    pub(crate) fn int(&self, id: Id) -> Option<i64> {
        match self.node(id) {
            Node::Int(i) => Some(*i),
            Node::Bool(b) => Some(i64::from(*b)),
            _ => None,
        }
    }

    pub(crate) fn usize_(&self, id: Id) -> Option<usize> {
        self.int(id).and_then(|i| usize::try_from(i).ok())
    }

    pub(crate) fn bool_(&self, id: Id) -> Option<bool> {
        match self.node(id) {
            Node::Bool(b) => Some(*b),
            Node::Int(i) => Some(*i != 0),
            _ => None,
        }
    }

    pub(crate) fn str_(&self, id: Id) -> Option<&'a str> {
        match self.node(id) {
            Node::Str(s) => Some(s),
            _ => None,
        }
    }

    pub(crate) fn is_none(&self, id: Id) -> bool {
        matches!(self.node(id), Node::None)
    }

    /// Items of a tuple whose length is in `min..=max` (copied: they are few).
    pub(crate) fn small_tuple(
        &self,
        id: Id,
        min: usize,
        max: usize,
        what: &str,
        at: usize,
    ) -> Result<Vec<Id>> {
        match self.node(id) {
            Node::Tuple(v) if (min..=max).contains(&v.len()) => Ok(v.clone()),
            Node::Tuple(v) => Err(PickleError::invalid(
                at,
                if min == max {
                    format!("{what}: expected a tuple of {min} items, got {}", v.len())
                } else {
                    format!(
                        "{what}: expected a tuple of {min} to {max} items, got {}",
                        v.len()
                    )
                },
            )),
            other => Err(PickleError::invalid(
                at,
                format!("{what}: expected a tuple, got {}", other.kind()),
            )),
        }
    }

    /// A tuple of non-negative ints of at most `max_len` items (array shapes and strides).
    pub(crate) fn usize_tuple(
        &self,
        id: Id,
        max_len: usize,
        what: &str,
        at: usize,
    ) -> Result<Vec<usize>> {
        let items = match self.node(id) {
            Node::Tuple(v) | Node::List(v) if v.len() <= max_len => v,
            Node::Tuple(v) | Node::List(v) => {
                return Err(PickleError::invalid(
                    at,
                    format!("{what}: {} dimensions (at most {max_len})", v.len()),
                ))
            }
            other => {
                return Err(PickleError::invalid(
                    at,
                    format!("{what}: expected a tuple, got {}", other.kind()),
                ))
            }
        };
        items
            .iter()
            .map(|&i| {
                self.usize_(i).ok_or_else(|| {
                    PickleError::invalid(
                        at,
                        format!(
                            "{what}: expected non-negative ints, got {}",
                            self.describe(i)
                        ),
                    )
                })
            })
            .collect()
    }

    pub(crate) fn describe(&self, id: Id) -> String {
        match self.node(id) {
            Node::Int(i) => format!("int {i}"),
            Node::Str(s) => format!("str {:?}", truncate(s, 64)),
            Node::Global { module, name } => format!("global {module}.{name}"),
            n => n.kind().to_string(),
        }
    }
}

/// Cut long names in error messages.
pub(crate) fn truncate(s: &str, max: usize) -> String {
    if s.len() <= max {
        return s.to_string();
    }
    let mut end = max;
    while !s.is_char_boundary(end) {
        end -= 1;
    }
    format!("{}...", &s[..end])
}

/// What the machine is decoding, which decides what it accepts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Mode {
    /// A plain-data pickle (torch stream headers): no globals, no persistent ids.
    Plain,
    /// The top-level file: persistent ids are kept symbolic.
    Main,
    /// The object pickle of a legacy torch stream: persistent ids are storages; no nested
    /// `_load_from_bytes`.
    TorchObject,
}

pub(crate) struct Machine<'a, 'c, 'p> {
    pub ctx: &'c mut Ctx<'a, 'p>,
    data: &'a [u8],
    /// Absolute offset of `data[0]`.
    base: usize,
    pos: usize,
    stack: Vec<Id>,
    marks: Vec<usize>,
    memo: HashMap<u32, Id>,
    pub mode: Mode,
    /// Storages of a torch stream by key (roots and views).
    pub storages: HashMap<&'a str, Id>,
}

impl<'a, 'c, 'p> Machine<'a, 'c, 'p> {
    pub(crate) fn new(
        ctx: &'c mut Ctx<'a, 'p>,
        data: &'a [u8],
        base: usize,
        start: usize,
        mode: Mode,
    ) -> Self {
        Machine {
            ctx,
            data,
            base,
            pos: start,
            stack: Vec::new(),
            marks: Vec::new(),
            memo: HashMap::new(),
            mode,
            storages: HashMap::new(),
        }
    }

    fn take(&mut self, n: u64, what: &'static str) -> Result<&'a [u8]> {
        let data: &'a [u8] = self.data;
        let available = data.len().saturating_sub(self.pos);
        match usize::try_from(n) {
            Ok(n) if n <= available => {
                let s = &data[self.pos..self.pos + n];
                self.pos += n;
                Ok(s)
            }
            _ => Err(PickleError::Truncated {
                offset: self.base + self.pos,
                what,
                needed: n,
                available,
            }),
        }
    }

    fn u8(&mut self, what: &'static str) -> Result<u8> {
        Ok(self.take(1, what)?[0])
    }

    fn u16(&mut self, what: &'static str) -> Result<u16> {
        Ok(u16::from_le_bytes(crate::dtype::bytes_n(
            self.take(2, what)?,
        )))
    }

    fn u32(&mut self, what: &'static str) -> Result<u32> {
        Ok(u32::from_le_bytes(crate::dtype::bytes_n(
            self.take(4, what)?,
        )))
    }

    fn u64(&mut self, what: &'static str) -> Result<u64> {
        Ok(u64::from_le_bytes(crate::dtype::bytes_n(
            self.take(8, what)?,
        )))
    }

    /// A newline-terminated UTF-8 line (GLOBAL arguments); short, as names are.
    fn line(&mut self, what: &'static str) -> Result<&'a str> {
        const MAX: usize = 1024;
        let data: &'a [u8] = self.data;
        let rest = &data[self.pos.min(data.len())..];
        let window = &rest[..rest.len().min(MAX + 1)];
        let Some(n) = window.iter().position(|&b| b == b'\n') else {
            return if rest.len() <= MAX {
                Err(PickleError::Truncated {
                    offset: self.base + self.pos,
                    what,
                    needed: rest.len() as u64 + 1,
                    available: rest.len(),
                })
            } else {
                Err(PickleError::invalid(
                    self.base + self.pos,
                    format!("{what}: line longer than {MAX} bytes"),
                ))
            };
        };
        let line = &rest[..n];
        let at = self.base + self.pos;
        self.pos += n + 1;
        std::str::from_utf8(line)
            .map_err(|_| PickleError::invalid(at, format!("{what} is not valid UTF-8")))
    }

    fn utf8(&self, b: &'a [u8], at: usize, what: &str) -> Result<&'a str> {
        std::str::from_utf8(b)
            .map_err(|e| PickleError::invalid(at, format!("{what}: invalid UTF-8 ({e})")))
    }

    fn push(&mut self, id: Id, at: usize) -> Result<()> {
        if self.stack.len() >= self.ctx.limits.max_stack {
            return Err(PickleError::limit(
                at,
                "stack size",
                self.ctx.limits.max_stack,
            ));
        }
        self.stack.push(id);
        Ok(())
    }

    fn add_push(&mut self, node: Node<'a>, heap: usize, at: usize) -> Result<()> {
        let id = self.ctx.add_sized(node, heap, at)?;
        self.push(id, at)
    }

    /// The bottom of the current frame: items below the last MARK are not reachable.
    fn floor(&self) -> usize {
        self.marks.last().copied().unwrap_or(0)
    }

    fn pop(&mut self, at: usize, op: &str) -> Result<Id> {
        if self.stack.len() <= self.floor() {
            return Err(PickleError::invalid(at, format!("stack underflow in {op}")));
        }
        self.stack
            .pop()
            .ok_or_else(|| PickleError::invalid(at, format!("stack underflow in {op}")))
    }

    fn top(&self, at: usize, op: &str) -> Result<Id> {
        if self.stack.len() <= self.floor() {
            return Err(PickleError::invalid(at, format!("stack underflow in {op}")));
        }
        self.stack
            .last()
            .copied()
            .ok_or_else(|| PickleError::invalid(at, format!("stack underflow in {op}")))
    }

    fn pop_mark(&mut self, at: usize, op: &str) -> Result<Vec<Id>> {
        let Some(m) = self.marks.pop() else {
            return Err(PickleError::invalid(
                at,
                format!("{op} without a preceding MARK"),
            ));
        };
        Ok(self.stack.split_off(m.min(self.stack.len())))
    }

    fn pop_n(&mut self, n: usize, at: usize, op: &str) -> Result<Vec<Id>> {
        if self.stack.len() < self.floor() + n {
            return Err(PickleError::invalid(at, format!("stack underflow in {op}")));
        }
        let start = self.stack.len() - n;
        Ok(self.stack.split_off(start))
    }

    fn memo_put(&mut self, key: u32, at: usize) -> Result<()> {
        let top = self.top(at, "memo put")?;
        if !self.memo.contains_key(&key) && self.memo.len() >= self.ctx.limits.max_memo {
            return Err(PickleError::limit(
                at,
                "memo size",
                self.ctx.limits.max_memo,
            ));
        }
        self.ctx.charge(16, at)?;
        self.memo.insert(key, top);
        Ok(())
    }

    fn memo_get(&mut self, key: u32, at: usize) -> Result<()> {
        let id = *self
            .memo
            .get(&key)
            .ok_or_else(|| PickleError::invalid(at, format!("memo key {key} was never stored")))?;
        self.push(id, at)
    }

    fn global(&mut self, module: &'a str, name: &'a str, at: usize) -> Result<Id> {
        if self.mode == Mode::Plain || !self.ctx.is_allowed(module, name) {
            return Err(PickleError::GlobalNotAllowed {
                module: truncate(module, 200),
                name: truncate(name, 200),
                offset: at,
            });
        }
        self.ctx.add(Node::Global { module, name }, at)
    }

    /// Run until STOP. Returns the result and the position after STOP.
    pub(crate) fn run(&mut self) -> Result<(Id, usize)> {
        loop {
            let at = self.base + self.pos;
            let op = self.u8("opcode")?;
            match op {
                0x80 => {
                    let p = self.u8("PROTO")?;
                    if p > 5 {
                        return Err(PickleError::invalid(
                            at,
                            format!("unsupported pickle protocol {p}"),
                        ));
                    }
                }
                0x95 => {
                    // FRAME: only a hint for buffered readers; check its length and go on.
                    let n = self.u64("FRAME")?;
                    let available = self.data.len() - self.pos;
                    if n > available as u64 {
                        return Err(PickleError::Truncated {
                            offset: at,
                            what: "FRAME",
                            needed: n,
                            available,
                        });
                    }
                }
                b'c' => {
                    let module = self.line("GLOBAL module")?;
                    let name = self.line("GLOBAL name")?;
                    let id = self.global(module, name, at)?;
                    self.push(id, at)?;
                }
                0x93 => {
                    let name = self.pop(at, "STACK_GLOBAL")?;
                    let module = self.pop(at, "STACK_GLOBAL")?;
                    let (Some(m), Some(n)) = (self.ctx.str_(module), self.ctx.str_(name)) else {
                        return Err(PickleError::invalid(at, "STACK_GLOBAL needs two strings"));
                    };
                    let id = self.global(m, n, at)?;
                    self.push(id, at)?;
                }
                b'q' => {
                    let k = self.u8("BINPUT")?;
                    self.memo_put(u32::from(k), at)?;
                }
                b'r' => {
                    let k = self.u32("LONG_BINPUT")?;
                    self.memo_put(k, at)?;
                }
                0x94 => {
                    let k = u32::try_from(self.memo.len()).unwrap_or(u32::MAX);
                    self.memo_put(k, at)?;
                }
                b'h' => {
                    let k = self.u8("BINGET")?;
                    self.memo_get(u32::from(k), at)?;
                }
                b'j' => {
                    let k = self.u32("LONG_BINGET")?;
                    self.memo_get(k, at)?;
                }
                b')' => self.add_push(Node::Tuple(Vec::new()), 0, at)?,
                b't' => {
                    let items = self.pop_mark(at, "TUPLE")?;
                    let heap = items.len() * 4;
                    self.add_push(Node::Tuple(items), heap, at)?;
                }
                0x85..=0x87 => {
                    let n = usize::from(op - 0x84);
                    let items = self.pop_n(n, at, "TUPLE1/2/3")?;
                    self.add_push(Node::Tuple(items), n * 4, at)?;
                }
                b']' => self.add_push(Node::List(Vec::new()), 0, at)?,
                b'a' => {
                    let v = self.pop(at, "APPEND")?;
                    let list = self.top(at, "APPEND")?;
                    self.append(list, &[v], at)?;
                }
                b'e' => {
                    let items = self.pop_mark(at, "APPENDS")?;
                    let list = self.top(at, "APPENDS")?;
                    self.append(list, &items, at)?;
                }
                b'}' => self.add_push(Node::Dict(Vec::new()), 0, at)?,
                b's' => {
                    let v = self.pop(at, "SETITEM")?;
                    let k = self.pop(at, "SETITEM")?;
                    let dict = self.top(at, "SETITEM")?;
                    self.set_items(dict, &[k, v], at)?;
                }
                b'u' => {
                    let items = self.pop_mark(at, "SETITEMS")?;
                    if items.len() % 2 != 0 {
                        return Err(PickleError::invalid(
                            at,
                            "SETITEMS with an odd number of items",
                        ));
                    }
                    let dict = self.top(at, "SETITEMS")?;
                    self.set_items(dict, &items, at)?;
                }
                b'(' => {
                    if self.marks.len() >= self.ctx.limits.max_depth {
                        return Err(PickleError::limit(
                            at,
                            "MARK nesting depth",
                            self.ctx.limits.max_depth,
                        ));
                    }
                    self.marks.push(self.stack.len());
                }
                b'X' => {
                    let n = self.u32("BINUNICODE length")?;
                    let b = self.take(u64::from(n), "BINUNICODE")?;
                    let s = self.utf8(b, at, "BINUNICODE")?;
                    self.add_push(Node::Str(s), 0, at)?;
                }
                0x8c => {
                    let n = self.u8("SHORT_BINUNICODE length")?;
                    let b = self.take(u64::from(n), "SHORT_BINUNICODE")?;
                    let s = self.utf8(b, at, "SHORT_BINUNICODE")?;
                    self.add_push(Node::Str(s), 0, at)?;
                }
                b'B' => {
                    let n = self.u32("BINBYTES length")?;
                    let b = self.take(u64::from(n), "BINBYTES")?;
                    self.add_push(Node::Bytes(b), 0, at)?;
                }
                b'C' => {
                    let n = self.u8("SHORT_BINBYTES length")?;
                    let b = self.take(u64::from(n), "SHORT_BINBYTES")?;
                    self.add_push(Node::Bytes(b), 0, at)?;
                }
                b'J' => {
                    let v = self.u32("BININT")? as i32;
                    self.add_push(Node::Int(i64::from(v)), 0, at)?;
                }
                b'K' => {
                    let v = self.u8("BININT1")?;
                    self.add_push(Node::Int(i64::from(v)), 0, at)?;
                }
                b'M' => {
                    let v = self.u16("BININT2")?;
                    self.add_push(Node::Int(i64::from(v)), 0, at)?;
                }
                0x8a => {
                    let n = self.u8("LONG1 length")?;
                    let b = self.take(u64::from(n), "LONG1")?;
                    let node = long1(b);
                    self.add_push(node, 0, at)?;
                }
                b'G' => {
                    let v = f64::from_be_bytes(crate::dtype::bytes_n(self.take(8, "BINFLOAT")?));
                    self.add_push(Node::Float(v), 0, at)?;
                }
                0x88 => self.push(self.ctx.true_, at)?,
                0x89 => self.push(self.ctx.false_, at)?,
                b'N' => self.push(self.ctx.none, at)?,
                b'R' => {
                    let args = self.pop(at, "REDUCE")?;
                    let callable = self.pop(at, "REDUCE")?;
                    let id = self.reduce(callable, args, at)?;
                    self.push(id, at)?;
                }
                b'b' => {
                    let state = self.pop(at, "BUILD")?;
                    let inst = self.top(at, "BUILD")?;
                    self.build(inst, state, at)?;
                }
                0x81 => {
                    let args = self.pop(at, "NEWOBJ")?;
                    let class = self.pop(at, "NEWOBJ")?;
                    if !matches!(self.ctx.node(args), Node::Tuple(_)) {
                        return Err(PickleError::invalid(at, "NEWOBJ arguments must be a tuple"));
                    }
                    if !matches!(self.ctx.node(class), Node::Global { .. }) {
                        return Err(PickleError::invalid(
                            at,
                            format!(
                                "NEWOBJ class must be a global, got {}",
                                self.ctx.node(class).kind()
                            ),
                        ));
                    }
                    self.add_push(
                        Node::Object {
                            class,
                            args,
                            state: None,
                        },
                        0,
                        at,
                    )?;
                }
                b'Q' => {
                    let pid = self.pop(at, "BINPERSID")?;
                    let id = match self.mode {
                        Mode::Main => self.ctx.add(Node::PersistentId(pid), at)?,
                        Mode::TorchObject => torch_legacy::persistent_load(self, pid, at)?,
                        Mode::Plain => {
                            return Err(PickleError::invalid(
                                at,
                                "persistent id in a plain-data pickle",
                            ))
                        }
                    };
                    self.push(id, at)?;
                }
                b'.' => {
                    if !self.marks.is_empty() {
                        return Err(PickleError::invalid(at, "STOP with an unclosed MARK"));
                    }
                    if self.stack.len() != 1 {
                        return Err(PickleError::invalid(
                            at,
                            format!(
                                "STOP with {} items on the stack (expected 1)",
                                self.stack.len()
                            ),
                        ));
                    }
                    return Ok((self.stack[0], self.pos));
                }
                _ => {
                    return Err(PickleError::UnsupportedOpcode {
                        opcode: op,
                        name: opcode_name(op),
                        offset: at,
                    })
                }
            }
        }
    }

    fn append(&mut self, list: Id, items: &[Id], at: usize) -> Result<()> {
        self.ctx.charge(items.len() * 4, at)?;
        match self.ctx.node_mut(list) {
            Some(Node::List(v)) => {
                v.extend_from_slice(items);
                Ok(())
            }
            _ => {
                let kind = self.ctx.node(list).kind();
                Err(PickleError::invalid(
                    at,
                    format!("APPEND(S) to a {kind}, not a list"),
                ))
            }
        }
    }

    fn set_items(&mut self, dict: Id, kv: &[Id], at: usize) -> Result<()> {
        for k in kv.iter().step_by(2) {
            if let Node::List(_) | Node::Dict(_) | Node::Array(_) | Node::PendingArray { .. } =
                self.ctx.node(*k)
            {
                return Err(PickleError::invalid(
                    at,
                    format!("unhashable dict key ({})", self.ctx.node(*k).kind()),
                ));
            }
        }
        self.ctx.charge(kv.len() * 4, at)?;
        match self.ctx.node_mut(dict) {
            Some(Node::Dict(d)) => {
                d.extend(kv.chunks_exact(2).map(|p| (p[0], p[1])));
                Ok(())
            }
            _ => {
                let kind = self.ctx.node(dict).kind();
                Err(PickleError::invalid(
                    at,
                    format!("SETITEM(S) on a {kind}, not a dict"),
                ))
            }
        }
    }

    /// REDUCE: the few callables the reader models natively are decoded; other (allowed)
    /// globals are recorded as symbolic calls. Nothing is ever executed.
    fn reduce(&mut self, callable: Id, args: Id, at: usize) -> Result<Id> {
        if !matches!(self.ctx.node(args), Node::Tuple(_)) {
            return Err(PickleError::invalid(
                at,
                format!(
                    "REDUCE arguments must be a tuple, got {}",
                    self.ctx.node(args).kind()
                ),
            ));
        }
        let (module, name) = match self.ctx.node(callable) {
            Node::Global { module, name } => (*module, *name),
            _ => {
                return self.ctx.add(
                    Node::Reduce {
                        callable,
                        args,
                        state: None,
                    },
                    at,
                )
            }
        };
        match (module, name) {
            ("numpy.core.multiarray" | "numpy._core.multiarray", "_reconstruct") => {
                numpy::reconstruct(self.ctx, callable, args, at)
            }
            ("numpy", "dtype") => numpy::dtype_new(self.ctx, args, at),
            ("numpy.core.multiarray" | "numpy._core.multiarray", "scalar") => {
                numpy::scalar(self.ctx, args, at)
            }
            ("collections", "OrderedDict") => {
                self.ctx
                    .small_tuple(args, 0, 0, "collections.OrderedDict arguments", at)?;
                self.ctx.add(Node::Dict(Vec::new()), at)
            }
            ("torch._utils", "_rebuild_tensor_v2") => {
                torch_legacy::rebuild_tensor(self.ctx, true, args, at)
            }
            ("torch._utils", "_rebuild_tensor") => {
                torch_legacy::rebuild_tensor(self.ctx, false, args, at)
            }
            ("torch._utils", "_rebuild_parameter") => {
                torch_legacy::rebuild_parameter(self.ctx, args, at)
            }
            ("torch.storage", "_load_from_bytes") => {
                if self.mode != Mode::Main {
                    return Err(PickleError::invalid(
                        at,
                        "torch.storage._load_from_bytes nested inside a torch stream",
                    ));
                }
                torch_legacy::call_load_from_bytes(self.ctx, args, at)
            }
            _ => self.ctx.add(
                Node::Reduce {
                    callable,
                    args,
                    state: None,
                },
                at,
            ),
        }
    }

    fn build(&mut self, inst: Id, state: Id, at: usize) -> Result<()> {
        match self.ctx.node(inst) {
            Node::PendingArray { .. } => numpy::build_array(self.ctx, inst, state, at),
            Node::Dtype(_) => numpy::build_dtype(self.ctx, inst, state, at),
            Node::Object { state: None, .. } | Node::Reduce { state: None, .. } => {
                if let Some(Node::Object { state: s, .. } | Node::Reduce { state: s, .. }) =
                    self.ctx.node_mut(inst)
                {
                    *s = Some(state);
                }
                Ok(())
            }
            Node::Object { .. } | Node::Reduce { .. } => Err(PickleError::invalid(
                at,
                "BUILD applied twice to one object",
            )),
            other => Err(PickleError::invalid(
                at,
                format!("BUILD on a {} is not supported", other.kind()),
            )),
        }
    }
}

/// LONG1 payload: little-endian two's complement.
fn long1(b: &[u8]) -> Node<'_> {
    if b.len() > 8 {
        return Node::BigInt(b);
    }
    let mut a = [0u8; 8];
    a[..b.len()].copy_from_slice(b);
    if b.last().is_some_and(|&x| x & 0x80 != 0) {
        for x in &mut a[b.len()..] {
            *x = 0xff;
        }
    }
    Node::Int(i64::from_le_bytes(a))
}

fn opcode_name(op: u8) -> &'static str {
    match op {
        b'0' => "POP",
        b'1' => "POP_MARK",
        b'2' => "DUP",
        b'F' => "FLOAT",
        b'I' => "INT",
        b'L' => "LONG",
        b'P' => "PERSID",
        b'S' => "STRING",
        b'T' => "BINSTRING",
        b'U' => "SHORT_BINSTRING",
        b'V' => "UNICODE",
        b'd' => "DICT",
        b'g' => "GET",
        b'i' => "INST",
        b'l' => "LIST",
        b'o' => "OBJ",
        b'p' => "PUT",
        0x82 => "EXT1",
        0x83 => "EXT2",
        0x84 => "EXT4",
        0x8b => "LONG4",
        0x8d => "BINUNICODE8",
        0x8e => "BINBYTES8",
        0x8f => "EMPTY_SET",
        0x90 => "ADDITEMS",
        0x91 => "FROZENSET",
        0x92 => "NEWOBJ_EX",
        0x96 => "BYTEARRAY8",
        0x97 => "NEXT_BUFFER",
        0x98 => "READONLY_BUFFER",
        _ => "not a pickle opcode",
    }
}

/// Converts the arena into an owned tree, copying shared values, under the depth and node
/// limits (which catch cycles and exponential memo amplification). Iterative, with an explicit
/// stack, so the depth limit does not depend on the thread's stack size or the build profile.
pub(crate) struct Materializer<'x, 'a, 'p> {
    ctx: &'x Ctx<'a, 'p>,
    nodes: usize,
    alloc: usize,
}

/// A container whose children are being converted.
struct Frame<'x> {
    kind: FrameKind,
    children: Children<'x>,
    next: usize,
    done: Vec<Value>,
}

#[derive(Clone, Copy)]
enum FrameKind {
    List,
    Tuple,
    /// Children are key, value, key, value, ...
    Dict,
    /// Children are callable, args[, state].
    Reduce,
    /// Children are class, args[, state].
    Object,
    PersistentId,
}

enum Children<'x> {
    Borrowed(&'x [Id]),
    Owned(Vec<Id>),
}

impl Children<'_> {
    fn as_slice(&self) -> &[Id] {
        match self {
            Children::Borrowed(s) => s,
            Children::Owned(v) => v,
        }
    }
}

/// What one node turns into: a finished value, or a container to descend into.
enum Step<'x> {
    Leaf(Value),
    Open(Frame<'x>),
}

impl Frame<'_> {
    fn finish(self) -> Value {
        let kind = self.kind;
        let mut it = self.done.into_iter();
        match kind {
            FrameKind::List => Value::List(it.collect()),
            FrameKind::Tuple => Value::Tuple(it.collect()),
            FrameKind::Dict => {
                let mut pairs = Vec::with_capacity(it.len() / 2);
                while let (Some(k), Some(v)) = (it.next(), it.next()) {
                    pairs.push((k, v));
                }
                Value::Dict(pairs)
            }
            FrameKind::Reduce | FrameKind::Object => {
                let a = Box::new(it.next().unwrap_or(Value::None));
                let b = Box::new(it.next().unwrap_or(Value::None));
                let state = it.next().map(Box::new);
                if matches!(kind, FrameKind::Reduce) {
                    Value::Reduce {
                        callable: a,
                        args: b,
                        state,
                    }
                } else {
                    Value::Object {
                        class: a,
                        args: b,
                        state,
                    }
                }
            }
            FrameKind::PersistentId => {
                Value::PersistentId(Box::new(it.next().unwrap_or(Value::None)))
            }
        }
    }
}

impl<'x, 'a, 'p> Materializer<'x, 'a, 'p> {
    pub(crate) fn new(ctx: &'x Ctx<'a, 'p>) -> Self {
        Materializer {
            ctx,
            nodes: 0,
            alloc: 0,
        }
    }

    fn charge(&mut self, bytes: usize, at: usize) -> Result<()> {
        self.alloc = self.alloc.saturating_add(bytes);
        let total = self.alloc.saturating_add(self.ctx.alloc);
        if total > self.ctx.limits.max_alloc_bytes {
            return Err(PickleError::limit(
                at,
                format!("total allocation ({total} bytes so far, building the result)"),
                self.ctx.limits.max_alloc_bytes,
            ));
        }
        Ok(())
    }

    /// The tree rooted at `id`.
    pub(crate) fn value(&mut self, id: Id) -> Result<Value> {
        let mut stack: Vec<Frame<'x>> = Vec::new();
        let mut cur = id;
        loop {
            match self.step(cur)? {
                Step::Open(f) => {
                    if stack.len() >= self.ctx.limits.max_depth {
                        return Err(PickleError::limit(
                            self.at(cur),
                            "nesting depth of the result (a cycle or a too deeply nested structure)",
                            self.ctx.limits.max_depth,
                        ));
                    }
                    stack.push(f);
                }
                Step::Leaf(v) => match stack.last_mut() {
                    Some(top) => top.done.push(v),
                    None => return Ok(v),
                },
            }
            // Find the next unconverted child, closing finished containers on the way up.
            loop {
                let Some(top) = stack.last_mut() else {
                    return Err(PickleError::invalid(
                        0,
                        "internal error: empty conversion stack",
                    ));
                };
                if let Some(&child) = top.children.as_slice().get(top.next) {
                    top.next += 1;
                    cur = child;
                    break;
                }
                let done = stack.pop().map_or(Value::None, Frame::finish);
                match stack.last_mut() {
                    Some(parent) => parent.done.push(done),
                    None => return Ok(done),
                }
            }
        }
    }

    fn at(&self, id: Id) -> usize {
        self.ctx.pos.get(id as usize).copied().unwrap_or(0)
    }

    fn step(&mut self, id: Id) -> Result<Step<'x>> {
        let ctx = self.ctx;
        let at = self.at(id);
        self.nodes += 1;
        if self.nodes > ctx.limits.max_nodes {
            return Err(PickleError::limit(
                at,
                "number of objects in the result (shared references expand into copies)",
                ctx.limits.max_nodes,
            ));
        }
        self.charge(std::mem::size_of::<Value>(), at)?;
        let open = |kind, children| {
            Step::Open(Frame {
                kind,
                children,
                next: 0,
                done: Vec::new(),
            })
        };
        let with_state =
            |a: Id, b: Id, s: Option<Id>| Children::Owned([a, b].into_iter().chain(s).collect());
        Ok(match ctx.node(id) {
            Node::None => Step::Leaf(Value::None),
            Node::Bool(b) => Step::Leaf(Value::Bool(*b)),
            Node::Int(i) => Step::Leaf(Value::Int(*i)),
            Node::BigInt(b) => {
                self.charge(b.len(), at)?;
                Step::Leaf(Value::BigInt(b.to_vec()))
            }
            Node::Float(f) => Step::Leaf(Value::Float(*f)),
            Node::Str(s) => {
                self.charge(s.len(), at)?;
                Step::Leaf(Value::Str((*s).to_string()))
            }
            Node::Bytes(b) => {
                self.charge(b.len(), at)?;
                Step::Leaf(Value::Bytes(b.to_vec()))
            }
            Node::List(v) => open(FrameKind::List, Children::Borrowed(v)),
            Node::Tuple(v) => open(FrameKind::Tuple, Children::Borrowed(v)),
            Node::Dict(pairs) => {
                let flat: Vec<Id> = dedup_keys(ctx, pairs)
                    .into_iter()
                    .flat_map(|(k, v)| [k, v])
                    .collect();
                open(FrameKind::Dict, Children::Owned(flat))
            }
            Node::Global { module, name } => {
                self.charge(module.len() + name.len(), at)?;
                Step::Leaf(Value::Global {
                    module: (*module).to_string(),
                    name: (*name).to_string(),
                })
            }
            Node::Reduce {
                callable,
                args,
                state,
            } => open(FrameKind::Reduce, with_state(*callable, *args, *state)),
            Node::Object { class, args, state } => {
                open(FrameKind::Object, with_state(*class, *args, *state))
            }
            Node::PendingArray { callable, args } => {
                open(FrameKind::Reduce, with_state(*callable, *args, None))
            }
            Node::PersistentId(p) => open(FrameKind::PersistentId, Children::Owned(vec![*p])),
            Node::Dtype(t) => Step::Leaf(Value::Dtype(*t)),
            Node::Array(a) => {
                self.charge(a.data.len() * 8 + a.shape.len() * 8, at)?;
                Step::Leaf(Value::Array(a.clone()))
            }
            Node::Tensor(t) => {
                let (dtype, bytes, base, _) = storage_data(ctx, t.storage, at)?;
                let n = crate::dtype::checked_numel(&t.shape).unwrap_or(0);
                self.charge(n.saturating_mul(8).saturating_add(t.shape.len() * 8), at)?;
                let data = gather(dtype, bytes, base + t.offset, &t.shape, &t.strides);
                Step::Leaf(Value::Tensor(Tensor {
                    dtype,
                    shape: t.shape.clone(),
                    data,
                    requires_grad: t.requires_grad,
                    is_parameter: t.is_parameter,
                }))
            }
            Node::Storage(_) => {
                let (dtype, bytes, base, len) = storage_data(ctx, id, at)?;
                self.charge(len.saturating_mul(8), at)?;
                Step::Leaf(Value::Storage(Storage {
                    dtype,
                    data: gather(dtype, bytes, base, &[len], &[1]),
                }))
            }
        })
    }
}

/// Data of a storage node: dtype, root bytes, element offset into them, element count.
fn storage_data<'a>(
    ctx: &Ctx<'a, '_>,
    id: Id,
    at: usize,
) -> Result<(Dtype, &'a [u8], usize, usize)> {
    let Node::Storage(s) = ctx.node(id) else {
        return Err(PickleError::invalid(at, "tensor without a storage"));
    };
    let root = match s.root {
        Some(r) => match ctx.node(r) {
            Node::Storage(r) => r,
            _ => return Err(PickleError::invalid(at, "storage view without a root")),
        },
        None => s,
    };
    let Some(data) = root.data else {
        return Err(PickleError::invalid(
            at,
            format!("torch storage {:?} has no data", truncate(root.key, 64)),
        ));
    };
    Ok((s.dtype, data, s.offset, s.len))
}

/// Python dict semantics for keys set more than once: first position, last value. Only keys
/// whose equality is obvious (str, int/bool, bytes, None) are compared.
fn dedup_keys(ctx: &Ctx<'_, '_>, pairs: &[(Id, Id)]) -> Vec<(Id, Id)> {
    #[derive(PartialEq, Eq, Hash)]
    enum K<'b> {
        S(&'b str),
        I(i64),
        B(&'b [u8]),
        N,
    }
    let mut out: Vec<(Id, Id)> = Vec::with_capacity(pairs.len());
    if pairs.len() < 2 {
        out.extend_from_slice(pairs);
        return out;
    }
    let mut seen: HashMap<K<'_>, usize> = HashMap::with_capacity(pairs.len());
    for &(k, v) in pairs {
        let key = match ctx.node(k) {
            Node::Str(s) => Some(K::S(s)),
            Node::Int(i) => Some(K::I(*i)),
            Node::Bool(b) => Some(K::I(i64::from(*b))),
            Node::Bytes(b) => Some(K::B(b)),
            Node::None => Some(K::N),
            _ => None,
        };
        match key {
            Some(key) => match seen.get(&key) {
                Some(&i) => out[i].1 = v,
                None => {
                    seen.insert(key, out.len());
                    out.push((k, v));
                }
            },
            None => out.push((k, v)),
        }
    }
    out
}

/// Decode one complete pickle from `data` (all of it) into a value.
pub(crate) fn load(data: &[u8], limits: Limits, allowed: &[(String, String)]) -> Result<Value> {
    if data.len() > limits.max_input_bytes {
        return Err(PickleError::InputTooLarge {
            len: data.len(),
            limit: limits.max_input_bytes,
        });
    }
    let mut ctx = Ctx::new(data, limits, allowed);
    let (id, end) = Machine::new(&mut ctx, data, 0, 0, Mode::Main).run()?;
    if end != data.len() {
        return Err(PickleError::invalid(
            end,
            format!("{} trailing bytes after STOP", data.len() - end),
        ));
    }
    Materializer::new(&ctx).value(id)
}
