//! Any ONNX flow network (a RAFT, PWC-Net or FlowNet export) as an [`OpticalFlow`], with exact
//! forward-mode derivatives through the engine's linearised graph.
//!
//! The engine's networks take one image input, so the two frames enter stacked along channels,
//! `[1, 6, H, W]` (NCHW) or `[1, H, W, 6]` (NHWC), first frame first: export a two-input model
//! with a leading channel split (FlowNetS takes this form natively). The output is the flow
//! `[1, 2, h, w]` or `[1, h, w, 2]`, possibly at a lower resolution (PWC-Net: a quarter), in
//! pixels of that resolution; it is upsampled bilinearly and rescaled to input pixels.

use super::{FlowError, FlowField, OpticalFlow};
use crate::networks::crop::{Border, FloatImage, Resampler, Similarity2};
use crate::networks::tensor::{Tensor, TensorEngine};

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Layout {
    Nchw,
    Nhwc,
}

pub struct OnnxFlow<E: TensorEngine> {
    pub engine: E,
    /// Network input values for pixel values 0 and 255.
    pub input_range: (f32, f32),
    layout: Layout,
    /// Input width and height.
    size: (usize, usize),
    /// Output flow width and height.
    out_size: (usize, usize),
    out_layout: Layout,
}

/// A flow and its derivatives along tangents of the second frame.
#[derive(Clone, Debug)]
pub struct FlowJvp {
    pub flow: FlowField,
    /// `d_flow[k]`: derivative of the flow along tangent k, pixels per unit of pixel value.
    pub d_flow: Vec<FlowField>,
}

fn engine_err(e: impl std::fmt::Display) -> FlowError {
    FlowError::Engine(e.to_string())
}

impl<E: TensorEngine> OnnxFlow<E> {
    pub fn new(engine: E, input_range: (f32, f32)) -> Result<Self, FlowError> {
        let name = engine.name().to_string();
        let bad = |m: String| FlowError::Engine(format!("{name}: {m}"));
        let (layout, size) = match engine.input_shape().as_slice() {
            [1, 6, h, w] => (Layout::Nchw, (*w, *h)),
            [1, h, w, 6] => (Layout::Nhwc, (*w, *h)),
            s => {
                return Err(bad(format!(
                    "input {s:?} is not two stacked RGB frames [1,6,H,W] or [1,H,W,6]"
                )));
            }
        };
        let (out_layout, out_size) = match engine.output_shapes().first().map(|s| s.as_slice()) {
            Some([1, 2, h, w]) => (Layout::Nchw, (*w, *h)),
            Some([1, h, w, 2]) => (Layout::Nhwc, (*w, *h)),
            s => {
                return Err(bad(format!(
                    "first output {s:?} is not a flow [1,2,h,w] or [1,h,w,2]"
                )));
            }
        };
        if size.0 * out_size.1 != size.1 * out_size.0 {
            return Err(bad(format!(
                "output {out_size:?} is not a uniform scaling of input {size:?}"
            )));
        }
        Ok(OnnxFlow {
            engine,
            input_range,
            layout,
            size,
            out_size,
            out_layout,
        })
    }

    fn stacked(&self, a: &FloatImage, b: &FloatImage, offset: bool) -> Tensor {
        let (w, h) = self.size;
        let (lo, hi) = self.input_range;
        let scale = (hi - lo) / 255.0;
        let off = if offset { lo } else { 0.0 };
        let shape = match self.layout {
            Layout::Nchw => vec![1, 6, h, w],
            Layout::Nhwc => vec![1, h, w, 6],
        };
        let value = |y: usize, x: usize, c: usize| {
            let img = if c < 3 { a } else { b };
            off + scale * img.data[(y * w + x) * 3 + c % 3]
        };
        let mut data = Vec::with_capacity(w * h * 6);
        match self.layout {
            Layout::Nchw => {
                for c in 0..6 {
                    for y in 0..h {
                        data.extend((0..w).map(|x| value(y, x, c)));
                    }
                }
            }
            Layout::Nhwc => {
                for y in 0..h {
                    for x in 0..w {
                        data.extend((0..6).map(|c| value(y, x, c)));
                    }
                }
            }
        }
        Tensor { shape, data }
    }

