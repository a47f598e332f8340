//! The one contract between soil's processes: work items, trajectories, demo files and services
