//! The one contract between soil's processes, and between runs: what a unit of work is
//! ([`WorkItem`]), what comes back ([`Trajectory`]), how seeds are derived ([`seeds`]), the
//! simulator state a demonstration starts from ([`EnvState`]) and the demonstration file format
//! ([`demos`]), and the shared-memory wire between processes ([`wire`]).

pub mod demos;
pub mod seeds;
mod state;
mod trajectory;
pub mod wire;

pub use state::{EnvState, StateError};
pub use trajectory::{Mode, Trajectory, WorkItem};
