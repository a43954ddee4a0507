//! The one plotting path of the reports (docs/report.md, "Plots"): plotters draws every figure
//! through code generic over its backend, into SVG for the HTML pages and into an RGB buffer
//! for the PNG files (encoded by `image`). Text is measured, and in bitmaps drawn, with the
//! Ubuntu Light font embedded by `epaint_default_fonts` (registered with plotters' ab_glyph
//! backend), so no system fonts are needed; the HTML pages embed the same font for the SVGs.

use std::path::Path;
use std::sync::Once;

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::FontStyle;

use super::ReportError;
use super::compare::{Comparison, FrameError};
use super::track::Track;
use crate::rig::Pose;

/// The family name plots use; the HTML pages define it with an `@font-face` of [`FONT_TTF`].
pub const FONT: &str = "facesolve-plot";
/// The plot font's TrueType bytes.
pub const FONT_TTF: &[u8] = epaint_default_fonts::UBUNTU_LIGHT;

/// Camera-axis colours (x, y, z).
pub const AXIS_COLOURS: [RGBColor; 3] = [
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(31, 119, 180),
];
/// One colour per compared track, in order (matplotlib's tab10 without its grey).
pub const TRACK_COLOURS: [RGBColor; 6] = [
    RGBColor(214, 39, 40),
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];
pub const BASELINE: RGBColor = RGBColor(150, 150, 150);

pub fn track_colour(i: usize) -> RGBColor {
    TRACK_COLOURS[i % TRACK_COLOURS.len()]
}

/// `#rrggbb` of a colour, for HTML next to the plots.
pub fn css_colour(c: RGBColor) -> String {
    format!("#{:02x}{:02x}{:02x}", c.0, c.1, c.2)
}

pub(crate) fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The bytes are a valid TrueType font shipped by the crate.
        if plotters::style::register_font(FONT, FontStyle::Normal, FONT_TTF).is_err() {
            tracing::warn!("the embedded plot font did not load; plot text may be missing");
        }
    });
}

pub type Drawn = Result<(), Box<dyn std::error::Error>>;
pub type Curve = Vec<(f64, f64)>;

/// One line of a panel. NaN values break the line (a frame without that metric).
#[derive(Clone, Debug)]
pub struct Series {
    pub label: String,
    pub colour: RGBColor,
    pub points: Curve,
}

/// Frames shaded across a panel (occluded, fast turn, failed, ...).
#[derive(Clone, Debug)]
pub struct Band {
    pub label: &'static str,
    pub colour: RGBColor,
    pub frames: Vec<i64>,
}

/// The standard bands of a report: occluded grey, fast turn amber, failed red, infilled blue.
pub fn bands(
    occluded: Vec<i64>,
    fast_turn: Vec<i64>,
    failed: Vec<i64>,
    infilled: Vec<i64>,
) -> Vec<Band> {
    [
        ("occluded", RGBColor(215, 215, 215), occluded),
        ("fast turn", RGBColor(253, 224, 160), fast_turn),
        ("failed", RGBColor(250, 190, 190), failed),
        ("infilled", RGBColor(190, 215, 245), infilled),
    ]
    .into_iter()
    .filter(|(_, _, f)| !f.is_empty())
    .map(|(label, colour, frames)| Band {
        label,
        colour,
        frames,
    })
    .collect()
}

/// Runs of consecutive finite points, so a missing value leaves a gap instead of a NaN in the
/// drawing (an SVG path with NaN does not parse).
fn finite_runs(points: &[(f64, f64)]) -> Vec<Curve> {
    let mut runs: Vec<Curve> = Vec::new();
    let mut cur = Vec::new();
    for &(x, y) in points {
        if x.is_finite() && y.is_finite() {
            cur.push((x, y));
        } else if !cur.is_empty() {
            runs.push(std::mem::take(&mut cur));
        }
    }
    if !cur.is_empty() {
        runs.push(cur);
    }
    runs
}

