//! `report.html`: the accuracy comparison as one self-contained page (docs/report.md,
//! "report.html"): the headline table and verdict, every track in every plot, the per-frame
//! error curves (the paper's Fig. 13 layout), jaw and blendshape errors, the rigid channels
//! (Figs. 15-17), overlays from the run directory, the per-frame table and the inputs.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;
use std::path::Path;

use plotters::style::RGBColor;

use super::ReportError;
use super::compare::{Comparison, FrameError, MetricSummaries};
use super::html::{self, escape, num_cell};
use super::output::{Report, Role};
use super::plot::{self, Band, Compared, PanelSpec, Series, channel_panels, column, css_colour};
use super::run::{CameraOverlays, FrameRecords, thumbnail};
use super::stats::Summary;
use super::track::Track;

/// Thumbnails per camera and track, their width, and the bytes all of them may take (the page
/// must stay small enough to mail: under 5 MB with the font and plots).
const OVERLAYS_PER_CAMERA: usize = 24;
const THUMB_WIDTH: u32 = 192;
const OVERLAY_BUDGET: usize = 2_400_000;

/// One compared track as the page shows it.
pub struct PageTrack<'a> {
    pub label: &'a str,
    pub role: Role,
    pub source: &'a Path,
    pub colour: RGBColor,
    pub comparison: &'a Comparison,
    pub records: Option<&'a FrameRecords>,
    pub overlays: &'a [CameraOverlays],
}

pub struct AccuracyPage<'a> {
    pub reference: &'a Track,
    pub tracks: &'a [PageTrack<'a>],
    pub report: &'a Report<'a>,
}

