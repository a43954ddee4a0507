//! Multi-view geometry of one frame's landmarks: linear (DLT) triangulation, the robust
//! refinement through the sparse solver, reprojection residuals and the symmetric epipolar
//! distance of a camera pair. Cameras are the shoot cameras' undistorted pinholes
//! (docs/conventions.md, "Pixels"), placed by their `rt_cam_ref`.

use facesolve_calib::{PinholeCamera, RigidTransform};
use nalgebra::{Matrix3, Matrix4, Vector2, Vector3};

use crate::solver::{CostError, CostFunction, Loss, Problem, SolverOptions};

/// One camera's landmark observation of a frame.
#[derive(Clone, Copy, Debug)]
pub struct View<'a> {
    pub camera: &'a PinholeCamera,
    /// Pixel scale of this camera's residuals before the robust loss: pixels are multiplied by
    /// it (the camera's face-size normalisation, `super::stats`), so one loss scale fits
    /// cameras that see the face at different sizes.
    pub scale: f64,
    /// 468 landmark targets, undistorted-pinhole pixels.
    pub targets: &'a [[f64; 2]],
}

/// Pixel of reference-frame point `x` in `cam` placed by `rt`; `None` behind the camera.
pub fn project(cam: &PinholeCamera, rt: &RigidTransform, x: &Vector3<f64>) -> Option<Vector2<f64>> {
    let p = rt.apply(x);
    (p.z > 1e-9).then(|| cam.project(&p))
}

/// Direct linear triangulation of one point from two or more views (normalised image
/// coordinates, smallest eigenvector of AᵀA). `None` when it is degenerate or behind a camera.
pub fn triangulate_linear(obs: &[(&PinholeCamera, [f64; 2])]) -> Option<Vector3<f64>> {
    if obs.len() < 2 {
        return None;
    }
    let mut ata = Matrix4::<f64>::zeros();
    for (cam, q) in obs {
        let x = (q[0] - cam.cx) / cam.fx;
        let y = (q[1] - cam.cy) / cam.fy;
        let r = cam.rt_cam_ref.matrix();
        let t = cam.rt_cam_ref.translation;
        let row = |k: usize| nalgebra::RowVector4::new(r[(k, 0)], r[(k, 1)], r[(k, 2)], t[k]);
        let (p1, p2, p3) = (row(0), row(1), row(2));
        for a in [p3 * x - p1, p3 * y - p2] {
            ata += a.transpose() * a;
        }
    }
    let eig = ata.symmetric_eigen();
    let (i, _) = eig
        .eigenvalues
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(b.1))?;
    let v = eig.eigenvectors.column(i);
    if v[3].abs() < 1e-12 {
        return None;
    }
    let p = Vector3::new(v[0] / v[3], v[1] / v[3], v[2] / v[3]);
    obs.iter()
        .all(|(cam, _)| cam.rt_cam_ref.apply(&p).z > 0.0)
        .then_some(p)
}

/// A landmark's reprojection in one camera, residual scaled by the view's `scale`.
struct PointCost {
    camera: PinholeCamera,
    target: [f64; 2],
    scale: f64,
}

impl CostFunction for PointCost {
    fn num_residuals(&self) -> usize {
        2
    }
    fn parameter_block_sizes(&self) -> &[usize] {
        &[3]
    }
    fn evaluate(
        &self,
        p: &[&[f64]],
        r: &mut [f64],
        jac: Option<&mut [Option<&mut [f64]>]>,
    ) -> Result<(), CostError> {
        let x = Vector3::new(p[0][0], p[0][1], p[0][2]);
        let pc = self.camera.rt_cam_ref.apply(&x);
        if pc.z <= 1e-9 {
            return Err(CostError::new("point behind the camera"));
        }
        let q = self.camera.project(&pc);
        r[0] = (q.x - self.target[0]) * self.scale;
        r[1] = (q.y - self.target[1]) * self.scale;
        if let Some(jac) = jac
            && let Some(j) = jac[0].as_deref_mut()
        {
            let d =
                self.camera.project_jacobian(&pc) * self.camera.rt_cam_ref.matrix() * self.scale;
            for a in 0..2 {
                for b in 0..3 {
                    j[a * 3 + b] = d[(a, b)];
                }
            }
        }
        Ok(())
    }
}

/// The robust multi-view fit of one frame.
#[derive(Clone, Debug)]
pub struct Triangulated {
    /// Per landmark, the reference-frame point (`None`: seen by fewer than two views or
    /// degenerate).
    pub points: Vec<Option<Vector3<f64>>>,
}

