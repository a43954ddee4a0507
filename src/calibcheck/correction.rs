//! The correction of a moved camera: its 6-DOF extrinsic update fitted over a run of frames with
//! the other cameras held, by one sparse Dogleg problem: the update, and every frame's landmark
//! points (eliminated by the Schur solver), under the same robust loss and landmark weights as
//! the triangulation.
//!
//! The update `delta` maps the calibrated camera frame to the moved one, `x_moved = delta
//! x_calibrated`, so the corrected `rt_cam_ref` is `delta ∘ rt_cam_ref` (the convention of
//! `facesolve synth --knock`, docs/conventions.md "Synthetic shoots").

use facesolve_calib::{PinholeCamera, RigidTransform};
use nalgebra::Vector3;

use super::geometry::{View, triangulate_frame};
use crate::solver::{CostError, CostFunction, Loss, Problem, SolverOptions};

/// A landmark seen by the moved camera: residual of the point and the update.
struct MovedCost {
    camera: PinholeCamera,
    target: [f64; 2],
    scale: f64,
}

impl MovedCost {
    fn residual(&self, x: &[f64], d: &[f64]) -> Option<([f64; 2], RigidTransform, Vector3<f64>)> {
        let delta = RigidTransform::from_rt([d[0], d[1], d[2], d[3], d[4], d[5]]);
        let rt = delta.compose(&self.camera.rt_cam_ref);
        let pc = rt.apply(&Vector3::new(x[0], x[1], x[2]));
        if pc.z <= 1e-9 {
            return None;
        }
        let q = self.camera.project(&pc);
        Some((
            [
                (q.x - self.target[0]) * self.scale,
                (q.y - self.target[1]) * self.scale,
            ],
            rt,
            pc,
        ))
    }
}

impl CostFunction for MovedCost {
    fn num_residuals(&self) -> usize {
        2
    }
    fn parameter_block_sizes(&self) -> &[usize] {
        &[3, 6]
    }
    fn evaluate(
        &self,
        p: &[&[f64]],
        r: &mut [f64],
        jac: Option<&mut [Option<&mut [f64]>]>,
    ) -> Result<(), CostError> {
        let Some((res, rt, pc)) = self.residual(p[0], p[1]) else {
            return Err(CostError::new("point behind the camera"));
        };
        r.copy_from_slice(&res);
        let Some(jac) = jac else {
            return Ok(());
        };
        if let Some(j) = jac[0].as_deref_mut() {
            let d = self.camera.project_jacobian(&pc) * rt.matrix() * self.scale;
            for a in 0..2 {
                for b in 0..3 {
                    j[a * 3 + b] = d[(a, b)];
                }
            }
        }
        if let Some(j) = jac[1].as_deref_mut() {
            // Central differences: the update stays within a degree, where they are exact to
            // ~1e-9 of the residual, and only this block needs them.
            let h = 1e-7;
            let mut d = p[1].to_vec();
            for k in 0..6 {
                let d0 = d[k];
                d[k] = d0 + h;
                let Some((rp, _, _)) = self.residual(p[0], &d) else {
                    return Err(CostError::new("point behind the camera"));
                };
                d[k] = d0 - h;
                let Some((rm, _, _)) = self.residual(p[0], &d) else {
                    return Err(CostError::new("point behind the camera"));
                };
                d[k] = d0;
                for a in 0..2 {
                    j[a * 6 + k] = (rp[a] - rm[a]) / (2.0 * h);
                }
            }
        }
        Ok(())
    }
}

/// A held camera's residual of a point (the triangulation's cost with the point free).
struct HeldCost {
    camera: PinholeCamera,
    target: [f64; 2],
    scale: f64,
}

