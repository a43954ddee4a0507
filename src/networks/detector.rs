//! BlazeFace short-range decoding: SSD anchors, box and keypoint decoding, score threshold and
//! MediaPipe's weighted non-maximum suppression. The network itself runs in the engine; this
//! module turns its raw tensors (regressors 896x16, classificators 896x1) into detections.
//!
//! Coordinates here are normalised to the 128x128 detector input, 0 at the left/top edge and 1
//! at the right/bottom edge (MediaPipe's convention); `Detection::to_plate` maps them to plate
//! pixels (see docs/conventions.md, section "Crops and landmarks").

use thiserror::Error;

use super::crop::{Border, CropError, FaceCrop, FloatImage, Similarity2};
use super::tensor::{EngineError, Tensor, TensorEngine, check_interface};

/// Detector input side in pixels.
pub const INPUT_SIZE: usize = 128;
/// Number of SSD anchors of the short-range model.
pub const NUM_ANCHORS: usize = 896;
/// Values per anchor in the regressor output: box (4) and 6 keypoints (x, y).
pub const NUM_COORDS: usize = 16;
/// Keypoints per detection, in MediaPipe's order.
pub const NUM_KEYPOINTS: usize = 6;

/// Keypoint indices of a BlazeFace detection (the subject's right eye is on the image's left).
pub mod keypoint {
    pub const RIGHT_EYE: usize = 0;
    pub const LEFT_EYE: usize = 1;
    pub const NOSE_TIP: usize = 2;
    pub const MOUTH_CENTRE: usize = 3;
    pub const RIGHT_EAR_TRAGION: usize = 4;
    pub const LEFT_EAR_TRAGION: usize = 5;
}

#[derive(Debug, Error)]
pub enum DetectorError {
    #[error(transparent)]
    Crop(#[from] CropError),
    #[error(transparent)]
    Engine(#[from] EngineError),
    #[error("{model}: {detail}")]
    Model { model: String, detail: String },
    #[error("detector output has {got} values, expected {expected} ({what})")]
    BadOutputSize {
        what: &'static str,
        got: usize,
        expected: usize,
    },
}

/// SSD anchor generation options, as MediaPipe's `SsdAnchorsCalculatorOptions`.
#[derive(Clone, Debug)]
pub struct AnchorOptions {
    pub input_size: usize,
    pub min_scale: f32,
    pub max_scale: f32,
    pub strides: Vec<usize>,
    pub aspect_ratios: Vec<f32>,
    pub anchor_offset: f32,
    pub interpolated_scale_aspect_ratio: f32,
    pub fixed_anchor_size: bool,
}

impl AnchorOptions {
    /// The options of mediapipe's face_detection_short_range graph.
    pub fn short_range() -> Self {
        AnchorOptions {
            input_size: INPUT_SIZE,
            min_scale: 0.148_437_5,
            max_scale: 0.75,
            strides: vec![8, 16, 16, 16],
            aspect_ratios: vec![1.0],
            anchor_offset: 0.5,
            interpolated_scale_aspect_ratio: 1.0,
            fixed_anchor_size: true,
        }
    }
}

/// One SSD anchor: centre and size, normalised to the detector input.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Anchor {
    pub x: f32,
    pub y: f32,
    pub w: f32,
    pub h: f32,
}

fn layer_scale(opts: &AnchorOptions, layer: usize) -> f32 {
    let n = opts.strides.len();
    if n == 1 {
        (opts.min_scale + opts.max_scale) * 0.5
    } else {
        opts.min_scale + (opts.max_scale - opts.min_scale) * layer as f32 / (n - 1) as f32
    }
}

/// Generates anchors as MediaPipe's SSD anchor calculator does: consecutive layers with the same
/// stride share one grid, and each cell holds the anchors of all of them (per layer: one per
/// aspect ratio plus one interpolated-scale anchor), cells in row-major order.
pub fn generate_anchors(opts: &AnchorOptions) -> Vec<Anchor> {
    let mut anchors = Vec::new();
    let mut layer = 0;
    while layer < opts.strides.len() {
        let stride = opts.strides[layer];
        let mut sizes: Vec<(f32, f32)> = Vec::new();
        let mut last = layer;
        while last < opts.strides.len() && opts.strides[last] == stride {
            let scale = layer_scale(opts, last);
            for &ar in &opts.aspect_ratios {
                let r = ar.sqrt();
                sizes.push((scale * r, scale / r));
            }
            if opts.interpolated_scale_aspect_ratio > 0.0 {
                let next = if last + 1 == opts.strides.len() {
                    1.0
                } else {
                    layer_scale(opts, last + 1)
                };
                let s = (scale * next).sqrt();
                let r = opts.interpolated_scale_aspect_ratio.sqrt();
                sizes.push((s * r, s / r));
            }
            last += 1;
        }
        let cells = opts.input_size.div_ceil(stride);
        for y in 0..cells {
            for x in 0..cells {
                for &(w, h) in &sizes {
                    let (w, h) = if opts.fixed_anchor_size {
                        (1.0, 1.0)
                    } else {
                        (w, h)
                    };
                    anchors.push(Anchor {
                        x: (x as f32 + opts.anchor_offset) / cells as f32,
                        y: (y as f32 + opts.anchor_offset) / cells as f32,
                        w,
                        h,
                    });
                }
            }
        }
        layer = last;
    }
    anchors
}

/// An axis-aligned box, normalised or in pixels depending on context.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BoundingBox {
    pub x0: f32,
    pub y0: f32,
    pub x1: f32,
    pub y1: f32,
}

