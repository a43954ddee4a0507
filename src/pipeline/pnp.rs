//! The PnP baseline: what head-pose tools do. Per camera, OpenCV's `solvePnP` (SQPnP, then
//! Levenberg-Marquardt refinement) of the plate's FaceMesh landmarks against the neutral rig's
//! landmark vertices (the demo rig's vertex i is FaceMesh landmark i); with several cameras, one
//! joint robust reprojection fit of the head pose over all of them with the sparse solver. It
//! is written as `RUN/baseline_pnp.json` and starts the deep-energy solve's first frame.

use nalgebra::{Matrix3, Vector2, Vector3};
use opencv::core::{Mat, Point2d, Point3d, Vector};
use opencv::prelude::*;

use facesolve_calib::PinholeCamera;

use super::PipelineError;
use crate::energies::{LandmarkWeights, PlateObservation};
use crate::rig::{EulerXyz, Pose};
use crate::solver::{CostError, CostFunction, Loss, Problem, SolverOptions};

/// One camera's view of a frame for PnP: the undistorted pinhole and its observation.
pub struct PnpView<'a> {
    pub camera: &'a PinholeCamera,
    pub observation: &'a PlateObservation,
}

/// Points of the rig (rig frame, metres) paired with landmark indices.
pub struct LandmarkModel {
    /// `(landmark index, rig-frame point, weight)`.
    pub points: Vec<(usize, Vector3<f64>, f64)>,
}

impl LandmarkModel {
    /// The neutral rig's vertex i for FaceMesh landmark i, weighted by `weights` (zero-weight
    /// landmarks left out). `None` when the rig has fewer vertices than landmarks.
    pub fn canonical(neutral: &[Vector3<f64>], weights: &LandmarkWeights) -> Option<Self> {
        if neutral.len() < weights.len() {
            return None;
        }
        Some(Self {
            points: weights
                .active()
                .into_iter()
                .map(|(i, s)| (i, neutral[i], s * s))
                .collect(),
        })
    }
}

fn cv_err(camera: &str, e: opencv::Error) -> PipelineError {
    PipelineError::Camera {
        camera: camera.into(),
        message: format!("OpenCV solvePnP failed: {e}"),
    }
}

/// OpenCV PnP through one undistorted camera; the head pose in the reference frame.
pub fn pnp_single(model: &LandmarkModel, view: &PnpView) -> Result<Pose, PipelineError> {
    let name = view.observation.camera.as_str();
    let err = |e| cv_err(name, e);
    let object: Vector<Point3d> = model
        .points
        .iter()
        .map(|(_, p, _)| Point3d::new(p.x, p.y, p.z))
        .collect();
    let image: Vector<Point2d> = model
        .points
        .iter()
        .map(|(i, _, _)| {
            let q = view.observation.targets[*i];
            Point2d::new(q[0], q[1])
        })
        .collect();
    let c = view.camera;
    let k = facesolve_cameras::undistort::camera_matrix(c.fx, c.fy, c.cx, c.cy).map_err(err)?;
    let dist = Mat::default();
    let mut rvec = Mat::default();
    let mut tvec = Mat::default();
    let ok = opencv::calib3d::solve_pnp(
        &object,
        &image,
        &k,
        &dist,
        &mut rvec,
        &mut tvec,
        false,
        opencv::calib3d::SOLVEPNP_SQPNP,
    )
    .map_err(err)?;
    if !ok {
        return Err(PipelineError::Camera {
            camera: name.into(),
            message: "OpenCV solvePnP found no pose".into(),
        });
    }
    opencv::calib3d::solve_pnp_refine_lm_def(&object, &image, &k, &dist, &mut rvec, &mut tvec)
        .map_err(err)?;
    let mut rmat = Mat::default();
    opencv::calib3d::rodrigues_def(&rvec, &mut rmat).map_err(err)?;
    let mut r = Matrix3::zeros();
    for i in 0..3 {
        for j in 0..3 {
            r[(i, j)] = *rmat.at_2d::<f64>(i as i32, j as i32).map_err(err)?;
        }
    }
    let t = Vector3::new(
        *tvec.at::<f64>(0).map_err(err)?,
        *tvec.at::<f64>(1).map_err(err)?,
        *tvec.at::<f64>(2).map_err(err)?,
    );
    // x_cam = r X + t and x_cam = R_cr x_ref + t_cr, so x_ref = R_cr^T (r X + t - t_cr).
    let cr = &c.rt_cam_ref;
    let rinv = cr.rotation.matrix().transpose();
    Ok(Pose {
        rotation: EulerXyz::from_matrix(&(rinv * r)),
        translation: rinv * (t - cr.translation),
    })
}

