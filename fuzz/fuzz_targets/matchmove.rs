//! Arbitrary text through the matchmove.json reader: no panic, and an accepted track writes out
//! and reads back to the same frames bit for bit.
#![no_main]

use std::path::Path;

use facesolve::report::track;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    if let Ok(t) = track::parse_json(&text, Path::new("matchmove.json")) {
        let again = track::parse_json(&track::json_text(&t), Path::new("again.json"))
            .expect("an accepted track must read back");
        assert_eq!(again.frames, t.frames);
    }
});
