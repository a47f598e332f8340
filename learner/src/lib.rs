//! The SOIL/DAPG/NPG/PPO learner
