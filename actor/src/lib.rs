//! The ADROIT tasks on MuJoCo and the rollout worker
