//! The check itself, on landmark observations already in memory (docs/accuracy.md,
//! "Calibration check"):
//! 1. every frame's landmarks triangulated across the cameras (robust, weighted), twice: the
//!    first pass measures each landmark's consistency across views and down-weights the
//!    inconsistent ones (the jaw contour) for the second;
//! 2. per camera and frame the reprojection residual; per pair and frame the symmetric epipolar
//!    distance, signed and unsigned, and the size of the face triangulated from the pair; with
//!    three or more cameras, per camera the *held-out* residual (the landmarks triangulated from
//!    the other cameras only) and the turn of the camera that explains it;
//! 3. a change point over each camera's held-out turn (three or more cameras) and each pair's
//!    turn across its epipolar lines: a significant step names the moved camera and the frame; its
//!    update is fitted over the frames on the bad side with the others held, and the search
//!    repeats with the camera corrected there, so one moved camera does not implicate others.
//!
//! Over 700 lines because the four steps share the per-frame triangulation state and read in
//! order; the correction fit and the result types have their own files.

use facesolve_calib::{PinholeCamera, RigidTransform};

use nalgebra::Vector3;

use super::changepoint::{ChangeNd, best_change_nd};
use super::correction::{FrameTargets, fit_update};
use super::geometry::{
    View, epipolar_distance, face_size, fundamental, residual_vectors, residuals, rotation_offset,
    signed_epipolar_distance, triangulate_frame, triangulate_linear,
};
pub use super::result::{
    CameraFrame, CameraResult, ChangeTest, CheckInput, CheckResult, CheckSettings, Correction,
    Debias, PairFrame, PairResult, PixelStats, Thresholds,
};
use super::stats::{REFERENCE_EYE_PX, eye_distance, median, percentile};
use crate::energies::LandmarkWeights;

/// Frame statistics of one pass.
struct Pass {
    /// `[frame][camera]` residual magnitudes per landmark (empty: unobserved).
    residuals: Vec<Vec<Vec<f64>>>,
    vectors: Vec<Vec<Vec<Option<nalgebra::Vector2<f64>>>>>,
}

fn views_of<'a>(
    cameras: &'a [PinholeCamera],
    scales: &[f64],
    row: &'a [Option<Vec<[f64; 2]>>],
    only: &[usize],
) -> Vec<View<'a>> {
    only.iter()
        .filter_map(|&c| {
            row[c].as_ref().map(|t| View {
                camera: &cameras[c],
                scale: scales[c],
                targets: t,
            })
        })
        .collect()
}

/// Cameras per frame (the corrected ones from a correction's first frame on).
fn cameras_at(
    base: &[PinholeCamera],
    fixes: &[(usize, i64, i64, RigidTransform)],
    frame: i64,
) -> Vec<PinholeCamera> {
    let mut c = base.to_vec();
    for &(i, a, b, d) in fixes {
        if (a..=b).contains(&frame) {
            c[i].rt_cam_ref = d.compose(&base[i].rt_cam_ref);
        }
    }
    c
}

fn joint_pass(
    input: &CheckInput,
    fixes: &[(usize, i64, i64, RigidTransform)],
    scales: &[f64],
    weights: &[f64],
    loss: f64,
) -> Pass {
    let n = input.cameras.len();
    let all: Vec<usize> = (0..n).collect();
    let mut out = Pass {
        residuals: Vec::new(),
        vectors: Vec::new(),
    };
    for (fi, &frame) in input.frames.iter().enumerate() {
        let cams = cameras_at(&input.cameras, fixes, frame);
        let row = &input.targets[fi];
        let views = views_of(&cams, scales, row, &all);
        let mut res = vec![Vec::new(); n];
        let mut vec = vec![Vec::new(); n];
        if views.len() >= 2 {
            let tri = triangulate_frame(&views, weights, loss);
            for c in 0..n {
                if let Some(t) = &row[c] {
                    res[c] = residuals(&cams[c], t, &tri.points);
                    vec[c] = residual_vectors(&cams[c], t, &tri.points);
                }
            }
        }
        out.residuals.push(res);
        out.vectors.push(vec);
    }
    out
}

/// Median over the statistics' landmark set.
fn set_median(r: &[f64], set: &[bool]) -> f64 {
    let v: Vec<f64> = r
        .iter()
        .zip(set)
        .filter(|(_, s)| **s)
        .map(|(v, _)| *v)
        .collect();
    median(&v)
}

fn set_values(r: &[f64], set: &[bool]) -> Vec<f64> {
    r.iter()
        .zip(set)
        .filter(|(_, s)| **s)
        .map(|(v, _)| *v)
        .collect()
}

