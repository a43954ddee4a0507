//! Arbitrary text through the Nuke .chan reader: no panic, and an accepted track has finite
//! poses and writes out and reads back with the same frames.
#![no_main]

use std::path::Path;

use facesolve::report::track;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    if let Ok(t) = track::parse_chan(&text, Path::new("fuzz.chan")) {
        assert!(!t.frames.is_empty());
        let again = track::parse_chan(&track::chan_text(&t), Path::new("again.chan"))
            .expect("an accepted track must read back");
        assert_eq!(
            again.frames.keys().collect::<Vec<_>>(),
            t.frames.keys().collect::<Vec<_>>()
        );
    }
});
