//! Landmark networks behind one trait, the heatmap soft-argmax of Bao et al. (Eq. 3), and the
//! chain from a plate to plate-pixel landmarks and their derivatives along plate tangent images:
//! `d landmark = J_uncrop · dN/dcrop · S · T` with the crop held fixed (dD/dF = 0).
//! Frames: docs/conventions.md, section "Crops and landmarks".

use super::crop::{Border, CropError, FaceCrop, FloatImage};

/// Landmarks of one crop, in crop pixels (pixel centres at integers).
#[derive(Clone, Debug, PartialEq)]
pub struct CropLandmarks {
    pub points: Vec<[f64; 2]>,
    /// Relative depth in crop pixels, where the network gives one.
    pub z: Option<Vec<f64>>,
    /// Probability that the crop holds a face, where the network gives one.
    pub presence: Option<f64>,
}

/// Landmarks and their directional derivatives along P tangent crops.
#[derive(Clone, Debug)]
pub struct CropLandmarksJvp {
    pub value: CropLandmarks,
    /// `d_points[k][i]`: derivative of point i along tangent k, crop pixels per unit of pixel value.
    pub d_points: Vec<Vec<[f64; 2]>>,
}

/// A landmark network on square RGB crops with pixel values 0..255.
pub trait LandmarkNetwork {
    fn name(&self) -> &str;
    /// Side of the square input crop in pixels.
    fn input_size(&self) -> usize;
    /// How the crop is padded where it leaves the plate.
    fn border(&self) -> Border {
        Border::Replicate
    }
    fn run(&self, crop: &FloatImage) -> anyhow::Result<CropLandmarks>;
    /// Forward-mode derivative along tangent crops (same size and units as `crop`).
    fn jvp(&self, crop: &FloatImage, tangents: &[FloatImage]) -> anyhow::Result<CropLandmarksJvp>;
}

/// Landmarks of one face in plate pixels.
#[derive(Clone, Debug)]
pub struct PlateLandmarks {
    pub crop: FaceCrop,
    pub points: Vec<[f64; 2]>,
    /// Relative depth scaled to plate pixels.
    pub z: Option<Vec<f64>>,
    pub presence: Option<f64>,
}

/// Resamples `plate` into the network's crop.
pub fn crop_for(
    net: &dyn LandmarkNetwork,
    plate: &FloatImage,
    crop: &FaceCrop,
) -> Result<FloatImage, CropError> {
    crop.resampler(
        plate.width,
        plate.height,
        plate.channels,
        net.input_size(),
        net.border(),
    )?
    .apply(plate)
}

fn uncrop_all(crop: &FaceCrop, size: usize, lm: CropLandmarks) -> PlateLandmarks {
    let m = crop.crop_to_plate(size);
    PlateLandmarks {
        crop: *crop,
        points: lm.points.iter().map(|&p| m.apply(p)).collect(),
        z: lm.z.map(|z| z.iter().map(|v| v * m.scale).collect()),
        presence: lm.presence,
    }
}

/// Runs `net` on the crop of `plate` and maps its landmarks back to plate pixels.
pub fn landmarks_in_plate(
    net: &dyn LandmarkNetwork,
    plate: &FloatImage,
    crop: &FaceCrop,
) -> anyhow::Result<PlateLandmarks> {
    let c = crop_for(net, plate, crop)?;
    Ok(uncrop_all(crop, net.input_size(), net.run(&c)?))
}

/// Plate landmarks and their derivatives along plate-sized tangent images
/// (`d_points[k][i]` in plate pixels per unit of pixel value). The crop stays fixed.
pub fn landmarks_jvp_in_plate(
    net: &dyn LandmarkNetwork,
    plate: &FloatImage,
    crop: &FaceCrop,
    tangents: &[FloatImage],
) -> anyhow::Result<(PlateLandmarks, Vec<Vec<[f64; 2]>>)> {
    let size = net.input_size();
    let s = crop.resampler(
        plate.width,
        plate.height,
        plate.channels,
        size,
        net.border(),
    )?;
    let c = s.apply(plate)?;
    let tc = tangents
        .iter()
        .map(|t| s.apply(t))
        .collect::<Result<Vec<_>, _>>()?;
    let jvp = net.jvp(&c, &tc)?;
    let j = crop.crop_to_plate(size).jacobian();
    let d = jvp
        .d_points
        .iter()
        .map(|dk| {
            dk.iter()
                .map(|d| {
                    [
                        j[0][0] * d[0] + j[0][1] * d[1],
                        j[1][0] * d[0] + j[1][1] * d[1],
                    ]
                })
                .collect()
        })
        .collect();
    Ok((uncrop_all(crop, size, jvp.value), d))
}

/// One soft-argmax location in heatmap cells (cell centres at integers) with its derivative
/// with respect to the heatmap values of the patch it used.
#[derive(Clone, Debug, PartialEq)]
pub struct SoftArgmax {
    pub xy: [f64; 2],
    /// Flat heatmap indices `y * width + x` of the patch cells (up to 9; fewer at the border).
    pub cells: Vec<usize>,
    /// `d xy / d H[cells[j]]`.
    pub grad: Vec<[f64; 2]>,
}

