//! `facesolve solve`: the head pose, jaw and blendshape curves of every frame of a shoot
//! (Bao et al. Sec. 3, 4, 5, 8.1, 8.2, 8.4 on calibrated multi-camera capture). The "results"
//! room of docs/architecture.md; docs/pipeline.md describes the schedule and the run directory.
//!
//! Data flow, one file per step:
//! - [`camera`]: a shoot camera, its undistortion and the undistorted pinhole;
//! - [`cache`]: plate observations (detector, crop, landmark targets) cached in the run;
//! - [`observe`]: a plate's observation through that cache (shared with `calib check`);
//! - [`groups`]: the stages' landmark groups, from the rig's jaw weights and regions;
//! - [`pnp`]: the PnP baseline, which also starts the first frame;
//! - [`appearance`]: texture and lighting fitted on a near-neutral frame;
//! - [`shape`]: the actor's shape, a smooth correction of the rig's skin, fitted with two or
//!   more cameras;
//! - [`stages`]: the per-frame schedule of Dogleg problems;
//! - [`overlay`]: render-over-plate pictures with landmark correspondences;
//! - [`offsets`]: how far the networks see the render from the plate at a reference pose;
//! - [`flow`]: plate flow between frames, cached in the run;
//! - [`temporal`]: infill of the frames without a solve, and refinement over time;
//! - [`run`]: the run directory's files, written atomically, resumable.
//!
//! Over 700 lines because the orchestration (request, context, appearance frame, chunk loop,
//! assembly of the tracks and `run.json`) reads top to bottom in one place; each step it calls
//! has its own file.

pub mod appearance;
pub mod cache;
pub mod camera;
pub mod flow;
pub mod groups;
pub mod observe;
pub mod offsets;
pub mod overlay;
pub mod pnp;
pub mod run;
pub mod shape;
pub mod stages;
pub mod temporal;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use facesolve_cameras::{LinearImage, Shoot};
use serde::{Deserialize, Serialize};

use crate::energies::{
    Appearance, CropJitter, EnergyError, LandmarkWeights, ObserveOptions, PlateObservation,
    RigBlock,
};
use crate::networks::store::{ModelId, ModelStore};
use crate::render::MeshTopology;
use crate::rig::{Pose, Rig, RigParams};
use appearance::{AppearanceOptions, AppearanceRecord, AppearanceView, FittedAppearance};
use camera::SolveCamera;
use groups::LandmarkGroups;
use observe::Observer;
use pnp::{LandmarkModel, PnpView};
use run::{FrameRecord, ParamsRecord, RunDir, write_atomic};
use stages::{FrameSolver, FrameView, StageRecord, StageSettings};
use temporal::TemporalSettings;

/// What went wrong, naming the file, camera or frame.
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    #[error("{}: {message}", path.display())]
    File { path: PathBuf, message: String },
    #[error("camera '{camera}': {message}")]
    Camera { camera: String, message: String },
    #[error("camera '{camera}' frame {frame}: plate {}: {message}", path.display())]
    Plate {
        camera: String,
        frame: i64,
        path: PathBuf,
        message: String,
    },
    #[error(transparent)]
    Energy(#[from] EnergyError),
    #[error("{0}")]
    Invalid(String),
}

/// Frames between cold-start keyframes by default (half a second at 24 fps).
pub const DEFAULT_KEYFRAME_INTERVAL: usize = 12;

/// The first frame of `frame`'s keyframe segment: the cold-started frame its warm starts chain
/// back to (`interval` 0: the shoot's first frame).
pub fn segment_start(frame: i64, first_frame: i64, interval: usize) -> i64 {
    if interval == 0 || frame <= first_frame {
        return first_frame.min(frame);
    }
    let k = interval as i64;
    first_frame + (frame - first_frame) / k * k
}

/// The solve's settings (recorded in `RUN/settings.json`; a rerun must use the same).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SolveSettings {
    pub stages: StageSettings,
    /// Fit a texture and per-camera lighting on a near-neutral frame (else the rig's own
    /// procedural albedo and a fixed light).
    pub fit_appearance: bool,
    pub appearance: AppearanceOptions,
    /// Landmarks averaged over an n x n grid of crops one crop pixel apart (1: none).
    pub crop_jitter: usize,
    /// Frames whose landmark network presence is lower are failed.
    pub min_presence: f64,
    /// Every frame from the full schedule and its own PnP start (no warm start).
    pub cold_every_frame: bool,
    /// Keyframes: the shoot's first frame and every `keyframe_interval`-th frame after it start
    /// cold whatever the chunking, every other frame warm from its predecessor (0: only the
    /// shoot's first frame). A chunk that begins between two keyframes first re-solves the
    /// frames since the last keyframe (or the last finished one) as warm-up, so a frame's
    /// result does not depend on the chunk it ran in (docs/farm.md, "Chunk invariance").
    pub keyframe_interval: usize,
    /// A track (`matchmove.json` or `.chan`, e.g. an artist's matchmove of a reference frame)
    /// whose head pose at the appearance frame the appearance is fitted at, instead of the
    /// rigid solve's.
    pub appearance_track: Option<PathBuf>,
    /// A track whose frames start from its head pose, jaw and weights with the warm schedule
    /// (refining an existing matchmove) instead of the previous frame's or the PnP pose.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub start_track: Option<PathBuf>,
    /// The actor's shape correction (`shape.rs`); runs recorded before it existed had none.
    #[serde(default = "shape::ShapeOptions::absent")]
    pub shape: shape::ShapeOptions,
}

impl Default for SolveSettings {
    fn default() -> Self {
        Self {
            stages: StageSettings::default(),
            fit_appearance: true,
            appearance: AppearanceOptions::default(),
            crop_jitter: 1,
            min_presence: 0.5,
            cold_every_frame: false,
            keyframe_interval: DEFAULT_KEYFRAME_INTERVAL,
            appearance_track: None,
            start_track: None,
            shape: shape::ShapeOptions::default(),
        }
    }
}

/// One `facesolve solve` invocation.
#[derive(Clone, Debug)]
pub struct SolveRequest {
    pub shoot: PathBuf,
    pub out: PathBuf,
    /// Cameras to use (all of the manifest's when `None`).
    pub cameras: Option<Vec<String>>,
    /// Inclusive frame range (the manifest's when `None`).
    pub frames: Option<(i64, i64)>,
    /// Frames to draw overlays of.
    pub overlays: Vec<i64>,
    /// Only assemble the run's tracks from its finished frames.
    pub merge_only: bool,
    /// Only record the settings and fit the appearance (a farm job's first task), no frames.
    pub prepare_only: bool,
    /// Keyframe segments solved in parallel.
    pub jobs: usize,
    pub settings: SolveSettings,
    /// The temporal stage's settings (not part of `settings.json`: they change only the
    /// assembled tracks).
    pub temporal: TemporalSettings,
    pub progress: bool,
}

/// What a run did.
#[derive(Clone, Debug)]
pub struct SolveOutcome {
    pub solved: usize,
    pub failed: usize,
    /// Frames found finished and kept.
    pub kept: usize,
    /// Frames of the shoot without a record yet (other processes' ranges).
    pub missing: usize,
    pub seconds: f64,
}

/// Everything the frames share.
struct Context {
    shoot: Shoot,
    cameras: Vec<SolveCamera>,
    observer: Observer,
    solver: FrameSolver,
    base_appearance: Appearance,
    landmark_model: Option<LandmarkModel>,
    settings: SolveSettings,
    start_track: Option<crate::report::track::Track>,
}

