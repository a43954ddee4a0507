//! mrcal's lens models (docs/conventions.md, "Lens models"). Intrinsics are laid out exactly as
//! mrcal lays them out: `[fx, fy, cx, cy, distortion...]`.
//!
//! Every model is `q = f ⊙ d(u(p)) + c`: a scale-free map `u(p)` of the camera-frame point (the
//! pinhole `p_xy / p_z` or the stereographic `2 p_xy / (|p| + p_z)`), a distortion `d` of that
//! 2-vector (identity, OpenCV's polynomial, or mrcal's B-spline surface), then focal lengths and
//! centre. The submodules hold one concern each.

mod opencv;
mod splined;
mod stereographic;

use nalgebra::{DMatrix, Matrix2, Matrix2x3, Vector2, Vector3};

use crate::CalibError;

pub use splined::SplineGradient;

/// Parameters of `LENSMODEL_SPLINED_STEREOGRAPHIC_order=O_Nx=X_Ny=Y_fov_x_deg=F`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SplineConfig {
    pub order: u8,
    pub nx: usize,
    pub ny: usize,
    pub fov_x_deg: f64,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub enum LensModel {
    Pinhole,
    OpenCv4,
    OpenCv5,
    OpenCv8,
    OpenCv12,
    Stereographic,
    SplinedStereographic(SplineConfig),
}

/// A projected pixel with its analytic Jacobians.
#[derive(Clone, Debug)]
pub struct Projection {
    pub q: Vector2<f64>,
    /// dq / dp, p the point in the camera frame.
    pub dq_dp: Matrix2x3<f64>,
    /// dq / dintrinsics, 2 x num_intrinsics.
    pub dq_dintrinsics: DMatrix<f64>,
}

/// Most intrinsics a model has outside a spline's control points (OPENCV12).
pub const MAX_DENSE_INTRINSICS: usize = 16;

/// A projection whose intrinsics gradient is kept sparse: the dense leading intrinsics (all of
/// them for the parametric models, `fx fy cx cy` for the splined one) plus, for the splined
/// model, the few control points the pixel depends on. No heap allocation; this is the form a
/// solver wants (a splined model with 30x20 knots has 1204 intrinsics, of which a pixel touches
/// at most 32).
#[derive(Clone, Copy, Debug)]
pub struct SparseProjection {
    pub q: Vector2<f64>,
    pub dq_dp: Matrix2x3<f64>,
    /// `dq_dhead[k][j]` = d q_k / d intrinsics[j] for `j < n_head`.
    pub dq_dhead: [[f64; MAX_DENSE_INTRINSICS]; 2],
    pub n_head: usize,
    pub spline: Option<SplineGradient>,
}

impl SparseProjection {
    /// Expands the intrinsics gradient to the dense `2 x num_intrinsics` matrix.
    pub fn dq_dintrinsics_dense(&self, num_intrinsics: usize) -> DMatrix<f64> {
        let mut m = DMatrix::zeros(2, num_intrinsics);
        for k in 0..2 {
            for j in 0..self.n_head {
                m[(k, j)] = self.dq_dhead[k][j];
            }
        }
        if let Some(s) = &self.spline {
            s.for_each(|k, col, v| m[(k, col)] += v);
        }
        m
    }

    pub fn into_dense(self, num_intrinsics: usize) -> Projection {
        Projection {
            q: self.q,
            dq_dp: self.dq_dp,
            dq_dintrinsics: self.dq_dintrinsics_dense(num_intrinsics),
        }
    }
}

/// Newton's method in `unproject` stops when a step moves the normalised coordinate by less than
/// this (the answer is then good to ~1e-15 rad).
const NEWTON_STEP_TOL: f64 = 1e-15;
const NEWTON_MAX_ITER: usize = 100;

