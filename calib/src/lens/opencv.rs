//! OpenCV's distortion as mrcal evaluates it for LENSMODEL_OPENCV4/5/8/12 (docs/conventions.md,
//! "Lens models"): rational radial, tangential and (OPENCV12) thin-prism terms applied to the
//! pinhole coordinate `u = p_xy / p_z`. Distortion layout `[k1 k2 p1 p2 k3 k4 k5 k6 s1 s2 s3 s4]`,
//! truncated to the model's count.

use nalgebra::{Matrix2, Vector2};

/// Returns `d(u)` and `dd/du`; reports `dd_k / d dist[j]` through `grad(k, j, value)`.
pub(super) fn distort(
    dist: &[f64],
    u: &Vector2<f64>,
    mut grad: impl FnMut(usize, usize, f64),
) -> (Vector2<f64>, Matrix2<f64>) {
    let n = dist.len();
    let at = |i: usize| if i < n { dist[i] } else { 0.0 };
    let (k1, k2, p1, p2, k3) = (at(0), at(1), at(2), at(3), at(4));
    let (k4, k5, k6) = (at(5), at(6), at(7));
    let (s1, s2, s3, s4) = (at(8), at(9), at(10), at(11));
    let (x, y) = (u.x, u.y);
    let r2 = x * x + y * y;
    let r4 = r2 * r2;
    let r6 = r4 * r2;
    let num = 1.0 + k1 * r2 + k2 * r4 + k3 * r6;
    let den = 1.0 + k4 * r2 + k5 * r4 + k6 * r6;
    let iden = 1.0 / den;
    let rad = num * iden;
    let dnum = k1 + 2.0 * k2 * r2 + 3.0 * k3 * r4;
    let dden = k4 + 2.0 * k5 * r2 + 3.0 * k6 * r4;
    let drad = (dnum * den - num * dden) * iden * iden;
    let xy2 = 2.0 * x * y;
    let d = Vector2::new(
        x * rad + p1 * xy2 + p2 * (r2 + 2.0 * x * x) + s1 * r2 + s2 * r4,
        y * rad + p1 * (r2 + 2.0 * y * y) + p2 * xy2 + s3 * r2 + s4 * r4,
    );
    let px = s1 + 2.0 * s2 * r2;
    let py = s3 + 2.0 * s4 * r2;
    let dd_du = Matrix2::new(
        rad + 2.0 * x * x * drad + 2.0 * p1 * y + 6.0 * p2 * x + 2.0 * x * px,
        2.0 * x * y * drad + 2.0 * p1 * x + 2.0 * p2 * y + 2.0 * y * px,
        2.0 * x * y * drad + 2.0 * p1 * x + 2.0 * p2 * y + 2.0 * x * py,
        rad + 2.0 * y * y * drad + 6.0 * p1 * y + 2.0 * p2 * x + 2.0 * y * py,
    );
    // Radial numerator terms k1 k2 k3 (indices 0 1 4), denominator k4 k5 k6 (5 6 7).
    let powers = [r2, r4, r6];
    for (i, &j) in [0usize, 1, 4].iter().enumerate() {
        if j < n {
            grad(0, j, x * powers[i] * iden);
            grad(1, j, y * powers[i] * iden);
        }
    }
    if n >= 8 {
        for (i, j) in [5usize, 6, 7].into_iter().enumerate() {
            let g = -num * powers[i] * iden * iden;
            grad(0, j, x * g);
            grad(1, j, y * g);
        }
    }
    grad(0, 2, xy2);
    grad(1, 2, r2 + 2.0 * y * y);
    grad(0, 3, r2 + 2.0 * x * x);
    grad(1, 3, xy2);
    if n >= 12 {
        grad(0, 8, r2);
        grad(0, 9, r4);
        grad(1, 10, r2);
        grad(1, 11, r4);
    }
    (d, dd_du)
}
