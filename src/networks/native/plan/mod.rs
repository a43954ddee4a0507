//! From an ONNX file to an execution plan for the native engine: a short list of fused ops
//! (conv + bias + residual + activation, add + activation, max-pool, channel pad, concat) over
//! numbered buffers, with buffers reused once their values are dead. One pass per file: `read`
//! (ONNX nodes to an IR), `fuse` (peephole fusions), `lower` (layouts and buffers), `slots`
//! (buffers to reusable slots by liveness); this file holds the plan's types and the driver.
//!
//! Layout: 4-D activations are kept channels-last (NHWC) whatever their logical ONNX layout
//! (NCHW inside the converted graphs), so the converter's NHWC<->NCHW transposes cost nothing,
//! pointwise convolutions are plain matrix products and depthwise ones run along contiguous
//! channels. The batch axis carries the P tangents in a JVP.

use std::collections::HashMap;
use std::path::Path;

use tract_onnx::pb;
use tract_onnx::prelude::Framework;

use super::super::engine::ndarray::ArrayD;
use super::super::reference::tensor_to_f64;

mod fuse;
mod lower;
mod read;
mod slots;

use fuse::fuse;
use lower::{Lowering, Val};
use read::read_nodes;
use slots::assign_slots;

/// Per-channel piecewise-linear activation y = x * (x > 0 ? pos : neg). Relu is (1, 0), PRelu
/// (1, slope), a per-channel Mul by a constant (c, c); compositions stay in this family.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Act {
    pub pos: Vec<f32>,
    pub neg: Vec<f32>,
}

