//! The camera rigs of the presets: witness cameras converging on the actor, with realistic
//! intrinsics for the image size and seeded per-camera differences.

use facesolve_calib::{CameraModel, LensModel, RigidTransform, SplineConfig};
use nalgebra::Vector3;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::{Preset, SynthError};

/// A camera of the shoot with its pose in the staging frame (see `Staging`).
#[derive(Clone, Debug)]
pub struct StagedCamera {
    pub name: String,
    pub model: CameraModel,
}

/// The staging frame: a camera-like frame (x right, y down, z forward) with the actor's head
/// `actor_distance` metres along +z. Cameras are placed in it, then everything is re-expressed in
/// the reference camera's frame (docs/conventions.md, "Synthetic shoots").
pub struct Staging {
    pub actor_distance: f64,
    /// Staging frame to reference camera frame.
    pub ref_from_staging: RigidTransform,
    pub cameras: Vec<StagedCamera>,
}

fn uniform(rng: &mut ChaCha8Rng, lo: f64, hi: f64) -> f64 {
    lo + (hi - lo) * rng.random::<f64>()
}

/// OPENCV8 witness-camera intrinsics: about a 40 degree horizontal field of view, mild barrel
/// distortion, principal point a few pixels off centre.
fn opencv8_intrinsics(rng: &mut ChaCha8Rng, w: u32, h: u32) -> Vec<f64> {
    let s = w as f64 / 720.0;
    let hfov = uniform(rng, 38.0, 44.0).to_radians();
    let fx = 0.5 * w as f64 / (0.5 * hfov).tan();
    let fy = fx * uniform(rng, 0.999, 1.001);
    let cx = 0.5 * (w as f64 - 1.0) + uniform(rng, -4.0, 4.0) * s;
    let cy = 0.5 * (h as f64 - 1.0) + uniform(rng, -3.0, 3.0) * s;
    let k1 = uniform(rng, -0.12, -0.06);
    let k2 = uniform(rng, 0.01, 0.05);
    let p1 = uniform(rng, -4e-4, 4e-4);
    let p2 = uniform(rng, -4e-4, 4e-4);
    let k3 = uniform(rng, -0.01, 0.01);
    // Rational denominator terms, small, as a calibrated OPENCV8 fit returns.
    let k4 = uniform(rng, -0.01, 0.01);
    let k5 = uniform(rng, -0.005, 0.005);
    let k6 = uniform(rng, -0.002, 0.002);
    vec![fx, fy, cx, cy, k1, k2, p1, p2, k3, k4, k5, k6]
}

/// A wide camera (about 90 degrees horizontally) with a cubic splined stereographic lens whose
/// control points hold a smooth seeded distortion field.
fn splined_intrinsics(rng: &mut ChaCha8Rng, w: u32, h: u32) -> (LensModel, Vec<f64>) {
    let cfg = SplineConfig {
        order: 3,
        nx: 11,
        ny: 9,
        fov_x_deg: 110.0,
    };
    let hfov = uniform(rng, 86.0, 94.0).to_radians();
    // Stereographic: u = 2 tan(theta / 2) at the image edge.
    let f = 0.5 * w as f64 / (2.0 * (0.25 * hfov).tan());
    let mut v = vec![
        f,
        f,
        0.5 * (w as f64 - 1.0) + uniform(rng, -3.0, 3.0),
        0.5 * (h as f64 - 1.0) + uniform(rng, -3.0, 3.0),
    ];
    let tau = std::f64::consts::TAU;
    let (a, b) = (uniform(rng, 0.0, tau), uniform(rng, 0.0, tau));
    for iy in 0..cfg.ny {
        for ix in 0..cfg.nx {
            let x = ix as f64 / (cfg.nx - 1) as f64 * 2.0 - 1.0;
            let y = iy as f64 / (cfg.ny - 1) as f64 * 2.0 - 1.0;
            let r2 = x * x + y * y;
            // Radial barrel-ish term plus a gentle asymmetric ripple, in stereographic units.
            v.push(-0.02 * r2 * x + 0.003 * (2.0 * y + a).sin());
            v.push(-0.02 * r2 * y + 0.003 * (2.0 * x + b).sin());
        }
    }
    (LensModel::SplinedStereographic(cfg), v)
}

