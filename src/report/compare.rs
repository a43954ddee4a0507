//! Per-frame errors of a solved track against a reference (docs/report.md, "Metrics").
//!
//! Both tracks map the head's rig frame to the reference camera's frame (docs/conventions.md,
//! "Synthetic shoots"): `x_ref = R x_rig + t`. Errors are measured in that camera frame
//! (docs/conventions.md, "Track errors").
//!
//! Over 700 lines because its unit tests (about 320 lines) use the private helpers; the
//! comparison itself is about 410.

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use serde::Serialize;

use super::ReportError;
use super::stats::{Summary, summarize};
use super::track::Track;
use crate::rig::{EulerXyz, Pose};

/// How the solved track is lined up with the reference before measuring.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Alignment {
    /// Compare the poses as they are: both must share the reference camera frame and the head
    /// origin.
    #[default]
    None,
    /// Premultiply every solved pose by the one reference-frame transform `A = F_0 S_0^-1` that
    /// makes the first common frame agree: removes a constant offset of the whole scene (e.g. a
    /// different world/camera origin); errors then show drift from the first frame.
    FirstFrame,
    /// Postmultiply every solved pose by the one head-frame transform `B = S_0^-1 F_0`: removes
    /// a constant offset between the two heads' origins (a rig authored with its pivot elsewhere
    /// than the matchmove's head locator).
    FirstFrameHead,
}

#[derive(Clone, Debug, Default)]
pub struct CompareOptions {
    pub alignment: Alignment,
    /// Points on the face in head (rig) coordinates, metres: their landing error is reported.
    pub points: Vec<Vector3<f64>>,
}

/// The errors of one frame, solved minus reference, in the reference camera frame.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct FrameError {
    pub frame: i64,
    /// Geodesic angle of `R_s R_r^T`, degrees, in [0, 180].
    pub rotation_deg: f64,
    /// The rotation vector of `R_s R_r^T` (axis times angle) on the camera's x, y, z axes,
    /// degrees.
    pub rotation_axis_deg: [f64; 3],
    /// Solved minus reference Euler angles (`R = Rz Ry Rx`, the `.chan` channels rx, ry, rz),
    /// degrees, each in [-180, 180), of the solved decomposition nearest the reference's: the
    /// paper's per-angle error curves (Fig. 13). Unlike `rotation_axis_deg` it depends on the
    /// parametrisation (near ry = +-90 deg rx and rz trade off).
    pub euler_error_deg: [f64; 3],
    /// `|t_s - t_r|`, millimetres: the error of the head origin.
    pub translation_mm: f64,
    /// `t_s - t_r` on the camera's x, y, z axes, millimetres.
    pub translation_axis_mm: [f64; 3],
    /// Mean and maximum over the points of `|S p - F p|`, millimetres (`None` without points).
    pub point_mean_mm: Option<f64>,
    pub point_max_mm: Option<f64>,
    /// Jaw (both tracks have one, e.g. two `matchmove.json`): geodesic angle between the jaw
    /// rotations (degrees) and `|t_j,s - t_j,r|` (mm), in the rig frame.
    pub jaw_rotation_deg: Option<f64>,
    pub jaw_translation_mm: Option<f64>,
    /// Blendshape weights present on both sides (matched by name): RMS and max absolute
    /// difference, in weight units.
    pub weights_rms: Option<f64>,
    pub weights_max: Option<f64>,
    /// Either track marks the frame occluded.
    pub occluded: bool,
    /// Either track marks the frame part of a fast head turn.
    pub fast_turn: bool,
}

/// Summaries of the three headline errors over a set of frames.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct MetricSummaries {
    pub rotation_deg: Option<Summary>,
    pub translation_mm: Option<Summary>,
    pub point_mean_mm: Option<Summary>,
    pub jaw_rotation_deg: Option<Summary>,
    pub weights_rms: Option<Summary>,
    /// The signed camera-axis components (x, y, z): `mean` is the bias (e.g. a depth offset),
    /// `rms` the spread about zero.
    pub translation_axis_mm: [Option<Summary>; 3],
    pub rotation_axis_deg: [Option<Summary>; 3],
}

