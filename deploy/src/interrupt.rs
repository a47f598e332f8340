//! A run stopped by SIGINT or SIGTERM: an error of its own, so that `soil` exits with the
//! shell's code for the signal (128 + signal: 130, 143) and scripts can tell a finished run
//! from an interrupted one.

use std::fmt;

/// The run was stopped by `signal` and can be continued (the message says how).
#[derive(Debug)]
pub struct Interrupted {
    /// SIGINT or SIGTERM.
    pub signal: libc::c_int,
    /// What was stopped and how to continue it.
    pub message: String,
}

impl Interrupted {
    /// The process exit code: 128 + signal.
    pub fn exit_code(&self) -> u8 {
        (128 + self.signal).clamp(0, 255) as u8
    }
}

impl fmt::Display for Interrupted {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.message)
    }
}

impl std::error::Error for Interrupted {}

/// The exit code for an error chain: 128 + signal for an [`Interrupted`] one, else 1.
pub fn exit_code(e: &anyhow::Error) -> u8 {
    e.chain()
        .find_map(|c| c.downcast_ref::<Interrupted>())
        .map_or(1, Interrupted::exit_code)
}