impl LensModel {
    /// Parses mrcal's model name, e.g. `LENSMODEL_OPENCV8` or
    /// `LENSMODEL_SPLINED_STEREOGRAPHIC_order=3_Nx=16_Ny=12_fov_x_deg=100`.
    pub fn parse(name: &str) -> Result<Self, CalibError> {
        let unknown = || CalibError::UnknownLensModel(name.to_string());
        Ok(match name {
            "LENSMODEL_PINHOLE" => Self::Pinhole,
            "LENSMODEL_OPENCV4" => Self::OpenCv4,
            "LENSMODEL_OPENCV5" => Self::OpenCv5,
            "LENSMODEL_OPENCV8" => Self::OpenCv8,
            "LENSMODEL_OPENCV12" => Self::OpenCv12,
            "LENSMODEL_STEREOGRAPHIC" => Self::Stereographic,
            _ => {
                let rest = name
                    .strip_prefix("LENSMODEL_SPLINED_STEREOGRAPHIC_")
                    .ok_or_else(unknown)?;
                let mut order = None;
                let mut nx = None;
                let mut ny = None;
                let mut fov = None;
                // Keys are separated by '_', but "fov_x_deg" itself contains underscores.
                let rest = rest.replace("fov_x_deg=", "fovxdeg=");
                for kv in rest.split('_') {
                    let (k, v) = kv.split_once('=').ok_or_else(unknown)?;
                    match k {
                        "order" => order = v.parse::<u8>().ok(),
                        "Nx" => nx = v.parse::<usize>().ok(),
                        "Ny" => ny = v.parse::<usize>().ok(),
                        "fovxdeg" => fov = v.parse::<f64>().ok(),
                        _ => return Err(unknown()),
                    }
                }
                let cfg = SplineConfig {
                    order: order.ok_or_else(unknown)?,
                    nx: nx.ok_or_else(unknown)?,
                    ny: ny.ok_or_else(unknown)?,
                    fov_x_deg: fov.ok_or_else(unknown)?,
                };
                let valid = matches!(cfg.order, 2 | 3)
                    && cfg.nx >= 4
                    && cfg.ny >= 4
                    && cfg.nx <= 1000
                    && cfg.ny <= 1000
                    && cfg.fov_x_deg > 0.0
                    && cfg.fov_x_deg < 360.0;
                if !valid {
                    return Err(unknown());
                }
                Self::SplinedStereographic(cfg)
            }
        })
    }

    /// mrcal's name for this model.
    pub fn name(&self) -> String {
        match self {
            Self::Pinhole => "LENSMODEL_PINHOLE".into(),
            Self::OpenCv4 => "LENSMODEL_OPENCV4".into(),
            Self::OpenCv5 => "LENSMODEL_OPENCV5".into(),
            Self::OpenCv8 => "LENSMODEL_OPENCV8".into(),
            Self::OpenCv12 => "LENSMODEL_OPENCV12".into(),
            Self::Stereographic => "LENSMODEL_STEREOGRAPHIC".into(),
            Self::SplinedStereographic(c) => format!(
                "LENSMODEL_SPLINED_STEREOGRAPHIC_order={}_Nx={}_Ny={}_fov_x_deg={}",
                c.order, c.nx, c.ny, c.fov_x_deg
            ),
        }
    }

    pub fn num_intrinsics(&self) -> usize {
        match self {
            Self::Pinhole | Self::Stereographic => 4,
            Self::OpenCv4 => 8,
            Self::OpenCv5 => 9,
            Self::OpenCv8 => 12,
            Self::OpenCv12 => 16,
            Self::SplinedStereographic(c) => 4 + 2 * c.nx * c.ny,
        }
    }

    /// Projects a camera-frame point to pixels, with Jacobians. `intrinsics` must hold
    /// `num_intrinsics()` values (`CameraModel::new` checks); otherwise the result is NaN.
    pub fn project(&self, intrinsics: &[f64], p: &Vector3<f64>) -> Projection {
        self.project_sparse(intrinsics, p)
            .into_dense(self.num_intrinsics())
    }

    /// Projects a camera-frame point to pixels, without Jacobians.
    pub fn project_q(&self, intrinsics: &[f64], p: &Vector3<f64>) -> Vector2<f64> {
        self.project_sparse(intrinsics, p).q
    }

    /// Projects with the intrinsics gradient in sparse form (see [`SparseProjection`]).
    /// `intrinsics` must hold `num_intrinsics()` values (checked by `CameraModel::new`).
    /// A slice of the wrong length gives NaNs rather than a panic.
    pub fn project_sparse(&self, intrinsics: &[f64], p: &Vector3<f64>) -> SparseProjection {
        self.project_sparse_with(intrinsics, p, self.spline_spacing())
    }

    /// [`LensModel::project_sparse`] over many points, into `out` (cleared first). The same
    /// results, with the per-model constants computed once.
    pub fn project_sparse_batch(
        &self,
        intrinsics: &[f64],
        points: &[Vector3<f64>],
        out: &mut Vec<SparseProjection>,
    ) {
        let spu = self.spline_spacing();
        out.clear();
        out.extend(
            points
                .iter()
                .map(|p| self.project_sparse_with(intrinsics, p, spu)),
        );
    }

