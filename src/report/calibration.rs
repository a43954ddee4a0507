//! The calibration validation report (`facesolve calib report`, docs/report.md, "Calibration
//! report"): each camera's summary, field of view and distortion heat map, every pair's stereo
//! checks (baseline, rectification, epipolar consistency), and the projection difference
//! against a reference calibration, as `report.json` and one self-contained `report.html`.
//! The checks are `facesolve_cameras::validate`'s; this module only gathers and presents them.
//!
//! Over 700 lines because its unit tests live here; the module is about 650 lines.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use facesolve_calib::{CameraModel, LensModel};
use facesolve_cameras::validate::{
    self, DiffOptions, correspondences, epipolar_distances, rms_max,
};
use serde::Serialize;

use super::ReportError;
use super::heatmap;
use super::html::{self, InputFile, escape, num_cell};

/// A camera of the report, named (the shoot's name, else the file's stem).
#[derive(Clone, Debug)]
pub struct NamedCamera {
    pub name: String,
    pub path: PathBuf,
    pub model: CameraModel,
}

#[derive(Clone, Copy, Debug)]
pub struct CalibOptions {
    /// Pixel tolerance of every check (rectification, epipolar, difference RMS).
    pub tolerance_px: f64,
    /// 3-D test points per stereo pair and their depth range in the pair's first camera.
    pub points: usize,
    pub depth_m: (f64, f64),
}

impl Default for CalibOptions {
    fn default() -> Self {
        Self {
            tolerance_px: 0.5,
            points: 2000,
            depth_m: (0.4, 3.0),
        }
    }
}

/// The inputs: the cameras under test, optionally their reference calibration (matched
/// camera by camera), and the files to list with their hashes.
pub struct CalibInputs {
    /// What was given (a shoot manifest or the camera files), for the title.
    pub source: String,
    pub cameras: Vec<NamedCamera>,
    /// `against[i]` is the reference calibration of `cameras[i]`.
    pub against: Option<Vec<NamedCamera>>,
    pub inputs: Vec<InputFile>,
}

#[derive(Clone, Debug, Serialize)]
pub struct FovDeg {
    pub horizontal: Option<f64>,
    pub vertical: Option<f64>,
    pub diagonal: Option<f64>,
}

#[derive(Clone, Debug, Serialize)]
pub struct CameraSummary {
    pub name: String,
    pub path: String,
    pub lens: String,
    pub imager: [u32; 2],
    pub focal_px: [f64; 2],
    pub principal_px: [f64; 2],
    /// Distortion parameters by name (OpenCV's k1, k2, ... or `control[i]`).
    pub distortion: Vec<(String, f64)>,
    /// Reference frame to camera: mrcal's rt (Rodrigues vector, then translation in metres).
    pub rt_cam_ref: [f64; 6],
    /// The camera's centre in the reference frame (metres).
    pub centre_ref_m: [f64; 3],
    pub rotation_from_ref_deg: f64,
    pub fov_deg: FovDeg,
    /// How far the lens moves pixels from a pinhole with the same fx fy cx cy.
    pub distortion_max_px: f64,
    pub distortion_rms_px: f64,
    pub pass: bool,
    pub problems: Vec<String>,
}