/// Builds the preset's cameras; cam0 is the reference camera.
pub fn stage(preset: Preset, size: (u32, u32), seed: u64) -> Result<Staging, SynthError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xCA3E_2A5F);
    let (w, h) = size;
    let actor_distance = uniform(&mut rng, 0.8, 1.0);
    let target = Vector3::new(0.0, 0.0, actor_distance);
    let baseline = uniform(&mut rng, 0.25, 0.4);
    let mut placed: Vec<(String, Vector3<f64>, LensModel, Vec<f64>)> = Vec::new();
    let witness = |rng: &mut ChaCha8Rng, x: f64| {
        Vector3::new(x, uniform(rng, -0.06, 0.02), uniform(rng, -0.05, 0.05))
    };
    match preset {
        Preset::Mono => {
            let c = witness(&mut rng, 0.0);
            placed.push((
                "cam0".into(),
                c,
                LensModel::OpenCv8,
                opencv8_intrinsics(&mut rng, w, h),
            ));
        }
        Preset::StereoWitness | Preset::TriRig => {
            let c0 = witness(&mut rng, -0.5 * baseline);
            let c1 = witness(&mut rng, 0.5 * baseline);
            placed.push((
                "cam0".into(),
                c0,
                LensModel::OpenCv8,
                opencv8_intrinsics(&mut rng, w, h),
            ));
            placed.push((
                "cam1".into(),
                c1,
                LensModel::OpenCv8,
                opencv8_intrinsics(&mut rng, w, h),
            ));
            if preset == Preset::TriRig {
                // The wide camera sits above the pair, closer to the actor.
                let c2 = Vector3::new(
                    uniform(&mut rng, -0.05, 0.05),
                    -uniform(&mut rng, 0.2, 0.3),
                    uniform(&mut rng, 0.15, 0.25),
                );
                let (lens, k) = splined_intrinsics(&mut rng, w, h);
                placed.push(("cam2".into(), c2, lens, k));
            }
        }
    }
    let mut staged = Vec::new();
    let mut ref_from_staging = RigidTransform::identity();
    for (i, (name, centre, lens, intrinsics)) in placed.into_iter().enumerate() {
        // Aim a little off the head centre, as an operator framing by eye would.
        let aim = target
            + Vector3::new(
                uniform(&mut rng, -0.02, 0.02),
                uniform(&mut rng, -0.02, 0.02),
                0.0,
            );
        let cam_from_staging = RigidTransform::look_at(&centre, &aim);
        if i == 0 {
            ref_from_staging = cam_from_staging;
        }
        let rt_cam_ref = cam_from_staging.compose(&ref_from_staging.inverse());
        let model = CameraModel::new(lens, intrinsics, rt_cam_ref, size)
            .map_err(|e| SynthError::Camera(format!("{name}: {e}")))?;
        staged.push(StagedCamera { name, model });
    }
    Ok(Staging {
        actor_distance,
        ref_from_staging,
        cameras: staged,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stereo_cameras_converge_on_the_actor_from_witness_distances() {
        let s = stage(Preset::StereoWitness, (720, 540), 3).unwrap();
        assert_eq!(s.cameras.len(), 2);
        let head_ref = s
            .ref_from_staging
            .apply(&Vector3::new(0.0, 0.0, s.actor_distance));
        let mut centres = Vec::new();
        for c in &s.cameras {
            let p = c.model.rt_cam_ref.apply(&head_ref);
            let d = p.norm();
            assert!((0.6..=1.2).contains(&d), "{}: {d} m", c.name);
            let q = c.model.project(&p);
            assert!(
                (q.x - 360.0).abs() < 60.0 && (q.y - 270.0).abs() < 60.0,
                "{q}"
            );
            centres.push(c.model.rt_cam_ref.inverse().translation);
        }
        let baseline = (centres[1] - centres[0]).norm();
        assert!((0.2..0.5).contains(&baseline), "{baseline}");
        // Converging: the optical axes are not parallel.
        let z0 = s.cameras[0].model.rt_cam_ref.inverse().rotation * Vector3::z();
        let z1 = s.cameras[1].model.rt_cam_ref.inverse().rotation * Vector3::z();
        assert!(z0.angle(&z1).to_degrees() > 8.0);
    }

    #[test]
    fn tri_rig_has_a_wide_splined_camera() {
        let s = stage(Preset::TriRig, (720, 540), 1).unwrap();
        assert!(matches!(
            s.cameras[2].model.lens,
            LensModel::SplinedStereographic(_)
        ));
        // A ray 40 degrees off axis still lands in the image.
        let p = Vector3::new(40f64.to_radians().tan(), 0.0, 1.0);
        let q = s.cameras[2].model.project(&p);
        assert!(q.x > 0.0 && q.x < 720.0, "{q}");
    }
}