/// A camera's plate at a frame: the observation or why there is none, and the plate.
struct Observed {
    observation: Result<PlateObservation, String>,
    plate: Arc<LinearImage>,
}

impl Context {
    fn observe(&self, c: usize, frame: i64) -> Result<Observed, PipelineError> {
        let o = self
            .observer
            .observe(&self.shoot.cameras, &self.cameras[c], frame, true)?;
        Ok(Observed {
            observation: o.observation,
            plate: o.plate.expect("asked for the plate"),
        })
    }

    fn rig_names(&self) -> &[String] {
        self.solver.rig.blendshape_names()
    }

    fn pnp(&self, views: &[FrameView]) -> Option<pnp::PnpFit> {
        let model = self.landmark_model.as_ref()?;
        let pv: Vec<PnpView> = views
            .iter()
            .map(|v| PnpView {
                camera: &v.pinhole,
                observation: &v.observation,
            })
            .collect();
        match pnp::pnp_joint(model, &pv) {
            Ok(fit) => Some(fit),
            Err(e) => {
                tracing::warn!("PnP failed: {e}");
                None
            }
        }
    }

    /// The neutral rig at the joint PnP pose of `views`, or the forward-facing default where
    /// PnP fails.
    fn pnp_start(&self, views: &[FrameView]) -> RigParams {
        self.pnp(views)
            .map(|fit| {
                let mut p = self.solver.rig.neutral_params();
                p.pose = fit.pose;
                p
            })
            .unwrap_or_else(|| self.default_start())
    }

    /// The rig facing the reference camera: the manifest's forward-facing default.
    fn default_start(&self) -> RigParams {
        let mut p = self.solver.rig.neutral_params();
        p.pose = Pose::facing_camera(0.9);
        p
    }
}

pub(crate) fn models_sha256(store: &ModelStore) -> Result<Vec<String>, PipelineError> {
    let manifest = store
        .manifest()
        .map_err(|e| PipelineError::Invalid(e.to_string()))?;
    ModelId::ALL
        .iter()
        .map(|id| {
            manifest
                .models
                .get(id.stem())
                .map(|e| e.onnx_sha256.clone())
                .ok_or_else(|| {
                    PipelineError::Invalid(format!(
                        "model {} is not fetched; run `facesolve models fetch`",
                        id.name()
                    ))
                })
        })
        .collect()
}

fn sha256_of(path: &Path) -> String {
    crate::networks::store::sha256_file(path).unwrap_or_else(|e| format!("unreadable: {e}"))
}

/// A run directory opened for a request: its shoot, cameras and frame ranges, its settings
/// recorded (or checked against the recorded ones).
pub struct OpenRun {
    pub shoot: Shoot,
    pub cameras: Vec<String>,
    /// The shoot's frame range.
    pub shoot_frames: (i64, i64),
    /// The request's frame range.
    pub frames: (i64, i64),
    pub run: RunDir,
}

/// Reads the shoot, checks the cameras and the frame range, creates the run directory and
/// records its settings, or refuses when it holds another run's (what every `solve` does
/// first; `farm submit` does it before any task runs).
pub fn open_run(request: &SolveRequest) -> Result<OpenRun, PipelineError> {
    let shoot = Shoot::read(&request.shoot).map_err(|e| PipelineError::Invalid(e.to_string()))?;
    let manifest_path = request.shoot.clone();
    let names = shoot
        .manifest
        .select_cameras(request.cameras.as_deref())
        .map_err(|message| PipelineError::File {
            path: manifest_path.clone(),
            message,
        })?;
    if names.is_empty() {
        return Err(PipelineError::Invalid("no cameras selected".into()));
    }
    let (first, last) = (
        shoot.manifest.shoot.first_frame,
        shoot.manifest.shoot.last_frame,
    );
    let (a, b) = request.frames.unwrap_or((first, last));
    if a > b || a < first || b > last {
        return Err(PipelineError::File {
            path: manifest_path,
            message: format!("frames {a}-{b} are outside the shoot's {first}-{last}"),
        });
    }
    let run = RunDir::new(&request.out);
    std::fs::create_dir_all(&run.root).map_err(|e| PipelineError::File {
        path: run.root.clone(),
        message: e.to_string(),
    })?;
    let settings_record = serde_json::json!({
        "manifest_sha256": sha256_of(&request.shoot),
        "rig": shoot.manifest.rig.spec,
        "cameras": names,
        "settings": request.settings,
    });
    run.check_settings_with(&settings_record, |old| {
        let mut old = old.clone();
        if let Some(recorded) = old.get_mut("settings")
            && let Ok(read) = serde_json::from_value::<SolveSettings>(recorded.clone())
        {
            *recorded = serde_json::to_value(read).expect("settings serialise");
        }
        old
    })?;
    Ok(OpenRun {
        shoot,
        cameras: names,
        shoot_frames: (first, last),
        frames: (a, b),
        run,
    })
}