    /// Knots per unit of `u` for the splined model (0 otherwise).
    fn spline_spacing(&self) -> f64 {
        match self {
            Self::SplinedStereographic(cfg) => cfg.segments_per_u(),
            _ => 0.0,
        }
    }

    fn project_sparse_with(
        &self,
        intrinsics: &[f64],
        p: &Vector3<f64>,
        spu: f64,
    ) -> SparseProjection {
        if intrinsics.len() != self.num_intrinsics() {
            return SparseProjection {
                q: Vector2::from_element(f64::NAN),
                dq_dp: Matrix2x3::from_element(f64::NAN),
                dq_dhead: [[f64::NAN; MAX_DENSE_INTRINSICS]; 2],
                n_head: self.num_intrinsics().min(MAX_DENSE_INTRINSICS),
                spline: None,
            };
        }
        // The scale-free coordinate u(p) and du/dp.
        let (u, du_dp) = match self {
            Self::Stereographic | Self::SplinedStereographic(_) => stereographic::u_of_p(p),
            _ => pinhole_u_of_p(p),
        };
        // The distortion d(u) with dd/du, and dd/d(distortion intrinsics) written in place.
        let mut out = SparseProjection {
            q: Vector2::zeros(),
            dq_dp: Matrix2x3::zeros(),
            dq_dhead: [[0.0; MAX_DENSE_INTRINSICS]; 2],
            n_head: 4,
            spline: None,
        };
        let (fx, fy, cx, cy) = (intrinsics[0], intrinsics[1], intrinsics[2], intrinsics[3]);
        let (d, dd_du) = match self {
            Self::Pinhole | Self::Stereographic => (u, Matrix2::identity()),
            Self::OpenCv4 | Self::OpenCv5 | Self::OpenCv8 | Self::OpenCv12 => {
                let n = self.num_intrinsics();
                out.n_head = n;
                let (d, dd_du) =
                    opencv::distort(&intrinsics[4..n], &u, |k, j, v| out.dq_dhead[k][4 + j] = v);
                (d, dd_du)
            }
            Self::SplinedStereographic(cfg) => {
                let (d, dd_du, grad) = splined::distort(cfg, spu, &intrinsics[4..], &u);
                out.spline = Some(grad);
                (d, dd_du)
            }
        };
        // Scale the distortion-intrinsics columns by the focal lengths.
        for j in 4..out.n_head {
            out.dq_dhead[0][j] *= fx;
            out.dq_dhead[1][j] *= fy;
        }
        if let Some(s) = out.spline.as_mut() {
            s.fxy = [fx, fy];
        }
        out.q = Vector2::new(fx * d.x + cx, fy * d.y + cy);
        out.dq_dhead[0][0] = d.x;
        out.dq_dhead[1][1] = d.y;
        out.dq_dhead[0][2] = 1.0;
        out.dq_dhead[1][3] = 1.0;
        let dd_dp = dd_du * du_dp;
        out.dq_dp = Matrix2x3::from_rows(&[dd_dp.row(0) * fx, dd_dp.row(1) * fy]);
        out
    }

    /// Unprojects a pixel to a unit-length observation vector in the camera frame.
    ///
    /// Closed form for PINHOLE and STEREOGRAPHIC; Newton's method on the scale-free coordinate
    /// `u` otherwise (docs/conventions.md, "Lens models", unprojection). Returns NaNs when the
    /// iteration does not converge (a pixel outside the region where the model is invertible).
    pub fn unproject(&self, intrinsics: &[f64], q: &Vector2<f64>) -> Vector3<f64> {
        if intrinsics.len() != self.num_intrinsics() {
            return Vector3::from_element(f64::NAN);
        }
        let v = self.unproject_raw(intrinsics, q);
        if v.iter().all(|x| x.is_finite()) {
            v
        } else {
            Vector3::from_element(f64::NAN)
        }
    }

