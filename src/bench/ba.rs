//! A bundle-adjustment-like synthetic problem: cameras (Rodrigues rotation r, translation t;
//! x_cam = R(r) X + t, as in docs/conventions.md "Extrinsics") observing 3-D points through a
//! pinhole of fixed focal length; 2-D reprojection residuals. Camera 0 is held constant.

use std::io::Write;

use nalgebra::{Matrix3, Vector3};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::solver::{CostError, CostFunction, Loss, ParameterBlockId, Problem};

#[derive(Clone, Debug)]
pub struct BaSpec {
    pub cameras: usize,
    pub points: usize,
    pub observations_per_point: usize,
    pub seed: u64,
}

pub struct BaData {
    pub spec: BaSpec,
    pub focal: f64,
    /// Initial (perturbed) camera parameters, 6 per camera.
    pub cameras: Vec<[f64; 6]>,
    /// Initial (perturbed) points.
    pub points: Vec<[f64; 3]>,
    /// (camera, point, u, v).
    pub observations: Vec<(usize, usize, f64, f64)>,
}

fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

fn rodrigues(r: &Vector3<f64>) -> Matrix3<f64> {
    let th = r.norm();
    let k = skew(r);
    if th < 1e-12 {
        return Matrix3::identity() + k;
    }
    Matrix3::identity() + k * (th.sin() / th) + k * k * ((1.0 - th.cos()) / (th * th))
}

/// Pixel of point `x` in camera `cam`, or `None` behind the camera.
fn project(cam: &[f64], x: &[f64], focal: f64) -> Option<[f64; 2]> {
    let r = Vector3::new(cam[0], cam[1], cam[2]);
    let p = rodrigues(&r) * Vector3::new(x[0], x[1], x[2]) + Vector3::new(cam[3], cam[4], cam[5]);
    (p.z > 0.0).then(|| [focal * p.x / p.z, focal * p.y / p.z])
}

impl BaData {
    pub fn generate(spec: &BaSpec) -> BaData {
        let mut rng = ChaCha8Rng::seed_from_u64(spec.seed);
        let mut u = move || rng.random::<f64>() * 2.0 - 1.0;
        let focal = 800.0;
        let mut true_cams = Vec::new();
        for _ in 0..spec.cameras {
            true_cams.push([
                0.2 * u(),
                0.2 * u(),
                0.2 * u(),
                0.5 * u(),
                0.5 * u(),
                6.0 + u(),
            ]);
        }
        let true_points: Vec<[f64; 3]> = (0..spec.points).map(|_| [u(), u(), u()]).collect();
        let mut observations = Vec::new();
        for (pi, p) in true_points.iter().enumerate() {
            let mut seen = Vec::new();
            while seen.len() < spec.observations_per_point.min(spec.cameras) {
                let c = (((u() + 1.0) * 0.5 * spec.cameras as f64) as usize).min(spec.cameras - 1);
                if !seen.contains(&c) {
                    seen.push(c);
                }
            }
            seen.sort_unstable();
            for c in seen {
                let q =
                    project(&true_cams[c], p, focal).expect("points lie in front of every camera");
                observations.push((c, pi, q[0] + 0.5 * u(), q[1] + 0.5 * u()));
            }
        }
        let cameras = true_cams
            .iter()
            .enumerate()
            .map(|(i, c)| {
                if i == 0 {
                    *c
                } else {
                    [
                        c[0] + 0.01 * u(),
                        c[1] + 0.01 * u(),
                        c[2] + 0.01 * u(),
                        c[3] + 0.05 * u(),
                        c[4] + 0.05 * u(),
                        c[5] + 0.05 * u(),
                    ]
                }
            })
            .collect();
        let points = true_points
            .iter()
            .map(|p| [p[0] + 0.05 * u(), p[1] + 0.05 * u(), p[2] + 0.05 * u()])
            .collect();
        BaData {
            spec: spec.clone(),
            focal,
            cameras,
            points,
            observations,
        }
    }

    /// Cameras first, then points; camera 0 constant.
    pub fn build(&self) -> (Problem, Vec<ParameterBlockId>, Vec<ParameterBlockId>) {
        let mut p = Problem::new();
        let cams: Vec<_> = self
            .cameras
            .iter()
            .map(|c| p.add_parameter_block(c))
            .collect();
        let pts: Vec<_> = self
            .points
            .iter()
            .map(|x| p.add_parameter_block(x))
            .collect();
        for &(c, i, u, v) in &self.observations {
            p.add_residual_block(
                Reprojection {
                    focal: self.focal,
                    u,
                    v,
                },
                Loss::Trivial,
                &[cams[c], pts[i]],
            )
            .expect("sizes match");
        }
        p.set_parameter_block_constant(cams[0])
            .expect("camera 0 exists");
        (p, cams, pts)
    }

