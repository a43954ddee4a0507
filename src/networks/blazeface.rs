//! MediaPipe BlazeFace (short range): a 128x128 RGB image in -1..1 -> raw per-anchor outputs.
//! Anchor decoding and NMS live with the detector (src/networks/detect, netvision's part).

use super::engine::ndarray::{Array4, ArrayViewD};
use super::engine::{Network, NetworkError};
use super::store::{ModelId, ModelStore};

pub const BLAZEFACE_SIZE: usize = 128;
pub const BLAZEFACE_ANCHORS: usize = 896;

/// BlazeFace's raw outputs for one image.
#[derive(Clone, Debug)]
pub struct BlazeFaceRaw {
    /// Per anchor: box centre offset (x, y), size (w, h), then 6 keypoints (x, y), in input pixels
    /// relative to the anchor centre.
    pub regressors: Vec<[f32; 16]>,
    /// Per anchor: the face logit (score = sigmoid).
    pub logits: Vec<f32>,
}

#[derive(Debug)]
pub struct BlazeFace {
    net: Network,
    regressors_ix: usize,
    logits_ix: usize,
}

impl BlazeFace {
    pub fn load(store: &ModelStore) -> Result<Self, NetworkError> {
        Self::from_network(Network::from_store(store, ModelId::BlazeFace)?)
    }

    /// Wraps a network with BlazeFace's interface (input 1x128x128x3, outputs 896x16 and 896x1).
    pub fn from_network(net: Network) -> Result<Self, NetworkError> {
        let bad = |detail: String| NetworkError::Run {
            model: net.forward.name().into(),
            detail,
        };
        if net.input_shape() != [1, BLAZEFACE_SIZE, BLAZEFACE_SIZE, 3] {
            return Err(bad(format!(
                "input shape {:?} is not BlazeFace's 1x128x128x3",
                net.input_shape()
            )));
        }
        let sizes: Vec<usize> = net
            .forward
            .output_shapes()
            .iter()
            .map(|s| s.iter().product())
            .collect();
        let regressors_ix = sizes.iter().position(|&n| n == 16 * BLAZEFACE_ANCHORS);
        let logits_ix = sizes.iter().position(|&n| n == BLAZEFACE_ANCHORS);
        match (regressors_ix, logits_ix) {
            (Some(regressors_ix), Some(logits_ix)) => Ok(Self {
                net,
                regressors_ix,
                logits_ix,
            }),
            _ => Err(bad(format!(
                "outputs of sizes {sizes:?} are not BlazeFace's (14336, 896)"
            ))),
        }
    }

    pub fn network(&self) -> &Network {
        &self.net
    }

    /// Runs on an image [1,128,128,3] of RGB values in -1..1.
    pub fn forward(&self, image: ArrayViewD<f32>) -> Result<BlazeFaceRaw, NetworkError> {
        let outs = self.net.forward(image)?;
        let reg = outs[self.regressors_ix].as_slice().expect("contiguous");
        Ok(BlazeFaceRaw {
            regressors: reg
                .chunks_exact(16)
                .map(|c| c.try_into().expect("16 values"))
                .collect(),
            logits: outs[self.logits_ix].iter().copied().collect(),
        })
    }
}

/// An RGB image (already 128x128) as BlazeFace's input: [1,128,128,3], values / 127.5 - 1.
pub fn blazeface_input(img: &image::RgbImage) -> Result<Array4<f32>, NetworkError> {
    super::facemesh::rgb_to_input(img, BLAZEFACE_SIZE, -1.0, 1.0, "BlazeFace")
}
