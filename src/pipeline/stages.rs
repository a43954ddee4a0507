//! The per-frame solve (Bao et al. Sec. 4, 5, 8.1, 8.2): a schedule of stages, each one sparse
//! Dogleg problem over the rig's parameter blocks with one landmark block per camera.
//!
//! A cold start runs every stage: translation from the non-jaw landmarks; rotation and
//! translation from them (with the contour edge term E2); rigid with the jaw landmarks in; the
//! jaw opening plus rigid with the mouth weighted up; every jaw parameter; then the jaw and every
//! blendshape with the L2 regulariser on the weights and a prior tying the head to the rigid
//! result. A warm start (from the previous frame's head pose and jaw opening) skips the
//! translation-only and jaw-landmark rigid stages, which only serve to get the head into the
//! basin.

use std::sync::Arc;
use std::time::Instant;

use facesolve_calib::PinholeCamera;
use facesolve_cameras::LinearImage;
use serde::{Deserialize, Serialize};

use super::PipelineError;
use super::groups::LandmarkGroups;
use crate::energies::{
    Appearance, EvalTimes, LandmarkBlock, PhotometricBlock, PlateObservation, PriorBlock, RigBlock,
    RigBlocks, SharedNetwork, StereoBlock, StereoOptions,
};
use crate::render::MeshTopology;
use crate::rig::{Pose, Rig, RigParams};
use crate::solver::{Loss, Problem, SolverOptions};

/// One camera's data at one frame.
pub struct FrameView {
    pub camera: String,
    pub pinhole: PinholeCamera,
    pub observation: PlateObservation,
    /// The undistorted, linear plate (the render's background).
    pub plate: Arc<LinearImage>,
    pub appearance: Arc<Appearance>,
}

/// Which parameter blocks a stage frees, which landmarks it weights how, and its extra terms.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Stage {
    pub name: String,
    pub free: Vec<StageBlock>,
    /// Weight of the face-oval (rim) landmarks.
    pub rim_weight: f64,
    /// Weight of the landmarks that move with the jaw (0: left out).
    pub jaw_weight: f64,
    /// Weight of the lip landmarks.
    pub mouth_weight: f64,
    /// Weight of the edge term E2 (0: none).
    pub edge_weight: f64,
    /// Tie rotation and translation to the rigid stages' result.
    pub pose_prior: bool,
    /// Weight of the photometric blocks (0: none). They join only where the appearance was
    /// fitted (a texture): the procedural albedo does not look like a plate.
    pub photometric_weight: f64,
    /// Every landmark weight times this.
    pub landmark_scale: f64,
    /// The photometric blocks compare bin x bin pixel cells (coarse to fine over stages).
    pub photometric_bin: u32,
    /// Weight of the stereo consistency blocks, one per pair of cameras (0: none). They join
    /// only where two or more cameras see the frame.
    #[serde(default)]
    pub stereo_weight: f64,
    /// Their surface points' spacing and blur, pixels (coarse to fine over stages).
    #[serde(default = "default_stereo_spacing")]
    pub stereo_spacing_px: f64,
    pub max_iterations: usize,
}

fn default_stereo_spacing() -> f64 {
    1.0
}

/// The solve's parameter blocks by name (each one [`RigBlock`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StageBlock {
    Rotation,
    Translation,
    JawOpen,
    JawRest,
    Weights,
}

impl StageBlock {
    fn rig_block(self, num_blendshapes: usize) -> RigBlock {
        match self {
            StageBlock::Rotation => RigBlock::Rotation,
            StageBlock::Translation => RigBlock::Translation,
            StageBlock::JawOpen => RigBlock::JawOpen,
            StageBlock::JawRest => RigBlock::JawRest,
            StageBlock::Weights => RigBlock::Weights((0..num_blendshapes).collect()),
        }
    }
}

