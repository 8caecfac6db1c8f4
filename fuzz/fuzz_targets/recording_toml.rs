//! The `recording.toml` index parser on arbitrary text. Every file it names is taken to exist,
//! so the fuzzer gets past the existence checks to the rest of the validation.
#![no_main]

use libfuzzer_sys::fuzz_target;
use pinhole::recording::Recording;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let Ok(rec) = Recording::parse_index(text, Path::new("/rec/recording.toml")) else {
        return;
    };
    assert!(!rec.frames.is_empty(), "an accepted recording has frames");
    for w in rec.frames.windows(2) {
        assert!(w[0].timestamp_ns < w[1].timestamp_ns, "timestamps increase");
    }
});
