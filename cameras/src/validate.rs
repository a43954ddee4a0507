//! Calibration checks in the spirit of mrcal's tools: field of view, distortion magnitude,
//! projection difference between two calibrations of one camera (after fitting the rotation
//! the intrinsics imply, as `mrcal.projection_diff` does), and a stereo pair's geometry with a
//! rectification check. Heat maps are written as PNGs with a colour bar and labelled ticks.
//!
//! Over 700 lines because its unit tests live here (they use the private helpers); the code is
//! the four checks and the heat-map drawing they share, about 700 lines on its own.

use std::path::Path;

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
    #[error("{path}: {message}")]
    Write {
        path: std::path::PathBuf,
        message: String,
    },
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
    let inside = |m: &CameraModel, q: &Vector2<f64>| {
        q.x >= -0.5
            && q.y >= -0.5
            && q.x <= m.imager_size.0 as f64 - 0.5
            && q.y <= m.imager_size.1 as f64 - 0.5
    };

    let mut dys = Vec::with_capacity(npoints);
    let mut i = 1;
    // Enough candidates that a narrow overlap still yields npoints.
    while dys.len() < npoints && i < npoints * 50 {
        let (w, h) = (cam0.imager_size.0 as f64, cam0.imager_size.1 as f64);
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
        let q0 = cam0.project(&p_cam0);
        let q1 = cam1.project(&p_cam1);
        if !inside(cam0, &q0) || !inside(cam1, &q1) {
            continue;
        }
        let (u0, u1) = (cam0.unproject(&q0), cam1.unproject(&q1));
        if !(u0.iter().chain(u1.iter()).all(|c| c.is_finite())) {
            continue;
        }
        let (a, b) = (rectify(&u0, &r1, pp1), rectify(&u1, &r2, pp2));
        dys.push(a.y - b.y);
    }
    if dys.is_empty() {
        return Err(ValidateError::Invalid(format!(
            "no point at {:.2}-{:.2} m is seen by both cameras",
            depth_m.0, depth_m.1
        )));
    }
    let rms = (dys.iter().map(|d| d * d).sum::<f64>() / dys.len() as f64).sqrt();
    let max = dys.iter().fold(0.0f64, |m, d| m.max(d.abs()));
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
    })
}

// ---- heat-map PNGs ----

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

/// 5x7 glyphs for tick labels, one row per byte, bit 4 leftmost.
fn glyph(c: char) -> [u8; 7] {
    match c {
        '0' => [14, 17, 19, 21, 25, 17, 14],
        '1' => [4, 12, 4, 4, 4, 4, 14],
        '2' => [14, 17, 1, 2, 4, 8, 31],
        '3' => [31, 2, 4, 2, 1, 17, 14],
        '4' => [2, 6, 10, 18, 31, 2, 2],
        '5' => [31, 16, 30, 1, 1, 17, 14],
        '6' => [6, 8, 16, 30, 17, 17, 14],
        '7' => [31, 1, 2, 4, 8, 8, 8],
        '8' => [14, 17, 17, 14, 17, 17, 14],
        '9' => [14, 17, 17, 15, 1, 2, 12],
        '.' => [0, 0, 0, 0, 0, 12, 12],
        '-' => [0, 0, 0, 31, 0, 0, 0],
        '+' => [0, 4, 4, 31, 4, 4, 0],
        'e' => [0, 0, 14, 17, 31, 16, 14],
        'p' => [0, 0, 30, 17, 30, 16, 16],
        'x' => [0, 0, 17, 10, 4, 10, 17],
        _ => [0; 7],
    }
}

fn draw_text(img: &mut image::RgbImage, x0: u32, y0: u32, text: &str, scale: u32) {
    for (k, c) in text.chars().enumerate() {
        let g = glyph(c);
        for (row, bits) in g.iter().enumerate() {
            for col in 0..5u32 {
                if bits & (16 >> col) == 0 {
                    continue;
                }
                for sy in 0..scale {
                    for sx in 0..scale {
                        let x = x0 + (k as u32 * 6 + col) * scale + sx;
                        let y = y0 + row as u32 * scale + sy;
                        if x < img.width() && y < img.height() {
                            img.put_pixel(x, y, image::Rgb([255, 255, 255]));
                        }
                    }
                }
            }
        }
    }
}