/// Settings shared by every stage.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StageSettings {
    /// Huber scale of each landmark's residual pair, plate pixels.
    pub huber_px: f64,
    /// L2 regularisation of the blendshape weights: cost `lambda |w|^2`, in squared pixels.
    pub weight_lambda: f64,
    /// Prior sigmas tying the expression stage's head to the rigid result (radians, metres).
    pub prior_rotation_rad: f64,
    pub prior_translation_m: f64,
    /// Stop when an accepted step changes the cost by less than this fraction.
    pub function_tolerance: f64,
    /// Every stage's iteration cap times this (at least one iteration).
    pub iteration_scale: f64,
    /// The Dogleg's initial trust-region radius, in Jacobi-scaled units.
    pub initial_trust_radius: f64,
    /// Run the photometric stages (where the appearance is fitted). Off by default: on the
    /// 24-frame shoot of docs/accuracy.md they lowered the median error but lost the track on
    /// the second half of the shoot.
    pub photometric: bool,
    /// Linear-light colour difference worth one unit of photometric residual.
    pub photometric_sigma: f64,
    /// Huber scale of each pixel's colour residual, in units of sigma.
    pub photometric_huber: f64,
    /// The photometric stages' initial trust-region radius (Jacobi-scaled units): their energy
    /// is smooth at their cell size, so full Gauss-Newton steps are worth trying first.
    pub photometric_trust_radius: f64,
    /// Side of the photometric window in samples (the window is the landmark crop).
    pub photometric_resolution: u32,
    /// Run the stereo stages where two or more cameras see a frame.
    #[serde(default = "default_true")]
    pub stereo: bool,
    /// Linear-light colour difference worth one unit of stereo residual.
    #[serde(default = "default_stereo_sigma")]
    pub stereo_sigma: f64,
    /// Huber scale of each surface point's colour residual, in units of sigma.
    #[serde(default = "default_stereo_huber")]
    pub stereo_huber: f64,
    /// The landmarks' weight in the stereo stages, relative to the landmark stages' (they hold
    /// the directions the stereo block is blind to).
    #[serde(default = "default_stereo_landmark_scale")]
    pub stereo_landmark_scale: f64,
}

fn default_stereo_landmark_scale() -> f64 {
    0.3
}

fn default_true() -> bool {
    true
}

fn default_stereo_sigma() -> f64 {
    0.02
}

fn default_stereo_huber() -> f64 {
    2.0
}

impl Default for StageSettings {
    fn default() -> Self {
        Self {
            huber_px: 3.0,
            weight_lambda: 25.0,
            prior_rotation_rad: 0.25f64.to_radians(),
            prior_translation_m: 1e-3,
            function_tolerance: 1e-4,
            iteration_scale: 1.0,
            initial_trust_radius: 1.0,
            photometric: false,
            photometric_sigma: 0.02,
            photometric_huber: 2.0,
            photometric_trust_radius: 1e3,
            photometric_resolution: 320,
            stereo: default_true(),
            stereo_sigma: default_stereo_sigma(),
            stereo_huber: default_stereo_huber(),
            stereo_landmark_scale: default_stereo_landmark_scale(),
        }
    }
}

fn stage(
    name: &str,
    free: &[StageBlock],
    jaw_weight: f64,
    mouth_weight: f64,
    edge_weight: f64,
    pose_prior: bool,
    max_iterations: usize,
) -> Stage {
    Stage {
        name: name.into(),
        free: free.to_vec(),
        rim_weight: 0.25,
        jaw_weight,
        mouth_weight,
        edge_weight,
        pose_prior,
        photometric_weight: 0.0,
        landmark_scale: 1.0,
        photometric_bin: 1,
        stereo_weight: 0.0,
        stereo_spacing_px: default_stereo_spacing(),
        max_iterations,
    }
}

use StageBlock::*;

/// Every stage, from the forward-facing or PnP start.
pub fn cold_schedule() -> Vec<Stage> {
    vec![
        stage("translation", &[Translation], 0.0, 1.0, 0.0, false, 6),
        stage("rigid", &[Rotation, Translation], 0.0, 1.0, 0.5, false, 10),
        stage(
            "rigid_jaw",
            &[Rotation, Translation],
            0.3,
            1.0,
            0.5,
            false,
            6,
        ),
        stage(
            "jaw_open",
            &[Rotation, Translation, JawOpen],
            1.0,
            4.0,
            0.5,
            false,
            8,
        ),
        stage(
            "jaw",
            &[Rotation, Translation, JawOpen, JawRest],
            1.0,
            2.0,
            0.5,
            false,
            6,
        ),
    ]
    .into_iter()
    .chain(stereo_stages())
    .chain(photometric_stages())
    .chain([expression_stage()])
    .collect()
}