#[derive(Clone, Debug, Serialize)]
pub struct EpipolarCheck {
    pub points: usize,
    pub rms_px: f64,
    pub max_px: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct PairCheck {
    pub a: String,
    pub b: String,
    /// The stereo check's failure (e.g. no point both cameras see); the numbers are then absent.
    pub error: Option<String>,
    pub baseline_m: Option<f64>,
    pub rotation_deg: Option<f64>,
    pub convergence_deg: Option<f64>,
    pub camera_b_centre_m: Option<[f64; 3]>,
    pub rectified_focal_px: Option<f64>,
    pub disparity_at_1m_px: Option<f64>,
    pub points: usize,
    pub vertical_rms_px: Option<f64>,
    pub vertical_max_px: Option<f64>,
    /// This pair's own correspondences: does each lens model invert what it projects.
    pub epipolar: Option<EpipolarCheck>,
    /// The reference pair's correspondences judged by this pair's epipolar geometry.
    pub epipolar_against: Option<EpipolarCheck>,
    pub pass: bool,
}

#[derive(Clone, Debug, Serialize)]
pub struct AgainstCheck {
    pub camera: String,
    pub reference: String,
    pub rms_px: f64,
    pub max_px: f64,
    /// Grid points where both calibrations project.
    pub grid_points: usize,
    pub fit_points: usize,
    pub focus_radius_px: f64,
    /// The rotation (degrees) and translation (m) fitted between the two calibrations' frames.
    pub implied_rotation_deg: f64,
    pub implied_translation_m: [f64; 3],
    pub pass: bool,
}

#[derive(Clone, Debug, Serialize)]
pub struct CalibVerdict {
    pub usable: bool,
    pub failures: Vec<String>,
    pub line: String,
}

/// `report.json` of a calibration report.
#[derive(Clone, Debug, Serialize)]
pub struct CalibReport {
    pub kind: &'static str,
    pub source: String,
    pub tolerance_px: f64,
    pub stereo_points: usize,
    pub stereo_depth_m: [f64; 2],
    pub cameras: Vec<CameraSummary>,
    pub pairs: Vec<PairCheck>,
    pub against: Vec<AgainstCheck>,
    pub inputs: Vec<InputFile>,
    pub verdict: CalibVerdict,
}

/// Names of a lens model's distortion parameters (intrinsics after fx fy cx cy).
pub fn distortion_names(lens: &LensModel) -> Vec<String> {
    const OPENCV: [&str; 12] = [
        "k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6", "s1", "s2", "s3", "s4",
    ];
    let n = lens.num_intrinsics() - 4;
    match lens {
        LensModel::OpenCv4 | LensModel::OpenCv5 | LensModel::OpenCv8 | LensModel::OpenCv12 => {
            OPENCV[..n].iter().map(|s| s.to_string()).collect()
        }
        _ => (0..n).map(|i| format!("control[{i}]")).collect(),
    }
}

/// A rotation's angle in degrees, through the quaternion: `Rotation3::angle`'s acos of the
/// trace gives NaN when rounding puts the trace of a near-identity above 3.
fn angle_deg(r: &nalgebra::Rotation3<f64>) -> f64 {
    nalgebra::UnitQuaternion::from_rotation_matrix(r)
        .angle()
        .to_degrees()
}

/// Heat-map grid width (columns) for the page: fine enough for smooth maps, quick to compute.
const GRID: usize = 120;
/// Width of a heat map's image on the page.
const HEAT_WIDTH: u32 = 480;

fn summary(c: &NamedCamera) -> CameraSummary {
    let m = &c.model;
    let fov = validate::field_of_view(m);
    let dist = validate::distortion_magnitude(m, GRID);
    let centre = m.rt_cam_ref.inverse().translation;
    let mut problems = Vec::new();
    if fov.horizontal_deg.is_none() || fov.vertical_deg.is_none() || fov.diagonal_deg.is_none() {
        problems.push(format!(
            "{}: an edge pixel does not unproject (the lens model is not invertible there)",
            c.name
        ));
    }
    let (fx, fy) = m.focal_lengths();
    let (cx, cy) = m.principal_point();
    CameraSummary {
        name: c.name.clone(),
        path: c.path.display().to_string(),
        lens: m.lens.name(),
        imager: [m.imager_size.0, m.imager_size.1],
        focal_px: [fx, fy],
        principal_px: [cx, cy],
        distortion: distortion_names(&m.lens)
            .into_iter()
            .zip(m.intrinsics[4..].iter().copied())
            .collect(),
        rt_cam_ref: m.rt_cam_ref.to_rt(),
        centre_ref_m: [centre.x, centre.y, centre.z],
        rotation_from_ref_deg: angle_deg(&m.rt_cam_ref.rotation),
        fov_deg: FovDeg {
            horizontal: fov.horizontal_deg,
            vertical: fov.vertical_deg,
            diagonal: fov.diagonal_deg,
        },
        distortion_max_px: dist.max(),
        distortion_rms_px: dist.rms(),
        pass: problems.is_empty(),
        problems,
    }
}

fn epipolar(
    cam0: &CameraModel,
    cam1: &CameraModel,
    pairs: &[(nalgebra::Vector2<f64>, nalgebra::Vector2<f64>)],
) -> Option<EpipolarCheck> {
    if pairs.is_empty() {
        return None;
    }
    let (rms, max) = rms_max(&epipolar_distances(cam0, cam1, pairs));
    Some(EpipolarCheck {
        points: pairs.len(),
        rms_px: rms,
        max_px: max,
    })
}

fn pair(
    a: &NamedCamera,
    b: &NamedCamera,
    reference: Option<(&NamedCamera, &NamedCamera)>,
    o: &CalibOptions,
) -> PairCheck {
    let tol = o.tolerance_px;
    let mut p = PairCheck {
        a: a.name.clone(),
        b: b.name.clone(),
        error: None,
        baseline_m: None,
        rotation_deg: None,
        convergence_deg: None,
        camera_b_centre_m: None,
        rectified_focal_px: None,
        disparity_at_1m_px: None,
        points: 0,
        vertical_rms_px: None,
        vertical_max_px: None,
        epipolar: None,
        epipolar_against: None,
        pass: false,
    };
    match validate::stereo_check(&a.model, &b.model, o.points, o.depth_m) {
        Ok(s) => {
            let c = s.camera1_center;
            p.baseline_m = Some(s.baseline_m);
            p.rotation_deg = Some(s.rotation_deg);
            p.convergence_deg = Some(s.convergence_deg);
            p.camera_b_centre_m = Some([c.x, c.y, c.z]);
            p.rectified_focal_px = Some(s.rectified_focal_px);
            p.disparity_at_1m_px = Some(s.rectified_focal_px * s.baseline_m);
            p.points = s.points;
            p.vertical_rms_px = Some(s.vertical_rms_px);
            p.vertical_max_px = Some(s.vertical_max_px);
            p.epipolar = Some(EpipolarCheck {
                points: s.points,
                rms_px: s.epipolar_rms_px,
                max_px: s.epipolar_max_px,
            });
        }
        Err(e) => p.error = Some(format!("{} / {}: {e}", a.name, b.name)),
    }
    if let Some((ra, rb)) = reference {
        let pairs = correspondences(&ra.model, &rb.model, o.points, o.depth_m);
        p.epipolar_against = epipolar(&a.model, &b.model, &pairs);
    }
    p.pass = p.error.is_none()
        && p.vertical_max_px.is_some_and(|v| v <= tol)
        && p.epipolar.as_ref().is_some_and(|e| e.max_px <= tol)
        && p.epipolar_against.as_ref().is_none_or(|e| e.rms_px <= tol);
    p
}

fn against(
    cam: &NamedCamera,
    reference: &NamedCamera,
    tol: f64,
) -> Result<(AgainstCheck, validate::ProjectionDiff), ReportError> {
    let d = validate::projection_diff(&reference.model, &cam.model, &DiffOptions::default())
        .map_err(|e| {
            ReportError::Check(format!(
                "{} against {}: {e}",
                cam.path.display(),
                reference.path.display()
            ))
        })?;
    let g = &d.difflen;
    let rms = g.rms();
    let t = d.implied.translation;
    Ok((
        AgainstCheck {
            camera: cam.name.clone(),
            reference: reference.path.display().to_string(),
            rms_px: rms,
            max_px: g.max(),
            grid_points: g.count_finite(),
            fit_points: d.fit_points,
            focus_radius_px: d.focus_radius,
            implied_rotation_deg: angle_deg(&d.implied.rotation),
            implied_translation_m: [t.x, t.y, t.z],
            pass: rms <= tol,
        },
        d,
    ))
}

/// Runs every check and builds `(report.json's content, report.html's text)`. Nothing is
/// written; the caller writes both once both exist.
pub fn calibration_report(
    inputs: &CalibInputs,
    o: &CalibOptions,
) -> Result<(CalibReport, String), ReportError> {
    if inputs.cameras.is_empty() {
        return Err(ReportError::Check("no cameras to report on".into()));
    }
    let tol = o.tolerance_px;
    let cameras: Vec<CameraSummary> = inputs.cameras.iter().map(summary).collect();
    let mut pairs = Vec::new();
    for i in 0..inputs.cameras.len() {
        for j in i + 1..inputs.cameras.len() {
            let reference = inputs.against.as_ref().map(|r| (&r[i], &r[j]));
            pairs.push(pair(&inputs.cameras[i], &inputs.cameras[j], reference, o));
        }
    }
    let mut diffs = Vec::new();
    if let Some(refs) = &inputs.against {
        for (c, r) in inputs.cameras.iter().zip(refs) {
            diffs.push(against(c, r, tol)?);
        }
    }
    let mut failures: Vec<String> = cameras.iter().flat_map(|c| c.problems.clone()).collect();
    for p in &pairs {
        if let Some(e) = &p.error {
            failures.push(e.clone());
        } else if !p.pass {
            let mut why = Vec::new();
            if let Some(v) = p.vertical_max_px.filter(|v| *v > tol) {
                why.push(format!("rectified vertical disparity up to {v:.3} px"));
            }
            if let Some(e) = p.epipolar.as_ref().filter(|e| e.max_px > tol) {
                why.push(format!("epipolar distance up to {:.3} px", e.max_px));
            }
            if let Some(e) = p.epipolar_against.as_ref().filter(|e| e.rms_px > tol) {
                why.push(format!(
                    "the reference pair's correspondences miss this pair's epipolar curves by {:.3} px RMS",
                    e.rms_px
                ));
            }
            failures.push(format!("{} / {}: {}", p.a, p.b, why.join("; ")));
        }
    }
    for (a, _) in &diffs {
        if !a.pass {
            failures.push(format!(
                "{}: projection differs from the reference calibration by {:.3} px RMS",
                a.camera, a.rms_px
            ));
        }
    }
    let usable = failures.is_empty();
    let line = if usable {
        format!(
            "usable: {} camera(s), {} pair(s){}, every check within {tol} px",
            cameras.len(),
            pairs.len(),
            if diffs.is_empty() {
                String::new()
            } else {
                format!(", {} difference(s) against the reference", diffs.len())
            }
        )
    } else {
        format!(
            "NOT usable: {} check(s) outside {tol} px or failed",
            failures.len()
        )
    };
    let report = CalibReport {
        kind: "calibration",
        source: inputs.source.clone(),
        tolerance_px: tol,
        stereo_points: o.points,
        stereo_depth_m: [o.depth_m.0, o.depth_m.1],
        cameras,
        pairs,
        against: diffs.iter().map(|(a, _)| a.clone()).collect(),
        inputs: inputs.inputs.clone(),
        verdict: CalibVerdict {
            usable,
            failures,
            line,
        },
    };
    let page = page(inputs, &report, &diffs)?;
    Ok((report, page))
}

fn heat_figure(
    grid: &validate::ImagerGrid,
    title: &str,
    caption: &str,
) -> Result<String, ReportError> {
    let (svg, _) =
        heatmap::svg(grid, None, title, HEAT_WIDTH).map_err(|message| ReportError::Write {
            path: "report.html".into(),
            message,
        })?;
    Ok(html::figure(&svg, caption))
}

fn page(
    inputs: &CalibInputs,
    r: &CalibReport,
    diffs: &[(AgainstCheck, validate::ProjectionDiff)],
) -> Result<String, ReportError> {
    let mut b = String::new();
    writeln!(b, "<h1>Calibration report: {}</h1>", escape(&r.source)).ok();
    writeln!(
        b,
        "<div class=\"verdict {}\" id=\"verdict\">{}</div>",
        if r.verdict.usable { "pass" } else { "fail" },
        escape(&r.verdict.line)
    )
    .ok();
    if !r.verdict.failures.is_empty() {
        b.push_str("<ul id=\"failures\">");
        for f in &r.verdict.failures {
            writeln!(b, "<li>{}</li>", escape(f)).ok();
        }
        b.push_str("</ul>\n");
    }

    b.push_str("<h2>Cameras</h2>\n<table id=\"cameras\"><tr><th>camera</th><th>lens</th><th>imager (px)</th>\
        <th>fx (px)</th><th>fy (px)</th><th>cx (px)</th><th>cy (px)</th>\
        <th>horizontal FOV (deg)</th><th>vertical FOV (deg)</th><th>diagonal FOV (deg)</th>\
        <th>distortion max (px)</th><th>distortion RMS (px)</th></tr>\n");
    for c in &r.cameras {
        let k = |m: &str| format!("camera:{}:{m}", c.name);
        write!(
            b,
            "<tr><td>{}</td><td>{}</td><td>{} x {}</td>",
            escape(&c.name),
            escape(&c.lens),
            c.imager[0],
            c.imager[1]
        )
        .ok();
        b.push_str(&num_cell(&k("fx"), Some(c.focal_px[0]), 3));
        b.push_str(&num_cell(&k("fy"), Some(c.focal_px[1]), 3));
        b.push_str(&num_cell(&k("cx"), Some(c.principal_px[0]), 3));
        b.push_str(&num_cell(&k("cy"), Some(c.principal_px[1]), 3));
        b.push_str(&num_cell(&k("fov_horizontal"), c.fov_deg.horizontal, 3));
        b.push_str(&num_cell(&k("fov_vertical"), c.fov_deg.vertical, 3));
        b.push_str(&num_cell(&k("fov_diagonal"), c.fov_deg.diagonal, 3));
        b.push_str(&num_cell(
            &k("distortion_max_px"),
            Some(c.distortion_max_px),
            3,
        ));
        b.push_str(&num_cell(
            &k("distortion_rms_px"),
            Some(c.distortion_rms_px),
            3,
        ));
        b.push_str("</tr>\n");
    }
    b.push_str("</table>\n");
    for (c, s) in inputs.cameras.iter().zip(&r.cameras) {
        writeln!(
            b,
            "<h3>{} — <code>{}</code></h3>",
            escape(&s.name),
            escape(&s.path)
        )
        .ok();
        let dist: Vec<String> = s
            .distortion
            .iter()
            .take(12)
            .map(|(n, v)| format!("{n} {v:+.6e}"))
            .collect();
        let more = s.distortion.len().saturating_sub(12);
        let rt = s.rt_cam_ref;
        writeln!(
            b,
            "<p class=\"note\">{}{}. rt_cam_ref r [{:+.6}, {:+.6}, {:+.6}] t [{:+.6}, {:+.6}, {:+.6}] m; centre in the reference frame [{:+.4}, {:+.4}, {:+.4}] m, rotated {:.4} deg from it.</p>",
            escape(&dist.join(", ")),
            if more > 0 { format!(" and {more} more") } else { String::new() },
            rt[0], rt[1], rt[2], rt[3], rt[4], rt[5],
            s.centre_ref_m[0], s.centre_ref_m[1], s.centre_ref_m[2],
            s.rotation_from_ref_deg
        )
        .ok();
        let grid = validate::distortion_magnitude(&c.model, GRID);
        b.push_str(&heat_figure(
            &grid,
            &format!("{}: distortion magnitude", s.name),
            &format!(
                "How far the lens moves each pixel from where a pinhole with the same fx fy cx cy puts it: max {:.3} px, RMS {:.3} px. Dark grey: rays beyond a pinhole's field.",
                s.distortion_max_px, s.distortion_rms_px
            ),
        )?);
    }

    b.push_str("<h2>Stereo pairs</h2>\n");
    if r.pairs.is_empty() {
        b.push_str("<p class=\"note\">One camera: no stereo pair.</p>\n");
    } else {
        writeln!(
            b,
            "<p class=\"note\">{} test points per pair at {}-{} m in the first camera, seen by both; rectified with OpenCV's stereoRectify. Epipolar: the angle of each second-camera ray from the epipolar plane of its first-camera ray, times the focal length.</p>",
            r.stereo_points, r.stereo_depth_m[0], r.stereo_depth_m[1]
        )
        .ok();
        b.push_str("<table id=\"pairs\"><tr><th>pair</th><th>baseline (m)</th><th>rotation (deg)</th>\
            <th>convergence (deg)</th><th>disparity at 1 m (px)</th><th>points</th>\
            <th>vertical disparity RMS (px)</th><th>vertical disparity max (px)</th>\
            <th>epipolar RMS (px)</th><th>epipolar max (px)</th><th>epipolar vs reference RMS (px)</th><th>check</th></tr>\n");
        for p in &r.pairs {
            let k = |m: &str| format!("pair:{}:{}:{m}", p.a, p.b);
            write!(b, "<tr><td>{} / {}</td>", escape(&p.a), escape(&p.b)).ok();
            b.push_str(&num_cell(&k("baseline_m"), p.baseline_m, 4));
            b.push_str(&num_cell(&k("rotation_deg"), p.rotation_deg, 3));
            b.push_str(&num_cell(&k("convergence_deg"), p.convergence_deg, 3));
            b.push_str(&num_cell(&k("disparity_at_1m_px"), p.disparity_at_1m_px, 2));
            write!(b, "<td class=\"num\">{}</td>", p.points).ok();
            b.push_str(&num_cell(&k("vertical_rms_px"), p.vertical_rms_px, 4));
            b.push_str(&num_cell(&k("vertical_max_px"), p.vertical_max_px, 4));
            b.push_str(&num_cell(
                &k("epipolar_rms_px"),
                p.epipolar.as_ref().map(|e| e.rms_px),
                4,
            ));
            b.push_str(&num_cell(
                &k("epipolar_max_px"),
                p.epipolar.as_ref().map(|e| e.max_px),
                4,
            ));
            b.push_str(&num_cell(
                &k("epipolar_against_rms_px"),
                p.epipolar_against.as_ref().map(|e| e.rms_px),
                4,
            ));
            writeln!(
                b,
                "<td>{}</td></tr>",
                match &p.error {
                    Some(e) => escape(e),
                    None if p.pass => "pass".into(),
                    None => "outside tolerance".into(),
                }
            )
            .ok();
        }
        b.push_str("</table>\n");
    }

    b.push_str("<h2>Against the reference calibration</h2>\n");
    if diffs.is_empty() {
        b.push_str(
            "<p class=\"note\">No reference calibration given (<code>--against</code>).</p>\n",
        );
    } else {
        b.push_str("<table id=\"against\"><tr><th>camera</th><th>reference</th><th>difference RMS (px)</th>\
            <th>difference max (px)</th><th>fit points</th><th>implied rotation (deg)</th><th>check</th></tr>\n");
        for (a, _) in diffs {
            let k = |m: &str| format!("against:{}:{m}", a.camera);
            write!(
                b,
                "<tr><td>{}</td><td><code>{}</code></td>",
                escape(&a.camera),
                escape(&a.reference)
            )
            .ok();
            b.push_str(&num_cell(&k("rms_px"), Some(a.rms_px), 4));
            b.push_str(&num_cell(&k("max_px"), Some(a.max_px), 4));
            write!(b, "<td class=\"num\">{}</td>", a.fit_points).ok();
            b.push_str(&num_cell(
                &k("implied_rotation_deg"),
                Some(a.implied_rotation_deg),
                5,
            ));
            writeln!(
                b,
                "<td>{}</td></tr>",
                if a.pass { "pass" } else { "outside tolerance" }
            )
            .ok();
        }
        b.push_str("</table>\n");
        for (a, d) in diffs {
            b.push_str(&heat_figure(
                &d.difflen,
                &format!("{}: difference from the reference", a.camera),
                &format!(
                    "|q_reference - q| over the imager after fitting the rotation the intrinsics imply on {} grid points within {:.0} px of the centre (as mrcal's projection_diff): RMS {:.3} px, max {:.3} px.",
                    a.fit_points, a.focus_radius_px, a.rms_px, a.max_px
                ),
            )?);
        }
    }

    b.push_str("<h2>Inputs</h2>\n");
    b.push_str(&html::inputs_table(&r.inputs));
    writeln!(
        b,
        "<p class=\"note\">Written by facesolve {} <code>facesolve calib report</code>; the same numbers are in report.json. Per-camera details: <code>facesolve calib show|diff|stereo</code>.</p>",
        env!("CARGO_PKG_VERSION")
    )
    .ok();
    Ok(html::document(
        &format!("facesolve calibration report: {}", r.source),
        &b,
    ))
}

/// Formats an optional value for text output (the CLI's summary lines).
pub fn text(v: Option<f64>, decimals: usize) -> String {
    v.map_or("n/a".into(), |v| format!("{v:.decimals$}"))
}

/// Writes `report.json` and `report.html` into `dir` (created), each to a temporary file
/// first, so a failure never leaves a half-written page.
pub fn write(dir: &Path, report: &CalibReport, page: &str) -> Result<(), ReportError> {
    std::fs::create_dir_all(dir).map_err(|e| ReportError::Write {
        path: dir.to_path_buf(),
        message: format!("cannot create the output directory: {e}"),
    })?;
    let json = dir.join("report.json");
    let text = serde_json::to_string_pretty(report).map_err(|e| ReportError::Write {
        path: json.clone(),
        message: e.to_string(),
    })?;
    html::write_atomic(&json, (text + "\n").as_bytes())?;
    html::write_atomic(&dir.join("report.html"), page.as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;
    use facesolve_calib::RigidTransform;
    use nalgebra::{Rotation3, Vector3};

    fn cam(name: &str, rt: RigidTransform, k1: f64) -> NamedCamera {
        let mut intr = vec![800.0, 800.0, 359.5, 269.5];
        intr.extend([k1, 0.0, 0.0, 0.0, 0.0]);
        NamedCamera {
            name: name.into(),
            path: PathBuf::from(format!("{name}.cameramodel")),
            model: CameraModel::new(LensModel::OpenCv5, intr, rt, (720, 540)).unwrap(),
        }
    }

    fn pair_rt() -> RigidTransform {
        let rot = Rotation3::from_scaled_axis(Vector3::new(0.0, -8f64.to_radians(), 0.0));
        RigidTransform {
            rotation: rot,
            translation: -(rot * Vector3::new(0.3, 0.0, 0.0)),
        }
    }

    #[test]
    fn a_consistent_pair_is_usable_and_a_drifted_one_is_not() {
        let c0 = cam("cam0", RigidTransform::identity(), -0.1);
        let c1 = cam("cam1", pair_rt(), -0.08);
        let o = CalibOptions {
            points: 300,
            ..Default::default()
        };
        let inputs = CalibInputs {
            source: "test".into(),
            cameras: vec![c0.clone(), c1.clone()],
            against: Some(vec![c0.clone(), c1.clone()]),
            inputs: Vec::new(),
        };
        let (r, page) = calibration_report(&inputs, &o).unwrap();
        assert!(r.verdict.usable, "{:?}", r.verdict);
        assert_eq!(r.pairs.len(), 1);
        assert!((r.pairs[0].baseline_m.unwrap() - 0.3).abs() < 1e-12);
        assert!(r.against.iter().all(|a| a.rms_px < 1e-9));
        // Identical calibrations imply no rotation (a number, not NaN).
        assert!(
            r.against
                .iter()
                .all(|a| a.implied_rotation_deg.abs() < 1e-6),
            "{:?}",
            r.against
        );
        assert!(
            r.cameras[0].distortion_max_px > 1.0,
            "k1 -0.1 bends the corners"
        );
        assert!(page.contains("data-key=\"pair:cam0:cam1:baseline_m\">0.3000<"));
        assert_eq!(
            page.matches("<image ").count(),
            4,
            "two distortion and two difference maps"
        );

        // cam1 recalibrated with its focal length 0.5 % longer, and turned 0.2 deg about x:
        // both its difference from the reference and the pair's epipolar geometry move.
        let mut drift = c1.clone();
        drift.model.intrinsics[0] *= 1.005;
        drift.model.intrinsics[1] *= 1.005;
        let d = Rotation3::from_scaled_axis(Vector3::new(0.2f64.to_radians(), 0.0, 0.0));
        drift.model.rt_cam_ref.rotation = d * drift.model.rt_cam_ref.rotation;
        drift.model.rt_cam_ref.translation = d * drift.model.rt_cam_ref.translation;
        let inputs = CalibInputs {
            cameras: vec![c0.clone(), drift],
            ..inputs
        };
        let (r, _) = calibration_report(&inputs, &o).unwrap();
        assert!(!r.verdict.usable);
        assert!(r.against[1].rms_px > 0.5, "{:?}", r.against[1]);
        let e = r.pairs[0].epipolar_against.as_ref().unwrap();
        assert!(e.rms_px > 1.0, "{e:?}");
        // The drifted pair is still consistent with itself.
        assert!(r.pairs[0].epipolar.as_ref().unwrap().max_px < 1e-6);
        assert!(
            r.verdict
                .failures
                .iter()
                .any(|f| f.contains("cam1: projection differs"))
        );
    }

    #[test]
    fn writes_both_files_or_neither_directory_problem_named() {
        let dir = tempfile::tempdir().unwrap();
        let c0 = cam("cam0", RigidTransform::identity(), -0.1);
        let inputs = CalibInputs {
            source: "one".into(),
            cameras: vec![c0],
            against: None,
            inputs: Vec::new(),
        };
        let (r, page) = calibration_report(&inputs, &CalibOptions::default()).unwrap();
        assert!(page.contains("One camera: no stereo pair."));
        write(&dir.path().join("out"), &r, &page).unwrap();
        let v: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(dir.path().join("out/report.json")).unwrap(),
        )
        .unwrap();
        assert_eq!(v["kind"], "calibration");
        assert_eq!(v["cameras"][0]["name"], "cam0");
        let blocker = dir.path().join("file");
        std::fs::write(&blocker, "x").unwrap();
        let e = write(&blocker.join("sub"), &r, &page)
            .unwrap_err()
            .to_string();
        assert!(e.contains("file/sub"), "{e}");
    }
}
