//! Experiment grid TOML (`soil experiment run FILE`): parse, validate, expand into runs.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|bytes: &[u8]| {
    let Ok(text) = std::str::from_utf8(bytes) else {
        return;
    };
    let _ = soil_deploy::experiment::grid::parse(text, std::path::Path::new("fuzz.toml"));
});
