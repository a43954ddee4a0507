//! Forward-mode JVPs by graph linearisation. `convert/linearize_onnx.py` turns N into a graph
//! that emits every op's primal and tangent (rules in its docstring); tract runs it like any
//! other model. [`check_jvp`] compares it with f64 central differences of the forward graph,
//! evaluated by the independent f64 interpreter in `reference.rs`.

use std::collections::HashMap;
use std::path::Path;
use std::sync::Mutex;

use tract_onnx::prelude::*;

use super::engine::ndarray::{self, ArrayD, ArrayViewD, IxDyn};
use super::engine::{
    NetworkError, Plan, check_shape, concrete_shape, load_inference, model_name, outputs_to_arrays,
    run_options, to_tensor,
};

/// Primal outputs and their directional derivatives along P tangent images.
#[derive(Clone, Debug)]
pub struct Jvp {
    /// N(x), in the forward model's output order and shapes.
    pub outputs: Vec<ArrayD<f32>>,
    /// dN/dx . T_k: same order; output i has shape [P, output i's shape without its batch dim].
    pub tangents: Vec<ArrayD<f32>>,
}

impl Jvp {
    /// Tangent k of output i, with the output's own (batch-1) shape.
    pub fn tangent(&self, output: usize, k: usize) -> ArrayD<f32> {
        let t = &self.tangents[output];
        let mut shape = vec![1];
        shape.extend_from_slice(&t.shape()[1..]);
        t.index_axis(ndarray::Axis(0), k)
            .to_owned()
            .into_shape_with_order(IxDyn(&shape))
            .expect("same size")
    }
}

/// A linearised model (`*_jvp.onnx` from `convert/linearize_onnx.py`): inputs `image` [1,...]
/// and `tangents` [P,...]; outputs N(x) and `d_<output>` [P,...]. Decluttered once with P
/// symbolic; each P gets its own optimised plan, built on first use and cached, because tract
/// runs a concrete P 3-4x faster than a symbolic one (measured on FaceMesh's JVP when the
/// engine was written).
pub struct JvpModel {
    name: String,
    decluttered: TypedModel,
    p: Symbol,
    input_shape: Vec<usize>,
    n_outputs: usize,
    plans: Mutex<HashMap<usize, Plan>>,
}

impl std::fmt::Debug for JvpModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("JvpModel")
            .field("name", &self.name)
            .field("input_shape", &self.input_shape)
            .finish()
    }
}

impl JvpModel {
    pub fn load(path: &Path) -> Result<Self, NetworkError> {
        let name = model_name(path);
        let fail = |e: TractError| NetworkError::Load {
            path: path.into(),
            detail: format!("{e:#}"),
        };
        let typed = load_inference(path)?
            .into_typed()
            .map_err(fail)?
            .into_decluttered()
            .map_err(fail)?;
        if typed.inputs.len() != 2 || typed.outputs.len() % 2 != 0 {
            return Err(NetworkError::Load {
                path: path.into(),
                detail: "not a linearised model: expected inputs (image, tangents) and outputs (y.., d_y..)".into(),
            });
        }
        let input_shape =
            concrete_shape(&typed.input_fact(0).map_err(fail)?.shape).ok_or_else(|| {
                NetworkError::Load {
                    path: path.into(),
                    detail: "image input is not concrete".into(),
                }
            })?;
        let p = typed.symbols.sym("P");
        let n_outputs = typed.outputs.len() / 2;
        Ok(Self {
            name,
            decluttered: typed,
            p,
            input_shape,
            n_outputs,
            plans: Mutex::new(HashMap::new()),
        })
    }

    pub fn name(&self) -> &str {
        &self.name
    }
    pub fn input_shape(&self) -> &[usize] {
        &self.input_shape
    }

    /// The optimised plan for P tangents, built once (tens of ms) and cached.
    fn plan(&self, p: usize) -> Result<Plan, NetworkError> {
        if let Some(plan) = self.plans.lock().expect("plan cache").get(&p) {
            return Ok(plan.clone());
        }
        let fail = |e: TractError| NetworkError::Run {
            model: self.name.clone(),
            detail: format!("{e:#}"),
        };
        let subs = HashMap::from([(self.p.clone(), TDim::Val(p as i64))]);
        let plan = self
            .decluttered
            .set_symbols(&subs)
            .and_then(|m| m.into_optimized())
            .and_then(|m| m.into_runnable_with_options(&run_options()))
            .map_err(fail)?;
        tracing::debug!("{}: optimised the JVP plan for P = {p}", self.name);
        self.plans
            .lock()
            .expect("plan cache")
            .insert(p, plan.clone());
        Ok(plan)
    }

