//! A directory rig from arbitrary bytes: the input's NUL-separated parts become rig.toml,
//! neutral.obj, shape.obj and jaw_weights.txt (the seeds name those files). No panic, and an
//! accepted rig is a valid one.
#![no_main]

use facesolve::rig::Rig;
use facesolve_fuzz::{parts, scratch};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let p = parts(data, 4);
    let toml = scratch("rig.toml", p[0]);
    scratch("neutral.obj", p[1]);
    scratch("shape.obj", p[2]);
    scratch("jaw_weights.txt", p[3]);
    if let Ok(rig) = Rig::load(toml.to_str().unwrap()) {
        assert!(rig.num_vertices() > 0);
    }
});
