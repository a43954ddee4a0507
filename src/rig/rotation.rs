//! Euler angles of the rig's rotations (head pose and jaw), their derivatives, and conversions to
//! and from quaternions. The convention is stated in docs/conventions.md, section "Rig".

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

/// Rotation by Euler angles in radians: `R = Rz(z) * Ry(y) * Rx(x)`, i.e. about the fixed x axis
/// first, then the fixed y axis, then the fixed z axis (extrinsic x-y-z; the same matrix as
/// intrinsic z-y'-x''). This is nalgebra's `from_euler_angles(roll = x, pitch = y, yaw = z)`.
/// See docs/conventions.md, section "Rig".
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct EulerXyz {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

fn rx(a: f64) -> Matrix3<f64> {
    let (s, c) = a.sin_cos();
    Matrix3::new(1.0, 0.0, 0.0, 0.0, c, -s, 0.0, s, c)
}
fn ry(a: f64) -> Matrix3<f64> {
    let (s, c) = a.sin_cos();
    Matrix3::new(c, 0.0, s, 0.0, 1.0, 0.0, -s, 0.0, c)
}
fn rz(a: f64) -> Matrix3<f64> {
    let (s, c) = a.sin_cos();
    Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)
}
fn drx(a: f64) -> Matrix3<f64> {
    let (s, c) = a.sin_cos();
    Matrix3::new(0.0, 0.0, 0.0, 0.0, -s, -c, 0.0, c, -s)
}
fn dry(a: f64) -> Matrix3<f64> {
    let (s, c) = a.sin_cos();
    Matrix3::new(-s, 0.0, c, 0.0, 0.0, 0.0, -c, 0.0, -s)
}
fn drz(a: f64) -> Matrix3<f64> {
    let (s, c) = a.sin_cos();
    Matrix3::new(-s, -c, 0.0, c, -s, 0.0, 0.0, 0.0, 0.0)
}

impl EulerXyz {
    pub const ZERO: EulerXyz = EulerXyz {
        x: 0.0,
        y: 0.0,
        z: 0.0,
    };

    pub fn new(x: f64, y: f64, z: f64) -> Self {
        Self { x, y, z }
    }

    pub fn as_array(&self) -> [f64; 3] {
        [self.x, self.y, self.z]
    }

    pub fn from_array(a: [f64; 3]) -> Self {
        Self::new(a[0], a[1], a[2])
    }

    pub fn matrix(&self) -> Matrix3<f64> {
        rz(self.z) * ry(self.y) * rx(self.x)
    }

    /// `[dR/dx, dR/dy, dR/dz]`.
    pub fn matrix_derivatives(&self) -> [Matrix3<f64>; 3] {
        let (x, y, z) = (rx(self.x), ry(self.y), rz(self.z));
        [
            z * y * drx(self.x),
            z * dry(self.y) * x,
            drz(self.z) * y * x,
        ]
    }

    pub fn to_quaternion(&self) -> UnitQuaternion<f64> {
        UnitQuaternion::from_euler_angles(self.x, self.y, self.z)
    }

    /// The angles of a rotation, with `y` in `[-pi/2, pi/2]` and `x`, `z` in `(-pi, pi]`.
    /// At `|y| = pi/2` (gimbal lock) only `x - z` or `x + z` is determined; nalgebra sets one.
    pub fn from_quaternion(q: &UnitQuaternion<f64>) -> Self {
        let (x, y, z) = q.euler_angles();
        Self::new(x, y, z)
    }

    pub fn from_matrix(m: &Matrix3<f64>) -> Self {
        let r = Rotation3::from_matrix_unchecked(*m);
        let (x, y, z) = r.euler_angles();
        Self::new(x, y, z)
    }

    /// Rotates a vector: `R v`.
    pub fn rotate(&self, v: &Vector3<f64>) -> Vector3<f64> {
        self.matrix() * v
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_nalgebra_convention() {
        let e = EulerXyz::new(0.3, -0.7, 1.9);
        let ours = e.matrix();
        let theirs = Rotation3::from_euler_angles(0.3, -0.7, 1.9).into_inner();
        assert!((ours - theirs).norm() < 1e-14);
        // Extrinsic x then y then z: a vector is rotated about x first.
        let v = Vector3::new(0.2, 0.5, -1.0);
        let stepwise = Rotation3::from_axis_angle(&Vector3::z_axis(), 1.9)
            * (Rotation3::from_axis_angle(&Vector3::y_axis(), -0.7)
                * (Rotation3::from_axis_angle(&Vector3::x_axis(), 0.3) * v));
        assert!((ours * v - stepwise).norm() < 1e-14);
    }

    #[test]
    fn quaternion_round_trips() {
        let mut worst: f64 = 0.0;
        for i in 0..7 {
            for j in 0..7 {
                for k in 0..7 {
                    let e = EulerXyz::new(
                        -3.0 + i as f64 * 0.95,
                        -1.5 + j as f64 * 0.49,
                        -3.0 + k as f64 * 0.93,
                    );
                    let q = e.to_quaternion();
                    assert!((q.to_rotation_matrix().into_inner() - e.matrix()).norm() < 1e-12);
                    let back = EulerXyz::from_quaternion(&q);
                    // Angles agree away from gimbal lock; the rotation always agrees.
                    assert!((back.matrix() - e.matrix()).norm() < 1e-9);
                    if e.y.abs() < 1.4 {
                        for (a, b) in back.as_array().iter().zip(e.as_array()) {
                            worst = worst.max((a - b).abs());
                        }
                    }
                    let q2 = back.to_quaternion();
                    assert!(q.angle_to(&q2) < 1e-9);
                    let from_m = EulerXyz::from_matrix(&e.matrix());
                    assert!((from_m.matrix() - e.matrix()).norm() < 1e-9);
                }
            }
        }
        assert!(worst < 1e-9, "angle round trip error {worst}");
    }

    #[test]
    fn derivatives_match_central_differences() {
        let e = EulerXyz::new(0.4, -0.2, 2.5);
        let d = e.matrix_derivatives();
        let h = 1e-6;
        for (axis, da) in d.iter().enumerate() {
            let mut p = e.as_array();
            let mut m = e.as_array();
            p[axis] += h;
            m[axis] -= h;
            let fd =
                (EulerXyz::from_array(p).matrix() - EulerXyz::from_array(m).matrix()) / (2.0 * h);
            let rel = (fd - da).norm() / da.norm();
            assert!(rel < 1e-8, "axis {axis}: relative error {rel}");
        }
    }
}
