//! ONNX execution on CPU through tract-onnx (pinned, see Cargo.toml): a forward model
//! ([`OnnxModel`]), and a [`Network`] pairing it with its linearisation ([`JvpModel`]).

use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};

use tract_linalg::multithread::Executor;
use tract_onnx::prelude::*;
use tract_onnx::tract_core::runtime::RunOptions;
use tract_onnx::tract_hir::internal::DimLike;

use ndarray::{ArrayD, ArrayViewD};
pub use tract_onnx::prelude::tract_ndarray as ndarray;

use super::jvp::{Jvp, JvpModel};
use super::native::{EngineKind, NativeError, NativeNetwork};
use super::tensor::TensorEngine;

#[derive(Debug, thiserror::Error)]
pub enum NetworkError {
    #[error("{path}: cannot load ONNX model: {detail}")]
    Load { path: PathBuf, detail: String },
    #[error("{model}: input {what} has shape {found:?}, expected {expected:?}")]
    Shape {
        model: String,
        what: &'static str,
        found: Vec<usize>,
        expected: Vec<usize>,
    },
    #[error("{model}: {detail}")]
    Run { model: String, detail: String },
    #[error(transparent)]
    Store(#[from] super::store::StoreError),
}

pub(super) type Plan = Arc<TypedRunnableModel>;

/// Threads tract's matrix kernels use: `FACESOLVE_THREADS`, else the available cores.
pub fn thread_count() -> usize {
    std::env::var("FACESOLVE_THREADS")
        .ok()
        .and_then(|s| s.parse::<usize>().ok())
        .filter(|&n| n > 0)
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
}

pub(super) fn run_options() -> RunOptions {
    static EXEC: OnceLock<Executor> = OnceLock::new();
    let exec = EXEC.get_or_init(|| match thread_count() {
        1 => Executor::SingleThread,
        n => Executor::multithread(n),
    });
    RunOptions {
        executor: Some(exec.clone()),
        ..Default::default()
    }
}

pub(crate) fn model_name(path: &Path) -> String {
    path.file_name().map_or_else(
        || path.display().to_string(),
        |n| n.to_string_lossy().into_owned(),
    )
}

pub(super) fn load_inference(path: &Path) -> Result<InferenceModel, NetworkError> {
    if !path.exists() {
        return Err(NetworkError::Load {
            path: path.into(),
            detail: "no such file".into(),
        });
    }
    tract_onnx::onnx()
        .model_for_path(path)
        .map_err(|e| NetworkError::Load {
            path: path.into(),
            detail: format!("{e:#}"),
        })
}

pub(super) fn to_tensor(a: ArrayViewD<f32>) -> Tensor {
    a.to_owned().into_tensor()
}

pub(super) fn outputs_to_arrays(
    model: &str,
    outs: TVec<TValue>,
) -> Result<Vec<ArrayD<f32>>, NetworkError> {
    outs.iter()
        .map(|t| {
            t.to_plain_array_view::<f32>()
                .map(|v| v.to_owned())
                .map_err(|e| NetworkError::Run {
                    model: model.into(),
                    detail: format!("{e:#}"),
                })
        })
        .collect()
}

/// A forward-only ONNX model with a fixed input shape, optimised once.
pub struct OnnxModel {
    name: String,
    input_shape: Vec<usize>,
    output_names: Vec<String>,
    output_shapes: Vec<Vec<usize>>,
    plan: Plan,
}

impl std::fmt::Debug for OnnxModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OnnxModel")
            .field("name", &self.name)
            .field("input_shape", &self.input_shape)
            .field("output_names", &self.output_names)
            .finish()
    }
}

impl OnnxModel {
    /// Loads a single-input f32 model whose input shape the file states concretely.
    pub fn load(path: &Path) -> Result<Self, NetworkError> {
        Self::load_inner(path, None)
    }

    /// Loads a single-input f32 model, fixing its input shape (for files with symbolic dims).
    pub fn load_with_input_shape(path: &Path, shape: &[usize]) -> Result<Self, NetworkError> {
        Self::load_inner(path, Some(shape))
    }

    fn load_inner(path: &Path, shape: Option<&[usize]>) -> Result<Self, NetworkError> {
        let name = model_name(path);
        let fail = |e: TractError| NetworkError::Load {
            path: path.into(),
            detail: format!("{e:#}"),
        };
        let mut model = load_inference(path)?;
        if let Some(shape) = shape {
            model = model
                .with_input_fact(0, f32::fact(shape).into())
                .map_err(fail)?;
        }
        let typed = model.into_optimized().map_err(fail)?;
        let input_shape =
            concrete_shape(&typed.input_fact(0).map_err(fail)?.shape).ok_or_else(|| {
                NetworkError::Load {
                    path: path.into(),
                    detail: "input shape is not concrete; use OnnxModel::load_with_input_shape"
                        .into(),
                }
            })?;
        let (output_names, output_shapes) = output_info(&typed).map_err(fail)?;
        let plan = typed
            .into_runnable_with_options(&run_options())
            .map_err(fail)?;
        Ok(Self {
            name,
            input_shape,
            output_names,
            output_shapes,
            plan,
        })
    }