    fn unproject_raw(&self, intrinsics: &[f64], q: &Vector2<f64>) -> Vector3<f64> {
        let (fx, fy, cx, cy) = (intrinsics[0], intrinsics[1], intrinsics[2], intrinsics[3]);
        // The distorted coordinate d(u) the pixel implies.
        let target = Vector2::new((q.x - cx) / fx, (q.y - cy) / fy);
        match self {
            Self::Pinhole => pinhole_p_of_u(&target),
            Self::Stereographic => stereographic::p_of_u(&target),
            Self::OpenCv4 | Self::OpenCv5 | Self::OpenCv8 | Self::OpenCv12 => {
                let dist = &intrinsics[4..self.num_intrinsics()];
                match newton_invert(&target, |u| opencv::distort(dist, u, |_, _, _| {})) {
                    Some(u) => pinhole_p_of_u(&u),
                    None => Vector3::from_element(f64::NAN),
                }
            }
            Self::SplinedStereographic(cfg) => {
                let cp = &intrinsics[4..];
                let spu = cfg.segments_per_u();
                match newton_invert(&target, |u| {
                    let (d, dd_du, _) = splined::distort(cfg, spu, cp, u);
                    (d, dd_du)
                }) {
                    Some(u) => stereographic::p_of_u(&u),
                    None => Vector3::from_element(f64::NAN),
                }
            }
        }
    }
}

fn pinhole_u_of_p(p: &Vector3<f64>) -> (Vector2<f64>, Matrix2x3<f64>) {
    let iz = 1.0 / p.z;
    let u = Vector2::new(p.x * iz, p.y * iz);
    let du_dp = Matrix2x3::new(iz, 0.0, -u.x * iz, 0.0, iz, -u.y * iz);
    (u, du_dp)
}

fn pinhole_p_of_u(u: &Vector2<f64>) -> Vector3<f64> {
    // Scaled first so that huge coordinates do not overflow the norm.
    let v = Vector3::new(u.x, u.y, 1.0);
    let m = v.amax();
    (v / m).normalize()
}

