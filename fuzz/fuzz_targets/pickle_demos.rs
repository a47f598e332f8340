//! hand_dapg's demonstration pickles (`<task>-v0_demos.pickle`): the pickle VM with numpy
//! arrays, then soil's import into a demo set for each task's dimensions.
#![no_main]
use libfuzzer_sys::fuzz_target;
use soil_actor::TaskId;

fuzz_target!(|bytes: &[u8]| {
    let _ = soil_pickle::hand_dapg::read_demos(bytes);
    for task in TaskId::ALL {
        let _ = soil_deploy::demos::import_pickle_bytes(bytes, "fuzz.pickle", "fuzz", task);
    }
});
