//! mrcal's LENSMODEL_SPLINED_STEREOGRAPHIC (docs/conventions.md, "Lens models", splined):
//! `q = (u + δ(u)) ⊙ f + c` with `u` the stereographic coordinate and `δ` a uniform B-spline
//! surface (quadratic or cubic) over a regular knot grid in `u`, one surface per pixel axis.
//! Control points `intrinsics[4..]` are laid out `(Ny, Nx, 2)`.

use nalgebra::{Matrix2, Vector2};

use super::SplineConfig;

/// The control points one projected pixel depends on, with their weights: the sparse part of
/// d q / d intrinsics for the splined model.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SplineGradient {
    /// First knot column and row of the patch.
    pub ix_start: usize,
    pub iy_start: usize,
    /// Patch size per axis: 3 (quadratic) or 4 (cubic).
    pub n: usize,
    pub nx: usize,
    pub wx: [f64; 4],
    pub wy: [f64; 4],
    /// `[fx, fy]`: d q_k / d control_point[.., .., k] = f_k * wx[i] * wy[j].
    pub fxy: [f64; 2],
}

impl SplineGradient {
    /// Calls `f(k, intrinsic_index, dq_k/dintrinsic)` for every non-zero entry.
    pub fn for_each(&self, mut f: impl FnMut(usize, usize, f64)) {
        for j in 0..self.n {
            for i in 0..self.n {
                let w = self.wx[i] * self.wy[j];
                let base = 4 + 2 * ((self.iy_start + j) * self.nx + self.ix_start + i);
                f(0, base, self.fxy[0] * w);
                f(1, base + 1, self.fxy[1] * w);
            }
        }
    }
}

impl SplineConfig {
    /// Knots per unit of stereographic `u`; the knot grid spans `fov_x_deg` horizontally.
    pub fn segments_per_u(&self) -> f64 {
        let extra = if self.order == 3 { 2.0 } else { 1.0 };
        let half = (self.fov_x_deg.to_radians() / 4.0).tan();
        (self.nx as f64 - 1.0 - extra) / (2.0 * 2.0 * half)
    }
}

/// Basis weights and their derivatives at offset `x` within a patch.
fn basis(order: u8, x: f64) -> ([f64; 4], [f64; 4]) {
    if order == 3 {
        let x2 = x * x;
        let x3 = x2 * x;
        let omx = 1.0 - x;
        (
            [
                omx * omx * omx / 6.0,
                (3.0 * x3 - 6.0 * x2 + 4.0) / 6.0,
                (-3.0 * x3 + 3.0 * x2 + 3.0 * x + 1.0) / 6.0,
                x3 / 6.0,
            ],
            [
                -0.5 * omx * omx,
                1.5 * x2 - 2.0 * x,
                -1.5 * x2 + x + 0.5,
                0.5 * x2,
            ],
        )
    } else {
        let a = 1.0 - 2.0 * x;
        let c = 1.0 + 2.0 * x;
        (
            [a * a / 8.0, 0.75 - x * x, c * c / 8.0, 0.0],
            [-0.5 * a, -2.0 * x, 0.5 * c, 0.0],
        )
    }
}

/// Patch start (first control point index) and offset within the patch along one axis.
fn locate(order: u8, i: f64, n: usize) -> (usize, f64) {
    // `as` saturates (NaN to 0), and the clamp keeps the patch inside the grid: outside it
    // mrcal extrapolates the edge polynomial.
    let i0 = if order == 3 {
        (i.floor() as i64).clamp(1, n as i64 - 3)
    } else {
        ((i + 0.5).floor() as i64).clamp(1, n as i64 - 2)
    };
    ((i0 - 1) as usize, i - i0 as f64)
}

/// `d(u) = u + δ(u)`, `dd/du`, and the control-point weights.
/// `spu` is `cfg.segments_per_u()`, hoisted out of per-point loops by the caller.
pub(super) fn distort(
    cfg: &SplineConfig,
    spu: f64,
    cp: &[f64],
    u: &Vector2<f64>,
) -> (Vector2<f64>, Matrix2<f64>, SplineGradient) {
    let ix = u.x * spu + (cfg.nx as f64 - 1.0) / 2.0;
    let iy = u.y * spu + (cfg.ny as f64 - 1.0) / 2.0;
    let (ix_start, x) = locate(cfg.order, ix, cfg.nx);
    let (iy_start, y) = locate(cfg.order, iy, cfg.ny);
    let (wx, dwx) = basis(cfg.order, x);
    let (wy, dwy) = basis(cfg.order, y);
    let n = if cfg.order == 3 { 4 } else { 3 };
    let mut delta = [0.0; 2];
    let mut ddelta_dx = [0.0; 2];
    let mut ddelta_dy = [0.0; 2];
    for j in 0..n {
        let row = (iy_start + j) * cfg.nx + ix_start;
        for i in 0..n {
            let c = &cp[2 * (row + i)..2 * (row + i) + 2];
            let w = wx[i] * wy[j];
            let wdx = dwx[i] * wy[j];
            let wdy = wx[i] * dwy[j];
            for k in 0..2 {
                delta[k] += w * c[k];
                ddelta_dx[k] += wdx * c[k];
                ddelta_dy[k] += wdy * c[k];
            }
        }
    }
    let d = Vector2::new(u.x + delta[0], u.y + delta[1]);
    let dd_du = Matrix2::new(
        1.0 + spu * ddelta_dx[0],
        spu * ddelta_dy[0],
        spu * ddelta_dx[1],
        1.0 + spu * ddelta_dy[1],
    );
    let grad = SplineGradient {
        ix_start,
        iy_start,
        n,
        nx: cfg.nx,
        wx,
        wy,
        fxy: [1.0, 1.0],
    };
    (d, dd_du, grad)
}
