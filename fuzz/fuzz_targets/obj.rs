//! Arbitrary text through the OBJ parser: no panic, and an accepted mesh's faces index its
//! vertices.
#![no_main]

use facesolve::rig::obj;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    if let Ok(m) = obj::parse(&text) {
        let n = m.positions.len();
        assert!(m.triangles.iter().flatten().all(|&v| (v as usize) < n));
    }
});
