//! One camera of a solve: the shoot's camera, its undistortion maps and the undistorted pinhole
//! the renderer, the observations and the landmark blocks all use. Plate pixels in the solve
//! are this pinhole's pixels (docs/conventions.md, "Pixels").

use std::path::PathBuf;

use facesolve_calib::PinholeCamera;
use facesolve_cameras::{
    CameraSet, FovPolicy, LinearImage, ShootCamera, Undistorter, undistort::undistorted_pinhole,
};

use super::PipelineError;

/// A shoot camera ready for solving.
pub struct SolveCamera {
    pub shoot: ShootCamera,
    pub undistorter: Undistorter,
    /// The undistorted camera (square pixels, same camera frame as the lens model).
    pub pinhole: PinholeCamera,
}

impl SolveCamera {
    /// Builds the undistortion once. A rolled face crop is only a pinhole camera with square
    /// pixels, so unequal focal lengths are replaced by their geometric mean.
    pub fn new(shoot: &ShootCamera) -> Result<Self, PipelineError> {
        let err = |message: String| PipelineError::Camera {
            camera: shoot.name.clone(),
            message,
        };
        let mut pinhole = undistorted_pinhole(&shoot.model, FovPolicy::KeepFocal, None)
            .map_err(|e| err(e.to_string()))?;
        let f = (pinhole.fx * pinhole.fy).sqrt();
        pinhole.fx = f;
        pinhole.fy = f;
        let undistorter =
            Undistorter::with_target(&shoot.model, pinhole).map_err(|e| err(e.to_string()))?;
        Ok(Self {
            shoot: shoot.clone(),
            undistorter,
            pinhole,
        })
    }

    pub fn name(&self) -> &str {
        &self.shoot.name
    }

    /// The plate file of `frame`.
    pub fn plate_path(&self, set: &CameraSet, frame: i64) -> Option<PathBuf> {
        self.shoot
            .plates
            .as_ref()
            .map(|seq| set.root.join(seq.pattern.path(frame)))
    }

    /// The plate file of `frame`, or an error naming the camera when the manifest gives it no
    /// plates.
    pub fn require_plate_path(
        &self,
        set: &CameraSet,
        frame: i64,
    ) -> Result<PathBuf, PipelineError> {
        self.plate_path(set, frame)
            .ok_or_else(|| PipelineError::Camera {
                camera: self.name().into(),
                message: "has no plates in the manifest".into(),
            })
    }

    /// Reads and undistorts the plate of `frame` into linear light. Errors name the file.
    pub fn undistorted_plate(
        &self,
        set: &CameraSet,
        frame: i64,
    ) -> Result<LinearImage, PipelineError> {
        let path = self.plate_path(set, frame).unwrap_or_default();
        let plate_err = |message: String| PipelineError::Plate {
            camera: self.name().into(),
            frame,
            path: path.clone(),
            message,
        };
        let raw = set
            .read_plate(self.name(), frame)
            .map_err(|e| plate_err(e.to_string()))?;
        let plate = self
            .undistorter
            .apply(&raw)
            .map_err(|e| plate_err(e.to_string()))?
            .to_linear_f32();
        if plate.channels != 3 {
            return Err(plate_err(format!(
                "has {} channels; the networks need RGB",
                plate.channels
            )));
        }
        Ok(plate)
    }
}
