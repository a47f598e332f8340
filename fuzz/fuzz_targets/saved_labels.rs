//! Saved demo labels (`labels/<k>.lab`, `inverse.save_labels_every`), as `soil diagnose
//! consistency` reads them: header, row count against the bytes, finite values.
#![no_main]
use libfuzzer_sys::fuzz_target;
use soil_inverse::labels_log;

fuzz_target!(|bytes: &[u8]| {
    if let Ok(s) = labels_log::from_bytes(bytes, "fuzz.lab") {
        // An accepted file is exactly what the writer makes of its contents.
        let again = labels_log::to_bytes(s.k, s.act_dim, &s.actions).expect("whole rows");
        assert_eq!(again, bytes, "saved labels do not round-trip");
    }
});