/// Solves a shoot into `request.out` (docs/pipeline.md).
pub fn solve(request: &SolveRequest) -> Result<SolveOutcome, PipelineError> {
    let started = Instant::now();
    let OpenRun {
        shoot,
        cameras: names,
        shoot_frames: (first, last),
        frames: (a, b),
        run,
    } = open_run(request)?;
    if request.merge_only {
        let (records, missing) = collect_records(&run, first, last)?;
        let ctx = if missing == 0 {
            Some(load_context(
                shoot.clone(),
                &names,
                &run,
                &request.settings,
            )?)
        } else {
            None
        };
        assemble(
            &run,
            &shoot,
            &request.shoot,
            &names,
            &records,
            &request.settings,
            &request.temporal,
            ctx.as_ref(),
            request.progress,
        )?;
        return Ok(SolveOutcome {
            solved: records
                .values()
                .filter(|r| r.solved_params().is_some())
                .count(),
            failed: records
                .values()
                .filter(|r| r.solved_params().is_none())
                .count(),
            kept: records.len(),
            missing,
            seconds: started.elapsed().as_secs_f64(),
        });
    }
    let mut ctx = load_context(shoot, &names, &run, &request.settings)?;
    let appearances = appearance_for_run(&ctx, &run)?;
    shape_for_run(&mut ctx, &run, &appearances)?;
    if request.prepare_only {
        let (records, missing) = collect_records(&run, first, last)?;
        return Ok(SolveOutcome {
            solved: 0,
            failed: 0,
            kept: records.len(),
            missing,
            seconds: started.elapsed().as_secs_f64(),
        });
    }
    let interval = if request.settings.cold_every_frame {
        1
    } else {
        request.settings.keyframe_interval
    };
    let groups = parallel_groups(a, b, first, interval, request.jobs);
    let frames: Vec<i64> = (a..=b).collect();
    let bar = request
        .progress
        .then(|| crate::progress::bar(frames.len() as u64, "solve"));
    let counts = std::sync::Mutex::new((0usize, 0usize, 0usize));
    let results: Vec<Result<(), PipelineError>> = std::thread::scope(|s| {
        let handles: Vec<_> = groups
            .iter()
            .map(|&(lo, hi)| {
                let range = &frames[(lo - a) as usize..=(hi - a) as usize];
                let ctx = &ctx;
                let run = &run;
                let bar = bar.as_ref();
                let appearances = &appearances;
                let counts = &counts;
                s.spawn(move || {
                    solve_chunk(ctx, run, range, appearances, &request.overlays, bar, counts)
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| {
                h.join().unwrap_or_else(|_| {
                    Err(PipelineError::Invalid("a solve thread panicked".into()))
                })
            })
            .collect()
    });
    if let Some(bar) = &bar {
        bar.finish_and_clear();
    }
    for r in results {
        r?;
    }
    let (solved, failed, kept) = *counts.lock().expect("counts");
    let (records, missing) = collect_records(&run, first, last)?;
    if missing == 0 {
        assemble(
            &run,
            &ctx.shoot,
            &request.shoot,
            &names,
            &records,
            &request.settings,
            &request.temporal,
            Some(&ctx),
            request.progress,
        )?;
    } else {
        tracing::info!(
            missing,
            "frames of the shoot not solved yet; the last process (or --merge) assembles solved.json"
        );
    }
    Ok(SolveOutcome {
        solved,
        failed,
        kept,
        missing,
        seconds: started.elapsed().as_secs_f64(),
    })
}

/// Splits `a..=b` into at most `jobs` contiguous groups of whole keyframe segments (so no
/// thread re-solves another's frames as warm-up).
fn parallel_groups(a: i64, b: i64, first: i64, interval: usize, jobs: usize) -> Vec<(i64, i64)> {
    let mut segments: Vec<(i64, i64)> = Vec::new();
    for f in a..=b {
        match segments.last_mut() {
            Some(s) if segment_start(f, first, interval) == segment_start(s.0, first, interval) => {
                s.1 = f
            }
            _ => segments.push((f, f)),
        }
    }
    let per = segments.len().div_ceil(jobs.max(1)).max(1);
    segments
        .chunks(per)
        .map(|g| (g[0].0, g[g.len() - 1].1))
        .collect()
}

fn load_context(
    shoot: Shoot,
    names: &[String],
    run: &RunDir,
    settings: &SolveSettings,
) -> Result<Context, PipelineError> {
    let observe = ObserveOptions {
        jitter: CropJitter::grid(settings.crop_jitter.max(1), 1.0),
        min_presence: settings.min_presence,
        ..Default::default()
    };
    let observer = Observer::load(&run.root, observe)?;
    let network = observer.network.clone();
    let spec = &shoot.manifest.rig.spec;
    let spec_path = if spec == "demo" {
        spec.clone()
    } else {
        shoot.resolve(Path::new(spec)).display().to_string()
    };
    let rig =
        Rig::load(&spec_path).map_err(|e| PipelineError::Invalid(format!("rig {spec}: {e}")))?;
    let base_appearance = Appearance::for_rig(&rig, nalgebra::Vector3::new(0.3, -0.5, -1.0));
    let rig = if settings.fit_appearance {
        appearance::texture_rig(&rig)?
    } else {
        rig
    };
    let rig = match read_shape_record(run)? {
        Some(rec) => rec.apply(&rig).map_err(|message| PipelineError::File {
            path: run.root.join("shape.json"),
            message,
        })?,
        None => rig,
    };
    let start_track = match &settings.start_track {
        Some(path) => Some(
            crate::report::track::Track::read(path)
                .map_err(|e| PipelineError::Invalid(format!("--start-track: {e}")))?,
        ),
        None => None,
    };
    let interior = LandmarkWeights::facemesh_interior_over_rim(0.25);
    let landmark_model = LandmarkModel::canonical(rig.neutral(), &interior);
    let groups = LandmarkGroups::new(&rig);
    let topology = Arc::new(MeshTopology::new(rig.triangles()));
    let cameras = names
        .iter()
        .map(|n| {
            let cam = shoot
                .cameras
                .get(n)
                .map_err(|e| PipelineError::Invalid(e.to_string()))?;
            SolveCamera::new(cam)
        })
        .collect::<Result<Vec<_>, _>>()?;
    Ok(Context {
        shoot,
        cameras,
        observer,
        solver: FrameSolver {
            rig: Arc::new(rig),
            topology,
            network,
            groups,
            settings: settings.stages.clone(),
        },
        base_appearance,
        landmark_model,
        settings: settings.clone(),
        start_track,
    })
}

/// Cameras without an observation at a frame, with the reason.
type CameraFailures = Vec<(String, String)>;

/// The views of one frame (cameras with an observation) and the cameras without one.
fn frame_views(
    ctx: &Context,
    frame: i64,
    appearances: &[Arc<Appearance>],
) -> Result<(Vec<FrameView>, CameraFailures), PipelineError> {
    let mut views = Vec::new();
    let mut failures = Vec::new();
    for (c, cam) in ctx.cameras.iter().enumerate() {
        let o = ctx.observe(c, frame)?;
        match o.observation {
            Ok(observation) => views.push(FrameView {
                camera: cam.name().into(),
                pinhole: cam.pinhole,
                observation,
                plate: o.plate,
                appearance: appearances[c].clone(),
            }),
            Err(reason) => failures.push((cam.name().to_string(), reason)),
        }
    }
    Ok((views, failures))
}

/// Near-neutral frames, best first: mouth closed and facing the cameras, seen by every camera.
/// Scored on the plate landmarks (lip gap and nose offset, relative to the eye distance) of up
/// to eight frames spread over the shoot; the manifest's `[solve] appearance_frame` comes first
/// when it is set.
fn choose_appearance_frames(ctx: &Context, count: usize) -> Result<Vec<i64>, PipelineError> {
    let given = ctx.shoot.manifest.solve.appearance_frame;
    let mut chosen: Vec<i64> = given.into_iter().collect();
    if chosen.len() >= count {
        return Ok(chosen);
    }
    let (first, last) = (
        ctx.shoot.manifest.shoot.first_frame,
        ctx.shoot.manifest.shoot.last_frame,
    );
    let n = (last - first + 1) as usize;
    let step = n.div_ceil(8).max(1);
    let mut scored: Vec<(f64, i64)> = Vec::new();
    for f in (first..=last).step_by(step) {
        if Some(f) == given {
            continue;
        }
        let mut score = 0.0;
        let mut ok = true;
        for c in 0..ctx.cameras.len() {
            match ctx.observe(c, f)?.observation {
                Ok(o) => {
                    let t = &o.targets;
                    let d = |a: usize, b: usize| (t[a][0] - t[b][0]).hypot(t[a][1] - t[b][1]);
                    let iod = d(33, 263).max(1.0);
                    let mid_x = 0.5 * (t[33][0] + t[263][0]);
                    score += d(13, 14) / iod + ((t[1][0] - mid_x) / iod).abs();
                }
                Err(_) => ok = false,
            }
        }
        if ok {
            scored.push((score, f));
        }
    }
    scored.sort_by(|a, b| a.0.total_cmp(&b.0));
    chosen.extend(scored.iter().map(|s| s.1).take(count - chosen.len()));
    if chosen.is_empty() {
        return Err(PipelineError::Invalid(
            "no sampled frame has a face in every camera to fit the appearance on; set \
             [solve] appearance_frame in the manifest"
                .into(),
        ));
    }
    Ok(chosen)
}

/// The frames the actor's shape is fitted on: of up to 12 frames sampled over the shoot with a
/// face in every camera, those whose lip gap is under the median, ordered by how far the head
/// is turned in the first camera; the most neutral, the two ends of that order and the frames
/// spread evenly between them, `SHAPE_FRAMES` in all (a shape seen only from the front leaves
/// the side of the face to the pose, and each frame's noise averages out over more).
const SHAPE_FRAMES: usize = 5;

fn choose_shape_frames(ctx: &Context) -> Result<Vec<i64>, PipelineError> {
    let (first, last) = (
        ctx.shoot.manifest.shoot.first_frame,
        ctx.shoot.manifest.shoot.last_frame,
    );
    let n = (last - first + 1) as usize;
    let step = n.div_ceil(12).max(1);
    // (lip gap, signed nose offset in the first camera, frame), both over the eye distance.
    let mut sampled: Vec<(f64, f64, i64)> = Vec::new();
    for f in (first..=last).step_by(step) {
        let mut lip = 0.0;
        let mut turn = None;
        let mut ok = true;
        for c in 0..ctx.cameras.len() {
            match ctx.observe(c, f)?.observation {
                Ok(o) => {
                    let t = &o.targets;
                    let d = |a: usize, b: usize| (t[a][0] - t[b][0]).hypot(t[a][1] - t[b][1]);
                    let iod = d(33, 263).max(1.0);
                    lip += d(13, 14) / iod;
                    turn.get_or_insert((t[1][0] - 0.5 * (t[33][0] + t[263][0])) / iod);
                }
                Err(_) => ok = false,
            }
        }
        if let (true, Some(turn)) = (ok, turn) {
            sampled.push((lip, turn, f));
        }
    }
    if sampled.is_empty() {
        return Ok(Vec::new());
    }
    let mut lips: Vec<f64> = sampled.iter().map(|s| s.0).collect();
    lips.sort_by(f64::total_cmp);
    let median_lip = lips[lips.len() / 2];
    let closed: Vec<&(f64, f64, i64)> = sampled.iter().filter(|s| s.0 <= median_lip).collect();
    let neutral = closed
        .iter()
        .min_by(|a, b| (a.0 + a.1.abs()).total_cmp(&(b.0 + b.1.abs())))
        .map(|s| s.2);
    let mut by_turn = closed.clone();
    by_turn.sort_by(|a, b| a.1.total_cmp(&b.1));
    let spread = (0..SHAPE_FRAMES - 1).map(|k| {
        let at = (k * (by_turn.len() - 1)) as f64 / (SHAPE_FRAMES - 2) as f64;
        by_turn[at.round() as usize].2
    });
    let mut frames: Vec<i64> = Vec::new();
    for f in neutral.into_iter().chain(spread) {
        if !frames.contains(&f) {
            frames.push(f);
        }
    }
    Ok(frames)
}

/// `RUN/appearance.json`, when the run has fitted its appearance.
pub(crate) fn read_appearance_record(
    run: &RunDir,
) -> Result<Option<AppearanceRecord>, PipelineError> {
    read_run_record(run, "appearance.json", "the appearance")
}

/// `RUN/shape.json`, when the run has fitted the actor's shape.
pub(crate) fn read_shape_record(run: &RunDir) -> Result<Option<shape::ShapeRecord>, PipelineError> {
    read_run_record(run, "shape.json", "the shape")
}

/// A JSON record a run fits once (`None` before it has), or an error naming the file and
/// saying that deleting it fits `what` again.
fn read_run_record<T: serde::de::DeserializeOwned>(
    run: &RunDir,
    name: &str,
    what: &str,
) -> Result<Option<T>, PipelineError> {
    let json = run.root.join(name);
    let text = match std::fs::read_to_string(&json) {
        Ok(text) => text,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => {
            return Err(PipelineError::File {
                path: json,
                message: e.to_string(),
            });
        }
    };
    serde_json::from_str(&text)
        .map(Some)
        .map_err(|e| PipelineError::File {
            path: json,
            message: format!("unreadable ({e}); delete it to fit {what} again"),
        })
}

/// Fits the actor's shape on the shape frames (where two or more cameras see them), with the
/// fitted appearance, once per run, stores it as `RUN/shape.json` and makes it part of the
/// solver's rig; a run that has the record already got it from `load_context`.
fn shape_for_run(
    ctx: &mut Context,
    run: &RunDir,
    appearances: &[Arc<Appearance>],
) -> Result<(), PipelineError> {
    let options = ctx.settings.shape.clone();
    if !options.fit || ctx.cameras.len() < 2 || run.root.join("shape.json").exists() {
        return Ok(());
    }
    let frames = choose_shape_frames(ctx)?;
    let _span = tracing::info_span!("shape", frames = ?frames).entered();
    let schedule: Vec<_> = stages::cold_schedule()
        .into_iter()
        .take(3)
        .chain(stages::stereo_stages())
        .collect();
    let mut sets = Vec::new();
    let mut used = Vec::new();
    for &frame in &frames {
        let (views, _) = frame_views(ctx, frame, appearances)?;
        if views.len() < 2 {
            continue;
        }
        let start = ctx.pnp_start(&views);
        let (p, _) = ctx.solver.solve(&views, &start, &schedule, |_| {})?;
        sets.push((views, p));
        used.push(frame);
    }
    let rec = if sets.len() < shape::MIN_SHAPE_FRAMES {
        let reason = format!(
            "{} frame(s) with a face in two or more cameras to fit it on, {} needed",
            sets.len(),
            shape::MIN_SHAPE_FRAMES
        );
        tracing::info!(%reason, "no shape fitted");
        shape::ShapeRecord::skipped(used, options.degree, reason)
    } else {
        let fit = shape::fit_shape(&ctx.solver, &sets, &options)?;
        let rec = shape::record(&ctx.solver.rig, used, options.degree, &fit);
        tracing::info!(
            rms_mm = rec.rms_mm,
            max_mm = rec.max_mm,
            initial_cost = rec.initial_cost,
            final_cost = rec.final_cost,
            "shape fitted"
        );
        rec
    };
    let rig = rec.apply(&ctx.solver.rig).map_err(PipelineError::Invalid)?;
    write_atomic(
        &run.root.join("shape.json"),
        (serde_json::to_string_pretty(&rec).expect("serialises") + "\n").as_bytes(),
    )?;
    ctx.solver.rig = Arc::new(rig);
    Ok(())
}

/// The per-camera appearances of the run: fitted once and stored in RUN (so every chunk and
/// rerun uses the same), or the procedural one when fitting is off.
fn appearance_for_run(ctx: &Context, run: &RunDir) -> Result<Vec<Arc<Appearance>>, PipelineError> {
    let base = Arc::new(ctx.base_appearance.clone());
    if !ctx.settings.fit_appearance {
        return Ok(vec![base; ctx.cameras.len()]);
    }
    let json = run.root.join("appearance.json");
    let raw = run.root.join("appearance_texture.f32");
    let names: Vec<String> = ctx.cameras.iter().map(|c| c.name().to_string()).collect();
    if let Some(rec) = read_appearance_record(run)? {
        let bytes = std::fs::read(&raw).map_err(|e| PipelineError::File {
            path: raw.clone(),
            message: e.to_string(),
        })?;
        let texture =
            appearance::texture_from_bytes(rec.texture_size, &bytes).ok_or_else(|| {
                PipelineError::File {
                    path: raw.clone(),
                    message: format!("is not a {0}x{0} RGB f32 texture", rec.texture_size),
                }
            })?;
        if rec.cameras != names || rec.lighting.len() != names.len() {
            return Err(PipelineError::File {
                path: json,
                message: "was fitted for other cameras".into(),
            });
        }
        let fitted = FittedAppearance {
            texture,
            lighting: rec
                .lighting
                .iter()
                .map(|l| crate::render::ShLighting {
                    coefficients: l.clone().try_into().unwrap_or([[0.0; 3]; 9]),
                })
                .collect(),
            rms_before: rec.rms_before,
            rms_after: rec.rms_after,
        };
        return Ok((0..names.len())
            .map(|c| Arc::new(fitted.for_camera(c, &ctx.base_appearance)))
            .collect());
    }
    let frames = choose_appearance_frames(ctx, ctx.settings.appearance.frames.max(1))?;
    let _span = tracing::info_span!("appearance", frames = ?frames).entered();
    let procedural = vec![base.clone(); ctx.cameras.len()];
    let track = match &ctx.settings.appearance_track {
        Some(path) => Some((
            path,
            crate::report::track::Track::read(path)
                .map_err(|e| PipelineError::Invalid(e.to_string()))?,
        )),
        None => None,
    };
    // Per appearance frame: its views (every camera) and its parameters.
    let mut sets: Vec<(i64, Vec<FrameView>, RigParams)> = Vec::new();
    for &frame in &frames {
        let (views, failures) = frame_views(ctx, frame, &procedural)?;
        if !failures.is_empty() {
            return Err(PipelineError::Invalid(format!(
                "appearance frame {frame}: {}",
                failures
                    .iter()
                    .map(|(c, m)| format!("{c}: {m}"))
                    .collect::<Vec<_>>()
                    .join("; ")
            )));
        }
        let mut params = ctx.pnp_start(&views);
        if let Some((path, track)) = &track {
            let f = track
                .frames
                .get(&frame)
                .ok_or_else(|| PipelineError::File {
                    path: (*path).clone(),
                    message: format!("has no frame {frame} (an appearance frame)"),
                })?;
            params.pose = f.pose;
            if let Some(j) = f.jaw {
                params.jaw = j;
            }
        }
        sets.push((frame, views, params));
    }
    let frame = frames[0];
    // The landmark rigid stages and the stereo stages (which need no texture) first; once a
    // texture exists, only the photometric ones (the landmark stages would pull the head back
    // to where the landmarks' bias puts it).
    let rigid: Vec<_> = stages::cold_schedule()
        .into_iter()
        .take(3)
        .chain(stages::stereo_stages())
        .collect();
    let photometric = stages::photometric_stages();
    let mut fitted = None;
    // Pose with the current appearance, then the appearance at those poses, for a few rounds,
    // so the poses the texture is fitted at are no longer the ones the procedural albedo
    // biased.
    let rounds = if track.is_some() {
        1
    } else {
        ctx.settings.appearance.pose_rounds.max(1)
    };
    for round in 0..rounds {
        if track.is_none() {
            let schedule = if round > 0 && ctx.settings.stages.photometric {
                &photometric
            } else {
                &rigid
            };
            for (frame, views, params) in &mut sets {
                let (p, _) = ctx.solver.solve(views, params, schedule, |_| {})?;
                *params = p;
                tracing::info!(
                    round,
                    frame = *frame,
                    rotation = ?params.pose.rotation.as_array(),
                    translation = ?params.pose.translation.as_slice(),
                    "appearance frame pose"
                );
            }
        }
        let av: Vec<AppearanceView> = sets
            .iter()
            .flat_map(|(_, views, params)| {
                views.iter().enumerate().map(|(c, v)| AppearanceView {
                    camera: v.pinhole,
                    plate: &v.plate,
                    params: params.clone(),
                    lighting: c,
                })
            })
            .collect();
        let f = appearance::fit_appearance(
            &ctx.solver.rig,
            &ctx.solver.topology,
            &av,
            ctx.cameras.len(),
            &ctx.base_appearance.lighting,
            ctx.base_appearance.options,
            &ctx.settings.appearance,
        )?;
        for (_, views, _) in &mut sets {
            for (c, v) in views.iter_mut().enumerate() {
                v.appearance = Arc::new(f.for_camera(c, &ctx.base_appearance));
            }
        }
        fitted = Some(f);
    }
    let mut fitted = fitted.expect("at least one round ran");
    // The run's frames see the texture as stored (f32 texels), in this process as in every
    // later one (chunks, resumes): a texel's rounding moves a solve by up to a degree
    // (docs/farm.md, "Chunk invariance").
    let stored = appearance::texture_bytes(&fitted.texture);
    fitted.texture = appearance::texture_from_bytes(fitted.texture.width, &stored)
        .expect("a texture reads back from its own bytes");
    let rec = AppearanceRecord {
        frame,
        frames: frames.clone(),
        cameras: names.clone(),
        texture_size: fitted.texture.width,
        lighting: fitted
            .lighting
            .iter()
            .map(|l| l.coefficients.to_vec())
            .collect(),
        rms_before: fitted.rms_before,
        rms_after: fitted.rms_after,
        options: ctx.settings.appearance.clone(),
    };
    let mut png = Vec::new();
    appearance::texture_png(&fitted.texture)
        .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .map_err(|e| PipelineError::Invalid(e.to_string()))?;
    write_atomic(&run.root.join("appearance_texture.png"), &png)?;
    write_atomic(&raw, &stored)?;
    write_atomic(
        &json,
        (serde_json::to_string_pretty(&rec).expect("serialises") + "\n").as_bytes(),
    )?;
    tracing::info!(
        frame,
        rms_before = fitted.rms_before,
        rms_after = fitted.rms_after,
        "appearance fitted"
    );
    Ok((0..names.len())
        .map(|c| Arc::new(fitted.for_camera(c, &ctx.base_appearance)))
        .collect())
}

impl Context {
    /// The cold-started frame `frame`'s warm starts chain back to.
    fn segment_start(&self, frame: i64) -> i64 {
        if self.settings.cold_every_frame {
            return frame;
        }
        segment_start(
            frame,
            self.shoot.manifest.shoot.first_frame,
            self.settings.keyframe_interval,
        )
    }
}

/// The start `frame` gets in a run that solved its keyframe segment from the beginning: `None`
/// (cold) at a keyframe, else the result of `frame - 1`, from its record or, where the frames
/// before it are not finished (another chunk's), re-solved since the latest finished frame or
/// the keyframe. Re-solved frames are not written: they belong to another chunk.
fn warm_up(
    ctx: &Context,
    run: &RunDir,
    frame: i64,
    appearances: &[Arc<Appearance>],
) -> Result<Option<RigParams>, PipelineError> {
    let k = ctx.segment_start(frame);
    let mut previous = None;
    let mut from = k;
    for f in (k..frame).rev() {
        if let Some(rec) = run.read_frame(f)? {
            previous = rec.solved_params().map(ParamsRecord::params);
            from = f + 1;
            break;
        }
    }
    if from < frame {
        tracing::info!(
            frame,
            warm_up = ?(from, frame - 1),
            "the chunk starts between keyframes: re-solving the frames before it as warm-up"
        );
    }
    for f in from..frame {
        let _span = tracing::info_span!("warm_up", frame = f).entered();
        let rec = solve_frame(ctx, run, f, previous.as_ref(), appearances, &[], None)?;
        previous = rec.params.as_ref().map(ParamsRecord::params);
    }
    Ok(previous)
}

fn solve_chunk(
    ctx: &Context,
    run: &RunDir,
    frames: &[i64],
    appearances: &[Arc<Appearance>],
    overlays: &[i64],
    bar: Option<&indicatif::ProgressBar>,
    counts: &std::sync::Mutex<(usize, usize, usize)>,
) -> Result<(), PipelineError> {
    let mut previous: Option<RigParams> = None;
    let mut warmed = false;
    for &frame in frames {
        if let Some(rec) = run.read_frame(frame)? {
            previous = rec.solved_params().map(ParamsRecord::params);
            warmed = true;
            counts.lock().expect("counts").2 += 1;
            if let Some(bar) = bar {
                bar.inc(1);
            }
            continue;
        }
        if ctx.segment_start(frame) == frame {
            previous = None;
        } else if !warmed {
            previous = warm_up(ctx, run, frame, appearances)?;
        }
        warmed = true;
        let _span = tracing::info_span!("frame", frame).entered();
        let rec = solve_frame(
            ctx,
            run,
            frame,
            previous.as_ref(),
            appearances,
            overlays,
            bar,
        )?;
        previous = rec.params.as_ref().map(ParamsRecord::params);
        run.write_frame(&rec)?;
        {
            let mut c = counts.lock().expect("counts");
            if rec.params.is_some() {
                c.0 += 1;
            } else {
                c.1 += 1;
            }
        }
        if let Some(bar) = bar {
            bar.inc(1);
        }
    }
    Ok(())
}

/// Solves one frame from `previous` (warm) or cold when there is none; draws its overlays if
/// asked. Does not write its record.
fn solve_frame(
    ctx: &Context,
    run: &RunDir,
    frame: i64,
    previous: Option<&RigParams>,
    appearances: &[Arc<Appearance>],
    overlays: &[i64],
    bar: Option<&indicatif::ProgressBar>,
) -> Result<FrameRecord, PipelineError> {
    let (views, camera_failures) = frame_views(ctx, frame, appearances)?;
    let mut rec = FrameRecord {
        frame,
        failure: None,
        cameras: views.iter().map(|v| v.camera.clone()).collect(),
        camera_failures,
        start: None,
        params: None,
        pnp: None,
        pnp_median_px: None,
        stages: Vec::new(),
        infilled: false,
        infilled_params: None,
        rejected: None,
    };
    if views.is_empty() {
        rec.failure = Some(
            rec.camera_failures
                .iter()
                .map(|(c, m)| format!("{c}: {m}"))
                .collect::<Vec<_>>()
                .join("; "),
        );
        return Ok(rec);
    }
    let names = ctx.rig_names();
    let pnp = ctx.pnp(&views);
    if let Some(fit) = &pnp {
        let mut p = ctx.solver.rig.neutral_params();
        p.pose = fit.pose;
        rec.pnp = Some(ParamsRecord::new(&p, names));
        rec.pnp_median_px = Some(fit.median_px);
    }
    let given = ctx
        .start_track
        .as_ref()
        .and_then(|t| t.frames.get(&frame))
        .map(|f| {
            let path = ctx.settings.start_track.as_deref().unwrap_or(Path::new(""));
            track_frame_params(&ctx.solver.rig, path, f)
        })
        .transpose()?;
    let stereo = views.len() >= 2 && ctx.settings.stages.stereo;
    let (start, schedule, kind) = match previous {
        _ if given.is_some() => (
            given.expect("checked"),
            stages::warm_schedule(stereo),
            "track",
        ),
        Some(p) if !ctx.settings.cold_every_frame => {
            // The previous frame's jaw opening, and its head pose or the PnP pose, whichever
            // fits this frame's landmarks better (a fast turn moves the head farther between
            // frames than the rigid stage can follow). With stereo the previous pose is kept
            // unless the PnP pose fits the landmarks with half its residual or less (a quarter
            // of the cost): the PnP pose carries the landmarks' bias, the previous pose the
            // stereo stages' result, so the PnP start is for when the head has moved away.
            let mut start = warm_start(p, &ctx.solver.rig.neutral_params());
            if let Some(fit) = &pnp {
                let mut alt = start.clone();
                alt.pose = fit.pose;
                let rigid = stages::warm_rigid_stage();
                let (alt_cost, kept_cost) = (
                    ctx.solver.cost(&views, &alt, &rigid)?,
                    ctx.solver.cost(&views, &start, &rigid)?,
                );
                let margin = if stereo { 0.25 } else { 1.0 };
                if alt_cost < margin * kept_cost {
                    start = alt;
                }
            }
            (start, stages::warm_schedule(stereo), "warm")
        }
        _ => {
            let mut p = ctx.default_start();
            if let Some(fit) = &pnp {
                p.pose = fit.pose;
            }
            (p, stages::cold_schedule(), "cold")
        }
    };
    let (params, records): (RigParams, Vec<StageRecord>) =
        ctx.solver.solve(&views, &start, &schedule, |stage| {
            if let Some(bar) = bar {
                bar.set_message(format!("{frame} {stage}"));
            }
        })?;
    rec.start = Some(kind.into());
    rec.params = Some(ParamsRecord::new(&params, names));
    rec.stages = records;
    if overlays.contains(&frame) {
        for v in &views {
            let path = run
                .root
                .join("overlays")
                .join(&v.camera)
                .join(format!("{frame:04}.png"));
            overlay::write_overlay(&ctx.solver, v, &params, &path)?;
        }
    }
    Ok(rec)
}

/// Where a warm frame starts: the previous frame's head pose and jaw opening, which move
/// smoothly, with the jaw's rest pose and the blendshape weights back at neutral, as at a cold
/// start. Carried over, those last two bring what the previous frame's expression stage traded
/// against the head, and the head drifts a little further each frame (24-frame stereo shoots,
/// seeds 3 and 7: median rotation error 0.90 and 1.04 deg carried, 0.65 and 0.83 deg reset;
/// docs/accuracy.md).
/// The rig parameters of a track's frame: its pose, and its jaw and weights where it has them
/// (else neutral). A weight the rig does not have is an error naming the track.
pub(crate) fn track_frame_params(
    rig: &Rig,
    track: &Path,
    frame: &crate::report::track::TrackFrame,
) -> Result<RigParams, PipelineError> {
    let mut p = rig.neutral_params();
    p.pose = frame.pose;
    if let Some(j) = frame.jaw {
        p.jaw = j;
    }
    for (name, w) in frame.weights.iter().flatten() {
        let id = crate::rig::ParamId::parse(name, rig.blendshape_names()).map_err(|e| {
            PipelineError::File {
                path: track.to_path_buf(),
                message: e.to_string(),
            }
        })?;
        p.set(id, *w);
    }
    Ok(p)
}

fn warm_start(previous: &RigParams, neutral: &RigParams) -> RigParams {
    let mut start = neutral.clone();
    start.pose = previous.pose;
    for id in RigBlock::JawOpen.params() {
        start.set(id, previous.get(id));
    }
    start
}

fn collect_records(
    run: &RunDir,
    first: i64,
    last: i64,
) -> Result<(BTreeMap<i64, FrameRecord>, usize), PipelineError> {
    let mut records = BTreeMap::new();
    let mut missing = 0;
    for f in first..=last {
        match run.read_frame(f)? {
            Some(r) => {
                records.insert(f, r);
            }
            None => missing += 1,
        }
    }
    Ok((records, missing))
}

/// Per-stage totals over the run's frames.
#[derive(Clone, Debug, Default, Serialize)]
struct StageTotals {
    runs: usize,
    iterations: usize,
    seconds: f64,
    network_seconds: f64,
    render_seconds: f64,
    linear_algebra_seconds: f64,
}

fn cpu_features() -> Vec<&'static str> {
    let mut f = Vec::new();
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx512f") {
            f.push("avx512f");
        }
        if std::is_x86_feature_detected!("avx2") {
            f.push("avx2");
        }
        if std::is_x86_feature_detected!("fma") {
            f.push("fma");
        }
    }
    f
}