/// Head and jaw from where the cameras agree on the skin's colour (docs/energies.md,
/// "Stereo consistency"), coarse to fine (points 4, 2 and 1 pixels apart), the landmarks kept
/// at `StageSettings::stereo_landmark_scale` of their weight for the directions stereo is blind
/// to. Skipped with one camera.
pub fn stereo_stages() -> Vec<Stage> {
    [4.0, 2.0, 1.0]
        .into_iter()
        .map(|spacing| Stage {
            stereo_weight: 1.0,
            stereo_spacing_px: spacing,
            landmark_scale: default_stereo_landmark_scale(),
            ..stage(
                &format!("stereo_{spacing}"),
                &[Rotation, Translation, JawOpen],
                1.0,
                2.0,
                0.5,
                false,
                6,
            )
        })
        .collect()
}

/// Head and jaw from the pixels, coarse to fine (8, 4, 2 and 1 pixel cells), the landmarks
/// kept at a tenth of their weight to hold the basin. Skipped where the appearance is not
/// fitted.
pub fn photometric_stages() -> Vec<Stage> {
    [8, 4, 2, 1]
        .into_iter()
        .map(|bin| Stage {
            photometric_weight: 1.0,
            landmark_scale: 0.1,
            photometric_bin: bin,
            ..stage(
                &format!("photometric_{bin}"),
                &[Rotation, Translation, JawOpen, JawRest],
                1.0,
                2.0,
                0.5,
                false,
                5,
            )
        })
        .collect()
}

/// From the previous frame's result. Where two cameras see the frame (`stereo`), the head
/// stays where the previous frame's stereo stages put it until this frame's stereo stages move
/// it: a landmark stage on the head first would take it to the landmarks' bias (degrees on the
/// demo actor, docs/accuracy.md) and the stereo stages would have to bring it back, which they
/// do only partly in their iterations. The jaw opening alone is fitted to the landmarks then.
pub fn warm_schedule(stereo: bool) -> Vec<Stage> {
    let head_and_jaw: &[StageBlock] = if stereo {
        &[JawOpen]
    } else {
        &[Rotation, Translation, JawOpen]
    };
    let rigid = (!stereo).then(warm_rigid_stage);
    rigid
        .into_iter()
        .chain([stage("jaw_open", head_and_jaw, 1.0, 4.0, 0.5, false, 4)])
        .chain(stereo_stages())
        .chain(photometric_stages())
        .chain([expression_stage()])
        .collect()
}

/// The warm start's rigid stage on the landmarks (also what decides between the previous
/// frame's pose and the PnP pose as a start).
pub fn warm_rigid_stage() -> Stage {
    stage("rigid", &[Rotation, Translation], 0.0, 1.0, 0.5, false, 6)
}

/// The expression stage with the head held (the temporal stage's re-estimation after the head
/// track is refined, Bao et al. App. A.1).
pub fn reestimation_stage() -> Stage {
    let mut s = expression_stage();
    s.name = "reestimate_expression".into();
    s.free.retain(|b| !matches!(b, Rotation | Translation));
    s.pose_prior = false;
    s
}

fn expression_stage() -> Stage {
    stage(
        "expression",
        &[Rotation, Translation, JawOpen, JawRest, Weights],
        1.0,
        2.0,
        0.5,
        true,
        6,
    )
}

