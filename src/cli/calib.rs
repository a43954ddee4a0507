//! `facesolve calib ...`: calibration validation in the spirit of mrcal's tools.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use clap::{Subcommand, ValueEnum};
use facesolve::report::calibration::{
    self as calib_report, CalibInputs, CalibOptions, NamedCamera, distortion_names,
};
use facesolve::report::heatmap;
use facesolve::report::html::input_file;
use facesolve_calib::CameraModel;
use facesolve_cameras::validate::{self, DiffOptions};
use nalgebra::{Vector2, Vector3};

/// `println!` that returns an error instead of panicking when stdout is closed (`| head`).
macro_rules! say {
    ($($t:tt)*) => {
        writeln!(std::io::stdout(), $($t)*)?
    };
}
pub(crate) use say;

#[derive(Subcommand)]
pub enum CalibCommand {
    /// Summary of a camera file: lens model, intrinsics, extrinsics, field of view, and a PNG
    /// of the distortion magnitude.
    Show {
        /// An mrcal .cameramodel or OpenCV camera file.
        camera: PathBuf,
        /// Write a heat map of how far the lens moves each pixel from a pinhole's projection.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Top of the colour scale in pixels (default: the maximum).
        #[arg(long)]
        cbmax: Option<f64>,
    },
    /// Projection difference between two calibrations of one camera, after fitting the
    /// rotation their intrinsics imply (as mrcal-show-projection-diff).
    Diff {
        a: PathBuf,
        b: PathBuf,
        /// Write a heat map of the difference.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Grid columns (rows follow the aspect ratio).
        #[arg(long, default_value_t = 60)]
        gridn: usize,
        /// Compare points at this distance in metres instead of at infinity (then the fit is a
        /// rotation and a translation).
        #[arg(long)]
        distance: Option<f64>,
        /// Fit the implied transform on pixels within this radius of the focus centre.
        /// Default min(width, height)/6 as mrcal; 0 uses the files' extrinsics instead of a
        /// fit; "inf" the whole imager.
        #[arg(long)]
        focus_radius: Option<f64>,
        /// Centre of the focus region, "X,Y" in pixels (default: the imager centre).
        #[arg(long, value_parser = parse_pair)]
        focus_center: Option<(f64, f64)>,
        /// Top of the colour scale in pixels (default: the maximum).
        #[arg(long)]
        cbmax: Option<f64>,
    },
    /// Baseline, relative rotation and a rectification check of a stereo pair.
    Stereo {
        cam0: PathBuf,
        cam1: PathBuf,
        /// Number of 3-D test points seen by both cameras.
        #[arg(long, default_value_t = 2000)]
        points: usize,
        /// Depth range of the test points in camera 0, "MIN,MAX" in metres.
        #[arg(long, value_parser = parse_pair, default_value = "0.4,3.0")]
        depth: (f64, f64),
    },
    /// The calibration validation report: report.html (one self-contained page) and
    /// report.json with each camera's summary, field of view and distortion heat map, every
    /// pair's stereo checks, and the difference against a reference calibration.
    Report {
        /// A shoot.toml, or camera files (mrcal .cameramodel or OpenCV YAML/JSON).
        #[arg(required = true, value_name = "SHOOT.toml|CAMERA")]
        inputs: Vec<PathBuf>,
        /// Output directory (created).
        #[arg(long)]
        out: PathBuf,
        /// The reference calibration: a shoot.toml or camera files, matched to the cameras by
        /// name (shoot camera name or file stem), else by position.
        #[arg(long, num_args = 1.., value_name = "SHOOT.toml|CAMERA")]
        against: Vec<PathBuf>,
        /// Tolerance of every pixel check (rectification, epipolar, difference RMS).
        #[arg(long, default_value_t = 0.5)]
        tolerance_px: f64,
        /// 3-D test points per stereo pair.
        #[arg(long, default_value_t = 2000)]
        points: usize,
        /// Depth range of the test points in the pair's first camera, "MIN,MAX" in metres.
        #[arg(long, value_parser = parse_pair, default_value = "0.4,3.0")]
        depth: (f64, f64),
    },
    /// Check the calibration against the shoot's own footage, the face as the target: finds a
    /// camera knocked during the shoot, the frame it moved at and its extrinsic correction.
    Check(CheckArgs),
    /// Project 3-D points (CSV with header x,y,z) to pixels (CSV u,v on stdout).
    Project {
        camera: PathBuf,
        #[arg(long)]
        points: PathBuf,
        /// Frame the points are given in.
        #[arg(long, value_enum, default_value_t = Frame::Camera)]
        frame: Frame,
    },
    /// Unproject pixels (CSV with header u,v) to unit vectors in the camera frame (CSV x,y,z).
    Unproject {
        camera: PathBuf,
        #[arg(long)]
        pixels: PathBuf,
    },
    /// Undistort plates to a pinhole camera (docs/conventions.md, "Undistortion"), keeping
    /// their bit depth. Writes each plate into OUT_DIR under its own name.
    Undistort {
        camera: PathBuf,
        /// PNG, JPEG, TIFF or OpenEXR plates of this camera.
        #[arg(required = true)]
        plates: Vec<PathBuf>,
        #[arg(long)]
        out_dir: PathBuf,
        /// Field of view of the undistorted camera.
        #[arg(long, value_enum, default_value_t = Fov::KeepFocal)]
        fov: Fov,
        /// Also write the undistorted pinhole camera as an mrcal .cameramodel.
        #[arg(long)]
        camera_out: Option<PathBuf>,
    },
}

