//! The optical-flow block of one camera and one pair of frames (Bao et al. Sec. 6, on the
//! analytic render flow): points of the rig's surface that the camera sees at frame `a`'s
//! parameters are carried by the plate flow `F*(a -> b)` to where frame `b`'s plate shows them,
//! and the block asks frame `b`'s parameters to project them there:
//! `r_k = (pi(X_k(p_b)) - (u_k + F*(u_k))) / sigma` with `u_k = pi(X_k(p_a))`, 2 residuals per
//! point, `X_k` a fixed triangle and barycentric weights of the rig's surface.
//!
//! This is the paper's flow energy `F*(a -> b) - F(p_a -> p_b)` with the render flow taken as
//! the motion field of the visible surface (exact and differentiable through the rig's vertex
//! tangents and the pinhole) instead of a flow network run on two renders: where the plate flow
//! is right the two agree, and this one costs no render per evaluation.
//!
//! Which points: front-facing to the camera by `min_cos`, in front of the depth buffer at
//! `p_a`, on the skin, and with a plate flow that its backward flow `F*(b -> a)` brings back
//! to within `max_inconsistency_px`. That forward-backward check drops what the flow cannot
//! follow: a hand passing over the face (its edge and whatever it uncovers), the lips parting.
//! What is left of outliers is bounded by the robust loss.
//!
//! Jacobian: rig parameter -> point (vertex tangents, interpolated with the point's weights)
//! -> pixel (the pinhole's projection Jacobian), through the robust map; exact for the
//! residual as computed.

use std::sync::Arc;

use facesolve_calib::PinholeCamera;
use nalgebra::{Vector2, Vector3};

use super::EnergyError;
use super::blocks::{
    Appearance, RigBlocks, check_blocks, check_parameter_sizes, posed_rig, robust_map,
    split_columns, triangle_grid,
};
use crate::networks::flow::FlowField;
use crate::render::{Background, MeshTopology, Renderer, Scene};
use crate::rig::{Rig, RigParams, Surface};
use crate::solver::{CostError, CostFunction, Loss};

/// How the block picks and weighs its points.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FlowOptions {
    /// Pixels between neighbouring points in the camera at frame `a`.
    pub spacing_px: f64,
    /// Flow error (pixels) worth one unit of residual.
    pub sigma_px: f64,
    /// A triangle is used only if its normal is within `acos(min_cos)` of the direction to the
    /// camera: flow at grazing angles mixes the face with what lies behind its silhouette.
    pub min_cos: f64,
    /// How far (metres) a point may lie behind the depth buffer's surface and still count as
    /// seen.
    pub depth_tolerance_m: f64,
    /// Largest forward-backward disagreement of the plate flow (pixels) a point may have.
    pub max_inconsistency_px: f64,
    /// Points whose start or end lies nearer the image border than this (pixels) are left
    /// out: flow engines are least reliable there.
    pub border_px: f64,
    /// Only triangles whose vertices all have a jaw skinning weight at most this (1: every
    /// triangle): below 1, the points move with the head alone, which is what a fit of the
    /// head pose should see when the jaw's own motion is not known (an infilled frame, whose
    /// lower face a hand may hide while its flow follows the hand).
    pub max_jaw_weight: f64,
}

impl Default for FlowOptions {
    fn default() -> Self {
        FlowOptions {
            spacing_px: 3.0,
            sigma_px: 1.0,
            min_cos: 0.4,
            depth_tolerance_m: 0.003,
            max_inconsistency_px: 0.75,
            border_px: 4.0,
            max_jaw_weight: 1.0,
        }
    }
}

/// A point of the rig's surface and where frame `b`'s plate shows it.
#[derive(Clone, Copy, Debug)]
struct FlowPoint {
    triangle: usize,
    bary: [f64; 3],
    target: Vector2<f64>,
}

