//! A safe, bounded reader for the Python pickles hand_dapg ships.
//!
//! hand_dapg distributes its human demonstrations (`demonstrations/*_demos.pickle`, lists of
//! dicts of numpy arrays) and its trained policies (`policies/*.pickle`, pickled mjrl
//! `GaussianMLP` objects holding torch tensors in the legacy torch serialization) as Python
//! pickles. This crate reads them natively, without Python.
//!
//! # What is supported
//!
//! * The pickle VM opcodes of protocols 2 and 3 that such files use (plus FRAME, MEMOIZE,
//!   STACK_GLOBAL and SHORT_BINUNICODE of protocol 4): PROTO, FRAME, GLOBAL, STACK_GLOBAL,
//!   BINPUT, LONG_BINPUT, MEMOIZE, BINGET, LONG_BINGET, EMPTY_TUPLE, TUPLE, TUPLE1-3,
//!   EMPTY_LIST, APPEND, APPENDS, EMPTY_DICT, SETITEM, SETITEMS, MARK, BINUNICODE,
//!   SHORT_BINUNICODE, BINBYTES, SHORT_BINBYTES, BININT, BININT1, BININT2, LONG1, BINFLOAT,
//!   NEWTRUE, NEWFALSE, NONE, REDUCE, BUILD, NEWOBJ, BINPERSID, STOP. Any other opcode is
//!   refused with its name and byte offset.
//! * numpy arrays (`numpy.core.multiarray._reconstruct` + BUILD) of bool, int, uint and float
//!   elements of either byte order, C or Fortran order, decoded straight from the pickled bytes
//!   into `Vec<f64>` in C order; `numpy.dtype`; numpy scalars.
//! * `collections.OrderedDict` (as a dict).
//! * Legacy torch tensors embedded through `torch.storage._load_from_bytes` (module
//!   [`torch_legacy`]), with storage offset, size and stride applied.
//! * Other objects are recorded symbolically ([`Value::Object`], [`Value::Reduce`]): class,
//!   arguments and BUILD state.
//! * [`hand_dapg`] turns the trees into plain, validated structs: [`read_demos`] and
//!   [`read_policy`].
//!
//! # Why it is safe
//!
//! * **No code execution.** Python's unpickler imports and calls whatever a file names; this
//!   reader never calls anything. Globals are just names, calls are data.
//! * **Allow-list.** A GLOBAL outside the list (see [`globals`]) is an error naming it
//!   (`global not allowed: os.system`), so unexpected files fail early and clearly.
//! * **Limits.** Input size, total allocation, MARK and output nesting depth (which also stops
//!   cycles), stack and memo size, array elements and object counts are bounded by [`Limits`].
//!   Every length read from the stream is checked against the remaining input before use;
//!   strings, bytes and array payloads are borrowed from the input, not copied, until the
//!   result is built. Values shared through the memo are shared while decoding (O(1) per
//!   BINGET) and copied into the result only under the node and allocation limits, so memo
//!   amplification fails instead of exhausting memory.
//! * **No panics, no `unsafe`.** Garbage, truncated or hostile input yields a [`PickleError`]
//!   with the byte offset and a message.

mod dtype;
mod error;
pub mod globals;
pub mod hand_dapg;
mod limits;
mod numpy;
pub mod torch_legacy;
mod value;
mod vm;

pub use dtype::{Dtype, ScalarKind};
pub use error::PickleError;
pub use hand_dapg::{
    read_demos, read_policy, Array2, DemoEpisode, HandDapgError, Layer, PolicyWeights,
};
pub use limits::Limits;
pub use value::{NdArray, Storage, Tensor, Value};

/// A configured reader: limits and allow-list.
#[derive(Debug, Clone)]
pub struct Unpickler {
    limits: Limits,
    allowed: Vec<(String, String)>,
}

impl Default for Unpickler {
    fn default() -> Self {
        Self::new()
    }
}

impl Unpickler {
    /// Default limits and the default allow-list ([`globals::default_allow_list`]).
    pub fn new() -> Self {
        Unpickler {
            limits: Limits::default(),
            allowed: globals::default_allow_list(),
        }
    }

    pub fn with_limits(mut self, limits: Limits) -> Self {
        self.limits = limits;
        self
    }

    /// Replace the allow-list.
    pub fn with_allowed_globals<M: Into<String>, N: Into<String>>(
        mut self,
        list: impl IntoIterator<Item = (M, N)>,
    ) -> Self {
        self.allowed = list
            .into_iter()
            .map(|(m, n)| (m.into(), n.into()))
            .collect();
        self
    }

    /// Add one global to the allow-list. It is still never executed: calls of it are recorded
    /// as [`Value::Reduce`] / [`Value::Object`].
    pub fn allow_global(mut self, module: impl Into<String>, name: impl Into<String>) -> Self {
        self.allowed.push((module.into(), name.into()));
        self
    }

    pub fn limits(&self) -> &Limits {
        &self.limits
    }

    /// Decode `bytes`, which must hold exactly one pickle (trailing bytes are an error).
    pub fn load(&self, bytes: &[u8]) -> Result<Value, PickleError> {
        vm::load(bytes, self.limits, &self.allowed)
    }
}

/// Decode one pickle with the default limits and allow-list.
pub fn loads(bytes: &[u8]) -> Result<Value, PickleError> {
    Unpickler::new().load(bytes)
}