impl BoundingBox {
    pub fn width(&self) -> f32 {
        self.x1 - self.x0
    }
    pub fn height(&self) -> f32 {
        self.y1 - self.y0
    }
    pub fn area(&self) -> f32 {
        self.width().max(0.0) * self.height().max(0.0)
    }
    pub fn centre(&self) -> [f32; 2] {
        [(self.x0 + self.x1) * 0.5, (self.y0 + self.y1) * 0.5]
    }
    pub fn iou(&self, other: &BoundingBox) -> f32 {
        let ix = (self.x1.min(other.x1) - self.x0.max(other.x0)).max(0.0);
        let iy = (self.y1.min(other.y1) - self.y0.max(other.y0)).max(0.0);
        let inter = ix * iy;
        let union = self.area() + other.area() - inter;
        if union <= 0.0 { 0.0 } else { inter / union }
    }
}

/// A face detection: score (probability after the sigmoid), box and keypoints.
#[derive(Clone, Debug, PartialEq)]
pub struct Detection {
    pub score: f32,
    pub bbox: BoundingBox,
    pub keypoints: [[f32; 2]; NUM_KEYPOINTS],
}

impl Detection {
    /// Maps a detection in normalised detector-input coordinates to plate pixels through the
    /// similarity `input_to_plate` taking detector-input pixel coordinates (pixel centres at
    /// integers) to plate pixels. The box is mapped by its corners and kept axis-aligned, which is
    /// exact for the letterbox (no rotation).
    pub fn to_plate(&self, input_to_plate: &Similarity2, input_size: usize) -> Detection {
        let s = input_size as f64;
        let map = |p: [f32; 2]| {
            let q = input_to_plate.apply([p[0] as f64 * s - 0.5, p[1] as f64 * s - 0.5]);
            [q[0] as f32, q[1] as f32]
        };
        // Box edges and keypoints are points of the same continuous frame, so both map alike.
        let a = map([self.bbox.x0, self.bbox.y0]);
        let b = map([self.bbox.x1, self.bbox.y1]);
        let mut keypoints = self.keypoints;
        for k in keypoints.iter_mut() {
            *k = map(*k);
        }
        Detection {
            score: self.score,
            bbox: BoundingBox {
                x0: a[0].min(b[0]),
                y0: a[1].min(b[1]),
                x1: a[0].max(b[0]),
                y1: a[1].max(b[1]),
            },
            keypoints,
        }
    }
}

/// Decoding options, as MediaPipe's `TensorsToDetectionsCalculatorOptions` for the short-range model.
#[derive(Clone, Debug)]
pub struct DecodeOptions {
    pub scale: f32,
    pub score_clipping: f32,
    pub min_score: f32,
    pub min_suppression_iou: f32,
}

