//! Documentation pictures of a rig's shapes: orthographic wireframes (front view of the neutral,
//! front and side views of the shape, edges coloured by displacement magnitude). Not a renderer:
//! line plots over the `image` crate, for docs/rig.md (`facesolve rig pictures`).

use std::path::{Path, PathBuf};

use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use image::{Rgb, RgbImage};
use nalgebra::Vector3;

use super::{Rig, RigError, RigParams, Surface};

const PANEL_W: u32 = 300;
const PANEL_H: u32 = 340;
const BACKGROUND: Rgb<u8> = Rgb([255, 255, 255]);
const NEUTRAL: Rgb<u8> = Rgb([200, 200, 200]);

/// Colour for a displacement in [0, 1] of the shape's largest: slate blue to purple to red to
/// yellow, in 16 steps.
fn ramp(t: f64) -> Rgb<u8> {
    let c = ramp_continuous((t.clamp(0.0, 1.0) * 15.0).round() / 15.0);
    Rgb(c.map(|v| v.round() as u8))
}

fn ramp_continuous(t: f64) -> [f64; 3] {
    let stops = [
        (0.0, [70.0, 80.0, 120.0]),
        (0.35, [120.0, 40.0, 160.0]),
        (0.7, [220.0, 40.0, 40.0]),
        (1.0, [250.0, 200.0, 0.0]),
    ];
    let t = t.clamp(0.0, 1.0);
    for w in stops.windows(2) {
        let ((t0, c0), (t1, c1)) = (w[0], w[1]);
        if t <= t1 {
            let s = (t - t0) / (t1 - t0);
            return [0, 1, 2].map(|k| c0[k] + (c1[k] - c0[k]) * s);
        }
    }
    stops[3].1
}

/// A one-pixel line (DDA), offset by `ox` pixels; pixels outside `[ox, ox + width)` are clipped
/// so a close-up stays in its panel. Solid colours keep the PNGs small.
fn line(img: &mut RgbImage, a: (f64, f64), b: (f64, f64), c: Rgb<u8>, ox: f64, width: f64) {
    let (x0, y0, x1, y1) = (a.0 + ox, a.1, b.0 + ox, b.1);
    let steps = (x1 - x0).abs().max((y1 - y0).abs()).ceil().max(1.0) as usize;
    for k in 0..=steps {
        let t = k as f64 / steps as f64;
        let (x, y) = ((x0 + (x1 - x0) * t).round(), (y0 + (y1 - y0) * t).round());
        if x >= ox && x < ox + width && y >= 0.0 && y < img.height() as f64 {
            img.put_pixel(x as u32, y as u32, c);
        }
    }
}

struct View {
    centre: Vector3<f64>,
    scale: f64,
}

impl View {
    /// Fits the box `lo..hi` (front: x, y; side: z, y) into a panel.
    fn fit(lo: Vector3<f64>, hi: Vector3<f64>, fill: f64) -> Self {
        let extent = (hi - lo).x.max((hi - lo).y).max((hi - lo).z).max(1e-6);
        Self {
            centre: (lo + hi) * 0.5,
            scale: fill * (PANEL_W.min(PANEL_H) as f64) / extent,
        }
    }
    fn front(&self, p: &Vector3<f64>) -> (f64, f64) {
        (
            PANEL_W as f64 / 2.0 + (p.x - self.centre.x) * self.scale,
            PANEL_H as f64 / 2.0 - (p.y - self.centre.y) * self.scale,
        )
    }
    /// Seen from the subject's left: z (forward) to the right.
    fn side(&self, p: &Vector3<f64>) -> (f64, f64) {
        (
            PANEL_W as f64 / 2.0 + (p.z - self.centre.z) * self.scale,
            PANEL_H as f64 / 2.0 - (p.y - self.centre.y) * self.scale,
        )
    }
}

fn edges_of(rig: &Rig, keep: impl Fn(Surface) -> bool) -> Vec<(u32, u32)> {
    let mut e = std::collections::BTreeSet::new();
    for part in rig.parts().iter().filter(|p| keep(p.surface)) {
        for t in &rig.triangles()[part.triangles.clone()] {
            for k in 0..3 {
                let (a, b) = (t[k], t[(k + 1) % 3]);
                e.insert((a.min(b), a.max(b)));
            }
        }
    }
    e.into_iter().collect()
}

/// Three panels: the posed front and side views with edges coloured by `colour[v]` in [0, 1]
/// (see [`ramp`]), and a close-up of the front where the colour is above 0.1, over the neutral in
/// grey.
fn picture(rig: &Rig, posed: &[Vector3<f64>], colour: &[f64], edges: &[(u32, u32)]) -> RgbImage {
    let (lo, hi) = rig.bounds();
    let full = View::fit(lo, hi, 0.86);
    let mut zlo = Vector3::repeat(f64::INFINITY);
    let mut zhi = Vector3::repeat(f64::NEG_INFINITY);
    for (&c, p) in colour.iter().zip(posed) {
        if c > 0.1 {
            zlo = zlo.inf(p);
            zhi = zhi.sup(p);
        }
    }
    let close = if zlo.x.is_finite() {
        let margin = Vector3::repeat(0.25 * (zhi - zlo).x.max((zhi - zlo).y) + 0.004);
        // Square the box in the front view so the close-up keeps proportions.
        View::fit(zlo - margin, zhi + margin, 1.0)
    } else {
        View::fit(lo, hi, 0.86)
    };
    let mut img = RgbImage::from_pixel(3 * PANEL_W, PANEL_H, BACKGROUND);
    let neutral = rig.neutral();
    let w = PANEL_W as f64;
    for &(a, b) in edges {
        let (a, b) = (a as usize, b as usize);
        line(
            &mut img,
            close.front(&neutral[a]),
            close.front(&neutral[b]),
            NEUTRAL,
            w,
            w,
        );
    }
    for &(a, b) in edges {
        let (a, b) = (a as usize, b as usize);
        let c = ramp(0.5 * (colour[a] + colour[b]));
        line(
            &mut img,
            full.front(&posed[a]),
            full.front(&posed[b]),
            c,
            0.0,
            w,
        );
        line(
            &mut img,
            close.front(&posed[a]),
            close.front(&posed[b]),
            c,
            w,
            w,
        );
        line(
            &mut img,
            full.side(&posed[a]),
            full.side(&posed[b]),
            c,
            2.0 * w,
            w,
        );
    }
    for y in 0..PANEL_H {
        for k in 1..3 {
            img.put_pixel(k * PANEL_W, y, Rgb([200, 200, 200]));
        }
    }
    img
}

