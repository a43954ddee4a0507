//! Arbitrary bytes as a .glb rig (binary glTF, or JSON glTF with embedded buffers): no panic,
//! no runaway allocation, and an accepted rig has vertices.
#![no_main]

use facesolve::rig::Rig;
use facesolve_fuzz::scratch;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let path = scratch("fuzz.glb", data);
    if let Ok(rig) = Rig::load(path.to_str().unwrap()) {
        assert!(rig.num_vertices() > 0);
    }
});
