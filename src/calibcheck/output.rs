//! The check's files: `check.json` (the format of docs/calib-check.md), `check.md`, and a
//! corrected `.cameramodel` per moved camera (mrcal's format; extrinsics updated, intrinsics
//! untouched), which `facesolve calib diff` compares with the original.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use facesolve_calib::RigidTransform;
use facesolve_cameras::ShootCamera;
use serde_json::{Value, json};

use super::analysis::{CheckResult, Correction};
use crate::pipeline::PipelineError;
use crate::pipeline::run::write_atomic;

/// How long the check took and how much came from the cache.
pub struct Timing {
    pub seconds_observing: f64,
    pub seconds_checking: f64,
    pub cached: usize,
    pub plates: usize,
}

fn finite(v: f64) -> Value {
    if v.is_finite() { json!(v) } else { Value::Null }
}

fn correction_json(c: &Correction) -> Value {
    json!({
        "rotation_deg": c.rotation_deg,
        "translation_mm": c.translation_mm,
        "rt_new_old": c.rt_new_old,
        "rt_cam_ref": c.rt_cam_ref,
        "frames": c.frames,
        "frames_used": c.frames_used,
    })
}

/// The correction a camera's corrected model carries: its own, or with two cameras the pair's
/// relative change (applied to the second camera).
fn correction_of(result: &CheckResult, c: usize) -> Option<&Correction> {
    result.cameras[c].correction.as_ref().or_else(|| {
        (result.cameras.len() == 2 && c == 1)
            .then(|| result.pairs[0].relative_change.as_ref())
            .flatten()
    })
}

/// The one-line verdict.
pub fn verdict(result: &CheckResult) -> String {
    let moved: Vec<String> = result
        .cameras
        .iter()
        .filter(|c| c.moved)
        .map(|c| {
            format!(
                "{} moved at frame {}",
                c.name,
                c.moved_at_frame.unwrap_or_default()
            )
        })
        .collect();
    if !moved.is_empty() {
        return moved.join("; ");
    }
    let bad: Vec<String> = result
        .pairs
        .iter()
        .filter(|p| !p.consistent)
        .map(|p| {
            format!(
                "pair {}-{} inconsistent from frame {} (two cameras cannot tell which moved)",
                p.cameras[0],
                p.cameras[1],
                p.test.frame.unwrap_or_default()
            )
        })
        .collect();
    if bad.is_empty() {
        "consistent: no camera moved".into()
    } else {
        bad.join("; ")
    }
}

/// Writes check.json, check.md and the corrected models; returns the models' paths.
pub fn write_all(
    out: &Path,
    manifest: &Path,
    cameras: &[&ShootCamera],
    result: &CheckResult,
    timing: &Timing,
) -> Result<Vec<PathBuf>, PipelineError> {
    let mut written = Vec::new();
    let mut cams = serde_json::Map::new();
    for (c, cr) in result.cameras.iter().enumerate() {
        let model_path = match correction_of(result, c) {
            Some(k) => {
                let mut m = cameras[c].model.clone();
                m.rt_cam_ref = RigidTransform::from_rt(k.rt_cam_ref);
                let p = out.join(format!("{}.corrected.cameramodel", cr.name));
                m.write(&p).map_err(|e| PipelineError::File {
                    path: p.clone(),
                    message: e.to_string(),
                })?;
                written.push(p.clone());
                Some(p)
            }
            None => None,
        };
        cams.insert(
            cr.name.clone(),
            json!({
                "moved": cr.moved,
                "moved_at_frame": cr.moved_at_frame,
                "correction": cr.correction.as_ref().map(correction_json),
                "reprojection_px": {"median": finite(cr.reprojection_px.median), "p95": finite(cr.reprojection_px.p95)},
                "corrected_reprojection_px": cr.corrected_reprojection_px.map(|s| json!({"median": finite(s.median), "p95": finite(s.p95)})),
                "others_corrected_median_px": cr.others_corrected_median_px.map(finite),
                "corrected_model": model_path,
                "eye_px": cr.eye_px,
                "test": cr.test,
                "per_frame": cr.per_frame.iter().map(|f| json!({
                    "frame": f.frame,
                    "median_px": finite(f.median_px),
                    "p95_px": finite(f.p95_px),
                    "held_out_px": finite(f.held_out_px),
                    "corrected_median_px": f.corrected_median_px.map(finite),
                    "held_out_rotation_deg": f.held_out_rotation_deg,
                })).collect::<Vec<_>>(),
            }),
        );
    }
    let pairs: Vec<Value> = result
        .pairs
        .iter()
        .map(|p| {
            json!({
                "cameras": p.cameras,
                "consistent": p.consistent,
                "epipolar_median_px": finite(p.epipolar_median_px),
                "test": p.test,
                "relative_change": p.relative_change.as_ref().map(correction_json),
                "epipolar_px": p.epipolar_px.iter().map(|v| finite(*v)).collect::<Vec<_>>(),
                "per_frame": p.per_frame.iter().map(|f| json!({
                    "frame": f.frame,
                    "signed_epipolar_px": finite(f.signed_epipolar_px),
                    "face_size_mm": finite(f.face_size_mm),
                    "face_distance_mm": finite(f.face_distance_mm),
                    "turn_deg": [finite(f.turn_deg[0]), finite(f.turn_deg[1])],
                })).collect::<Vec<_>>(),
            })
        })
        .collect();
    let doc = json!({
        "shoot": manifest,
        "frames": [result.frames.first(), result.frames.last()],
        "verdict": verdict(result),
        "cameras": cams,
        "pairs": pairs,
        "consistent_landmarks": result.consistent_landmarks,
        "settings": result.settings,
        "timing": {
            "seconds_observing": timing.seconds_observing,
            "seconds_checking": timing.seconds_checking,
            "seconds_per_frame": (timing.seconds_observing + timing.seconds_checking) / result.frames.len().max(1) as f64,
            "cached_plates": timing.cached,
            "plates": timing.plates,
        },
    });
    let text = serde_json::to_string_pretty(&doc).expect("serialises") + "\n";
    write_atomic(&out.join("check.json"), text.as_bytes())?;
    write_atomic(&out.join("check.md"), markdown(manifest, result).as_bytes())?;
    Ok(written)
}

