//! `facesolve demo`: the main job on the embedded default. Until the solver exists it is the
//! calibration validation of the example stereo witness rig (cameras/examples/stereo-witness),
//! ending in the calibration report page (`facesolve calib report`).

use std::path::{Path, PathBuf};

use anyhow::Context;
use facesolve::report::calibration::CalibOptions;
use facesolve_cameras::example_rig::STEREO_WITNESS;
use facesolve_cameras::validate::DiffOptions;

use std::io::Write;

use super::calib::{self, say};

#[derive(clap::Args)]
pub struct DemoArgs {
    /// Directory for the camera files and PNGs the demo writes.
    #[arg(long, default_value = "facesolve-demo")]
    pub out: PathBuf,
}

pub fn run(args: DemoArgs) -> anyhow::Result<()> {
    let dir = &args.out;
    std::fs::create_dir_all(dir).with_context(|| format!("{}", dir.display()))?;
    let mut written: Vec<PathBuf> = Vec::new();
    let mut models = Vec::new();
    for (name, text) in STEREO_WITNESS {
        let path = dir.join(name);
        std::fs::write(&path, text).with_context(|| format!("{}", path.display()))?;
        models.push((path.clone(), calib::load_camera(&path)?));
        written.push(path);
    }
    for (path, m) in &models {
        say!("== facesolve calib show {} --out ...", path.display());
        let png = png_next_to(dir, "distortion", path);
        calib::show(path, m, Some(&png), None)?;
        written.push(png);
        say!();
    }
    let (p0, m0) = &models[0];
    let (p1, m1) = &models[1];
    say!(
        "== facesolve calib stereo {} {}",
        p0.display(),
        p1.display()
    );
    calib::stereo(m0, m1, 2000, (0.4, 3.0))?;
    say!();

    // A recalibration of cam0 that drifted a little: focal +0.1%, k1 +0.004, centre +0.6 px.
    let mut drift = m0.clone();
    drift.intrinsics[0] *= 1.001;
    drift.intrinsics[1] *= 1.001;
    drift.intrinsics[2] += 0.6;
    drift.intrinsics[4] += 0.004;
    let drift_path = dir.join("cam0-recalibrated.cameramodel");
    facesolve_calib::write_cameramodel(&drift_path, &drift)
        .with_context(|| format!("{}", drift_path.display()))?;
    let drift = calib::load_camera(&drift_path)?;
    written.push(drift_path.clone());
    say!(
        "== facesolve calib diff {} {} --out ...",
        p0.display(),
        drift_path.display()
    );
    let png = dir.join("diff-cam0-recalibrated.png");
    calib::diff(
        p0,
        m0,
        &drift_path,
        &drift,
        &DiffOptions::default(),
        Some(&png),
        None,
    )?;
    written.push(png);
    say!();

    // The same checks as one page to hand on: the rig against the drifted recalibration.
    let report_dir = dir.join("calib-report");
    say!(
        "== facesolve calib report {} {} --against {} {} --out {}",
        p0.display(),
        p1.display(),
        drift_path.display(),
        p1.display(),
        report_dir.display()
    );
    let page = calib::report(
        &[p0.clone(), p1.clone()],
        &[drift_path.clone(), p1.clone()],
        &CalibOptions::default(),
        &report_dir,
    )?;
    written.push(report_dir.join("report.json"));
    written.push(page.clone());
    say!();

    say!("wrote:");
    for p in &written {
        say!("  {}", p.display());
    }
    say!();
    say!("calibration report: {}", page.display());
    Ok(())
}

fn png_next_to(dir: &Path, what: &str, camera: &Path) -> PathBuf {
    let stem = camera
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    dir.join(format!("{what}-{stem}.png"))
}
