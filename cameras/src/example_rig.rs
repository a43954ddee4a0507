//! The example stereo witness rig of `cameras/examples/stereo-witness/` (two OPENCV8 cameras,
//! 720x540, 0.3 m apart, converging at about 1 m; written by its `generate.py` with mrcal),
//! embedded so `facesolve demo` runs from any directory.

/// File name and mrcal `.cameramodel` text of each camera; cam0 is the reference camera.
pub const STEREO_WITNESS: [(&str, &str); 2] = [
    (
        "cam0.cameramodel",
        include_str!("../examples/stereo-witness/cam0.cameramodel"),
    ),
    (
        "cam1.cameramodel",
        include_str!("../examples/stereo-witness/cam1.cameramodel"),
    ),
];