/// `facesolve calib check`'s arguments (docs/calib-check.md).
#[derive(clap::Args)]
pub struct CheckArgs {
    /// The shoot's manifest (docs/shoot.md).
    shoot: PathBuf,
    /// Output directory: check.json, check.md, residuals.png, vectors_CAM.png and a
    /// CAM.corrected.cameramodel per moved camera.
    #[arg(long)]
    out: PathBuf,
    /// Cameras to check, comma-separated (at least two) [default: all of the manifest's].
    #[arg(long, value_delimiter = ',')]
    cameras: Option<Vec<String>>,
    /// Inclusive frame range `A-B` [default: the manifest's].
    #[arg(long, value_parser = super::solve::parse_range)]
    frames: Option<(i64, i64)>,
    /// Run directory whose observations/ to read and add to, e.g. a `facesolve solve` run
    /// [default: OUT].
    #[arg(long)]
    observations: Option<PathBuf>,
    /// A step of a camera's held-out residual median above this many normalised pixels (the
    /// face scaled to a 100 px eye distance) is a move [default: docs/accuracy.md's].
    #[arg(long)]
    step_px: Option<f64>,
    /// ... when it is also this many standard errors of the series' noise.
    #[arg(long)]
    score: Option<f64>,
    /// Scale of the soft prior on a correction's translation, millimetres (0: none).
    #[arg(long)]
    translation_prior_mm: Option<f64>,
    /// Bound on each component of a correction's translation, millimetres ("inf": none).
    #[arg(long)]
    translation_bound_mm: Option<f64>,
    /// Also fit the correction on the frames before the move and remove what they already ask
    /// for (FaceMesh's view-dependent bias); measured worse, docs/accuracy.md.
    #[arg(long)]
    differential: bool,
}

#[derive(Clone, Copy, ValueEnum, PartialEq, Eq)]
pub enum Fov {
    KeepFocal,
    FitAll,
    CropValid,
}

#[derive(Clone, Copy, ValueEnum, PartialEq, Eq)]
pub enum Frame {
    Camera,
    Reference,
}

fn parse_pair(s: &str) -> Result<(f64, f64), String> {
    let (a, b) = s
        .split_once(',')
        .ok_or_else(|| format!("expected two numbers 'A,B', got '{s}'"))?;
    let p = |t: &str| {
        t.trim()
            .parse::<f64>()
            .map_err(|_| format!("'{t}' is not a number"))
    };
    Ok((p(a)?, p(b)?))
}