/// Bao et al. Eq. 3: the softmax(beta H)-weighted mean of the cell positions in the 3x3 patch
/// around the heatmap's argmax. The argmax is held fixed for the derivative
/// `d x / d H_j = beta w_j (x_j - x)`, where `w` are the softmax weights.
pub fn soft_argmax(heatmap: &[f32], width: usize, height: usize, beta: f64) -> SoftArgmax {
    let h: Vec<f64> = heatmap.iter().map(|&v| v as f64).collect();
    soft_argmax_f64(&h, width, height, beta)
}

/// [`soft_argmax`] on a float64 heatmap.
pub fn soft_argmax_f64(heatmap: &[f64], width: usize, height: usize, beta: f64) -> SoftArgmax {
    let (mut best, mut best_v) = (0usize, f64::NEG_INFINITY);
    for (i, &v) in heatmap.iter().enumerate().take(width * height) {
        if v > best_v {
            best = i;
            best_v = v;
        }
    }
    let (bx, by) = ((best % width) as i64, (best / width) as i64);
    let mut cells = Vec::with_capacity(9);
    let mut pos = Vec::with_capacity(9);
    for dy in -1..=1 {
        for dx in -1..=1 {
            let (x, y) = (bx + dx, by + dy);
            if x >= 0 && y >= 0 && x < width as i64 && y < height as i64 {
                cells.push(y as usize * width + x as usize);
                pos.push([x as f64, y as f64]);
            }
        }
    }
    // Subtract the maximum before exponentiating: same weights, no overflow at beta = 50.
    let m = best_v;
    let e: Vec<f64> = cells
        .iter()
        .map(|&c| (beta * (heatmap[c] - m)).exp())
        .collect();
    let total: f64 = e.iter().sum();
    let w: Vec<f64> = e.iter().map(|v| v / total).collect();
    let mut xy = [0.0; 2];
    for (wi, p) in w.iter().zip(&pos) {
        xy[0] += wi * p[0];
        xy[1] += wi * p[1];
    }
    let grad = w
        .iter()
        .zip(&pos)
        .map(|(wi, p)| [beta * wi * (p[0] - xy[0]), beta * wi * (p[1] - xy[1])])
        .collect();
    SoftArgmax { xy, cells, grad }
}

/// Heatmap cells to crop pixels: cell centre `h` covers `crop/heatmap` crop pixels (x4 for
/// 3D-FAN's 64 cells over a 256 crop), so it sits at `(h + 0.5) * scale - 0.5`.
pub fn heatmap_to_crop(h: [f64; 2], heatmap_size: usize, crop_size: usize) -> [f64; 2] {
    let s = crop_size as f64 / heatmap_size as f64;
    [(h[0] + 0.5) * s - 0.5, (h[1] + 0.5) * s - 0.5]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn blob(w: usize, h: usize, cx: f64, cy: f64, sigma: f64) -> Vec<f32> {
        (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as f64, (i / w) as f64);
                (-((x - cx).powi(2) + (y - cy).powi(2)) / (2.0 * sigma * sigma)).exp() as f32
            })
            .collect()
    }

    #[test]
    fn soft_argmax_is_subcell_and_symmetric() {
        let h = blob(16, 16, 7.0, 9.0, 1.5);
        let s = soft_argmax(&h, 16, 16, 50.0);
        assert_eq!(s.cells.len(), 9);
        assert!((s.xy[0] - 7.0).abs() < 1e-9 && (s.xy[1] - 9.0).abs() < 1e-9);
        // shifted blob: estimate moves toward the true centre, stays inside the patch
        let h = blob(16, 16, 7.3, 8.8, 1.5);
        let s = soft_argmax(&h, 16, 16, 50.0);
        assert!(s.xy[0] > 7.0 && s.xy[0] < 7.5, "{:?}", s.xy);
        assert!(s.xy[1] < 9.0 && s.xy[1] > 8.5, "{:?}", s.xy);
        // at the corner only 4 cells exist
        let h = blob(16, 16, 0.0, 0.0, 1.0);
        assert_eq!(soft_argmax(&h, 16, 16, 50.0).cells.len(), 4);
    }

    #[test]
    fn soft_argmax_derivative_matches_central_differences() {
        let (w, hh) = (12, 10);
        let h = blob(w, hh, 5.4, 4.7, 1.2);
        let s = soft_argmax(&h, w, hh, 50.0);
        let h64: Vec<f64> = h.iter().map(|&v| v as f64).collect();
        for (j, &c) in s.cells.iter().enumerate() {
            let eps = 1e-6;
            let mut p = h64.clone();
            let mut m = h64.clone();
            p[c] += eps;
            m[c] -= eps;
            let a = soft_argmax_f64(&p, w, hh, 50.0).xy;
            let b = soft_argmax_f64(&m, w, hh, 50.0).xy;
            for r in 0..2 {
                let fd = (a[r] - b[r]) / (2.0 * eps);
                assert!(
                    (fd - s.grad[j][r]).abs() < 1e-6 * (1.0 + fd.abs()),
                    "cell {c} axis {r}: {fd} vs {}",
                    s.grad[j][r]
                );
            }
        }
        // a derivative that is not trivially zero
        assert!(s.grad.iter().any(|g| g[0].abs() > 0.1));
    }

    #[test]
    fn heatmap_cells_map_to_crop_pixel_centres() {
        assert_eq!(heatmap_to_crop([0.0, 0.0], 64, 256), [1.5, 1.5]);
        assert_eq!(heatmap_to_crop([63.0, 31.5], 64, 256), [253.5, 127.5]);
    }
}
