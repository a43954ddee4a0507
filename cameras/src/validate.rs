//! Calibration checks in the spirit of mrcal's tools: field of view, distortion magnitude,
//! projection difference between two calibrations of one camera (after fitting the rotation
//! the intrinsics imply, as `mrcal.projection_diff` does), and a stereo pair's geometry with a
//! rectification and epipolar check. The numbers only: heat maps of these grids are drawn by the
//! report's plotting path (`facesolve::report::heatmap`), with the colour map [`viridis`].
//!
//! Over 700 lines because its unit tests live here (they use the private grid helpers); the
//! checks themselves are about 630 lines.

use facesolve_calib::{CameraModel, RigidTransform};
use nalgebra::{Matrix3, Rotation3, Vector2, Vector3};
use opencv::core::{self, Mat, MatTraitConst};
use rayon::prelude::*;

use crate::undistort::{UndistortError, camera_matrix, opencv_distortion};

#[derive(Debug, thiserror::Error)]
pub enum ValidateError {
    #[error("{0}")]
    Invalid(String),
    #[error("OpenCV: {0}")]
    OpenCv(#[from] opencv::Error),
    #[error(transparent)]
    Undistort(#[from] UndistortError),
}

/// Angles between the rays through opposite edges of the imager, in degrees: horizontal through
/// the principal point's row, vertical through its column, diagonal corner to corner. The
/// edges are the outer pixel edges (-0.5 and size - 0.5; docs/conventions.md, "Pixels").
/// `None` where an edge pixel does not unproject (a model not invertible out there).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FieldOfView {
    pub horizontal_deg: Option<f64>,
    pub vertical_deg: Option<f64>,
    pub diagonal_deg: Option<f64>,
}

fn angle_between(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    a.cross(b).norm().atan2(a.dot(b))
}

pub fn field_of_view(model: &CameraModel) -> FieldOfView {
    let (w, h) = (model.imager_size.0 as f64, model.imager_size.1 as f64);
    let (cx, cy) = model.principal_point();
    let un = |x: f64, y: f64| -> Option<Vector3<f64>> {
        let v = model.unproject(&Vector2::new(x, y));
        v.iter().all(|c| c.is_finite()).then_some(v)
    };
    let fov = |a: Option<Vector3<f64>>, b: Option<Vector3<f64>>| {
        Some(angle_between(&a?, &b?).to_degrees())
    };
    FieldOfView {
        horizontal_deg: fov(un(-0.5, cy), un(w - 0.5, cy)),
        vertical_deg: fov(un(cx, -0.5), un(cx, h - 0.5)),
        diagonal_deg: fov(un(-0.5, -0.5), un(w - 0.5, h - 0.5)),
    }
}

/// A scalar sampled on a regular grid of pixel positions spanning the imager, pixel centres
/// 0 to size - 1 inclusive (mrcal's `sample_imager`). NaN where undefined.
#[derive(Clone, Debug)]
pub struct ImagerGrid {
    pub imager_size: (u32, u32),
    pub nx: usize,
    pub ny: usize,
    /// Row-major, `ny * nx`.
    pub values: Vec<f64>,
}

impl ImagerGrid {
    /// Grid dimensions for `gridn_width` columns, rows chosen so cells are about square.
    pub fn dims(imager_size: (u32, u32), gridn_width: usize) -> (usize, usize) {
        let (w, h) = (imager_size.0 as f64, imager_size.1 as f64);
        let nx = gridn_width.max(2);
        let ny = (((h - 1.0) / (w - 1.0).max(1.0) * (nx as f64 - 1.0)).round() as usize + 1).max(2);
        (nx, ny)
    }

    pub fn pixel(
        imager_size: (u32, u32),
        nx: usize,
        ny: usize,
        i: usize,
        j: usize,
    ) -> Vector2<f64> {
        let (w, h) = (imager_size.0 as f64, imager_size.1 as f64);
        Vector2::new(
            i as f64 * (w - 1.0) / (nx - 1) as f64,
            j as f64 * (h - 1.0) / (ny - 1) as f64,
        )
    }