/// Draws labelled series over frames with shaded bands, on any plotters backend. A panel with
/// no finite point draws its title and "no data".
pub fn panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    title: &str,
    y_label: &str,
    series: &[Series],
    bands: &[Band],
    include_zero: bool,
) -> Drawn
where
    DB::ErrorType: 'static,
{
    let finite = series
        .iter()
        .flat_map(|s| s.points.iter())
        .filter(|p| p.0.is_finite() && p.1.is_finite());
    let (mut x0, mut x1, mut y0, mut y1) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for &(x, y) in finite {
        (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
    }
    if !x0.is_finite() {
        let (w, h) = area.dim_in_pixel();
        area.draw_text(
            &format!("{title}: no data"),
            &(FONT, 16).into_font().color(&BLACK),
            (w as i32 / 3, h as i32 / 2),
        )?;
        return Ok(());
    }
    let (x0, x1) = if x1 > x0 {
        (x0, x1)
    } else {
        (x0 - 1.0, x0 + 1.0)
    };
    let (y0, y1) = if include_zero {
        (y0.min(0.0), y1.max(0.0))
    } else {
        (y0, y1)
    };
    // A flat line gets a band of 2 % of its level (at least 0.001) around it, so the tick
    // labels differ.
    let min_span = (0.02 * y0.abs().max(y1.abs())).max(1e-3);
    let (y0, y1) = if y1 - y0 < min_span {
        let mid = 0.5 * (y0 + y1);
        if include_zero && y0 >= 0.0 {
            (0.0, min_span)
        } else {
            (mid - 0.5 * min_span, mid + 0.5 * min_span)
        }
    } else {
        (y0, y1)
    };
    // Headroom for the legend in the upper right.
    let span = y1 - y0;
    let (y0, y1) = (y0 - 0.05 * span, y1 + 0.45 * span);
    let mut chart = ChartBuilder::on(area)
        .caption(title, (FONT, 20))
        .margin(8)
        .x_label_area_size(32)
        .y_label_area_size(64)
        .build_cartesian_2d(x0..x1, y0..y1)?;
    chart
        .configure_mesh()
        .x_desc("frame")
        .x_label_formatter(&|x| format!("{x:.0}"))
        .y_desc(y_label)
        .label_style((FONT, 14))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()?;
    for b in bands {
        let colour = b.colour;
        chart
            .draw_series(b.frames.iter().map(|&f| {
                let f = f as f64;
                Rectangle::new([(f - 0.5, y0), (f + 0.5, y1)], colour.filled())
            }))?
            .label(b.label)
            .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 16, y + 5)], colour.filled()));
    }
    for s in series {
        let colour = s.colour;
        let mut runs = finite_runs(&s.points).into_iter();
        let Some(first) = runs.next() else { continue };
        chart
            .draw_series(LineSeries::new(first, colour.stroke_width(2)))?
            .label(s.label.as_str())
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 16, y)], colour.stroke_width(2)));
        for run in runs {
            chart.draw_series(LineSeries::new(run, colour.stroke_width(2)))?;
        }
    }
    chart
        .configure_series_labels()
        .label_font((FONT, 14))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperRight)
        .draw()?;
    Ok(())
}

/// Lays `panels` out in a grid of `cols` columns on any backend.
pub fn panel_grid<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    cols: usize,
    panels: &[PanelSpec],
    bands: &[Band],
) -> Drawn
where
    DB::ErrorType: 'static,
{
    let rows = panels.len().div_ceil(cols.max(1));
    let areas = root.split_evenly((rows, cols.max(1)));
    for (p, area) in panels.iter().zip(&areas) {
        panel(area, &p.title, &p.unit, &p.series, bands, p.include_zero)?;
    }
    Ok(())
}

/// One panel of a figure.
#[derive(Clone, Debug)]
pub struct PanelSpec {
    /// The y axis reaches 0 (error magnitudes, signed errors), or only spans the data.
    pub include_zero: bool,
    pub title: String,
    pub unit: String,
    pub series: Vec<Series>,
}

/// Draws a `w` x `h` SVG document in memory.
pub fn svg(
    w: u32,
    h: u32,
    draw: impl FnOnce(&DrawingArea<SVGBackend, Shift>) -> Drawn,
) -> Result<String, String> {
    register_font();
    let mut out = String::new();
    {
        let root = SVGBackend::with_string(&mut out, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        draw(&root).map_err(|e| format!("plot: {e}"))?;
        root.present().map_err(|e| e.to_string())?;
    }
    Ok(out)
}

/// Draws a `w` x `h` RGB bitmap in memory, on white.
pub fn bitmap(
    w: u32,
    h: u32,
    draw: impl FnOnce(&DrawingArea<BitMapBackend, Shift>) -> Drawn,
) -> Result<image::RgbImage, String> {
    register_font();
    let mut buf = vec![255u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        draw(&root).map_err(|e| format!("plot: {e}"))?;
        root.present().map_err(|e| e.to_string())?;
    }
    image::RgbImage::from_raw(w, h, buf).ok_or_else(|| "plot buffer size".to_string())
}

/// PNG bytes of an image.
pub fn png_bytes(img: &image::RgbImage) -> Result<Vec<u8>, String> {
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Png)
        .map_err(|e| e.to_string())?;
    Ok(out.into_inner())
}

fn write_png(
    path: &Path,
    w: u32,
    h: u32,
    panels: &[PanelSpec],
    cols: usize,
    bands: &[Band],
) -> Result<(), ReportError> {
    let fail = |message: String| ReportError::Write {
        path: path.to_path_buf(),
        message,
    };
    let img = bitmap(w, h, |root| panel_grid(root, cols, panels, bands)).map_err(fail)?;
    let bytes = png_bytes(&img).map_err(fail)?;
    super::html::write_atomic(path, &bytes)
}

