//! A calibrated camera: lens model, intrinsics, extrinsics and imager size, as in an mrcal
//! `.cameramodel`. `PinholeCamera` is the undistorted camera the renderer projects through.

use nalgebra::{Matrix2x3, Vector2, Vector3};

use std::path::Path;

use crate::lens::{Projection, SparseProjection};
use crate::{CalibError, LensModel, RigidTransform};

#[derive(Clone, Debug, PartialEq)]
pub struct CameraModel {
    pub lens: LensModel,
    /// `[fx, fy, cx, cy, distortion...]`, mrcal's layout for `lens`.
    pub intrinsics: Vec<f64>,
    /// Reference frame to camera frame: `x_cam = R x_ref + t`.
    pub rt_cam_ref: RigidTransform,
    /// `(width, height)` in pixels.
    pub imager_size: (u32, u32),
    /// Optional polygon, in pixels, where the intrinsics are trusted.
    pub valid_intrinsics_region: Option<Vec<[f64; 2]>>,
    /// Index of this camera in the calibration that produced it.
    pub icam_intrinsics: Option<i64>,
    /// mrcal's optimisation inputs, kept opaque so a round trip preserves them.
    pub optimization_inputs: Option<Vec<u8>>,
}

impl CameraModel {
    pub fn new(
        lens: LensModel,
        intrinsics: Vec<f64>,
        rt_cam_ref: RigidTransform,
        imager_size: (u32, u32),
    ) -> Result<Self, CalibError> {
        if intrinsics.len() != lens.num_intrinsics() {
            return Err(CalibError::IntrinsicsCount {
                model: lens.name(),
                expected: lens.num_intrinsics(),
                got: intrinsics.len(),
            });
        }
        if let Some(bad) = intrinsics.iter().find(|v| !v.is_finite()) {
            return Err(CalibError::Invalid(format!(
                "intrinsic {bad} is not finite"
            )));
        }
        if imager_size.0 == 0 || imager_size.1 == 0 {
            return Err(CalibError::Invalid("imager size must be positive".into()));
        }
        Ok(Self {
            lens,
            intrinsics,
            rt_cam_ref,
            imager_size,
            valid_intrinsics_region: None,
            icam_intrinsics: None,
            optimization_inputs: None,
        })
    }

    /// Camera-frame point to pixel.
    pub fn project(&self, p_cam: &Vector3<f64>) -> Vector2<f64> {
        self.lens.project(&self.intrinsics, p_cam).q
    }

    pub fn project_with_jacobians(&self, p_cam: &Vector3<f64>) -> Projection {
        self.lens.project(&self.intrinsics, p_cam)
    }

    /// Projection with the intrinsics gradient kept sparse (what a solver wants for the
    /// splined model); see `lens::SparseProjection`.
    pub fn project_sparse(&self, p_cam: &Vector3<f64>) -> SparseProjection {
        self.lens.project_sparse(&self.intrinsics, p_cam)
    }

    /// Reads an mrcal `.cameramodel` or an OpenCV FileStorage YAML/JSON camera file
    /// (`crate::read_camera_file`).
    pub fn read(path: &Path) -> Result<Self, CalibError> {
        crate::io::read_camera_file(path)
    }

    /// Writes an mrcal `.cameramodel` at full precision (`crate::write_cameramodel`).
    pub fn write(&self, path: &Path) -> Result<(), CalibError> {
        crate::io::write_cameramodel(path, self)
    }

    /// Reference-frame point to pixel.
    pub fn project_reference(&self, p_ref: &Vector3<f64>) -> Vector2<f64> {
        self.project(&self.rt_cam_ref.apply(p_ref))
    }

    /// Pixel to unit observation vector in the camera frame; NaNs where the lens model cannot be
    /// inverted (docs/conventions.md, "Lens models", unprojection).
    pub fn unproject(&self, q: &Vector2<f64>) -> Vector3<f64> {
        self.lens.unproject(&self.intrinsics, q)
    }

    pub fn focal_lengths(&self) -> (f64, f64) {
        (self.intrinsics[0], self.intrinsics[1])
    }

    pub fn principal_point(&self) -> (f64, f64) {
        (self.intrinsics[2], self.intrinsics[3])
    }
}

/// An ideal pinhole camera without distortion: what plates are undistorted to and what the
/// renderer projects through. Pixel convention as in docs/conventions.md: integer coordinates
/// are pixel centres.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PinholeCamera {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub width: u32,
    pub height: u32,
    pub rt_cam_ref: RigidTransform,
}

impl PinholeCamera {
    /// Square pixels of focal length `focal` px, the principal point at the image centre
    /// (`(w - 1) / 2`, pixel centres at integers), placed by `rt_cam_ref`.
    pub fn centred(width: u32, height: u32, focal: f64, rt_cam_ref: RigidTransform) -> Self {
        Self {
            fx: focal,
            fy: focal,
            cx: 0.5 * (width as f64 - 1.0),
            cy: 0.5 * (height as f64 - 1.0),
            width,
            height,
            rt_cam_ref,
        }
    }

    /// The camera `facesolve render` and the renderer benchmark use when none is given:
    /// 720x540, f = 1000 px, centred, at the reference frame's origin looking along +z.
    pub fn preview() -> Self {
        Self::centred(720, 540, 1000.0, RigidTransform::identity())
    }

    pub fn project(&self, p_cam: &Vector3<f64>) -> Vector2<f64> {
        Vector2::new(
            self.fx * p_cam.x / p_cam.z + self.cx,
            self.fy * p_cam.y / p_cam.z + self.cy,
        )
    }

    /// d pixel / d camera-frame point.
    pub fn project_jacobian(&self, p_cam: &Vector3<f64>) -> Matrix2x3<f64> {
        let iz = 1.0 / p_cam.z;
        Matrix2x3::new(
            self.fx * iz,
            0.0,
            -self.fx * p_cam.x * iz * iz,
            0.0,
            self.fy * iz,
            -self.fy * p_cam.y * iz * iz,
        )
    }

    pub fn unproject(&self, q: &Vector2<f64>) -> Vector3<f64> {
        Vector3::new((q.x - self.cx) / self.fx, (q.y - self.cy) / self.fy, 1.0).normalize()
    }

    pub fn to_camera_model(&self) -> CameraModel {
        CameraModel {
            lens: LensModel::Pinhole,
            intrinsics: vec![self.fx, self.fy, self.cx, self.cy],
            rt_cam_ref: self.rt_cam_ref,
            imager_size: (self.width, self.height),
            valid_intrinsics_region: None,
            icam_intrinsics: None,
            optimization_inputs: None,
        }
    }
}