/// Writes `<name>.png` for every blendshape (at weight 1) and jaw preset (at 1), and
/// `jaw_weights.png`; returns the files with each shape's largest displacement in metres.
pub fn write_pictures(rig: &Rig, out: &Path) -> Result<Vec<(PathBuf, f64)>, RigError> {
    std::fs::create_dir_all(out).map_err(|error| RigError::Io {
        path: out.to_path_buf(),
        error,
    })?;
    let edges = edges_of(rig, |s| s == Surface::Skin);
    let mut settings: Vec<String> = rig.blendshape_names().to_vec();
    settings.extend(rig.jaw_presets().iter().map(|j| j.name.clone()));
    let bar = crate::progress::bar(settings.len() as u64 + 1, "pictures");
    let mut written = Vec::new();
    let save = |img: RgbImage, name: &str| -> Result<PathBuf, RigError> {
        let path = out.join(format!("{name}.png"));
        let file = std::fs::File::create(&path).map_err(|error| RigError::Io {
            path: path.clone(),
            error,
        })?;
        let encoder = PngEncoder::new_with_quality(
            std::io::BufWriter::new(file),
            CompressionType::Best,
            FilterType::Adaptive,
        );
        img.write_with_encoder(encoder)
            .map_err(|e| RigError::file(&path, format!("cannot write PNG: {e}")))?;
        Ok(path)
    };
    let neutral = rig.neutral();
    let weights = &rig.jaw().weights;
    let img = picture(rig, neutral, weights, &edges);
    written.push((save(img, "jaw_weights")?, 0.0));
    bar.inc(1);
    for name in settings {
        let params = rig.apply_settings(
            &RigParams::neutral(rig.blendshapes().len()),
            &[(name.as_str(), 1.0)],
        )?;
        let posed = rig.evaluate_rig_frame(&params)?;
        let disp: Vec<f64> = posed
            .iter()
            .zip(neutral)
            .map(|(a, b)| (a - b).norm())
            .collect();
        let max = disp.iter().copied().fold(0.0, f64::max);
        let colour: Vec<f64> = disp
            .iter()
            .map(|d| if max > 0.0 { d / max } else { 0.0 })
            .collect();
        let img = picture(rig, &posed, &colour, &edges);
        written.push((save(img, &name)?, max));
        bar.inc(1);
    }
    // The mouth interior and teeth (coloured) inside the skin (dark) with the jaw open.
    if rig.parts().iter().any(|p| p.surface != Surface::Skin)
        && rig.jaw_presets().iter().any(|j| j.name == "jaw_open")
    {
        let params = rig.apply_settings(
            &RigParams::neutral(rig.blendshapes().len()),
            &[("jaw_open", 1.0)],
        )?;
        let posed = rig.evaluate_rig_frame(&params)?;
        let mut colour = vec![0.0; rig.num_vertices()];
        for part in rig.parts().iter().filter(|p| p.surface != Surface::Skin) {
            let c = if part.surface == Surface::Teeth {
                1.0
            } else {
                0.6
            };
            for t in &rig.triangles()[part.triangles.clone()] {
                for &v in t {
                    colour[v as usize] = c;
                }
            }
        }
        let img = picture(rig, &posed, &colour, &edges_of(rig, |_| true));
        written.push((save(img, "mouth_interior")?, 0.0));
    }
    bar.finish_and_clear();
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rig::test_rigs::small_rig;

    #[test]
    fn pictures_show_the_displacement() {
        let rig = small_rig();
        let d = tempfile::tempdir().unwrap();
        let files = write_pictures(&rig, d.path()).unwrap();
        assert_eq!(files.len(), 1 + 3 + rig.jaw_presets().len());
        let (path, max) = &files[1];
        assert!(*max > 0.001);
        let img = image::open(path).unwrap().to_rgb8();
        assert_eq!(img.dimensions(), (3 * PANEL_W, PANEL_H));
        // The jaw-weight picture of a rig with weights 0..1 is coloured in every panel; a shape's
        // close-up holds the neutral's grey under the coloured shape.
        let count = |x0: u32, f: &dyn Fn([u8; 3]) -> bool| {
            (x0 + 1..x0 + PANEL_W)
                .flat_map(|x| (0..PANEL_H).map(move |y| (x, y)))
                .filter(|&(x, y)| f(img.get_pixel(x, y).0))
                .count()
        };
        let coloured = |p: [u8; 3]| p[0].abs_diff(p[2]) > 30;
        let grey = |p: [u8; 3]| p[0] == p[1] && p[1] == p[2] && p[0] < 230;
        for panel in 0..3 {
            assert!(count(panel * PANEL_W, &coloured) > 50, "panel {panel}");
        }
        assert!(count(PANEL_W, &grey) > 50, "the close-up shows the neutral");
    }
}