impl MetricSummaries {
    fn of<'a>(frames: impl Iterator<Item = &'a FrameError> + Clone) -> Self {
        let col = |f: fn(&FrameError) -> Option<f64>| {
            summarize(&frames.clone().filter_map(f).collect::<Vec<_>>())
        };
        Self {
            rotation_deg: col(|e| Some(e.rotation_deg)),
            translation_mm: col(|e| Some(e.translation_mm)),
            point_mean_mm: col(|e| e.point_mean_mm),
            jaw_rotation_deg: col(|e| e.jaw_rotation_deg),
            weights_rms: col(|e| e.weights_rms),
            translation_axis_mm: [
                col(|e| Some(e.translation_axis_mm[0])),
                col(|e| Some(e.translation_axis_mm[1])),
                col(|e| Some(e.translation_axis_mm[2])),
            ],
            rotation_axis_deg: [
                col(|e| Some(e.rotation_axis_deg[0])),
                col(|e| Some(e.rotation_axis_deg[1])),
                col(|e| Some(e.rotation_axis_deg[2])),
            ],
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Comparison {
    pub alignment: Alignment,
    pub num_points: usize,
    /// Frames on both sides, in order.
    pub frames: Vec<FrameError>,
    /// Frames skipped because the other track lacks them.
    pub only_in_reference: Vec<i64>,
    pub only_in_solved: Vec<i64>,
    /// Over every common frame.
    pub all: MetricSummaries,
    /// Only when a track carries occlusion flags: the unoccluded and the occluded frames.
    pub visible: Option<MetricSummaries>,
    pub occluded: Option<MetricSummaries>,
    /// Only when a track carries fast-turn flags: the frames of the fast head turn.
    pub fast_turn: Option<MetricSummaries>,
    /// Frame-to-frame jitter over every common frame, and over the visible ones (with
    /// occlusion flags).
    pub jitter: Jitter,
    pub jitter_visible: Option<Jitter>,
    /// The solved poses after alignment, per common frame (for plotting).
    #[serde(skip)]
    pub aligned_solved: Vec<(i64, Pose)>,
}

/// Jitter: the RMS, over every three consecutive frames, of a curve's second difference
/// `x(f-1) - 2 x(f) + x(f+1)` (its norm for vectors), for the solved track, the reference and
/// the error between them. Rotations as rotation vectors (the second difference of a rotation
/// is that of its frame-to-frame rotation vectors), degrees; translations millimetres; the jaw's
/// rotation degrees; weights in weight units (RMS over the shared weights). `None` where a
/// curve has no triple of consecutive frames.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Jitter {
    pub triples: usize,
    pub solved_rotation_deg: Option<f64>,
    pub solved_translation_mm: Option<f64>,
    pub solved_jaw_rotation_deg: Option<f64>,
    pub solved_weights: Option<f64>,
    pub reference_rotation_deg: Option<f64>,
    pub reference_translation_mm: Option<f64>,
    /// Of the error vectors (`rotation_axis_deg`, `translation_axis_mm` of each frame).
    pub error_rotation_deg: Option<f64>,
    pub error_translation_mm: Option<f64>,
}

fn rms(v: &[f64]) -> Option<f64> {
    (!v.is_empty()).then(|| (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt())
}

fn rotation_second_difference(a: &Pose, b: &Pose, c: &Pose) -> f64 {
    let q = |p: &Pose| p.rotation.to_quaternion();
    let back = (q(a).inverse() * q(b)).scaled_axis();
    let ahead = (q(b).inverse() * q(c)).scaled_axis();
    (ahead - back).norm().to_degrees()
}

impl Jitter {
    /// Over the triples of consecutive frames among `frames` (errors, in frame order) whose
    /// middle frame `keep` accepts, all three in both tracks.
    fn of(
        reference: &Track,
        solved: &Track,
        frames: &[FrameError],
        keep: impl Fn(&FrameError) -> bool,
    ) -> Self {
        let mut j = Jitter::default();
        let (mut sr, mut st, mut sj, mut sw, mut rr, mut rt, mut er, mut et) = (
            vec![],
            vec![],
            vec![],
            vec![],
            vec![],
            vec![],
            vec![],
            vec![],
        );
        for w in frames.windows(3) {
            let [a, b, c] = [&w[0], &w[1], &w[2]];
            if a.frame + 1 != b.frame || b.frame + 1 != c.frame || !keep(a) || !keep(b) || !keep(c)
            {
                continue;
            }
            j.triples += 1;
            let s3 = [a, b, c].map(|e| &solved.frames[&e.frame]);
            let r3 = [a, b, c].map(|e| &reference.frames[&e.frame]);
            sr.push(rotation_second_difference(
                &s3[0].pose,
                &s3[1].pose,
                &s3[2].pose,
            ));
            rr.push(rotation_second_difference(
                &r3[0].pose,
                &r3[1].pose,
                &r3[2].pose,
            ));
            let d2 = |x: [nalgebra::Vector3<f64>; 3]| (x[0] - 2.0 * x[1] + x[2]).norm();
            st.push(d2(s3.map(|f| f.pose.translation)) * 1e3);
            rt.push(d2(r3.map(|f| f.pose.translation)) * 1e3);
            if let [Some(j0), Some(j1), Some(j2)] = s3.map(|f| f.jaw.as_ref()) {
                let p = |jaw: &crate::rig::JawPose| Pose {
                    rotation: jaw.rotation,
                    translation: nalgebra::Vector3::zeros(),
                };
                sj.push(rotation_second_difference(&p(j0), &p(j1), &p(j2)));
            }
            if let [Some(w0), Some(w1), Some(w2)] = s3.map(|f| f.weights.as_ref()) {
                let n = w0.len().min(w1.len()).min(w2.len());
                if n > 0 {
                    let sq: f64 = (0..n)
                        .map(|i| (w0[i].1 - 2.0 * w1[i].1 + w2[i].1).powi(2))
                        .sum();
                    sw.push((sq / n as f64).sqrt());
                }
            }
            let v = |x: [f64; 3]| nalgebra::Vector3::from(x);
            er.push(d2([a, b, c].map(|e| v(e.rotation_axis_deg))));
            et.push(d2([a, b, c].map(|e| v(e.translation_axis_mm))));
        }
        j.solved_rotation_deg = rms(&sr);
        j.solved_translation_mm = rms(&st);
        j.solved_jaw_rotation_deg = rms(&sj);
        j.solved_weights = rms(&sw);
        j.reference_rotation_deg = rms(&rr);
        j.reference_translation_mm = rms(&rt);
        j.error_rotation_deg = rms(&er);
        j.error_translation_mm = rms(&et);
        j
    }
}

fn isometry(p: &Pose) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::from(p.translation),
        p.rotation.to_quaternion(),
    )
}