pub fn run(cmd: CalibCommand) -> anyhow::Result<()> {
    match cmd {
        CalibCommand::Show { camera, out, cbmax } => {
            let m = load_camera(&camera)?;
            show(&camera, &m, out.as_deref(), cbmax)
        }
        CalibCommand::Diff {
            a,
            b,
            out,
            gridn,
            distance,
            focus_radius,
            focus_center,
            cbmax,
        } => {
            let (ma, mb) = (load_camera(&a)?, load_camera(&b)?);
            let opts = DiffOptions {
                gridn_width: gridn,
                distance,
                focus_center,
                focus_radius,
            };
            diff(&a, &ma, &b, &mb, &opts, out.as_deref(), cbmax)
        }
        CalibCommand::Stereo {
            cam0,
            cam1,
            points,
            depth,
        } => {
            let (m0, m1) = (load_camera(&cam0)?, load_camera(&cam1)?);
            stereo(&m0, &m1, points, depth)
        }
        CalibCommand::Report {
            inputs,
            out,
            against,
            tolerance_px,
            points,
            depth,
        } => {
            if !(depth.0 > 0.0 && depth.1 >= depth.0) {
                bail!(
                    "--depth must be 0 < MIN <= MAX, got {},{}",
                    depth.0,
                    depth.1
                );
            }
            if !(tolerance_px.is_finite() && tolerance_px > 0.0) {
                bail!("--tolerance-px must be positive, got {tolerance_px}");
            }
            let options = CalibOptions {
                tolerance_px,
                points,
                depth_m: depth,
            };
            let page = report(&inputs, &against, &options, &out)?;
            say!("wrote        {}", page.display());
            Ok(())
        }
        CalibCommand::Check(args) => check(args),
        CalibCommand::Project {
            camera,
            points,
            frame,
        } => {
            let m = load_camera(&camera)?;
            let pts = read_csv_vectors(&points, &["x", "y", "z"])?;
            let stdout = std::io::stdout();
            let mut out = std::io::BufWriter::new(stdout.lock());
            writeln!(out, "u,v")?;
            let mut behind = 0usize;
            for p in &pts {
                let p = Vector3::new(p[0], p[1], p[2]);
                let pc = if frame == Frame::Reference {
                    m.rt_cam_ref.apply(&p)
                } else {
                    p
                };
                if pc.z <= 0.0 {
                    behind += 1;
                }
                let q = m.project(&pc);
                writeln!(out, "{:?},{:?}", q.x, q.y)?;
            }
            out.flush()?;
            if behind > 0 {
                tracing::warn!(
                    "{}: {behind} point(s) are not in front of the camera (z <= 0); their pixels are not meaningful",
                    points.display()
                );
            }
            Ok(())
        }
        CalibCommand::Undistort {
            camera,
            plates,
            out_dir,
            fov,
            camera_out,
        } => {
            let m = load_camera(&camera)?;
            undistort(&m, &plates, &out_dir, fov, camera_out.as_deref())
        }
        CalibCommand::Unproject { camera, pixels } => {
            let m = load_camera(&camera)?;
            let qs = read_csv_vectors(&pixels, &["u", "v"])?;
            let stdout = std::io::stdout();
            let mut out = std::io::BufWriter::new(stdout.lock());
            writeln!(out, "x,y,z")?;
            let mut failed = 0usize;
            for q in &qs {
                let v = m.unproject(&Vector2::new(q[0], q[1]));
                if !v.iter().all(|c| c.is_finite()) {
                    failed += 1;
                }
                writeln!(out, "{:?},{:?},{:?}", v.x, v.y, v.z)?;
            }
            out.flush()?;
            if failed > 0 {
                tracing::warn!(
                    "{}: {failed} pixel(s) could not be unprojected (NaN in the output)",
                    pixels.display()
                );
            }
            Ok(())
        }
    }
}

