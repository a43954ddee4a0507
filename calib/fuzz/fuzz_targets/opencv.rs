//! Arbitrary text through the OpenCV FileStorage reader (YAML and JSON): no panic, and an
//! accepted camera is a valid one.
#![no_main]

use std::path::Path;

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    if let Ok(cam) = facesolve_calib::parse_opencv_str(&text, Path::new("fuzz.yml")) {
        assert_eq!(cam.intrinsics.len(), cam.lens.num_intrinsics());
        assert!(cam.intrinsics.iter().all(|v| v.is_finite()));
    }
});