impl Default for DecodeOptions {
    fn default() -> Self {
        DecodeOptions {
            scale: INPUT_SIZE as f32,
            score_clipping: 100.0,
            min_score: 0.5,
            min_suppression_iou: 0.3,
        }
    }
}

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// Decodes raw regressors (`anchors.len()` x 16, x/y/w/h order) and score logits into detections
/// above the score threshold, before suppression.
pub fn decode(
    regressors: &[f32],
    logits: &[f32],
    anchors: &[Anchor],
    opts: &DecodeOptions,
) -> Result<Vec<Detection>, DetectorError> {
    let n = anchors.len();
    if regressors.len() != n * NUM_COORDS {
        return Err(DetectorError::BadOutputSize {
            what: "regressors",
            got: regressors.len(),
            expected: n * NUM_COORDS,
        });
    }
    if logits.len() != n {
        return Err(DetectorError::BadOutputSize {
            what: "classificators",
            got: logits.len(),
            expected: n,
        });
    }
    let mut out = Vec::new();
    for (i, a) in anchors.iter().enumerate() {
        let logit = logits[i].clamp(-opts.score_clipping, opts.score_clipping);
        let score = sigmoid(logit);
        if score < opts.min_score {
            continue;
        }
        let r = &regressors[i * NUM_COORDS..(i + 1) * NUM_COORDS];
        let cx = r[0] / opts.scale * a.w + a.x;
        let cy = r[1] / opts.scale * a.h + a.y;
        let w = r[2] / opts.scale * a.w;
        let h = r[3] / opts.scale * a.h;
        let mut keypoints = [[0.0; 2]; NUM_KEYPOINTS];
        for (k, kp) in keypoints.iter_mut().enumerate() {
            kp[0] = r[4 + 2 * k] / opts.scale * a.w + a.x;
            kp[1] = r[5 + 2 * k] / opts.scale * a.h + a.y;
        }
        if w <= 0.0 || h <= 0.0 {
            continue;
        }
        out.push(Detection {
            score,
            bbox: BoundingBox {
                x0: cx - w * 0.5,
                y0: cy - h * 0.5,
                x1: cx + w * 0.5,
                y1: cy + h * 0.5,
            },
            keypoints,
        });
    }
    Ok(out)
}

/// MediaPipe's WEIGHTED non-maximum suppression: take the best remaining detection, gather every
/// remaining detection overlapping it by more than `min_iou` (itself included), and replace the
/// cluster by the score-weighted mean of its boxes and keypoints, keeping the best score.
pub fn weighted_nms(mut detections: Vec<Detection>, min_iou: f32) -> Vec<Detection> {
    detections.sort_by(|a, b| b.score.total_cmp(&a.score));
    let mut out = Vec::new();
    while !detections.is_empty() {
        let best = detections[0].clone();
        let (cluster, rest): (Vec<Detection>, Vec<Detection>) = detections
            .into_iter()
            .partition(|d| d.bbox.iou(&best.bbox) > min_iou || *d == best);
        detections = rest;
        let total: f32 = cluster.iter().map(|d| d.score).sum();
        let mut merged = Detection {
            score: best.score,
            bbox: BoundingBox {
                x0: 0.0,
                y0: 0.0,
                x1: 0.0,
                y1: 0.0,
            },
            keypoints: [[0.0; 2]; NUM_KEYPOINTS],
        };
        for d in &cluster {
            let w = d.score / total;
            merged.bbox.x0 += w * d.bbox.x0;
            merged.bbox.y0 += w * d.bbox.y0;
            merged.bbox.x1 += w * d.bbox.x1;
            merged.bbox.y1 += w * d.bbox.y1;
            for k in 0..NUM_KEYPOINTS {
                merged.keypoints[k][0] += w * d.keypoints[k][0];
                merged.keypoints[k][1] += w * d.keypoints[k][1];
            }
        }
        out.push(merged);
    }
    out
}

/// Anchors, decoding and suppression of the short-range BlazeFace model.
#[derive(Clone, Debug)]
pub struct BlazeFaceDecoder {
    pub anchors: Vec<Anchor>,
    pub options: DecodeOptions,
}

impl Default for BlazeFaceDecoder {
    fn default() -> Self {
        BlazeFaceDecoder {
            anchors: generate_anchors(&AnchorOptions::short_range()),
            options: DecodeOptions::default(),
        }
    }
}