/// A compared track as the figures see it: its label, colour and comparison.
#[derive(Clone, Copy)]
pub struct Compared<'a> {
    pub label: &'a str,
    pub colour: RGBColor,
    pub comparison: &'a Comparison,
}

/// The frames of `c` with one value each (NaN where the metric is absent).
pub fn column(c: &Comparison, f: impl Fn(&FrameError) -> Option<f64>) -> Curve {
    c.frames
        .iter()
        .map(|e| (e.frame as f64, f(e).unwrap_or(f64::NAN)))
        .collect()
}

fn frames_where(c: &Comparison, f: impl Fn(&FrameError) -> bool) -> Vec<i64> {
    c.frames.iter().filter(|e| f(e)).map(|e| e.frame).collect()
}

/// `errors.png`: rotation, translation and (with points) face-point error of the first track
/// against frame, with their camera-axis components; the other tracks' headline errors in
/// their colours (a baseline in grey). Occluded frames are shaded.
pub fn write_error_plot(path: &Path, tracks: &[Compared]) -> Result<(), ReportError> {
    let Some(first) = tracks.first() else {
        return Ok(());
    };
    let c = first.comparison;
    let bands = bands(
        frames_where(c, |e| e.occluded),
        Vec::new(),
        Vec::new(),
        Vec::new(),
    );
    let axes = ["x", "y", "z"];
    let with_points = c.frames.iter().any(|e| e.point_mean_mm.is_some());
    let mut rotation = vec![Series {
        label: "angle".into(),
        colour: BLACK,
        points: column(c, |e| Some(e.rotation_deg)),
    }];
    let mut translation = vec![Series {
        label: "|dt|".into(),
        colour: BLACK,
        points: column(c, |e| Some(e.translation_mm)),
    }];
    for k in 0..3 {
        rotation.push(Series {
            label: axes[k].into(),
            colour: AXIS_COLOURS[k],
            points: column(c, |e| Some(e.rotation_axis_deg[k])),
        });
        translation.push(Series {
            label: axes[k].into(),
            colour: AXIS_COLOURS[k],
            points: column(c, |e| Some(e.translation_axis_mm[k])),
        });
    }
    let mut point = vec![
        Series {
            label: "mean".into(),
            colour: BLACK,
            points: column(c, |e| e.point_mean_mm),
        },
        Series {
            label: "max".into(),
            colour: AXIS_COLOURS[0],
            points: column(c, |e| e.point_max_mm),
        },
    ];
    for t in &tracks[1..] {
        let b = t.comparison;
        rotation.push(Series {
            label: format!("{} angle", t.label),
            colour: t.colour,
            points: column(b, |e| Some(e.rotation_deg)),
        });
        translation.push(Series {
            label: format!("{} |dt|", t.label),
            colour: t.colour,
            points: column(b, |e| Some(e.translation_mm)),
        });
        if b.frames.iter().any(|e| e.point_mean_mm.is_some()) {
            point.push(Series {
                label: format!("{} mean", t.label),
                colour: t.colour,
                points: column(b, |e| e.point_mean_mm),
            });
        }
    }
    let mut panels = vec![
        PanelSpec {
            include_zero: true,
            title: "rotation error (camera axes)".into(),
            unit: "degrees".into(),
            series: rotation,
        },
        PanelSpec {
            include_zero: true,
            title: "translation error (camera axes)".into(),
            unit: "mm".into(),
            series: translation,
        },
    ];
    if with_points {
        panels.push(PanelSpec {
            include_zero: true,
            title: "face point error".into(),
            unit: "mm".into(),
            series: point,
        });
    }
    write_png(path, 1200, 340 * panels.len() as u32, &panels, 1, &bands)
}

/// Adds whole turns to `a` (degrees) to bring it nearest `b`, so Euler curves do not jump.
pub fn unwrap_near(a: f64, b: f64) -> f64 {
    a - 360.0 * ((a - b) / 360.0).round()
}

/// Channel `k` of a pose as a `.chan` shows it: tx ty tz in mm, rx ry rz in degrees.
pub fn channel(p: &Pose, k: usize) -> f64 {
    if k < 3 {
        p.translation[k] * 1e3
    } else {
        p.rotation.as_array()[k - 3].to_degrees()
    }
}

pub const CHANNELS: [&str; 6] = ["tx", "ty", "tz", "rx", "ry", "rz"];

