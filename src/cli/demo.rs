//! `facesolve demo`: the main job on the embedded default. It makes a 12-frame synthetic
//! stereo-witness shoot (`facesolve synth`), solves it (`facesolve solve`), compares the solve,
//! the PnP baseline and the artist matchmove with the ground truth (`facesolve report`) and
//! prints their headline errors; then it validates the calibration of the example stereo
//! witness rig (cameras/examples/stereo-witness), ending in the calibration report page
//! (`facesolve calib report`).

use std::path::{Path, PathBuf};

use anyhow::Context;
use facesolve::report::calibration::CalibOptions;
use facesolve_cameras::example_rig::STEREO_WITNESS;
use facesolve_cameras::validate::DiffOptions;

use std::io::Write;

use super::calib;

#[derive(clap::Args)]
pub struct DemoArgs {
    /// Directory for the shoot, the run, the reports, the camera files and PNGs.
    #[arg(long, default_value = "facesolve-demo")]
    pub out: PathBuf,
    /// Frames of the synthetic shoot.
    #[arg(long, default_value_t = 12)]
    pub frames: u32,
    /// Seed of the synthetic shoot.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Only the calibration validation (no shoot, no solve).
    #[arg(long)]
    pub calibration_only: bool,
}

/// Runs this executable with `args`, failing with its stderr.
fn facesolve(args: &[&std::ffi::OsStr]) -> anyhow::Result<()> {
    let me = std::env::current_exe().context("locating the facesolve executable")?;
    let status = std::process::Command::new(&me)
        .args(args)
        .status()
        .with_context(|| format!("running {}", me.display()))?;
    anyhow::ensure!(status.success(), "facesolve {:?} failed ({status})", args);
    Ok(())
}

fn headline(report: &Path) -> anyhow::Result<(String, String)> {
    let text = std::fs::read_to_string(report).with_context(|| format!("{}", report.display()))?;
    let v: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("{}", report.display()))?;
    let pick = |c: &serde_json::Value| {
        let s = if c["visible"].is_null() {
            &c["all"]
        } else {
            &c["visible"]
        };
        let f = |k: &str| {
            s[k]["median"]
                .as_f64()
                .map_or("-".into(), |x| format!("{x:.2}"))
        };
        format!(
            "rotation {} deg, translation {} mm, jaw {} deg (median over {} frames)",
            f("rotation_deg"),
            f("translation_mm"),
            f("jaw_rotation_deg"),
            s["rotation_deg"]["count"]
        )
    };
    // The first solved track is report.json's top level, the baseline under "baseline".
    Ok((pick(&v), pick(&v["baseline"])))
}

fn solve_demo(dir: &Path, frames: u32, seed: u64) -> anyhow::Result<()> {
    let shoot = dir.join("shoot");
    let manifest = shoot.join("shoot.toml");
    let os = |s: &str| std::ffi::OsString::from(s);
    if !manifest.is_file() {
        say!("== facesolve synth --preset stereo-witness --frames {frames} --seed {seed}");
        facesolve(&[
            &os("synth"),
            &os("--preset"),
            &os("stereo-witness"),
            &os("--frames"),
            &os(&frames.to_string()),
            &os("--seed"),
            &os(&seed.to_string()),
            &os("--out"),
            shoot.as_os_str(),
        ])?;
    }
    let run = dir.join("run");
    say!(
        "== facesolve solve {} --out {}",
        manifest.display(),
        run.display()
    );
    let overlays = format!("1-{}", frames.min(3));
    facesolve(&[
        &os("solve"),
        manifest.as_os_str(),
        &os("--out"),
        run.as_os_str(),
        &os("--overlays"),
        &os(&overlays),
    ])?;
    let report = dir.join("report");
    let solved = run.join("solved.json");
    let pnp = run.join("baseline_pnp.json");
    say!(
        "== facesolve report --shoot {} --solved {} --solved {} --baseline {}",
        manifest.display(),
        solved.display(),
        run.join("unrefined.json").display(),
        pnp.display()
    );
    // The refined track first (the headline), the unrefined one beside it.
    let unrefined = run.join("unrefined.json");
    facesolve(&[
        &os("report"),
        &os("--shoot"),
        manifest.as_os_str(),
        &os("--solved"),
        solved.as_os_str(),
        &os("--solved"),
        unrefined.as_os_str(),
        &os("--baseline"),
        pnp.as_os_str(),
        &os("--out"),
        report.as_os_str(),
    ])?;
    // The artist matchmove against the truth, for the third line.
    let artist_report = dir.join("report-artist");
    facesolve(&[
        &os("report"),
        &os("--shoot"),
        manifest.as_os_str(),
        &os("--out"),
        artist_report.as_os_str(),
    ])?;
    let (solve, baseline) = headline(&report.join("report.json"))?;
    let (artist, _) = headline(&artist_report.join("report.json"))?;
    say!();
    say!("errors against the ground truth (visible frames):");
    say!("  deep-energy solve: {solve}");
    say!("  PnP baseline:      {baseline}");
    say!("  artist matchmove:  {artist}");
    let run_json = run.join("run.json");
    let temporal: serde_json::Value = std::fs::read_to_string(&run_json)
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .map(|v: serde_json::Value| v["temporal"].clone())
        .unwrap_or_default();
    say!(
        "  temporal stage: frames infilled {}, rejected {}, refinement {}",
        temporal["infilled"],
        temporal["rejected"],
        temporal["settings"]["refinement"]
    );
    say!("  report: {}", report.join("report.html").display());
    say!("  overlays: {}", run.join("overlays").display());
    say!();
    Ok(())
}

pub fn run(args: DemoArgs) -> anyhow::Result<()> {
    let dir = &args.out;
    std::fs::create_dir_all(dir).with_context(|| format!("{}", dir.display()))?;
    if !args.calibration_only {
        solve_demo(dir, args.frames, args.seed)?;
    }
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
