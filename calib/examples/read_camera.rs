//! Reads camera files and prints a one-line summary or the error, e.g.
//! `cargo run -p facesolve-calib --example read_camera -- calib/fixtures/*.cameramodel`.

use std::path::Path;

fn main() {
    let mut failed = false;
    for arg in std::env::args().skip(1) {
        match facesolve_calib::read_camera_file(Path::new(&arg)) {
            Ok(cam) => println!(
                "{arg}: {} {}x{} f=({}, {})",
                cam.lens.name(),
                cam.imager_size.0,
                cam.imager_size.1,
                cam.intrinsics[0],
                cam.intrinsics[1]
            ),
            Err(e) => {
                failed = true;
                println!("error: {e}");
            }
        }
    }
    if failed {
        std::process::exit(1);
    }
}