fn compared<'a>(tracks: &'a [PageTrack<'a>]) -> Vec<Compared<'a>> {
    tracks
        .iter()
        .map(|t| Compared {
            label: t.label,
            colour: t.colour,
            comparison: t.comparison,
        })
        .collect()
}

/// Occluded and fast-turn frames (either side's flags, any track), failed and infilled frames
/// (any track's run records).
fn page_bands(tracks: &[PageTrack]) -> Vec<Band> {
    let mut occ = BTreeSet::new();
    let mut fast = BTreeSet::new();
    let mut failed = BTreeSet::new();
    let mut infilled = BTreeSet::new();
    for t in tracks {
        for e in &t.comparison.frames {
            if e.occluded {
                occ.insert(e.frame);
            }
            if e.fast_turn {
                fast.insert(e.frame);
            }
        }
        if let Some(r) = t.records {
            failed.extend(r.failed.keys().copied());
            infilled.extend(r.infilled.iter().copied());
        }
    }
    plot::bands(
        occ.into_iter().collect(),
        fast.into_iter().collect(),
        failed.into_iter().collect(),
        infilled.into_iter().collect(),
    )
}

fn per_track(tracks: &[PageTrack], f: impl Fn(&FrameError) -> Option<f64> + Copy) -> Vec<Series> {
    tracks
        .iter()
        .filter(|t| t.comparison.frames.iter().any(|e| f(e).is_some()))
        .map(|t| Series {
            label: t.label.to_string(),
            colour: t.colour,
            points: column(t.comparison, f),
        })
        .collect()
}

fn figure_svg(
    w: u32,
    h: u32,
    cols: usize,
    panels: &[PanelSpec],
    bands: &[Band],
) -> Result<String, ReportError> {
    plot::svg(w, h, |root| plot::panel_grid(root, cols, panels, bands)).map_err(|message| {
        ReportError::Write {
            path: "report.html".into(),
            message,
        }
    })
}

fn stat(s: &Option<Summary>, pick: fn(&Summary) -> f64) -> Option<f64> {
    s.as_ref().map(pick)
}

fn headline(page: &AccuracyPage, out: &mut String) {
    let v = &page.report.verdict;
    let all_pass = v.tracks.iter().all(|t| t.pass);
    writeln!(
        out,
        "<div class=\"verdict {}\" id=\"verdict\">{}</div>",
        if all_pass { "pass" } else { "fail" },
        escape(&v.line)
    )
    .ok();
    let with_points = page
        .tracks
        .iter()
        .any(|t| t.comparison.all.point_mean_mm.is_some());
    out.push_str(
        "<table id=\"headline\"><tr><th>track</th><th>frames</th>\
        <th>rotation median (deg)</th><th>rotation p95 (deg)</th>\
        <th>translation median (mm)</th><th>translation p95 (mm)</th>",
    );
    if with_points {
        out.push_str("<th>face points median (mm)</th><th>face points p95 (mm)</th>");
    }
    out.push_str("<th>verdict</th></tr>\n");
    for (t, tv) in page.tracks.iter().zip(&v.tracks) {
        let a = &t.comparison.all;
        let key = |m: &str, s: &str| format!("{}:{m}:{s}", t.label);
        write!(
            out,
            "<tr data-track=\"{}\"><td><span class=\"swatch\" style=\"background:{}\"></span>{}{}</td><td class=\"num\" data-key=\"{}\">{}</td>",
            escape(t.label),
            css_colour(t.colour),
            escape(t.label),
            if t.role == Role::Baseline { " (baseline)" } else { "" },
            escape(&key("frames", "count")),
            t.comparison.frames.len()
        )
        .ok();
        out.push_str(&num_cell(
            &key("rotation_deg", "median"),
            stat(&a.rotation_deg, |s| s.median),
            3,
        ));
        out.push_str(&num_cell(
            &key("rotation_deg", "p95"),
            stat(&a.rotation_deg, |s| s.p95),
            3,
        ));
        out.push_str(&num_cell(
            &key("translation_mm", "median"),
            stat(&a.translation_mm, |s| s.median),
            3,
        ));
        out.push_str(&num_cell(
            &key("translation_mm", "p95"),
            stat(&a.translation_mm, |s| s.p95),
            3,
        ));
        if with_points {
            out.push_str(&num_cell(
                &key("point_mean_mm", "median"),
                stat(&a.point_mean_mm, |s| s.median),
                3,
            ));
            out.push_str(&num_cell(
                &key("point_mean_mm", "p95"),
                stat(&a.point_mean_mm, |s| s.p95),
                3,
            ));
        }
        writeln!(
            out,
            "<td data-key=\"{}\">{}</td></tr>",
            escape(&key("verdict", "pass")),
            if tv.pass {
                "within tolerance"
            } else {
                "outside tolerance"
            }
        )
        .ok();
    }
    out.push_str("</table>\n");
}

/// Every statistic of one track, as report.md's table.
fn details_table(c: &Comparison, out: &mut String) {
    out.push_str(
        "<table><tr><th>frames</th><th>metric</th><th>count</th><th>median</th>\
        <th>p90</th><th>p95</th><th>max</th><th>RMS</th><th>mean</th></tr>\n",
    );
    let mut sets: Vec<(&str, &MetricSummaries)> = vec![("all", &c.all)];
    if let Some(v) = &c.visible {
        sets.push(("visible", v));
    }
    if let Some(o) = &c.occluded {
        sets.push(("occluded", o));
    }
    if let Some(f) = &c.fast_turn {
        sets.push(("fast turn", f));
    }
    for (set, m) in sets {
        let mut rows: Vec<(String, &Option<Summary>)> = vec![
            ("rotation (deg)".into(), &m.rotation_deg),
            ("translation (mm)".into(), &m.translation_mm),
        ];
        for (axis, v) in ["x", "y", "z"].iter().zip(&m.translation_axis_mm) {
            rows.push((format!("translation {axis}, signed (mm)"), v));
        }
        rows.push(("face points, mean (mm)".into(), &m.point_mean_mm));
        rows.push(("jaw rotation (deg)".into(), &m.jaw_rotation_deg));
        rows.push(("blendshape weights, RMS".into(), &m.weights_rms));
        for (metric, s) in rows {
            let Some(s) = s else { continue };
            writeln!(
                out,
                "<tr><td>{set}</td><td>{}</td><td class=\"num\">{}</td><td class=\"num\">{:.3}</td><td class=\"num\">{:.3}</td><td class=\"num\">{:.3}</td><td class=\"num\">{:.3}</td><td class=\"num\">{:.3}</td><td class=\"num\">{:.3}</td></tr>",
                escape(&metric), s.count, s.median, s.p90, s.p95, s.max, s.rms, s.mean
            )
            .ok();
        }
    }
    out.push_str("</table>\n");
}

/// Which frames of a camera's overlays go on the page: failed frames first, then evenly
/// spaced ones, at most `n`, in frame order.
fn pick_overlays<'a>(
    frames: &'a [(i64, std::path::PathBuf)],
    failed: &BTreeMap<i64, String>,
    n: usize,
) -> Vec<&'a (i64, std::path::PathBuf)> {
    if frames.len() <= n {
        return frames.iter().collect();
    }
    let mut pick: BTreeSet<usize> = (0..frames.len())
        .filter(|&i| failed.contains_key(&frames[i].0))
        .take(n)
        .collect();
    let mut k = 0;
    while pick.len() < n && k < n {
        pick.insert(k * (frames.len() - 1) / (n - 1).max(1));
        k += 1;
    }
    pick.into_iter().map(|i| &frames[i]).collect()
}

