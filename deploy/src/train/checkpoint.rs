//! The run checkpoint lives in soil-learner (the distributed learner writes the same format);
//! re-exported here for the serial trainer.
pub use soil_learner::checkpoint::*;