    pub fn name(&self) -> &str {
        &self.name
    }
    pub fn input_shape(&self) -> &[usize] {
        &self.input_shape
    }
    pub fn output_names(&self) -> &[String] {
        &self.output_names
    }
    pub fn output_shapes(&self) -> &[Vec<usize>] {
        &self.output_shapes
    }

    /// Runs the model; outputs come in the file's output order.
    pub fn run(&self, input: ArrayViewD<f32>) -> Result<Vec<ArrayD<f32>>, NetworkError> {
        check_shape(&self.name, "image", input.shape(), &self.input_shape)?;
        let outs =
            self.plan
                .run(tvec!(to_tensor(input).into()))
                .map_err(|e| NetworkError::Run {
                    model: self.name.clone(),
                    detail: format!("{e:#}"),
                })?;
        outputs_to_arrays(&self.name, outs)
    }
}

pub(super) fn concrete_shape(shape: &ShapeFact) -> Option<Vec<usize>> {
    shape.as_concrete().map(|s| s.to_vec())
}

fn output_info(typed: &TypedModel) -> TractResult<(Vec<String>, Vec<Vec<usize>>)> {
    let mut names = Vec::new();
    let mut shapes = Vec::new();
    for (ix, outlet) in typed.outputs.iter().enumerate() {
        names.push(
            typed
                .outlet_label(*outlet)
                .map_or_else(|| typed.node(outlet.node).name.clone(), |s| s.to_string()),
        );
        let fact = typed.output_fact(ix)?;
        shapes.push(
            fact.shape
                .iter()
                .map(|d| d.to_usize().unwrap_or(0))
                .collect(),
        );
    }
    Ok((names, shapes))
}

pub(super) fn check_shape(
    model: &str,
    what: &'static str,
    found: &[usize],
    expected: &[usize],
) -> Result<(), NetworkError> {
    if found != expected {
        return Err(NetworkError::Shape {
            model: model.into(),
            what,
            found: found.to_vec(),
            expected: expected.to_vec(),
        });
    }
    Ok(())
}

/// A network with its forward model and its linearisation, sharing one input; and, where the
/// graph is within its op set and it is selected ([`EngineKind`], `FACESOLVE_ENGINE`), the
/// native engine, which then answers `forward`/`jvp` (the tract models stay loaded as the
/// fallback and for cross-checks).
#[derive(Debug)]
pub struct Network {
    pub forward: OnnxModel,
    pub linear: JvpModel,
    /// The forward ONNX file, for the f64 reference evaluator (`check_jvp`).
    pub onnx_path: PathBuf,
    pub native: Option<NativeNetwork>,
}

impl Network {
    /// From a forward ONNX file and its linearisation, with the engine `FACESOLVE_ENGINE` names.
    pub fn from_files(onnx: &Path, jvp: &Path) -> Result<Self, NetworkError> {
        let kind = EngineKind::from_env().map_err(|detail| NetworkError::Run {
            model: model_name(onnx),
            detail,
        })?;
        Self::from_files_with(onnx, jvp, kind)
    }

    /// From a forward ONNX file and its linearisation, with a given engine.
    pub fn from_files_with(
        onnx: &Path,
        jvp: &Path,
        kind: EngineKind,
    ) -> Result<Self, NetworkError> {
        let mut net = Self::tract_only(onnx, jvp)?;
        net.set_engine(kind)?;
        Ok(net)
    }

    /// Switches engines: native loads the native plan (falling back to tract, with a log line,
    /// where the graph is outside its op set); tract drops it.
    pub fn set_engine(&mut self, kind: EngineKind) -> Result<(), NetworkError> {
        self.native = match kind {
            EngineKind::Tract => None,
            EngineKind::Native => match NativeNetwork::load(&self.onnx_path) {
                Ok(n) => {
                    if n.input_shape() != self.forward.input_shape() {
                        return Err(NetworkError::Load {
                            path: self.onnx_path.clone(),
                            detail: format!(
                                "native plan input {:?} differs from tract's {:?}",
                                n.input_shape(),
                                self.forward.input_shape()
                            ),
                        });
                    }
                    Some(n)
                }
                Err(e @ NativeError::Unsupported { .. }) => {
                    tracing::info!("{e}; using tract");
                    None
                }
                Err(e) => {
                    return Err(NetworkError::Load {
                        path: self.onnx_path.clone(),
                        detail: e.to_string(),
                    });
                }
            },
        };
        Ok(())
    }

