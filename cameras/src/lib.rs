//! A shoot's cameras and their plates: reading and writing plates with their bit depth, and
//! undistorting them to the pinhole cameras the renderer uses (docs/conventions.md,
//! "Undistortion"), plus the calibration checks behind `facesolve calib` (field of view,
//! distortion maps, projection differences, stereo rectification).
//!
//! Not for: lens models and camera files (`facesolve-calib`), rendering, or anything that needs
//! the rig or the networks; the solver reads its shoots through here, so it stays below them.

pub mod camera_set;
pub mod example_rig;
pub mod plate;
pub mod shoot;
pub mod undistort;
pub mod validate;

pub use camera_set::{CameraSet, CameraSetError, PlatePattern, PlateSequence, ShootCamera};
pub use plate::{
    ColorEncoding, LinearImage, Plate, PlateData, PlateError, SampleType, check_declared_size,
    check_exr_size,
};
pub use shoot::{Shoot, ShootError, ShootManifest};
pub use undistort::{FovPolicy, Interpolation, UndistortError, Undistorter};
