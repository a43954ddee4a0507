//! The actor's shape (beyond the paper, the multi-camera extension): a smooth correction of the
//! rig's neutral skin along its normals, fitted together with the head poses of a few
//! near-neutral frames to the stereo blocks, and then part of the rig for every frame.
//!
//! Why: a rig is never the actor. On the synthetic shoots the actor carries identity offsets of
//! up to 3 mm, and started from the true pose the stereo stages end 1.2-1.4 deg off on the
//! frames where the head is turned, because a rotation is the rig's best answer to a surface
//! it cannot bend; the same stages on a rig carrying the true offsets end 0.16-0.46 deg off
//! (docs/accuracy.md, "The actor's shape"). Two calibrated cameras see where the skin is along
//! their rays, so the offset along the normals is observable from the plates; a slide along
//! the skin is not, and the basis does not have one.
//!
//! The basis (docs/pipeline.md, step 5 "Shape"): for every monomial `u^a v^b w^c`, `a + b + c <= degree`,
//! of the skin's coordinates centred on its centroid and divided by its RMS radius, the field
//! `m(x) n(x)` over the skin vertices (`n` the area-weighted vertex normal; other parts stay),
//! with its least-squares rigid motion over the skin removed (so it cannot turn or move the
//! head: the pose stays the rig's), orthonormalised over the skin so that a coefficient of 1 is
//! 1 mm RMS over the skin vertices. Modes the rigid removal leaves (near) empty are dropped.

use std::sync::Arc;

use nalgebra::{Matrix6, Vector3, Vector6};
use serde::{Deserialize, Serialize};

use super::PipelineError;
use super::stages::{FrameSolver, FrameView};
use crate::energies::{PriorBlock, RigBlock, RigBlocks};
use crate::rig::{Blendshape, Rig, RigData, RigParams, Surface};
use crate::solver::{Loss, Problem, SolverOptions};

/// How the shape correction is fitted (part of the run's settings).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ShapeOptions {
    /// Fit the correction (only where two or more cameras see the shape frames).
    pub fit: bool,
    /// Highest total degree of the basis's monomials.
    pub degree: u32,
    /// Prior standard deviation of each coefficient, millimetres RMS over the skin.
    pub prior_mm: f64,
}

impl Default for ShapeOptions {
    fn default() -> Self {
        Self {
            fit: true,
            degree: 2,
            prior_mm: 0.5,
        }
    }
}

impl ShapeOptions {
    /// What a run recorded before the shape existed did: no correction.
    pub fn absent() -> Self {
        Self {
            fit: false,
            ..Self::default()
        }
    }
}

/// Displacements of the rig's vertices (metres) per unit coefficient, one field per mode.
#[derive(Clone, Debug)]
pub struct ShapeBasis {
    pub modes: Vec<Vec<Vector3<f64>>>,
}

/// What one unit of coefficient moves, metres RMS over the skin vertices.
const MODE_RMS_M: f64 = 1e-3;

impl ShapeBasis {
    /// The normal-polynomial basis of `degree` over `rig`'s skin (module docs), free of rigid
    /// motion and orthonormal over the `observed` skin vertices (all of the skin when fewer
    /// than 20 are given): over the skin the cameras see, a mode cannot be traded for a turn of
    /// the head.
    pub fn new(rig: &Rig, degree: u32, observed: &[usize]) -> Self {
        let x = rig.neutral();
        let all_skin = skin_vertices(rig);
        if all_skin.len() < 4 {
            return Self { modes: Vec::new() };
        }
        let observed: Vec<usize> = observed.iter().copied().filter(|&i| i < x.len()).collect();
        let skin = if observed.len() >= 20 {
            observed
        } else {
            all_skin.clone()
        };
        let normals = vertex_normals(x, rig.triangles());
        let centre = skin.iter().map(|&i| x[i]).sum::<Vector3<f64>>() / skin.len() as f64;
        let radius = (skin
            .iter()
            .map(|&i| (x[i] - centre).norm_squared())
            .sum::<f64>()
            / skin.len() as f64)
            .sqrt()
            .max(1e-9);
        let mut modes: Vec<Vec<Vector3<f64>>> = Vec::new();
        for total in 0..=degree {
            for a in 0..=total {
                for b in 0..=total - a {
                    let c = total - a - b;
                    let mut field = vec![Vector3::zeros(); x.len()];
                    for &i in &all_skin {
                        let u = (x[i] - centre) / radius;
                        let m = u.x.powi(a as i32) * u.y.powi(b as i32) * u.z.powi(c as i32);
                        field[i] = normals[i] * m;
                    }
                    let (w, t) = rigid_part(x, &field, &skin);
                    for &i in &all_skin {
                        field[i] -= w.cross(&x[i]) + t;
                    }
                    let norm0 = rms(&field, &skin);
                    // Gram-Schmidt against the modes so far, over the skin.
                    for m in &modes {
                        let dot = skin.iter().map(|&i| field[i].dot(&m[i])).sum::<f64>()
                            / skin.iter().map(|&i| m[i].norm_squared()).sum::<f64>();
                        for &i in &all_skin {
                            field[i] -= m[i] * dot;
                        }
                    }
                    let norm = rms(&field, &skin);
                    if norm0 <= 0.0 || norm < 1e-3 * norm0 {
                        continue;
                    }
                    for &i in &all_skin {
                        field[i] *= MODE_RMS_M / norm;
                    }
                    modes.push(field);
                }
            }
        }
        Self { modes }
    }