/// Bilinear sample of a flow field at pixel `(x, y)` (pixel centres at integers), `None`
/// outside it.
pub fn sample_flow(field: &FlowField, x: f64, y: f64) -> Option<Vector2<f64>> {
    if !(x >= 0.0 && y >= 0.0) {
        return None;
    }
    let (w, h) = (field.width, field.height);
    let (x0, y0) = (x.floor() as usize, y.floor() as usize);
    if x0 + 1 >= w || y0 + 1 >= h {
        return None;
    }
    let (fx, fy) = (x - x0 as f64, y - y0 as f64);
    let at = |xi: usize, yi: usize| {
        let v = field.data[yi * w + xi];
        Vector2::new(v[0] as f64, v[1] as f64)
    };
    Some(
        at(x0, y0) * ((1.0 - fx) * (1.0 - fy))
            + at(x0 + 1, y0) * (fx * (1.0 - fy))
            + at(x0, y0 + 1) * ((1.0 - fx) * fy)
            + at(x0 + 1, y0 + 1) * (fx * fy),
    )
}

/// The flow energy of one camera between frames `a` and `b`, as a residual block over frame
/// `b`'s parameters.
pub struct FlowBlock {
    rig: Arc<Rig>,
    camera: PinholeCamera,
    points: Vec<FlowPoint>,
    blocks: RigBlocks,
    sizes: Vec<usize>,
    base: RigParams,
    sigma_px: f64,
    loss: Loss,
    scale: f64,
    label: (String, i64),
}