fn tick_label(v: f64, vmax: f64) -> String {
    if vmax >= 100.0 {
        format!("{v:.0}")
    } else if vmax >= 10.0 {
        format!("{v:.1}")
    } else if vmax >= 0.1 {
        format!("{v:.2}")
    } else if vmax >= 0.01 {
        format!("{v:.3}")
    } else {
        format!("{v:.1e}")
    }
}

/// Writes a heat map of `grid` at the imager's resolution (bilinear between grid points), the
/// colour scale running from 0 to `vmax` (the grid's maximum if `None`), with a colour bar and
/// five labelled ticks in pixels below the image. NaN is drawn dark grey.
pub fn write_heatmap(
    grid: &ImagerGrid,
    vmax: Option<f64>,
    path: &Path,
) -> Result<f64, ValidateError> {
    let (w, h) = grid.imager_size;
    let vmax = vmax.unwrap_or_else(|| grid.max());
    let vmax = if vmax.is_finite() && vmax > 0.0 {
        vmax
    } else {
        1.0
    };
    let legend_h = 48;
    let mut img = image::RgbImage::new(w, h + legend_h);
    let rows: Vec<Vec<[u8; 3]>> = (0..h)
        .into_par_iter()
        .map(|y| {
            (0..w)
                .map(|x| {
                    let v = grid.at_pixel(x as f64, y as f64);
                    if v.is_finite() {
                        viridis(v / vmax)
                    } else {
                        [60, 60, 60]
                    }
                })
                .collect()
        })
        .collect();
    for (y, row) in rows.iter().enumerate() {
        for (x, c) in row.iter().enumerate() {
            img.put_pixel(x as u32, y as u32, image::Rgb(*c));
        }
    }
    // Colour bar with ticks at 0, 1/4, ... 1 of vmax, labels below.
    let (bx0, bx1) = (10u32, w.saturating_sub(40).max(11));
    let (by0, by1) = (h + 6, h + 20);
    for x in bx0..bx1 {
        let c = viridis((x - bx0) as f64 / (bx1 - 1 - bx0).max(1) as f64);
        for y in by0..by1 {
            img.put_pixel(x, y, image::Rgb(c));
        }
    }
    let scale = if w >= 400 { 2 } else { 1 };
    for k in 0..=4u32 {
        let x = bx0 + (bx1 - 1 - bx0) * k / 4;
        for y in by1..by1 + 4 {
            img.put_pixel(x, y.min(h + legend_h - 1), image::Rgb([255, 255, 255]));
        }
        let mut label = tick_label(vmax * k as f64 / 4.0, vmax);
        if k == 4 {
            label.push_str(" px");
        }
        let lw = label.len() as u32 * 6 * scale;
        let lx = x.saturating_sub(lw / 2).min(w.saturating_sub(lw));
        draw_text(&mut img, lx, by1 + 6, &label, scale);
    }
    img.save_with_format(path, image::ImageFormat::Png)
        .map_err(|e| ValidateError::Write {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
    Ok(vmax)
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
    }

    #[test]
    fn heatmap_png_has_a_legend() {
        let m = pinhole(RigidTransform::identity());
        let mut g = distortion_magnitude(&m, 20);
        for (i, v) in g.values.iter_mut().enumerate() {
            *v = i as f64 * 0.01;
        }
        let path = std::env::temp_dir().join(format!("facesolve-heat-{}.png", std::process::id()));
        let vmax = write_heatmap(&g, None, &path).unwrap();
        assert!((vmax - g.max()).abs() < 1e-12);
        let img = image::open(&path).unwrap().to_rgb8();
        assert_eq!((img.width(), img.height()), (720, 540 + 48));
        // Top-left is the minimum, bottom-right the maximum of the colour map.
        assert_eq!(img.get_pixel(0, 0).0, VIRIDIS[0]);
        assert_eq!(img.get_pixel(719, 539).0, VIRIDIS[8]);
        // Some white label pixels were drawn under the bar.
        let white = (540..588)
            .flat_map(|y| (0..720).map(move |x| (x, y)))
            .filter(|&(x, y)| img.get_pixel(x, y).0 == [255, 255, 255])
            .count();
        assert!(white > 50);
    }
}