    pub fn len(&self) -> usize {
        self.modes.len()
    }

    pub fn is_empty(&self) -> bool {
        self.modes.is_empty()
    }

    /// The displacement of every vertex for `coefficients`.
    pub fn displacement(&self, coefficients: &[f64]) -> Vec<Vector3<f64>> {
        let n = self.modes.first().map_or(0, Vec::len);
        let mut d = vec![Vector3::zeros(); n];
        for (m, c) in self.modes.iter().zip(coefficients) {
            for (d, m) in d.iter_mut().zip(m) {
                *d += m * *c;
            }
        }
        d
    }
}

/// What `RUN/shape.json` records: the basis it was fitted in and the coefficients.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ShapeRecord {
    pub frames: Vec<i64>,
    pub degree: u32,
    /// The skin vertices the cameras saw at the shape frames: the basis is rigid-free and
    /// orthonormal over them.
    pub observed: Vec<u32>,
    pub coefficients: Vec<f64>,
    /// The correction's size over the skin vertices, millimetres.
    pub rms_mm: f64,
    pub max_mm: f64,
    pub initial_cost: f64,
    pub final_cost: f64,
    /// Why no correction was fitted (the rig is used as given), if none was.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub skipped: Option<String>,
}

/// Fewer frames than this leave the share between the shape and the head poses loosely held:
/// on the 5-frame test shoot of tests/solve.rs, three frames of nearly one view made the solve
/// 0.3 deg worse (docs/accuracy.md, "The actor's shape"), so no correction is fitted then.
pub const MIN_SHAPE_FRAMES: usize = 4;

impl ShapeRecord {
    /// The record of a run that fitted no correction, and why.
    pub fn skipped(frames: Vec<i64>, degree: u32, reason: String) -> Self {
        Self {
            frames,
            degree,
            observed: Vec::new(),
            coefficients: Vec::new(),
            rms_mm: 0.0,
            max_mm: 0.0,
            initial_cost: 0.0,
            final_cost: 0.0,
            skipped: Some(reason),
        }
    }

    /// The rig with this correction (as given if none was fitted), or why the record does not
    /// fit `rig`.
    pub fn apply(&self, rig: &Rig) -> Result<Rig, String> {
        if self.skipped.is_some() {
            return Ok(rig.clone());
        }
        let observed: Vec<usize> = self.observed.iter().map(|&i| i as usize).collect();
        let basis = ShapeBasis::new(rig, self.degree, &observed);
        if basis.len() != self.coefficients.len() {
            return Err(format!(
                "holds {} coefficients; the rig's degree-{} basis has {} modes",
                self.coefficients.len(),
                self.degree,
                basis.len()
            ));
        }
        corrected_rig(rig, &basis.displacement(&self.coefficients)).map_err(|e| e.to_string())
    }
}

/// `rig` with `offsets` added to its neutral positions.
pub fn corrected_rig(rig: &Rig, offsets: &[Vector3<f64>]) -> Result<Rig, crate::rig::RigError> {
    let neutral = rig
        .neutral()
        .iter()
        .zip(offsets)
        .map(|(x, d)| x + d)
        .collect();
    rebuild(rig, neutral, rig.blendshapes().to_vec())
}

/// `rig` with the basis's modes appended as blendshapes (`shape_0`, ...), so the renderer's
/// tangents of the stereo and landmark blocks differentiate them like any weight.
fn basis_rig(rig: &Rig, basis: &ShapeBasis) -> Result<Rig, crate::rig::RigError> {
    let mut shapes = rig.blendshapes().to_vec();
    for (k, m) in basis.modes.iter().enumerate() {
        shapes.push(Blendshape::from_dense(&format!("shape_{k}"), m, 0.0));
    }
    rebuild(rig, rig.neutral().to_vec(), shapes)
}