impl BlazeFaceDecoder {
    /// Detections, best first, in normalised detector-input coordinates.
    pub fn detections(
        &self,
        regressors: &[f32],
        logits: &[f32],
    ) -> Result<Vec<Detection>, DetectorError> {
        let raw = decode(regressors, logits, &self.anchors, &self.options)?;
        Ok(weighted_nms(raw, self.options.min_suppression_iou))
    }
}

/// BlazeFace on a whole plate: letterbox to 128x128 (zero border), run, decode, suppress, and map
/// the detections to plate pixels.
pub struct FaceDetector<E: TensorEngine> {
    pub engine: E,
    pub decoder: BlazeFaceDecoder,
    regressors_ix: usize,
    logits_ix: usize,
}

impl<E: TensorEngine> FaceDetector<E> {
    /// Wraps an engine with BlazeFace's interface (input [1,128,128,3] in -1..1, outputs
    /// 896x16 regressors and 896 logits).
    pub fn new(engine: E) -> Result<Self, DetectorError> {
        let input = [1, INPUT_SIZE, INPUT_SIZE, 3];
        let outputs = [NUM_ANCHORS * NUM_COORDS, NUM_ANCHORS];
        let ix = check_interface(&engine, "BlazeFace", &input, &outputs).map_err(|detail| {
            DetectorError::Model {
                model: engine.name().to_string(),
                detail,
            }
        })?;
        Ok(FaceDetector {
            engine,
            decoder: BlazeFaceDecoder::default(),
            regressors_ix: ix[0],
            logits_ix: ix[1],
        })
    }

    /// The raw per-anchor outputs for an input tensor [1,128,128,3] in -1..1: regressors (box
    /// centre offset, size, 6 keypoints, in input pixels relative to the anchor) and logits.
    pub fn raw(&self, x: &Tensor) -> Result<(Vec<[f32; 16]>, Vec<f32>), DetectorError> {
        let outs = self.engine.forward(x)?;
        let regressors = outs[self.regressors_ix]
            .data
            .chunks_exact(NUM_COORDS)
            .map(|c| {
                let mut r = [0.0; 16];
                r.copy_from_slice(&c[..16]);
                r
            })
            .collect();
        Ok((regressors, outs[self.logits_ix].data.clone()))
    }

    /// Faces in a plate (RGB, 0..255), best first, in plate pixels.
    pub fn detect(&self, plate: &FloatImage) -> Result<Vec<Detection>, DetectorError> {
        if plate.channels != 3 {
            return Err(DetectorError::Model {
                model: self.engine.name().to_string(),
                detail: format!("needs an RGB image, got {} channels", plate.channels),
            });
        }
        let letterbox = FaceCrop::letterbox(plate.width, plate.height);
        let input = letterbox
            .resampler(plate.width, plate.height, 3, INPUT_SIZE, Border::Zero)?
            .apply(plate)?;
        let x = Tensor {
            shape: vec![1, INPUT_SIZE, INPUT_SIZE, 3],
            data: input.data.iter().map(|v| v / 127.5 - 1.0).collect(),
        };
        let outs = self.engine.forward(&x)?;
        let dets = self
            .decoder
            .detections(&outs[self.regressors_ix].data, &outs[self.logits_ix].data)?;
        let to_plate = letterbox.crop_to_plate(INPUT_SIZE);
        Ok(dets
            .iter()
            .map(|d| d.to_plate(&to_plate, INPUT_SIZE))
            .collect())
    }
}