/// `check.md`.
pub fn markdown(manifest: &Path, result: &CheckResult) -> String {
    let mut s = String::new();
    let (a, b) = (
        result.frames.first().copied().unwrap_or_default(),
        result.frames.last().copied().unwrap_or_default(),
    );
    let _ = writeln!(s, "# Calibration check: {}\n", manifest.display());
    let _ = writeln!(
        s,
        "Frames {a}-{b}; {} landmarks in the statistics.\n",
        result.consistent_landmarks
    );
    let _ = writeln!(s, "**{}**\n", verdict(result));
    let _ = writeln!(s, "![residuals](residuals.png)\n");
    let _ = writeln!(
        s,
        "| camera | verdict | residual median / p95 px | held-out test | correction | corrected median px |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|");
    for c in &result.cameras {
        let verdict = match c.moved_at_frame {
            Some(f) if c.moved => format!("moved at frame {f}"),
            _ => "consistent".into(),
        };
        let test = c.test.as_ref().map_or("-".into(), |t| {
            format!("turn {:.3} deg, score {:.1}", t.step, t.score)
        });
        let corr = c.correction.as_ref().map_or("-".into(), |k| {
            format!("{:.3} deg, {:.2} mm", k.rotation_deg, k.translation_mm)
        });
        let fixed = c
            .corrected_reprojection_px
            .map_or("-".into(), |p| format!("{:.2}", p.median));
        let _ = writeln!(
            s,
            "| {} | {} | {:.2} / {:.2} | {} | {} | {} |",
            c.name, verdict, c.reprojection_px.median, c.reprojection_px.p95, test, corr, fixed
        );
    }
    let _ = writeln!(s, "\n| pair | consistent | epipolar median px | test |");
    let _ = writeln!(s, "|---|---|---|---|");
    for p in &result.pairs {
        let _ = writeln!(
            s,
            "| {}-{} | {} | {:.2} | {} |",
            p.cameras[0], p.cameras[1], p.consistent, p.epipolar_median_px, p.test.reason
        );
        if let Some(k) = &p.relative_change {
            let _ = writeln!(
                s,
                "\nRelative pose change of {} against {} over frames {}-{}: {:.3} deg, {:.2} mm.",
                p.cameras[1],
                p.cameras[0],
                k.frames[0],
                k.frames[1],
                k.rotation_deg,
                k.translation_mm
            );
        }
    }
    for c in &result.cameras {
        if let Some(t) = &c.test {
            let _ = writeln!(s, "\n- {}: {}", c.name, t.reason);
        }
        let _ = writeln!(s, "\n![{0} residual vectors](vectors_{0}.png)", c.name);
    }
    s
}
