//! MediaPipe FaceMesh: a 192x192 RGB crop in 0..1 -> 468 landmarks (x, y, z) in crop pixels
//! and a face-presence logit. Coordinates: see docs/conventions.md, section "Network inputs".

use super::engine::ndarray::{Array4, ArrayViewD, Axis};
use super::engine::{Network, NetworkError};
use super::store::{ModelId, ModelStore};

/// Side of the square input crop, in pixels.
pub const FACEMESH_SIZE: usize = 192;
pub const FACEMESH_LANDMARKS: usize = 468;

/// What FaceMesh says about one crop.
#[derive(Clone, Debug)]
pub struct FaceMeshOutput {
    /// x right and y down in crop pixels (0..192); z is relative depth in the same pixel scale.
    pub landmarks: Vec<[f32; 3]>,
    pub presence_logit: f32,
}

impl FaceMeshOutput {
    /// Landmark i's (x, y) in the pixel-centre convention of docs/conventions.md (raw - 0.5).
    pub fn pixel_xy(&self, i: usize) -> [f32; 2] {
        let p = self.landmarks[i];
        [p[0] - 0.5, p[1] - 0.5]
    }

    /// Probability that the crop holds a face.
    pub fn presence(&self) -> f32 {
        1.0 / (1.0 + (-self.presence_logit).exp())
    }
}

/// FaceMesh's outputs and their derivatives along P tangent crops.
#[derive(Clone, Debug)]
pub struct FaceMeshJvp {
    pub output: FaceMeshOutput,
    /// `d_landmarks[k][i]`: derivative of landmark i along tangent k, crop pixels per unit.
    pub d_landmarks: Vec<Vec<[f32; 3]>>,
    pub d_presence_logit: Vec<f32>,
}

/// The FaceMesh network with its JVP.
#[derive(Debug)]
pub struct FaceMesh {
    net: Network,
    landmarks_ix: usize,
    presence_ix: usize,
}

fn to_points(flat: &[f32]) -> Vec<[f32; 3]> {
    flat.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect()
}

impl FaceMesh {
    /// The pinned MediaPipe model from the store.
    pub fn load(store: &ModelStore) -> Result<Self, NetworkError> {
        Self::from_network(Network::from_store(store, ModelId::FaceMesh)?)
    }

    /// Wraps a network with FaceMesh's interface (checked: input 1x192x192x3, outputs 1404 and 1).
    pub fn from_network(net: Network) -> Result<Self, NetworkError> {
        let bad = |detail: String| NetworkError::Run {
            model: net.forward.name().into(),
            detail,
        };
        if net.input_shape() != [1, FACEMESH_SIZE, FACEMESH_SIZE, 3] {
            return Err(bad(format!(
                "input shape {:?} is not FaceMesh's 1x192x192x3",
                net.input_shape()
            )));
        }
        let sizes: Vec<usize> = net
            .forward
            .output_shapes()
            .iter()
            .map(|s| s.iter().product())
            .collect();
        let landmarks_ix = sizes.iter().position(|&n| n == 3 * FACEMESH_LANDMARKS);
        let presence_ix = sizes.iter().position(|&n| n == 1);
        match (landmarks_ix, presence_ix) {
            (Some(landmarks_ix), Some(presence_ix)) => Ok(Self {
                net,
                landmarks_ix,
                presence_ix,
            }),
            _ => Err(bad(format!(
                "outputs of sizes {sizes:?} are not FaceMesh's (1404, 1)"
            ))),
        }
    }

    pub fn network(&self) -> &Network {
        &self.net
    }

    /// Runs on a crop [1,192,192,3] of RGB values in 0..1.
    pub fn forward(&self, crop: ArrayViewD<f32>) -> Result<FaceMeshOutput, NetworkError> {
        let outs = self.net.forward(crop)?;
        Ok(FaceMeshOutput {
            landmarks: to_points(outs[self.landmarks_ix].as_slice().expect("contiguous")),
            presence_logit: outs[self.presence_ix]
                .iter()
                .next()
                .copied()
                .unwrap_or(f32::NAN),
        })
    }

    /// Landmarks and their exact derivatives along `tangents` [P,192,192,3] (units of the crop values).
    pub fn jvp(
        &self,
        crop: ArrayViewD<f32>,
        tangents: ArrayViewD<f32>,
    ) -> Result<FaceMeshJvp, NetworkError> {
        let j = self.net.jvp(crop, tangents)?;
        let output = FaceMeshOutput {
            landmarks: to_points(j.outputs[self.landmarks_ix].as_slice().expect("contiguous")),
            presence_logit: j.outputs[self.presence_ix]
                .iter()
                .next()
                .copied()
                .unwrap_or(f32::NAN),
        };
        let d_landmarks = j.tangents[self.landmarks_ix]
            .axis_iter(Axis(0))
            .map(|t| to_points(&t.iter().copied().collect::<Vec<_>>()))
            .collect();
        let d_presence_logit = j.tangents[self.presence_ix].iter().copied().collect();
        Ok(FaceMeshJvp {
            output,
            d_landmarks,
            d_presence_logit,
        })
    }
}

/// An RGB crop (already 192x192) as FaceMesh's input: [1,192,192,3], values / 255.
pub fn facemesh_input(crop: &image::RgbImage) -> Result<Array4<f32>, NetworkError> {
    rgb_to_input(crop, FACEMESH_SIZE, 0.0, 1.0, "FaceMesh")
}

/// An RGB image of side `size` as an NHWC batch-1 tensor with 0..255 mapped linearly to lo..hi.
pub(super) fn rgb_to_input(
    img: &image::RgbImage,
    size: usize,
    lo: f32,
    hi: f32,
    model: &str,
) -> Result<Array4<f32>, NetworkError> {
    if img.width() as usize != size || img.height() as usize != size {
        return Err(NetworkError::Shape {
            model: model.into(),
            what: "image",
            found: vec![img.height() as usize, img.width() as usize],
            expected: vec![size, size],
        });
    }
    let scale = (hi - lo) / 255.0;
    Ok(Array4::from_shape_fn((1, size, size, 3), |(_, y, x, c)| {
        lo + scale * img.get_pixel(x as u32, y as u32)[c] as f32
    }))
}
