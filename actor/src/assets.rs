//! Where the ADROIT XML assets are: `$SOIL_ASSETS`, else `assets/adroit_hand` of this checkout
//! (filled by `assets/fetch.sh`).

use std::path::PathBuf;

pub const ENV_VAR: &str = "SOIL_ASSETS";

/// The assets directory to use when none is given explicitly.
pub fn default_dir() -> PathBuf {
    match std::env::var_os(ENV_VAR) {
        Some(dir) => PathBuf::from(dir),
        None => PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../assets/adroit_hand"),
    }
}

/// The hint every "assets missing" error ends with.
pub fn missing_hint() -> String {
    format!("fetch them with `bash assets/fetch.sh` (or point {ENV_VAR} at a folder holding adroit_*.xml)")
}