    fn pixels(imager_size: (u32, u32), nx: usize, ny: usize) -> Vec<Vector2<f64>> {
        (0..ny)
            .flat_map(|j| (0..nx).map(move |i| Self::pixel(imager_size, nx, ny, i, j)))
            .collect()
    }

    fn finite(&self) -> impl Iterator<Item = f64> + '_ {
        self.values.iter().copied().filter(|v| v.is_finite())
    }

    pub fn max(&self) -> f64 {
        self.finite().fold(f64::NAN, f64::max)
    }

    pub fn rms(&self) -> f64 {
        let (s, n) = self
            .finite()
            .fold((0.0, 0usize), |(s, n), v| (s + v * v, n + 1));
        (s / n as f64).sqrt()
    }

    pub fn count_finite(&self) -> usize {
        self.finite().count()
    }

    /// Bilinear interpolation at a pixel; NaN if a neighbour is NaN.
    pub fn at_pixel(&self, x: f64, y: f64) -> f64 {
        let (w, h) = (self.imager_size.0 as f64, self.imager_size.1 as f64);
        let gx = (x / (w - 1.0) * (self.nx - 1) as f64).clamp(0.0, (self.nx - 1) as f64);
        let gy = (y / (h - 1.0) * (self.ny - 1) as f64).clamp(0.0, (self.ny - 1) as f64);
        let (i0, j0) = (
            (gx.floor() as usize).min(self.nx - 2),
            (gy.floor() as usize).min(self.ny - 2),
        );
        let (fx, fy) = (gx - i0 as f64, gy - j0 as f64);
        let v = |i: usize, j: usize| self.values[j * self.nx + i];
        (1.0 - fy) * ((1.0 - fx) * v(i0, j0) + fx * v(i0 + 1, j0))
            + fy * ((1.0 - fx) * v(i0, j0 + 1) + fx * v(i0 + 1, j0 + 1))
    }
}

/// How far, in pixels, the lens moves each pixel from where a pinhole camera with the same
/// focal lengths and principal point would put it: `|q - pinhole(unproject(q))|`. NaN where the
/// ray points sideways or behind the camera (beyond a pinhole's field of view).
pub fn distortion_magnitude(model: &CameraModel, gridn_width: usize) -> ImagerGrid {
    let (nx, ny) = ImagerGrid::dims(model.imager_size, gridn_width);
    let (fx, fy) = model.focal_lengths();
    let (cx, cy) = model.principal_point();
    let values = ImagerGrid::pixels(model.imager_size, nx, ny)
        .par_iter()
        .map(|q| {
            let v = model.unproject(q);
            if v.z.is_nan() || v.z <= 1e-6 {
                return f64::NAN;
            }
            let p = Vector2::new(fx * v.x / v.z + cx, fy * v.y / v.z + cy);
            (p - q).norm()
        })
        .collect();
    ImagerGrid {
        imager_size: model.imager_size,
        nx,
        ny,
        values,
    }
}

/// Options of [`projection_diff`], named and defaulted as in `mrcal.projection_diff` when no
/// uncertainties are available.
#[derive(Clone, Copy, Debug)]
pub struct DiffOptions {
    /// Grid columns (mrcal: 60).
    pub gridn_width: usize,
    /// Distance of the compared points in metres; `None` compares directions at infinity
    /// (a rotation-only fit).
    pub distance: Option<f64>,
    /// Centre of the region the implied transform is fitted on; the imager centre if `None`.
    pub focus_center: Option<(f64, f64)>,
    /// Radius of that region in pixels; `None` is mrcal's min(width, height) / 6. Zero skips the
    /// fit and uses the two models' extrinsics; infinity uses the whole imager.
    pub focus_radius: Option<f64>,
}

impl Default for DiffOptions {
    fn default() -> Self {
        Self {
            gridn_width: 60,
            distance: None,
            focus_center: None,
            focus_radius: None,
        }
    }
}

/// The result of comparing two calibrations of one camera.
#[derive(Clone, Debug)]
pub struct ProjectionDiff {
    /// |q1 - q0| in pixels over the grid.
    pub difflen: ImagerGrid,
    /// The transform from camera A's frame to camera B's that was applied before reprojecting
    /// (fitted, or from the extrinsics when the focus radius is zero).
    pub implied: RigidTransform,
    pub focus_center: (f64, f64),
    pub focus_radius: f64,
    /// Grid points the fit used.
    pub fit_points: usize,
}

