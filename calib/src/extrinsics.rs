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
        let r = Vector3::new(rt[0], rt[1], rt[2]);
        Self {
            rotation: Rotation3::from_scaled_axis(r),
            translation: Vector3::new(rt[3], rt[4], rt[5]),
        }
    }

    pub fn to_rt(&self) -> [f64; 6] {
        let r = self.rotation.scaled_axis();
        let t = self.translation;
        [r.x, r.y, r.z, t.x, t.y, t.z]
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rt_round_trip_and_inverse() {
        let rt = [0.1, -0.2, 0.3, 1.0, 2.0, -3.0];
        let t = RigidTransform::from_rt(rt);
        let back = t.to_rt();
        for (a, b) in rt.iter().zip(back.iter()) {
            assert!((a - b).abs() < 1e-12);
        }
        let x = Vector3::new(0.3, -0.7, 2.0);
        let y = t.inverse().apply(&t.apply(&x));
        assert!((x - y).norm() < 1e-12);
    }
}
