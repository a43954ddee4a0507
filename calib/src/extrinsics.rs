//! Rigid transforms in mrcal's `rt` convention (docs/conventions.md, "Extrinsics"):
//! `rt = [r0 r1 r2 t0 t1 t2]`, Rodrigues rotation vector `r` then translation `t`,
//! mapping `x_to = R(r) x_from + t`. A camera's `rt_cam_ref` maps reference-frame points
//! into its camera frame.

use nalgebra::{Matrix3, Rotation3, Vector3};

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RigidTransform {
    pub rotation: Rotation3<f64>,
    pub translation: Vector3<f64>,
}

impl RigidTransform {
    pub fn identity() -> Self {
        Self {
            rotation: Rotation3::identity(),
            translation: Vector3::zeros(),
        }
    }

    /// From mrcal's six numbers: Rodrigues vector then translation.
    pub fn from_rt(rt: [f64; 6]) -> Self {
        Self {
            rotation: rotation_from_rodrigues(&Vector3::new(rt[0], rt[1], rt[2])),
            translation: Vector3::new(rt[3], rt[4], rt[5]),
        }
    }

    /// mrcal's six numbers. The Rodrigues vector is recovered to within a few ulps of the one
    /// `from_rt` was given (see `rodrigues_from_rotation`), so files round-trip.
    pub fn to_rt(&self) -> [f64; 6] {
        let r = rodrigues_from_rotation(self.rotation.matrix());
        let t = self.translation;
        [r.x, r.y, r.z, t.x, t.y, t.z]
    }

    /// Like `to_rt`, but when a Rodrigues vector within 4 ulps (per component) of `to_rt`'s
    /// makes `from_rt` rebuild this rotation bit for bit, returns that one: so a transform read
    /// from a file and written back reads again as exactly the same transform. Costs up to 729
    /// Rodrigues evaluations; meant for writers, not inner loops.
    pub fn to_rt_exact(&self) -> [f64; 6] {
        let rt = self.to_rt();
        let target = self.rotation.matrix();
        let rebuilds =
            |r: &[f64; 3]| rotation_from_rodrigues(&Vector3::from(*r)).matrix() == target;
        if rebuilds(&[rt[0], rt[1], rt[2]]) {
            return rt;
        }
        let step = |x: f64, k: i64| {
            let y = f64::from_bits((x.to_bits() as i64).wrapping_add(k) as u64);
            // Stepping across zero or into NaN is not a neighbour.
            (y.is_finite() && (y == 0.0 || x == 0.0 || y.signum() == x.signum())).then_some(y)
        };
        // Nearest candidates first.
        let mut offsets: Vec<[i64; 3]> = (-4..=4)
            .flat_map(|a| (-4..=4).flat_map(move |b| (-4..=4).map(move |c| [a, b, c])))
            .collect();
        offsets.sort_by_key(|o| o.iter().map(|v| v.abs()).sum::<i64>());
        for o in offsets {
            let (Some(a), Some(b), Some(c)) =
                (step(rt[0], o[0]), step(rt[1], o[1]), step(rt[2], o[2]))
            else {
                continue;
            };
            if rebuilds(&[a, b, c]) {
                return [a, b, c, rt[3], rt[4], rt[5]];
            }
        }
        rt
    }

    /// The `rt_cam_ref` of a camera at `centre` (reference frame) whose optical axis points at
    /// `target`, image rows level: camera x is `+y_ref × z`, camera y is `z × x`, so with the
    /// reference frame's +y pointing down the image's down is as close to it as the axis allows.
    /// Undefined when the axis is parallel to y.
    pub fn look_at(centre: &Vector3<f64>, target: &Vector3<f64>) -> Self {
        let z = (target - centre).normalize();
        let x = Vector3::y().cross(&z).normalize();
        let y = z.cross(&x);
        // Rows x, y, z: the reference-to-camera rotation.
        let rotation = Rotation3::from_matrix_unchecked(Matrix3::from_rows(&[
            x.transpose(),
            y.transpose(),
            z.transpose(),
        ]));
        Self {
            rotation,
            translation: -(rotation * centre),
        }
    }

    pub fn apply(&self, x: &Vector3<f64>) -> Vector3<f64> {
        self.rotation * x + self.translation
    }

    pub fn matrix(&self) -> Matrix3<f64> {
        *self.rotation.matrix()
    }

    pub fn inverse(&self) -> Self {
        let rinv = self.rotation.inverse();
        Self {
            rotation: rinv,
            translation: -(rinv * self.translation),
        }
    }

    /// `self ∘ other`: first `other`, then `self`.
    pub fn compose(&self, other: &Self) -> Self {
        Self {
            rotation: self.rotation * other.rotation,
            translation: self.rotation * other.translation + self.translation,
        }
    }
}

