//! Landmark networks behind one trait, the heatmap soft-argmax of Bao et al. (Eq. 3), and the
//! chain from a plate to plate-pixel landmarks and their derivatives along plate tangent images:
//! `d landmark = J_uncrop · dN/dcrop · S · T` with the crop held fixed (dD/dF = 0).
//! Frames: docs/conventions.md, section "Crops and landmarks".
//!
//! Over 700 lines because its unit tests live here (they use the private helpers); the code
//! is one stage and under 700 lines on its own.

use std::path::PathBuf;

use thiserror::Error;

use super::crop::{Border, CropError, FaceCrop, FloatImage};
use super::tensor::{EngineError, Tensor, TensorEngine, check_interface};

#[derive(Debug, Error)]
pub enum LandmarkError {
    #[error(transparent)]
    Crop(#[from] CropError),
    #[error(transparent)]
    Engine(#[from] EngineError),
    #[error("{model}: {detail}")]
    Model { model: String, detail: String },
}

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
    fn run(&self, crop: &FloatImage) -> Result<CropLandmarks, LandmarkError>;
    /// Forward-mode derivative along tangent crops (same size and units as `crop`).
    fn jvp(
        &self,
        crop: &FloatImage,
        tangents: &[FloatImage],
    ) -> Result<CropLandmarksJvp, LandmarkError>;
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
) -> Result<PlateLandmarks, LandmarkError> {
    let c = crop_for(net, plate, crop)?;
    Ok(uncrop_all(crop, net.input_size(), net.run(&c)?))
}

/// `[k][i]`: derivative of point i along tangent k.
pub type PointTangents = Vec<Vec<[f64; 2]>>;

/// Plate landmarks and their derivatives along plate-sized tangent images
/// (`d_points[k][i]` in plate pixels per unit of pixel value). The crop stays fixed.
pub fn landmarks_jvp_in_plate(
    net: &dyn LandmarkNetwork,
    plate: &FloatImage,
    crop: &FaceCrop,
    tangents: &[FloatImage],
) -> Result<(PlateLandmarks, PointTangents), LandmarkError> {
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

/// Memory layout of a network's image input.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Layout {
    Nhwc,
    Nchw,
}

/// A crop (HWC, 0..255) as a batch-1 tensor with 0..255 mapped to `range`; with
/// `offset = false` only the scale applies (tangent images).
pub fn crop_tensor(img: &FloatImage, layout: Layout, range: (f32, f32), offset: bool) -> Tensor {
    let scale = (range.1 - range.0) / 255.0;
    let lo = if offset { range.0 } else { 0.0 };
    let (w, h, c) = (img.width, img.height, img.channels);
    let mut data = Vec::with_capacity(w * h * c);
    match layout {
        Layout::Nhwc => data.extend(img.data.iter().map(|v| lo + scale * v)),
        Layout::Nchw => {
            for ch in 0..c {
                data.extend((0..w * h).map(|i| lo + scale * img.data[i * c + ch]));
            }
        }
    }
    let shape = match layout {
        Layout::Nhwc => vec![1, h, w, c],
        Layout::Nchw => vec![1, c, h, w],
    };
    Tensor { shape, data }
}

/// Stacks tangent crops into a `[P, ...]` tangent tensor.
pub fn tangent_tensor(
    ts: &[FloatImage],
    layout: Layout,
    range: (f32, f32),
) -> Result<Tensor, LandmarkError> {
    let Some(first) = ts.first() else {
        return Err(LandmarkError::Model {
            model: "jvp".into(),
            detail: "a JVP needs at least one tangent image".into(),
        });
    };
    let one = crop_tensor(first, layout, range, false);
    let mut shape = one.shape.clone();
    shape[0] = ts.len();
    let mut data = one.data;
    for t in &ts[1..] {
        if (t.width, t.height, t.channels) != (first.width, first.height, first.channels) {
            return Err(CropError::ShapeMismatch {
                what: "tangent image",
                got_w: t.width,
                got_h: t.height,
                got_c: t.channels,
                want_w: first.width,
                want_h: first.height,
                want_c: first.channels,
            }
            .into());
        }
        data.extend(crop_tensor(t, layout, range, false).data);
    }
    Ok(Tensor { shape, data })
}

fn model_err(model: &str, detail: String) -> LandmarkError {
    LandmarkError::Model {
        model: model.into(),
        detail,
    }
}

/// Side of FaceMesh's input crop and its landmark count.
pub const FACEMESH_SIZE: usize = 192;
pub const FACEMESH_POINTS: usize = 468;

/// MediaPipe FaceMesh as a [`LandmarkNetwork`]: 468 points by coordinate regression (x, y used;
/// z and face presence exposed). Input NHWC RGB 0..1; outputs 1404 coordinates in the edge
/// convention and a presence logit (docs/conventions.md, "Network inputs").
pub struct FaceMeshLandmarks<E: TensorEngine> {
    pub engine: E,
    landmarks_ix: usize,
    presence_ix: usize,
}

impl<E: TensorEngine> FaceMeshLandmarks<E> {
    pub fn new(engine: E) -> Result<Self, LandmarkError> {
        let input = [1, FACEMESH_SIZE, FACEMESH_SIZE, 3];
        let ix = check_interface(&engine, "FaceMesh", &input, &[3 * FACEMESH_POINTS, 1])
            .map_err(|detail| model_err(engine.name(), detail))?;
        Ok(FaceMeshLandmarks {
            engine,
            landmarks_ix: ix[0],
            presence_ix: ix[1],
        })
    }

