//! Spherical-harmonics lighting of a Lambertian surface (Ramamoorthi and Hanrahan 2001, "An
//! efficient representation for irradiance environment maps"). Basis order, normalisation and the
//! shading formula: docs/conventions.md, section "Rendering".

use std::f64::consts::PI;

use nalgebra::Vector3;

pub const SH_COUNT: usize = 9;

// Real SH normalisation constants for bands 0..2.
const Y0: f64 = 0.282_094_791_773_878_1; // 1 / (2 sqrt(pi))
const Y1: f64 = 0.488_602_511_902_919_9; // sqrt(3 / (4 pi))
const Y2: f64 = 1.092_548_430_592_079_2; // sqrt(15 / (4 pi))
const Y20: f64 = 0.315_391_565_252_52; // sqrt(5 / (16 pi))
const Y22: f64 = 0.546_274_215_296_039_6; // sqrt(15 / (16 pi))

/// Cosine-lobe convolution per band divided by pi: A_l / pi with A = (pi, 2 pi / 3, pi / 4).
const LOBE: [f64; SH_COUNT] = [
    1.0,
    2.0 / 3.0,
    2.0 / 3.0,
    2.0 / 3.0,
    0.25,
    0.25,
    0.25,
    0.25,
    0.25,
];

/// Real spherical harmonics `Y_j(n)`, `j = l^2 + l + m`: Y00, Y1-1 (y), Y10 (z), Y11 (x),
/// Y2-2 (xy), Y2-1 (yz), Y20 (3z^2-1), Y21 (xz), Y22 (x^2-y^2). `n` must be unit length.
#[inline]
pub fn sh_basis(n: &Vector3<f64>) -> [f64; SH_COUNT] {
    let (x, y, z) = (n.x, n.y, n.z);
    [
        Y0,
        Y1 * y,
        Y1 * z,
        Y1 * x,
        Y2 * x * y,
        Y2 * y * z,
        Y20 * (3.0 * z * z - 1.0),
        Y2 * x * z,
        Y22 * (x * x - y * y),
    ]
}

/// Gradient of each basis polynomial with respect to `n` (not projected onto the sphere).
#[cfg(test)]
fn sh_basis_gradient(n: &Vector3<f64>) -> [[f64; 3]; SH_COUNT] {
    let (x, y, z) = (n.x, n.y, n.z);
    [
        [0.0, 0.0, 0.0],
        [0.0, Y1, 0.0],
        [0.0, 0.0, Y1],
        [Y1, 0.0, 0.0],
        [Y2 * y, Y2 * x, 0.0],
        [0.0, Y2 * z, Y2 * y],
        [0.0, 0.0, 6.0 * Y20 * z],
        [Y2 * z, 0.0, Y2 * x],
        [2.0 * Y22 * x, -2.0 * Y22 * y, 0.0],
    ]
}

/// Radiance transfer of a unit-albedo Lambertian surface with normal `n`: outgoing radiance
/// = sum_j L_j * transfer_j(n), i.e. (A_l / pi) Y_j(n).
#[inline]
pub fn sh_transfer(n: &Vector3<f64>) -> [f64; SH_COUNT] {
    let y = sh_basis(n);
    std::array::from_fn(|j| LOBE[j] * y[j])
}

/// `ShLighting::shade` folded into one quadratic per channel in the unit normal's components,
/// `k . (1, y, z, x, xy, yz, z^2, xz, x^2 - y^2)`: the same value with a third of the products,
/// for the per-pixel shading of renders and their derivative passes.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub(crate) struct ShadePolynomial {
    k: [[f64; 3]; SH_COUNT],
}

impl ShadePolynomial {
    pub fn new(lighting: &ShLighting) -> Self {
        const NORM: [f64; SH_COUNT] = [Y0, Y1, Y1, Y1, Y2, Y2, Y20, Y2, Y22];
        let mut k = [[0.0; 3]; SH_COUNT];
        for (j, lj) in lighting.coefficients.iter().enumerate() {
            for c in 0..3 {
                k[j][c] = lj[c] * LOBE[j] * NORM[j];
            }
        }
        // Y20 is 3 z^2 - 1: its constant goes to the first term, the z^2 term takes 3.
        for c in 0..3 {
            k[0][c] -= k[6][c];
            k[6][c] *= 3.0;
        }
        Self { k }
    }