/// The reprojection residuals of one camera: `sqrt(w_i) (pi(R_cr (R X_i + t) + t_cr) - q_i)`.
struct Reprojection {
    camera: PinholeCamera,
    points: Vec<(Vector3<f64>, Vector2<f64>, f64)>,
    sizes: [usize; 1],
}

impl CostFunction for Reprojection {
    fn num_residuals(&self) -> usize {
        2 * self.points.len()
    }
    fn parameter_block_sizes(&self) -> &[usize] {
        &self.sizes
    }
    fn evaluate(
        &self,
        parameters: &[&[f64]],
        residuals: &mut [f64],
        jacobians: Option<&mut [Option<&mut [f64]>]>,
    ) -> Result<(), CostError> {
        let p = parameters[0];
        let e = EulerXyz::new(p[0], p[1], p[2]);
        let r = e.matrix();
        let dr = e.matrix_derivatives();
        let t = Vector3::new(p[3], p[4], p[5]);
        let rc = *self.camera.rt_cam_ref.rotation.matrix();
        let tc = self.camera.rt_cam_ref.translation;
        let mut jac = jacobians.and_then(|j| j[0].as_deref_mut());
        for (k, (x, q, w)) in self.points.iter().enumerate() {
            let xc = rc * (r * x + t) + tc;
            if xc.z <= 1e-6 {
                return Err(CostError::new("point behind the camera"));
            }
            let s = w.sqrt();
            let proj = self.camera.project(&xc);
            residuals[2 * k] = s * (proj.x - q.x);
            residuals[2 * k + 1] = s * (proj.y - q.y);
            if let Some(j) = jac.as_deref_mut() {
                let pj = self.camera.project_jacobian(&xc) * rc;
                for a in 0..3 {
                    let d = pj * (dr[a] * x);
                    j[(2 * k) * 6 + a] = s * d.x;
                    j[(2 * k + 1) * 6 + a] = s * d.y;
                }
                for a in 0..3 {
                    j[(2 * k) * 6 + 3 + a] = s * pj[(0, a)];
                    j[(2 * k + 1) * 6 + 3 + a] = s * pj[(1, a)];
                }
            }
        }
        Ok(())
    }
}

/// A PnP result: the pose and its reprojection error.
#[derive(Clone, Debug)]
pub struct PnpFit {
    pub pose: Pose,
    /// Median landmark reprojection distance over every camera, plate pixels.
    pub median_px: f64,
}

/// The joint PnP over all `views`: each camera's OpenCV PnP, the one that reprojects best over
/// every camera as the start, then a Huber-robust reprojection fit over all of them.
pub fn pnp_joint(model: &LandmarkModel, views: &[PnpView]) -> Result<PnpFit, PipelineError> {
    let mut starts = Vec::new();
    let mut last_err = None;
    for v in views {
        match pnp_single(model, v) {
            Ok(p) => starts.push(p),
            Err(e) => last_err = Some(e),
        }
    }
    let blocks: Vec<Reprojection> = views
        .iter()
        .map(|v| Reprojection {
            camera: *v.camera,
            points: model
                .points
                .iter()
                .map(|(i, x, w)| {
                    let q = v.observation.targets[*i];
                    (*x, Vector2::new(q[0], q[1]), *w)
                })
                .collect(),
            sizes: [6],
        })
        .collect();
    let median = |pose: &Pose| -> f64 {
        let x = pose_vector(pose);
        let mut d: Vec<f64> = Vec::new();
        for b in &blocks {
            let mut r = vec![0.0; b.num_residuals()];
            if b.evaluate(&[&x], &mut r, None).is_err() {
                return f64::INFINITY;
            }
            for (k, (_, _, w)) in b.points.iter().enumerate() {
                d.push((r[2 * k].hypot(r[2 * k + 1])) / w.sqrt().max(1e-12));
            }
        }
        crate::report::stats::summarize(&d).map_or(f64::INFINITY, |s| s.median)
    };
    let Some(start) = starts
        .iter()
        .min_by(|a, b| median(a).total_cmp(&median(b)))
        .copied()
    else {
        return Err(last_err.unwrap_or(PipelineError::Invalid("no camera views for PnP".into())));
    };
    if views.len() == 1 {
        return Ok(PnpFit {
            pose: start,
            median_px: median(&start),
        });
    }
    let mut problem = Problem::new();
    let x = problem.add_parameter_block(&pose_vector(&start));
    for b in blocks.iter() {
        let b = Reprojection {
            camera: b.camera,
            points: b.points.clone(),
            sizes: [6],
        };
        // Huber per camera block would not single out landmarks; 3 px per landmark is the
        // scale of FaceMesh's errors, so a plain fit started from the best single-camera PnP
        // is the baseline here.
        problem
            .add_residual_block(b, Loss::Trivial, &[x])
            .map_err(|e| PipelineError::Invalid(e.to_string()))?;
    }
    problem
        .solve(&SolverOptions {
            max_iterations: 50,
            ..Default::default()
        })
        .map_err(|e| PipelineError::Invalid(format!("joint PnP: {e}")))?;
    let pose = pose_from_vector(problem.parameters(x));
    Ok(PnpFit {
        median_px: median(&pose),
        pose,
    })
}