fn pose(iso: &Isometry3<f64>) -> Pose {
    Pose {
        rotation: EulerXyz::from_quaternion(&iso.rotation),
        translation: iso.translation.vector,
    }
}

/// The error of one solved pose against one reference pose.
pub fn frame_error(
    frame: i64,
    solved: &Isometry3<f64>,
    reference: &Isometry3<f64>,
    points: &[Vector3<f64>],
) -> FrameError {
    let delta: UnitQuaternion<f64> = solved.rotation * reference.rotation.inverse();
    let axis = delta.scaled_axis().map(f64::to_degrees);
    let dt = (solved.translation.vector - reference.translation.vector) * 1e3;
    let dists: Vec<f64> = points
        .iter()
        .map(|p| {
            let p = Point3::from(*p);
            (solved * p - reference * p).norm() * 1e3
        })
        .collect();
    FrameError {
        frame,
        rotation_deg: delta.angle().to_degrees(),
        rotation_axis_deg: [axis.x, axis.y, axis.z],
        euler_error_deg: euler_error_deg(
            &EulerXyz::from_quaternion(&solved.rotation),
            &EulerXyz::from_quaternion(&reference.rotation),
        ),
        translation_mm: dt.norm(),
        translation_axis_mm: [dt.x, dt.y, dt.z],
        point_mean_mm: (!dists.is_empty()).then(|| dists.iter().sum::<f64>() / dists.len() as f64),
        point_max_mm: dists.iter().copied().reduce(f64::max),
        jaw_rotation_deg: None,
        jaw_translation_mm: None,
        weights_rms: None,
        weights_max: None,
        occluded: false,
        fast_turn: false,
    }
}