/// The network engine and kernel set the run's networks were asked for (`FACESOLVE_ENGINE`,
/// `FACESOLVE_KERNELS`; a bad value fails the networks' load before any frame is solved), so a
/// speed figure names the kernels it ran on, not only what the CPU could run.
fn network_engine() -> serde_json::Value {
    use crate::networks::native::{EngineKind, Kernels};
    let engine = EngineKind::from_env().unwrap_or(EngineKind::Native);
    let kernels = (engine == EngineKind::Native)
        .then(|| Kernels::from_env().ok().map(Kernels::name))
        .flatten();
    serde_json::json!({"engine": engine.name(), "kernels": kernels})
}

/// What the temporal stage did, for `run.json`.
#[derive(Clone, Debug, Default, Serialize)]
struct TemporalSummary {
    settings: Option<TemporalSettings>,
    gaps: Vec<(i64, i64)>,
    /// Solved frames whose solve the plate flow contradicts (infilled instead).
    rejected: Vec<i64>,
    infilled: Vec<i64>,
    /// Why the stage did not run, or ran only in part.
    skipped: Option<String>,
    /// The flow check of every solved frame (the plate flows it computes are cached for the
    /// infill and the plate-flow refinement).
    check_seconds: f64,
    infill_seconds: f64,
    refine_seconds: f64,
    /// Expression re-estimated with the refined head held.
    reestimate_seconds: f64,
    refine_seconds_per_frame: f64,
}

