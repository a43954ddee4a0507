//! `facesolve calib report`: the HTML validation report of a set of cameras (src/report/calibration).

use std::io::Write;
use std::path::{Path, PathBuf};

use super::*;
use anyhow::{Context, bail};
use facesolve::report::calibration::{
    self as calib_report, CalibInputs, CalibOptions, NamedCamera,
};
use facesolve::report::html::input_file;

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