/// Triangulates every landmark of one frame: the linear start, then one sparse Dogleg problem
/// over all the frame's points with a Cauchy loss of scale `loss_scale` (scaled pixels) and
/// per-landmark `weights` (0 leaves a landmark out).
pub fn triangulate_frame(views: &[View], weights: &[f64], loss_scale: f64) -> Triangulated {
    let n = views.iter().map(|v| v.targets.len()).min().unwrap_or(0);
    let mut problem = Problem::new();
    let mut blocks = Vec::with_capacity(n);
    for i in 0..n {
        if weights.get(i).copied().unwrap_or(0.0) <= 0.0 {
            blocks.push(None);
            continue;
        }
        let obs: Vec<(&PinholeCamera, [f64; 2])> =
            views.iter().map(|v| (v.camera, v.targets[i])).collect();
        let Some(x0) = triangulate_linear(&obs) else {
            blocks.push(None);
            continue;
        };
        let b = problem.add_parameter_block(x0.as_slice());
        let mut ok = true;
        for v in views {
            let cost = PointCost {
                camera: *v.camera,
                target: v.targets[i],
                scale: v.scale,
            };
            match problem.add_residual_block(cost, Loss::Cauchy(loss_scale), &[b]) {
                Ok(id) => {
                    ok &= problem.set_residual_weight(id, weights[i]).is_ok();
                }
                Err(_) => ok = false,
            }
        }
        blocks.push(ok.then_some(b));
    }
    let options = SolverOptions {
        max_iterations: 30,
        ..Default::default()
    };
    let solved = problem.num_parameter_blocks() > 0 && problem.solve(&options).is_ok();
    Triangulated {
        points: blocks
            .iter()
            .map(|b| {
                let b = (*b)?;
                let p = problem.parameters(b);
                let x = Vector3::new(p[0], p[1], p[2]);
                (solved && x.iter().all(|v| v.is_finite())).then_some(x)
            })
            .collect(),
    }
}

/// Reprojection residual magnitudes (pixels, unscaled) of `view` at `points`; NaN where a point
/// is missing or behind the camera.
pub fn residuals(
    camera: &PinholeCamera,
    targets: &[[f64; 2]],
    points: &[Option<Vector3<f64>>],
) -> Vec<f64> {
    residual_vectors(camera, targets, points)
        .iter()
        .map(|r| r.map_or(f64::NAN, |r| r.norm()))
        .collect()
}

/// Residual vectors `target - projection` (pixels) of `view` at `points`.
pub fn residual_vectors(
    camera: &PinholeCamera,
    targets: &[[f64; 2]],
    points: &[Option<Vector3<f64>>],
) -> Vec<Option<Vector2<f64>>> {
    targets
        .iter()
        .zip(points)
        .map(|(t, p)| {
            let q = project(camera, &camera.rt_cam_ref, p.as_ref()?)?;
            Some(Vector2::new(t[0] - q.x, t[1] - q.y))
        })
        .collect()
}

fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

fn inverse_k(c: &PinholeCamera) -> Matrix3<f64> {
    Matrix3::new(
        1.0 / c.fx,
        0.0,
        -c.cx / c.fx,
        0.0,
        1.0 / c.fy,
        -c.cy / c.fy,
        0.0,
        0.0,
        1.0,
    )
}

/// The fundamental matrix `F` with `q_b^T F q_a = 0` for pixels of the same point.
pub fn fundamental(a: &PinholeCamera, b: &PinholeCamera) -> Matrix3<f64> {
    // Camera b from camera a: x_b = R x_a + t.
    let ba = b.rt_cam_ref.compose(&a.rt_cam_ref.inverse());
    let e = skew(&ba.translation) * ba.matrix();
    inverse_k(b).transpose() * e * inverse_k(a)
}

/// Symmetric epipolar distance (pixels) of a correspondence: the mean of the distances of each
/// pixel from the other's epipolar line.
pub fn epipolar_distance(f: &Matrix3<f64>, qa: [f64; 2], qb: [f64; 2]) -> f64 {
    let a = Vector3::new(qa[0], qa[1], 1.0);
    let b = Vector3::new(qb[0], qb[1], 1.0);
    let la = f * a; // line in image b
    let lb = f.transpose() * b; // line in image a
    let s = b.dot(&la);
    let da = s.abs() / lb.x.hypot(lb.y);
    let db = s.abs() / la.x.hypot(la.y);
    0.5 * (da + db)
}

/// Signed symmetric epipolar distance (pixels): [`epipolar_distance`] with the sign of
/// `q_b^T F q_a`, fixed by `F` (a to b). A knock across the epipolar lines moves every landmark's
/// signed distance the same way, so their mean steps while their magnitudes may not.
pub fn signed_epipolar_distance(f: &Matrix3<f64>, qa: [f64; 2], qb: [f64; 2]) -> f64 {
    let a = Vector3::new(qa[0], qa[1], 1.0);
    let b = Vector3::new(qb[0], qb[1], 1.0);
    let la = f * a;
    let lb = f.transpose() * b;
    let s = b.dot(&la);
    0.5 * (s / lb.x.hypot(lb.y) + s / la.x.hypot(la.y))
}