/// Wraps an angle in degrees to [-180, 180).
fn wrap_deg(a: f64) -> f64 {
    (a + 180.0).rem_euclid(360.0) - 180.0
}

/// Per-angle differences of two XYZ Euler decompositions, degrees. A rotation has two
/// (`(x, y, z)` and `(x + 180, 180 - y, z + 180)`); the solved one nearer the reference's is
/// used, so a decomposition flip is not reported as a 180 degree error.
pub fn euler_error_deg(solved: &EulerXyz, reference: &EulerXyz) -> [f64; 3] {
    let s = solved.as_array().map(f64::to_degrees);
    let r = reference.as_array().map(f64::to_degrees);
    let other = [s[0] + 180.0, 180.0 - s[1], s[2] + 180.0];
    let diff = |a: [f64; 3]| std::array::from_fn(|k| wrap_deg(a[k] - r[k]));
    let (d0, d1): ([f64; 3], [f64; 3]) = (diff(s), diff(other));
    let size = |d: &[f64; 3]| d.iter().map(|v| v * v).sum::<f64>();
    if size(&d1) < size(&d0) { d1 } else { d0 }
}

/// Weight differences over the names both sides have: `(rms, max)`, `None` if they share none.
fn weight_errors(solved: &[(String, f64)], reference: &[(String, f64)]) -> Option<(f64, f64)> {
    let diffs: Vec<f64> = solved
        .iter()
        .filter_map(|(name, w)| {
            let r = reference.iter().find(|(n, _)| n == name)?;
            Some((w - r.1).abs())
        })
        .collect();
    if diffs.is_empty() {
        return None;
    }
    let rms = (diffs.iter().map(|d| d * d).sum::<f64>() / diffs.len() as f64).sqrt();
    Some((rms, diffs.iter().copied().fold(0.0, f64::max)))
}