fn overlays_section(tracks: &[PageTrack], out: &mut String) -> Result<(), ReportError> {
    let mut used = 0usize;
    let mut left_out = 0usize;
    let mut any = false;
    for t in tracks {
        if t.overlays.is_empty() {
            continue;
        }
        any = true;
        let no_failures = BTreeMap::new();
        let failed = t.records.map_or(&no_failures, |r| &r.failed);
        for cam in t.overlays {
            writeln!(
                out,
                "<h3>{} — {} ({} overlay(s))</h3>\n<div class=\"strip\">",
                escape(t.label),
                escape(&cam.camera),
                cam.frames.len()
            )
            .ok();
            let picked = pick_overlays(&cam.frames, failed, OVERLAYS_PER_CAMERA);
            left_out += cam.frames.len() - picked.len();
            for (frame, path) in picked {
                let (png, w, h) = thumbnail(path, THUMB_WIDTH)?;
                if used + png.len() > OVERLAY_BUDGET {
                    left_out += 1;
                    continue;
                }
                used += png.len();
                let reason = failed
                    .get(frame)
                    .map(|r| format!(" — failed: {}", escape(r)))
                    .unwrap_or_default();
                writeln!(
                    out,
                    "<figure{}><a href=\"#frame-{frame}\">{}</a><figcaption>frame {frame}{reason}</figcaption></figure>",
                    if failed.contains_key(frame) { " class=\"failed\"" } else { "" },
                    html::png_img(&png, w, h, &format!("{} {} frame {frame}", t.label, cam.camera))
                )
                .ok();
            }
            out.push_str("</div>\n");
        }
    }
    if !any {
        out.push_str(
            "<p class=\"note\">No overlays: no track has a run directory with \
            <code>overlays/CAM/NNNN.png</code> next to it.</p>\n",
        );
    } else if left_out > 0 {
        writeln!(
            out,
            "<p class=\"note\">{left_out} overlay(s) not embedded (at most {OVERLAYS_PER_CAMERA} per camera and track, failed frames first, to keep the page small); they are in the run directories.</p>"
        )
        .ok();
    }
    Ok(())
}

