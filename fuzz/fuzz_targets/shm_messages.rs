//! The postcard message samples: actors' requests (`ActorMsg`), the learner's work (`Assign`)
//! and control (`Control`), the metrics lines (`String`). The first byte picks the type, the
//! rest is the payload as a subscriber receives it.
#![no_main]
use libfuzzer_sys::fuzz_target;
use soil_protocol::wire::{decode_message, ActorMsg, Assign, Control};

fuzz_target!(|bytes: &[u8]| {
    let Some((&kind, payload)) = bytes.split_first() else {
        return;
    };
    match kind % 4 {
        0 => drop(decode_message::<ActorMsg>(payload)),
        1 => drop(decode_message::<Assign>(payload)),
        2 => drop(decode_message::<Control>(payload)),
        _ => drop(decode_message::<String>(payload)),
    }
});