impl CostFunction for HeldCost {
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
        let pc = self
            .camera
            .rt_cam_ref
            .apply(&Vector3::new(p[0][0], p[0][1], p[0][2]));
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

/// Holds one linear combination of the update's six parameters at zero: with only two cameras
/// the moved camera's centre along the baseline (the scene's scale, i.e. the baseline's length,
/// is not observable from the images) and its turn about the normal of the epipolar plane
/// through the face (that turn moves the face along its epipolar lines, which a pair sees only
/// as a change of depth; docs/accuracy.md).
struct GaugeCost {
    direction: [f64; 6],
    stiffness: f64,
}

impl CostFunction for GaugeCost {
    fn num_residuals(&self) -> usize {
        1
    }
    fn parameter_block_sizes(&self) -> &[usize] {
        &[6]
    }
    fn evaluate(
        &self,
        p: &[&[f64]],
        r: &mut [f64],
        jac: Option<&mut [Option<&mut [f64]>]>,
    ) -> Result<(), CostError> {
        r[0] = self.stiffness * (0..6).map(|k| self.direction[k] * p[0][k]).sum::<f64>();
        if let Some(jac) = jac
            && let Some(j) = jac[0].as_deref_mut()
        {
            for (jk, dk) in j.iter_mut().zip(&self.direction) {
                *jk = self.stiffness * dk;
            }
        }
        Ok(())
    }
}

/// A soft prior on the update's translation, `t / sigma` (metres over metres): a knock moves
/// a camera by millimetres, and a small face far away cannot tell a sideways shift from a turn
/// (at 1 m, 2 mm looks like 0.11 degrees). Weak where the images decide, it settles the
/// direction they leave flat.
struct TranslationPrior {
    sigma: f64,
}

impl CostFunction for TranslationPrior {
    fn num_residuals(&self) -> usize {
        3
    }
    fn parameter_block_sizes(&self) -> &[usize] {
        &[6]
    }
    fn evaluate(
        &self,
        p: &[&[f64]],
        r: &mut [f64],
        jac: Option<&mut [Option<&mut [f64]>]>,
    ) -> Result<(), CostError> {
        for k in 0..3 {
            r[k] = p[0][3 + k] / self.sigma;
        }
        if let Some(jac) = jac
            && let Some(j) = jac[0].as_deref_mut()
        {
            j.fill(0.0);
            for k in 0..3 {
                j[k * 6 + 3 + k] = 1.0 / self.sigma;
            }
        }
        Ok(())
    }
}

/// A soft prior on the update's roll (its rotation about the camera's optical axis), `w_z /
/// sigma`: a small face gives a roll a short lever arm, so FaceMesh's view-dependent bias, not
/// the knock, decides the roll of an unconstrained fit (0.25-0.35 deg off the truth, with the
/// same residuals; docs/accuracy.md).
struct RollPrior {
    sigma: f64,
}

impl CostFunction for RollPrior {
    fn num_residuals(&self) -> usize {
        1
    }
    fn parameter_block_sizes(&self) -> &[usize] {
        &[6]
    }
    fn evaluate(
        &self,
        p: &[&[f64]],
        r: &mut [f64],
        jac: Option<&mut [Option<&mut [f64]>]>,
    ) -> Result<(), CostError> {
        r[0] = p[0][2] / self.sigma;
        if let Some(jac) = jac
            && let Some(j) = jac[0].as_deref_mut()
        {
            j.fill(0.0);
            j[2] = 1.0 / self.sigma;
        }
        Ok(())
    }
}

/// One frame's observations: per camera, its landmark targets when it saw the face.
pub type FrameTargets<'a> = Vec<Option<&'a [[f64; 2]]>>;

/// The fitted update and what it was fitted on.
#[derive(Clone, Debug)]
pub struct Fitted {
    pub delta: RigidTransform,
    pub frames_used: usize,
    pub iterations: usize,
}

/// Fits `moved`'s update over `frames`, the other cameras held, with the priors given
/// (translation: soft scale and hard bound, metres; roll: soft scale, radians). With two cameras the centre's
/// motion along the baseline is held (the gauge). `None` when no frame has the moved camera and
/// enough other views.
#[allow(clippy::too_many_arguments)]
pub fn fit_update(
    cameras: &[PinholeCamera],
    scales: &[f64],
    moved: usize,
    frames: &[FrameTargets],
    weights: &[f64],
    loss_scale: f64,
    translation_sigma_m: Option<f64>,
    translation_bound_m: Option<f64>,
    roll_sigma_rad: Option<f64>,
) -> Option<Fitted> {
    let mut problem = Problem::new();
    let delta = problem.add_parameter_block(&[0.0; 6]);
    let mut points = Vec::new();
    let mut used = 0;
    // The face's centre (reference frame) on the first usable frame: the two-camera gauge.
    let mut face_centre: Option<Vector3<f64>> = None;
    let others_needed = if cameras.len() >= 3 { 2 } else { 1 };
    for f in frames {
        let Some(moved_targets) = f[moved] else {
            continue;
        };
        let others: Vec<usize> = (0..cameras.len())
            .filter(|&c| c != moved && f[c].is_some())
            .collect();
        if others.len() < others_needed {
            continue;
        }
        // Start the points from the held cameras when they alone fix them, else from all.
        let start_from: Vec<usize> = if others.len() >= 2 {
            others.clone()
        } else {
            (0..cameras.len()).filter(|&c| f[c].is_some()).collect()
        };
        let views: Vec<View> = start_from
            .iter()
            .map(|&c| View {
                camera: &cameras[c],
                scale: scales[c],
                targets: f[c].expect("observed"),
            })
            .collect();
        let start = triangulate_frame(&views, weights, loss_scale);
        used += 1;
        if face_centre.is_none() {
            let pts: Vec<Vector3<f64>> = start.points.iter().flatten().copied().collect();
            if !pts.is_empty() {
                face_centre = Some(pts.iter().sum::<Vector3<f64>>() / pts.len() as f64);
            }
        }
        for (i, p) in start.points.iter().enumerate() {
            let Some(p) = p else { continue };
            let w = weights[i];
            if w <= 0.0 {
                continue;
            }
            let b = problem.add_parameter_block(p.as_slice());
            points.push(b);
            let mut add = |cost: Box<dyn CostFunction>, blocks: &[_]| {
                if let Ok(id) =
                    problem.add_boxed_residual_block(cost, Loss::Cauchy(loss_scale), blocks)
                {
                    let _ = problem.set_residual_weight(id, w);
                }
            };
            add(
                Box::new(MovedCost {
                    camera: cameras[moved],
                    target: moved_targets[i],
                    scale: scales[moved],
                }),
                &[b, delta],
            );
            for &c in &others {
                add(
                    Box::new(HeldCost {
                        camera: cameras[c],
                        target: f[c].expect("observed")[i],
                        scale: scales[c],
                    }),
                    &[b],
                );
            }
        }
    }
    if used == 0 {
        return None;
    }
    if let Some(b) = translation_bound_m.filter(|b| b.is_finite() && *b >= 0.0) {
        let inf = f64::INFINITY;
        problem
            .set_bounds(
                delta,
                &[-inf, -inf, -inf, -b, -b, -b],
                &[inf, inf, inf, b, b, b],
            )
            .ok()?;
    }
    if let Some(sigma) = roll_sigma_rad.filter(|s| *s > 0.0 && s.is_finite()) {
        let _ = problem.add_residual_block(RollPrior { sigma }, Loss::Trivial, &[delta]);
    }
    if let Some(sigma) = translation_sigma_m.filter(|s| *s > 0.0) {
        let _ = problem.add_residual_block(TranslationPrior { sigma }, Loss::Trivial, &[delta]);
    }
    if cameras.len() == 2 {
        let held = 1 - moved;
        // The held camera's centre in the moved camera's frame.
        let centre = cameras[moved]
            .rt_cam_ref
            .apply(&cameras[held].rt_cam_ref.inverse().translation);
        if centre.norm() > 0.0 {
            let c = centre.normalize();
            let _ = problem.add_residual_block(
                GaugeCost {
                    direction: [0.0, 0.0, 0.0, c.x, c.y, c.z],
                    stiffness: 1e5,
                },
                Loss::Trivial,
                &[delta],
            );
            // The turn about the epipolar plane's normal (moved camera frame): the plane
            // through both centres and the face.
            if let Some(x) = face_centre {
                let normal = centre.cross(&cameras[moved].rt_cam_ref.apply(&x));
                if normal.norm() > 0.0 {
                    let nn = normal.normalize();
                    let _ = problem.add_residual_block(
                        GaugeCost {
                            direction: [nn.x, nn.y, nn.z, 0.0, 0.0, 0.0],
                            stiffness: 1e5,
                        },
                        Loss::Trivial,
                        &[delta],
                    );
                }
            }
        }
    }
    problem.set_elimination_group(&points).ok()?;
    let options = SolverOptions {
        max_iterations: 50,
        ..Default::default()
    };
    let summary = problem.solve(&options).ok()?;
    let d = problem.parameters(delta);
    Some(Fitted {
        delta: RigidTransform::from_rt([d[0], d[1], d[2], d[3], d[4], d[5]]),
        frames_used: used,
        iterations: summary.num_iterations(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calibcheck::geometry::project;
    use crate::solver::cost::max_jacobian_error;

    fn cams() -> Vec<PinholeCamera> {
        let t = Vector3::new(0.0, 0.0, 1.0);
        [
            (Vector3::new(-0.15, 0.0, 0.0), 900.0),
            (Vector3::new(0.15, -0.02, 0.0), 900.0),
            (Vector3::new(0.0, -0.25, 0.2), 500.0),
        ]
        .iter()
        .map(|(c, f)| PinholeCamera::centred(720, 540, *f, RigidTransform::look_at(c, &t)))
        .collect()
    }

    #[test]
    fn the_update_of_a_knocked_camera_is_recovered_and_its_jacobian_is_right() {
        let cameras = cams();
        let knock = RigidTransform {
            rotation: nalgebra::Rotation3::from_axis_angle(
                &nalgebra::Unit::new_normalize(Vector3::new(0.3, 1.0, -0.2)),
                0.25f64.to_radians(),
            ),
            translation: Vector3::new(0.0012, -0.0009, 0.0013),
        };
        let mut seen = cameras.clone();
        seen[1].rt_cam_ref = knock.compose(&cameras[1].rt_cam_ref);
        // Five frames of a 60-point "face" moving about.
        let targets: Vec<Vec<Vec<[f64; 2]>>> = (0..5)
            .map(|f| {
                let pts: Vec<Vector3<f64>> = (0..60)
                    .map(|i| {
                        let t = i as f64 * 0.41 + f as f64;
                        Vector3::new(
                            0.06 * t.sin() + 0.02 * f as f64,
                            0.08 * (1.3 * t).cos(),
                            0.95 + 0.05 * (0.7 * t).sin() + 0.03 * f as f64,
                        )
                    })
                    .collect();
                seen.iter()
                    .map(|c| {
                        pts.iter()
                            .map(|p| {
                                let q = project(c, &c.rt_cam_ref, p).unwrap();
                                [q.x, q.y]
                            })
                            .collect()
                    })
                    .collect()
            })
            .collect();
        let frames: Vec<FrameTargets> = targets
            .iter()
            .map(|f| f.iter().map(|t| Some(t.as_slice())).collect())
            .collect();
        let fit = fit_update(
            &cameras, &[1.0; 3], 1, &frames, &[1.0; 60], 3.0, None, None, None,
        )
        .unwrap();
        let err = (fit.delta.rotation.inverse() * knock.rotation)
            .angle()
            .to_degrees();
        assert!(err < 1e-4, "rotation off by {err} deg");
        assert!((fit.delta.translation - knock.translation).norm() < 1e-6);
        let cost = MovedCost {
            camera: cameras[1],
            target: [300.0, 200.0],
            scale: 0.8,
        };
        let x = [0.01, 0.02, 1.0];
        let d = [0.001, -0.002, 0.003, 0.001, 0.0, -0.002];
        assert!(max_jacobian_error(&cost, &[&x, &d], 1e-6) < 1e-4);
    }
}