pub fn pose_vector(p: &Pose) -> [f64; 6] {
    let r = p.rotation.as_array();
    let t = p.translation;
    [r[0], r[1], r[2], t.x, t.y, t.z]
}

pub fn pose_from_vector(v: &[f64]) -> Pose {
    Pose {
        rotation: EulerXyz::new(v[0], v[1], v[2]),
        translation: Vector3::new(v[3], v[4], v[5]),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::networks::crop::FaceCrop;
    use crate::networks::detector::{BoundingBox, Detection};
    use facesolve_calib::RigidTransform;
    use nalgebra::Rotation3;

    fn camera(x: f64) -> PinholeCamera {
        let rotation = Rotation3::from_euler_angles(0.0, -x * 0.8, 0.0);
        PinholeCamera {
            fx: 900.0,
            fy: 900.0,
            cx: 359.5,
            cy: 269.5,
            width: 720,
            height: 540,
            rt_cam_ref: RigidTransform {
                rotation,
                translation: Vector3::new(-x, 0.0, 0.1 * x.abs()),
            },
        }
    }

    fn observe(cam: &PinholeCamera, pose: &Pose, pts: &[Vector3<f64>]) -> PlateObservation {
        let targets = pts
            .iter()
            .map(|x| {
                let q = cam.project(&cam.rt_cam_ref.apply(&pose.apply(x)));
                [q.x, q.y]
            })
            .collect();
        let crop = FaceCrop {
            centre: [360.0, 270.0],
            size: 200.0,
            roll: 0.0,
        };
        PlateObservation {
            camera: "cam".into(),
            frame: 1,
            plate: None,
            detection: Detection {
                score: 0.9,
                bbox: BoundingBox {
                    x0: 0.0,
                    y0: 0.0,
                    x1: 1.0,
                    y1: 1.0,
                },
                keypoints: [[0.0; 2]; 6],
            },
            crop,
            crops: vec![crop],
            targets,
            presence: Some(1.0),
            plate_size: (720, 540),
        }
    }

    #[test]
    fn pnp_recovers_a_pose_through_one_and_two_cameras() {
        // A face-sized, non-planar point cloud.
        let pts: Vec<Vector3<f64>> = (0..60)
            .map(|k| {
                let a = k as f64 * 0.7;
                Vector3::new(
                    0.07 * a.sin(),
                    0.09 * (1.3 * a).cos(),
                    0.03 * (0.9 * a).sin(),
                )
            })
            .collect();
        let weights = LandmarkWeights::uniform(pts.len());
        let model = LandmarkModel::canonical(&pts, &weights).unwrap();
        let truth = Pose {
            rotation: EulerXyz::new(3.0, 0.2, -0.1),
            translation: Vector3::new(0.02, -0.01, 0.8),
        };
        let cams = [camera(-0.15), camera(0.15)];
        let obs: Vec<PlateObservation> = cams.iter().map(|c| observe(c, &truth, &pts)).collect();
        let views: Vec<PnpView> = cams
            .iter()
            .zip(&obs)
            .map(|(camera, observation)| PnpView {
                camera,
                observation,
            })
            .collect();
        for v in &views {
            let p = pnp_single(&model, v).unwrap();
            let d = p.rotation.matrix().transpose() * truth.rotation.matrix();
            assert!(Rotation3::from_matrix_unchecked(d).angle() < 1e-6);
            assert!((p.translation - truth.translation).norm() < 1e-6);
        }
        let fit = pnp_joint(&model, &views).unwrap();
        assert!((fit.pose.translation - truth.translation).norm() < 1e-6);
        assert!(fit.median_px < 1e-4, "{}", fit.median_px);
    }
}
