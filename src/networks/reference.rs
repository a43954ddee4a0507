//! A small float64 ONNX interpreter for the op set of the converted MediaPipe graphs (Conv,
//! PRelu, Relu, Clip, Add, Mul, MaxPool, Pad, Transpose, Reshape, Concat, Identity). It shares no code
//! with tract or with the linearisation, so it serves as the test oracle for the JVPs: f64
//! central differences at h = 1e-7 are exact to ~1e-7 on these piecewise-linear networks, where
//! f32 differences are percent-level wrong (as seen on FaceMesh). Straightforward loops, not fast.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use tract_onnx::pb;
use tract_onnx::prelude::Framework;

use super::engine::ndarray::{self, ArrayD, ArrayViewD, Axis, IxDyn};

#[derive(Debug, thiserror::Error)]
pub enum ReferenceError {
    #[error("{path}: {detail}")]
    Load { path: PathBuf, detail: String },
    #[error("node {node} ({op}): {detail}")]
    Eval {
        node: String,
        op: String,
        detail: String,
    },
}

/// A float64 copy of an ONNX graph, ready to evaluate.
pub struct ReferenceGraph {
    nodes: Vec<pb::NodeProto>,
    consts: HashMap<String, ArrayD<f64>>,
    input: String,
    input_shape: Vec<usize>,
    outputs: Vec<String>,
}

pub(crate) fn tensor_to_f64(t: &pb::TensorProto) -> Result<ArrayD<f64>, String> {
    let shape: Vec<usize> = t.dims.iter().map(|&d| d as usize).collect();
    let n: usize = shape.iter().product();
    let raw = &t.raw_data;
    let data: Vec<f64> = match t.data_type {
        1 if !raw.is_empty() => raw
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]) as f64)
            .collect(),
        1 => t.float_data.iter().map(|&v| v as f64).collect(),
        7 if !raw.is_empty() => raw
            .chunks_exact(8)
            .map(|c| i64::from_le_bytes(c.try_into().expect("8 bytes")) as f64)
            .collect(),
        7 => t.int64_data.iter().map(|&v| v as f64).collect(),
        11 if !raw.is_empty() => raw
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
            .collect(),
        11 => t.double_data.clone(),
        other => return Err(format!("tensor {}: unsupported data type {other}", t.name)),
    };
    if data.len() != n {
        return Err(format!(
            "tensor {}: {} values for shape {shape:?}",
            t.name,
            data.len()
        ));
    }
    ArrayD::from_shape_vec(IxDyn(&shape), data).map_err(|e| e.to_string())
}

fn attr<'a>(n: &'a pb::NodeProto, name: &str) -> Option<&'a pb::AttributeProto> {
    n.attribute.iter().find(|a| a.name == name)
}
pub(crate) fn attr_ints(n: &pb::NodeProto, name: &str, default: &[i64]) -> Vec<i64> {
    attr(n, name).map_or_else(|| default.to_vec(), |a| a.ints.clone())
}
pub(crate) fn attr_int(n: &pb::NodeProto, name: &str, default: i64) -> i64 {
    attr(n, name).map_or(default, |a| a.i)
}

impl ReferenceGraph {
    pub fn load(path: &Path) -> Result<Self, ReferenceError> {
        let fail = |detail: String| ReferenceError::Load {
            path: path.into(),
            detail,
        };
        let proto = tract_onnx::onnx()
            .proto_model_for_path(path)
            .map_err(|e| fail(format!("{e:#}")))?;
        let graph = proto.graph.ok_or_else(|| fail("no graph".into()))?;
        let mut consts = HashMap::new();
        for t in &graph.initializer {
            consts.insert(t.name.clone(), tensor_to_f64(t).map_err(&fail)?);
        }
        let inputs: Vec<&pb::ValueInfoProto> = graph
            .input
            .iter()
            .filter(|i| !consts.contains_key(&i.name))
            .collect();
        if inputs.len() != 1 {
            return Err(fail(format!("expected one input, found {}", inputs.len())));
        }
        let input_shape = inputs[0]
            .r#type
            .as_ref()
            .and_then(|t| match &t.value {
                Some(pb::type_proto::Value::TensorType(tt)) => tt.shape.as_ref(),
                _ => None,
            })
            .map(|s| {
                s.dim
                    .iter()
                    .map(|d| match &d.value {
                        Some(pb::tensor_shape_proto::dimension::Value::DimValue(v)) => *v as usize,
                        _ => 0,
                    })
                    .collect::<Vec<_>>()
            })
            .filter(|s| s.iter().all(|&d| d > 0))
            .ok_or_else(|| fail("input shape is not concrete".into()))?;
        Ok(Self {
            nodes: graph.node,
            consts,
            input: inputs[0].name.clone(),
            input_shape,
            outputs: graph.output.iter().map(|o| o.name.clone()).collect(),
        })
    }