impl FlowBlock {
    /// Points seen by `camera` at `from` (frame `a`'s parameters), carried by `forward`
    /// (`F*(a -> b)`, undistorted plate pixels) and checked against `backward`
    /// (`F*(b -> a)`). `base` supplies frame `b`'s parameters that `blocks` do not hold.
    /// `appearance` is used only for the visibility render. `label`: the camera and frame `b`.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        rig: Arc<Rig>,
        topology: &MeshTopology,
        appearance: &Appearance,
        camera: PinholeCamera,
        from: &RigParams,
        forward: &FlowField,
        backward: &FlowField,
        blocks: RigBlocks,
        base: RigParams,
        options: &FlowOptions,
        label: (String, i64),
    ) -> Result<Self, EnergyError> {
        let invalid = |message: String| EnergyError::Invalid {
            camera: label.0.clone(),
            frame: label.1,
            message,
        };
        let size = (camera.width as usize, camera.height as usize);
        for (name, f) in [("forward", forward), ("backward", backward)] {
            if (f.width, f.height) != size {
                return Err(invalid(format!(
                    "the {name} flow is {}x{}; the camera is {}x{}",
                    f.width, f.height, size.0, size.1
                )));
            }
        }
        let o = options;
        let positive = |v: f64| v > 0.0 && v.is_finite();
        let valid = positive(o.spacing_px)
            && positive(o.sigma_px)
            && positive(o.max_inconsistency_px)
            && o.depth_tolerance_m > 0.0
            && o.border_px >= 0.0
            && (0.0..=1.0).contains(&o.max_jaw_weight)
            && o.min_cos.is_finite();
        if !valid {
            return Err(invalid(format!("invalid flow options {o:?}")));
        }
        let sizes = check_blocks(&rig, &blocks, &base).map_err(invalid)?;
        let mesh = rig.evaluate(from).map_err(|e| invalid(e.to_string()))?;
        let scene = Scene {
            mesh: &mesh,
            topology,
            albedo: &appearance.albedo,
            lighting: &appearance.lighting,
            background: &Background::Colour([0.0; 3]),
        };
        let depth = Renderer::new(camera, appearance.options)
            .render(&scene)
            .map_err(|e| invalid(e.to_string()))?
            .depth()
            .to_vec();
        let rt = &camera.rt_cam_ref;
        let centre = -(rt.rotation.inverse() * rt.translation);
        let inside = |q: &Vector2<f64>| {
            q.x >= o.border_px
                && q.y >= o.border_px
                && q.x <= camera.width as f64 - 1.0 - o.border_px
                && q.y <= camera.height as f64 - 1.0 - o.border_px
        };
        let mut points = Vec::new();
        let jaw = &rig.jaw().weights;
        for part in rig.parts().iter().filter(|p| p.surface == Surface::Skin) {
            for t in part.triangles.clone() {
                let tri = mesh.triangles[t];
                if tri
                    .iter()
                    .any(|&i| jaw.get(i as usize).copied().unwrap_or(0.0) > o.max_jaw_weight)
                {
                    continue;
                }
                let v = tri.map(|i| mesh.positions[i as usize]);
                let normal = (v[1] - v[0]).cross(&(v[2] - v[0]));
                let centroid = (v[0] + v[1] + v[2]) / 3.0;
                let to = centre - centroid;
                if normal.norm() == 0.0 || normal.dot(&to) < o.min_cos * normal.norm() * to.norm() {
                    continue;
                }
                let xc = v.map(|x| rt.apply(&x));
                if xc.iter().any(|x| x.z <= 1e-6) {
                    continue;
                }
                let q = xc.map(|x| camera.project(&x));
                let area = 0.5 * ((q[1] - q[0]).perp(&(q[2] - q[0]))).abs();
                let levels = ((2.0 * area).sqrt() / o.spacing_px).ceil().max(1.0) as usize;
                for bary in triangle_grid(levels) {
                    let x: Vector3<f64> = v[0] * bary[0] + v[1] * bary[1] + v[2] * bary[2];
                    let xc = rt.apply(&x);
                    let u = camera.project(&xc);
                    if !inside(&u) {
                        continue;
                    }
                    let d = depth[u.y.round() as usize * size.0 + u.x.round() as usize];
                    if xc.z > d + o.depth_tolerance_m {
                        continue;
                    }
                    let Some(f) = sample_flow(forward, u.x, u.y) else {
                        continue;
                    };
                    let target = u + f;
                    if !inside(&target) {
                        continue;
                    }
                    let Some(back) = sample_flow(backward, target.x, target.y) else {
                        continue;
                    };
                    if (f + back).norm() > o.max_inconsistency_px {
                        continue;
                    }
                    points.push(FlowPoint {
                        triangle: t,
                        bary,
                        target,
                    });
                }
            }
        }
        if points.is_empty() {
            return Err(invalid(
                "no point of the rig's skin has a consistent plate flow in this camera".into(),
            ));
        }
        Ok(Self {
            rig,
            camera,
            points,
            blocks,
            sizes,
            base,
            sigma_px: o.sigma_px,
            loss: Loss::Trivial,
            scale: 1.0,
            label,
        })
    }

    /// A robust loss on each point's squared residual (in units of sigma).
    pub fn with_point_loss(mut self, loss: Loss) -> Self {
        self.loss = loss;
        self
    }

    /// The block's cost times `weight` (the robust scale stays in units of sigma).
    pub fn with_weight(mut self, weight: f64) -> Self {
        self.scale = weight.max(0.0).sqrt();
        self
    }

    /// How many surface points the block carries.
    pub fn num_points(&self) -> usize {
        self.points.len()
    }

    /// Each point's distance (pixels) from where the plate flow puts it, at `params` (all of
    /// frame `b`'s parameters): how well a pose agrees with the plate's motion.
    pub fn point_errors_px(&self, params: &RigParams) -> Result<Vec<f64>, EnergyError> {
        let mesh = self
            .rig
            .evaluate(params)
            .map_err(|e| EnergyError::Invalid {
                camera: self.label.0.clone(),
                frame: self.label.1,
                message: e.to_string(),
            })?;
        let rt = &self.camera.rt_cam_ref;
        Ok(self
            .points
            .iter()
            .map(|point| {
                let tri = mesh.triangles[point.triangle];
                let x: Vector3<f64> = (0..3)
                    .map(|i| mesh.positions[tri[i] as usize] * point.bary[i])
                    .sum();
                let xc = rt.apply(&x);
                if xc.z <= 1e-6 {
                    return f64::INFINITY;
                }
                (self.camera.project(&xc) - point.target).norm()
            })
            .collect())
    }

    /// Residuals (2 per point) and the Jacobians of the blocks with `want[i]` (row-major,
    /// residuals x block size).
    pub fn evaluate_full(
        &self,
        parameters: &[&[f64]],
        want: &[bool],
    ) -> Result<super::BlockEval, EnergyError> {
        let invalid = |message: String| EnergyError::Invalid {
            camera: self.label.0.clone(),
            frame: self.label.1,
            message,
        };
        check_parameter_sizes(&self.sizes, parameters, want).map_err(invalid)?;
        let rig_err = |e: crate::rig::RigError| invalid(e.to_string());
        let (mesh, tangents) =
            posed_rig(&self.rig, &self.blocks, &self.base, parameters, want).map_err(rig_err)?;
        let n_sel = tangents.as_ref().map_or(0, |t| t.len());
        let m = 2 * self.points.len();
        let mut residuals = vec![0.0; m];
        let mut jac = vec![0.0; if n_sel > 0 { m * n_sel } else { 0 }];
        let rt = &self.camera.rt_cam_ref;
        let rotation = rt.rotation.matrix();
        let inv = 1.0 / self.sigma_px;
        for (k, point) in self.points.iter().enumerate() {
            let tri = mesh.triangles[point.triangle];
            let b = point.bary;
            let x: Vector3<f64> = (0..3).map(|i| mesh.positions[tri[i] as usize] * b[i]).sum();
            let xc = rt.apply(&x);
            if xc.z <= 1e-6 {
                return Err(invalid("a surface point is behind the camera".into()));
            }
            let q = self.camera.project(&xc);
            let r = [(q.x - point.target.x) * inv, (q.y - point.target.y) * inv];
            let (g, dg) = robust_map(&self.loss, r);
            residuals[2 * k] = g[0] * self.scale;
            residuals[2 * k + 1] = g[1] * self.scale;
            let Some(t) = &tangents else { continue };
            // d g / d X (2 x 3): robust map, 1 / sigma, projection, camera rotation.
            let dq = self.camera.project_jacobian(&xc) * rotation;
            let dgx: [[f64; 3]; 2] = std::array::from_fn(|row| {
                std::array::from_fn(|a| {
                    (dg[row][0] * dq[(0, a)] + dg[row][1] * dq[(1, a)]) * inv * self.scale
                })
            });
            for col in 0..n_sel {
                let d: Vector3<f64> = (0..3)
                    .map(|i| t.tangents[col][tri[i] as usize] * b[i])
                    .sum();
                for (row, g) in dgx.iter().enumerate() {
                    jac[(2 * k + row) * n_sel + col] = g[0] * d.x + g[1] * d.y + g[2] * d.z;
                }
            }
        }
        Ok((residuals, split_columns(&jac, m, n_sel, &self.sizes, want)))
    }
}