    /// Builds the plans for these P now, so the first real call is not slow.
    pub fn prepare(&self, ps: &[usize]) -> Result<(), NetworkError> {
        for &p in ps {
            self.plan(p)?;
        }
        Ok(())
    }

    /// N(x) and dN/dx . T_k for the P tangent images stacked along `tangents`' first axis.
    pub fn jvp(
        &self,
        image: ArrayViewD<f32>,
        tangents: ArrayViewD<f32>,
    ) -> Result<Jvp, NetworkError> {
        check_shape(&self.name, "image", image.shape(), &self.input_shape)?;
        let p = tangents.shape().first().copied().unwrap_or(0);
        let mut want = self.input_shape.clone();
        want[0] = p;
        check_shape(&self.name, "tangents", tangents.shape(), &want)?;
        if p == 0 {
            return Err(NetworkError::Run {
                model: self.name.clone(),
                detail: "no tangent images".into(),
            });
        }
        let outs = self
            .plan(p)?
            .run(tvec!(to_tensor(image).into(), to_tensor(tangents).into()))
            .map_err(|e| NetworkError::Run {
                model: self.name.clone(),
                detail: format!("{e:#}"),
            })?;
        let mut all = outputs_to_arrays(&self.name, outs)?;
        let tangents = all.split_off(self.n_outputs);
        Ok(Jvp {
            outputs: all,
            tangents,
        })
    }
}

/// One tangent direction's agreement with f64 central differences.
#[derive(Clone, Debug)]
pub struct DirectionError {
    /// Per output: max |JVP - CD| / max |CD| for this direction.
    pub per_output: Vec<(String, f64)>,
    /// The worst of `per_output`.
    pub rel_error: f64,
}

/// The report of [`check_jvp`]; `Display` prints one line per direction and a final
/// `max relative error: X`.
#[derive(Clone, Debug)]
pub struct JvpCheck {
    pub step: f64,
    /// Max-pool windows whose two largest inputs are within `reference::NEAR_TIE` at the image
    /// (f64 forward). Where this is not zero, f32 and f64 may pick different argmaxes (or the
    /// network is not differentiable), so the comparison may show errors that are not the
    /// linearisation's; dithering the image by ~1e-3 removes them.
    pub maxpool_ties: usize,
    /// The same check on the image plus a 1e-3 dither ([`check_jvp`] only): when this is small
    /// and `max_rel_error` is not, the difference comes from float32 evaluation at activations
    /// within rounding of a kink (docs/accuracy.md), not from the linearisation.
    pub dithered_max_rel_error: Option<f64>,
    pub directions: Vec<DirectionError>,
    pub max_rel_error: f64,
}

impl std::fmt::Display for JvpCheck {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        for (k, d) in self.directions.iter().enumerate() {
            write!(f, "direction {k}: relative error {:.3e} (", d.rel_error)?;
            for (i, (name, e)) in d.per_output.iter().enumerate() {
                write!(f, "{}{name} {e:.3e}", if i > 0 { ", " } else { "" })?;
            }
            writeln!(f, ")")?;
        }
        if self.maxpool_ties > 0 {
            writeln!(
                f,
                "note: {} max-pool windows are (near-)tied at this image (flat regions): float32 cannot \
                 resolve their argmax, so errors there are not the linearisation's",
                self.maxpool_ties
            )?;
        }
        if let Some(d) = self.dithered_max_rel_error {
            writeln!(
                f,
                "same image + 1e-3 dither (off float32-unresolvable kinks): max relative error {d:.3e}"
            )?;
        }
        write!(f, "max relative error: {:.3e}", self.max_rel_error)
    }
}

/// Central-difference step for the f64 oracle, relative to a tangent of max-norm 1: the
/// networks' kinks lie within 1e-4 of many activations (seen on FaceMesh at the astronaut crop),
/// so larger steps straddle them.
pub const CHECK_STEP: f64 = 1e-7;

