//! Bindings to Debian's MuJoCo 2.2.2 (`libmujoco-dev`).
//!
//! [`ffi`] is the raw C API, generated once by `regen-bindings.sh` and checked in (no libclang at
//! build time). The safe layer is small on purpose: what the ADROIT tasks need, no more.
//!
//! - [`Model`]: load from a path or from an XML string (through MuJoCo's virtual file system),
//!   name → id lookups that fail loudly, and the fields the tasks read or randomize.
//! - [`Sim`]: a model with its data; `step`, `forward`, `reset`, views of qpos, qvel, ctrl, xpos,
//!   xquat, site_xpos, sensordata. Every step reports MuJoCo's warnings ([`Warnings`]), because
//!   MuJoCo answers a diverging simulation (BADQACC) by silently resetting the data.
//!
//! Both free their C memory on drop and are `Send`.

pub mod ffi;
mod model;
pub mod render;
mod sim;

pub use model::{Model, ObjKind};
pub use sim::{Sim, Warnings};

use std::sync::Once;

/// Errors of the safe layer. MuJoCo's own text is kept verbatim.
#[derive(Debug, thiserror::Error)]
pub enum MjError {
    #[error("MuJoCo could not load {path}: {message}")]
    Load { path: String, message: String },
    #[error("{kind} '{name}' not found in model {model}")]
    UnknownName {
        kind: ObjKind,
        name: String,
        model: String,
    },
    #[error("libmujoco reports version {found}, but soil is built for MuJoCo 2.2.2 (apt install libmujoco-dev)")]
    Version { found: i32 },
    #[error("{0}")]
    Invalid(String),
}

/// The linked library's version as MuJoCo encodes it (222 for 2.2.2).
pub fn version() -> i32 {
    // SAFETY: no arguments, no state.
    unsafe { ffi::mj_version() }
}

/// Installs error/warning handlers once. MuJoCo's default error handler calls `exit(1)` with
/// nothing but its own text; ours says who is speaking first. Warnings go to `tracing`.
pub(crate) fn init() -> Result<(), MjError> {
    static HANDLERS: Once = Once::new();
    HANDLERS.call_once(|| unsafe {
        ffi::mju_user_error = Some(on_error);
        ffi::mju_user_warning = Some(on_warning);
    });
    match version() {
        222 => Ok(()),
        found => Err(MjError::Version { found }),
    }
}

unsafe extern "C" fn on_error(msg: *const std::os::raw::c_char) {
    let text = unsafe { std::ffi::CStr::from_ptr(msg) }.to_string_lossy();
    eprintln!("fatal MuJoCo error: {text}");
    std::process::abort();
}

unsafe extern "C" fn on_warning(msg: *const std::os::raw::c_char) {
    let text = unsafe { std::ffi::CStr::from_ptr(msg) }.to_string_lossy();
    tracing::warn!(target: "mujoco", "{text}");
}
