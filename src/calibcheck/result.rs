//! What `calib check` reads and decides: its thresholds and settings, the per-frame landmark
//! input, and the result per camera and pair that `output` writes as check.json. The analysis
//! that fills them is in `analysis.rs`.

use facesolve_calib::{PinholeCamera, RigidTransform};
use serde::Serialize;

use super::stats::{median, percentile};

/// What the check decides with; defaults measured in docs/accuracy.md, "Calibration check".
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Thresholds {
    /// A rise of the held-out median larger than this, in normalised pixels
    /// (`stats::REFERENCE_EYE_PX`), is a move (one-sided: a calibration made before the shoot
    /// describes its first frames, and a knock makes them fit worse) ...
    pub step: f64,
    /// ... when it is also this many standard errors of the series' frame-to-frame noise.
    pub score: f64,
    /// A series whose median over the whole shoot is above this (normalised pixels) is a
    /// camera moved before the first frame (no change point to find).
    pub level: f64,
    /// The same two for a pair's epipolar-distance series (normalised pixels).
    pub pair_step: f64,
    pub pair_level: f64,
    /// Frames on each side of a change point, at least.
    pub min_segment: usize,
}

impl Thresholds {
    pub(super) fn for_pairs(&self) -> Self {
        Self {
            step: self.pair_step,
            level: self.pair_level,
            ..self.clone()
        }
    }
}

impl Default for Thresholds {
    fn default() -> Self {
        Self {
            step: 1.0,
            score: 8.0,
            level: 6.0,
            pair_step: 1.0,
            pair_level: 4.5,
            min_segment: 2,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CheckSettings {
    /// Cauchy loss scale of the multi-view fits, normalised pixels.
    pub loss_scale: f64,
    /// Weight of FaceMesh's face-oval (jaw contour) landmarks before the consistency weighting.
    pub rim_weight: f64,
    /// Landmarks whose first-pass residual is above this many times the median landmark's are
    /// down-weighted by the square of the ratio.
    pub consistency_ratio: f64,
    /// Fit the update on the frames before the move too and remove that part from the update
    /// fitted after it: what FaceMesh's view-dependent bias makes the calibration look like
    /// on footage is then not mistaken for the move.
    pub differential: bool,
    /// Scale of the soft prior on a correction's translation, millimetres (0: none).
    pub translation_prior_mm: f64,
    /// Hard bound on each component of a correction's translation, millimetres (infinite:
    /// none). The face alone cannot tell a sideways shift from a turn; a knocked camera turns
    /// on its mount and moves its centre by millimetres.
    pub translation_bound_mm: f64,
    pub thresholds: Thresholds,
}

impl Default for CheckSettings {
    fn default() -> Self {
        Self {
            loss_scale: 3.0,
            rim_weight: 0.25,
            consistency_ratio: 1.5,
            differential: false,
            translation_prior_mm: 2.0,
            translation_bound_mm: 0.0,
            thresholds: Thresholds::default(),
        }
    }
}

/// The landmark observations of a shoot: `targets[frame][camera]`.
pub struct CheckInput {
    pub names: Vec<String>,
    pub cameras: Vec<PinholeCamera>,
    pub frames: Vec<i64>,
    pub targets: Vec<Vec<Option<Vec<[f64; 2]>>>>,
}

/// Median and 95th percentile, pixels.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct PixelStats {
    pub median: f64,
    pub p95: f64,
}

impl PixelStats {
    pub(super) fn of(v: &[f64]) -> Self {
        Self {
            median: median(v),
            p95: percentile(v, 95.0),
        }
    }
}

/// A camera's statistics at one frame (NaN where it has no observation).
#[derive(Clone, Debug, Serialize)]
pub struct CameraFrame {
    pub frame: i64,
    /// Reprojection residual through the joint triangulation, pixels.
    pub median_px: f64,
    pub p95_px: f64,
    /// Median residual with the landmarks triangulated from the other cameras only (three or
    /// more cameras), pixels.
    pub held_out_px: f64,
    /// The same through the corrected camera, for the frames the correction covers.
    pub corrected_median_px: Option<f64>,
}

/// An extrinsic update: `x_new = delta x_old` in camera frames.
#[derive(Clone, Debug, Serialize)]
pub struct Correction {
    pub rotation_deg: f64,
    pub translation_mm: f64,
    /// mrcal `rt` of the update (radians, metres).
    pub rt_new_old: [f64; 6],
    /// The corrected camera's `rt_cam_ref`.
    pub rt_cam_ref: [f64; 6],
    /// First and last frame it was fitted over.
    pub frames: [i64; 2],
    pub frames_used: usize,
}

impl Correction {
    pub(super) fn new(
        delta: &RigidTransform,
        cam: &PinholeCamera,
        frames: [i64; 2],
        used: usize,
    ) -> Self {
        Self {
            rotation_deg: delta.rotation.angle().to_degrees(),
            translation_mm: delta.translation.norm() * 1000.0,
            rt_new_old: delta.to_rt(),
            rt_cam_ref: delta.compose(&cam.rt_cam_ref).to_rt_exact(),
            frames,
            frames_used: used,
        }
    }

    pub fn delta(&self) -> RigidTransform {
        RigidTransform::from_rt(self.rt_new_old)
    }
}

/// A change-point test's outcome, in normalised pixels.
#[derive(Clone, Debug, Serialize)]
pub struct ChangeTest {
    /// The best split (frame of the second segment's first entry).
    pub frame: Option<i64>,
    pub step: f64,
    pub score: f64,
    pub noise: f64,
    /// Median of the series over all frames.
    pub level: f64,
    pub significant: bool,
    /// Why it is (not) significant, in words.
    pub reason: String,
}

#[derive(Clone, Debug, Serialize)]
pub struct CameraResult {
    pub name: String,
    pub moved: bool,
    pub moved_at_frame: Option<i64>,
    /// Pixels per normalised pixel is `eye_px / REFERENCE_EYE_PX`.
    pub eye_px: f64,
    /// The held-out series' test (three or more cameras).
    pub test: Option<ChangeTest>,
    pub correction: Option<Correction>,
    /// Over the frames after the move for a moved camera, else over every frame.
    pub reprojection_px: PixelStats,
    /// The same frames through the corrected camera.
    pub corrected_reprojection_px: Option<PixelStats>,
    /// The other cameras' medians over those frames after the correction.
    pub others_corrected_median_px: Option<f64>,
    pub per_frame: Vec<CameraFrame>,
    /// Per landmark, the mean position and mean residual vector (pixels) over the frames the
    /// statistics cover: the residual-vector plot.
    #[serde(skip)]
    pub vectors: Vec<([f64; 2], [f64; 2])>,
}

#[derive(Clone, Debug, Serialize)]
pub struct PairResult {
    pub cameras: [String; 2],
    pub consistent: bool,
    /// Per frame, the median symmetric epipolar distance, pixels (NaN: not both observed).
    pub epipolar_px: Vec<f64>,
    pub epipolar_median_px: f64,
    pub test: ChangeTest,
    /// With two cameras: the change of the second camera's pose relative to the first.
    pub relative_change: Option<Correction>,
}

#[derive(Clone, Debug, Serialize)]
pub struct CheckResult {
    pub frames: Vec<i64>,
    pub cameras: Vec<CameraResult>,
    pub pairs: Vec<PairResult>,
    /// Landmarks kept at weight >= 0.5 (the statistics' landmark set).
    pub consistent_landmarks: usize,
    pub settings: CheckSettings,
}