/// What one stage did.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StageRecord {
    pub name: String,
    pub initial_cost: f64,
    pub final_cost: f64,
    pub iterations: usize,
    pub accepted: usize,
    pub termination: String,
    /// Wall time of the stage.
    pub seconds: f64,
    /// CPU time in the landmark network (forward and JVP), rendering, and the solver's linear
    /// algebra (normal equations and linear solves).
    pub network_seconds: f64,
    pub render_seconds: f64,
    pub linear_algebra_seconds: f64,
    /// The head pose the stage ended at (`Pose`'s conventions, docs/conventions.md).
    #[serde(default)]
    pub rotation_xyz_rad: [f64; 3],
    #[serde(default)]
    pub translation_m: [f64; 3],
    /// Trial steps at which a residual block could not be evaluated, and the last block's
    /// reason (a camera's render or network failing at a candidate pose, for example).
    #[serde(default)]
    pub failed_evaluations: usize,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub last_evaluation_failure: Option<String>,
}

/// What every frame's solve shares.
pub struct FrameSolver {
    pub rig: Arc<Rig>,
    pub topology: Arc<MeshTopology>,
    pub network: SharedNetwork,
    pub groups: LandmarkGroups,
    pub settings: StageSettings,
}

impl FrameSolver {
    /// Runs `schedule` from `start` over `views`; returns the parameters and the stage records.
    pub fn solve(
        &self,
        views: &[FrameView],
        start: &RigParams,
        schedule: &[Stage],
        mut on_stage: impl FnMut(&str),
    ) -> Result<(RigParams, Vec<StageRecord>), PipelineError> {
        let mut params = start.clone();
        let mut records = Vec::new();
        let mut rigid: Option<Pose> = None;
        let textured = views
            .iter()
            .all(|v| matches!(v.appearance.albedo, crate::render::Albedo::Texture(_)));
        let mut pixels_placed_head = false;
        for s in schedule {
            if s.photometric_weight > 0.0 && !(textured && self.settings.photometric) {
                continue;
            }
            if s.stereo_weight > 0.0 && !(views.len() >= 2 && self.settings.stereo) {
                continue;
            }
            on_stage(&s.name);
            if s.pose_prior && rigid.is_none() {
                rigid = Some(params.pose);
            }
            // After the pixels have placed the head, the landmarks (biased by pixels where the
            // render and the plate differ) only move the jaw and the expression.
            let held;
            let s = if s.pose_prior && pixels_placed_head {
                held = Stage {
                    free: s
                        .free
                        .iter()
                        .copied()
                        .filter(|b| !matches!(b, Rotation | Translation))
                        .collect(),
                    ..s.clone()
                };
                &held
            } else {
                s
            };
            let record = self.solve_stage(views, &mut params, s, rigid.as_ref())?;
            let pixel_stage = s.photometric_weight > 0.0 || s.stereo_weight > 0.0;
            pixels_placed_head |= pixel_stage;
            tracing::debug!(stage = %s.name, cost = record.final_cost, "stage done");
            // The expression stage's prior ties the head to the last rigid, stereo or
            // photometric result: the pixels place the head better than the landmarks do.
            if pixel_stage
                || !s
                    .free
                    .iter()
                    .any(|b| matches!(b, JawOpen | JawRest | Weights))
            {
                rigid = Some(params.pose);
            }
            records.push(record);
        }
        Ok((params, records))
    }

    /// One view's landmark block: composited over its plate, each landmark robustified.
    fn landmark_block(
        &self,
        v: &FrameView,
        weights: &crate::energies::LandmarkWeights,
        blocks: &RigBlocks,
        params: &RigParams,
    ) -> Result<LandmarkBlock, PipelineError> {
        self.landmark_block_on(&self.rig, v, weights, blocks, params)
    }

    /// The same on `rig` (this solver's rig with extra shapes, for the shape fit).
    pub(crate) fn landmark_block_on(
        &self,
        rig: &Arc<Rig>,
        v: &FrameView,
        weights: &crate::energies::LandmarkWeights,
        blocks: &RigBlocks,
        params: &RigParams,
    ) -> Result<LandmarkBlock, PipelineError> {
        Ok(LandmarkBlock::new(
            rig.clone(),
            self.topology.clone(),
            v.appearance.clone(),
            self.network.clone(),
            v.pinhole,
            v.observation.clone(),
            weights,
            blocks.clone(),
            params.clone(),
        )?
        .with_plate_background(&v.plate)?
        .with_landmark_loss(Loss::Huber(self.settings.huber_px)))
    }

