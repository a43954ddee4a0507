//! Rendering into a crop window at network resolution: the paper's S(C(F)) (crop, then resize)
//! expressed as a change of camera, so the crop render is exact and differentiable like any
//! other. A full frame is the crop whose window is the whole image.

use facesolve_calib::{PinholeCamera, RigidTransform};
use nalgebra::{Rotation3, Vector2, Vector3};

use super::RenderError;

/// A square window of the full frame: centre and side in full-frame pixels, rotated by
/// `rotation` radians (the crop's x axis points along `(cos, sin)` in the frame), resampled to
/// `resolution` x `resolution` pixels. Crop pixel centres follow docs/conventions.md, "Pixels":
/// the crop's pixel squares tile the window exactly.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CropWindow {
    pub centre: Vector2<f64>,
    pub side: f64,
    pub rotation: f64,
    pub resolution: u32,
}

impl CropWindow {
    /// Crop pixels per frame pixel.
    pub fn scale(&self) -> f64 {
        self.resolution as f64 / self.side
    }

    fn origin(&self) -> Vector2<f64> {
        let o = (self.resolution as f64 - 1.0) / 2.0;
        Vector2::new(o, o)
    }

    /// Full-frame pixel to crop pixel.
    pub fn to_crop(&self, q: &Vector2<f64>) -> Vector2<f64> {
        let (s, c) = self.rotation.sin_cos();
        let d = q - self.centre;
        Vector2::new(c * d.x + s * d.y, -s * d.x + c * d.y) * self.scale() + self.origin()
    }

    /// Crop pixel to full-frame pixel.
    pub fn to_frame(&self, q: &Vector2<f64>) -> Vector2<f64> {
        let (s, c) = self.rotation.sin_cos();
        let d = (q - self.origin()) / self.scale();
        Vector2::new(c * d.x - s * d.y, s * d.x + c * d.y) + self.centre
    }
}

/// The pinhole camera that images the scene directly into `crop`. A rotated crop needs square
/// pixels (`fx == fy`): otherwise the image rotation is no pinhole camera.
pub fn crop_camera(
    camera: &PinholeCamera,
    crop: &CropWindow,
) -> Result<PinholeCamera, RenderError> {
    if !(crop.side > 0.0 && crop.side.is_finite()) || crop.resolution == 0 {
        return Err(RenderError::Crop(format!(
            "side {} and resolution {} must be positive",
            crop.side, crop.resolution
        )));
    }
    if !crop.rotation.is_finite() || !crop.centre.iter().all(|v| v.is_finite()) {
        return Err(RenderError::Crop(
            "centre and rotation must be finite".into(),
        ));
    }
    let square = (camera.fx - camera.fy).abs() <= 1e-9 * camera.fx.abs().max(camera.fy.abs());
    if crop.rotation != 0.0 && !square {
        return Err(RenderError::Crop(format!(
            "a rotated crop needs square pixels, the camera has fx {} fy {}",
            camera.fx, camera.fy
        )));
    }
    let s = crop.scale();
    let c = crop.to_crop(&Vector2::new(camera.cx, camera.cy));
    let roll = RigidTransform {
        rotation: Rotation3::from_axis_angle(&Vector3::z_axis(), -crop.rotation),
        translation: Vector3::zeros(),
    };
    Ok(PinholeCamera {
        fx: camera.fx * s,
        fy: camera.fy * s,
        cx: c.x,
        cy: c.y,
        width: crop.resolution,
        height: crop.resolution,
        rt_cam_ref: roll.compose(&camera.rt_cam_ref),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn camera() -> PinholeCamera {
        PinholeCamera {
            fx: 900.0,
            fy: 900.0,
            cx: 359.5,
            cy: 269.5,
            width: 720,
            height: 540,
            rt_cam_ref: RigidTransform::from_rt([0.1, -0.2, 0.05, 0.01, 0.02, 0.3]),
        }
    }

    #[test]
    fn crop_camera_projects_like_the_window_map() {
        let cam = camera();
        let crop = CropWindow {
            centre: Vector2::new(400.0, 250.0),
            side: 300.0,
            rotation: 0.4,
            resolution: 192,
        };
        let cc = crop_camera(&cam, &crop).unwrap();
        for p in [
            Vector3::new(0.01, 0.02, 0.5),
            Vector3::new(-0.05, 0.03, 0.7),
            Vector3::new(0.1, -0.1, 0.4),
        ] {
            let full = cam.project(&cam.rt_cam_ref.apply(&p));
            let want = crop.to_crop(&full);
            let got = cc.project(&cc.rt_cam_ref.apply(&p));
            assert!((want - got).norm() < 1e-9, "{want} vs {got}");
            assert!((crop.to_frame(&want) - full).norm() < 1e-9);
        }
    }

    #[test]
    fn rotated_crop_of_anisotropic_camera_is_an_error() {
        let mut cam = camera();
        cam.fy = 950.0;
        let crop = CropWindow {
            centre: Vector2::new(400.0, 250.0),
            side: 300.0,
            rotation: 0.1,
            resolution: 192,
        };
        assert!(crop_camera(&cam, &crop).is_err());
        let straight = CropWindow {
            rotation: 0.0,
            ..crop
        };
        assert!(crop_camera(&cam, &straight).is_ok());
        let bad = CropWindow { side: 0.0, ..crop };
        assert!(crop_camera(&camera(), &bad).is_err());
    }
}