/// A compared track's channel `k` after alignment, Euler angles unwrapped to the reference's
/// turn.
pub fn aligned_channel(c: &Comparison, reference: &Track, k: usize) -> Curve {
    (c.aligned_solved.iter())
        .map(|(f, p)| {
            let v = channel(p, k);
            let rv = reference.frames.get(f).map(|t| channel(&t.pose, k));
            let v = match rv {
                Some(rv) if k >= 3 => unwrap_near(v, rv),
                _ => v,
            };
            (*f as f64, v)
        })
        .collect()
}

/// The six channel panels: the reference in black and every track after alignment.
pub fn channel_panels(reference: &Track, tracks: &[Compared]) -> Vec<PanelSpec> {
    (0..6)
        .map(|k| {
            let mut series = vec![Series {
                label: "reference".into(),
                colour: BLACK,
                points: (reference.frames.iter())
                    .map(|(f, t)| (*f as f64, channel(&t.pose, k)))
                    .collect(),
            }];
            for t in tracks {
                series.push(Series {
                    label: t.label.to_string(),
                    colour: t.colour,
                    points: aligned_channel(t.comparison, reference, k),
                });
            }
            PanelSpec {
                include_zero: false,
                title: CHANNELS[k].into(),
                unit: if k < 3 { "mm" } else { "degrees" }.into(),
                series,
            }
        })
        .collect()
}

/// `curves.png`: the six `.chan` channels of the reference and of every (aligned) track.
pub fn write_curve_plot(
    path: &Path,
    reference: &Track,
    tracks: &[Compared],
) -> Result<(), ReportError> {
    let Some(first) = tracks.first() else {
        return Ok(());
    };
    let c = first.comparison;
    let bands = bands(
        frames_where(c, |e| e.occluded),
        Vec::new(),
        Vec::new(),
        Vec::new(),
    );
    write_png(
        path,
        1500,
        760,
        &channel_panels(reference, tracks),
        3,
        &bands,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unwrap_keeps_curves_continuous() {
        assert_eq!(unwrap_near(-179.0, 179.0), 181.0);
        assert_eq!(unwrap_near(10.0, 5.0), 10.0);
        assert_eq!(unwrap_near(350.0, -5.0), -10.0);
    }

    #[test]
    fn nan_splits_a_line_into_finite_runs() {
        let runs = finite_runs(&[
            (0.0, 1.0),
            (1.0, f64::NAN),
            (2.0, 2.0),
            (3.0, 3.0),
            (4.0, f64::INFINITY),
        ]);
        assert_eq!(runs, vec![vec![(0.0, 1.0)], vec![(2.0, 2.0), (3.0, 3.0)]]);
        assert!(finite_runs(&[(0.0, f64::NAN)]).is_empty());
    }

    #[test]
    fn svg_panel_has_lines_bands_and_no_nan() {
        let series = [Series {
            label: "a".into(),
            colour: TRACK_COLOURS[0],
            points: vec![(1.0, 0.5), (2.0, f64::NAN), (3.0, 1.5), (4.0, 1.0)],
        }];
        let b = bands(vec![2], vec![3], Vec::new(), Vec::new());
        let text = svg(600, 300, |root| panel(root, "t", "mm", &series, &b, true)).unwrap();
        assert!(text.starts_with("<svg"), "{}", &text[..80]);
        assert!(text.contains("<polyline"), "a line is drawn");
        assert!(text.contains("font-family=\"facesolve-plot\""));
        assert!(!text.contains("NaN"));
        // The two band colours are filled rectangles.
        assert!(
            text.contains("#D7D7D7") || text.contains("#d7d7d7"),
            "occluded band"
        );
        assert!(
            text.contains("#FDE0A0") || text.contains("#fde0a0"),
            "fast-turn band"
        );
        // No data at all: the panel says so instead of failing.
        let empty = [Series {
            label: "e".into(),
            colour: BLACK,
            points: vec![(1.0, f64::NAN)],
        }];
        let text = svg(300, 200, |root| {
            panel(root, "jaw", "deg", &empty, &[], true)
        })
        .unwrap();
        assert!(text.contains("jaw: no data"));
        // A flat line still gets distinct tick labels.
        let flat = [Series {
            label: "w".into(),
            colour: BLACK,
            points: (0..5).map(|f| (f as f64, 0.02)).collect(),
        }];
        for zero in [true, false] {
            let text = svg(600, 300, |root| panel(root, "w", "", &flat, &[], zero)).unwrap();
            // The y axis' labels are the right-aligned numbers.
            let labels: std::collections::BTreeSet<&str> = text
                .split("</text>")
                .filter_map(|t| t.rsplit_once("<text ").map(|(_, t)| t))
                .filter(|t| t.contains("text-anchor=\"end\""))
                .filter_map(|t| t.rsplit('>').next())
                .map(str::trim)
                .filter(|t| t.parse::<f64>().is_ok())
                .collect();
            assert!(labels.len() >= 4, "zero {zero}: {labels:?}");
        }
    }
}
