//! Overlays (Bao et al. Fig. 3): the solved render composited half over the undistorted plate,
//! with the plate's landmarks (green), the render's (red) and a line between each pair.

use std::path::Path;

use super::PipelineError;
use super::run::write_atomic;
use super::stages::{FrameSolver, FrameView};
use std::sync::Arc;

use crate::energies::{Appearance, LandmarkBlock, LandmarkWeights, RigBlocks};
use crate::render::{Background, Renderer, Scene};
use crate::rig::RigParams;

/// The rig rendered at `params` through `view`'s camera with its appearance, composited over
/// its undistorted plate (what the networks see of the render, whole-frame).
pub fn render_over_plate(
    solver: &FrameSolver,
    view: &FrameView,
    params: &RigParams,
) -> Result<crate::render::RgbImage, PipelineError> {
    let invalid =
        |e: String| PipelineError::Invalid(format!("camera '{}' render: {e}", view.camera));
    let background = Background::Image(crate::render::RgbImage::from_linear(&view.plate));
    let mesh = solver
        .rig
        .evaluate(params)
        .map_err(|e| invalid(e.to_string()))?;
    let scene = Scene {
        mesh: &mesh,
        topology: &solver.topology,
        albedo: &view.appearance.albedo,
        lighting: &view.appearance.lighting,
        background: &background,
    };
    let render = Renderer::new(view.pinhole, view.appearance.options)
        .render(&scene)
        .map_err(|e| invalid(e.to_string()))?;
    Ok(render.image().clone())
}

/// The render's landmarks at `params` as the solver sees them (`appearance` composited over the
/// plate, through the observation's fixed crop), plate pixels.
pub fn render_landmarks(
    solver: &FrameSolver,
    view: &FrameView,
    appearance: Arc<Appearance>,
    params: &RigParams,
) -> Result<Vec<[f64; 2]>, PipelineError> {
    let blocks = RigBlocks::rigid();
    let block = LandmarkBlock::new(
        solver.rig.clone(),
        solver.topology.clone(),
        appearance,
        solver.network.clone(),
        view.pinhole,
        view.observation.clone(),
        &LandmarkWeights::uniform(view.observation.targets.len()),
        blocks.clone(),
        params.clone(),
    )?
    .with_plate_background(&view.plate)?;
    let values = blocks.values(params);
    let refs: Vec<&[f64]> = values.iter().map(|v| v.as_slice()).collect();
    Ok(block.evaluate_full(&refs, &[false])?.landmarks)
}

/// Writes the overlay of `view` at `params` to `path` (PNG, sRGB).
pub fn write_overlay(
    solver: &FrameSolver,
    view: &FrameView,
    params: &RigParams,
    path: &Path,
) -> Result<(), PipelineError> {
    let invalid = |e: String| PipelineError::Invalid(format!("overlay {}: {e}", path.display()));
    let plate = &view.plate;
    let render = render_over_plate(solver, view, params)?;
    let landmarks = render_landmarks(solver, view, view.appearance.clone(), params)?;
    let (w, h) = (plate.width, plate.height);
    let srgb = |v: f64| {
        (facesolve_cameras::plate::linear_to_srgb(v.clamp(0.0, 1.0) as f32) * 255.0).round() as u8
    };
    let mut img = image::RgbImage::from_fn(w, h, |x, y| {
        let i = (y * w + x) as usize;
        let r = render.pixels[i];
        let p = &plate.data[3 * i..3 * i + 3];
        image::Rgb(std::array::from_fn(|c| srgb(0.5 * (r[c] + p[c] as f64))))
    });
    for (t, q) in view.observation.targets.iter().zip(&landmarks) {
        draw_line(&mut img, *t, *q, [255, 255, 0]);
    }
    for (t, q) in view.observation.targets.iter().zip(&landmarks) {
        dot(&mut img, *t, [0, 255, 0]);
        dot(&mut img, *q, [255, 0, 0]);
    }
    let mut png = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .map_err(|e| invalid(e.to_string()))?;
    write_atomic(path, &png)
}

fn put(img: &mut image::RgbImage, x: i64, y: i64, c: [u8; 3]) {
    if x >= 0 && y >= 0 && (x as u32) < img.width() && (y as u32) < img.height() {
        img.put_pixel(x as u32, y as u32, image::Rgb(c));
    }
}

fn dot(img: &mut image::RgbImage, p: [f64; 2], c: [u8; 3]) {
    let (x, y) = (p[0].round() as i64, p[1].round() as i64);
    put(img, x, y, c);
}

fn draw_line(img: &mut image::RgbImage, a: [f64; 2], b: [f64; 2], c: [u8; 3]) {
    let n = ((b[0] - a[0]).abs().max((b[1] - a[1]).abs()).ceil() as usize).min(4096);
    for k in 0..=n {
        let s = if n == 0 { 0.0 } else { k as f64 / n as f64 };
        put(
            img,
            (a[0] + s * (b[0] - a[0])).round() as i64,
            (a[1] + s * (b[1] - a[1])).round() as i64,
            c,
        );
    }
}
