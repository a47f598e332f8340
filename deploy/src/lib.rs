//! The soil command line and the local cluster launcher