    pub fn input_tensor(&self, crop: &FloatImage) -> Tensor {
        crop_tensor(crop, Layout::Nhwc, (0.0, 1.0), true)
    }

    fn landmarks(&self, outs: &[Tensor]) -> CropLandmarks {
        let lm = &outs[self.landmarks_ix].data;
        let logit = outs[self.presence_ix].data[0] as f64;
        CropLandmarks {
            points: lm
                .chunks_exact(3)
                .map(|p| [p[0] as f64 - 0.5, p[1] as f64 - 0.5])
                .collect(),
            z: Some(lm.chunks_exact(3).map(|p| p[2] as f64).collect()),
            presence: Some(1.0 / (1.0 + (-logit).exp())),
        }
    }
}

impl<E: TensorEngine> LandmarkNetwork for FaceMeshLandmarks<E> {
    fn name(&self) -> &str {
        "FaceMesh"
    }
    fn input_size(&self) -> usize {
        FACEMESH_SIZE
    }
    fn run(&self, crop: &FloatImage) -> Result<CropLandmarks, LandmarkError> {
        let outs = self.engine.forward(&self.input_tensor(crop))?;
        Ok(self.landmarks(&outs))
    }
    fn jvp(
        &self,
        crop: &FloatImage,
        tangents: &[FloatImage],
    ) -> Result<CropLandmarksJvp, LandmarkError> {
        let t = tangent_tensor(tangents, Layout::Nhwc, (0.0, 1.0))?;
        let j = self.engine.jvp(&self.input_tensor(crop), &t)?;
        let d = &j.tangents[self.landmarks_ix];
        let d_points = (0..tangents.len())
            .map(|k| {
                d.batch_entry(k)
                    .chunks_exact(3)
                    .map(|p| [p[0] as f64, p[1] as f64])
                    .collect()
            })
            .collect();
        Ok(CropLandmarksJvp {
            value: self.landmarks(&j.outputs),
            d_points,
        })
    }
}

/// Where a heatmap landmark network comes from and how it is fed. Defaults follow a 3D-FAN
/// export: RGB 0..1 input, beta = 50 (Bao et al. Eq. 3).
#[derive(Clone, Debug, serde::Deserialize, serde::Serialize)]
pub struct HeatmapConfig {
    pub onnx: PathBuf,
    /// Network input values for pixel values 0 and 255.
    #[serde(default = "default_range")]
    pub input_range: (f32, f32),
    /// Softmax sharpness of the soft-argmax.
    #[serde(default = "default_beta")]
    pub beta: f64,
}

fn default_range() -> (f32, f32) {
    (0.0, 1.0)
}
fn default_beta() -> f64 {
    50.0
}

impl HeatmapConfig {
    pub fn new(onnx: impl Into<PathBuf>) -> Self {
        HeatmapConfig {
            onnx: onnx.into(),
            input_range: default_range(),
            beta: default_beta(),
        }
    }
}

/// A heatmap landmark network (3D-FAN style: input `[1,3,S,S]` or `[1,S,S,3]`, first output
/// heatmaps `[1,K,H,H]`), decoded by the 3x3 soft-argmax and rescaled from cells to crop pixels.
/// Its JVP chains `d soft-argmax/dH · dH/dx · T`.
pub struct HeatmapLandmarks<E: TensorEngine> {
    pub engine: E,
    pub config: HeatmapConfig,
    layout: Layout,
    input_size: usize,
    /// (landmarks, heatmap side)
    heatmaps: (usize, usize),
}

impl<E: TensorEngine> HeatmapLandmarks<E> {
    pub fn new(engine: E, config: HeatmapConfig) -> Result<Self, LandmarkError> {
        let name = engine.name().to_string();
        let s = engine.input_shape();
        let (layout, size) = match s.as_slice() {
            [1, 3, h, w] if h == w => (Layout::Nchw, *h),
            [1, h, w, 3] if h == w => (Layout::Nhwc, *h),
            _ => {
                return Err(model_err(
                    &name,
                    format!("input {s:?} is not a square RGB image [1,3,S,S] or [1,S,S,3]"),
                ));
            }
        };
        let outs = engine.output_shapes();
        let (k, hh) = match outs.first().map(|v| v.as_slice()) {
            Some([1, k, hh, hw]) if hh == hw && *hh > 0 && size % hh == 0 => (*k, *hh),
            o => {
                return Err(model_err(
                    &name,
                    format!(
                        "first output {o:?} is not square heatmaps [1,K,H,H] tiling the {size}x{size} input"
                    ),
                ));
            }
        };
        Ok(HeatmapLandmarks {
            engine,
            config,
            layout,
            input_size: size,
            heatmaps: (k, hh),
        })
    }

