//! A labels sample as the learner takes it out of shared memory: `LabelsHeader` bytes, then the
//! `[f64]` actions.
#![no_main]
use libfuzzer_sys::fuzz_target;
use soil_protocol::wire::{read_labels, LabelsHeader};

fuzz_target!(|bytes: &[u8]| {
    let Some((header, rest)) = soil_fuzz::split_header::<LabelsHeader>(bytes) else {
        return;
    };
    let _ = read_labels(&header, &soil_fuzz::f64s(rest));
});
