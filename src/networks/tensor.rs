//! The narrow interface the detector, landmark and flow wrappers need from an execution engine:
//! a single-input network's outputs and its forward-mode JVP, on plain f32 tensors. The tract
//! engine (`engine.rs`) and the native engine (`native/`) implement it; `Network` answers with
//! the native one where it is selected and supported; tests may plug in networks with known
//! derivatives.

use thiserror::Error;

/// A dense row-major f32 tensor.
#[derive(Clone, Debug, PartialEq)]
pub struct Tensor {
    pub shape: Vec<usize>,
    pub data: Vec<f32>,
}

impl Tensor {
    pub fn new(shape: Vec<usize>, data: Vec<f32>) -> Result<Self, EngineError> {
        let n: usize = shape.iter().product();
        if n != data.len() {
            return Err(EngineError {
                model: "tensor".into(),
                detail: format!("shape {shape:?} needs {n} values, got {}", data.len()),
            });
        }
        Ok(Tensor { shape, data })
    }

    /// Entry `k` of the leading (batch) axis, flattened.
    pub fn batch_entry(&self, k: usize) -> &[f32] {
        let n: usize = self.shape[1..].iter().product();
        &self.data[k * n..(k + 1) * n]
    }
}

#[derive(Debug, Error)]
#[error("{model}: {detail}")]
pub struct EngineError {
    pub model: String,
    pub detail: String,
}

/// N(x) and dN/dx · T_k for P tangents.
#[derive(Clone, Debug)]
pub struct TensorJvp {
    /// In the network's output order, batch 1.
    pub outputs: Vec<Tensor>,
    /// Output i's tangents, shape `[P, output i's shape without its batch axis]`.
    pub tangents: Vec<Tensor>,
}

/// A single-input network with exact forward-mode derivatives.
pub trait TensorEngine {
    fn name(&self) -> &str;
    /// Batch-1 input shape.
    fn input_shape(&self) -> Vec<usize>;
    /// Batch-1 output shapes.
    fn output_shapes(&self) -> Vec<Vec<usize>>;
    fn forward(&self, x: &Tensor) -> Result<Vec<Tensor>, EngineError>;
    /// `tangents` has shape `[P, input shape without its batch axis]`.
    fn jvp(&self, x: &Tensor, tangents: &Tensor) -> Result<TensorJvp, EngineError>;
}

/// Checks that `engine` has the interface a wrapper for `model` expects: batch-1 input shape
/// `input`, and among its outputs one of each element count in `output_sizes`. Returns those
/// outputs' indices in `output_sizes`' order, or a detail for the wrapper's model error.
pub fn check_interface(
    engine: &impl TensorEngine,
    model: &str,
    input: &[usize],
    output_sizes: &[usize],
) -> Result<Vec<usize>, String> {
    let got = engine.input_shape();
    if got != input {
        let want: Vec<String> = input.iter().map(usize::to_string).collect();
        return Err(format!(
            "input {got:?} is not {model}'s [{}]",
            want.join(",")
        ));
    }
    let sizes: Vec<usize> = (engine.output_shapes().iter())
        .map(|s| s.iter().product())
        .collect();
    (output_sizes.iter())
        .map(|want| sizes.iter().position(|n| n == want))
        .collect::<Option<Vec<usize>>>()
        .ok_or_else(|| {
            let want: Vec<String> = output_sizes.iter().map(usize::to_string).collect();
            format!(
                "outputs of sizes {sizes:?} are not {model}'s ({})",
                want.join(", ")
            )
        })
}

fn engine_error(model: &str, e: impl std::fmt::Display) -> EngineError {
    EngineError {
        model: model.into(),
        detail: e.to_string(),
    }
}

fn to_tensor(a: &super::ndarray::ArrayD<f32>) -> Tensor {
    Tensor {
        shape: a.shape().to_vec(),
        data: a.iter().copied().collect(),
    }
}

/// The tract engine with its linearised graph.
impl TensorEngine for super::engine::Network {
    fn name(&self) -> &str {
        self.forward.name()
    }
    fn input_shape(&self) -> Vec<usize> {
        super::engine::Network::input_shape(self).to_vec()
    }
    fn output_shapes(&self) -> Vec<Vec<usize>> {
        self.forward.output_shapes().to_vec()
    }
    fn forward(&self, x: &Tensor) -> Result<Vec<Tensor>, EngineError> {
        if let Some(n) = &self.native {
            return n.forward(x);
        }
        let name = self.forward.name();
        let v = super::ndarray::ArrayViewD::from_shape(super::ndarray::IxDyn(&x.shape), &x.data)
            .map_err(|e| engine_error(name, e))?;
        let outs = super::engine::Network::forward(self, v).map_err(|e| engine_error(name, e))?;
        Ok(outs.iter().map(to_tensor).collect())
    }
    fn jvp(&self, x: &Tensor, tangents: &Tensor) -> Result<TensorJvp, EngineError> {
        if let Some(n) = &self.native {
            return n.jvp(x, tangents);
        }
        let name = self.forward.name();
        let v = super::ndarray::ArrayViewD::from_shape(super::ndarray::IxDyn(&x.shape), &x.data)
            .map_err(|e| engine_error(name, e))?;
        let t = super::ndarray::ArrayViewD::from_shape(
            super::ndarray::IxDyn(&tangents.shape),
            &tangents.data,
        )
        .map_err(|e| engine_error(name, e))?;
        let j = super::engine::Network::jvp(self, v, t).map_err(|e| engine_error(name, e))?;
        Ok(TensorJvp {
            outputs: j.outputs.iter().map(to_tensor).collect(),
            tangents: j.tangents.iter().map(to_tensor).collect(),
        })
    }
}
