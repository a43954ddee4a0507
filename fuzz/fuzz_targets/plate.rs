//! Arbitrary bytes through the plate reader, as .exr and as a PNG/TIFF/JPEG (decoded by
//! content): no panic, no allocation beyond what the file can hold, and an accepted plate has
//! as many samples as its size says.
#![no_main]

use facesolve::cameras::Plate;
use facesolve_fuzz::scratch;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    // The first byte picks the extension, so one corpus exercises every decoder.
    let Some((&pick, rest)) = data.split_first() else {
        return;
    };
    let name = if pick % 2 == 0 {
        "plate.exr"
    } else {
        "plate.img"
    };
    let path = scratch(name, rest);
    if let Ok(p) = Plate::read(&path) {
        let lin = p.to_linear_f32();
        assert_eq!(
            lin.data.len(),
            p.width as usize * p.height as usize * p.channels as usize
        );
    }
});