/// Projection difference between calibrations `a` and `b` of one camera, as
/// `mrcal.projection_diff` computes it: unproject a grid of pixels `q0` through both models,
/// fit the transform that best maps A's rays onto B's inside the focus region (a weighted
/// Procrustes rotation at infinity; rotation and translation by Gauss-Newton on the ray angles
/// at a finite distance), then reproject A's points through B and compare to `q0`.
pub fn projection_diff(
    a: &CameraModel,
    b: &CameraModel,
    opts: &DiffOptions,
) -> Result<ProjectionDiff, ValidateError> {
    if a.imager_size != b.imager_size {
        return Err(ValidateError::Invalid(format!(
            "the two calibrations have different imager sizes: {}x{} and {}x{}",
            a.imager_size.0, a.imager_size.1, b.imager_size.0, b.imager_size.1
        )));
    }
    if let Some(d) = opts.distance
        && !(d > 0.0 && d.is_finite())
    {
        return Err(ValidateError::Invalid(format!(
            "distance must be positive, got {d}"
        )));
    }
    let (w, h) = a.imager_size;
    let (nx, ny) = ImagerGrid::dims(a.imager_size, opts.gridn_width);
    let q0 = ImagerGrid::pixels(a.imager_size, nx, ny);
    let v0: Vec<Vector3<f64>> = q0.par_iter().map(|q| a.unproject(q)).collect();
    let v1: Vec<Vector3<f64>> = q0.par_iter().map(|q| b.unproject(q)).collect();
    let dist = opts.distance.unwrap_or(1.0);
    let p0: Vec<Vector3<f64>> = v0.iter().map(|v| v * dist).collect();

    let focus_center = opts
        .focus_center
        .unwrap_or(((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0));
    let focus_radius = opts.focus_radius.unwrap_or(w.min(h) as f64 / 6.0);
    let fc = Vector2::new(focus_center.0, focus_center.1);
    let selected: Vec<usize> = (0..q0.len())
        .filter(|&i| {
            (q0[i] - fc).norm() < focus_radius
                && p0[i].iter().all(|c| c.is_finite())
                && v1[i].iter().all(|c| c.is_finite())
        })
        .collect();

    let implied = if focus_radius == 0.0 {
        // B's frame from A's through the reference frame.
        b.rt_cam_ref.compose(&a.rt_cam_ref.inverse())
    } else {
        if selected.len() < 3 {
            return Err(ValidateError::Invalid(format!(
                "the focus region (centre {focus_center:?}, radius {focus_radius} px) holds \
                 {} usable grid points; at least 3 are needed",
                selected.len()
            )));
        }
        let rot = procrustes(
            &selected.iter().map(|&i| v0[i]).collect::<Vec<_>>(),
            &selected.iter().map(|&i| v1[i]).collect::<Vec<_>>(),
        );
        let mut rt = RigidTransform {
            rotation: rot,
            translation: Vector3::zeros(),
        };
        if opts.distance.is_some() {
            rt = refine_rt_on_rays(
                rt,
                &selected.iter().map(|&i| p0[i]).collect::<Vec<_>>(),
                &selected.iter().map(|&i| v1[i]).collect::<Vec<_>>(),
            );
        }
        rt
    };
    let values = p0
        .par_iter()
        .zip(q0.par_iter())
        .map(|(p, q)| {
            let pb = implied.apply(p);
            let q1 = b.project(&pb);
            if pb.z > 0.0 && q1.iter().all(|c| c.is_finite()) {
                (q1 - q).norm()
            } else {
                f64::NAN
            }
        })
        .collect();
    Ok(ProjectionDiff {
        difflen: ImagerGrid {
            imager_size: a.imager_size,
            nx,
            ny,
            values,
        },
        implied,
        focus_center,
        focus_radius,
        fit_points: if focus_radius == 0.0 {
            0
        } else {
            selected.len()
        },
    })
}

/// The rotation R minimising sum |R a_i - b_i|^2 (Kabsch), for unit vectors: the least-squares
/// fit of the angles between rays for small angles.
pub fn procrustes(a: &[Vector3<f64>], b: &[Vector3<f64>]) -> Rotation3<f64> {
    let mut m = Matrix3::zeros();
    for (x, y) in a.iter().zip(b) {
        m += y * x.transpose();
    }
    let svd = m.svd(true, true);
    let (u, vt) = (svd.u.expect("requested"), svd.v_t.expect("requested"));
    let d = (u * vt).determinant().signum();
    let r = u * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * vt;
    Rotation3::from_matrix_unchecked(r)
}

/// Gauss-Newton on the residuals `normalize(R p + t) - v1` over rotation (left increment) and
/// translation.
fn refine_rt_on_rays(
    mut rt: RigidTransform,
    p0: &[Vector3<f64>],
    v1: &[Vector3<f64>],
) -> RigidTransform {
    for _ in 0..30 {
        let mut jtj = nalgebra::Matrix6::<f64>::zeros();
        let mut jtr = nalgebra::Vector6::<f64>::zeros();
        for (p, v) in p0.iter().zip(v1) {
            let x = rt.apply(p);
            let n = x.norm();
            let u = x / n;
            let r = u - v;
            let dn = (Matrix3::identity() - u * u.transpose()) / n;
            let rp = rt.rotation * p;
            // d x / d omega = -[R p]_x; d x / d t = I.
            let mut j = nalgebra::Matrix3x6::<f64>::zeros();
            j.fixed_view_mut::<3, 3>(0, 0)
                .copy_from(&(dn * -rp.cross_matrix()));
            j.fixed_view_mut::<3, 3>(0, 3).copy_from(&dn);
            jtj += j.transpose() * j;
            jtr += j.transpose() * r;
        }
        // A little damping: the translation is weakly observable at long range.
        let scale = jtj.diagonal().max().max(1e-300);
        let damped = jtj + nalgebra::Matrix6::identity() * (scale * 1e-9);
        let Some(step) = damped.cholesky().map(|c| c.solve(&(-jtr))) else {
            break;
        };
        let dw = Vector3::new(step[0], step[1], step[2]);
        rt.rotation = Rotation3::from_scaled_axis(dw) * rt.rotation;
        rt.translation += Vector3::new(step[3], step[4], step[5]);
        if step.norm() < 1e-14 {
            break;
        }
    }
    rt
}

/// Geometry of a stereo pair and how well it rectifies.
#[derive(Clone, Debug)]
pub struct StereoReport {
    /// Camera 0's frame to camera 1's: `x1 = R x0 + t`.
    pub rt_1_0: RigidTransform,
    pub baseline_m: f64,
    pub rotation_deg: f64,
    /// Unit rotation axis in camera 0's frame (zero if there is no rotation).
    pub rotation_axis: Vector3<f64>,
    /// Angle between the optical axes.
    pub convergence_deg: f64,
    /// Camera 1's centre in camera 0's frame.
    pub camera1_center: Vector3<f64>,
    /// Rectified focal length (px) and, for a point at 1 m, the disparity (px).
    pub rectified_focal_px: f64,
    pub points: usize,
    /// Vertical disparity after rectification over `points` random 3-D points seen by both.
    pub vertical_rms_px: f64,
    pub vertical_max_px: f64,
    /// Over the same points: how far each camera-1 ray lies from the epipolar plane of its
    /// camera-0 ray ([`epipolar_distances`]); checks that the lens models invert what they
    /// project, independently of the rectification.
    pub epipolar_rms_px: f64,
    pub epipolar_max_px: f64,
}

/// Pixel pairs `(q0, q1)`: up to `npoints` 3-D points spread over camera 0's imager (Halton
/// sequence) at depths `depth_m` in camera 0, projected through both cameras, kept where both
/// images see them and both pixels unproject.
pub fn correspondences(
    cam0: &CameraModel,
    cam1: &CameraModel,
    npoints: usize,
    depth_m: (f64, f64),
) -> Vec<(Vector2<f64>, Vector2<f64>)> {
    let rt10 = cam1.rt_cam_ref.compose(&cam0.rt_cam_ref.inverse());
    let inside = |m: &CameraModel, q: &Vector2<f64>| {
        q.x >= -0.5
            && q.y >= -0.5
            && q.x <= m.imager_size.0 as f64 - 0.5
            && q.y <= m.imager_size.1 as f64 - 0.5
    };
    let finite = |v: &Vector3<f64>| v.iter().all(|c| c.is_finite());
    let (w, h) = (cam0.imager_size.0 as f64, cam0.imager_size.1 as f64);
    let mut pairs = Vec::with_capacity(npoints);
    let mut i = 1;
    // Enough candidates that a narrow overlap still yields npoints.
    while pairs.len() < npoints && i < npoints * 50 {
        let q = Vector2::new(halton(i, 2) * w - 0.5, halton(i, 3) * h - 0.5);
        let depth = depth_m.0 + halton(i, 5) * (depth_m.1 - depth_m.0);
        i += 1;
        let v = cam0.unproject(&q);
        if v.z.is_nan() || v.z <= 1e-6 {
            continue;
        }
        let p_cam0 = v * (depth / v.z);
        let p_cam1 = rt10.apply(&p_cam0);
        if p_cam1.z <= 0.0 {
            continue;
        }
        let (q0, q1) = (cam0.project(&p_cam0), cam1.project(&p_cam1));
        if !inside(cam0, &q0) || !inside(cam1, &q1) {
            continue;
        }
        if !finite(&cam0.unproject(&q0)) || !finite(&cam1.unproject(&q1)) {
            continue;
        }
        pairs.push((q0, q1));
    }
    pairs
}

/// For each pixel pair, the angle between camera 1's ray through `q1` and the epipolar plane
/// of camera 0's ray through `q0` (the plane through both centres and that ray), times camera
/// 1's mean focal length: the distance from the epipolar curve in pixels near the image centre.
/// Zero for a consistent calibration and true correspondences; NaN where a pixel does not
/// unproject. The pair's extrinsics are `cam1.rt_cam_ref * cam0.rt_cam_ref^-1`.
pub fn epipolar_distances(
    cam0: &CameraModel,
    cam1: &CameraModel,
    pairs: &[(Vector2<f64>, Vector2<f64>)],
) -> Vec<f64> {
    let rt10 = cam1.rt_cam_ref.compose(&cam0.rt_cam_ref.inverse());
    let (fx, fy) = cam1.focal_lengths();
    let f = 0.5 * (fx + fy);
    pairs
        .iter()
        .map(|(q0, q1)| {
            // In camera 1's frame: its centre is the origin, camera 0's centre is t.
            let n = rt10
                .translation
                .cross(&(rt10.rotation * cam0.unproject(q0)));
            let u1 = cam1.unproject(q1);
            let s = n.dot(&u1) / (n.norm() * u1.norm());
            if s.is_finite() {
                s.clamp(-1.0, 1.0).asin().abs() * f
            } else {
                f64::NAN
            }
        })
        .collect()
}

/// Root mean square and maximum absolute value over the finite entries; NaN if there are none.
pub fn rms_max(values: &[f64]) -> (f64, f64) {
    let finite: Vec<f64> = values.iter().copied().filter(|v| v.is_finite()).collect();
    if finite.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let rms = (finite.iter().map(|d| d * d).sum::<f64>() / finite.len() as f64).sqrt();
    (rms, finite.iter().fold(0.0f64, |m, d| m.max(d.abs())))
}

/// Halton low-discrepancy sequence: spreads test points evenly without a random generator.
fn halton(mut i: usize, base: usize) -> f64 {
    let mut f = 1.0;
    let mut r = 0.0;
    while i > 0 {
        f /= base as f64;
        r += f * (i % base) as f64;
        i /= base;
    }
    r
}

fn mat3(m: &Mat) -> Result<Matrix3<f64>, opencv::Error> {
    let mut out = Matrix3::zeros();
    for r in 0..3 {
        for c in 0..3 {
            out[(r, c)] = *m.at_2d::<f64>(r as i32, c as i32)?;
        }
    }
    Ok(out)
}

fn dist_mat(model: &CameraModel) -> Result<Mat, opencv::Error> {
    match opencv_distortion(model) {
        Some(d) => Mat::from_slice(d)?.try_clone(),
        None => Ok(Mat::default()),
    }
}

/// Baseline, relative rotation and a rectification check of two calibrated cameras sharing a
/// reference frame. The pair is rectified with `cv::stereoRectify` (zero-disparity principal
/// points); `npoints` points spread over camera 0's imager at depths `depth_m` that camera 1
/// also sees are projected through both lens models, unprojected, rectified, and the rows
/// compared. An accurate pair gives vertical disparities far below a pixel.
pub fn stereo_check(
    cam0: &CameraModel,
    cam1: &CameraModel,
    npoints: usize,
    depth_m: (f64, f64),
) -> Result<StereoReport, ValidateError> {
    let rt10 = cam1.rt_cam_ref.compose(&cam0.rt_cam_ref.inverse());
    let baseline = rt10.translation.norm();
    if baseline < 1e-12 {
        return Err(ValidateError::Invalid(
            "the two cameras share a centre: no stereo baseline".into(),
        ));
    }
    let (axis, angle) = rt10
        .rotation
        .axis_angle()
        .map(|(a, t)| (a.into_inner(), t))
        .unwrap_or((Vector3::zeros(), 0.0));
    // Optical axis of camera 1 in camera 0's frame: R10^T z.
    let z1_in_0 = rt10.rotation.inverse() * Vector3::z();
    let convergence = angle_between(&Vector3::z(), &z1_in_0).to_degrees();
    let camera1_center = rt10.inverse().translation;

    let r10 = Mat::from_slice_2d(
        &rt10
            .matrix()
            .row_iter()
            .map(|r| [r[0], r[1], r[2]])
            .collect::<Vec<_>>(),
    )?;
    let t = rt10.translation;
    let t10 = Mat::from_slice_2d(&[[t.x], [t.y], [t.z]])?;
    let k = |m: &CameraModel| {
        let (fx, fy) = m.focal_lengths();
        let (cx, cy) = m.principal_point();
        camera_matrix(fx, fy, cx, cy)
    };
    let (mut r1, mut r2, mut p1, mut p2, mut q) = (
        Mat::default(),
        Mat::default(),
        Mat::default(),
        Mat::default(),
        Mat::default(),
    );
    let size = core::Size::new(cam0.imager_size.0 as i32, cam0.imager_size.1 as i32);
    opencv::calib3d::stereo_rectify(
        &k(cam0)?,
        &dist_mat(cam0)?,
        &k(cam1)?,
        &dist_mat(cam1)?,
        size,
        &r10,
        &t10,
        &mut r1,
        &mut r2,
        &mut p1,
        &mut p2,
        &mut q,
        opencv::calib3d::CALIB_ZERO_DISPARITY,
        -1.0,
        size,
        None,
        None,
    )?;
    let (r1, r2) = (mat3(&r1)?, mat3(&r2)?);
    let proj = |p: &Mat| -> Result<(f64, f64, f64, f64), opencv::Error> {
        Ok((
            *p.at_2d::<f64>(0, 0)?,
            *p.at_2d::<f64>(1, 1)?,
            *p.at_2d::<f64>(0, 2)?,
            *p.at_2d::<f64>(1, 2)?,
        ))
    };
    let (pp1, pp2) = (proj(&p1)?, proj(&p2)?);
    let rectify = |ray: &Vector3<f64>, r: &Matrix3<f64>, p: (f64, f64, f64, f64)| {
        let x = r * ray;
        Vector2::new(p.0 * x.x / x.z + p.2, p.1 * x.y / x.z + p.3)
    };
    let pairs = correspondences(cam0, cam1, npoints, depth_m);
    let dys: Vec<f64> = pairs
        .iter()
        .map(|(q0, q1)| {
            let (u0, u1) = (cam0.unproject(q0), cam1.unproject(q1));
            rectify(&u0, &r1, pp1).y - rectify(&u1, &r2, pp2).y
        })
        .collect();
    if dys.is_empty() {
        return Err(ValidateError::Invalid(format!(
            "no point at {:.2}-{:.2} m is seen by both cameras",
            depth_m.0, depth_m.1
        )));
    }
    let (rms, max) = rms_max(&dys);
    let (epipolar_rms_px, epipolar_max_px) = rms_max(&epipolar_distances(cam0, cam1, &pairs));
    Ok(StereoReport {
        rt_1_0: rt10,
        baseline_m: baseline,
        rotation_deg: angle.to_degrees(),
        rotation_axis: axis,
        convergence_deg: convergence,
        camera1_center,
        rectified_focal_px: pp1.0,
        points: dys.len(),
        vertical_rms_px: rms,
        vertical_max_px: max,
        epipolar_rms_px,
        epipolar_max_px,
    })
}

// ---- colour map of the heat maps ----

/// matplotlib's viridis at nine stops.
const VIRIDIS: [[u8; 3]; 9] = [
    [68, 1, 84],
    [71, 44, 122],
    [59, 81, 139],
    [44, 113, 142],
    [33, 144, 141],
    [39, 173, 129],
    [92, 200, 99],
    [170, 220, 50],
    [253, 231, 37],
];

pub fn viridis(t: f64) -> [u8; 3] {
    let t = t.clamp(0.0, 1.0) * 8.0;
    let i = (t.floor() as usize).min(7);
    let f = t - i as f64;
    let (a, b) = (VIRIDIS[i], VIRIDIS[i + 1]);
    std::array::from_fn(|k| (a[k] as f64 * (1.0 - f) + b[k] as f64 * f).round() as u8)
}

#[cfg(test)]
mod tests {
    use super::*;
    use facesolve_calib::LensModel;

    fn pinhole(rt: RigidTransform) -> CameraModel {
        CameraModel::new(
            LensModel::Pinhole,
            vec![1000.0, 1001.0, 359.5, 269.5],
            rt,
            (720, 540),
        )
        .unwrap()
    }

    #[test]
    fn pinhole_field_of_view_is_analytic() {
        let m = pinhole(RigidTransform::identity());
        let fov = field_of_view(&m);
        let want = 2.0 * (360.0f64 / 1000.0).atan().to_degrees();
        assert!((fov.horizontal_deg.unwrap() - want).abs() < 1e-9, "{fov:?}");
        let want_v = 2.0 * (270.0f64 / 1001.0).atan().to_degrees();
        assert!((fov.vertical_deg.unwrap() - want_v).abs() < 1e-9);
        assert!(fov.diagonal_deg.unwrap() > fov.horizontal_deg.unwrap());
        // No distortion anywhere.
        assert!(distortion_magnitude(&m, 30).max() < 1e-9);
    }

    #[test]
    fn procrustes_recovers_a_rotation() {
        let r = Rotation3::from_scaled_axis(Vector3::new(0.01, -0.02, 0.03));
        let a: Vec<Vector3<f64>> = (0..20)
            .map(|i| Vector3::new(halton(i + 1, 2) - 0.5, halton(i + 1, 3) - 0.5, 1.0).normalize())
            .collect();
        let b: Vec<Vector3<f64>> = a.iter().map(|v| r * v).collect();
        let got = procrustes(&a, &b);
        assert!((got.matrix() - r.matrix()).norm() < 1e-12);
    }

    #[test]
    fn diff_of_a_rotated_copy_is_zero_after_the_fit() {
        let a = pinhole(RigidTransform::identity());
        // The same camera turned by a known rotation: compared through the extrinsics the
        // projections differ by ~f * angle; the fitted implied rotation removes that entirely.
        let mut b = a.clone();
        let r = Rotation3::from_scaled_axis(Vector3::new(0.002, -0.003, 0.001));
        b.rt_cam_ref = RigidTransform {
            rotation: r,
            translation: Vector3::zeros(),
        };
        let raw = projection_diff(
            &a,
            &b,
            &DiffOptions {
                focus_radius: Some(0.0),
                ..Default::default()
            },
        )
        .unwrap();
        assert!((raw.implied.rotation.matrix() - r.matrix()).norm() < 1e-15);
        assert!(raw.difflen.rms() > 2.0, "{}", raw.difflen.rms());
        let fit = projection_diff(&a, &b, &DiffOptions::default()).unwrap();
        assert!(fit.difflen.max() < 1e-9, "max {}", fit.difflen.max());
        assert!(fit.fit_points > 10);

        // A principal-point shift is a rotation only to first order: the fit removes most of it.
        let mut c = a.clone();
        c.intrinsics[2] += 3.0;
        c.intrinsics[3] -= 2.0;
        let raw = projection_diff(
            &a,
            &c,
            &DiffOptions {
                focus_radius: Some(0.0),
                ..Default::default()
            },
        )
        .unwrap();
        let fit = projection_diff(&a, &c, &DiffOptions::default()).unwrap();
        assert!(
            fit.difflen.rms() < raw.difflen.rms() / 5.0,
            "{} {}",
            fit.difflen.rms(),
            raw.difflen.rms()
        );
        // A focal-length change cannot be fitted away.
        let mut d = a.clone();
        d.intrinsics[0] *= 1.01;
        let dd = projection_diff(
            &a,
            &d,
            &DiffOptions {
                focus_radius: Some(f64::INFINITY),
                ..Default::default()
            },
        )
        .unwrap();
        assert!(dd.difflen.max() > 1.0);
    }

    #[test]
    fn finite_distance_fit_recovers_rt() {
        let a = pinhole(RigidTransform::identity());
        let b = a.clone();
        // Identical intrinsics: the fit at 2 m must return (near) identity and zero diff.
        let d = projection_diff(
            &a,
            &b,
            &DiffOptions {
                distance: Some(2.0),
                focus_radius: Some(f64::INFINITY),
                ..Default::default()
            },
        )
        .unwrap();
        assert!(d.difflen.max() < 1e-9, "{}", d.difflen.max());
        assert!(d.implied.translation.norm() < 1e-9);
    }

    #[test]
    fn stereo_of_an_ideal_pinhole_pair() {
        let c0 = pinhole(RigidTransform::identity());
        // Camera 1 0.3 m to the right, turned 5 degrees toward camera 0's axis.
        let rot = Rotation3::from_scaled_axis(Vector3::new(0.0, -5f64.to_radians(), 0.0));
        let centre = Vector3::new(0.3, 0.0, 0.0);
        let rt = RigidTransform {
            rotation: rot,
            translation: -(rot * centre),
        };
        let c1 = pinhole(rt);
        let s = stereo_check(&c0, &c1, 500, (0.5, 3.0)).unwrap();
        assert!((s.baseline_m - 0.3).abs() < 1e-12);
        assert!((s.rotation_deg - 5.0).abs() < 1e-9);
        assert!((s.convergence_deg - 5.0).abs() < 1e-9);
        assert!((s.camera1_center - centre).norm() < 1e-12);
        assert_eq!(s.points, 500);
        assert!(s.vertical_max_px < 1e-6, "{}", s.vertical_max_px);
        assert!(s.epipolar_max_px < 1e-6, "{}", s.epipolar_max_px);

        // Correspondences of this pair, judged by a copy whose camera 1 turned 0.1 deg about
        // its x axis (perpendicular to the baseline): every ray leaves its epipolar plane by
        // about that angle, f * 0.1 deg = 1.75 px, most near the centre.
        let pairs = correspondences(&c0, &c1, 300, (0.5, 3.0));
        assert_eq!(pairs.len(), 300);
        let mut tilted = c1.clone();
        let d = Rotation3::from_scaled_axis(Vector3::new(0.1f64.to_radians(), 0.0, 0.0));
        tilted.rt_cam_ref.rotation = d * tilted.rt_cam_ref.rotation;
        tilted.rt_cam_ref.translation = d * tilted.rt_cam_ref.translation;
        let (rms, max) = rms_max(&epipolar_distances(&c0, &tilted, &pairs));
        let expected = 1000.5 * 0.1f64.to_radians();
        assert!(rms > 0.7 * expected && max < 1.3 * expected, "{rms} {max}");
        assert!(rms_max(&[f64::NAN]).0.is_nan());
    }
}
