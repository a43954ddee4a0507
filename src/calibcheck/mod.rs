//! `facesolve calib check`: checks a shoot's calibration against its own footage, with the face
//! as the calibration target (docs/calib-check.md). Finds a knocked camera, the frame it moved
//! at, and its extrinsic correction.
//!
//! - [`stats`]: medians, percentiles, the face-size normalisation;
//! - [`geometry`]: triangulation (linear, then robust through the sparse solver), residuals,
//!   the epipolar distance;
//! - [`changepoint`]: the change point of a per-frame series;
//! - [`correction`]: a moved camera's 6-DOF update with the others held;
//! - [`result`]: the settings, the input and the per-camera, per-pair result;
//! - [`analysis`]: the check on landmark observations in memory;
//! - [`output`]: `check.json`, `check.md` and the corrected `.cameramodel` files;
//! - [`plots`]: the residual series and the residual vectors.
//!
//! The observations are the solve's (`pipeline::observe`): one run directory's
//! `observations/` serves `facesolve solve` and this check.

pub mod analysis;
pub mod changepoint;
pub mod correction;
pub mod geometry;
pub mod output;
pub mod plots;
pub mod result;
pub mod stats;

use std::path::{Path, PathBuf};
use std::time::Instant;

use facesolve_cameras::Shoot;
use rayon::prelude::*;

use crate::energies::ObserveOptions;
use crate::pipeline::PipelineError;
use crate::pipeline::camera::SolveCamera;
use crate::pipeline::observe::Observer;
use analysis::{CheckInput, CheckResult, CheckSettings};

/// One frame's landmark targets per camera (`None`: no face on that plate).
type Row = Vec<Option<Vec<[f64; 2]>>>;

/// One `facesolve calib check` invocation.
#[derive(Clone, Debug)]
pub struct CheckRequest {
    pub shoot: PathBuf,
    pub out: PathBuf,
    /// The run directory whose `observations/` is read and written (default: `out`); point it
    /// at a solve's run directory to share its observations.
    pub observations: Option<PathBuf>,
    pub cameras: Option<Vec<String>>,
    pub frames: Option<(i64, i64)>,
    pub settings: CheckSettings,
    pub progress: bool,
}

/// What a check did.
pub struct CheckOutcome {
    pub result: CheckResult,
    /// Corrected camera files written.
    pub corrected: Vec<PathBuf>,
    pub seconds_observing: f64,
    pub seconds_checking: f64,
    /// Plates whose observation came from the cache.
    pub cached: usize,
    pub observed: usize,
}

fn invalid(path: &Path, message: String) -> PipelineError {
    PipelineError::File {
        path: path.to_path_buf(),
        message,
    }
}

/// The cameras and the frame range of a request, checked against the manifest.
fn select(shoot: &Shoot, request: &CheckRequest) -> Result<(Vec<String>, i64, i64), PipelineError> {
    let manifest = &request.shoot;
    let names = shoot
        .manifest
        .select_cameras(request.cameras.as_deref())
        .map_err(|m| invalid(manifest, m))?;
    if names.len() < 2 {
        return Err(invalid(
            manifest,
            format!(
                "calib check needs at least two cameras to compare; {} selected ({})",
                names.len(),
                names.join(", ")
            ),
        ));
    }
    let (first, last) = (
        shoot.manifest.shoot.first_frame,
        shoot.manifest.shoot.last_frame,
    );
    let (a, b) = request.frames.unwrap_or((first, last));
    if a > b || a < first || b > last {
        return Err(invalid(
            manifest,
            format!("frames {a}-{b} are outside the shoot's {first}-{last}"),
        ));
    }
    if b - a + 1 < 2 * request.settings.thresholds.min_segment as i64 {
        return Err(invalid(
            manifest,
            format!(
                "frames {a}-{b}: the check needs at least {} frames",
                2 * request.settings.thresholds.min_segment
            ),
        ));
    }
    Ok((names, a, b))
}

/// Runs the check and writes its files into `request.out`.
pub fn run(request: &CheckRequest) -> Result<CheckOutcome, PipelineError> {
    let shoot = Shoot::read(&request.shoot).map_err(|e| PipelineError::Invalid(e.to_string()))?;
    let (names, a, b) = select(&shoot, request)?;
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
    let frames: Vec<i64> = (a..=b).collect();
    // A camera without any plate in the range is an error before any network runs.
    for cam in &cameras {
        let paths: Vec<PathBuf> = frames
            .iter()
            .filter_map(|&f| cam.plate_path(&shoot.cameras, f))
            .collect();
        if !paths.iter().any(|p| p.is_file()) {
            return Err(PipelineError::Camera {
                camera: cam.name().into(),
                message: format!(
                    "has no plates for frames {a}-{b} (looked for {}{})",
                    paths
                        .first()
                        .map_or("nothing".into(), |p| p.display().to_string()),
                    if paths.len() > 1 { " ..." } else { "" }
                ),
            });
        }
    }
    std::fs::create_dir_all(&request.out).map_err(|e| invalid(&request.out, e.to_string()))?;
    let cache_root = request
        .observations
        .clone()
        .unwrap_or_else(|| request.out.clone());
    let started = Instant::now();
    let observer = Observer::load(&cache_root, ObserveOptions::default())?;
    let bar = request
        .progress
        .then(|| crate::progress::bar(frames.len() as u64, "observe"));
    let rows: Vec<Result<(Row, usize), PipelineError>> = frames
        .par_iter()
        .map(|&f| {
            let mut row = Vec::new();
            let mut cached = 0;
            for cam in &cameras {
                let o = observer.observe(&shoot.cameras, cam, f, false)?;
                cached += o.cached as usize;
                row.push(match o.observation {
                    Ok(obs) => Some(obs.targets),
                    Err(reason) => {
                        tracing::info!(camera = cam.name(), frame = f, "no landmarks: {reason}");
                        None
                    }
                });
            }
            if let Some(bar) = &bar {
                bar.inc(1);
            }
            Ok((row, cached))
        })
        .collect();
    if let Some(bar) = &bar {
        bar.finish_and_clear();
    }
    let mut targets = Vec::new();
    let mut cached = 0;
    for r in rows {
        let (row, c) = r?;
        targets.push(row);
        cached += c;
    }
    let seconds_observing = started.elapsed().as_secs_f64();
    let observed = targets.iter().flatten().filter(|t| t.is_some()).count();
    for (c, cam) in cameras.iter().enumerate() {
        if targets.iter().all(|row| row[c].is_none()) {
            return Err(PipelineError::Camera {
                camera: cam.name().into(),
                message: format!(
                    "the face was found on none of its plates in frames {a}-{b}; nothing to check it with"
                ),
            });
        }
    }
    let input = CheckInput {
        names: names.clone(),
        cameras: cameras.iter().map(|c| c.pinhole).collect(),
        frames,
        targets,
    };
    let t1 = Instant::now();
    let result = analysis::check(&input, &request.settings);
    let seconds_checking = t1.elapsed().as_secs_f64();
    let models: Vec<_> = cameras.iter().map(|c| &c.shoot).collect();
    let corrected = output::write_all(
        &request.out,
        &request.shoot,
        &models,
        &result,
        &output::Timing {
            seconds_observing,
            seconds_checking,
            cached,
            plates: input.frames.len() * cameras.len(),
        },
    )?;
    plots::write_all(&request.out, &result, &input)?;
    Ok(CheckOutcome {
        result,
        corrected,
        seconds_observing,
        seconds_checking,
        cached,
        observed,
    })
}
