//! Arbitrary text through the `.cameramodel` parser and the format dispatcher: no panic, and
//! whatever is accepted writes out and reads back to the same camera.
#![no_main]

use std::path::Path;

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    let path = Path::new("fuzz.cameramodel");
    if let Ok(cam) = facesolve_calib::parse_cameramodel_str(&text, path) {
        let written = facesolve_calib::io::cameramodel::to_string(&cam);
        let again = facesolve_calib::parse_cameramodel_str(&written, path)
            .expect("an accepted camera must read back");
        assert_eq!(again.intrinsics, cam.intrinsics);
        assert_eq!(again.lens, cam.lens);
        assert_eq!(again.optimization_inputs, cam.optimization_inputs);
    }
    let _ = facesolve_calib::parse_camera_str(&text, path);
});