/// The median normalised residual of every camera over frames `a..=b` through `fixes`.
#[allow(clippy::too_many_arguments)]
fn segment_cost(
    input: &CheckInput,
    fixes: &[(usize, i64, i64, RigidTransform)],
    scales: &[f64],
    weights: &[f64],
    set: &[bool],
    loss: f64,
    a: i64,
    b: i64,
) -> f64 {
    let all: Vec<usize> = (0..input.cameras.len()).collect();
    let mut pooled = Vec::new();
    for (fi, &frame) in input.frames.iter().enumerate() {
        if !(a..=b).contains(&frame) {
            continue;
        }
        let cams = cameras_at(&input.cameras, fixes, frame);
        let row = &input.targets[fi];
        let views = views_of(&cams, scales, row, &all);
        if views.len() < 2 {
            continue;
        }
        let tri = triangulate_frame(&views, weights, loss);
        for (c, t) in row.iter().enumerate() {
            if let Some(t) = t {
                let r = residuals(&cams[c], t, &tri.points);
                pooled.extend(set_values(&r, set).iter().map(|v| v * scales[c]));
            }
        }
    }
    median(&pooled)
}

/// Per frame, pair `a`, `b`'s statistics through `fixes` (NaN where either camera has no
/// observation): the epipolar distances and the face triangulated from the pair alone.
fn pair_series(
    input: &CheckInput,
    fixes: &[(usize, i64, i64, RigidTransform)],
    set: &[bool],
    a: usize,
    b: usize,
) -> Vec<PairFrame> {
    let mut out: Vec<PairFrame> = input
        .frames
        .iter()
        .zip(&input.targets)
        .map(|(&frame, row)| {
            let mut pf = PairFrame {
                frame,
                epipolar_px: f64::NAN,
                signed_epipolar_px: f64::NAN,
                face_size_mm: f64::NAN,
                face_distance_mm: f64::NAN,
                turn_deg: [f64::NAN; 2],
            };
            let (Some(ta), Some(tb)) = (&row[a], &row[b]) else {
                return pf;
            };
            let cams = cameras_at(&input.cameras, fixes, frame);
            let f = fundamental(&cams[a], &cams[b]);
            let pick = |g: &dyn Fn([f64; 2], [f64; 2]) -> f64| -> Vec<f64> {
                ta.iter()
                    .zip(tb)
                    .zip(set)
                    .filter(|(_, s)| **s)
                    .map(|((qa, qb), _)| g(*qa, *qb))
                    .collect()
            };
            pf.epipolar_px = median(&pick(&|qa, qb| epipolar_distance(&f, qa, qb)));
            pf.signed_epipolar_px = median(&pick(&|qa, qb| signed_epipolar_distance(&f, qa, qb)));
            let points: Vec<Option<Vector3<f64>>> = ta
                .iter()
                .zip(tb)
                .map(|(qa, qb)| triangulate_linear(&[(&cams[a], *qa), (&cams[b], *qb)]))
                .collect();
            if let Some((size, centre)) = face_size(&points, set) {
                let ca = cams[a].rt_cam_ref.inverse().translation;
                let cb = cams[b].rt_cam_ref.inverse().translation;
                pf.face_size_mm = size * 1000.0;
                pf.face_distance_mm = (centre - 0.5 * (ca + cb)).norm() * 1000.0;
            }
            pf
        })
        .collect();
    // The turns: across the lines, the signed distance over the focal length; along them, the
    // face's size against the shoot's median: a turn of theta along the baseline changes the
    // triangulated depth, and the face's size, by -theta * distance / baseline.
    let size_ref = median(&out.iter().map(|p| p.face_size_mm).collect::<Vec<_>>());
    let ca = input.cameras[a].rt_cam_ref.inverse().translation;
    let cb = input.cameras[b].rt_cam_ref.inverse().translation;
    let baseline_mm = (ca - cb).norm() * 1000.0;
    let focal = 0.25
        * (input.cameras[a].fx + input.cameras[a].fy + input.cameras[b].fx + input.cameras[b].fy);
    for p in &mut out {
        let across = (p.signed_epipolar_px / focal).to_degrees();
        let along =
            (-(p.face_size_mm / size_ref).ln() * baseline_mm / p.face_distance_mm).to_degrees();
        p.turn_deg = [across, along];
    }
    out
}

/// Held-out statistics of camera `c` at every frame: its median residual (pixels) and the
/// rotation (radians) that explains its residuals, against the landmarks triangulated from the
/// other cameras.
#[allow(clippy::too_many_arguments)]
fn held_out_series(
    input: &CheckInput,
    fixes: &[(usize, i64, i64, RigidTransform)],
    scales: &[f64],
    weights: &[f64],
    set: &[bool],
    loss: f64,
    c: usize,
) -> Vec<(f64, Option<Vector3<f64>>)> {
    let n = input.cameras.len();
    let others: Vec<usize> = (0..n).filter(|&k| k != c).collect();
    let set_weights: Vec<f64> = weights
        .iter()
        .zip(set)
        .map(|(w, s)| if *s { *w } else { 0.0 })
        .collect();
    input
        .frames
        .iter()
        .enumerate()
        .map(|(fi, &frame)| {
            let row = &input.targets[fi];
            let Some(t) = &row[c] else {
                return (f64::NAN, None);
            };
            let cams = cameras_at(&input.cameras, fixes, frame);
            let views = views_of(&cams, scales, row, &others);
            if views.len() < 2 {
                return (f64::NAN, None);
            }
            let tri = triangulate_frame(&views, weights, loss);
            let omega = rotation_offset(&cams[c], t, &tri.points, &set_weights, scales[c], loss);
            (set_median(&residuals(&cams[c], t, &tri.points), set), omega)
        })
        .collect()
}