/// The small rotation `omega` (radians, the camera frame's rotation vector, the rotation part of
/// an update `x_moved = delta x_calibrated`) that best explains `camera`'s residuals at
/// `points` (placed by the calibration): residual `target - projection ≈ -J [p]x omega` for the
/// camera-frame point `p`. Robust (iteratively reweighted least squares under a Cauchy loss of
/// scale `loss_scale` on residuals times `scale`), landmark weights `weights` (0 leaves one
/// out). `None` with fewer than 20 usable landmarks.
pub fn rotation_offset(
    camera: &PinholeCamera,
    targets: &[[f64; 2]],
    points: &[Option<Vector3<f64>>],
    weights: &[f64],
    scale: f64,
    loss_scale: f64,
) -> Option<Vector3<f64>> {
    let mut rows: Vec<(nalgebra::Matrix2x3<f64>, Vector2<f64>, f64)> = Vec::new();
    for ((t, p), w) in targets.iter().zip(points).zip(weights) {
        let (Some(p), true) = (p, *w > 0.0) else {
            continue;
        };
        let pc = camera.rt_cam_ref.apply(p);
        if pc.z <= 1e-9 {
            continue;
        }
        let q = camera.project(&pc);
        let a = -camera.project_jacobian(&pc) * skew(&pc) * scale;
        let r = Vector2::new(t[0] - q.x, t[1] - q.y) * scale;
        if r.iter().all(|v| v.is_finite()) {
            rows.push((a, r, *w));
        }
    }
    if rows.len() < 20 {
        return None;
    }
    let mut omega = Vector3::zeros();
    for _ in 0..8 {
        let mut ata = Matrix3::zeros();
        let mut atb = Vector3::zeros();
        for (a, r, w) in &rows {
            let e = (r - a * omega).norm() / loss_scale;
            let k = w / (1.0 + e * e);
            ata += a.transpose() * a * k;
            atb += a.transpose() * r * k;
        }
        omega = ata.try_inverse()? * atb;
    }
    omega.iter().all(|v| v.is_finite()).then_some(omega)
}

