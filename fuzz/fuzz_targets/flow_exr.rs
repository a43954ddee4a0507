//! Arbitrary bytes as a flow EXR (channels u and v): no panic, no allocation beyond what the
//! file can hold.
#![no_main]

use facesolve::networks::flow::FlowField;
use facesolve_fuzz::scratch;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let path = scratch("flow.exr", data);
    if let Ok(f) = FlowField::read_exr(&path) {
        assert_eq!(f.data.len(), f.width * f.height);
    }
});