impl FaceDetector<super::engine::Network> {
    /// The pinned BlazeFace from the store (fetched by `facesolve models fetch`).
    pub fn load(store: &super::store::ModelStore) -> Result<Self, DetectorError> {
        let net = super::engine::Network::from_store(store, super::store::ModelId::BlazeFace)
            .map_err(|e| DetectorError::Model {
                model: "BlazeFace".into(),
                detail: e.to_string(),
            })?;
        Self::new(net)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An engine answering every input with one fixed detection.
    struct OneFace {
        anchor: usize,
        raw: [f32; 4],
    }

    impl TensorEngine for OneFace {
        fn name(&self) -> &str {
            "one-face"
        }
        fn input_shape(&self) -> Vec<usize> {
            vec![1, 128, 128, 3]
        }
        fn output_shapes(&self) -> Vec<Vec<usize>> {
            vec![vec![1, 896, 16], vec![1, 896, 1]]
        }
        fn forward(&self, x: &Tensor) -> Result<Vec<Tensor>, EngineError> {
            assert!(x.data.iter().all(|v| (-1.0..=1.0).contains(v)));
            let anchors = generate_anchors(&AnchorOptions::short_range());
            let (reg, logit) = raw_for(&anchors, &[(self.anchor, self.raw, 4.0)]);
            Ok(vec![
                Tensor::new(vec![1, 896, 16], reg)?,
                Tensor::new(vec![1, 896, 1], logit)?,
            ])
        }
        fn jvp(
            &self,
            _: &Tensor,
            _: &Tensor,
        ) -> Result<crate::networks::tensor::TensorJvp, EngineError> {
            unreachable!("the detector takes no derivatives")
        }
    }

    #[test]
    fn detector_maps_detections_through_the_letterbox() {
        // A 256x128 plate letterboxes into a 256-px square centred on it, 2 plate px per input px.
        let det = FaceDetector::new(OneFace {
            anchor: 600,
            raw: [0.0, 0.0, 32.0, 16.0],
        })
        .unwrap();
        let plate = FloatImage::zeros(256, 128, 3);
        let d = det.detect(&plate).unwrap();
        assert_eq!(d.len(), 1);
        let a = det.decoder.anchors[600];
        // normalised centre a.x, a.y -> input pixel a*128 - 0.5 -> plate: letterbox square spans
        // x in [-0.5, 255.5], y in [-64.5, 191.5]
        let c = d[0].bbox.centre();
        assert!(
            (c[0] as f64 - (a.x as f64 * 256.0 - 0.5)).abs() < 1e-3,
            "{c:?}"
        );
        assert!(
            (c[1] as f64 - (a.y as f64 * 256.0 - 64.5)).abs() < 1e-3,
            "{c:?}"
        );
        assert!((d[0].bbox.width() - 64.0).abs() < 1e-3);
        assert!((d[0].bbox.height() - 32.0).abs() < 1e-3);
        assert!(det.detect(&FloatImage::zeros(8, 8, 1)).is_err());
    }

    #[test]
    fn short_range_anchor_count_and_ends() {
        let a = generate_anchors(&AnchorOptions::short_range());
        assert_eq!(a.len(), NUM_ANCHORS);
        // First grid: 16x16 cells, 2 anchors each; second: 8x8 cells, 6 anchors each.
        let first = Anchor {
            x: 0.5 / 16.0,
            y: 0.5 / 16.0,
            w: 1.0,
            h: 1.0,
        };
        assert_eq!(a[0], first);
        assert_eq!(a[1], first);
        assert_eq!(a[2].x, 1.5 / 16.0);
        assert_eq!(a[511].x, 15.5 / 16.0);
        assert_eq!(a[511].y, 15.5 / 16.0);
        assert_eq!(a[512].x, 0.5 / 8.0);
        for k in 512..518 {
            assert_eq!(a[k], a[512]);
        }
        assert_eq!(a[518].x, 1.5 / 8.0);
        let last = a[895];
        assert_eq!((last.x, last.y), (7.5 / 8.0, 7.5 / 8.0));
    }

    #[test]
    fn variable_anchor_sizes_follow_scales() {
        let mut o = AnchorOptions::short_range();
        o.fixed_anchor_size = false;
        let a = generate_anchors(&o);
        assert_eq!(a.len(), NUM_ANCHORS);
        assert!((a[0].w - 0.1484375).abs() < 1e-6);
        // interpolated between layer 0 and layer 1 scales
        let s1 = 0.1484375 + (0.75 - 0.1484375) / 3.0;
        assert!((a[1].w - (0.1484375f32 * s1).sqrt()).abs() < 1e-6);
    }

    fn raw_for(anchors: &[Anchor], hits: &[(usize, [f32; 4], f32)]) -> (Vec<f32>, Vec<f32>) {
        let mut reg = vec![0.0; anchors.len() * NUM_COORDS];
        let mut logit = vec![-10.0; anchors.len()];
        for &(i, [dx, dy, w, h], l) in hits {
            let r = &mut reg[i * NUM_COORDS..(i + 1) * NUM_COORDS];
            r[0] = dx;
            r[1] = dy;
            r[2] = w;
            r[3] = h;
            for k in 0..NUM_KEYPOINTS {
                r[4 + 2 * k] = dx + k as f32;
                r[5 + 2 * k] = dy - k as f32;
            }
            logit[i] = l;
        }
        (reg, logit)
    }

    #[test]
    fn decode_places_boxes_and_keypoints_relative_to_anchors() {
        let dec = BlazeFaceDecoder::default();
        let (reg, logit) = raw_for(&dec.anchors, &[(600, [6.4, -12.8, 32.0, 64.0], 3.0)]);
        let d = decode(&reg, &logit, &dec.anchors, &dec.options).unwrap();
        assert_eq!(d.len(), 1);
        let a = dec.anchors[600];
        let d = &d[0];
        assert!((d.score - sigmoid(3.0)).abs() < 1e-6);
        let c = d.bbox.centre();
        assert!((c[0] - (a.x + 0.05)).abs() < 1e-6);
        assert!((c[1] - (a.y - 0.1)).abs() < 1e-6);
        assert!((d.bbox.width() - 0.25).abs() < 1e-6);
        assert!((d.bbox.height() - 0.5).abs() < 1e-6);
        assert!((d.keypoints[2][0] - (a.x + (6.4 + 2.0) / 128.0)).abs() < 1e-6);
        assert!((d.keypoints[2][1] - (a.y + (-12.8 - 2.0) / 128.0)).abs() < 1e-6);
    }

    #[test]
    fn decode_rejects_wrong_sizes_and_thresholds_scores() {
        let dec = BlazeFaceDecoder::default();
        let e = decode(&[0.0; 10], &[0.0; 896], &dec.anchors, &dec.options);
        assert!(matches!(e, Err(DetectorError::BadOutputSize { .. })));
        // logit 0 -> score 0.5 is kept, slightly below is dropped
        let (reg, logit) = raw_for(
            &dec.anchors,
            &[
                (10, [0.0, 0.0, 10.0, 10.0], 0.0),
                (20, [0.0, 0.0, 10.0, 10.0], -0.01),
            ],
        );
        let d = decode(&reg, &logit, &dec.anchors, &dec.options).unwrap();
        assert_eq!(d.len(), 1);
    }

    fn det(score: f32, x0: f32, y0: f32, x1: f32, y1: f32, kp: f32) -> Detection {
        Detection {
            score,
            bbox: BoundingBox { x0, y0, x1, y1 },
            keypoints: [[kp, kp]; NUM_KEYPOINTS],
        }
    }

    #[test]
    fn weighted_nms_blends_overlaps_and_keeps_separate_faces() {
        let ds = vec![
            det(0.6, 0.12, 0.1, 0.32, 0.3, 0.3),
            det(0.9, 0.1, 0.1, 0.3, 0.3, 0.2),
            det(0.8, 0.6, 0.6, 0.8, 0.8, 0.7),
        ];
        let out = weighted_nms(ds, 0.3);
        assert_eq!(out.len(), 2);
        assert_eq!(out[0].score, 0.9);
        let w = 0.9 / 1.5;
        assert!((out[0].bbox.x0 - (w * 0.1 + (1.0 - w) * 0.12)).abs() < 1e-6);
        assert!((out[0].keypoints[3][0] - (w * 0.2 + (1.0 - w) * 0.3)).abs() < 1e-6);
        assert_eq!(out[1], det(0.8, 0.6, 0.6, 0.8, 0.8, 0.7));
    }

    #[test]
    fn weighted_nms_threshold_is_strict_iou() {
        // IoU of these two is exactly 1/3 > 0.3: merged; at 0.34 they stay apart.
        let a = det(0.9, 0.0, 0.0, 2.0, 1.0, 0.0);
        let b = det(0.5, 1.0, 0.0, 3.0, 1.0, 0.0);
        assert!((a.bbox.iou(&b.bbox) - 1.0 / 3.0).abs() < 1e-6);
        assert_eq!(weighted_nms(vec![a.clone(), b.clone()], 0.3).len(), 1);
        assert_eq!(weighted_nms(vec![a, b], 0.34).len(), 2);
    }
}