/// The change-point test of a signed per-frame series (`turns`, degrees per component; a
/// short entry or a NaN component skips the frame) and, for a camera moved before the first
/// frame, the level of a magnitude series (`levels`, normalised pixels).
fn test_series(
    turns: &[Vec<f64>],
    levels: &[f64],
    frames: &[i64],
    th: &Thresholds,
    components: &[&str],
) -> ChangeTest {
    let level = median(levels);
    // Floor of the noise: 0.005 deg per component (well under any measured noise; it only
    // keeps a noiseless series finite).
    let floor = vec![0.005; components.len()];
    let change: Option<ChangeNd> = best_change_nd(turns, th.min_segment, &floor);
    let length = |c: &ChangeNd| c.step.iter().map(|v| v * v).sum::<f64>().sqrt();
    let mut t = ChangeTest {
        frame: change.as_ref().map(|c| frames[c.index]),
        step: change.as_ref().map_or(0.0, length),
        score: change.as_ref().map_or(0.0, |c| c.score),
        noise: change.as_ref().map_or(f64::NAN, |c| {
            (c.noise.iter().map(|v| v * v).sum::<f64>() / c.noise.len() as f64).sqrt()
        }),
        level,
        step_components: change.as_ref().map_or(Vec::new(), |c| c.step.clone()),
        noise_components: change.as_ref().map_or(Vec::new(), |c| c.noise.clone()),
        significant: false,
        reason: String::new(),
    };
    let parts = |v: &[f64]| {
        components
            .iter()
            .zip(v)
            .map(|(n, x)| format!("{n} {x:+.3}"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    if let Some(c) = &change
        && t.step > th.step_deg
        && c.score > th.score
    {
        t.significant = true;
        t.reason = format!(
            "a turn of {:.3} deg ({}) at frame {} ({:.1} standard errors; thresholds {:.3} deg, {:.1})",
            t.step,
            parts(&c.step),
            frames[c.index],
            c.score,
            th.step_deg,
            th.score
        );
    } else if level > th.level
        && levels.iter().filter(|v| v.is_finite()).count() >= 2 * th.min_segment
    {
        t.significant = true;
        t.frame = frames.first().copied();
        t.reason = format!(
            "no change point, but a median of {level:.2} normalised px over the whole shoot (threshold {:.2}): moved before the first frame",
            th.level
        );
    } else {
        t.reason = format!(
            "largest turn {:.3} deg ({:.1} standard errors), level {level:.2} normalised px: within thresholds ({:.3} deg, {:.1}, level {:.2})",
            t.step, t.score, th.step_deg, th.score, th.level
        );
    }
    t
}

const CAMERA_AXES: [&str; 2] = ["x", "y"];
const PAIR_AXES: [&str; 1] = ["across"];

/// Frames whose level statistic is above this many times its median over the shoot are left
/// out of a change-point test: a FaceMesh failure (a face half out of frame, a wrong fit), not
/// a geometry change, which moves the level by a fraction.
const OUTLIER_RATIO: f64 = 2.5;

fn inlier(level: f64, typical: f64) -> bool {
    level.is_finite() && !(typical.is_finite() && level > OUTLIER_RATIO * typical)
}

/// A pair's test: its relative turn across the epipolar lines (the signed epipolar distance).
/// The turn along them (the face's size, `PairFrame::turn_deg[1]`) is reported but not tested:
/// measured, it drifts with the head's pose by as much as a knock moves it (docs/accuracy.md).
fn pair_test(series: &[PairFrame], scale: f64, frames: &[i64], th: &Thresholds) -> ChangeTest {
    let levels: Vec<f64> = series.iter().map(|p| p.epipolar_px * scale).collect();
    let typical = median(&levels);
    let turns: Vec<Vec<f64>> = series
        .iter()
        .zip(&levels)
        .map(|(p, l)| {
            if inlier(*l, typical) {
                vec![p.turn_deg[0]]
            } else {
                Vec::new()
            }
        })
        .collect();
    test_series(&turns, &levels, frames, &th.for_pairs(), &PAIR_AXES)
}

/// A camera's test: its held-out rotation about the camera's x and y axes (the turns that move
/// the image; a roll about the optical axis barely moves a small face near the image centre,
/// and its per-frame estimate is measured ten times noisier).
fn camera_test(
    series: &[(f64, Option<Vector3<f64>>)],
    scale: f64,
    frames: &[i64],
    th: &Thresholds,
) -> ChangeTest {
    let levels: Vec<f64> = series.iter().map(|(m, _)| m * scale).collect();
    let typical = median(&levels);
    let turns: Vec<Vec<f64>> = series
        .iter()
        .zip(&levels)
        .map(|((_, w), l)| match w {
            Some(w) if inlier(*l, typical) => vec![w.x.to_degrees(), w.y.to_degrees()],
            _ => Vec::new(),
        })
        .collect();
    test_series(&turns, &levels, frames, th, &CAMERA_AXES)
}

/// How strongly a test points at its camera: significant ones first, then by step (or, for a
/// camera moved before the shoot, by level).
fn severity(t: &ChangeTest) -> (bool, f64) {
    let by_level = t.significant && t.reason.starts_with("no change");
    (t.significant, if by_level { t.level } else { t.score })
}

/// The frames on the bad side of a significant test: from the change on (a calibration made
/// before the shoot describes its first frames), or all of them for a camera moved before the
/// first frame.
fn bad_side(frames: &[i64], t: &ChangeTest) -> (i64, i64) {
    let first = *frames.first().expect("frames");
    let last = *frames.last().expect("frames");
    match t.frame {
        Some(f) if t.reason.starts_with("a turn") => (f, last),
        _ => (first, last),
    }
}

fn frame_targets(input: &CheckInput, a: i64, b: i64) -> Vec<FrameTargets<'_>> {
    input
        .frames
        .iter()
        .zip(&input.targets)
        .filter(|(f, _)| (a..=b).contains(*f))
        .map(|(_, row)| row.iter().map(|t| t.as_deref()).collect())
        .collect()
}

/// Per camera and landmark, the median residual vector `target - projection` (pixels) over
/// frames `a..=b` as calibrated (`None`: seen on fewer than two of them). With `held_out =
/// Some(c)` only camera `c`'s, against the landmarks triangulated from the other cameras; else
/// every camera's against the joint triangulation.
fn landmark_bias(
    input: &CheckInput,
    scales: &[f64],
    weights: &[f64],
    loss: f64,
    (a, b): (i64, i64),
    held_out: Option<usize>,
) -> Vec<Vec<Option<[f64; 2]>>> {
    let n = input.cameras.len();
    let count = weights.len();
    let mut seen: Vec<Vec<Vec<[f64; 2]>>> = vec![vec![Vec::new(); count]; n];
    for (fi, &frame) in input.frames.iter().enumerate() {
        if !(a..=b).contains(&frame) {
            continue;
        }
        let row = &input.targets[fi];
        let from: Vec<usize> = (0..n)
            .filter(|&k| held_out.is_none_or(|c| c != k))
            .collect();
        let views = views_of(&input.cameras, scales, row, &from);
        if views.len() < 2 {
            continue;
        }
        let tri = triangulate_frame(&views, weights, loss);
        for c in (0..n).filter(|&c| held_out.is_none_or(|h| h == c)) {
            let Some(t) = &row[c] else { continue };
            for (i, v) in residual_vectors(&input.cameras[c], t, &tri.points)
                .iter()
                .enumerate()
                .take(count)
            {
                if let Some(v) = v {
                    seen[c][i].push([v.x, v.y]);
                }
            }
        }
    }
    seen.iter()
        .map(|cam| {
            cam.iter()
                .map(|v| {
                    (v.len() >= 2).then(|| {
                        let comp = |k: usize| median(&v.iter().map(|x| x[k]).collect::<Vec<_>>());
                        [comp(0), comp(1)]
                    })
                })
                .collect()
        })
        .collect()
}

/// The update of camera `c` over frames `a..=b` (the bad side), with the others held. With
/// `settings.debias` and enough frames before `a`, the landmarks' bias measured there is
/// removed from the targets first; with `settings.differential` and enough frames on the good
/// side, the update the good side itself asks for is removed from the result. Returns the
/// update and the frames it used.
fn fit_segment(
    input: &CheckInput,
    scales: &[f64],
    weights: &[f64],
    settings: &CheckSettings,
    c: usize,
    a: i64,
    b: i64,
) -> Option<(RigidTransform, usize)> {
    let loss = settings.loss_scale;
    let prior = Some(settings.translation_prior_mm / 1000.0);
    let bound = Some(settings.translation_bound_mm / 1000.0);
    let roll = Some(settings.roll_prior_deg.to_radians());
    let n = input.cameras.len();
    let (first, last) = (input.frames[0], *input.frames.last().expect("frames"));
    let before = input.frames.iter().filter(|f| **f < a).count();
    let held_out = match settings.debias {
        Debias::HeldOut if n >= 3 => Some(Some(c)),
        Debias::HeldOut | Debias::Joint => Some(None),
        Debias::None => None,
    };
    let debiased: Option<Vec<super::Row>> = held_out
        .filter(|_| a > first && before >= settings.thresholds.min_segment)
        .map(|h| {
            let bias = landmark_bias(input, scales, weights, loss, (first, a - 1), h);
            input
                .frames
                .iter()
                .zip(&input.targets)
                .filter(|(f, _)| (a..=b).contains(*f))
                .map(|(_, row)| {
                    row.iter()
                        .enumerate()
                        .map(|(k, t)| {
                            t.as_ref().map(|t| {
                                t.iter()
                                    .enumerate()
                                    .map(|(i, q)| match bias[k].get(i).copied().flatten() {
                                        Some(d) => [q[0] - d[0], q[1] - d[1]],
                                        None => *q,
                                    })
                                    .collect()
                            })
                        })
                        .collect()
                })
                .collect()
        });
    let targets: Vec<FrameTargets> = match &debiased {
        Some(d) => d
            .iter()
            .map(|row| row.iter().map(|t| t.as_deref()).collect())
            .collect(),
        None => frame_targets(input, a, b),
    };
    let bad = fit_update(
        &input.cameras,
        scales,
        c,
        &targets,
        weights,
        loss,
        prior,
        bound,
        roll,
    )?;
    if !settings.differential {
        return Some((bad.delta, bad.frames_used));
    }
    let good = if a > first {
        frame_targets(input, first, a - 1)
    } else if b < last {
        frame_targets(input, b + 1, last)
    } else {
        Vec::new()
    };
    if good.len() < settings.thresholds.min_segment {
        return Some((bad.delta, bad.frames_used));
    }
    match fit_update(
        &input.cameras,
        scales,
        c,
        &good,
        weights,
        loss,
        prior,
        bound,
        roll,
    ) {
        Some(g) => Some((bad.delta.compose(&g.delta.inverse()), bad.frames_used)),
        None => Some((bad.delta, bad.frames_used)),
    }
}

/// Runs the check.
pub fn check(input: &CheckInput, settings: &CheckSettings) -> CheckResult {
    let n = input.cameras.len();
    let th = &settings.thresholds;
    let loss = settings.loss_scale;
    // Face-size normalisation per camera.
    let eye_px: Vec<f64> = (0..n)
        .map(|c| {
            let d: Vec<f64> = input
                .targets
                .iter()
                .filter_map(|row| row[c].as_ref().and_then(|t| eye_distance(t)))
                .collect();
            let m = median(&d);
            if m.is_finite() { m } else { REFERENCE_EYE_PX }
        })
        .collect();
    let scales: Vec<f64> = eye_px.iter().map(|e| REFERENCE_EYE_PX / e).collect();
    // Pass 1: consistency of each landmark across views.
    let base = LandmarkWeights::facemesh_interior_over_rim(settings.rim_weight);
    let count = input
        .targets
        .iter()
        .flatten()
        .flatten()
        .map(|t| t.len())
        .min()
        .unwrap_or(0);
    let mut weights: Vec<f64> = (0..count).map(|i| base.get(i)).collect();
    let first = joint_pass(input, &[], &scales, &weights, loss);
    let per_landmark: Vec<f64> = (0..count)
        .map(|i| {
            let v: Vec<f64> = first
                .residuals
                .iter()
                .flat_map(|row| {
                    let scales = &scales;
                    row.iter()
                        .enumerate()
                        .filter_map(move |(c, r)| r.get(i).map(|v| v * scales[c]))
                })
                .collect();
            median(&v)
        })
        .collect();
    let typical = median(&per_landmark);
    for (w, s) in weights.iter_mut().zip(&per_landmark) {
        if s.is_finite() && typical.is_finite() && *s > settings.consistency_ratio * typical {
            *w *= (settings.consistency_ratio * typical / s).powi(2);
        }
        if !s.is_finite() {
            *w = 0.0;
        }
    }
    let set: Vec<bool> = weights.iter().map(|w| *w >= 0.5).collect();
    let consistent_landmarks = set.iter().filter(|s| **s).count();

    // Detection, one camera at a time.
    let mut fixes: Vec<(usize, i64, i64, RigidTransform)> = Vec::new();
    let mut tests: Vec<Option<ChangeTest>> = vec![None; n];
    let mut held: Vec<Vec<(f64, Option<Vector3<f64>>)>> = vec![Vec::new(); n];
    let mut corrections: Vec<Option<Correction>> = vec![None; n];
    let mut moved = vec![false; n];
    let mut moved_at: Vec<Option<i64>> = vec![None; n];
    let mut pair_tests: Vec<(usize, usize, ChangeTest, Vec<PairFrame>)> = Vec::new();
    let mut relative: Option<Correction> = None;
    if n >= 3 {
        for _round in 0..n - 2 {
            let mut worst: Option<ChangeTest> = None;
            for c in (0..n).filter(|&c| !moved[c]) {
                let s = held_out_series(input, &fixes, &scales, &weights, &set, loss, c);
                let t = camera_test(&s, scales[c], &input.frames, th);
                held[c] = s;
                if worst.as_ref().is_none_or(|w| severity(&t) > severity(w)) {
                    worst = Some(t.clone());
                }
                tests[c] = Some(t);
            }
            // The pairs' epipolar series are denser (a camera that sees the face small loses
            // it more often, and a held-out residual needs two other views) and need no
            // triangulation; any of them may show the change first.
            for a in 0..n {
                for b in a + 1..n {
                    if moved[a] || moved[b] {
                        continue;
                    }
                    let series = pair_series(input, &fixes, &set, a, b);
                    let sc = 0.5 * (scales[a] + scales[b]);
                    let t = pair_test(&series, sc, &input.frames, th);
                    if worst.as_ref().is_none_or(|w| severity(&t) > severity(w)) {
                        worst = Some(t);
                    }
                }
            }
            let Some(t) = worst else { break };
            if !t.significant {
                break;
            }
            // The camera whose correction explains the bad frames best is the one that moved:
            // a moved camera raises every camera's held-out residual (its points are off for
            // the others), so the largest step alone does not name it.
            let (a, b) = bad_side(&input.frames, &t);
            let mut best: Option<(f64, usize, RigidTransform, usize)> = None;
            for c in (0..n).filter(|&c| !moved[c]) {
                let Some((delta, used)) = fit_segment(input, &scales, &weights, settings, c, a, b)
                else {
                    continue;
                };
                let mut trial = fixes.clone();
                trial.push((c, a, b, delta));
                let cost = segment_cost(input, &trial, &scales, &weights, &set, loss, a, b);
                tracing::debug!(camera = %input.names[c], cost, "candidate correction");
                if best.is_none_or(|(bc, ..)| cost < bc) {
                    best = Some((cost, c, delta, used));
                }
            }
            let Some((_, c, delta, used)) = best else {
                tracing::warn!("no camera could be corrected over frames {a}-{b}");
                break;
            };
            corrections[c] = Some(Correction::new(&delta, &input.cameras[c], [a, b], used));
            fixes.push((c, a, b, delta));
            moved_at[c] = t.frame;
            moved[c] = true;
        }
    }
    // Pair statistics (on the calibration as given).
    let mut pairs = Vec::new();
    for a in 0..n {
        for b in a + 1..n {
            let series = pair_series(input, &[], &set, a, b);
            let s = 0.5 * (scales[a] + scales[b]);
            pair_tests.push((a, b, pair_test(&series, s, &input.frames, th), series));
        }
    }
    if n == 2 {
        let t = &pair_tests[0].2;
        if t.significant {
            let (a, b) = bad_side(&input.frames, t);
            if let Some((delta, used)) = fit_segment(input, &scales, &weights, settings, 1, a, b) {
                relative = Some(Correction::new(&delta, &input.cameras[1], [a, b], used));
                fixes.push((1, a, b, delta));
            }
        }
    }
    // Final statistics: as calibrated, and through the corrections.
    let plain = joint_pass(input, &[], &scales, &weights, loss);
    let corrected = (!fixes.is_empty()).then(|| joint_pass(input, &fixes, &scales, &weights, loss));
    let mut cams_out = Vec::new();
    for c in 0..n {
        let (a, b) = match (&corrections[c], n == 2, &relative) {
            (Some(k), _, _) => (k.frames[0], k.frames[1]),
            (None, true, Some(r)) => (r.frames[0], r.frames[1]),
            _ => (input.frames[0], *input.frames.last().expect("frames")),
        };
        let in_range = |f: i64| (a..=b).contains(&f);
        let mut per_frame = Vec::new();
        let mut pooled = Vec::new();
        let mut pooled_fixed = Vec::new();
        let mut others_fixed = Vec::new();
        let mut sums = vec![([0.0; 2], [0.0; 2], 0usize); count];
        for (fi, &frame) in input.frames.iter().enumerate() {
            let r = &plain.residuals[fi][c];
            let fixed = corrected
                .as_ref()
                .filter(|_| in_range(frame))
                .map(|p| &p.residuals[fi]);
            let vals = set_values(r, &set);
            if in_range(frame) {
                pooled.extend(vals.iter().copied());
                if let Some(fx) = fixed {
                    pooled_fixed.extend(set_values(&fx[c], &set));
                    for (k, rk) in fx.iter().enumerate() {
                        if k != c {
                            others_fixed.extend(set_values(rk, &set));
                        }
                    }
                }
                if let Some(t) = &input.targets[fi][c] {
                    for (i, v) in plain.vectors[fi][c].iter().enumerate() {
                        if let Some(v) = v {
                            let s = &mut sums[i];
                            s.0[0] += t[i][0];
                            s.0[1] += t[i][1];
                            s.1[0] += v.x;
                            s.1[1] += v.y;
                            s.2 += 1;
                        }
                    }
                }
            }
            per_frame.push(CameraFrame {
                frame,
                median_px: median(&vals),
                p95_px: percentile(&vals, 95.0),
                held_out_px: held[c].get(fi).map_or(f64::NAN, |h| h.0),
                held_out_rotation_deg: held[c]
                    .get(fi)
                    .and_then(|h| h.1)
                    .map(|w| [w.x.to_degrees(), w.y.to_degrees(), w.z.to_degrees()]),
                corrected_median_px: fixed.map(|fx| set_median(&fx[c], &set)),
            });
        }
        let corrected_stats = (!pooled_fixed.is_empty()).then(|| PixelStats::of(&pooled_fixed));
        cams_out.push(CameraResult {
            name: input.names[c].clone(),
            moved: moved[c],
            moved_at_frame: if moved[c] {
                moved_at[c].or(Some(a))
            } else {
                None
            },
            eye_px: eye_px[c],
            test: tests[c].clone(),
            correction: corrections[c].clone(),
            reprojection_px: PixelStats::of(&pooled),
            corrected_reprojection_px: corrected_stats,
            others_corrected_median_px: (!others_fixed.is_empty()).then(|| median(&others_fixed)),
            per_frame,
            vectors: sums
                .iter()
                .filter(|s| s.2 > 0)
                .map(|s| {
                    let k = s.2 as f64;
                    ([s.0[0] / k, s.0[1] / k], [s.1[0] / k, s.1[1] / k])
                })
                .collect(),
        });
    }
    for (a, b, test, series) in pair_tests {
        let consistent = if n >= 3 {
            !(moved[a] || moved[b])
        } else {
            !test.significant
        };
        pairs.push(PairResult {
            cameras: [input.names[a].clone(), input.names[b].clone()],
            consistent,
            epipolar_px: series.iter().map(|p| p.epipolar_px).collect(),
            epipolar_median_px: median(&series.iter().map(|p| p.epipolar_px).collect::<Vec<_>>()),
            per_frame: series,
            test,
            relative_change: if n == 2 { relative.clone() } else { None },
        });
    }
    CheckResult {
        frames: input.frames.clone(),
        cameras: cams_out,
        pairs,
        consistent_landmarks,
        settings: settings.clone(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calibcheck::geometry::project;
    use nalgebra::{Rotation3, Unit};
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn rig() -> Vec<PinholeCamera> {
        let aim = Vector3::new(0.0, 0.0, 0.9);
        [
            (Vector3::new(-0.15, 0.0, 0.0), 980.0),
            (Vector3::new(0.15, -0.02, 0.01), 960.0),
            (Vector3::new(0.02, -0.25, 0.2), 430.0),
        ]
        .iter()
        .map(|(c, f)| PinholeCamera::centred(720, 540, *f, RigidTransform::look_at(c, &aim)))
        .collect()
    }

    /// 468 "landmarks" on a face-sized blob moving about, seen through `cams`, with per-landmark
    /// biases (fixed per camera, as FaceMesh's) and per-frame noise, in pixels.
    fn observe(
        cams: &[PinholeCamera],
        knock: Option<(usize, usize, RigidTransform)>,
        seed: u64,
    ) -> CheckInput {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut g = move |s: f64| s * (rng.random::<f64>() * 2.0 - 1.0);
        let shape: Vec<Vector3<f64>> = (0..468)
            .map(|i| {
                let t = i as f64 * 0.7;
                Vector3::new(
                    0.07 * t.sin(),
                    0.09 * (0.37 * t).cos(),
                    0.03 * (1.3 * t).sin(),
                )
            })
            .collect();
        let bias: Vec<Vec<[f64; 2]>> = cams
            .iter()
            .map(|_| (0..468).map(|_| [g(1.5), g(1.5)]).collect())
            .collect();
        let frames: Vec<i64> = (1..=16).collect();
        let targets = frames
            .iter()
            .enumerate()
            .map(|(fi, &f)| {
                let yaw = 0.3 * (f as f64 * 0.4).sin();
                let r = Rotation3::from_axis_angle(&Vector3::y_axis(), yaw);
                let t = Vector3::new(
                    0.03 * (f as f64 * 0.3).cos(),
                    0.0,
                    0.9 + 0.02 * (f as f64 * 0.5).sin(),
                );
                cams.iter()
                    .enumerate()
                    .map(|(c, cam)| {
                        let mut rt = cam.rt_cam_ref;
                        if let Some((k, from, d)) = knock
                            && k == c
                            && fi >= from
                        {
                            rt = d.compose(&rt);
                        }
                        let s = cam.fx / 980.0;
                        Some(
                            shape
                                .iter()
                                .enumerate()
                                .map(|(i, p)| {
                                    let q = project(cam, &rt, &(r * p + t)).unwrap();
                                    [
                                        q.x + s * (bias[c][i][0] + g(0.8)),
                                        q.y + s * (bias[c][i][1] + g(0.8)),
                                    ]
                                })
                                .collect(),
                        )
                    })
                    .collect()
            })
            .collect();
        CheckInput {
            names: vec!["cam0".into(), "cam1".into(), "cam2".into()],
            cameras: cams.to_vec(),
            frames,
            targets,
        }
    }

    fn knock() -> RigidTransform {
        RigidTransform {
            rotation: Rotation3::from_axis_angle(
                &Unit::new_normalize(Vector3::new(0.2, -0.9, 0.3)),
                0.25f64.to_radians(),
            ),
            // A turn on the mount: the default correction fits the rotation only (a small
            // face far away cannot tell a sideways shift from a turn; docs/accuracy.md).
            translation: Vector3::zeros(),
        }
    }

    #[test]
    fn a_knocked_camera_is_named_at_its_frame_with_its_correction() {
        let cams = rig();
        let k = knock();
        let input = observe(&cams, Some((1, 8, k)), 4);
        let r = check(&input, &CheckSettings::default());
        let moved: Vec<&str> = r
            .cameras
            .iter()
            .filter(|c| c.moved)
            .map(|c| c.name.as_str())
            .collect();
        assert_eq!(
            moved,
            ["cam1"],
            "{:#?}",
            r.cameras.iter().map(|c| &c.test).collect::<Vec<_>>()
        );
        let c = &r.cameras[1];
        assert_eq!(c.moved_at_frame, Some(9));
        // The default holds the roll (the rotation about the optical axis): the turn is right
        // about the camera's x and y axes, and its roll is zero.
        let fix = c.correction.as_ref().unwrap();
        let w = fix.delta().rotation.scaled_axis();
        let truth = k.rotation.scaled_axis();
        let err = (w.xy() - truth.xy()).norm().to_degrees();
        assert!(err < 0.05, "correction {fix:?} is {err} deg off about x, y");
        assert!(w.z.to_degrees().abs() < 0.01, "roll held: {w}");
        // With a free roll (here FaceMesh's bias does not change with the view, so the roll is
        // found) the whole rotation is recovered.
        let free = CheckSettings {
            roll_prior_deg: 0.0,
            ..CheckSettings::default()
        };
        let rf = check(&input, &free);
        let fix = rf.cameras[1].correction.as_ref().unwrap();
        let err = (fix.delta().rotation.inverse() * k.rotation)
            .angle()
            .to_degrees();
        assert!(err < 0.05, "free-roll correction {fix:?} is {err} deg off");
        let after = c.corrected_reprojection_px.unwrap().median;
        assert!(
            after < c.reprojection_px.median,
            "{after} vs {:?}",
            c.reprojection_px
        );
        // Back to within 1.25x of its own level before the knock (cameras of different focal
        // lengths have different pixel residuals, so the others are no yardstick here).
        let before: Vec<f64> = c.per_frame[..8].iter().map(|f| f.median_px).collect();
        assert!(
            after < 1.25 * median(&before),
            "{after} vs {}",
            median(&before)
        );
        let bad: Vec<bool> = r.pairs.iter().map(|p| p.consistent).collect();
        assert_eq!(bad, [false, true, false], "pairs 0-1, 0-2, 1-2");
    }

    #[test]
    fn a_steady_rig_is_consistent_and_two_cameras_see_a_pitch_knock() {
        let cams = rig();
        let r = check(&observe(&cams, None, 5), &CheckSettings::default());
        assert!(
            r.cameras.iter().all(|c| !c.moved),
            "{:#?}",
            r.cameras.iter().map(|c| &c.test).collect::<Vec<_>>()
        );
        assert!(r.pairs.iter().all(|p| p.consistent));
        // Two cameras, cam1 pitched (across the pair's epipolar lines) from frame index 6.
        let pitch = RigidTransform {
            rotation: Rotation3::from_axis_angle(&Vector3::x_axis(), 0.25f64.to_radians()),
            translation: Vector3::zeros(),
        };
        let mut two = observe(&cams, Some((1, 6, pitch)), 6);
        two.names.truncate(2);
        two.cameras.truncate(2);
        for row in &mut two.targets {
            row.truncate(2);
        }
        let r = check(&two, &CheckSettings::default());
        assert!(!r.pairs[0].consistent, "{:?}", r.pairs[0].test);
        assert_eq!(r.pairs[0].test.frame, Some(7));
        assert!(
            r.cameras.iter().all(|c| !c.moved),
            "two cameras name no camera"
        );
        // The relative change: the pitch is across the epipolar lines, so the pair sees all of
        // it (the turn along them and the roll are held).
        let rel = r.pairs[0].relative_change.as_ref().unwrap();
        let err = (rel.delta().rotation.inverse() * pitch.rotation)
            .angle()
            .to_degrees();
        assert!(err < 0.05, "relative change {rel:?} is {err} deg off");
        assert_eq!(rel.frames[0], 7);
    }
}