    #[inline]
    pub fn shade(&self, n: &Vector3<f64>) -> [f64; 3] {
        let (x, y, z) = (n.x, n.y, n.z);
        let m = [1.0, y, z, x, x * y, y * z, z * z, x * z, x * x - y * y];
        let mut out = self.k[0];
        for j in 1..SH_COUNT {
            for c in 0..3 {
                out[c] += self.k[j][c] * m[j];
            }
        }
        out
    }

    /// `shade(n)` and its gradient per channel with respect to `n` as a polynomial (not
    /// projected onto the sphere), as `ShLighting::shade_with_gradient`.
    #[inline]
    pub fn shade_with_gradient(&self, n: &Vector3<f64>) -> ([f64; 3], [[f64; 3]; 3]) {
        let (x, y, z) = (n.x, n.y, n.z);
        let k = &self.k;
        let shade = self.shade(n);
        let grad = std::array::from_fn(|c| {
            [
                k[3][c] + k[4][c] * y + k[7][c] * z + 2.0 * k[8][c] * x,
                k[1][c] + k[4][c] * x + k[5][c] * z - 2.0 * k[8][c] * y,
                k[2][c] + k[5][c] * y + 2.0 * k[6][c] * z + k[7][c] * x,
            ]
        });
        (shade, grad)
    }
}

/// Incoming radiance as 9 SH coefficients per linear-RGB channel, `coefficients[j][channel]`,
/// in the reference frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ShLighting {
    pub coefficients: [[f64; 3]; SH_COUNT],
}

impl ShLighting {
    /// Uniform environment of the given radiance: a unit albedo renders as `radiance`.
    pub fn uniform(radiance: [f64; 3]) -> Self {
        let mut coefficients = [[0.0; 3]; SH_COUNT];
        coefficients[0] = radiance.map(|r| r / Y0);
        Self { coefficients }
    }

    /// An ambient term plus a linear lobe towards `towards_light` (reference frame):
    /// radiance(w) = ambient + directional * max-free linear term (towards . w). The band-1 term
    /// is what a distant light contributes to first order.
    pub fn ambient_and_linear(
        ambient: [f64; 3],
        directional: [f64; 3],
        towards_light: Vector3<f64>,
    ) -> Self {
        let d = towards_light.normalize();
        let mut l = Self::uniform(ambient);
        // radiance b (d . w) projects to band 1 with coefficient b sqrt(4 pi / 3) d_component.
        let k = (4.0 * PI / 3.0).sqrt();
        for c in 0..3 {
            l.coefficients[1][c] = directional[c] * k * d.y;
            l.coefficients[2][c] = directional[c] * k * d.z;
            l.coefficients[3][c] = directional[c] * k * d.x;
        }
        l
    }

    /// Shading factor per channel: outgoing radiance of a unit-albedo surface (E / pi).
    #[inline]
    pub fn shade(&self, n: &Vector3<f64>) -> [f64; 3] {
        let t = sh_transfer(n);
        let mut out = [0.0; 3];
        for (tj, lj) in t.iter().zip(&self.coefficients) {
            for c in 0..3 {
                out[c] += tj * lj[c];
            }
        }
        out
    }

    /// Irradiance E(n) (W/m^2 per unit radiance), pi times `shade`.
    pub fn irradiance(&self, n: &Vector3<f64>) -> [f64; 3] {
        self.shade(n).map(|s| s * PI)
    }