    pub fn input_tensor(&self, crop: &FloatImage) -> Tensor {
        crop_tensor(crop, self.layout, self.config.input_range, true)
    }

    /// Crop pixels per heatmap cell (4 for 3D-FAN).
    pub fn cell_size(&self) -> f64 {
        self.input_size as f64 / self.heatmaps.1 as f64
    }

    /// Soft-argmax of every heatmap, in crop pixels, with its patch gradients (in cells).
    pub fn decode(&self, heatmaps: &[f32]) -> Vec<([f64; 2], SoftArgmax)> {
        let (k, h) = self.heatmaps;
        (0..k)
            .map(|i| {
                let s = soft_argmax(
                    &heatmaps[i * h * h..(i + 1) * h * h],
                    h,
                    h,
                    self.config.beta,
                );
                (heatmap_to_crop(s.xy, h, self.input_size), s)
            })
            .collect()
    }
}

impl<E: TensorEngine> LandmarkNetwork for HeatmapLandmarks<E> {
    fn name(&self) -> &str {
        self.engine.name()
    }
    fn input_size(&self) -> usize {
        self.input_size
    }
    fn run(&self, crop: &FloatImage) -> Result<CropLandmarks, LandmarkError> {
        let outs = self.engine.forward(&self.input_tensor(crop))?;
        Ok(CropLandmarks {
            points: self
                .decode(&outs[0].data)
                .into_iter()
                .map(|(p, _)| p)
                .collect(),
            z: None,
            presence: None,
        })
    }
    fn jvp(
        &self,
        crop: &FloatImage,
        tangents: &[FloatImage],
    ) -> Result<CropLandmarksJvp, LandmarkError> {
        let t = tangent_tensor(tangents, self.layout, self.config.input_range)?;
        let j = self.engine.jvp(&self.input_tensor(crop), &t)?;
        let decoded = self.decode(&j.outputs[0].data);
        let cells = self.heatmaps.1 * self.heatmaps.1;
        let cell = self.cell_size();
        let d_points = (0..tangents.len())
            .map(|p| {
                let dh = j.tangents[0].batch_entry(p);
                decoded
                    .iter()
                    .enumerate()
                    .map(|(i, (_, s))| {
                        let mut d = [0.0; 2];
                        for (c, g) in s.cells.iter().zip(&s.grad) {
                            let v = dh[i * cells + c] as f64;
                            d[0] += g[0] * v * cell;
                            d[1] += g[1] * v * cell;
                        }
                        d
                    })
                    .collect()
            })
            .collect();
        Ok(CropLandmarksJvp {
            value: CropLandmarks {
                points: decoded.into_iter().map(|(p, _)| p).collect(),
                z: None,
                presence: None,
            },
            d_points,
        })
    }
}

/// Loaders for the tract engine.
impl FaceMeshLandmarks<super::engine::Network> {
    /// The pinned FaceMesh from the store (fetched by `facesolve models fetch`).
    pub fn load(store: &super::store::ModelStore) -> Result<Self, LandmarkError> {
        let net = super::engine::Network::from_store(store, super::store::ModelId::FaceMesh)
            .map_err(|e| model_err("FaceMesh", e.to_string()))?;
        Self::new(net)
    }
}

impl HeatmapLandmarks<super::engine::Network> {
    /// The configured ONNX model, linearised into the store's cache on first use.
    pub fn load(
        store: &super::store::ModelStore,
        config: HeatmapConfig,
    ) -> Result<Self, LandmarkError> {
        let net = super::engine::Network::from_onnx(store, &config.onnx)
            .map_err(|e| model_err(&config.onnx.display().to_string(), e.to_string()))?;
        Self::new(net, config)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::networks::tensor::TensorJvp;

    /// A heatmap network with known derivatives: NCHW [1,3,16,16] -> [1,3,4,4], each cell the
    /// square of its 4x4 block mean of one colour channel.
    struct BlockSquares;

    fn block_means(x: &[f32]) -> Vec<f64> {
        let mut m = vec![0.0; 3 * 16];
        for c in 0..3 {
            for y in 0..16 {
                for xx in 0..16 {
                    m[c * 16 + (y / 4) * 4 + xx / 4] += x[(c * 16 + y) * 16 + xx] as f64 / 16.0;
                }
            }
        }
        m
    }

    impl TensorEngine for BlockSquares {
        fn name(&self) -> &str {
            "block-squares"
        }
        fn input_shape(&self) -> Vec<usize> {
            vec![1, 3, 16, 16]
        }
        fn output_shapes(&self) -> Vec<Vec<usize>> {
            vec![vec![1, 3, 4, 4]]
        }
        fn forward(&self, x: &Tensor) -> Result<Vec<Tensor>, EngineError> {
            let m = block_means(&x.data);
            Ok(vec![Tensor {
                shape: vec![1, 3, 4, 4],
                data: m.iter().map(|v| (v * v) as f32).collect(),
            }])
        }
        fn jvp(&self, x: &Tensor, t: &Tensor) -> Result<TensorJvp, EngineError> {
            let m = block_means(&x.data);
            let p = t.shape[0];
            let mut d = Vec::new();
            for k in 0..p {
                let mt = block_means(t.batch_entry(k));
                d.extend(m.iter().zip(&mt).map(|(a, b)| (2.0 * a * b) as f32));
            }
            Ok(TensorJvp {
                outputs: self.forward(x)?,
                tangents: vec![Tensor {
                    shape: vec![p, 3, 4, 4],
                    data: d,
                }],
            })
        }
    }

    fn plate(seed: f32) -> FloatImage {
        let mut img = FloatImage::zeros(40, 30, 3);
        for (i, v) in img.data.iter_mut().enumerate() {
            let (x, y, c) = (((i / 3) % 40) as f32, ((i / 3) / 40) as f32, (i % 3) as f32);
            let blob =
                (-((x - 14.0 - 4.0 * c).powi(2) + (y - 12.0 - 2.0 * c).powi(2)) / 20.0).exp();
            *v = 40.0 + 200.0 * blob + 5.0 * (0.7 * x + 0.3 * y + seed + c).sin();
        }
        img
    }

    #[test]
    fn heatmap_chain_matches_central_differences_in_plate_pixels() {
        let net = HeatmapLandmarks::new(BlockSquares, HeatmapConfig::new("block-squares")).unwrap();
        assert_eq!((net.input_size(), net.cell_size()), (16, 4.0));
        let crop = FaceCrop {
            centre: [17.0, 14.0],
            size: 18.0,
            roll: 0.15,
        };
        let img = plate(0.0);
        let tangents = [plate(1.0), plate(2.5)];
        let (lm, d) = landmarks_jvp_in_plate(&net, &img, &crop, &tangents).unwrap();
        let plain = landmarks_in_plate(&net, &img, &crop).unwrap();
        assert_eq!(lm.points, plain.points);
        // f32 plates: a step large enough over rounding, small enough for the softmax curvature
        let h = 0.01f32;
        let mut moved = 0.0f64;
        for (k, t) in tangents.iter().enumerate() {
            let shifted = |sign: f32| {
                let mut p = img.clone();
                for (a, b) in p.data.iter_mut().zip(&t.data) {
                    *a += sign * h * b;
                }
                landmarks_in_plate(&net, &p, &crop).unwrap().points
            };
            let (a, b) = (shifted(1.0), shifted(-1.0));
            for i in 0..3 {
                for r in 0..2 {
                    let fd = (a[i][r] - b[i][r]) / (2.0 * h as f64);
                    moved = moved.max(fd.abs());
                    assert!(
                        (fd - d[k][i][r]).abs() < 1e-3 * (1.0 + fd.abs()),
                        "tangent {k} point {i} axis {r}: {fd} vs {}",
                        d[k][i][r]
                    );
                }
            }
        }
        assert!(moved > 1e-3, "the tangents should move the landmarks");
    }

    #[test]
    fn heatmap_wrapper_rejects_non_heatmap_models() {
        struct Flat;
        impl TensorEngine for Flat {
            fn name(&self) -> &str {
                "flat"
            }
            fn input_shape(&self) -> Vec<usize> {
                vec![1, 3, 16, 16]
            }
            fn output_shapes(&self) -> Vec<Vec<usize>> {
                vec![vec![1, 10]]
            }
            fn forward(&self, _: &Tensor) -> Result<Vec<Tensor>, EngineError> {
                unreachable!("rejected at construction")
            }
            fn jvp(&self, _: &Tensor, _: &Tensor) -> Result<TensorJvp, EngineError> {
                unreachable!("rejected at construction")
            }
        }
        let e = HeatmapLandmarks::new(Flat, HeatmapConfig::new("flat"))
            .err()
            .unwrap();
        assert!(
            e.to_string().contains("flat") && e.to_string().contains("heatmaps"),
            "{e}"
        );
        assert!(FaceMeshLandmarks::new(Flat).is_err());
    }

    #[test]
    fn crop_tensor_layouts_and_ranges() {
        let img = FloatImage::new(2, 1, 3, vec![0.0, 51.0, 255.0, 102.0, 153.0, 204.0]).unwrap();
        let a = crop_tensor(&img, Layout::Nhwc, (-1.0, 1.0), true);
        assert_eq!(a.shape, vec![1, 1, 2, 3]);
        assert!((a.data[2] - 1.0).abs() < 1e-6 && (a.data[0] + 1.0).abs() < 1e-6);
        let b = crop_tensor(&img, Layout::Nchw, (0.0, 1.0), true);
        assert_eq!(b.shape, vec![1, 3, 1, 2]);
        assert!((b.data[1] - 0.4).abs() < 1e-6); // channel 0, pixel 1
        let t = tangent_tensor(&[img.clone(), img], Layout::Nchw, (-1.0, 1.0)).unwrap();
        assert_eq!(t.shape, vec![2, 3, 1, 2]);
        assert!((t.data[0]).abs() < 1e-6); // no offset for tangents
        assert!(tangent_tensor(&[], Layout::Nhwc, (0.0, 1.0)).is_err());
    }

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