    /// The engine answering `forward`/`jvp`.
    pub fn engine(&self) -> EngineKind {
        if self.native.is_some() {
            EngineKind::Native
        } else {
            EngineKind::Tract
        }
    }

    fn tract_only(onnx: &Path, jvp: &Path) -> Result<Self, NetworkError> {
        let forward = OnnxModel::load(onnx)?;
        let linear = JvpModel::load(jvp)?;
        if forward.input_shape() != linear.input_shape() {
            return Err(NetworkError::Load {
                path: jvp.into(),
                detail: format!(
                    "input shape {:?} differs from the forward model's {:?}",
                    linear.input_shape(),
                    forward.input_shape()
                ),
            });
        }
        Ok(Self {
            forward,
            linear,
            onnx_path: onnx.into(),
            native: None,
        })
    }

    /// A store model (fetched and checksum-verified).
    pub fn from_store(
        store: &super::store::ModelStore,
        id: super::store::ModelId,
    ) -> Result<Self, NetworkError> {
        let files = store.model(id)?;
        Self::from_files(&files.onnx, &files.jvp)
    }

    /// Any ONNX model within the linearisable op set: linearised into the cache on first use.
    pub fn from_onnx(store: &super::store::ModelStore, onnx: &Path) -> Result<Self, NetworkError> {
        let jvp = store.linearize(onnx)?;
        Self::from_files(onnx, &jvp)
    }

    pub fn input_shape(&self) -> &[usize] {
        self.forward.input_shape()
    }
    pub fn output_names(&self) -> &[String] {
        self.forward.output_names()
    }

    pub fn forward(&self, image: ArrayViewD<f32>) -> Result<Vec<ArrayD<f32>>, NetworkError> {
        match &self.native {
            Some(n) => {
                check_shape(
                    self.forward.name(),
                    "image",
                    image.shape(),
                    self.input_shape(),
                )?;
                let outs = n.forward(&plain(image)).map_err(run_error)?;
                outs.into_iter().map(to_array).collect()
            }
            None => self.forward.run(image),
        }
    }

    pub fn jvp(
        &self,
        image: ArrayViewD<f32>,
        tangents: ArrayViewD<f32>,
    ) -> Result<Jvp, NetworkError> {
        match &self.native {
            Some(n) => {
                check_shape(
                    self.forward.name(),
                    "image",
                    image.shape(),
                    self.input_shape(),
                )?;
                let j = n.jvp(&plain(image), &plain(tangents)).map_err(run_error)?;
                Ok(Jvp {
                    outputs: j
                        .outputs
                        .into_iter()
                        .map(to_array)
                        .collect::<Result<_, _>>()?,
                    tangents: j
                        .tangents
                        .into_iter()
                        .map(to_array)
                        .collect::<Result<_, _>>()?,
                })
            }
            None => self.linear.jvp(image, tangents),
        }
    }
}

fn plain(a: ArrayViewD<f32>) -> super::tensor::Tensor {
    // A memcpy where the view is contiguous: ndarray's element iterator over dynamic
    // dimensions took 0.5-1 ms for FaceMesh's 110,592 input values, as long as the network.
    let data = match a.as_slice() {
        Some(s) => s.to_vec(),
        None => a.iter().copied().collect(),
    };
    super::tensor::Tensor {
        shape: a.shape().to_vec(),
        data,
    }
}

fn to_array(t: super::tensor::Tensor) -> Result<ArrayD<f32>, NetworkError> {
    ArrayD::from_shape_vec(ndarray::IxDyn(&t.shape), t.data).map_err(|e| NetworkError::Run {
        model: "native".into(),
        detail: e.to_string(),
    })
}

fn run_error(e: super::tensor::EngineError) -> NetworkError {
    NetworkError::Run {
        model: e.model,
        detail: e.detail,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn networks_can_be_shared_across_threads() {
        // The solver evaluates cameras and frames in parallel (rayon) against one loaded network.
        fn shared<T: Send + Sync>() {}
        shared::<Network>();
        shared::<OnnxModel>();
        shared::<JvpModel>();
    }

    #[test]
    fn a_missing_file_is_a_load_error_naming_it() {
        let err = OnnxModel::load(Path::new("/nonexistent/model.onnx"))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("/nonexistent/model.onnx") && err.contains("no such file"),
            "{err}"
        );
        let err = JvpModel::load(Path::new("/nonexistent/m_jvp.onnx"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("m_jvp.onnx"), "{err}");
    }
}
