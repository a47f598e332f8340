//! A safe, bounded reader for the Python pickles hand_dapg ships.