/// Compares `solved` against `reference` over their common frames.
pub fn compare(
    reference: &Track,
    solved: &Track,
    options: &CompareOptions,
) -> Result<Comparison, ReportError> {
    let common: Vec<i64> = reference
        .frames
        .keys()
        .filter(|f| solved.frames.contains_key(f))
        .copied()
        .collect();
    let Some(&first) = common.first() else {
        return Err(ReportError::Compare(format!(
            "{} and {} share no frame (reference {:?}..{:?}, solved {:?}..{:?})",
            reference.source.display(),
            solved.source.display(),
            reference.frames.keys().next(),
            reference.frames.keys().next_back(),
            solved.frames.keys().next(),
            solved.frames.keys().next_back(),
        )));
    };
    let s0 = isometry(&solved.frames[&first].pose);
    let f0 = isometry(&reference.frames[&first].pose);
    let (left, right) = match options.alignment {
        Alignment::None => (Isometry3::identity(), Isometry3::identity()),
        Alignment::FirstFrame => (f0 * s0.inverse(), Isometry3::identity()),
        Alignment::FirstFrameHead => (Isometry3::identity(), s0.inverse() * f0),
    };
    let mut frames = Vec::with_capacity(common.len());
    let mut aligned_solved = Vec::with_capacity(common.len());
    for &f in &common {
        let r = &reference.frames[&f];
        let s = &solved.frames[&f];
        let s_iso = left * isometry(&s.pose) * right;
        let mut e = frame_error(f, &s_iso, &isometry(&r.pose), &options.points);
        e.occluded = r.occluded == Some(true) || s.occluded == Some(true);
        e.fast_turn = r.fast_turn == Some(true) || s.fast_turn == Some(true);
        if let (Some(js), Some(jr)) = (&s.jaw, &r.jaw) {
            let d = js.rotation.to_quaternion() * jr.rotation.to_quaternion().inverse();
            e.jaw_rotation_deg = Some(d.angle().to_degrees());
            e.jaw_translation_mm = Some((js.translation - jr.translation).norm() * 1e3);
        }
        if let (Some(ws), Some(wr)) = (&s.weights, &r.weights)
            && let Some((rms, max)) = weight_errors(ws, wr)
        {
            e.weights_rms = Some(rms);
            e.weights_max = Some(max);
        }
        frames.push(e);
        aligned_solved.push((f, pose(&s_iso)));
    }
    let with_flags = reference.has_occlusion() || solved.has_occlusion();
    let jitter = Jitter::of(reference, solved, &frames, |_| true);
    let jitter_visible =
        with_flags.then(|| Jitter::of(reference, solved, &frames, |e| !e.occluded));
    Ok(Comparison {
        jitter,
        jitter_visible,
        alignment: options.alignment,
        num_points: options.points.len(),
        all: MetricSummaries::of(frames.iter()),
        visible: with_flags.then(|| MetricSummaries::of(frames.iter().filter(|e| !e.occluded))),
        occluded: with_flags.then(|| MetricSummaries::of(frames.iter().filter(|e| e.occluded))),
        fast_turn: (reference.frames.values().chain(solved.frames.values()))
            .any(|f| f.fast_turn.is_some())
            .then(|| MetricSummaries::of(frames.iter().filter(|e| e.fast_turn))),
        only_in_reference: (reference.frames.keys())
            .filter(|f| !solved.frames.contains_key(f))
            .copied()
            .collect(),
        only_in_solved: (solved.frames.keys())
            .filter(|f| !reference.frames.contains_key(f))
            .copied()
            .collect(),
        frames,
        aligned_solved,
    })
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;
    use std::path::PathBuf;

    use super::*;
    use crate::report::track::TrackFrame;

    fn track(name: &str, poses: &[(i64, Pose, Option<bool>)]) -> Track {
        Track {
            source: PathBuf::from(name),
            frames: poses
                .iter()
                .map(|(f, p, o)| {
                    (
                        *f,
                        TrackFrame {
                            occluded: *o,
                            ..TrackFrame::pose_only(*p)
                        },
                    )
                })
                .collect::<BTreeMap<_, _>>(),
        }
    }

    fn pose(rx: f64, ry: f64, rz: f64, t: [f64; 3]) -> Pose {
        Pose {
            rotation: EulerXyz::new(rx, ry, rz),
            translation: Vector3::from(t),
        }
    }

    #[test]
    fn hand_computed_rotation_translation_and_point_errors() {
        // Reference faces the camera (rx = 180 deg); solved is 2 deg further about the camera's
        // z axis and 3 mm right, 4 mm down: |dt| = 5 mm. About z, Rz(2) Rx(180) = Δ R_r with Δ =
        // Rz(2 deg): a 2 deg geodesic, rotation vector (0, 0, 2). The point (0, 0, 0.1) in head
        // coordinates sits at (0, 0, -0.1) relative to both heads' origins (the rotation about z
        // leaves it), so it moves by the translation alone: 5 mm. The point (0.1, 0, 0) moves
        // also by the rotation: 0.1 m chord of 2 deg = 2 * 100 * sin(1 deg) mm on top.
        let r = pose(std::f64::consts::PI, 0.0, 0.0, [0.0, 0.0, 0.9]);
        let s = pose(
            std::f64::consts::PI,
            0.0,
            2f64.to_radians(),
            [0.003, 0.004, 0.9],
        );
        let e = frame_error(
            1,
            &isometry(&s),
            &isometry(&r),
            &[Vector3::new(0.0, 0.0, 0.1)],
        );
        assert!((e.rotation_deg - 2.0).abs() < 1e-12, "{}", e.rotation_deg);
        assert!(e.rotation_axis_deg[0].abs() < 1e-12 && e.rotation_axis_deg[1].abs() < 1e-12);
        assert!((e.rotation_axis_deg[2] - 2.0).abs() < 1e-12);
        assert!((e.translation_mm - 5.0).abs() < 1e-12);
        assert!((e.translation_axis_mm[0] - 3.0).abs() < 1e-12);
        assert!((e.translation_axis_mm[1] - 4.0).abs() < 1e-12);
        assert!((e.point_mean_mm.unwrap() - 5.0).abs() < 1e-9);

        // Pure rotation, no translation: the point (0.1, 0, 0) moves by the chord.
        let s = pose(
            std::f64::consts::PI,
            0.0,
            2f64.to_radians(),
            [0.0, 0.0, 0.9],
        );
        let e = frame_error(
            1,
            &isometry(&s),
            &isometry(&r),
            &[Vector3::new(0.1, 0.0, 0.0)],
        );
        let chord = 2.0 * 100.0 * 1f64.to_radians().sin();
        assert!((e.point_mean_mm.unwrap() - chord).abs() < 1e-9);
        assert_eq!(e.translation_mm, 0.0);
    }

    #[test]
    fn jaw_and_weights_are_compared_by_name() {
        use crate::rig::JawPose;
        let p = pose(3.0, 0.0, 0.0, [0.0, 0.0, 1.0]);
        let mut reference = track("r.json", &[(1, p, None), (2, p, None)]);
        let mut solved = reference.clone();
        let jaw = |x: f64, tz: f64| JawPose {
            rotation: EulerXyz::new(x, 0.0, 0.0),
            translation: Vector3::new(0.0, 0.0, tz),
        };
        let r1 = reference.frames.get_mut(&1).unwrap();
        r1.jaw = Some(jaw(0.2, 0.0));
        r1.weights = Some(vec![
            ("a".into(), 0.5),
            ("b".into(), 0.0),
            ("c".into(), 1.0),
        ]);
        let s1 = solved.frames.get_mut(&1).unwrap();
        s1.jaw = Some(jaw(0.2 + 3f64.to_radians(), 0.002));
        // "c" is missing on the solved side, "d" on the reference: compared over a and b.
        s1.weights = Some(vec![
            ("b".into(), 0.4),
            ("a".into(), 0.2),
            ("d".into(), 9.0),
        ]);
        let c = compare(&reference, &solved, &CompareOptions::default()).unwrap();
        let e = &c.frames[0];
        assert!((e.jaw_rotation_deg.unwrap() - 3.0).abs() < 1e-9);
        assert!((e.jaw_translation_mm.unwrap() - 2.0).abs() < 1e-12);
        assert!((e.weights_rms.unwrap() - (0.125f64).sqrt()).abs() < 1e-12);
        assert!((e.weights_max.unwrap() - 0.4).abs() < 1e-12);
        // Frame 2 has neither.
        assert!(c.frames[1].jaw_rotation_deg.is_none() && c.frames[1].weights_rms.is_none());
        assert_eq!(c.all.jaw_rotation_deg.unwrap().count, 1);
        let disjoint = weight_errors(&[("x".into(), 1.0)], &[("y".into(), 1.0)]);
        assert!(disjoint.is_none());
    }

    #[test]
    fn euler_errors_are_per_angle_and_ignore_the_decomposition() {
        let d = |x: f64| x.to_radians();
        let r = EulerXyz::new(d(179.5), d(10.0), d(-20.0));
        let s = EulerXyz::new(d(-179.0), d(10.25), d(-20.5));
        let e = euler_error_deg(&s, &r);
        for (got, want) in e.iter().zip([1.5, 0.25, -0.5]) {
            assert!((got - want).abs() < 1e-9, "{e:?}");
        }
        // The other decomposition of the same rotation reads as no error.
        let flipped = EulerXyz::new(d(179.5 + 180.0), d(180.0 - 10.0), d(-20.0 + 180.0));
        let q = (flipped.to_quaternion().inverse() * r.to_quaternion()).angle();
        assert!(q < 1e-12, "same rotation");
        let e = euler_error_deg(&flipped, &r);
        assert!(e.iter().all(|v| v.abs() < 1e-9), "{e:?}");
    }

    #[test]
    fn angle_is_geodesic_across_the_euler_wrap() {
        // 179.5 and -179.5 deg about x are 1 deg apart, not 359.
        let r = pose(179.5f64.to_radians(), 0.0, 0.0, [0.0; 3]);
        let s = pose(-179.5f64.to_radians(), 0.0, 0.0, [0.0; 3]);
        let e = frame_error(1, &isometry(&s), &isometry(&r), &[]);
        assert!((e.rotation_deg - 1.0).abs() < 1e-9, "{}", e.rotation_deg);
        assert!(e.point_mean_mm.is_none());
    }

    #[test]
    fn alignment_missing_frames_and_occlusion() {
        let rf = |f: i64| pose(3.0, 0.01 * f as f64, 0.0, [0.0, 0.0, 1.0]);
        // A constant scene offset of 10 mm along x plus 1 mm of drift per frame.
        let sf = |f: i64| {
            let mut p = rf(f);
            p.translation.x += 0.010 + 0.001 * f as f64;
            p
        };
        let reference = track(
            "r.json",
            &(0..5).map(|f| (f, rf(f), Some(f == 3))).collect::<Vec<_>>(),
        );
        let solved = track(
            "s.chan",
            &(1..7).map(|f| (f, sf(f), None)).collect::<Vec<_>>(),
        );
        let none = compare(&reference, &solved, &CompareOptions::default()).unwrap();
        assert_eq!(none.only_in_reference, vec![0]);
        assert_eq!(none.only_in_solved, vec![5, 6]);
        assert_eq!(none.frames.len(), 4);
        assert!((none.frames[0].translation_mm - 11.0).abs() < 1e-9);
        let first = compare(
            &reference,
            &solved,
            &CompareOptions {
                alignment: Alignment::FirstFrame,
                points: vec![],
            },
        )
        .unwrap();
        // Aligned at frame 1, frame f keeps f - 1 mm of drift.
        for e in &first.frames {
            assert!(
                (e.translation_mm - (e.frame - 1) as f64).abs() < 1e-9,
                "{e:?}"
            );
            assert!(e.rotation_deg < 1e-9);
        }
        let occluded = first.occluded.as_ref().unwrap();
        assert_eq!(occluded.translation_mm.unwrap().count, 1);
        assert!((occluded.translation_mm.unwrap().max - 2.0).abs() < 1e-9);
        assert_eq!(
            first.visible.as_ref().unwrap().rotation_deg.unwrap().count,
            3
        );
        assert!(first.all.point_mean_mm.is_none());
        // Drift along x only: frames 1..=4 carry 0..=3 mm, a mean x bias of 1.5 mm.
        let x = none.all.translation_axis_mm[0].unwrap();
        assert!(
            (x.mean - 12.5).abs() < 1e-9 && (x.max - 14.0).abs() < 1e-9,
            "{x:?}"
        );
        let x = first.all.translation_axis_mm[0].unwrap();
        assert!((x.mean - 1.5).abs() < 1e-9, "{x:?}");
        assert!(first.all.translation_axis_mm[2].unwrap().rms < 1e-9);

        let far = track("f.chan", &[(100, rf(0), None)]);
        let e = compare(&reference, &far, &CompareOptions::default()).unwrap_err();
        assert!(e.to_string().contains("share no frame"), "{e}");
    }

    #[test]
    fn head_alignment_removes_a_head_origin_offset() {
        // Solved head origin sits 20 mm along the head's own y: S = F * B0.
        let b0 = Isometry3::translation(0.0, 0.02, 0.0);
        let frames: Vec<(i64, Pose)> = (0..4)
            .map(|f| {
                (
                    f,
                    pose(3.0, 0.1 * f as f64, 0.05 * f as f64, [0.01, 0.0, 0.9]),
                )
            })
            .collect();
        let reference = track(
            "r.chan",
            &frames
                .iter()
                .map(|(f, p)| (*f, *p, None))
                .collect::<Vec<_>>(),
        );
        let solved = track(
            "s.chan",
            &frames
                .iter()
                .map(|(f, p)| (*f, super::pose(&(isometry(p) * b0)), None))
                .collect::<Vec<_>>(),
        );
        let points = vec![Vector3::new(0.0, 0.0, 0.1)];
        let none = compare(
            &reference,
            &solved,
            &CompareOptions {
                alignment: Alignment::None,
                points: points.clone(),
            },
        )
        .unwrap();
        assert!((none.frames[2].translation_mm - 20.0).abs() < 1e-9);
        let head = compare(
            &reference,
            &solved,
            &CompareOptions {
                alignment: Alignment::FirstFrameHead,
                points,
            },
        )
        .unwrap();
        for e in &head.frames {
            assert!(
                e.translation_mm < 1e-9 && e.point_mean_mm.unwrap() < 1e-9,
                "{e:?}"
            );
        }
        // The scene alignment cannot remove it once the head turns.
        let scene = compare(
            &reference,
            &solved,
            &CompareOptions {
                alignment: Alignment::FirstFrame,
                points: vec![],
            },
        )
        .unwrap();
        assert!(scene.frames[3].translation_mm > 1.0);
    }

    #[test]
    fn jitter_is_the_rms_second_difference_and_a_steady_turn_has_none() {
        // The reference turns 1 deg a frame and slides 1 mm a frame: no second difference.
        // The solve adds +-0.2 deg of yaw and +-0.5 mm of x, alternating, on frames 1-6;
        // frame 4 is occluded.
        let at = |f: i64, d: f64, t: f64, o: Option<bool>| {
            (
                f,
                pose(
                    0.1,
                    (f as f64 + d).to_radians(),
                    0.0,
                    [0.001 * f as f64 + t, 0.0, 1.0],
                ),
                o,
            )
        };
        let reference = track(
            "r",
            &(1..=6).map(|f| at(f, 0.0, 0.0, None)).collect::<Vec<_>>(),
        );
        let sign = |f: i64| if f % 2 == 0 { 1.0 } else { -1.0 };
        let solved = track(
            "s",
            &(1..=6)
                .map(|f| at(f, 0.2 * sign(f), 5e-4 * sign(f), (f == 4).then_some(true)))
                .collect::<Vec<_>>(),
        );
        let c = compare(&reference, &solved, &CompareOptions::default()).unwrap();
        let j = &c.jitter;
        assert_eq!(j.triples, 4);
        assert!(j.reference_rotation_deg.unwrap() < 1e-9);
        assert!(j.reference_translation_mm.unwrap() < 1e-9);
        // An alternating +-a has second differences of 4a.
        assert!((j.solved_rotation_deg.unwrap() - 0.8).abs() < 1e-3, "{j:?}");
        assert!((j.error_rotation_deg.unwrap() - 0.8).abs() < 1e-3, "{j:?}");
        assert!(
            (j.solved_translation_mm.unwrap() - 2.0).abs() < 1e-6,
            "{j:?}"
        );
        assert!(
            (j.error_translation_mm.unwrap() - 2.0).abs() < 1e-6,
            "{j:?}"
        );
        assert!(j.solved_jaw_rotation_deg.is_none());
        // Without frame 4 no three consecutive visible frames are left but 1-3.
        assert_eq!(c.jitter_visible.as_ref().unwrap().triples, 1);
    }
}