impl Act {
    fn relu() -> Self {
        Act {
            pos: vec![1.0],
            neg: vec![0.0],
        }
    }
    fn broadcast(a: &[f32], n: usize) -> Option<Vec<f32>> {
        match a.len() {
            1 => Some(vec![a[0]; n]),
            m if m == n => Some(a.to_vec()),
            _ => None,
        }
    }
    /// The same activation with one gain per channel of `c` channels.
    fn expanded(&self, c: usize) -> Option<Act> {
        Some(Act {
            pos: Self::broadcast(&self.pos, c)?,
            neg: Self::broadcast(&self.neg, c)?,
        })
    }
    fn zip(a: &[f32], b: &[f32], f: impl Fn(f32, f32) -> f32) -> Option<Vec<f32>> {
        let n = a.len().max(b.len());
        let (a, b) = (Self::broadcast(a, n)?, Self::broadcast(b, n)?);
        Some(a.iter().zip(&b).map(|(&x, &y)| f(x, y)).collect())
    }
    /// `outer(self(x))`, exact when self keeps signs (pos > 0, neg >= 0), e.g. a Relu.
    fn then(&self, outer: &Act) -> Option<Act> {
        if self.pos.iter().any(|&p| p <= 0.0) || self.neg.iter().any(|&n| n < 0.0) {
            return None;
        }
        Some(Act {
            pos: Self::zip(&self.pos, &outer.pos, |a, b| a * b)?,
            neg: Self::zip(&self.neg, &outer.neg, |a, b| a * b)?,
        })
    }
    /// `self(x) + other(x)`.
    fn plus(&self, other: &Act) -> Option<Act> {
        Some(Act {
            pos: Self::zip(&self.pos, &other.pos, |a, b| a + b)?,
            neg: Self::zip(&self.neg, &other.neg, |a, b| a + b)?,
        })
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum ConvKind {
    /// 1x1, stride 1, no padding: one matrix product over the pixels.
    Pointwise,
    /// One filter per channel.
    Depthwise,
    /// Any other ungrouped convolution: patches (im2col) times the weights.
    Im2col,
}

#[derive(Clone, Debug)]
pub(crate) struct Conv {
    pub x: usize,
    pub y: usize,
    /// A residual added before the activation.
    pub res: Option<usize>,
    pub kind: ConvKind,
    pub ih: usize,
    pub iw: usize,
    pub ic: usize,
    pub oh: usize,
    pub ow: usize,
    pub oc: usize,
    pub kh: usize,
    pub kw: usize,
    pub sh: usize,
    pub sw: usize,
    pub pt: usize,
    pub pl: usize,
    /// Pointwise/Im2col: [kh*kw*ic, oc] (rows ordered ky, kx, ci); Depthwise: [kh*kw, c].
    pub w: Vec<f32>,
    pub bias: Vec<f32>,
    pub act: Option<Act>,
}

#[derive(Clone, Debug)]
pub(crate) enum Op {
    Conv(Box<Conv>),
    /// y = act(a + b); `n` values per batch entry, `c` the innermost (channel) size.
    Add {
        a: usize,
        b: usize,
        y: usize,
        n: usize,
        act: Option<Act>,
    },
    Act {
        x: usize,
        y: usize,
        n: usize,
        act: Act,
    },
    /// Kernel == stride, no padding; channels-last.
    MaxPool {
        x: usize,
        y: usize,
        ih: usize,
        iw: usize,
        c: usize,
        oh: usize,
        ow: usize,
        kh: usize,
        kw: usize,
    },
    /// Zero padding of a channels-last tensor; `before` = (h, w, c).
    Pad {
        x: usize,
        y: usize,
        ih: usize,
        iw: usize,
        ic: usize,
        oh: usize,
        ow: usize,
        oc: usize,
        before: [usize; 3],
    },
    /// Row-major concat: per batch entry, `outer` blocks, each the inputs' chunks in order.
    Concat {
        xs: Vec<(usize, usize)>,
        y: usize,
        outer: usize,
    },
    /// Row-major NCHW to channels-last (graphs that run NCHW from their input on).
    ToChannelsLast {
        x: usize,
        y: usize,
        h: usize,
        w: usize,
        c: usize,
    },
    /// Channels-last [H,W,C] to the row-major NCHW order of its logical shape.
    ToRowMajor {
        x: usize,
        y: usize,
        h: usize,
        w: usize,
        c: usize,
    },
}

impl Op {
    pub fn inputs(&self) -> Vec<usize> {
        match self {
            Op::Conv(c) => std::iter::once(c.x).chain(c.res).collect(),
            Op::Add { a, b, .. } => vec![*a, *b],
            Op::Act { x, .. }
            | Op::MaxPool { x, .. }
            | Op::Pad { x, .. }
            | Op::ToChannelsLast { x, .. }
            | Op::ToRowMajor { x, .. } => vec![*x],
            Op::Concat { xs, .. } => xs.iter().map(|&(b, _)| b).collect(),
        }
    }
    pub fn output(&self) -> usize {
        match self {
            Op::Conv(c) => c.y,
            Op::Add { y, .. }
            | Op::Act { y, .. }
            | Op::MaxPool { y, .. }
            | Op::Pad { y, .. }
            | Op::Concat { y, .. }
            | Op::ToChannelsLast { y, .. }
            | Op::ToRowMajor { y, .. } => *y,
        }
    }
    fn remap(&mut self, f: &impl Fn(usize) -> usize) {
        match self {
            Op::Conv(c) => {
                c.x = f(c.x);
                c.y = f(c.y);
                c.res = c.res.map(f);
            }
            Op::Add { a, b, y, .. } => {
                *a = f(*a);
                *b = f(*b);
                *y = f(*y);
            }
            Op::Act { x, y, .. }
            | Op::MaxPool { x, y, .. }
            | Op::Pad { x, y, .. }
            | Op::ToChannelsLast { x, y, .. }
            | Op::ToRowMajor { x, y, .. } => {
                *x = f(*x);
                *y = f(*y);
            }
            Op::Concat { xs, y, .. } => {
                for (b, _) in xs.iter_mut() {
                    *b = f(*b);
                }
                *y = f(*y);
            }
        }
    }
    /// The kind and shapes, e.g. `depthwise 96x96x16 -> 48x48x16 k3x3 s2`, for profiles.
    pub fn describe(&self) -> String {
        match self {
            Op::Conv(c) => format!(
                "{} {}x{}x{} -> {}x{}x{} k{}x{} s{}{}{}",
                self.kind(),
                c.ih,
                c.iw,
                c.ic,
                c.oh,
                c.ow,
                c.oc,
                c.kh,
                c.kw,
                c.sh,
                if c.res.is_some() { " +res" } else { "" },
                if c.act.is_some() { " +act" } else { "" }
            ),
            Op::Add { n, act, .. } => {
                format!("add {n}{}", if act.is_some() { " +act" } else { "" })
            }
            Op::Act { n, .. } => format!("act {n}"),
            Op::MaxPool {
                ih, iw, c, oh, ow, ..
            } => format!("maxpool {ih}x{iw}x{c} -> {oh}x{ow}x{c}"),
            Op::Pad {
                ih,
                iw,
                ic,
                oh,
                ow,
                oc,
                ..
            } => format!("pad {ih}x{iw}x{ic} -> {oh}x{ow}x{oc}"),
            Op::Concat { xs, outer, .. } => format!("concat {} inputs x {outer}", xs.len()),
            Op::ToChannelsLast { h, w, c, .. } | Op::ToRowMajor { h, w, c, .. } => {
                format!("{} {h}x{w}x{c}", self.kind())
            }
        }
    }
    pub fn kind(&self) -> &'static str {
        match self {
            Op::Conv(c) => match c.kind {
                ConvKind::Pointwise => "conv1x1",
                ConvKind::Depthwise => "depthwise",
                ConvKind::Im2col => "conv",
            },
            Op::Add { .. } => "add",
            Op::Act { .. } => "act",
            Op::MaxPool { .. } => "maxpool",
            Op::Pad { .. } => "pad",
            Op::Concat { .. } => "concat",
            Op::ToChannelsLast { .. } => "to_channels_last",
            Op::ToRowMajor { .. } => "to_row_major",
        }
    }
}

/// A graph output: its slot and its logical batch-1 shape.
#[derive(Clone, Debug)]
pub(crate) struct PlanOutput {
    pub name: String,
    pub slot: usize,
    pub shape: Vec<usize>,
}

#[derive(Clone, Debug)]
pub(crate) struct Plan {
    pub input_shape: Vec<usize>,
    pub input_slot: usize,
    pub ops: Vec<Op>,
    pub outputs: Vec<PlanOutput>,
    /// Per slot: the largest per-batch-entry size it holds.
    pub slot_len: Vec<usize>,
}

/// Why a graph cannot run natively (the caller falls back to tract).
#[derive(Debug, Clone, PartialEq)]
pub struct Unsupported(pub String);

type Consts = HashMap<String, ArrayD<f64>>;

fn input_shape(vi: &pb::ValueInfoProto) -> Option<Vec<usize>> {
    let pb::type_proto::Value::TensorType(tt) = vi.r#type.as_ref()?.value.as_ref()?;
    let dims: Vec<usize> = tt
        .shape
        .as_ref()?
        .dim
        .iter()
        .map(|d| match &d.value {
            Some(pb::tensor_shape_proto::dimension::Value::DimValue(v)) if *v > 0 => *v as usize,
            _ => 0,
        })
        .collect();
    dims.iter().all(|&d| d > 0).then_some(dims)
}

/// Reads an ONNX file into a plan. Errors are either a file problem (`Err(Err(..))`) or a graph
/// outside the native op set (`Err(Ok(Unsupported))`), which the caller answers with tract.
pub(crate) fn plan_for_path(path: &Path) -> Result<Plan, PlanError> {
    let proto = tract_onnx::onnx()
        .proto_model_for_path(path)
        .map_err(|e| PlanError::Load(format!("{e:#}")))?;
    let graph = proto
        .graph
        .ok_or_else(|| PlanError::Load("no graph".into()))?;
    let mut consts = Consts::new();
    for t in &graph.initializer {
        consts.insert(t.name.clone(), tensor_to_f64(t).map_err(PlanError::Load)?);
    }
    let inputs: Vec<&pb::ValueInfoProto> = graph
        .input
        .iter()
        .filter(|i| !consts.contains_key(&i.name))
        .collect();
    if inputs.len() != 1 {
        return Err(PlanError::Unsupported(Unsupported(format!(
            "{} graph inputs (the native engine runs single-input graphs)",
            inputs.len()
        ))));
    }
    let shape = input_shape(inputs[0]).ok_or_else(|| {
        PlanError::Unsupported(Unsupported("the input shape is not concrete".into()))
    })?;
    if shape.first() != Some(&1) {
        return Err(PlanError::Unsupported(Unsupported(format!(
            "input shape {shape:?} is not batch 1"
        ))));
    }
    let outputs: Vec<String> = graph.output.iter().map(|o| o.name.clone()).collect();
    let nodes = read_nodes(&graph, &consts).map_err(PlanError::Unsupported)?;
    let nodes = fuse(nodes, &outputs);
    let mut low = Lowering {
        vals: HashMap::new(),
        ops: Vec::new(),
        buf_len: Vec::new(),
    };
    let input_buf = low.new_buf(shape.iter().product());
    low.vals.insert(
        inputs[0].name.clone(),
        Val {
            buf: input_buf,
            shape: shape.clone(),
            cl: false,
        },
    );
    for n in nodes {
        low.lower(n).map_err(PlanError::Unsupported)?;
    }
    let mut outs = Vec::new();
    for o in &outputs {
        let v = low.get(o).map_err(PlanError::Unsupported)?;
        let v = low.row_major(v);
        outs.push((o.clone(), v));
    }
    Ok(assign_slots(low, input_buf, shape, outs))
}

#[derive(Debug)]
pub(crate) enum PlanError {
    Load(String),
    Unsupported(Unsupported),
}
