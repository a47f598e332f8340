//! Dense networks, Adam and the Gaussian MLP policy (algorithms spec §1), in f64.
