//! What `calib check` reads and decides: its thresholds and settings, the per-frame landmark
//! input, and the result per camera and pair that `output` writes as check.json. The analysis
//! that fills them is in `analysis.rs`.

use facesolve_calib::{PinholeCamera, RigidTransform};
use serde::Serialize;

use super::stats::{median, percentile};

/// What the check decides with; defaults measured in docs/accuracy.md, "Calibration check".
///
/// The change-point tests run on signed, per-frame estimates of a camera's rotation (degrees):
/// with three or more cameras, each camera's rotation that explains its held-out residuals;
/// with two, the pair's relative turn across the epipolar lines (the signed epipolar distance)
/// and along them (the triangulated face's size).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Thresholds {
    /// A step of a camera's per-frame held-out rotation longer than this, degrees ...
    pub step_deg: f64,
    /// ... when it is also this many standard errors of the series' frame-to-frame noise.
    pub score: f64,
    /// A held-out residual median over the whole shoot above this (normalised pixels,
    /// `stats::REFERENCE_EYE_PX`) is a camera moved before the first frame (no change point).
    pub level: f64,
    /// The same three for a pair's series (its relative turn, degrees; the epipolar distance,
    /// normalised pixels).
    pub pair_step_deg: f64,
    pub pair_score: f64,
    pub pair_level: f64,
    /// Frames on each side of a change point, at least.
    pub min_segment: usize,
}

impl Thresholds {
    pub(super) fn for_pairs(&self) -> Self {
        Self {
            step_deg: self.pair_step_deg,
            score: self.pair_score,
            level: self.pair_level,
            ..self.clone()
        }
    }
}

impl Default for Thresholds {
    fn default() -> Self {
        Self {
            step_deg: 0.1,
            score: 12.0,
            level: 6.0,
            pair_step_deg: 0.05,
            pair_score: 9.0,
            pair_level: 4.5,
            min_segment: 3,
        }
    }
}

/// What a correction's fit subtracts from the observations after the move first.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Debias {
    /// Nothing.
    None,
    /// From the moved camera's targets, each landmark's median held-out residual vector over
    /// the frames before the move (three or more cameras; with two, as `Joint`).
    HeldOut,
    /// From every camera's targets, each landmark's median residual vector of the joint
    /// triangulation over the frames before the move.
    Joint,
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
    /// FaceMesh's view-dependent bias is per landmark and camera: what the frames before the
    /// move show of it can be removed from the frames after before the fit (measured worse:
    /// the bias drifts with the head's pose; off by default).
    pub debias: Debias,
    /// Scale of the soft prior on a correction's roll (its rotation about the optical axis),
    /// degrees (0: none). The default, 0.001, holds the roll: the face does not determine it
    /// (fitted free it was 0.25-0.35 deg off the truth with the same residuals; docs/accuracy.md).
    pub roll_prior_deg: f64,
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
            debias: Debias::None,
            roll_prior_deg: 0.001,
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
    /// The camera's rotation (rotation vector in its frame, degrees) that best explains its
    /// held-out residuals (three or more cameras): the change-point test's series.
    pub held_out_rotation_deg: Option<[f64; 3]>,
}

/// A pair's statistics at one frame (NaN where either camera has no observation).
#[derive(Clone, Debug, Serialize)]
pub struct PairFrame {
    pub frame: i64,
    /// Median symmetric epipolar distance, pixels.
    pub epipolar_px: f64,
    /// Median signed symmetric epipolar distance, pixels (sign fixed by the pair's order).
    pub signed_epipolar_px: f64,
    /// The face triangulated from the pair alone: its size (median distance of the landmarks
    /// from their centre, mm) and its distance from the baseline's midpoint (mm).
    pub face_size_mm: f64,
    pub face_distance_mm: f64,
    /// The pair's relative turn implied by the two (degrees): across the epipolar lines (signed
    /// epipolar distance over the focal length) and along them (the face's relative size change
    /// times distance over baseline, against the shoot's median size): the pair test's series.
    pub turn_deg: [f64; 2],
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
    /// Length of the step (degrees).
    pub step: f64,
    pub score: f64,
    pub noise: f64,
    /// Median of the level series (residual or epipolar magnitude, normalised pixels) over
    /// all frames.
    pub level: f64,
    /// The step per component of the tested series (degrees) and each component's noise.
    pub step_components: Vec<f64>,
    pub noise_components: Vec<f64>,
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
    pub per_frame: Vec<PairFrame>,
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
