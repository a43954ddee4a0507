//! calib's OPENCV lens models against OpenCV itself: projection against `cv::projectPoints`,
//! unprojection against `cv::undistortPointsIter` (through `undistort::unproject_pixels`).

use facesolve_calib::{CameraModel, LensModel, RigidTransform};
use facesolve_cameras::undistort::{camera_matrix, opencv_distortion, unproject_pixels};
use nalgebra::{Vector2, Vector3};
use opencv::core::{self, Mat};
use rand::{RngExt, SeedableRng};

fn model(lens: LensModel) -> CameraModel {
    let mut intr = vec![905.2, 904.6, 361.3, 268.1, -0.142, 0.081, 0.00041, -0.00027];
    let extra = [
        -0.0125, 0.0018, 0.0011, 0.0004, 0.0007, -0.0003, 0.0005, 0.0002,
    ];
    intr.extend_from_slice(&extra[..lens.num_intrinsics() - 8]);
    CameraModel::new(lens, intr, RigidTransform::identity(), (720, 540)).unwrap()
}

/// Random points filling the imager (a little beyond it) at 0.2 to 5 m.
fn points(n: usize) -> Vec<Vector3<f64>> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    (0..n)
        .map(|_| {
            let z: f64 = rng.random_range(0.2..5.0);
            Vector3::new(
                rng.random_range(-0.45..0.45) * z,
                rng.random_range(-0.33..0.33) * z,
                z,
            )
        })
        .collect()
}

#[test]
fn projection_agrees_with_cv_project_points() {
    for lens in [
        LensModel::OpenCv4,
        LensModel::OpenCv5,
        LensModel::OpenCv8,
        LensModel::OpenCv12,
    ] {
        let m = model(lens);
        let pts = points(2000);
        let obj: core::Vector<core::Point3d> = pts
            .iter()
            .map(|p| core::Point3d::new(p.x, p.y, p.z))
            .collect();
        let mut img = core::Vector::<core::Point2d>::new();
        let (fx, fy) = m.focal_lengths();
        let (cx, cy) = m.principal_point();
        let zero = Mat::from_slice_2d(&[[0.0f64], [0.0], [0.0]]).unwrap();
        opencv::calib3d::project_points(
            &obj,
            &zero,
            &zero,
            &camera_matrix(fx, fy, cx, cy).unwrap(),
            &Mat::from_slice(opencv_distortion(&m).unwrap()).unwrap(),
            &mut img,
            &mut core::no_array(),
            0.0,
        )
        .unwrap();
        let worst = pts
            .iter()
            .zip(img.iter())
            .map(|(p, q)| (m.project(p) - Vector2::new(q.x, q.y)).norm())
            .fold(0.0f64, f64::max);
        eprintln!(
            "{}: max |calib - cv::projectPoints| = {worst:.3e} px",
            lens.name()
        );
        assert!(worst < 1e-9, "{}: {worst}", lens.name());
    }
}

#[test]
fn calib_unprojection_agrees_with_cv_undistort_points_iter() {
    for lens in [LensModel::OpenCv5, LensModel::OpenCv8, LensModel::OpenCv12] {
        let m = model(lens);
        let pixels: Vec<Vector2<f64>> = points(2000).iter().map(|p| m.project(p)).collect();
        let cv = unproject_pixels(&m, &pixels).unwrap();
        let worst = pixels
            .iter()
            .zip(&cv)
            .map(|(q, v)| m.unproject(q).cross(v).norm())
            .fold(0.0f64, f64::max);
        eprintln!(
            "{}: max angle calib vs cv::undistortPointsIter = {worst:.3e} rad",
            lens.name()
        );
        assert!(worst < 1e-9, "{}: {worst}", lens.name());
    }
}