fn frame_table(page: &AccuracyPage, out: &mut String) {
    let frames: BTreeSet<i64> = page
        .tracks
        .iter()
        .flat_map(|t| t.comparison.frames.iter().map(|e| e.frame))
        .collect();
    let by_track: Vec<BTreeMap<i64, &FrameError>> = page
        .tracks
        .iter()
        .map(|t| t.comparison.frames.iter().map(|e| (e.frame, e)).collect())
        .collect();
    out.push_str("<table id=\"frames\"><tr><th>frame</th><th>flags</th>");
    for t in page.tracks {
        write!(
            out,
            "<th>{0} rotation (deg)</th><th>{0} translation (mm)</th>",
            escape(t.label)
        )
        .ok();
    }
    out.push_str("</tr>\n");
    for f in frames {
        let mut flags = Vec::new();
        let any =
            |p: fn(&FrameError) -> bool| by_track.iter().any(|m| m.get(&f).is_some_and(|e| p(e)));
        if any(|e| e.occluded) {
            flags.push("occluded".to_string());
        }
        if any(|e| e.fast_turn) {
            flags.push("fast turn".to_string());
        }
        for t in page.tracks {
            if let Some(r) = t.records {
                if let Some(why) = r.failed.get(&f) {
                    flags.push(format!("{} failed: {}", t.label, why));
                }
                if r.infilled.contains(&f) {
                    flags.push(format!("{} infilled", t.label));
                }
            }
        }
        write!(
            out,
            "<tr id=\"frame-{f}\"><td class=\"num\">{f}</td><td>{}</td>",
            escape(&flags.join(", "))
        )
        .ok();
        for m in &by_track {
            match m.get(&f) {
                Some(e) => write!(
                    out,
                    "<td class=\"num\">{:.3}</td><td class=\"num\">{:.3}</td>",
                    e.rotation_deg, e.translation_mm
                ),
                None => write!(out, "<td>-</td><td>-</td>"),
            }
            .ok();
        }
        out.push_str("</tr>\n");
    }
    out.push_str("</table>\n");
}

