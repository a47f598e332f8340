//! soil's demonstration format (`*.demos`): magic, version, postcard body, validation, and the
//! task check of `soil train --demos`.
#![no_main]
use libfuzzer_sys::fuzz_target;
use soil_actor::TaskId;
use soil_protocol::demos::DemoSet;

fuzz_target!(|bytes: &[u8]| {
    if let Ok(set) = DemoSet::from_bytes(bytes, "fuzz.demos") {
        let _ = set.total_steps();
        let again = DemoSet::from_bytes(&set.to_bytes(), "again");
        assert!(
            again.is_ok(),
            "an accepted demo set does not read back: {again:?}"
        );
    }
    for task in TaskId::ALL {
        let _ = soil_deploy::demos::from_bytes(bytes, "fuzz.demos", "fuzz", task);
    }
});