/// Reads an mrcal `.cameramodel` or OpenCV camera file; the error names the file.
fn check(a: CheckArgs) -> anyhow::Result<()> {
    use facesolve::calibcheck::{CheckRequest, analysis::CheckSettings, output::verdict};
    let mut settings = CheckSettings::default();
    if let Some(v) = a.step_px {
        if !(v > 0.0 && v.is_finite()) {
            bail!("--step-px must be positive, not {v}");
        }
        settings.thresholds.step = v;
    }
    if let Some(v) = a.score {
        if !(v > 0.0 && v.is_finite()) {
            bail!("--score must be positive, not {v}");
        }
        settings.thresholds.score = v;
    }
    if let Some(v) = a.translation_prior_mm {
        if !(v >= 0.0 && v.is_finite()) {
            bail!("--translation-prior-mm must be 0 or positive, not {v}");
        }
        settings.translation_prior_mm = v;
    }
    if let Some(v) = a.translation_bound_mm {
        if v.is_nan() || v < 0.0 {
            bail!("--translation-bound-mm must be 0 or positive, not {v}");
        }
        settings.translation_bound_mm = v;
    }
    settings.differential = a.differential;
    let request = CheckRequest {
        shoot: a.shoot.clone(),
        out: a.out.clone(),
        observations: a.observations,
        cameras: a.cameras,
        frames: a.frames,
        settings,
        progress: std::io::IsTerminal::is_terminal(&std::io::stderr()),
    };
    let o = facesolve::calibcheck::run(&request)
        .with_context(|| format!("checking the calibration of {}", a.shoot.display()))?;
    for c in &o.result.cameras {
        let corr = c.correction.as_ref().map_or(String::new(), |k| {
            format!(
                ", correction {:.3} deg {:.2} mm",
                k.rotation_deg, k.translation_mm
            )
        });
        say!(
            "{:8} {:10} residual median {:.2} px, p95 {:.2} px{corr}",
            c.name,
            match c.moved_at_frame {
                Some(f) if c.moved => format!("moved@{f}"),
                _ => "consistent".into(),
            },
            c.reprojection_px.median,
            c.reprojection_px.p95
        );
    }
    for p in &o.result.pairs {
        say!(
            "pair {}-{}: {} (epipolar median {:.2} px)",
            p.cameras[0],
            p.cameras[1],
            if p.consistent {
                "consistent"
            } else {
                "inconsistent"
            },
            p.epipolar_median_px
        );
    }
    say!("{}", verdict(&o.result));
    say!(
        "observations {:.1} s ({} of {} plates cached), check {:.1} s",
        o.seconds_observing,
        o.cached,
        o.result.frames.len() * o.result.cameras.len(),
        o.seconds_checking
    );
    for p in &o.corrected {
        say!("wrote        {}", p.display());
    }
    say!("wrote        {}", a.out.join("check.json").display());
    Ok(())
}

pub fn load_camera(path: &Path) -> anyhow::Result<CameraModel> {
    // The reader's message already names the file (and line) and includes its cause; keeping
    // only the message avoids printing the cause twice.
    facesolve_calib::read_camera_file(path).map_err(|e| anyhow::anyhow!("{e}"))
}

/// Reads a CSV file whose header is exactly `columns`, one row of finite numbers per line.
fn read_csv_vectors(path: &Path, columns: &[&str]) -> anyhow::Result<Vec<Vec<f64>>> {
    let file = std::fs::File::open(path).with_context(|| format!("{}", path.display()))?;
    let mut rdr = csv::ReaderBuilder::new()
        .has_headers(true)
        .trim(csv::Trim::All)
        .flexible(true)
        .comment(Some(b'#'))
        .from_reader(file);
    let want = columns.join(",");
    let header = rdr
        .headers()
        .map_err(|e| anyhow::anyhow!("{}:1: {e}", path.display()))?
        .clone();
    if header.iter().collect::<Vec<_>>() != columns {
        bail!(
            "{}:1: expected the header '{want}', got '{}'",
            path.display(),
            header.iter().collect::<Vec<_>>().join(",")
        );
    }
    let mut rows = Vec::new();
    for rec in rdr.records() {
        let rec = rec.map_err(|e| {
            let line = e.position().map(|p| p.line()).unwrap_or(0);
            anyhow::anyhow!("{}:{line}: {e}", path.display())
        })?;
        let line = rec.position().map(|p| p.line()).unwrap_or(0);
        if rec.len() == 1 && rec[0].is_empty() {
            continue;
        }
        if rec.len() != columns.len() {
            bail!(
                "{}:{line}: expected {} values ({want}), got {}",
                path.display(),
                columns.len(),
                rec.len()
            );
        }
        let mut row = Vec::with_capacity(columns.len());
        for (name, field) in columns.iter().zip(rec.iter()) {
            let v: f64 = field.parse().map_err(|_| {
                anyhow::anyhow!(
                    "{}:{line}: {name} = '{field}' is not a number",
                    path.display()
                )
            })?;
            if !v.is_finite() {
                bail!(
                    "{}:{line}: {name} = '{field}' is not finite",
                    path.display()
                );
            }
            row.push(v);
        }
        rows.push(row);
    }
    Ok(rows)
}

