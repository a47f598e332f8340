//! `soil experiment`: one TOML file describes a grid (tasks × methods × variants × seeds,
//! with common overrides); `run` executes its unfinished runs on this machine, one or several
//! side by side, each in its own run directory `<out>/<name>/<task>-<method>[-<variant>]-s<seed>/`;
//! `status` shows what is done, running, partial and left, with an estimate. Re-running the
//! same command resumes: the run directories (metrics rows and checkpoints) are the truth;
//! `<out>/<name>/grid.json` only records times and errors. `figures` draws the grid's
//! `[[figures]]` into `<out>/<name>/figures/`.

pub mod figures;
pub mod grid;
pub mod probe;
pub mod reuse;
pub mod runner;
pub mod state;
pub mod status;

pub use figures::figures;
pub use grid::{load, Backend, Figure, Grid, PlannedRun};
pub use probe::RunState;
pub use runner::{run_grid, Report, RunOptions};
pub use status::{status, status_table, RunStatus, Status};