/// The temporal stage over the finished frames (docs/pipeline.md, "Temporal stage"): infilled
/// frame records (written back with `infilled: true`), the unrefined track (every solved and
/// infilled frame), the interpolated one (gaps by interpolation) and the refined one.
fn temporal_stage(
    run: &RunDir,
    shoot: &Shoot,
    records: &mut BTreeMap<i64, FrameRecord>,
    settings: &TemporalSettings,
    ctx: Option<&Context>,
    progress: bool,
) -> Result<(TemporalTracks, TemporalSummary), PipelineError> {
    let names: Vec<String> = records
        .values()
        .find_map(|r| r.params.as_ref())
        .map(|p| p.weights.iter().map(|w| w.0.clone()).collect())
        .unwrap_or_default();
    let own: BTreeMap<i64, RigParams> = records
        .iter()
        .filter_map(|(f, r)| r.solved_params().map(|p| (*f, p.params())))
        .collect();
    let (first, last) = (
        shoot.manifest.shoot.first_frame,
        shoot.manifest.shoot.last_frame,
    );
    let mut summary = TemporalSummary {
        settings: Some(settings.clone()),
        ..Default::default()
    };
    let plate_flows = match ctx {
        Some(_) => Some(flow::PlateFlows::new(&run.root)?),
        None => None,
    };
    let flow_solver = ctx
        .zip(plate_flows.as_ref())
        .map(|(ctx, flows)| temporal::FlowSolver {
            rig: ctx.solver.rig.clone(),
            topology: ctx.solver.topology.clone(),
            appearance: &ctx.base_appearance,
            cameras: &ctx.cameras,
            set: &ctx.shoot.cameras,
            flows,
            settings,
        });
    let rejected = match &flow_solver {
        Some(fs) if settings.reject_outliers => {
            let started = Instant::now();
            let bar = progress.then(|| crate::progress::bar(own.len() as u64, "flow check"));
            let r = fs.outliers(&own, || {
                if let Some(b) = &bar {
                    b.inc(1)
                }
            })?;
            if let Some(b) = &bar {
                b.finish_and_clear();
            }
            summary.check_seconds = started.elapsed().as_secs_f64();
            r
        }
        _ => BTreeMap::new(),
    };
    for (f, why) in &rejected {
        tracing::warn!(frame = f, "solve rejected: {why}");
    }
    let solved: BTreeMap<i64, RigParams> = own
        .into_iter()
        .filter(|(f, _)| !rejected.contains_key(f))
        .collect();
    summary.rejected = rejected.keys().copied().collect();
    // Only frames the solve tried (and failed, or whose solve was rejected) are infilled: a
    // frame without a record belongs to a range not solved yet.
    let gaps: Vec<temporal::Gap> = temporal::gaps(&solved, first, last)
        .into_iter()
        .filter(|g| g.frames().all(|f| records.contains_key(&f)))
        .collect();
    summary.gaps = gaps.iter().map(|g| (g.first, g.last)).collect();
    let interpolation = temporal::interpolated(&solved, &gaps);
    let mut unrefined = solved.clone();
    let mut infilled = BTreeMap::new();
    if settings.infill && !gaps.is_empty() {
        match &flow_solver {
            Some(fs) => {
                let started = Instant::now();
                let n: usize = gaps.iter().map(|g| g.frames().count()).sum();
                let bar = progress.then(|| {
                    crate::progress::bar((n * settings.infill_sweeps.max(1)) as u64, "infill")
                });
                infilled = fs.infill(&solved, &gaps, &interpolation, || {
                    if let Some(b) = &bar {
                        b.inc(1)
                    }
                })?;
                if let Some(b) = &bar {
                    b.finish_and_clear();
                }
                summary.infill_seconds = started.elapsed().as_secs_f64();
                summary.infilled = infilled.keys().copied().collect();
                unrefined.extend(infilled.clone());
            }
            None => summary.skipped = Some("infill needs every frame of the shoot finished".into()),
        }
    }
    // The records say what this assembly did (each assembly decides afresh from the frames'
    // own solves, so a rerun with other temporal settings undoes an earlier one's).
    for (f, rec) in records.iter_mut() {
        let was = (
            rec.infilled,
            rec.infilled_params.clone(),
            rec.rejected.clone(),
        );
        let p = infilled.get(f);
        rec.infilled = p.is_some();
        rec.infilled_params = p.map(|p| ParamsRecord::new(p, &names));
        rec.rejected = rejected.get(f).cloned();
        if was
            != (
                rec.infilled,
                rec.infilled_params.clone(),
                rec.rejected.clone(),
            )
        {
            run.write_frame(rec)?;
        }
    }
    let started = Instant::now();
    let bar = (progress
        && matches!(
            settings.refinement,
            temporal::Refinement::PlateFlow
                | temporal::Refinement::Hybrid
                | temporal::Refinement::PlateFlowAverage
        ))
    .then(|| {
        crate::progress::bar(
            (unrefined.len() * settings.refine_sweeps.max(1)) as u64,
            "refine",
        )
    });
    let trusted: std::collections::BTreeSet<i64> = solved.keys().copied().collect();
    let refined = match (settings.refinement, &flow_solver) {
        (
            temporal::Refinement::PlateFlow
            | temporal::Refinement::Hybrid
            | temporal::Refinement::PlateFlowAverage,
            None,
        ) => {
            summary.skipped =
                Some("plate-flow refinement needs every frame of the shoot finished".into());
            unrefined.clone()
        }
        (_, fs) => temporal::refine(&unrefined, &trusted, settings, fs.as_ref(), || {
            if let Some(b) = &bar {
                b.inc(1)
            }
        })?,
    };
    if let Some(b) = &bar {
        b.finish_and_clear();
    }
    summary.refine_seconds = started.elapsed().as_secs_f64();
    summary.refine_seconds_per_frame = summary.refine_seconds / unrefined.len().max(1) as f64;
    let mut refined = refined;
    if settings.reestimate_expression
        && settings.refinement != temporal::Refinement::None
        && let Some(ctx) = ctx
    {
        let started = Instant::now();
        reestimate_expression(ctx, run, &solved, &mut refined, progress)?;
        summary.reestimate_seconds = started.elapsed().as_secs_f64();
    }
    let to_records = |m: &BTreeMap<i64, RigParams>| -> BTreeMap<i64, ParamsRecord> {
        m.iter()
            .map(|(f, p)| (*f, ParamsRecord::new(p, &names)))
            .collect()
    };
    let mut with_interpolation = solved.clone();
    with_interpolation.extend(interpolation);
    Ok((
        TemporalTracks {
            unrefined: to_records(&unrefined),
            interpolated: to_records(&with_interpolation),
            refined: to_records(&refined),
        },
        summary,
    ))
}

