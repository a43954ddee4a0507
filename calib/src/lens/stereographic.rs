//! The stereographic map shared by LENSMODEL_STEREOGRAPHIC and the splined model
//! (docs/conventions.md, "Lens models"): `u = 2 p_xy / (|p| + p_z)`, i.e. `|u| = 2 tan(θ/2)`
//! for a point at angle θ off the optical axis.

use nalgebra::{Matrix2x3, Vector2, Vector3};

/// `u(p)` and `du/dp`.
pub(super) fn u_of_p(p: &Vector3<f64>) -> (Vector2<f64>, Matrix2x3<f64>) {
    let n = p.norm();
    let s = n + p.z;
    let is = 1.0 / s;
    let u = Vector2::new(2.0 * p.x * is, 2.0 * p.y * is);
    // ds/dp = p/n + e_z
    let inv_n = 1.0 / n;
    let ds = Vector3::new(p.x * inv_n, p.y * inv_n, p.z * inv_n + 1.0);
    let du_dp = Matrix2x3::new(
        2.0 * is - u.x * is * ds.x,
        -u.x * is * ds.y,
        -u.x * is * ds.z,
        -u.y * is * ds.x,
        2.0 * is - u.y * is * ds.y,
        -u.y * is * ds.z,
    );
    (u, du_dp)
}

/// The unit vector whose stereographic coordinate is `u`.
pub(super) fn p_of_u(u: &Vector2<f64>) -> Vector3<f64> {
    let n2 = u.norm_squared();
    let k = 1.0 / (4.0 + n2);
    Vector3::new(4.0 * u.x * k, 4.0 * u.y * k, (4.0 - n2) * k)
}