/// The whole page.
pub fn accuracy_page(page: &AccuracyPage) -> Result<String, ReportError> {
    let r = page.report;
    let bands = page_bands(page.tracks);
    let tracks = compared(page.tracks);
    let mut b = String::new();
    writeln!(b, "<h1>Track errors against {}</h1>", escape(&r.reference)).ok();
    let alignment = serde_json::to_value(r.comparison.alignment)
        .ok()
        .and_then(|v| v.as_str().map(str::to_string))
        .unwrap_or_default();
    writeln!(
        b,
        "<p class=\"note\">Alignment: {}. Face points: {}. Errors are solved minus reference in the reference camera's frame (docs/report.md, \"Metrics\"); statistics over every frame both tracks have.</p>",
        escape(&alignment),
        escape(r.points.as_deref().unwrap_or("none"))
    )
    .ok();
    headline(page, &mut b);

    b.push_str("<h2>Errors per frame</h2>\n");
    let with_points = page
        .tracks
        .iter()
        .any(|t| t.comparison.all.point_mean_mm.is_some());
    let mut head = vec![
        PanelSpec {
            include_zero: true,
            title: "rotation error (geodesic)".into(),
            unit: "degrees".into(),
            series: per_track(page.tracks, |e| Some(e.rotation_deg)),
        },
        PanelSpec {
            include_zero: true,
            title: "translation error |dt|".into(),
            unit: "mm".into(),
            series: per_track(page.tracks, |e| Some(e.translation_mm)),
        },
    ];
    if with_points {
        head.push(PanelSpec {
            include_zero: true,
            title: "face point error (mean over points)".into(),
            unit: "mm".into(),
            series: per_track(page.tracks, |e| e.point_mean_mm),
        });
    }
    let svg = figure_svg(1200, 300 * head.len() as u32, 1, &head, &bands)?;
    b.push_str(&html::figure(
        &svg,
        "The headline errors of every track per frame. Shaded: occluded (grey), fast head turn (amber), failed (red) and infilled (blue) frames.",
    ));
    let axes = ["X", "Y", "Z"];
    let mut fig13: Vec<PanelSpec> = (0..3)
        .map(|k| PanelSpec {
            include_zero: true,
            title: format!("Euler {} error", axes[k]),
            unit: "degrees".into(),
            series: per_track(page.tracks, move |e| Some(e.euler_error_deg[k])),
        })
        .collect();
    fig13.extend((0..3).map(|k| PanelSpec {
        include_zero: true,
        title: format!("translation {} error", axes[k]),
        unit: "mm".into(),
        series: per_track(page.tracks, move |e| Some(e.translation_axis_mm[k])),
    }));
    let svg = figure_svg(1500, 680, 3, &fig13, &bands)?;
    b.push_str(&html::figure(
        &svg,
        "Signed per-frame errors, solved minus reference (the paper's Fig. 13 layout): the Euler angles rx, ry, rz of the .chan (R = Rz Ry Rx) and the translation on the camera's x, y, z axes.",
    ));

    b.push_str("<h2>Jaw and blendshapes</h2>\n");
    let reference_has =
        |f: fn(&super::track::TrackFrame) -> bool| page.reference.frames.values().any(f);
    let (ref_jaw, ref_weights) = (
        reference_has(|f| f.jaw.is_some()),
        reference_has(|f| f.weights.is_some()),
    );
    let expression = [
        (
            "jaw rotation error",
            "degrees",
            per_track(page.tracks, |e| e.jaw_rotation_deg),
        ),
        (
            "jaw translation error",
            "mm",
            per_track(page.tracks, |e| e.jaw_translation_mm),
        ),
        (
            "blendshape weight error (RMS over shapes)",
            "weight",
            per_track(page.tracks, |e| e.weights_rms),
        ),
        (
            "blendshape weight error (max over shapes)",
            "weight",
            per_track(page.tracks, |e| e.weights_max),
        ),
    ];
    let present: Vec<PanelSpec> = expression
        .into_iter()
        .filter(|(_, _, s)| !s.is_empty())
        .map(|(title, unit, series)| PanelSpec {
            include_zero: true,
            title: title.into(),
            unit: unit.into(),
            series,
        })
        .collect();
    if !present.is_empty() {
        let rows = present.len().div_ceil(2) as u32;
        let svg = figure_svg(1500, 300 * rows, 2, &present, &bands)?;
        b.push_str(&html::figure(
            &svg,
            "Jaw (geodesic angle and translation difference in the rig frame) and blendshape weight errors, for the tracks that carry them.",
        ));
    } else {
        let what = match (ref_jaw, ref_weights) {
            (false, false) => "The reference has neither jaw nor blendshape weights.".to_string(),
            _ => "The reference has jaw and/or blendshape weights, but no compared track does (a .chan holds the rigid head only).".to_string(),
        };
        writeln!(b, "<p class=\"note\">{what}</p>").ok();
    }

    b.push_str("<h2>Rigid parameters</h2>\n");
    let svg = figure_svg(
        1500,
        680,
        3,
        &channel_panels(page.reference, &tracks),
        &bands,
    )?;
    b.push_str(&html::figure(
        &svg,
        "The six .chan channels (Figs. 15-17): the reference in black, every track after alignment in its colour; translation in mm, Euler angles in degrees, unwrapped to the reference's turn.",
    ));

    b.push_str("<h2>Overlays</h2>\n");
    overlays_section(page.tracks, &mut b)?;

    b.push_str("<h2>Statistics</h2>\n");
    for t in page.tracks {
        writeln!(
            b,
            "<h3>{}{} — <code>{}</code></h3><p class=\"note\">frames compared {}; only in reference {:?}; only in track {:?}</p>",
            escape(t.label),
            if t.role == Role::Baseline { " (baseline)" } else { "" },
            escape(&t.source.display().to_string()),
            t.comparison.frames.len(),
            t.comparison.only_in_reference,
            t.comparison.only_in_solved
        )
        .ok();
        details_table(t.comparison, &mut b);
    }

    b.push_str("<h2>Frames</h2>\n");
    frame_table(page, &mut b);

    b.push_str("<h2>Inputs</h2>\n");
    b.push_str(&html::inputs_table(&r.inputs));
    writeln!(
        b,
        "<p class=\"note\">Written by facesolve {} <code>facesolve report</code>; the same numbers are in report.json.</p>",
        env!("CARGO_PKG_VERSION")
    )
    .ok();
    Ok(html::document("facesolve report: track errors", &b))
}
