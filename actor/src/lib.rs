//! The actor's side of soil: the four ADROIT tasks on MuJoCo 2.2.2 with the v0 (DAPG)
//! semantics of `../shared/spec/adroit-tasks.md`, and the rollout that turns a work item and a
//! policy into a trajectory.

pub mod assets;
pub mod env;
pub mod rollout;
pub mod rotation;
pub mod runner;
pub mod tasks;
pub mod variant;
pub mod worker;

pub use env::{Env, EnvError, EnvSpec, Step};
pub use tasks::TaskId;
pub use variant::EnvVariant;