/// Deterministic test directions for an image of `shape` [1,H,W,C]: smooth cosine fields
/// (what a render's tangent images look like) and one pixel-wise hashed field (the worst case
/// for masks), each scaled to max-norm 1.
pub fn test_tangents(shape: &[usize], p: usize) -> ArrayD<f32> {
    let (h, w, c) = (shape[1], shape[2], shape[3]);
    let mut t = ArrayD::<f32>::zeros(IxDyn(&[p, h, w, c]));
    for k in 0..p {
        let kf = k as f32 + 1.0;
        for y in 0..h {
            for x in 0..w {
                for ch in 0..c {
                    let (u, v) = (x as f32 / w as f32, y as f32 / h as f32);
                    let val = if k % 4 == 3 {
                        // splitmix-style hash of the pixel index: a fixed pseudo-random field.
                        let mut z = (((k * h + y) * w + x) as u64)
                            .wrapping_mul(0x9E37_79B9_7F4A_7C15)
                            .wrapping_add(ch as u64);
                        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
                        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
                        ((z ^ (z >> 31)) >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0
                    } else {
                        let phase = 0.7 * kf + 1.3 * ch as f32;
                        (std::f32::consts::TAU * (kf * 0.9 * u + (3.0 - kf * 0.6) * v) + phase)
                            .cos()
                            * (1.0 - 0.5 * ch as f32 / c.max(1) as f32)
                    };
                    t[[k, y, x, ch]] = val;
                }
            }
        }
    }
    t
}

/// Compares the network's JVP along `tangents` with f64 central differences of its forward
/// graph (the independent interpreter in `reference.rs`) at step `step`.
pub fn check_jvp_with(
    net: &super::engine::Network,
    image: ArrayViewD<f32>,
    tangents: ArrayViewD<f32>,
    step: f64,
) -> Result<JvpCheck, NetworkError> {
    let reference =
        super::reference::ReferenceGraph::load(&net.onnx_path).map_err(|e| NetworkError::Run {
            model: net.forward.name().into(),
            detail: e.to_string(),
        })?;
    let jvp = net.jvp(image.view(), tangents.view())?;
    let x = image.mapv(f64::from);
    let p = tangents.shape()[0];
    let (_, maxpool_ties) =
        reference
            .run_counting_ties(x.view())
            .map_err(|e| NetworkError::Run {
                model: net.forward.name().into(),
                detail: e.to_string(),
            })?;
    let bar = crate::progress::bar(p as u64, "check jvp");
    let mut directions = Vec::with_capacity(p);
    for k in 0..p {
        let t = tangents
            .index_axis(ndarray::Axis(0), k)
            .mapv(f64::from)
            .insert_axis(ndarray::Axis(0));
        let eval = |sign: f64| {
            let xk = &x + &(&t * (sign * step));
            reference.run(xk.view()).map_err(|e| NetworkError::Run {
                model: net.forward.name().into(),
                detail: e.to_string(),
            })
        };
        let (plus, minus) = (eval(1.0)?, eval(-1.0)?);
        let mut per_output = Vec::new();
        for (i, name) in net.output_names().iter().enumerate() {
            let cd = (&plus[i] - &minus[i]) / (2.0 * step);
            let got = jvp.tangents[i].index_axis(ndarray::Axis(0), k);
            let scale = cd.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            let diff = cd
                .iter()
                .zip(got.iter())
                .fold(0.0f64, |m, (a, &b)| m.max((a - b as f64).abs()));
            per_output.push((name.clone(), if scale > 0.0 { diff / scale } else { diff }));
        }
        let rel_error = per_output.iter().fold(0.0f64, |m, (_, e)| m.max(*e));
        directions.push(DirectionError {
            per_output,
            rel_error,
        });
        bar.inc(1);
    }
    bar.finish_and_clear();
    let max_rel_error = directions.iter().fold(0.0f64, |m, d| m.max(d.rel_error));
    Ok(JvpCheck {
        step,
        maxpool_ties,
        dithered_max_rel_error: None,
        directions,
        max_rel_error,
    })
}

/// [`check_jvp_with`] along 4 [`test_tangents`] at [`CHECK_STEP`], on the image and on the
/// image plus a 1e-3 dither: what `--check-jvp` prints.
pub fn check_jvp(
    net: &super::engine::Network,
    image: ArrayViewD<f32>,
) -> Result<JvpCheck, NetworkError> {
    let t = test_tangents(image.shape(), 4);
    let mut report = check_jvp_with(net, image.view(), t.view(), CHECK_STEP)?;
    let mut dithered = image.to_owned();
    let noise = t.index_axis(ndarray::Axis(0), 3);
    dithered.zip_mut_with(&noise.insert_axis(ndarray::Axis(0)), |v, n| *v += 1e-3 * n);
    report.dithered_max_rel_error =
        Some(check_jvp_with(net, dithered.view(), t.view(), CHECK_STEP)?.max_rel_error);
    Ok(report)
}
