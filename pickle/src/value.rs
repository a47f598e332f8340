//! The decoded object tree.

use crate::dtype::Dtype;

/// A numpy array, decoded to f64 in C (row-major) order.
#[derive(Debug, Clone, PartialEq)]
pub struct NdArray {
    /// The element type stored in the pickle (data is converted to f64; 64-bit integers above
    /// 2^53 are rounded).
    pub dtype: Dtype,
    pub shape: Vec<usize>,
    pub data: Vec<f64>,
}

/// A torch tensor with its storage offset, sizes and strides applied: contiguous, C order.
#[derive(Debug, Clone, PartialEq)]
pub struct Tensor {
    /// Element type of the storage it was read from (e.g. `<f4` for `torch.FloatStorage`).
    pub dtype: Dtype,
    pub shape: Vec<usize>,
    pub data: Vec<f64>,
    pub requires_grad: bool,
    /// Rebuilt through `torch._utils._rebuild_parameter` (an `nn.Parameter`).
    pub is_parameter: bool,
}

/// A bare torch storage (one not wrapped in a tensor).
#[derive(Debug, Clone, PartialEq)]
pub struct Storage {
    pub dtype: Dtype,
    pub data: Vec<f64>,
}

/// One decoded pickle object. Nothing here was executed: calls of classes and functions the
/// reader does not model natively are recorded as [`Value::Reduce`] / [`Value::Object`].
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    None,
    Bool(bool),
    Int(i64),
    /// An integer too large for i64 (e.g. torch's magic number): little-endian two's
    /// complement bytes as pickled by LONG1.
    BigInt(Vec<u8>),
    Float(f64),
    Str(String),
    Bytes(Vec<u8>),
    List(Vec<Value>),
    Tuple(Vec<Value>),
    /// Insertion-ordered; a key set twice keeps its first position and its last value, as in
    /// Python. Keys may be any hashable value.
    Dict(Vec<(Value, Value)>),
    /// A reference to a module-level name (only names on the allow-list are accepted).
    Global {
        module: String,
        name: String,
    },
    /// `callable(*args)` recorded symbolically (REDUCE), with the state a later BUILD gave it.
    Reduce {
        callable: Box<Value>,
        args: Box<Value>,
        state: Option<Box<Value>>,
    },
    /// `class.__new__(class, *args)` recorded symbolically (NEWOBJ), with its BUILD state
    /// (for ordinary Python objects, the `__dict__`).
    Object {
        class: Box<Value>,
        args: Box<Value>,
        state: Option<Box<Value>>,
    },
    /// A persistent id (BINPERSID) outside a torch stream, kept symbolic.
    PersistentId(Box<Value>),
    /// A `numpy.dtype`.
    Dtype(Dtype),
    /// A numpy array (`numpy.core.multiarray._reconstruct` + BUILD).
    Array(NdArray),
    /// A torch tensor or parameter.
    Tensor(Tensor),
    /// A torch storage.
    Storage(Storage),
}

impl Value {
    /// A short name of the value's kind, for error messages.
    pub fn kind(&self) -> &'static str {
        match self {
            Value::None => "None",
            Value::Bool(_) => "bool",
            Value::Int(_) | Value::BigInt(_) => "int",
            Value::Float(_) => "float",
            Value::Str(_) => "str",
            Value::Bytes(_) => "bytes",
            Value::List(_) => "list",
            Value::Tuple(_) => "tuple",
            Value::Dict(_) => "dict",
            Value::Global { .. } => "global",
            Value::Reduce { .. } => "call result",
            Value::Object { .. } => "object",
            Value::PersistentId(_) => "persistent id",
            Value::Dtype(_) => "numpy dtype",
            Value::Array(_) => "numpy array",
            Value::Tensor(_) => "torch tensor",
            Value::Storage(_) => "torch storage",
        }
    }

    /// Like [`Value::kind`], but names the class of objects and calls ("object of
    /// torch.nn.modules.linear.Linear"), and the shape of arrays.
    pub fn describe(&self) -> String {
        match self {
            Value::Object { class, .. }
            | Value::Reduce {
                callable: class, ..
            } => match class.as_global() {
                Some((m, n)) => format!("{} of {m}.{n}", self.kind()),
                None => self.kind().to_string(),
            },
            Value::Global { module, name } => format!("global {module}.{name}"),
            Value::Array(a) => format!("numpy array {} of shape {:?}", a.dtype, a.shape),
            Value::Tensor(t) => format!("torch tensor {} of shape {:?}", t.dtype, t.shape),
            other => other.kind().to_string(),
        }
    }

    pub fn as_str(&self) -> Option<&str> {
        match self {
            Value::Str(s) => Some(s),
            _ => None,
        }
    }

    /// Integers (and bools, which are ints in Python).
    pub fn as_i64(&self) -> Option<i64> {
        match self {
            Value::Int(i) => Some(*i),
            Value::Bool(b) => Some(i64::from(*b)),
            _ => None,
        }
    }

    /// Floats and integers.
    pub fn as_f64(&self) -> Option<f64> {
        match self {
            Value::Float(f) => Some(*f),
            Value::Int(i) => Some(*i as f64),
            Value::Bool(b) => Some(f64::from(u8::from(*b))),
            _ => None,
        }
    }

    pub fn as_bool(&self) -> Option<bool> {
        match self {
            Value::Bool(b) => Some(*b),
            _ => None,
        }
    }

    /// Items of a list or tuple.
    pub fn as_seq(&self) -> Option<&[Value]> {
        match self {
            Value::List(v) | Value::Tuple(v) => Some(v),
            _ => None,
        }
    }

    pub fn as_dict(&self) -> Option<&[(Value, Value)]> {
        match self {
            Value::Dict(d) => Some(d),
            _ => None,
        }
    }

    /// `(module, name)` of a global.
    pub fn as_global(&self) -> Option<(&str, &str)> {
        match self {
            Value::Global { module, name } => Some((module, name)),
            _ => None,
        }
    }

    pub fn as_array(&self) -> Option<&NdArray> {
        match self {
            Value::Array(a) => Some(a),
            _ => None,
        }
    }

    pub fn as_tensor(&self) -> Option<&Tensor> {
        match self {
            Value::Tensor(t) => Some(t),
            _ => None,
        }
    }

    /// Shape and data of an array or tensor.
    pub fn as_numeric(&self) -> Option<(&[usize], &[f64])> {
        match self {
            Value::Array(a) => Some((&a.shape, &a.data)),
            Value::Tensor(t) => Some((&t.shape, &t.data)),
            _ => None,
        }
    }

    /// The value stored under a string key of a dict.
    pub fn get(&self, key: &str) -> Option<&Value> {
        self.as_dict()?
            .iter()
            .rev()
            .find(|(k, _)| k.as_str() == Some(key))
            .map(|(_, v)| v)
    }

    /// The class (NEWOBJ) or callable (REDUCE) of a symbolic object, if it is a global.
    pub fn class_name(&self) -> Option<(&str, &str)> {
        match self {
            Value::Object { class, .. }
            | Value::Reduce {
                callable: class, ..
            } => class.as_global(),
            _ => None,
        }
    }

    /// The BUILD state of a symbolic object.
    pub fn state(&self) -> Option<&Value> {
        match self {
            Value::Object { state, .. } | Value::Reduce { state, .. } => state.as_deref(),
            _ => None,
        }
    }

    /// An attribute of a symbolic object whose state is its `__dict__`.
    pub fn attr(&self, name: &str) -> Option<&Value> {
        self.state()?.get(name)
    }
}
