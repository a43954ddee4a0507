//! `facesolve calib undistort`: plates through a camera's lens model to a pinhole.

use std::io::Write;
use std::path::{Path, PathBuf};

use super::*;
use anyhow::{Context, bail};
use facesolve_calib::CameraModel;

pub(super) fn undistort(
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
