//! Rendering into a crop window at network resolution: the paper's S(C(F)) (crop, then resize)
//! expressed as a change of camera, so the crop render is exact and differentiable like any
//! other. A full frame is the crop whose window is the whole image. The window is the networks'
//! own [`FaceCrop`] (docs/conventions.md, "Crop frame"), so the render and the plate crop are one
//! map by construction.

use facesolve_calib::{PinholeCamera, RigidTransform};
use nalgebra::{Rotation3, Vector3};

use super::RenderError;
use crate::networks::crop::FaceCrop;

/// The pinhole camera that images the scene directly into `crop` resampled to `resolution` x
/// `resolution` pixels. A rolled crop needs square pixels (`fx == fy`): otherwise the image
/// rotation is no pinhole camera.
pub fn crop_camera(
    camera: &PinholeCamera,
    crop: &FaceCrop,
    resolution: u32,
) -> Result<PinholeCamera, RenderError> {
    if !(crop.size > 0.0 && crop.size.is_finite()) || resolution == 0 {
        return Err(RenderError::Crop(format!(
            "side {} and resolution {resolution} must be positive",
            crop.size
        )));
    }
    if !crop.roll.is_finite() || !crop.centre.iter().all(|v| v.is_finite()) {
        return Err(RenderError::Crop(
            "centre and rotation must be finite".into(),
        ));
    }
    let square = (camera.fx - camera.fy).abs() <= 1e-9 * camera.fx.abs().max(camera.fy.abs());
    if crop.roll != 0.0 && !square {
        return Err(RenderError::Crop(format!(
            "a rotated crop needs square pixels, the camera has fx {} fy {}",
            camera.fx, camera.fy
        )));
    }
    let to_crop = crop.crop_to_plate(resolution as usize).inverse();
    let s = to_crop.scale;
    let [cx, cy] = to_crop.apply([camera.cx, camera.cy]);
    let roll = RigidTransform {
        rotation: Rotation3::from_axis_angle(&Vector3::z_axis(), -crop.roll),
        translation: Vector3::zeros(),
    };
    Ok(PinholeCamera {
        fx: camera.fx * s,
        fy: camera.fy * s,
        cx,
        cy,
        width: resolution,
        height: resolution,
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
        let crop = FaceCrop {
            centre: [400.0, 250.0],
            size: 300.0,
            roll: 0.4,
        };
        let to_plate = crop.crop_to_plate(192);
        let cc = crop_camera(&cam, &crop, 192).unwrap();
        for p in [
            Vector3::new(0.01, 0.02, 0.5),
            Vector3::new(-0.05, 0.03, 0.7),
            Vector3::new(0.1, -0.1, 0.4),
        ] {
            let full = cam.project(&cam.rt_cam_ref.apply(&p));
            let want = to_plate.inverse().apply([full.x, full.y]);
            let got = cc.project(&cc.rt_cam_ref.apply(&p));
            let miss = (want[0] - got.x).hypot(want[1] - got.y);
            assert!(miss < 1e-9, "{want:?} vs {got}");
            let back = to_plate.apply(want);
            assert!((back[0] - full.x).hypot(back[1] - full.y) < 1e-9);
        }
    }

    #[test]
    fn rotated_crop_of_anisotropic_camera_is_an_error() {
        let mut cam = camera();
        cam.fy = 950.0;
        let crop = FaceCrop {
            centre: [400.0, 250.0],
            size: 300.0,
            roll: 0.1,
        };
        assert!(crop_camera(&cam, &crop, 192).is_err());
        let straight = FaceCrop { roll: 0.0, ..crop };
        assert!(crop_camera(&cam, &straight, 192).is_ok());
        let bad = FaceCrop { size: 0.0, ..crop };
        assert!(crop_camera(&camera(), &bad, 192).is_err());
        assert!(crop_camera(&camera(), &straight, 0).is_err());
    }
}
