//! The report files: `report.json` and `report.md` (docs/report.md, "Outputs").

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use serde::Serialize;

use super::ReportError;
use super::compare::{Comparison, MetricSummaries};
use super::html::InputFile;
use super::stats::Summary;

/// `report.json`: the inputs, every frame's errors and the summaries. The top level is the
/// first solved track (the layout before several tracks); `tracks` holds every track, the first
/// and the baseline included.
#[derive(Serialize)]
pub struct Report<'a> {
    pub reference: String,
    pub solved: String,
    /// Where the face points came from (e.g. "rig demo: 468 neutral vertices").
    pub points: Option<String>,
    #[serde(flatten)]
    pub comparison: &'a Comparison,
    /// A second track (e.g. the artist's matchmove) compared with the same reference and options.
    pub baseline: Option<Baseline<'a>>,
    pub tracks: Vec<TrackEntry<'a>>,
    /// Every file the report read, with its SHA-256.
    pub inputs: Vec<InputFile>,
    pub verdict: Verdict,
}

#[derive(Serialize)]
pub struct Baseline<'a> {
    pub source: String,
    #[serde(flatten)]
    pub comparison: &'a Comparison,
}

/// Whether a compared track is one of the `--solved` tracks or the baseline.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Role {
    Solved,
    Baseline,
}

/// One compared track of `report.json`'s `tracks`.
#[derive(Serialize)]
pub struct TrackEntry<'a> {
    pub label: String,
    pub role: Role,
    pub source: String,
    /// Frames the run's records mark failed, with the recorded reason (empty without records).
    pub failed: BTreeMap<i64, String>,
    pub infilled: Vec<i64>,
    #[serde(flatten)]
    pub comparison: &'a Comparison,
}

/// The headline judgement: a track passes when its p95 rotation and translation errors over all
/// compared frames are within the tolerances.
#[derive(Clone, Debug, Serialize)]
pub struct Verdict {
    pub tolerance_deg: f64,
    pub tolerance_mm: f64,
    pub tracks: Vec<TrackVerdict>,
    /// The track with the lowest median face-point error (translation error without points).
    pub best: Option<String>,
    pub line: String,
}

#[derive(Clone, Debug, Serialize)]
pub struct TrackVerdict {
    pub label: String,
    pub pass: bool,
    pub rotation_p95_deg: f64,
    pub translation_p95_mm: f64,
}

/// Judges every `(label, comparison)` against the tolerances.
pub fn verdict(tracks: &[(&str, &Comparison)], tolerance_deg: f64, tolerance_mm: f64) -> Verdict {
    let judged: Vec<TrackVerdict> = tracks
        .iter()
        .map(|(label, c)| {
            // A comparison always has at least one frame, so the summaries exist.
            let rot = c.all.rotation_deg.map_or(f64::NAN, |s| s.p95);
            let tr = c.all.translation_mm.map_or(f64::NAN, |s| s.p95);
            TrackVerdict {
                label: label.to_string(),
                pass: rot <= tolerance_deg && tr <= tolerance_mm,
                rotation_p95_deg: rot,
                translation_p95_mm: tr,
            }
        })
        .collect();
    let with_points = tracks.iter().all(|(_, c)| c.all.point_mean_mm.is_some());
    let key = |c: &Comparison| {
        let s = if with_points {
            c.all.point_mean_mm
        } else {
            c.all.translation_mm
        };
        s.map_or(f64::INFINITY, |s| s.median)
    };
    let best = tracks
        .iter()
        .min_by(|a, b| key(a.1).total_cmp(&key(b.1)))
        .map(|(l, _)| l.to_string());
    let passing = judged.iter().filter(|t| t.pass).count();
    let mut line = format!(
        "{passing} of {} track(s) within tolerance (p95 rotation <= {tolerance_deg} deg and \
         p95 translation <= {tolerance_mm} mm over all compared frames)",
        judged.len()
    );
    if let (Some(b), true) = (&best, tracks.len() > 1) {
        let what = if with_points {
            "face-point"
        } else {
            "translation"
        };
        line.push_str(&format!("; lowest median {what} error: {b}"));
    }
    Verdict {
        tolerance_deg,
        tolerance_mm,
        tracks: judged,
        best,
        line,
    }
}

pub fn write_json(path: &Path, report: &Report) -> Result<(), ReportError> {
    let text = json_text(path, report)?;
    super::html::write_atomic(path, text.as_bytes())
}