/// Bao et al. App. A.1: the jaw and blendshape weights of every frame with its own solve
/// fitted again to its landmarks with the refined head pose held (the expression stage's
/// weights, without its head). Infilled frames keep theirs: they have no landmarks.
fn reestimate_expression(
    ctx: &Context,
    run: &RunDir,
    solved: &BTreeMap<i64, RigParams>,
    refined: &mut BTreeMap<i64, RigParams>,
    progress: bool,
) -> Result<(), PipelineError> {
    let appearances = appearance_for_run(ctx, run)?;
    let schedule = [stages::reestimation_stage()];
    let bar = progress.then(|| crate::progress::bar(solved.len() as u64, "expression"));
    for f in solved.keys() {
        let Some(start) = refined.get(f).cloned() else {
            continue;
        };
        let (views, _) = frame_views(ctx, *f, &appearances)?;
        if !views.is_empty() {
            let (params, _) = ctx.solver.solve(&views, &start, &schedule, |_| {})?;
            refined.insert(*f, params);
        }
        if let Some(b) = &bar {
            b.inc(1);
        }
    }
    if let Some(b) = &bar {
        b.finish_and_clear();
    }
    Ok(())
}

/// The tracks the temporal stage assembles.
struct TemporalTracks {
    unrefined: BTreeMap<i64, ParamsRecord>,
    interpolated: BTreeMap<i64, ParamsRecord>,
    refined: BTreeMap<i64, ParamsRecord>,
}