fn rebuild(
    rig: &Rig,
    neutral: Vec<Vector3<f64>>,
    blendshapes: Vec<Blendshape>,
) -> Result<Rig, crate::rig::RigError> {
    Rig::new(RigData {
        name: rig.name().to_string(),
        neutral,
        triangles: rig.triangles().to_vec(),
        uvs: rig.uvs().map(<[_]>::to_vec),
        albedo: rig.vertex_albedo().map(<[_]>::to_vec),
        blendshapes,
        jaw: Some(rig.jaw().clone()),
        parts: rig.parts().to_vec(),
        jaw_presets: rig.jaw_presets().to_vec(),
    })
}

/// Iterations of the joint problem per point spacing: it is small (a few frames' head poses and
/// the coefficients) and cheap per iteration, and at the stereo stages' six it was still
/// lowering its cost by a tenth when stopped.
const JOINT_ITERATIONS: usize = 50;

/// The landmarks' weight in the joint problem, relative to the landmark stages' (the stereo
/// stages keep them at `stereo_landmark_scale`, 0.3): they hold the head poses where the
/// networks see them, so the shape cannot take over a near-rigid share of the poses. Measured
/// on seeds 41-44 (docs/accuracy.md, "The actor's shape"): mean 0.450 deg against 0.463 at 0.3,
/// worst seed 0.533 against 0.662 deg.
const JOINT_LANDMARK_SCALE: f64 = 1.0;

/// The correction's coefficients and the joint problem's costs.
pub struct ShapeFit {
    pub observed: Vec<usize>,
    pub coefficients: Vec<f64>,
    pub params: Vec<RigParams>,
    pub initial_cost: f64,
    pub final_cost: f64,
}

/// Fits the shape coefficients together with each frame's head pose and jaw opening, over the
/// stereo blocks of every camera pair of every frame (coarse to fine, as the stereo stages) and
/// the landmarks at `JOINT_LANDMARK_SCALE` (which hold the slide along the skin and the
/// poses), their edge term as in the stereo stages. `sets`:
/// each frame's views and its parameters after the stereo stages.
pub fn fit_shape(
    solver: &FrameSolver,
    sets: &[(Vec<FrameView>, RigParams)],
    options: &ShapeOptions,
) -> Result<ShapeFit, PipelineError> {
    let invalid = |e: crate::solver::SolverError| PipelineError::Invalid(e.to_string());
    let observed = observed_vertices(&solver.rig, sets)?;
    let basis = ShapeBasis::new(&solver.rig, options.degree, &observed);
    let k0 = solver.rig.blendshapes().len();
    let shape_rig = Arc::new(
        basis_rig(&solver.rig, &basis).map_err(|e| PipelineError::Invalid(e.to_string()))?,
    );
    let shape_ids: Vec<usize> = (k0..k0 + basis.len()).collect();
    let blocks = RigBlocks(vec![
        RigBlock::Rotation,
        RigBlock::Translation,
        RigBlock::JawOpen,
        RigBlock::Weights(shape_ids.clone()),
    ]);
    let mut params: Vec<RigParams> = sets
        .iter()
        .map(|(_, p)| {
            let mut p = p.clone();
            p.weights.0.resize(k0 + basis.len(), 0.0);
            p
        })
        .collect();
    let mut coefficients = vec![0.0; basis.len()];
    let settings = &solver.settings;
    let stereo = super::stages::stereo_stages();
    let (mut initial_cost, mut final_cost) = (f64::NAN, f64::NAN);
    for stage in &stereo {
        let mut problem = Problem::new();
        let shape_block = problem.add_parameter_block(&coefficients);
        problem
            .set_bounds(
                shape_block,
                &vec![-4.0 * options.prior_mm; basis.len()],
                &vec![4.0 * options.prior_mm; basis.len()],
            )
            .map_err(invalid)?;
        if let Some(prior) =
            PriorBlock::new(vec![0.0; basis.len()], &vec![options.prior_mm; basis.len()])
        {
            problem
                .add_residual_block(prior, Loss::Trivial, &[shape_block])
                .map_err(invalid)?;
        }
        let weights = solver
            .groups
            .weights(stage.rim_weight, stage.jaw_weight, stage.mouth_weight)
            .scaled(JOINT_LANDMARK_SCALE);
        let mut frame_ids = Vec::new();
        for ((views, _), p) in sets.iter().zip(&params) {
            let mut base = p.clone();
            base.weights.0[k0..].copy_from_slice(&coefficients);
            let values = blocks.values(&base);
            let ids: Vec<_> = values[..3]
                .iter()
                .map(|v| problem.add_parameter_block(v))
                .chain([shape_block])
                .collect();
            problem
                .set_bounds(ids[2], &[-3f64.to_radians()], &[35f64.to_radians()])
                .map_err(invalid)?;
            for v in views {
                let block = solver
                    .landmark_block_on(&shape_rig, v, &weights, &blocks, &base)?
                    .with_edges(
                        &solver.groups.edges,
                        stage.edge_weight * settings.stereo_landmark_scale,
                    );
                problem
                    .add_residual_block(block, Loss::Trivial, &ids)
                    .map_err(invalid)?;
            }
            for block in solver.stereo_blocks_on(&shape_rig, views, stage, &blocks, &base)? {
                problem
                    .add_residual_block(block, Loss::Trivial, &ids)
                    .map_err(invalid)?;
            }
            frame_ids.push(ids);
        }
        let summary = problem
            .solve(&SolverOptions {
                max_iterations: ((JOINT_ITERATIONS as f64 * settings.iteration_scale).round()
                    as usize)
                    .max(1),
                function_tolerance: settings.function_tolerance,
                initial_trust_region_radius: settings.photometric_trust_radius,
                ..Default::default()
            })
            .map_err(|e| PipelineError::Invalid(format!("shape fit: {e}")))?;
        if initial_cost.is_nan() {
            initial_cost = summary.initial_cost;
        }
        final_cost = summary.final_cost;
        coefficients = problem.parameters(shape_block).to_vec();
        for (p, ids) in params.iter_mut().zip(&frame_ids) {
            let values: Vec<&[f64]> = ids.iter().map(|id| problem.parameters(*id)).collect();
            blocks.apply(p, &values);
        }
        tracing::info!(
            stage = %stage.name,
            initial_cost = summary.initial_cost,
            final_cost = summary.final_cost,
            iterations = summary.num_iterations(),
            "shape fit"
        );
    }
    for p in &mut params {
        p.weights.0.truncate(k0);
    }
    Ok(ShapeFit {
        observed,
        coefficients,
        params,
        initial_cost,
        final_cost,
    })
}

