//! The one contract between soil's processes, and between runs: what a unit of work is
//! ([`WorkItem`]), what comes back ([`Trajectory`]), how seeds are derived ([`seeds`]), the
//! simulator state a demonstration starts from ([`EnvState`]) and the demonstration file format
//! ([`demos`]).

pub mod demos;
pub mod seeds;
mod state;
mod trajectory;

pub use state::{EnvState, StateError};
pub use trajectory::{Mode, Trajectory, WorkItem};