impl CostFunction for FlowBlock {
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
        super::evaluate_into(self.sizes.len(), residuals, jacobians, |want| {
            self.evaluate_full(parameters, want)
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rig::{DemoOptions, EulerXyz, Pose};
    use crate::solver::cost::max_jacobian_error;
    use crate::solver::{Problem, SolverOptions};

    fn camera() -> PinholeCamera {
        PinholeCamera::centred(240, 180, 330.0, facesolve_calib::RigidTransform::identity())
    }

    fn at(rig: &Rig, rotation: [f64; 3], translation: [f64; 3], jaw: f64) -> RigParams {
        let mut p = rig.neutral_params();
        p.pose = Pose {
            rotation: EulerXyz::from_array(rotation),
            translation: Vector3::from(translation),
        };
        p.jaw.rotation.x = jaw;
        p
    }

    /// The exact motion field of the rig's surface from `a` to `b` in `camera`, both ways, at
    /// every pixel a skin triangle covers at the start (zero elsewhere): what a perfect flow
    /// engine would return on two renders.
    fn motion_fields(rig: &Rig, a: &RigParams, b: &RigParams) -> (FlowField, FlowField) {
        let topology = MeshTopology::new(rig.triangles());
        let appearance = Appearance::for_rig(rig, Vector3::new(0.3, -0.5, -1.0));
        let cam = camera();
        let field = |from: &RigParams, to: &RigParams| {
            let m0 = rig.evaluate(from).unwrap();
            let m1 = rig.evaluate(to).unwrap();
            let scene = Scene {
                mesh: &m0,
                topology: &topology,
                albedo: &appearance.albedo,
                lighting: &appearance.lighting,
                background: &Background::Colour([0.0; 3]),
            };
            let render = Renderer::new(cam, appearance.options)
                .render(&scene)
                .unwrap();
            FlowField::from_fn(240, 180, |x, y| {
                let Some(t) = render.triangle_at(x as u32, y as u32) else {
                    return [0.0; 2];
                };
                // The surface point under the pixel centre: barycentric weights of the
                // projected triangle (affine; the triangles are a few pixels across).
                let tri = m0.triangles[t as usize];
                let q0 = tri.map(|i| cam.project(&m0.positions[i as usize]));
                let p = Vector2::new(x as f64, y as f64);
                let (e1, e2, ep) = (q0[1] - q0[0], q0[2] - q0[0], p - q0[0]);
                let det = e1.perp(&e2);
                let (b1, b2) = (ep.perp(&e2) / det, e1.perp(&ep) / det);
                let bary = [1.0 - b1 - b2, b1, b2];
                let x1: Vector3<f64> = (0..3)
                    .map(|i| m1.positions[tri[i] as usize] * bary[i])
                    .sum();
                let q1 = cam.project(&x1);
                [(q1.x - p.x) as f32, (q1.y - p.y) as f32]
            })
        };
        (field(a, b), field(b, a))
    }

    fn fixture() -> (Arc<Rig>, MeshTopology, Appearance, RigParams, RigParams) {
        let rig = Arc::new(Rig::demo(&DemoOptions::default()).expect("demo rig"));
        let topology = MeshTopology::new(rig.triangles());
        let appearance = Appearance::for_rig(&rig, Vector3::new(0.3, -0.5, -1.0));
        let pi = std::f64::consts::PI;
        let a = at(&rig, [pi + 0.03, 0.10, -0.02], [0.004, -0.006, 0.5], 0.05);
        let b = at(&rig, [pi + 0.05, 0.13, -0.01], [0.007, -0.005, 0.505], 0.09);
        (rig, topology, appearance, a, b)
    }

    fn block(blocks: RigBlocks, base: &RigParams) -> (FlowBlock, RigParams) {
        let (rig, topology, appearance, a, b) = fixture();
        let (forward, backward) = motion_fields(&rig, &a, &b);
        let block = FlowBlock::new(
            rig,
            &topology,
            &appearance,
            camera(),
            &a,
            &forward,
            &backward,
            blocks,
            base.clone(),
            &FlowOptions::default(),
            ("cam0".into(), 2),
        )
        .expect("block");
        (block, b)
    }

    #[test]
    fn the_jacobian_matches_central_differences() {
        let (_, _, _, _, truth) = fixture();
        let mut base = truth.clone();
        base.pose.translation.x += 0.002;
        base.pose.rotation.y -= 0.01;
        base.jaw.rotation.x -= 0.02;
        let blocks = RigBlocks(vec![
            crate::energies::RigBlock::Rotation,
            crate::energies::RigBlock::Translation,
            crate::energies::RigBlock::JawOpen,
        ]);
        let (block, _) = block(blocks.clone(), &base);
        let block = block.with_point_loss(Loss::Cauchy(2.0)).with_weight(0.7);
        assert!(block.num_points() > 200, "{} points", block.num_points());
        let values = blocks.values(&base);
        let refs: Vec<&[f64]> = values.iter().map(|v| v.as_slice()).collect();
        let err = max_jacobian_error(&block, &refs, 1e-7);
        // Residuals are pixels / sigma; a radian moves them by ~300.
        assert!(err < 1e-3, "largest Jacobian difference {err}");
        // The check is not blind: a wrong weight on the derivative shows.
        let (e, j) = block.evaluate_full(&refs, &[true, true, true]).unwrap();
        let median = |mut v: Vec<f64>| {
            v.sort_by(f64::total_cmp);
            v[v.len() / 2]
        };
        let at_truth = median(block.point_errors_px(&truth).unwrap());
        let at_base = median(block.point_errors_px(&base).unwrap());
        assert!(
            at_truth < 0.05 && at_base > 0.5,
            "{at_truth} px at the truth, {at_base} px off it"
        );
        assert!(e.iter().any(|r| r.abs() > 0.1));
        assert!(j[0].as_ref().unwrap().iter().any(|v| v.abs() > 1.0));
    }

    #[test]
    fn a_solve_on_the_motion_field_reaches_frame_b() {
        let (_, _, _, a, truth) = fixture();
        let blocks = RigBlocks(vec![
            crate::energies::RigBlock::Rotation,
            crate::energies::RigBlock::Translation,
            crate::energies::RigBlock::JawOpen,
        ]);
        // Start at frame a, as an infill sweep does.
        let (block, _) = block(blocks.clone(), &a);
        let mut problem = Problem::new();
        let ids: Vec<_> = blocks
            .values(&a)
            .iter()
            .map(|v| problem.add_parameter_block(v))
            .collect();
        problem
            .add_residual_block(block, Loss::Trivial, &ids)
            .unwrap();
        let summary = problem
            .solve(&SolverOptions {
                max_iterations: 30,
                ..Default::default()
            })
            .unwrap();
        assert!(summary.is_usable(), "{}", summary.brief_report());
        let mut solved = a.clone();
        let values: Vec<&[f64]> = ids.iter().map(|id| problem.parameters(*id)).collect();
        blocks.apply(&mut solved, &values);
        let rot = (solved.pose.rotation.to_quaternion().inverse()
            * truth.pose.rotation.to_quaternion())
        .angle()
        .to_degrees();
        let moved = (a.pose.rotation.to_quaternion().inverse()
            * truth.pose.rotation.to_quaternion())
        .angle()
        .to_degrees();
        let trans = (solved.pose.translation - truth.pose.translation).norm() * 1e3;
        let jaw = (solved.jaw.rotation.x - truth.jaw.rotation.x)
            .abs()
            .to_degrees();
        assert!(
            rot < 0.1 * moved && trans < 0.3 && jaw < 0.5,
            "rotation {rot:.3} deg of {moved:.2}, translation {trans:.3} mm, jaw {jaw:.3} deg"
        );
    }

    #[test]
    fn inconsistent_flow_leaves_points_out_and_bad_input_is_an_error() {
        let (rig, topology, appearance, a, b) = fixture();
        let (forward, backward) = motion_fields(&rig, &a, &b);
        let make = |f: &FlowField, g: &FlowField, o: &FlowOptions| {
            FlowBlock::new(
                rig.clone(),
                &topology,
                &appearance,
                camera(),
                &a,
                f,
                g,
                RigBlocks::rigid(),
                b.clone(),
                o,
                ("cam0".into(), 2),
            )
        };
        let all = make(&forward, &backward, &FlowOptions::default())
            .unwrap()
            .num_points();
        // A backward flow that disagrees on the left half of the image drops those points.
        let mut broken = backward.clone();
        for (i, v) in broken.data.iter_mut().enumerate() {
            if i % 240 < 120 {
                v[0] += 5.0;
            }
        }
        let some = make(&forward, &broken, &FlowOptions::default())
            .unwrap()
            .num_points();
        assert!(some < all && some > 0, "{some} of {all}");
        // Points that move with the jaw left out: fewer, none of them on the jaw.
        let rigid = FlowOptions {
            max_jaw_weight: 0.0,
            ..Default::default()
        };
        let upper = make(&forward, &backward, &rigid).unwrap();
        assert!(upper.num_points() < all && upper.num_points() > 50);
        let jaw = &rig.jaw().weights;
        let tris = rig.triangles();
        assert!(
            upper
                .points
                .iter()
                .all(|p| tris[p.triangle].iter().all(|&i| jaw[i as usize] == 0.0))
        );
        let e = make(
            &FlowField::zeros(10, 10),
            &backward,
            &FlowOptions::default(),
        )
        .err()
        .unwrap()
        .to_string();
        assert!(e.contains("forward flow is 10x10"), "{e}");
        let bad = FlowOptions {
            sigma_px: 0.0,
            ..Default::default()
        };
        assert!(make(&forward, &backward, &bad).is_err());
    }
}
