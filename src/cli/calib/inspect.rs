//! `facesolve calib show|diff|stereo`: one camera's distortion, two cameras' difference, a pair's epipolar geometry.

use std::io::Write;
use std::path::Path;

use anyhow::{Context, bail};
use facesolve::report::calibration::distortion_names;
use facesolve::report::heatmap;
use facesolve_calib::CameraModel;
use facesolve_cameras::validate::{self, DiffOptions};
use nalgebra::Vector3;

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
