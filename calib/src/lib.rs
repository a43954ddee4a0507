//! Camera calibration for facesolve: mrcal's lens models with analytic Jacobians, rigid
//! extrinsics in mrcal's `rt_cam_ref` convention, and readers/writers for mrcal `.cameramodel`
//! and OpenCV `FileStorage` camera files.
//!
//! Every convention (frames, units, pixel centre, rotation parametrisation) is stated once in
//! `docs/conventions.md`; the code names the convention it follows.
//!
//! Not for: images (plates and undistortion are `facesolve-cameras`), a shoot's set of cameras,
//! or calibrating cameras from target images (mrcal does that; this crate reads its results).

pub mod camera;
pub mod error;
pub mod extrinsics;
pub mod io;
pub mod lens;

pub use camera::{CameraModel, PinholeCamera};
pub use error::CalibError;
pub use extrinsics::RigidTransform;
pub use io::cameramodel::to_string as cameramodel_to_string;
pub use io::{
    CameraFileFormat, decode_text, parse_camera_str, parse_cameramodel_str, parse_opencv_str,
    read_camera_file, read_text, write_cameramodel,
};
pub use lens::{LensModel, Projection, SparseProjection, SplineConfig, SplineGradient};