/// Cameras of a report input: one shoot.toml (its cameras, named as in the manifest, and the
/// manifest itself as an input), or camera files (named by their stems).
fn report_cameras(
    paths: &[PathBuf],
) -> anyhow::Result<(
    String,
    Vec<NamedCamera>,
    Vec<facesolve::report::html::InputFile>,
)> {
    let is_toml = |p: &Path| {
        p.extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("toml"))
    };
    if paths.iter().any(|p| is_toml(p)) {
        if paths.len() != 1 {
            bail!("give one shoot.toml, or camera files, not both");
        }
        let shoot_path = &paths[0];
        let shoot = facesolve_cameras::Shoot::read(shoot_path)?;
        let mut inputs = vec![input_file("shoot manifest", shoot_path)?];
        let mut cams = Vec::new();
        for entry in &shoot.manifest.camera {
            let path = shoot.resolve(&entry.model);
            let model = shoot.cameras.get(&entry.name)?.model.clone();
            inputs.push(input_file(&format!("camera {}", entry.name), &path)?);
            cams.push(NamedCamera {
                name: entry.name.clone(),
                path,
                model,
            });
        }
        return Ok((shoot_path.display().to_string(), cams, inputs));
    }
    // A directory stands for its .cameramodel files (e.g. cameras/examples/stereo-witness).
    let mut files = Vec::new();
    for p in paths {
        if p.is_dir() {
            let mut found: Vec<PathBuf> = std::fs::read_dir(p)
                .with_context(|| format!("{}: cannot read the directory", p.display()))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|f| f.extension().is_some_and(|e| e == "cameramodel"))
                .collect();
            if found.is_empty() {
                bail!("{}: a directory without .cameramodel files", p.display());
            }
            found.sort();
            files.extend(found);
        } else {
            files.push(p.clone());
        }
    }
    let mut cams = Vec::new();
    let mut inputs = Vec::new();
    for p in &files {
        let model = load_camera(p)?;
        let name = p
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| p.display().to_string());
        if cams.iter().any(|c: &NamedCamera| c.name == name) {
            bail!("{}: a second camera named '{name}'", p.display());
        }
        inputs.push(input_file(&format!("camera {name}"), p)?);
        cams.push(NamedCamera {
            name,
            path: p.clone(),
            model,
        });
    }
    let source = paths
        .iter()
        .map(|p| p.display().to_string())
        .collect::<Vec<_>>()
        .join(", ");
    Ok((source, cams, inputs))
}