/// Writes the tracks and `run.json` from the finished frames, after the temporal stage.
#[allow(clippy::too_many_arguments)]
fn assemble(
    run: &RunDir,
    shoot: &Shoot,
    manifest: &Path,
    cameras: &[String],
    records: &BTreeMap<i64, FrameRecord>,
    settings: &SolveSettings,
    temporal_settings: &TemporalSettings,
    ctx: Option<&Context>,
    progress: bool,
) -> Result<(), PipelineError> {
    let mut records = records.clone();
    let (tracks, temporal_summary) =
        temporal_stage(run, shoot, &mut records, temporal_settings, ctx, progress)?;
    let records = &records;
    run::write_tracks(run, records, &tracks.refined)?;
    run::write_track_file(run, "unrefined.json", &tracks.unrefined)?;
    run::write_track_file(run, "interpolated.json", &tracks.interpolated)?;
    let mut totals: BTreeMap<String, StageTotals> = BTreeMap::new();
    let mut all = StageTotals::default();
    for r in records.values() {
        for s in &r.stages {
            for t in [totals.entry(s.name.clone()).or_default(), &mut all] {
                t.runs += 1;
                t.iterations += s.iterations;
                t.seconds += s.seconds;
                t.network_seconds += s.network_seconds;
                t.render_seconds += s.render_seconds;
                t.linear_algebra_seconds += s.linear_algebra_seconds;
            }
        }
    }
    let solved = records
        .values()
        .filter(|r| r.solved_params().is_some())
        .count();
    let camera_frames: usize = records
        .values()
        .filter(|r| r.solved_params().is_some())
        .map(|r| r.cameras.len())
        .sum();
    let inputs: Vec<serde_json::Value> = std::iter::once(manifest.to_path_buf())
        .chain(
            shoot
                .manifest
                .camera
                .iter()
                .filter(|c| cameras.contains(&c.name))
                .map(|c| shoot.resolve(&c.model)),
        )
        .map(|p| serde_json::json!({"path": p, "sha256": sha256_of(&p)}))
        .collect();
    let failed: Vec<serde_json::Value> = records
        .values()
        .filter(|r| r.solved_params().is_none())
        .map(|r| serde_json::json!({"frame": r.frame, "reason": r.failure, "infilled": r.infilled}))
        .collect();
    let doc = serde_json::json!({
        "shoot": shoot.manifest.shoot.name,
        "inputs": inputs,
        "cameras": cameras,
        "settings": settings,
        "frames": records.len(),
        "solved": solved,
        "failed": failed,
        "stages": totals,
        "total": all,
        "seconds_per_frame_per_camera": if camera_frames > 0 { all.seconds / camera_frames as f64 } else { 0.0 },
        "seconds_per_frame": if solved > 0 { all.seconds / solved as f64 } else { 0.0 },
        "temporal": temporal_summary,
        "cpu_features": cpu_features(),
        "network_engine": network_engine(),
    });
    write_atomic(
        &run.root.join("run.json"),
        (serde_json::to_string_pretty(&doc).expect("serialises") + "\n").as_bytes(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rig::Weights;

    #[test]
    fn a_warm_start_keeps_the_head_and_jaw_opening_and_resets_the_rest() {
        let neutral = RigParams {
            weights: Weights(vec![0.0; 3]),
            ..RigParams::default()
        };
        let mut previous = neutral.clone();
        previous.pose = Pose::facing_camera(0.7);
        previous.jaw.rotation.x = 0.12;
        previous.jaw.rotation.y = 0.03;
        previous.jaw.translation.z = 0.004;
        previous.weights = Weights(vec![0.4, 0.1, 0.9]);
        let start = warm_start(&previous, &neutral);
        assert_eq!(start.pose, previous.pose);
        assert_eq!(start.jaw.rotation.x, 0.12);
        assert_eq!(start.jaw.rotation.y, 0.0);
        assert_eq!(start.jaw.translation, neutral.jaw.translation);
        assert_eq!(start.weights, neutral.weights);
    }

    #[test]
    fn segments_start_on_the_keyframe_grid_of_the_shoot() {
        // Keyframes every 12 frames from 1001: 1001, 1013, 1025.
        assert_eq!(segment_start(1001, 1001, 12), 1001);
        assert_eq!(segment_start(1012, 1001, 12), 1001);
        assert_eq!(segment_start(1013, 1001, 12), 1013);
        assert_eq!(segment_start(1030, 1001, 12), 1025);
        assert_eq!(
            segment_start(7, 1, 1),
            7,
            "interval 1: every frame a keyframe"
        );
        assert_eq!(
            segment_start(500, 1, 0),
            1,
            "interval 0: the shoot's first frame only"
        );
    }

    #[test]
    fn parallel_groups_are_whole_segments() {
        // Frames 1-12, keyframes 1, 5, 9: three segments over two jobs.
        assert_eq!(parallel_groups(1, 12, 1, 4, 2), vec![(1, 8), (9, 12)]);
        assert_eq!(
            parallel_groups(1, 12, 1, 4, 8),
            vec![(1, 4), (5, 8), (9, 12)]
        );
        // A range starting mid-segment: its first group is the segment's tail.
        assert_eq!(
            parallel_groups(3, 10, 1, 4, 3),
            vec![(3, 4), (5, 8), (9, 10)]
        );
        assert_eq!(parallel_groups(1, 12, 1, 0, 4), vec![(1, 12)]);
        assert_eq!(parallel_groups(1, 12, 1, 12, 1), vec![(1, 12)]);
    }
}
