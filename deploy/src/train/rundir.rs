//! The run directory lives in soil-learner (the distributed learner writes the same files);
//! re-exported here for the serial trainer.
pub use soil_learner::rundir::*;