/// Solves `d(u) = target` for `u` by Newton's method with step halving, starting at
/// `u = target` (no distortion).
fn newton_invert(
    target: &Vector2<f64>,
    d: impl Fn(&Vector2<f64>) -> (Vector2<f64>, Matrix2<f64>),
) -> Option<Vector2<f64>> {
    if !target.iter().all(|v| v.is_finite()) {
        return None;
    }
    let mut u = *target;
    let (mut du, mut j) = d(&u);
    let mut r = du - target;
    for _ in 0..NEWTON_MAX_ITER {
        let step = j.lu().solve(&(-r))?;
        let mut scale = 1.0;
        let mut accepted = false;
        for _ in 0..30 {
            let cand = u + step * scale;
            let (dc, jc) = d(&cand);
            let rc = dc - target;
            if rc.norm() <= r.norm() || rc.norm() < 1e-300 {
                u = cand;
                du = dc;
                j = jc;
                r = rc;
                accepted = true;
                break;
            }
            scale *= 0.5;
        }
        let moved = (step * scale).norm();
        if !accepted || moved <= NEWTON_STEP_TOL * (1.0 + u.norm()) {
            // Converged when the residual is at rounding level.
            let tol = 1e-12 * (1.0 + du.norm());
            return (r.norm() <= tol && u.iter().all(|v| v.is_finite())).then_some(u);
        }
    }
    let tol = 1e-12 * (1.0 + du.norm());
    (r.norm() <= tol).then_some(u)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip() {
        for name in [
            "LENSMODEL_PINHOLE",
            "LENSMODEL_OPENCV8",
            "LENSMODEL_SPLINED_STEREOGRAPHIC_order=3_Nx=16_Ny=12_fov_x_deg=100",
        ] {
            assert_eq!(LensModel::parse(name).unwrap().name(), name);
        }
        assert!(LensModel::parse("LENSMODEL_FOO").is_err());
    }

    #[test]
    fn pinhole_unproject_inverts_project() {
        let intr = [1000.0, 990.0, 640.0, 360.0];
        let p = Vector3::new(0.3, -0.2, 1.5);
        let q = LensModel::Pinhole.project_q(&intr, &p);
        let v = LensModel::Pinhole.unproject(&intr, &q);
        assert!((v - p.normalize()).norm() < 1e-14);
    }

    /// Every model with non-trivial intrinsics (deterministic pseudo-random spline knots).
    pub(crate) fn test_models() -> Vec<(LensModel, Vec<f64>)> {
        let base = vec![700.0, 707.0, 639.3, 481.7];
        let with = |d: &[f64]| [base.clone(), d.to_vec()].concat();
        let mut out = vec![
            (LensModel::Pinhole, base.clone()),
            (LensModel::OpenCv4, with(&[-0.21, 0.08, 0.0012, -0.0007])),
            (
                LensModel::OpenCv5,
                with(&[-0.23, 0.11, 0.0011, -0.0008, -0.03]),
            ),
            (
                LensModel::OpenCv8,
                with(&[0.41, -0.12, 0.0013, -0.0009, 0.02, 0.71, -0.05, 0.07]),
            ),
            (
                LensModel::OpenCv12,
                with(&[
                    0.41, -0.12, 0.0013, -0.0009, 0.02, 0.71, -0.05, 0.07, 0.0021, -0.0011,
                    -0.0017, 0.0009,
                ]),
            ),
            (LensModel::Stereographic, vec![450.0, 452.0, 639.3, 481.7]),
        ];
        let mut state = 0x2545_f491_4f6c_dd1du64;
        let mut rnd = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        for (order, nx, ny, fov) in [(3u8, 12, 9, 130.0), (2, 11, 8, 120.0)] {
            let cfg = SplineConfig {
                order,
                nx,
                ny,
                fov_x_deg: fov,
            };
            let mut intr = vec![450.0, 452.0, 639.3, 481.7];
            intr.extend((0..2 * nx * ny).map(|_| 0.04 * rnd()));
            out.push((LensModel::SplinedStereographic(cfg), intr));
        }
        out
    }

    /// Points over the field of view of `lens`, out to near its edge: 40° for the pinhole-based
    /// models, 65° for the stereographic ones (the splined fixtures span 120-130°).
    fn test_points(lens: &LensModel) -> Vec<Vector3<f64>> {
        let wide = matches!(
            lens,
            LensModel::Stereographic | LensModel::SplinedStereographic(_)
        );
        let angles: &[f64] = if wide {
            &[0.05, 0.4, 0.8, 1.0, 1.13]
        } else {
            &[0.05, 0.3, 0.55, 0.7]
        };
        let mut pts = Vec::new();
        for (i, th) in angles.iter().enumerate() {
            for k in 0..6 {
                let ph = k as f64 * 1.1 + i as f64 * 0.37;
                let r = 0.5 + 3.0 * k as f64;
                pts.push(Vector3::new(th.sin() * ph.cos(), th.sin() * ph.sin(), th.cos()) * r);
            }
        }
        pts
    }

    /// Five-point central difference, error O(h⁴): lets `h` be large enough that rounding in
    /// `q` (~1e-13 px) does not swamp small derivatives.
    fn stencil(h: f64, f: impl Fn(f64) -> Vector2<f64>) -> Vector2<f64> {
        (f(-2.0 * h) - f(2.0 * h) + (f(h) - f(-h)) * 8.0) / (12.0 * h)
    }

    /// The spline is a piecewise polynomial, so a difference stencil straddling a patch
    /// boundary is no oracle there; nudge `p` until the stencil (±2h on every axis) stays in one
    /// patch. Other models are smooth and `p` is returned as is.
    fn inside_one_patch(lens: &LensModel, intr: &[f64], p: Vector3<f64>) -> Vector3<f64> {
        let patch = |p: &Vector3<f64>| {
            lens.project_sparse(intr, p)
                .spline
                .map(|s| (s.ix_start, s.iy_start))
        };
        let mut p = p;
        for _ in 0..50 {
            let h = 2e-3 * p.norm();
            let here = patch(&p);
            let same = (0..3).all(|j| {
                [-h, h].iter().all(|d| {
                    let mut a = p;
                    a[j] += d;
                    patch(&a) == here
                })
            });
            if same {
                return p;
            }
            p.x += 0.01 * p.norm();
            p.y -= 0.007 * p.norm();
        }
        panic!("no smooth neighbourhood found near {p:?}");
    }

    /// Relative error of each analytic entry against the numeric one. Entries smaller than 1e-4
    /// of their row's largest are compared at that floor: the difference quotient's rounding
    /// noise (~2e-13 px / h) is larger than 1e-6 of them, so no difference oracle resolves them.
    fn worst_relative(analytic: &DMatrix<f64>, numeric: &DMatrix<f64>) -> (f64, (usize, usize)) {
        let mut worst = (0.0, (0, 0));
        for k in 0..analytic.nrows() {
            let scale = numeric.row(k).amax();
            for j in 0..analytic.ncols() {
                let n = numeric[(k, j)];
                let e = (analytic[(k, j)] - n).abs() / n.abs().max(1e-4 * scale).max(1e-300);
                if e > worst.0 {
                    worst = (e, (k, j));
                }
            }
        }
        worst
    }

    #[test]
    fn jacobians_match_central_differences() {
        for (lens, intr) in test_models() {
            let mut worst = 0.0f64;
            for p in test_points(&lens) {
                let p = inside_one_patch(&lens, &intr, p);
                let pr = lens.project(&intr, &p);
                let mut num_p = DMatrix::zeros(2, 3);
                for j in 0..3 {
                    let d = stencil(1e-3 * p.norm(), |d| {
                        let mut a = p;
                        a[j] += d;
                        lens.project_q(&intr, &a)
                    });
                    num_p.set_column(j, &d);
                }
                let mut num_i = DMatrix::zeros(2, intr.len());
                for j in 0..intr.len() {
                    let d = stencil(1e-2 * intr[j].abs().max(1.0), |d| {
                        let mut a = intr.clone();
                        a[j] += d;
                        lens.project_q(&a, &p)
                    });
                    num_i.set_column(j, &d);
                }
                let ana_p = DMatrix::from_iterator(2, 3, pr.dq_dp.iter().copied());
                for (what, a, n) in [
                    ("dq/dp", &ana_p, &num_p),
                    ("dq/dintrinsics", &pr.dq_dintrinsics, &num_i),
                ] {
                    let (e, (k, j)) = worst_relative(a, n);
                    assert!(
                        e < 1e-6,
                        "{} p={p:?} {what}[{k}][{j}]: {} vs {} (relative {e:.2e})",
                        lens.name(),
                        a[(k, j)],
                        n[(k, j)]
                    );
                    worst = worst.max(e);
                }
            }
            eprintln!(
                "{}: worst relative Jacobian error vs central differences {worst:.2e}",
                lens.name()
            );
        }
    }

    #[test]
    fn unproject_inverts_project_for_every_model() {
        for (lens, intr) in test_models() {
            for p in test_points(&lens) {
                let q = lens.project_q(&intr, &p);
                let v = lens.unproject(&intr, &q);
                let ang = v.cross(&p.normalize()).norm().atan2(v.dot(&p.normalize()));
                assert!(ang < 1e-12, "{}: p={p:?} angle {ang}", lens.name());
            }
        }
    }

    #[test]
    fn sparse_gradient_touches_few_control_points() {
        let (lens, intr) = test_models().pop().unwrap();
        let sp = lens.project_sparse(&intr, &Vector3::new(0.1, 0.2, 1.0));
        let spline = sp.spline.unwrap();
        assert_eq!(spline.n, 3);
        let dense = sp.dq_dintrinsics_dense(lens.num_intrinsics());
        let nonzero = dense.iter().filter(|v| **v != 0.0).count();
        assert!(nonzero <= 4 + 2 * 9, "{nonzero} non-zero entries");
    }

    #[test]
    fn batch_equals_single() {
        for (lens, intr) in test_models() {
            let pts = test_points(&lens);
            let mut out = Vec::new();
            lens.project_sparse_batch(&intr, &pts, &mut out);
            for (p, b) in pts.iter().zip(&out) {
                let s = lens.project_sparse(&intr, p);
                assert_eq!(s.q, b.q);
                assert_eq!(s.dq_dp, b.dq_dp);
                assert_eq!(s.spline, b.spline);
            }
        }
    }

    #[test]
    fn wrong_intrinsics_length_gives_nan_not_panic() {
        let lens = LensModel::OpenCv8;
        let p = lens.project(&[1.0, 2.0], &Vector3::new(0.0, 0.0, 1.0));
        assert!(p.q.iter().all(|v| v.is_nan()));
        assert_eq!(p.dq_dintrinsics.ncols(), 12);
        assert!(p.dq_dintrinsics.iter().all(|v| v.is_nan()));
        assert!(lens.unproject(&[1.0], &Vector2::new(0.0, 0.0)).x.is_nan());
    }

    #[test]
    fn garbage_pixels_do_not_panic() {
        for (lens, intr) in test_models() {
            for q in [
                Vector2::new(f64::NAN, 0.0),
                Vector2::new(1e300, -1e300),
                Vector2::new(f64::INFINITY, 3.0),
            ] {
                let v = lens.unproject(&intr, &q);
                assert!(v.iter().all(|x| x.is_nan()) || (v.norm() - 1.0).abs() < 1e-9);
            }
        }
    }
}