    /// `ba cameras points observations focal`, cameras, points, then `cam point u v` rows.
    pub fn write(&self, out: &mut impl Write) -> std::io::Result<()> {
        writeln!(
            out,
            "ba {} {} {} {:.17e}",
            self.cameras.len(),
            self.points.len(),
            self.observations.len(),
            self.focal
        )?;
        for c in &self.cameras {
            let s: Vec<String> = c.iter().map(|v| format!("{v:.17e}")).collect();
            writeln!(out, "{}", s.join(" "))?;
        }
        for x in &self.points {
            writeln!(out, "{:.17e} {:.17e} {:.17e}", x[0], x[1], x[2])?;
        }
        for (c, i, u, v) in &self.observations {
            writeln!(out, "{c} {i} {u:.17e} {v:.17e}")?;
        }
        Ok(())
    }
}

/// Reprojection residual q(R(r)X + t) − (u, v).
struct Reprojection {
    focal: f64,
    u: f64,
    v: f64,
}

impl CostFunction for Reprojection {
    fn num_residuals(&self) -> usize {
        2
    }
    fn parameter_block_sizes(&self) -> &[usize] {
        &[6, 3]
    }
    fn evaluate(
        &self,
        p: &[&[f64]],
        res: &mut [f64],
        jac: Option<&mut [Option<&mut [f64]>]>,
    ) -> Result<(), CostError> {
        let cam = p[0];
        let r = Vector3::new(cam[0], cam[1], cam[2]);
        let x = Vector3::new(p[1][0], p[1][1], p[1][2]);
        let rot = rodrigues(&r);
        let xc = rot * x + Vector3::new(cam[3], cam[4], cam[5]);
        if xc.z <= 0.0 {
            return Err(CostError::new("point behind the camera"));
        }
        let f = self.focal;
        res[0] = f * xc.x / xc.z - self.u;
        res[1] = f * xc.y / xc.z - self.v;
        let Some(jac) = jac else { return Ok(()) };
        // dq/dx_cam
        let iz = 1.0 / xc.z;
        let dq = nalgebra::Matrix2x3::new(
            f * iz,
            0.0,
            -f * xc.x * iz * iz,
            0.0,
            f * iz,
            -f * xc.y * iz * iz,
        );
        if let Some(j) = jac[0].as_deref_mut() {
            // ∂(R X)/∂r = −R [X]× (r rᵀ + (Rᵀ − I)[r]×) / |r|² (Gallego & Yezzi 2015).
            let th2 = r.norm_squared();
            let drot = if th2 < 1e-16 {
                -skew(&x)
            } else {
                -rot * skew(&x)
                    * (r * r.transpose() + (rot.transpose() - Matrix3::identity()) * skew(&r))
                    / th2
            };
            let a = dq * drot;
            for k in 0..2 {
                for c in 0..3 {
                    j[k * 6 + c] = a[(k, c)];
                    j[k * 6 + 3 + c] = dq[(k, c)];
                }
            }
        }
        if let Some(j) = jac[1].as_deref_mut() {
            let a = dq * rot;
            for k in 0..2 {
                for c in 0..3 {
                    j[k * 3 + c] = a[(k, c)];
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::solver::cost::max_jacobian_error;

    #[test]
    fn reprojection_jacobians_match_finite_differences() {
        let cost = Reprojection {
            focal: 800.0,
            u: 10.0,
            v: -3.0,
        };
        for cam in [
            [0.1, -0.2, 0.15, 0.3, -0.1, 6.0],
            [1e-10, 0.0, 0.0, 0.0, 0.0, 5.0],
        ] {
            let x = [0.4, -0.3, 0.8];
            let e = max_jacobian_error(&cost, &[&cam, &x], 1e-7);
            assert!(e < 1e-4, "Jacobian error {e} px");
        }
    }

    #[test]
    fn small_bundle_adjustment_converges() {
        let d = BaData::generate(&BaSpec {
            cameras: 5,
            points: 60,
            observations_per_point: 3,
            seed: 4,
        });
        let (mut p, _, _) = d.build();
        let s = p.solve(&crate::solver::SolverOptions::default()).unwrap();
        // 0.5 px uniform noise: RMS about 0.29 px per coordinate at the optimum.
        let rms = (2.0 * s.final_cost / s.num_residuals as f64).sqrt();
        assert!(s.is_usable() && rms < 0.3, "rms {rms}\n{}", s.full_report());
        assert!(s.initial_cost > 10.0 * s.final_cost);
    }
}