/// `R = I + sin(θ)/θ [r]x + (1 - cos(θ))/θ² [r]x²`, with series for tiny angles.
fn rotation_from_rodrigues(r: &Vector3<f64>) -> Rotation3<f64> {
    let th2 = r.norm_squared();
    let th = th2.sqrt();
    let (a, b) = if th < 1e-4 {
        (1.0 - th2 / 6.0, 0.5 - th2 / 24.0)
    } else {
        (th.sin() / th, (1.0 - th.cos()) / th2)
    };
    let k = r.cross_matrix();
    Rotation3::from_matrix_unchecked(Matrix3::identity() + k * a + k * k * b)
}

/// The rotation vector of `m`, accurate at every angle: `θ = atan2(|v|, (tr - 1)/2)` with `v`
/// the skew part (`sin θ` times the axis); near `θ = π`, where the skew part vanishes, the axis
/// comes from the symmetric part instead.
fn rodrigues_from_rotation(m: &Matrix3<f64>) -> Vector3<f64> {
    let v = Vector3::new(
        m[(2, 1)] - m[(1, 2)],
        m[(0, 2)] - m[(2, 0)],
        m[(1, 0)] - m[(0, 1)],
    ) * 0.5;
    let s = v.norm();
    let c = ((m.trace() - 1.0) * 0.5).clamp(-1.0, 1.0);
    let th = s.atan2(c);
    if c > -0.9 {
        // θ/sin θ, by series when θ is tiny.
        let f = if s < 1e-6 {
            1.0 + th * th / 6.0
        } else {
            th / s
        };
        return v * f;
    }
    // kk^T = (sym(m) - c I) / (1 - c); take the best-conditioned column.
    let sym = (m + m.transpose()) * 0.5 - Matrix3::identity() * c;
    let i = (0..3)
        .max_by(|&a, &b| sym[(a, a)].total_cmp(&sym[(b, b)]))
        .unwrap_or(0);
    let mut k = sym.column(i).into_owned() / (sym[(i, i)] * (1.0 - c)).sqrt().max(1e-300);
    k /= k.norm();
    if k.dot(&v) < 0.0 {
        k = -k;
    }
    k * th
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn look_at_puts_the_target_on_the_optical_axis_with_rows_level() {
        let (centre, target) = (Vector3::new(0.15, -0.02, 0.0), Vector3::new(0.0, 0.0, 0.6));
        let t = RigidTransform::look_at(&centre, &target);
        assert!(t.apply(&centre).norm() < 1e-15);
        let on_axis = t.apply(&target);
        assert!(on_axis.x.abs() < 1e-15 && on_axis.y.abs() < 1e-15 && on_axis.z > 0.0);
        // Camera x is perpendicular to the reference +y: image rows stay level.
        assert!(t.matrix().row(0)[1].abs() < 1e-15);
        assert!((t.matrix().determinant() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn rt_round_trip_and_inverse() {
        let rt = [0.1, -0.2, 0.3, 1.0, 2.0, -3.0];
        let t = RigidTransform::from_rt(rt);
        let back = t.to_rt();
        for (a, b) in rt.iter().zip(back.iter()) {
            assert!((a - b).abs() < 1e-12);
        }
        let x = Vector3::new(0.3, -0.7, 2.0);
        assert!(
            (t.rotation * x - Rotation3::from_scaled_axis(Vector3::new(0.1, -0.2, 0.3)) * x).norm()
                < 1e-15
        );
        let y = t.inverse().apply(&t.apply(&x));
        assert!((x - y).norm() < 1e-12);
    }

    #[test]
    fn rodrigues_round_trip_at_every_angle() {
        for r in [
            [1e-12, -2e-12, 3e-13],
            [0.01, -0.02, 0.03],
            [1.0, 2.0, -0.5],
            [3.0, 0.1, -0.2],
            [0.0, 0.0, std::f64::consts::PI - 1e-9],
            [2.2, -2.1, 0.3],
        ] {
            let back = RigidTransform::from_rt([r[0], r[1], r[2], 0.0, 0.0, 0.0]).to_rt();
            for i in 0..3 {
                let tol = 4.0 * f64::EPSILON * Vector3::from(r).norm();
                assert!((back[i] - r[i]).abs() <= tol, "{r:?} -> {back:?}");
            }
        }
    }

    #[test]
    fn exact_rt_rebuilds_the_same_rotation() {
        let mut exact = 0;
        let cases = [
            [0.01, -0.02, 0.03],
            [0.2, 0.1, -0.3],
            [1.0, 2.0, -0.5],
            [3.0, 0.1, -0.2],
            [1e-9, 0.0, 2e-9],
            [-0.7, 0.35, 0.123456789],
        ];
        for r in cases {
            let t = RigidTransform::from_rt([r[0], r[1], r[2], 1.0, 2.0, 3.0]);
            let back = RigidTransform::from_rt(t.to_rt_exact());
            if back == t {
                exact += 1;
            }
        }
        assert_eq!(exact, cases.len());
    }
}