/// A triangulated face's size: the median distance of the points marked in `set` from their
/// component-wise median, with that centre. `None` with fewer than 20 points. The actor's face
/// does not change size during a shoot, so a step in it is a change of the geometry: with two
/// cameras, a turn of one along the baseline (invisible to the epipolar distance) changes the
/// triangulated depth and with it the face's size.
pub fn face_size(points: &[Option<Vector3<f64>>], set: &[bool]) -> Option<(f64, Vector3<f64>)> {
    let pts: Vec<Vector3<f64>> = points
        .iter()
        .zip(set)
        .filter_map(|(p, s)| if *s { *p } else { None })
        .collect();
    if pts.len() < 20 {
        return None;
    }
    let comp = |k: usize| super::stats::median(&pts.iter().map(|p| p[k]).collect::<Vec<_>>());
    let centre = Vector3::new(comp(0), comp(1), comp(2));
    let d: Vec<f64> = pts.iter().map(|p| (p - centre).norm()).collect();
    Some((super::stats::median(&d), centre))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rig() -> Vec<PinholeCamera> {
        let a = PinholeCamera::centred(720, 540, 900.0, RigidTransform::identity());
        let b = PinholeCamera::centred(
            720,
            540,
            850.0,
            RigidTransform::look_at(
                &Vector3::new(0.3, -0.02, 0.01),
                &Vector3::new(0.0, 0.0, 1.0),
            ),
        );
        let c = PinholeCamera::centred(
            720,
            540,
            500.0,
            RigidTransform::look_at(
                &Vector3::new(0.05, -0.25, 0.2),
                &Vector3::new(0.0, 0.0, 1.0),
            ),
        );
        vec![a, b, c]
    }

    fn points() -> Vec<Vector3<f64>> {
        (0..40)
            .map(|i| {
                let t = i as f64 * 0.37;
                Vector3::new(
                    0.07 * t.sin(),
                    0.09 * (1.3 * t).cos(),
                    1.0 + 0.04 * (0.7 * t).sin(),
                )
            })
            .collect()
    }

    #[test]
    fn exact_views_triangulate_exactly_and_one_outlier_is_shrugged_off() {
        let cams = rig();
        let pts = points();
        let mut targets: Vec<Vec<[f64; 2]>> = cams
            .iter()
            .map(|c| {
                pts.iter()
                    .map(|p| {
                        let q = project(c, &c.rt_cam_ref, p).unwrap();
                        [q.x, q.y]
                    })
                    .collect()
            })
            .collect();
        let lin =
            triangulate_linear(&[(&cams[0], targets[0][3]), (&cams[1], targets[1][3])]).unwrap();
        assert!((lin - pts[3]).norm() < 1e-9, "{lin} {}", pts[3]);
        // Landmark 5 is 40 px off in camera 2.
        targets[2][5][0] += 40.0;
        let views: Vec<View> = cams
            .iter()
            .zip(&targets)
            .map(|(c, t)| View {
                camera: c,
                scale: 1.0,
                targets: t,
            })
            .collect();
        let weights = vec![1.0; pts.len()];
        let t = triangulate_frame(&views, &weights, 2.0);
        for (i, p) in pts.iter().enumerate() {
            let e = (t.points[i].unwrap() - p).norm();
            let tol = if i == 5 { 2e-3 } else { 1e-7 };
            assert!(e < tol, "landmark {i}: {e} m");
        }
        let r = residuals(&cams[2], &targets[2], &t.points);
        assert!(r[5] > 35.0 && r[0] < 1e-4, "{} {}", r[5], r[0]);
    }

    #[test]
    fn epipolar_distance_is_zero_for_true_matches_and_sees_a_vertical_shift() {
        let cams = rig();
        let f = fundamental(&cams[0], &cams[1]);
        for p in points() {
            let qa = project(&cams[0], &cams[0].rt_cam_ref, &p).unwrap();
            let qb = project(&cams[1], &cams[1].rt_cam_ref, &p).unwrap();
            let d = epipolar_distance(&f, [qa.x, qa.y], [qb.x, qb.y]);
            assert!(d < 1e-8, "{d}");
            // A horizontal pair's epipolar lines are near horizontal: 3 px down shows.
            let d = epipolar_distance(&f, [qa.x, qa.y], [qb.x, qb.y + 3.0]);
            assert!(d > 2.0 && d < 3.2, "{d}");
        }
    }

    #[test]
    fn a_turned_camera_s_rotation_is_recovered_from_its_residuals() {
        let cams = rig();
        let pts: Vec<Option<Vector3<f64>>> = points().into_iter().map(Some).collect();
        let omega = Vector3::new(0.003, -0.002, 0.001);
        let turned = RigidTransform {
            rotation: nalgebra::Rotation3::new(omega),
            translation: Vector3::zeros(),
        }
        .compose(&cams[1].rt_cam_ref);
        let mut targets: Vec<[f64; 2]> = pts
            .iter()
            .map(|p| {
                let q = project(&cams[1], &turned, p.as_ref().unwrap()).unwrap();
                [q.x, q.y]
            })
            .collect();
        // One landmark far off: the robust fit shrugs it off.
        targets[7][1] += 30.0;
        let w = vec![1.0; pts.len()];
        let est = rotation_offset(&cams[1], &targets, &pts, &w, 1.0, 2.0).unwrap();
        assert!((est - omega).norm() < 1e-4, "{est} vs {omega}");
        let none = rotation_offset(&cams[1], &targets[..10], &pts[..10], &w, 1.0, 2.0);
        assert!(none.is_none());
    }

    #[test]
    fn signed_epipolar_distance_changes_sign_and_face_size_scales() {
        let cams = rig();
        let f = fundamental(&cams[0], &cams[1]);
        let p = points()[3];
        let qa = project(&cams[0], &cams[0].rt_cam_ref, &p).unwrap();
        let qb = project(&cams[1], &cams[1].rt_cam_ref, &p).unwrap();
        let up = signed_epipolar_distance(&f, [qa.x, qa.y], [qb.x, qb.y + 3.0]);
        let down = signed_epipolar_distance(&f, [qa.x, qa.y], [qb.x, qb.y - 3.0]);
        assert!(up.abs() > 2.0 && (up + down).abs() < 1e-3, "{up} {down}");
        assert!((up.abs() - epipolar_distance(&f, [qa.x, qa.y], [qb.x, qb.y + 3.0])).abs() < 1e-12);
        let pts: Vec<Option<Vector3<f64>>> = points().into_iter().map(Some).collect();
        let set = vec![true; pts.len()];
        let (s, c) = face_size(&pts, &set).unwrap();
        let grown: Vec<Option<Vector3<f64>>> =
            pts.iter().map(|p| p.map(|p| c + (p - c) * 1.02)).collect();
        let (s2, c2) = face_size(&grown, &set).unwrap();
        assert!((s2 / s - 1.02).abs() < 1e-9 && (c2 - c).norm() < 1e-9);
        assert!(face_size(&pts, &vec![false; pts.len()]).is_none());
    }
}
