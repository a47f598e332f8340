//! The inverse dynamics model, its replay buffer and trainer
