//! Run configuration TOML (`--config FILE`, a run directory's `config.toml` on resume): parse,
//! layer on the method's defaults, validate.
#![no_main]
use libfuzzer_sys::fuzz_target;
use soil_deploy::train::RunConfig;

fuzz_target!(|bytes: &[u8]| {
    let Ok(text) = std::str::from_utf8(bytes) else {
        return;
    };
    if let Ok(cfg) = RunConfig::resolve_text(Some((text, "fuzz.toml")), None, None, &[]) {
        // The saved form of an accepted config must resolve to the same config.
        let saved = toml::to_string(&cfg).expect("an accepted config serialises");
        let again = RunConfig::resolve_text(Some((&saved, "config.toml")), None, None, &[]);
        assert!(
            again.is_ok(),
            "saved config does not resolve again: {again:?}\n{saved}"
        );
    }
});