    /// The robust landmark cost of `params` under `stage`'s weights, summed over the views
    /// (no derivatives): to pick the better of two starts.
    pub fn cost(
        &self,
        views: &[FrameView],
        params: &RigParams,
        stage: &Stage,
    ) -> Result<f64, PipelineError> {
        let blocks = RigBlocks::rigid();
        let weights = self
            .groups
            .weights(stage.rim_weight, stage.jaw_weight, stage.mouth_weight);
        let values = blocks.values(params);
        let refs: Vec<&[f64]> = values.iter().map(|v| v.as_slice()).collect();
        let mut total = 0.0;
        for v in views {
            let block = self.landmark_block(v, &weights, &blocks, params)?;
            let eval = block.evaluate_full(&refs, &[false])?;
            total += 0.5 * eval.residuals.iter().map(|r| r * r).sum::<f64>();
        }
        Ok(total)
    }

    /// One stereo block per pair of `views` under `stage`'s spacing and weight, on `rig`.
    pub(crate) fn stereo_blocks_on(
        &self,
        rig: &Arc<Rig>,
        views: &[FrameView],
        stage: &Stage,
        blocks: &RigBlocks,
        params: &RigParams,
    ) -> Result<Vec<StereoBlock>, PipelineError> {
        let s = &self.settings;
        let options = StereoOptions {
            spacing_px: stage.stereo_spacing_px,
            sigma: s.stereo_sigma,
            ..Default::default()
        };
        let mut out = Vec::new();
        for (i, a) in views.iter().enumerate() {
            for b in &views[i + 1..] {
                out.push(
                    StereoBlock::new(
                        rig.clone(),
                        &self.topology,
                        &a.appearance,
                        [a.pinhole, b.pinhole],
                        [&a.plate, &b.plate],
                        blocks.clone(),
                        params.clone(),
                        &options,
                        (format!("{}+{}", a.camera, b.camera), a.observation.frame),
                    )?
                    .with_point_loss(Loss::Huber(s.stereo_huber))
                    .with_weight(stage.stereo_weight),
                );
            }
        }
        Ok(out)
    }