/// The record of a fit on `frames` of `rig`.
pub fn record(rig: &Rig, frames: Vec<i64>, degree: u32, fit: &ShapeFit) -> ShapeRecord {
    let d = ShapeBasis::new(rig, degree, &fit.observed).displacement(&fit.coefficients);
    let skin = skin_vertices(rig);
    ShapeRecord {
        frames,
        degree,
        observed: fit.observed.iter().map(|&i| i as u32).collect(),
        coefficients: fit.coefficients.clone(),
        rms_mm: rms(&d, &skin) * 1e3,
        max_mm: skin.iter().map(|&i| d[i].norm()).fold(0.0, f64::max) * 1e3,
        initial_cost: fit.initial_cost,
        final_cost: fit.final_cost,
        skipped: None,
    }
}

/// The skin vertices that face every camera of some shape frame within 60 degrees (the stereo
/// block's `min_cos`), at that frame's parameters.
fn observed_vertices(
    rig: &Rig,
    sets: &[(Vec<FrameView>, RigParams)],
) -> Result<Vec<usize>, PipelineError> {
    let skin = skin_vertices(rig);
    let mut seen = vec![false; rig.num_vertices()];
    for (views, p) in sets {
        let mesh = rig
            .evaluate(p)
            .map_err(|e| PipelineError::Invalid(e.to_string()))?;
        let normals = vertex_normals(&mesh.positions, rig.triangles());
        let centres: Vec<Vector3<f64>> = views
            .iter()
            .map(|v| v.pinhole.rt_cam_ref.inverse().translation)
            .collect();
        for &i in &skin {
            let x = mesh.positions[i];
            if centres
                .iter()
                .all(|c| normals[i].dot(&(c - x).normalize()) > 0.5)
            {
                seen[i] = true;
            }
        }
    }
    Ok((0..seen.len()).filter(|&i| seen[i]).collect())
}

fn rms(field: &[Vector3<f64>], used: &[usize]) -> f64 {
    (used.iter().map(|&i| field[i].norm_squared()).sum::<f64>() / used.len().max(1) as f64).sqrt()
}

/// The vertices of the rig's skin parts (every vertex if it has none).
pub fn skin_vertices(rig: &Rig) -> Vec<usize> {
    let mut skin = vec![false; rig.num_vertices()];
    for part in rig.parts().iter().filter(|p| p.surface == Surface::Skin) {
        for t in &rig.triangles()[part.triangles.clone()] {
            for &v in t {
                skin[v as usize] = true;
            }
        }
    }
    if !skin.contains(&true) {
        return (0..skin.len()).collect();
    }
    (0..skin.len()).filter(|&i| skin[i]).collect()
}