    pub fn input_shape(&self) -> &[usize] {
        &self.input_shape
    }
    pub fn output_names(&self) -> &[String] {
        &self.outputs
    }

    /// Evaluates the graph in float64; outputs in the file's order.
    pub fn run(&self, input: ArrayViewD<f64>) -> Result<Vec<ArrayD<f64>>, ReferenceError> {
        self.run_counting_ties(input).map(|(outs, _)| outs)
    }

    /// [`Self::run`], also counting max-pool windows whose two largest values lie within
    /// [`NEAR_TIE`] (relative) of each other: closer than float32 evaluation resolves, so an f32
    /// engine may pick another argmax than f64 does, and at an exact tie the network is not
    /// differentiable at all. Flat regions of 8-bit images produce them.
    pub fn run_counting_ties(
        &self,
        input: ArrayViewD<f64>,
    ) -> Result<(Vec<ArrayD<f64>>, usize), ReferenceError> {
        let mut ties = 0usize;
        if input.shape() != self.input_shape.as_slice() {
            return Err(ReferenceError::Eval {
                node: self.input.clone(),
                op: "input".into(),
                detail: format!("shape {:?}, expected {:?}", input.shape(), self.input_shape),
            });
        }
        let mut vals: HashMap<&str, ArrayD<f64>> = HashMap::new();
        vals.insert(&self.input, input.to_owned());
        // Free each activation after its last use: FaceMesh's activations are large in f64.
        let mut last_use: HashMap<&str, usize> = HashMap::new();
        for (i, n) in self.nodes.iter().enumerate() {
            for x in &n.input {
                last_use.insert(x, i);
            }
        }
        for (i, n) in self.nodes.iter().enumerate() {
            let fail = |detail: String| ReferenceError::Eval {
                node: n.name.clone(),
                op: n.op_type.clone(),
                detail,
            };
            let get = |k: usize| -> Result<&ArrayD<f64>, ReferenceError> {
                let name = n
                    .input
                    .get(k)
                    .ok_or_else(|| fail(format!("missing input {k}")))?;
                vals.get(name.as_str())
                    .or_else(|| self.consts.get(name))
                    .ok_or_else(|| fail(format!("input {name} not computed")))
            };
            let y = match n.op_type.as_str() {
                "Identity" => get(0)?.clone(),
                "Relu" => get(0)?.mapv(|v| v.max(0.0)),
                "Clip" => {
                    let lo = get(1)?.iter().next().copied().unwrap_or(f64::NEG_INFINITY);
                    let hi = get(2)?.iter().next().copied().unwrap_or(f64::INFINITY);
                    get(0)?.mapv(|v| v.clamp(lo, hi))
                }
                "Add" => (get(0)? + get(1)?).into_dyn(),
                "Mul" => (get(0)? * get(1)?).into_dyn(),
                "PRelu" => {
                    let x = get(0)?;
                    let s = get(1)?
                        .broadcast(x.raw_dim())
                        .ok_or_else(|| fail("slope does not broadcast".into()))?;
                    ndarray::Zip::from(x)
                        .and(&s)
                        .map_collect(|&v, &a| if v < 0.0 { a * v } else { v })
                }
                "Transpose" => {
                    let perm: Vec<usize> = attr_ints(n, "perm", &[])
                        .iter()
                        .map(|&p| p as usize)
                        .collect();
                    get(0)?
                        .clone()
                        .permuted_axes(IxDyn(&perm))
                        .as_standard_layout()
                        .into_owned()
                }
                "Reshape" => {
                    let x = get(0)?;
                    let spec: Vec<i64> = get(1)?.iter().map(|&v| v as i64).collect();
                    let mut shape: Vec<usize> = spec
                        .iter()
                        .enumerate()
                        .map(|(k, &d)| {
                            if d == 0 {
                                x.shape()[k]
                            } else {
                                d.max(1) as usize
                            }
                        })
                        .collect();
                    if let Some(k) = spec.iter().position(|&d| d == -1) {
                        let known: usize = shape
                            .iter()
                            .enumerate()
                            .filter(|(j, _)| *j != k)
                            .map(|(_, d)| d)
                            .product();
                        shape[k] = x.len() / known.max(1);
                    }
                    x.as_standard_layout()
                        .into_owned()
                        .into_shape_with_order(IxDyn(&shape))
                        .map_err(|e| fail(e.to_string()))?
                }
                "Concat" => {
                    let rank = get(0)?.ndim() as i64;
                    let axis = attr_int(n, "axis", 0).rem_euclid(rank) as usize;
                    let xs: Vec<ArrayViewD<f64>> = (0..n.input.len())
                        .map(|k| get(k).map(|a| a.view()))
                        .collect::<Result<_, _>>()?;
                    ndarray::concatenate(Axis(axis), &xs).map_err(|e| fail(e.to_string()))?
                }
                "Pad" => {
                    let mode = attr(n, "mode").map_or(b"constant".to_vec(), |a| a.s.clone());
                    if mode != b"constant" {
                        return Err(fail("only constant Pad is supported".into()));
                    }
                    let value = if n.input.len() > 2 && !n.input[2].is_empty() {
                        get(2)?.iter().next().copied().unwrap_or(0.0)
                    } else {
                        0.0
                    };
                    pad(
                        get(0)?,
                        &get(1)?.iter().map(|&v| v as i64).collect::<Vec<_>>(),
                        value,
                    )
                    .map_err(fail)?
                }
                "MaxPool" => {
                    let (y, t) = max_pool(
                        get(0)?,
                        &attr_ints(n, "kernel_shape", &[]),
                        &attr_ints(n, "strides", &[1, 1]),
                        &attr_ints(n, "pads", &[0, 0, 0, 0]),
                    )
                    .map_err(fail)?;
                    ties += t;
                    y
                }
                "Conv" => {
                    let bias = if n.input.len() > 2 && !n.input[2].is_empty() {
                        Some(get(2)?)
                    } else {
                        None
                    };
                    conv(
                        get(0)?,
                        get(1)?,
                        bias,
                        &attr_ints(n, "strides", &[1, 1]),
                        &attr_ints(n, "pads", &[0, 0, 0, 0]),
                        &attr_ints(n, "dilations", &[1, 1]),
                        attr_int(n, "group", 1) as usize,
                    )
                    .map_err(fail)?
                }
                other => {
                    return Err(fail(format!(
                        "op {other} is not in the reference interpreter"
                    )));
                }
            };
            for x in &n.input {
                if last_use.get(x.as_str()) == Some(&i) && !self.outputs.contains(x) {
                    vals.remove(x.as_str());
                }
            }
            vals.insert(&n.output[0], y);
        }
        let outs = self
            .outputs
            .iter()
            .map(|o| {
                vals.remove(o.as_str()).ok_or_else(|| ReferenceError::Eval {
                    node: o.clone(),
                    op: "output".into(),
                    detail: "not computed".into(),
                })
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok((outs, ties))
    }
}

fn pad(x: &ArrayD<f64>, pads: &[i64], value: f64) -> Result<ArrayD<f64>, String> {
    let r = x.ndim();
    if pads.len() != 2 * r || pads.iter().any(|&p| p < 0) {
        return Err(format!(
            "pads {pads:?} for rank {r} (negative pads unsupported)"
        ));
    }
    let shape: Vec<usize> = (0..r)
        .map(|k| x.shape()[k] + (pads[k] + pads[k + r]) as usize)
        .collect();
    let mut y = ArrayD::from_elem(IxDyn(&shape), value);
    let mut window = y.view_mut();
    for (k, (&b, &len)) in pads[..r].iter().zip(x.shape()).enumerate() {
        let b = b as usize;
        window.slice_axis_inplace(Axis(k), ndarray::Slice::from(b..b + len));
    }
    window.assign(x);
    Ok(y)
}

fn dims4(x: &ArrayD<f64>) -> Result<[usize; 4], String> {
    match *x.shape() {
        [n, c, h, w] => Ok([n, c, h, w]),
        _ => Err(format!("expected NCHW, found shape {:?}", x.shape())),
    }
}

/// Relative gap below which two max-pool candidates count as tied (float32 resolution of a
/// deep forward pass, with margin).
pub const NEAR_TIE: f64 = 1e-5;

/// Max-pooling; also returns how many windows have a near-tied maximum (see [`NEAR_TIE`]).
fn max_pool(
    x: &ArrayD<f64>,
    k: &[i64],
    s: &[i64],
    pads: &[i64],
) -> Result<(ArrayD<f64>, usize), String> {
    let [n, c, h, w] = dims4(x)?;
    let (kh, kw, sh, sw) = (k[0] as usize, k[1] as usize, s[0] as usize, s[1] as usize);
    let (pt, pl, pb, pr) = (
        pads[0] as usize,
        pads[1] as usize,
        pads[2] as usize,
        pads[3] as usize,
    );
    let oh = (h + pt + pb - kh) / sh + 1;
    let ow = (w + pl + pr - kw) / sw + 1;
    let xs = x.as_slice().ok_or("non-contiguous input")?;
    let mut y = vec![f64::NEG_INFINITY; n * c * oh * ow];
    let mut ties = 0;
    for plane in 0..n * c {
        let xp = &xs[plane * h * w..(plane + 1) * h * w];
        let yp = &mut y[plane * oh * ow..(plane + 1) * oh * ow];
        for oy in 0..oh {
            for ox in 0..ow {
                let (mut m, mut second) = (f64::NEG_INFINITY, f64::NEG_INFINITY);
                for ky in 0..kh {
                    let iy = (oy * sh + ky) as isize - pt as isize;
                    if iy < 0 || iy >= h as isize {
                        continue;
                    }
                    for kx in 0..kw {
                        let ix = (ox * sw + kx) as isize - pl as isize;
                        if ix >= 0 && ix < w as isize {
                            let v = xp[iy as usize * w + ix as usize];
                            if v > m {
                                (m, second) = (v, m);
                            } else if v > second {
                                second = v;
                            }
                        }
                    }
                }
                yp[oy * ow + ox] = m;
                ties += usize::from(m - second <= NEAR_TIE * m.abs().max(1.0));
            }
        }
    }
    Ok((
        ArrayD::from_shape_vec(IxDyn(&[n, c, oh, ow]), y).map_err(|e| e.to_string())?,
        ties,
    ))
}

fn conv(
    x: &ArrayD<f64>,
    wt: &ArrayD<f64>,
    bias: Option<&ArrayD<f64>>,
    s: &[i64],
    pads: &[i64],
    d: &[i64],
    group: usize,
) -> Result<ArrayD<f64>, String> {
    let [n, c, h, w] = dims4(x)?;
    let [o, cg, kh, kw] = dims4(wt)?;
    if group == 0 || c != cg * group || o % group != 0 {
        return Err(format!(
            "{c} input channels, weights {:?}, group {group}",
            wt.shape()
        ));
    }
    let (sh, sw, dh, dw) = (s[0] as usize, s[1] as usize, d[0] as usize, d[1] as usize);
    let (pt, pl, pb, pr) = (
        pads[0] as usize,
        pads[1] as usize,
        pads[2] as usize,
        pads[3] as usize,
    );
    let oh = (h + pt + pb - ((kh - 1) * dh + 1)) / sh + 1;
    let ow = (w + pl + pr - ((kw - 1) * dw + 1)) / sw + 1;
    let xs = x.as_slice().ok_or("non-contiguous input")?;
    let ws = wt.as_slice().ok_or("non-contiguous weights")?;
    let og = o / group;
    let mut y = vec![0.0f64; n * o * oh * ow];
    // Valid output range along one axis for one kernel tap: in = out*stride + tap - pad in [0, size).
    let range =
        |tap: usize, pad: usize, stride: usize, size: usize, out: usize| -> (usize, usize) {
            let lo = if pad > tap {
                (pad - tap).div_ceil(stride)
            } else {
                0
            };
            let hi = if size + pad > tap {
                ((size + pad - tap - 1) / stride + 1).min(out)
            } else {
                0
            };
            (lo, hi.max(lo))
        };
    for b in 0..n {
        for oc in 0..o {
            let g = oc / og;
            let yp = &mut y[(b * o + oc) * oh * ow..(b * o + oc + 1) * oh * ow];
            if let Some(bias) = bias {
                yp.fill(bias[[oc]]);
            }
            for ci in 0..cg {
                let ch = g * cg + ci;
                let xp = &xs[(b * c + ch) * h * w..(b * c + ch + 1) * h * w];
                for ky in 0..kh {
                    let (y0, y1) = range(ky * dh, pt, sh, h, oh);
                    for kx in 0..kw {
                        let wv = ws[((oc * cg + ci) * kh + ky) * kw + kx];
                        let (x0, x1) = range(kx * dw, pl, sw, w, ow);
                        for oy in y0..y1 {
                            let iy = oy * sh + ky * dh - pt;
                            let row = &xp[iy * w..(iy + 1) * w];
                            let out = &mut yp[oy * ow..(oy + 1) * ow];
                            for ox in x0..x1 {
                                out[ox] += wv * row[ox * sw + kx * dw - pl];
                            }
                        }
                    }
                }
            }
        }
    }
    ArrayD::from_shape_vec(IxDyn(&[n, o, oh, ow]), y).map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn conv_matches_a_hand_computed_case() {
        // 1x1x3x3 input, 2x2 kernel, stride 1, pad 1 on the left/top only.
        let x =
            ArrayD::from_shape_vec(IxDyn(&[1, 1, 3, 3]), (1..=9).map(f64::from).collect()).unwrap();
        let w = ArrayD::from_shape_vec(IxDyn(&[1, 1, 2, 2]), vec![1.0, 2.0, 3.0, 4.0]).unwrap();
        let b = ArrayD::from_shape_vec(IxDyn(&[1]), vec![0.5]).unwrap();
        let y = conv(&x, &w, Some(&b), &[1, 1], &[1, 1, 0, 0], &[1, 1], 1).unwrap();
        assert_eq!(y.shape(), &[1, 1, 3, 3]);
        // y[0,0] sees only x[0,0] under weight 4; y[1,1] = 1*1 + 2*2 + 3*4 + 4*5.
        assert_eq!(y[[0, 0, 0, 0]], 0.5 + 4.0);
        assert_eq!(y[[0, 0, 1, 1]], 0.5 + 1.0 + 4.0 + 12.0 + 20.0);
        // Stride 2 and a depthwise (group 2) case: each channel scaled by its own 1x1 weight.
        let x2 =
            ArrayD::from_shape_vec(IxDyn(&[1, 2, 2, 2]), (0..8).map(f64::from).collect()).unwrap();
        let w2 = ArrayD::from_shape_vec(IxDyn(&[2, 1, 1, 1]), vec![2.0, -1.0]).unwrap();
        let y2 = conv(&x2, &w2, None, &[2, 2], &[0, 0, 0, 0], &[1, 1], 2).unwrap();
        assert_eq!(y2.shape(), &[1, 2, 1, 1]);
        assert_eq!((y2[[0, 0, 0, 0]], y2[[0, 1, 0, 0]]), (0.0, -4.0));
    }

    #[test]
    fn pad_and_pool() {
        let x = ArrayD::from_shape_vec(
            IxDyn(&[1, 1, 2, 4]),
            vec![1.0, 5.0, 2.0, 2.0, 3.0, 0.0, -1.0, 7.0],
        )
        .unwrap();
        let (y, ties) = max_pool(&x, &[2, 2], &[2, 2], &[0, 0, 0, 0]).unwrap();
        assert_eq!(y.as_slice().unwrap(), &[5.0, 7.0]);
        assert_eq!(ties, 0);
        let flat = ArrayD::from_elem(IxDyn(&[1, 1, 2, 4]), 3.0);
        assert_eq!(
            max_pool(&flat, &[2, 2], &[2, 2], &[0, 0, 0, 0]).unwrap().1,
            2
        );
        let p = pad(&x, &[0, 1, 0, 0, 0, 2, 0, 0], 0.0).unwrap();
        assert_eq!(p.shape(), &[1, 4, 2, 4]);
        assert_eq!(p[[0, 1, 0, 1]], 5.0);
        assert_eq!(p.sum(), x.sum());
    }
}