    fn solve_stage(
        &self,
        views: &[FrameView],
        params: &mut RigParams,
        stage: &Stage,
        rigid: Option<&Pose>,
    ) -> Result<StageRecord, PipelineError> {
        let start = Instant::now();
        let k = self.rig.blendshapes().len();
        let all = [Rotation, Translation, JawOpen, JawRest, Weights];
        let used: Vec<StageBlock> = all.into_iter().filter(|b| *b != Weights || k > 0).collect();
        let blocks = RigBlocks(used.iter().map(|b| b.rig_block(k)).collect());
        let mut problem = Problem::new();
        let ids: Vec<_> = blocks
            .values(params)
            .iter()
            .map(|v| problem.add_parameter_block(v))
            .collect();
        let invalid = |e: crate::solver::SolverError| PipelineError::Invalid(e.to_string());
        for (b, id) in used.iter().zip(&ids) {
            if !stage.free.contains(b) {
                problem.set_parameter_block_constant(*id).map_err(invalid)?;
            }
            let (lo, hi): (f64, f64) = match b {
                Weights => (0.0, 1.0),
                JawOpen => (-3f64.to_radians(), 35f64.to_radians()),
                _ => continue,
            };
            let n = problem.parameters(*id).len();
            problem
                .set_bounds(*id, &vec![lo; n], &vec![hi; n])
                .map_err(invalid)?;
        }
        let landmark_scale = if stage.stereo_weight > 0.0 {
            self.settings.stereo_landmark_scale
        } else {
            stage.landmark_scale
        };
        let weights = self
            .groups
            .weights(stage.rim_weight, stage.jaw_weight, stage.mouth_weight)
            .scaled(landmark_scale);
        let times = Arc::new(EvalTimes::default());
        for v in views {
            let mut block = self
                .landmark_block(v, &weights, &blocks, params)?
                .with_times(times.clone());
            if stage.edge_weight > 0.0 {
                block = block.with_edges(&self.groups.edges, stage.edge_weight * landmark_scale);
            }
            problem
                .add_residual_block(block, Loss::Trivial, &ids)
                .map_err(invalid)?;
            if stage.photometric_weight > 0.0 {
                let s = &self.settings;
                let block = PhotometricBlock::new(
                    self.rig.clone(),
                    self.topology.clone(),
                    v.appearance.clone(),
                    v.pinhole,
                    &v.plate,
                    &v.observation.crop,
                    s.photometric_resolution,
                    blocks.clone(),
                    params.clone(),
                    s.photometric_sigma,
                    (v.camera.clone(), v.observation.frame),
                )?
                .with_pixel_loss(Loss::Huber(s.photometric_huber))
                .with_weight(stage.photometric_weight)
                .with_bin(stage.photometric_bin)
                .with_times(times.clone());
                problem
                    .add_residual_block(block, Loss::Trivial, &ids)
                    .map_err(invalid)?;
            }
        }
        if stage.stereo_weight > 0.0 {
            for block in self.stereo_blocks_on(&self.rig, views, stage, &blocks, params)? {
                problem
                    .add_residual_block(block, Loss::Trivial, &ids)
                    .map_err(invalid)?;
            }
        }
        if stage.pose_prior
            && let Some(rigid) = rigid
        {
            let s = &self.settings;
            let rot = PriorBlock::new(
                rigid.rotation.as_array().to_vec(),
                &[s.prior_rotation_rad; 3],
            );
            let trans = PriorBlock::new(
                rigid.translation.iter().copied().collect(),
                &[s.prior_translation_m; 3],
            );
            if let (Some(rot), Some(trans)) = (rot, trans) {
                problem
                    .add_residual_block(rot, Loss::Trivial, &[ids[0]])
                    .map_err(invalid)?;
                problem
                    .add_residual_block(trans, Loss::Trivial, &[ids[1]])
                    .map_err(invalid)?;
            }
        }
        if k > 0
            && stage.free.contains(&Weights)
            && let Some(l2) = PriorBlock::l2(k, self.settings.weight_lambda)
        {
            problem
                .add_residual_block(l2, Loss::Trivial, &[ids[used.len() - 1]])
                .map_err(invalid)?;
        }
        let summary = problem
            .solve(&SolverOptions {
                max_iterations: ((stage.max_iterations as f64 * self.settings.iteration_scale)
                    .round() as usize)
                    .max(1),
                function_tolerance: self.settings.function_tolerance,
                // In Jacobi-scaled units; the default wastes the first steps shrinking it.
                initial_trust_region_radius: if stage.photometric_weight > 0.0
                    || stage.stereo_weight > 0.0
                {
                    self.settings.photometric_trust_radius
                } else {
                    self.settings.initial_trust_radius
                },
                ..Default::default()
            })
            .map_err(|e| PipelineError::Invalid(format!("stage {}: {e}", stage.name)))?;
        let values: Vec<&[f64]> = ids.iter().map(|id| problem.parameters(*id)).collect();
        blocks.apply(params, &values);
        Ok(StageRecord {
            name: stage.name.clone(),
            initial_cost: summary.initial_cost,
            final_cost: summary.final_cost,
            iterations: summary.num_iterations(),
            accepted: summary.num_successful_steps,
            termination: format!("{:?}", summary.termination),
            failed_evaluations: summary.num_failed_evaluations,
            last_evaluation_failure: summary
                .last_evaluation_failure
                .as_ref()
                .map(ToString::to_string),
            seconds: start.elapsed().as_secs_f64(),
            network_seconds: times.network_seconds(),
            render_seconds: times.render_seconds(),
            linear_algebra_seconds: (summary.normal_equations_time + summary.linear_solver_time)
                .as_secs_f64(),
            rotation_xyz_rad: params.pose.rotation.as_array(),
            translation_m: params.pose.translation.into(),
        })
    }
}