    fn check(&self, a: &FloatImage, b: &FloatImage) -> Result<(), FlowError> {
        if (a.width, a.height) != (b.width, b.height) {
            return Err(FlowError::SizeMismatch(
                a.width, a.height, b.width, b.height,
            ));
        }
        if (a.width, a.height) != self.size {
            return Err(FlowError::Engine(format!(
                "{}: the network takes {}x{} frames, got {}x{} (resize the plates first)",
                self.engine.name(),
                self.size.0,
                self.size.1,
                a.width,
                a.height
            )));
        }
        if a.channels != 3 || b.channels != 3 {
            return Err(FlowError::BadImage(a.channels.min(b.channels)));
        }
        Ok(())
    }

    /// Upsamples a raw flow output (one batch entry) to input resolution, in input pixels.
    pub fn to_field(&self, raw: &[f32]) -> FlowField {
        let (ow, oh) = self.out_size;
        let mut planes = FloatImage::zeros(ow, oh, 2);
        for y in 0..oh {
            for x in 0..ow {
                for c in 0..2 {
                    planes.data[(y * ow + x) * 2 + c] = match self.out_layout {
                        Layout::Nchw => raw[(c * oh + y) * ow + x],
                        Layout::Nhwc => raw[(y * ow + x) * 2 + c],
                    };
                }
            }
        }
        let (w, h) = self.size;
        let up = w as f64 / ow as f64;
        let data = if up == 1.0 {
            planes.data
        } else {
            // input pixel q sits at output pixel (q + 0.5)/up - 0.5 (docs/conventions.md, heatmaps)
            let map = Similarity2 {
                scale: 1.0 / up,
                angle: 0.0,
                translation: [0.5 / up - 0.5; 2],
            };
            let r = Resampler::affine(&map, [ow, oh, 2], [w, h], Border::Replicate);
            r.apply(&planes).expect("shapes match by construction").data
        };
        FlowField {
            width: w,
            height: h,
            data: data
                .chunks_exact(2)
                .map(|c| [c[0] * up as f32, c[1] * up as f32])
                .collect(),
        }
    }

    /// The flow from `a` to `b` and its derivatives along tangent images of `b` (the render
    /// side of a plate-versus-render energy); `a` is held fixed.
    pub fn jvp_second(
        &self,
        a: &FloatImage,
        b: &FloatImage,
        tangents: &[FloatImage],
    ) -> Result<FlowJvp, FlowError> {
        self.check(a, b)?;
        let zero = FloatImage::zeros(a.width, a.height, 3);
        let mut parts = Vec::with_capacity(tangents.len());
        for t in tangents {
            self.check(&zero, t)?;
            parts.push(self.stacked(&zero, t, false));
        }
        if parts.is_empty() {
            return Err(FlowError::Engine(
                "a JVP needs at least one tangent image".into(),
            ));
        }
        let mut shape = parts[0].shape.clone();
        shape[0] = parts.len();
        let t = Tensor {
            shape,
            data: parts.into_iter().flat_map(|p| p.data).collect(),
        };
        let x = self.stacked(a, b, true);
        let j = self.engine.jvp(&x, &t).map_err(engine_err)?;
        let flow = self.to_field(&j.outputs[0].data);
        let d_flow = (0..tangents.len())
            .map(|k| self.to_field(j.tangents[0].batch_entry(k)))
            .collect();
        Ok(FlowJvp { flow, d_flow })
    }
}

impl<E: TensorEngine> OpticalFlow for OnnxFlow<E> {
    fn flow(&self, a: &FloatImage, b: &FloatImage) -> Result<FlowField, FlowError> {
        self.check(a, b)?;
        let out = self
            .engine
            .forward(&self.stacked(a, b, true))
            .map_err(engine_err)?;
        Ok(self.to_field(&out[0].data))
    }
}

impl OnnxFlow<crate::networks::engine::Network> {
    /// Any ONNX flow model (linearised into the store's cache on first use).
    pub fn load(
        store: &crate::networks::store::ModelStore,
        onnx: &std::path::Path,
        input_range: (f32, f32),
    ) -> Result<Self, FlowError> {
        let net = crate::networks::engine::Network::from_onnx(store, onnx)
            .map_err(|e| FlowError::Engine(e.to_string()))?;
        Self::new(net, input_range)
    }
}