    /// `shade(n)` and its gradient per channel with respect to the unit normal, as a polynomial
    /// in n (the caller projects onto the tangent plane), from the basis: the reference the
    /// renderer's `ShadePolynomial` is tested against.
    #[cfg(test)]
    pub(crate) fn shade_with_gradient(&self, n: &Vector3<f64>) -> ([f64; 3], [[f64; 3]; 3]) {
        let t = sh_transfer(n);
        let g = sh_basis_gradient(n);
        let mut out = [0.0; 3];
        let mut grad = [[0.0; 3]; 3];
        for j in 0..SH_COUNT {
            for c in 0..3 {
                let l = self.coefficients[j][c];
                out[c] += t[j] * l;
                let lg = l * LOBE[j];
                for a in 0..3 {
                    grad[c][a] += lg * g[j][a];
                }
            }
        }
        (out, grad)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Fibonacci-sphere quadrature of f over the unit sphere.
    fn integrate(f: impl Fn(&Vector3<f64>) -> f64) -> f64 {
        let n = 200_000;
        let golden = PI * (3.0 - 5f64.sqrt());
        let mut s = 0.0;
        for i in 0..n {
            let z = 1.0 - (2.0 * i as f64 + 1.0) / n as f64;
            let r = (1.0 - z * z).sqrt();
            let phi = golden * i as f64;
            s += f(&Vector3::new(r * phi.cos(), r * phi.sin(), z));
        }
        s * 4.0 * PI / n as f64
    }

    #[test]
    fn folded_polynomial_shades_as_the_basis_does() {
        let lighting = ShLighting {
            coefficients: std::array::from_fn(|j| {
                [
                    0.3 + 0.1 * j as f64,
                    -0.2 + 0.05 * j as f64,
                    0.7 - 0.08 * j as f64,
                ]
            }),
        };
        let folded = ShadePolynomial::new(&lighting);
        for (theta, phi) in [(0.3, 0.2), (1.2, -2.0), (2.5, 1.0), (0.0, 0.0), (1.6, 3.1)] {
            let n = Vector3::new(
                f64::sin(theta) * f64::cos(phi),
                f64::sin(theta) * f64::sin(phi),
                f64::cos(theta),
            );
            let (a, b) = (lighting.shade(&n), folded.shade(&n));
            let ((_, ga), (_, gb)) = (
                lighting.shade_with_gradient(&n),
                folded.shade_with_gradient(&n),
            );
            for c in 0..3 {
                assert!((a[c] - b[c]).abs() < 1e-14, "{a:?} {b:?} at {n:?}");
                for i in 0..3 {
                    assert!(
                        (ga[c][i] - gb[c][i]).abs() < 1e-14,
                        "{ga:?} {gb:?} at {n:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn basis_is_orthonormal() {
        for a in 0..SH_COUNT {
            for b in 0..SH_COUNT {
                let v = integrate(|n| sh_basis(n)[a] * sh_basis(n)[b]);
                let want = if a == b { 1.0 } else { 0.0 };
                assert!((v - want).abs() < 1e-4, "<Y{a}, Y{b}> = {v}");
            }
        }
    }

    #[test]
    fn gradient_matches_finite_differences() {
        let l = ShLighting {
            coefficients: std::array::from_fn(|j| [0.3 + j as f64 * 0.1, -0.2 * j as f64, 0.05]),
        };
        let n = Vector3::new(0.3, -0.5, 0.7);
        let (_, g) = l.shade_with_gradient(&n);
        let h = 1e-6;
        for a in 0..3 {
            let mut e = Vector3::zeros();
            e[a] = h;
            let (p, _) = l.shade_with_gradient(&(n + e));
            let (m, _) = l.shade_with_gradient(&(n - e));
            for c in 0..3 {
                let fd = (p[c] - m[c]) / (2.0 * h);
                assert!((fd - g[c][a]).abs() < 1e-8, "{fd} vs {}", g[c][a]);
            }
        }
    }

    /// Irradiance of an environment with bands 0..2 only is exact: compare with Funk-Hecke.
    #[test]
    fn irradiance_matches_closed_form() {
        let d = Vector3::new(0.2, -0.4, 0.9).normalize();
        let e = Vector3::new(-0.7, 0.1, 0.3).normalize();
        let (a, b, c) = (0.8, 0.5, 0.3);
        let radiance =
            |w: &Vector3<f64>| a + b * d.dot(w) + c * 0.5 * (3.0 * e.dot(w).powi(2) - 1.0);
        let mut coefficients = [[0.0; 3]; SH_COUNT];
        for (j, cj) in coefficients.iter_mut().enumerate() {
            let v = integrate(|w| radiance(w) * sh_basis(w)[j]);
            *cj = [v; 3];
        }
        let l = ShLighting { coefficients };
        for n in [
            Vector3::z(),
            Vector3::new(1.0, 2.0, -0.5).normalize(),
            -d,
            e,
        ] {
            let want = PI * a
                + 2.0 * PI / 3.0 * b * d.dot(&n)
                + PI / 4.0 * c * 0.5 * (3.0 * e.dot(&n).powi(2) - 1.0);
            let got = l.irradiance(&n)[0];
            assert!((got - want).abs() < 1e-4, "{got} vs {want}");
        }
        let u = ShLighting::uniform([2.0, 1.0, 0.5]);
        assert!((u.shade(&Vector3::x())[0] - 2.0).abs() < 1e-12);
    }
}