/// `report.json`'s text.
pub fn json_text(path: &Path, report: &Report) -> Result<String, ReportError> {
    serde_json::to_string_pretty(report)
        .map(|t| t + "\n")
        .map_err(|e| ReportError::Write {
            path: path.to_path_buf(),
            message: e.to_string(),
        })
}

fn row(s: &mut String, set: &str, metric: &str, v: &Option<Summary>) {
    if let Some(v) = v {
        writeln!(
            s,
            "| {set} | {metric} | {} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} |",
            v.count, v.median, v.p90, v.max, v.rms, v.mean
        )
        .expect("writing to a String");
    }
}

fn table(s: &mut String, c: &Comparison) {
    s.push_str("| frames | metric | count | median | p90 | max | RMS | mean |\n");
    s.push_str("|---|---|---:|---:|---:|---:|---:|---:|\n");
    rows(s, "all", &c.all);
    if let Some(v) = &c.visible {
        rows(s, "visible", v);
    }
    if let Some(o) = &c.occluded {
        rows(s, "occluded", o);
    }
    if let Some(f) = &c.fast_turn {
        rows(s, "fast turn", f);
    }
    jitter_table(s, c);
}

/// Frame-to-frame jitter (RMS second differences) of the solved and reference curves and of
/// their error.
fn jitter_table(s: &mut String, c: &Comparison) {
    let f = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.4}"));
    s.push_str("\n| frames | triples | jitter: rotation, solved / reference / error (deg) | translation, solved / reference / error (mm) | jaw rotation, solved (deg) | weights, solved |\n");
    s.push_str("|---|---:|---|---|---:|---:|\n");
    let sets =
        std::iter::once(("all", &c.jitter)).chain(c.jitter_visible.iter().map(|j| ("visible", j)));
    for (set, j) in sets {
        writeln!(
            s,
            "| {set} | {} | {} / {} / {} | {} / {} / {} | {} | {} |",
            j.triples,
            f(j.solved_rotation_deg),
            f(j.reference_rotation_deg),
            f(j.error_rotation_deg),
            f(j.solved_translation_mm),
            f(j.reference_translation_mm),
            f(j.error_translation_mm),
            f(j.solved_jaw_rotation_deg),
            f(j.solved_weights),
        )
        .expect("writing to a String");
    }
}

fn rows(s: &mut String, set: &str, m: &MetricSummaries) {
    row(s, set, "rotation (deg)", &m.rotation_deg);
    row(s, set, "translation (mm)", &m.translation_mm);
    for (axis, v) in ["x", "y", "z"].iter().zip(&m.translation_axis_mm) {
        row(s, set, &format!("translation {axis}, signed (mm)"), v);
    }
    row(s, set, "face points, mean (mm)", &m.point_mean_mm);
    row(s, set, "jaw rotation (deg)", &m.jaw_rotation_deg);
    row(s, set, "blendshape weights, RMS", &m.weights_rms);
}

/// `report.md`: the summary table of the first track, then one per further track.
pub fn markdown(report: &Report) -> String {
    let c = report.comparison;
    let mut s = String::new();
    let alignment = serde_json::to_value(c.alignment).expect("an enum serialises");
    writeln!(s, "# Track errors\n").ok();
    writeln!(s, "- reference: `{}`", report.reference).ok();
    writeln!(s, "- solved: `{}`", report.solved).ok();
    writeln!(s, "- alignment: {}", alignment.as_str().unwrap_or("?")).ok();
    if let Some(p) = &report.points {
        writeln!(s, "- face points: {p}").ok();
    }
    writeln!(
        s,
        "- frames compared: {}; only in reference: {}; only in solved: {}",
        c.frames.len(),
        c.only_in_reference.len(),
        c.only_in_solved.len()
    )
    .ok();
    writeln!(s, "- verdict: {}\n", report.verdict.line).ok();
    table(&mut s, c);
    for t in report.tracks.iter().skip(1) {
        match t.role {
            Role::Baseline => writeln!(s, "\n## Baseline `{}`\n", t.source).ok(),
            Role::Solved => writeln!(s, "\n## Track {} `{}`\n", t.label, t.source).ok(),
        };
        writeln!(s, "frames compared: {}\n", t.comparison.frames.len()).ok();
        table(&mut s, t.comparison);
    }
    s
}

pub fn write_markdown(path: &Path, report: &Report) -> Result<(), ReportError> {
    super::html::write_atomic(path, markdown(report).as_bytes())
}