/// Runs `facesolve calib report` and writes DIR/report.json and DIR/report.html; returns the
/// page's path.
pub fn report(
    paths: &[PathBuf],
    against: &[PathBuf],
    options: &CalibOptions,
    out: &Path,
) -> anyhow::Result<PathBuf> {
    let (source, cameras, mut inputs) = report_cameras(paths)?;
    let against = if against.is_empty() {
        None
    } else {
        let (_, refs, ref_inputs) = report_cameras(against)?;
        inputs.extend(ref_inputs.into_iter().map(|mut i| {
            i.role = format!("reference {}", i.role);
            i
        }));
        let by_name: Option<Vec<NamedCamera>> = cameras
            .iter()
            .map(|c| refs.iter().find(|r| r.name == c.name).cloned())
            .collect();
        Some(match by_name {
            Some(m) => m,
            None if refs.len() == cameras.len() => refs,
            None => bail!(
                "--against: {} reference camera(s) ({}) match the {} camera(s) ({}) neither by name nor by position",
                refs.len(),
                refs.iter()
                    .map(|r| r.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", "),
                cameras.len(),
                cameras
                    .iter()
                    .map(|c| c.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        })
    };
    let inputs = CalibInputs {
        source,
        cameras,
        against,
        inputs,
    };
    let (r, page) = calib_report::calibration_report(&inputs, options)?;
    for c in &r.cameras {
        say!(
            "{:<12} {} {}x{}, field of view {} x {} deg, distortion max {:.3} px",
            c.name,
            c.lens,
            c.imager[0],
            c.imager[1],
            calib_report::text(c.fov_deg.horizontal, 2),
            calib_report::text(c.fov_deg.vertical, 2),
            c.distortion_max_px
        );
    }
    for p in &r.pairs {
        match &p.error {
            Some(e) => say!("{} / {}: {e}", p.a, p.b),
            None => say!(
                "{} / {}: baseline {} m, vertical disparity max {} px, epipolar max {} px",
                p.a,
                p.b,
                calib_report::text(p.baseline_m, 4),
                calib_report::text(p.vertical_max_px, 4),
                calib_report::text(p.epipolar.as_ref().map(|e| e.max_px), 4)
            ),
        }
    }
    for a in &r.against {
        say!(
            "{} against {}: difference rms {:.4} px, max {:.4} px",
            a.camera,
            a.reference,
            a.rms_px,
            a.max_px
        );
    }
    say!("verdict      {}", r.verdict.line);
    calib_report::write(out, &r, &page)?;
    Ok(out.join("report.html"))
}

pub fn show(
    path: &Path,
    m: &CameraModel,
    out: Option<&Path>,
    cbmax: Option<f64>,
) -> anyhow::Result<()> {
    say!("camera       {}", path.display());
    say!("lens model   {}", m.lens.name());
    say!("imager       {} x {} px", m.imager_size.0, m.imager_size.1);
    let (fx, fy) = m.focal_lengths();
    let (cx, cy) = m.principal_point();
    say!("focal        fx {fx:.4}  fy {fy:.4} px");
    say!("centre       cx {cx:.4}  cy {cy:.4} px");
    let names = distortion_names(&m.lens);
    if names.len() <= 12 {
        for (n, v) in names.iter().zip(&m.intrinsics[4..]) {
            say!("  {n:<10} {v:+.6e}");
        }
    } else {
        let cp = &m.intrinsics[4..];
        let amax = cp.iter().fold(0.0f64, |a, v| a.max(v.abs()));
        say!(
            "  {} spline control values, max |value| {amax:.4e}",
            cp.len()
        );
    }
    let rt = m.rt_cam_ref.to_rt();
    say!(
        "rt_cam_ref   r [{:+.6}, {:+.6}, {:+.6}]  t [{:+.6}, {:+.6}, {:+.6}] m",
        rt[0],
        rt[1],
        rt[2],
        rt[3],
        rt[4],
        rt[5]
    );
    let centre = m.rt_cam_ref.inverse().translation;
    say!(
        "centre (ref) [{:+.6}, {:+.6}, {:+.6}] m, rotation {:.4} deg from the reference frame",
        centre.x,
        centre.y,
        centre.z,
        m.rt_cam_ref.rotation.angle().to_degrees()
    );
    let fov = validate::field_of_view(m);
    let deg = |v: Option<f64>| match v {
        Some(d) => format!("{d:.3} deg"),
        None => "n/a (edge does not unproject)".to_string(),
    };
    say!(
        "field of view horizontal {}, vertical {}, diagonal {}",
        deg(fov.horizontal_deg),
        deg(fov.vertical_deg),
        deg(fov.diagonal_deg)
    );
    let dist = validate::distortion_magnitude(m, 180);
    say!(
        "distortion   max {:.3} px, rms {:.3} px from a pinhole with the same fx fy cx cy",
        dist.max(),
        dist.rms()
    );
    if let Some(out) = out {
        let vmax = heatmap::write_png(&dist, cbmax, "distortion magnitude", out)?;
        say!(
            "wrote        {} (distortion magnitude, 0 to {vmax:.3} px)",
            out.display()
        );
    }
    Ok(())
}

pub fn diff(
    a_path: &Path,
    a: &CameraModel,
    b_path: &Path,
    b: &CameraModel,
    opts: &DiffOptions,
    out: Option<&Path>,
    cbmax: Option<f64>,
) -> anyhow::Result<()> {
    let d = validate::projection_diff(a, b, opts)
        .with_context(|| format!("diff of {} and {}", a_path.display(), b_path.display()))?;
    say!("A            {} ({})", a_path.display(), a.lens.name());
    say!("B            {} ({})", b_path.display(), b.lens.name());
    match opts.distance {
        Some(dm) => say!("compared at  {dm} m"),
        None => say!("compared at  infinity"),
    }
    if d.focus_radius == 0.0 {
        say!("transform    from the files' extrinsics (no fit)");
    } else {
        say!(
            "fitted on    {} grid points within {:.1} px of ({:.1}, {:.1})",
            d.fit_points,
            d.focus_radius,
            d.focus_center.0,
            d.focus_center.1
        );
    }
    let (axis, angle) = d
        .implied
        .rotation
        .axis_angle()
        .map(|(a, t)| (a.into_inner(), t))
        .unwrap_or((Vector3::zeros(), 0.0));
    say!(
        "implied R    {:.6} deg about [{:+.4}, {:+.4}, {:+.4}], t [{:+.6}, {:+.6}, {:+.6}] m",
        angle.to_degrees(),
        axis.x,
        axis.y,
        axis.z,
        d.implied.translation.x,
        d.implied.translation.y,
        d.implied.translation.z
    );
    let g = &d.difflen;
    say!(
        "difference   rms {:.4} px, max {:.4} px over {} of {} grid points ({} x {})",
        g.rms(),
        g.max(),
        g.count_finite(),
        g.values.len(),
        g.nx,
        g.ny
    );
    if let Some(out) = out {
        let vmax = heatmap::write_png(g, cbmax, "projection difference", out)?;
        say!(
            "wrote        {} (projection difference, 0 to {vmax:.3} px)",
            out.display()
        );
    }
    Ok(())
}

pub fn stereo(
    m0: &CameraModel,
    m1: &CameraModel,
    points: usize,
    depth: (f64, f64),
) -> anyhow::Result<()> {
    if !(depth.0 > 0.0 && depth.1 >= depth.0) {
        bail!(
            "--depth must be 0 < MIN <= MAX, got {},{}",
            depth.0,
            depth.1
        );
    }
    let s = validate::stereo_check(m0, m1, points, depth)?;
    say!("baseline     {:.6} m", s.baseline_m);
    let c = s.camera1_center;
    say!(
        "cam1 centre  [{:+.6}, {:+.6}, {:+.6}] m in cam0's frame",
        c.x,
        c.y,
        c.z
    );
    let a = s.rotation_axis;
    say!(
        "rotation     {:.4} deg about [{:+.4}, {:+.4}, {:+.4}] (cam0 to cam1)",
        s.rotation_deg,
        a.x,
        a.y,
        a.z
    );
    say!(
        "convergence  {:.4} deg between the optical axes",
        s.convergence_deg
    );
    say!(
        "rectified    f {:.2} px; disparity at 1 m {:.2} px",
        s.rectified_focal_px,
        s.rectified_focal_px * s.baseline_m
    );
    say!(
        "rectification check: vertical disparity rms {:.3e} px, max {:.3e} px over {} points at {}-{} m",
        s.vertical_rms_px,
        s.vertical_max_px,
        s.points,
        depth.0,
        depth.1
    );
    say!(
        "epipolar check: distance from the epipolar curves rms {:.3e} px, max {:.3e} px",
        s.epipolar_rms_px,
        s.epipolar_max_px
    );
    Ok(())
}

fn undistort(
    m: &CameraModel,
    plates: &[PathBuf],
    out_dir: &Path,
    fov: Fov,
    camera_out: Option<&Path>,
) -> anyhow::Result<()> {
    use facesolve_cameras::{FovPolicy, Plate, Undistorter};
    let policy = match fov {
        Fov::KeepFocal => FovPolicy::KeepFocal,
        Fov::FitAll => FovPolicy::FitAll,
        Fov::CropValid => FovPolicy::CropValid,
    };
    let und = Undistorter::new(m, policy, None)?;
    let t = und.target;
    say!(
        "pinhole      fx {:.6} fy {:.6} cx {:.6} cy {:.6}, {} x {} px",
        t.fx,
        t.fy,
        t.cx,
        t.cy,
        t.width,
        t.height
    );
    if let Some(p) = camera_out {
        facesolve_calib::write_cameramodel(p, &t.to_camera_model())
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        say!("wrote        {}", p.display());
    }
    let fresh_dir = !out_dir.exists();
    std::fs::create_dir_all(out_dir).with_context(|| format!("{}", out_dir.display()))?;
    let bar = facesolve::progress::bar(plates.len() as u64, "undistort");
    // Plates are read one at a time; when one fails, what this run wrote is removed again, so
    // that a failed run leaves no partial output behind.
    let mut written: Vec<PathBuf> = Vec::new();
    let result = (|| -> anyhow::Result<()> {
        for p in plates {
            let plate = Plate::read(p)?;
            let out = und
                .apply(&plate)
                .with_context(|| format!("{}", p.display()))?;
            let name = p
                .file_name()
                .with_context(|| format!("{}: not a file name", p.display()))?;
            let dst = out_dir.join(name);
            if dst.canonicalize().ok() == p.canonicalize().ok() && dst.exists() {
                bail!("{}: refusing to overwrite the input plate", dst.display());
            }
            out.write(&dst)?;
            written.push(dst);
            bar.inc(1);
        }
        Ok(())
    })();
    bar.finish_and_clear();
    if let Err(e) = result {
        for w in &written {
            let _ = std::fs::remove_file(w);
        }
        if fresh_dir {
            let _ = std::fs::remove_dir(out_dir);
        }
        return Err(e);
    }
    say!(
        "wrote        {} plate(s) into {}",
        plates.len(),
        out_dir.display()
    );
    Ok(())
}
