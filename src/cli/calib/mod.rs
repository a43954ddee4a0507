//! `facesolve calib ...`: calibration validation in the spirit of mrcal's tools.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use clap::{Subcommand, ValueEnum};
use facesolve::report::calibration::CalibOptions;
use facesolve_calib::CameraModel;
use facesolve_cameras::validate::DiffOptions;
use nalgebra::{Vector2, Vector3};

mod check;
mod inspect;
mod report;
mod undistort;

use check::check;
pub use inspect::{diff, show, stereo};
pub use report::report;
use undistort::undistort;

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
    /// A step of a camera's per-frame rotation (held out, or a pair's relative turn) longer
    /// than this many degrees is a move [default: docs/accuracy.md's] ...
    #[arg(long)]
    step_deg: Option<f64>,
    /// ... when it is also this many standard errors of the series' noise (cameras and pairs).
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
    /// What the correction's fit removes from the frames after the move first: each
    /// landmark's residual before the move, held out (the moved camera's, against the others)
    /// or from the joint triangulation (every camera's), or nothing.
    #[arg(long, value_enum, default_value = "none")]
    debias: DebiasArg,
    /// Scale of the soft prior on a correction's roll about the optical axis, degrees (0: a free
    /// roll) [default: 0.001, the roll held: the face does not determine it].
    #[arg(long)]
    roll_prior_deg: Option<f64>,
}

#[derive(Clone, Copy, ValueEnum, PartialEq, Eq)]
pub enum DebiasArg {
    None,
    HeldOut,
    Joint,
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