/// Area-weighted vertex normals.
pub fn vertex_normals(x: &[Vector3<f64>], triangles: &[[u32; 3]]) -> Vec<Vector3<f64>> {
    let mut n = vec![Vector3::zeros(); x.len()];
    for t in triangles {
        let [a, b, c] = t.map(|v| v as usize);
        let face = (x[b] - x[a]).cross(&(x[c] - x[a]));
        for v in [a, b, c] {
            n[v] += face;
        }
    }
    n.into_iter()
        .map(|v| v.try_normalize(1e-30).unwrap_or_else(Vector3::z))
        .collect()
}

/// The small rigid motion `x -> x + w x x + t` closest in least squares over `used` to the
/// displacement field `d` (the linearised motion: a turn of 1.5 degrees differs from it by its
/// second-order term, under 40 micrometres across a face). Fewer than three non-collinear
/// points leave it undetermined: zero then.
pub fn rigid_part(
    x: &[Vector3<f64>],
    d: &[Vector3<f64>],
    used: &[usize],
) -> (Vector3<f64>, Vector3<f64>) {
    let mut ata = Matrix6::zeros();
    let mut atb = Vector6::zeros();
    for &i in used {
        for (axis, di) in d[i].iter().enumerate() {
            let e = Vector3::ith(axis, 1.0);
            // (w x x) . e = w . (x x e)
            let xe = x[i].cross(&e);
            let row = Vector6::new(xe.x, xe.y, xe.z, e.x, e.y, e.z);
            ata += row * row.transpose();
            atb += row * *di;
        }
    }
    let s = ata.lu().solve(&atb).unwrap_or_else(Vector6::zeros);
    (
        Vector3::new(s[0], s[1], s[2]),
        Vector3::new(s[3], s[4], s[5]),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rig::DemoOptions;

    #[test]
    fn the_basis_is_orthonormal_over_the_skin_and_has_no_rigid_part() {
        let rig = Rig::demo(&DemoOptions::default()).unwrap();
        let basis = ShapeBasis::new(&rig, 3, &[]);
        let skin = skin_vertices(&rig);
        // 20 monomials of degree <= 3; the rigid removal empties none of them on a face.
        assert!(
            basis.len() >= 16 && basis.len() <= 20,
            "{} modes",
            basis.len()
        );
        for (a, ma) in basis.modes.iter().enumerate() {
            let (w, t) = rigid_part(rig.neutral(), ma, &skin);
            assert!(
                w.norm() < 1e-9 && t.norm() < 1e-12,
                "mode {a}: w {w}, t {t}"
            );
            for (b, mb) in basis.modes.iter().enumerate() {
                let dot = skin.iter().map(|&i| ma[i].dot(&mb[i])).sum::<f64>()
                    / skin.len() as f64
                    / (MODE_RMS_M * MODE_RMS_M);
                let want = if a == b { 1.0 } else { 0.0 };
                assert!((dot - want).abs() < 1e-9, "modes {a}, {b}: {dot}");
            }
        }
    }

    #[test]
    fn a_record_applies_its_correction_and_refuses_another_basis() {
        let rig = Rig::demo(&DemoOptions::default()).unwrap();
        let basis = ShapeBasis::new(&rig, 2, &[]);
        let mut coefficients = vec![0.0; basis.len()];
        coefficients[3] = 2.0;
        let rec = ShapeRecord {
            frames: vec![1],
            degree: 2,
            observed: Vec::new(),
            coefficients,
            rms_mm: 2.0,
            max_mm: 0.0,
            initial_cost: 0.0,
            final_cost: 0.0,
            skipped: None,
        };
        let corrected = rec.apply(&rig).unwrap();
        let skin = skin_vertices(&rig);
        let moved: Vec<Vector3<f64>> = corrected
            .neutral()
            .iter()
            .zip(rig.neutral())
            .map(|(a, b)| a - b)
            .collect();
        assert!((rms(&moved, &skin) - 2e-3).abs() < 1e-9);
        let wrong = ShapeRecord { degree: 3, ..rec };
        assert!(wrong.apply(&rig).unwrap_err().contains("coefficients"));
        let skipped = ShapeRecord::skipped(vec![1, 2], 2, "too few frames".into());
        assert_eq!(skipped.apply(&rig).unwrap().neutral(), rig.neutral());
    }
}
