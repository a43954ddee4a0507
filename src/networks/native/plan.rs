//! From an ONNX file to an execution plan for the native engine: a short list of fused ops
//! (conv + bias + residual + activation, add + activation, max-pool, channel pad, concat) over
//! numbered buffers, with buffers reused once their values are dead.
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
use super::super::reference::{attr_int, attr_ints, tensor_to_f64};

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

/// A node after the first reading, before layouts and buffers.
#[derive(Clone, Debug)]
#[allow(clippy::large_enum_variant)]
enum Ir {
    Conv {
        x: String,
        y: String,
        res: Option<String>,
        w: ArrayD<f64>,
        b: Option<ArrayD<f64>>,
        strides: Vec<i64>,
        pads: Vec<i64>,
        group: i64,
        act: Option<Act>,
    },
    Add {
        a: String,
        b: String,
        y: String,
        act: Option<Act>,
    },
    Act {
        x: String,
        y: String,
        act: Act,
    },
    MaxPool {
        x: String,
        y: String,
        kernel: Vec<i64>,
    },
    Pad {
        x: String,
        y: String,
        pads: Vec<i64>,
    },
    Transpose {
        x: String,
        y: String,
        perm: Vec<i64>,
    },
    Reshape {
        x: String,
        y: String,
        shape: Vec<i64>,
    },
    Concat {
        xs: Vec<String>,
        y: String,
        axis: i64,
    },
    Identity {
        x: String,
        y: String,
    },
}

impl Ir {
    fn output(&self) -> &str {
        match self {
            Ir::Conv { y, .. }
            | Ir::Add { y, .. }
            | Ir::Act { y, .. }
            | Ir::MaxPool { y, .. }
            | Ir::Pad { y, .. }
            | Ir::Transpose { y, .. }
            | Ir::Reshape { y, .. }
            | Ir::Concat { y, .. }
            | Ir::Identity { y, .. } => y,
        }
    }
    fn inputs(&self) -> Vec<&str> {
        match self {
            Ir::Conv { x, res, .. } => std::iter::once(x.as_str()).chain(res.as_deref()).collect(),
            Ir::Add { a, b, .. } => vec![a, b],
            Ir::Act { x, .. }
            | Ir::MaxPool { x, .. }
            | Ir::Pad { x, .. }
            | Ir::Transpose { x, .. }
            | Ir::Reshape { x, .. }
            | Ir::Identity { x, .. } => vec![x],
            Ir::Concat { xs, .. } => xs.iter().map(|s| s.as_str()).collect(),
        }
    }
    fn set_output(&mut self, name: String) {
        match self {
            Ir::Conv { y, .. }
            | Ir::Add { y, .. }
            | Ir::Act { y, .. }
            | Ir::MaxPool { y, .. }
            | Ir::Pad { y, .. }
            | Ir::Transpose { y, .. }
            | Ir::Reshape { y, .. }
            | Ir::Concat { y, .. }
            | Ir::Identity { y, .. } => *y = name,
        }
    }
}

fn f32s(a: &ArrayD<f64>) -> Vec<f32> {
    a.iter().map(|&v| v as f32).collect()
}

/// A constant usable as per-channel gains: a scalar or [C,1,1] / [1,C,1,1].
fn channel_gains(a: &ArrayD<f64>) -> Option<Vec<f32>> {
    let s = a.shape();
    let ok = match s.len() {
        0 => true,
        1 => s[0] == 1,
        3 => s[1] == 1 && s[2] == 1,
        4 => s[0] == 1 && s[2] == 1 && s[3] == 1,
        _ => false,
    };
    ok.then(|| f32s(a))
}

fn read_nodes(graph: &pb::GraphProto, consts: &Consts) -> Result<Vec<Ir>, Unsupported> {
    let mut out = Vec::new();
    for n in &graph.node {
        let un = |why: &str| {
            Unsupported(format!(
                "node {} ({}): {why}",
                if n.name.is_empty() {
                    n.output.first().map_or("?", |s| s.as_str())
                } else {
                    &n.name
                },
                n.op_type
            ))
        };
        if n.output.len() != 1 {
            return Err(un("more than one output"));
        }
        let y = n.output[0].clone();
        let input = |i: usize| -> Result<String, Unsupported> {
            n.input
                .get(i)
                .filter(|s| !s.is_empty())
                .cloned()
                .ok_or_else(|| un(&format!("missing input {i}")))
        };
        let constant = |i: usize| -> Result<&ArrayD<f64>, Unsupported> {
            consts
                .get(&input(i)?)
                .ok_or_else(|| un(&format!("input {i} must be a constant")))
        };
        let var = |i: usize| -> Result<String, Unsupported> {
            let s = input(i)?;
            if consts.contains_key(&s) {
                Err(un(&format!("input {i} is a constant")))
            } else {
                Ok(s)
            }
        };
        let ir = match n.op_type.as_str() {
            "Conv" => {
                if attr_ints(n, "dilations", &[1, 1]).iter().any(|&d| d != 1) {
                    return Err(un("dilated convolution"));
                }
                let pad_mode = n
                    .attribute
                    .iter()
                    .find(|a| a.name == "auto_pad")
                    .map(|a| String::from_utf8_lossy(&a.s).into_owned());
                if pad_mode.is_some_and(|m| m != "NOTSET") {
                    return Err(un("auto_pad"));
                }
                let w = constant(1)?.clone();
                if w.ndim() != 4 {
                    return Err(un("only 2-D convolutions"));
                }
                let b = if n.input.len() > 2 && !n.input[2].is_empty() {
                    Some(constant(2)?.clone())
                } else {
                    None
                };
                Ir::Conv {
                    x: var(0)?,
                    y,
                    res: None,
                    w,
                    b,
                    strides: attr_ints(n, "strides", &[1, 1]),
                    pads: attr_ints(n, "pads", &[0, 0, 0, 0]),
                    group: attr_int(n, "group", 1),
                    act: None,
                }
            }
            "Relu" => Ir::Act {
                x: var(0)?,
                y,
                act: Act::relu(),
            },
            "PRelu" => {
                let slope = channel_gains(constant(1)?).ok_or_else(|| un("slope shape"))?;
                Ir::Act {
                    x: var(0)?,
                    y,
                    act: Act {
                        pos: vec![1.0],
                        neg: slope,
                    },
                }
            }
            "Mul" => {
                let (x, c) = match (consts.get(&input(0)?), consts.get(&input(1)?)) {
                    (None, Some(c)) => (input(0)?, c),
                    (Some(c), None) => (input(1)?, c),
                    _ => return Err(un("only a product with a per-channel constant")),
                };
                let g = channel_gains(c).ok_or_else(|| un("multiplier is not per-channel"))?;
                Ir::Act {
                    x,
                    y,
                    act: Act {
                        pos: g.clone(),
                        neg: g,
                    },
                }
            }
            "Add" => Ir::Add {
                a: var(0)?,
                b: var(1)?,
                y,
                act: None,
            },
            "MaxPool" => {
                let kernel = attr_ints(n, "kernel_shape", &[]);
                let strides = attr_ints(n, "strides", &[1, 1]);
                let pads = attr_ints(n, "pads", &[0, 0, 0, 0]);
                if kernel.len() != 2
                    || kernel != strides
                    || pads.iter().any(|&p| p != 0)
                    || attr_int(n, "ceil_mode", 0) != 0
                    || attr_ints(n, "dilations", &[1, 1]).iter().any(|&d| d != 1)
                {
                    return Err(un("only kernel == stride, no padding, no dilation"));
                }
                Ir::MaxPool {
                    x: var(0)?,
                    y,
                    kernel,
                }
            }
            "Pad" => {
                let mode = n.attribute.iter().find(|a| a.name == "mode").map_or_else(
                    || "constant".to_string(),
                    |a| String::from_utf8_lossy(&a.s).into_owned(),
                );
                if mode != "constant" {
                    return Err(un("only constant padding"));
                }
                if n.input.len() > 2
                    && !n.input[2].is_empty()
                    && constant(2)?.iter().any(|&v| v != 0.0)
                {
                    return Err(un("only zero padding"));
                }
                Ir::Pad {
                    x: var(0)?,
                    y,
                    pads: constant(1)?.iter().map(|&v| v as i64).collect(),
                }
            }
            "Transpose" => Ir::Transpose {
                x: var(0)?,
                y,
                perm: attr_ints(n, "perm", &[]),
            },
            "Reshape" => Ir::Reshape {
                x: var(0)?,
                y,
                shape: constant(1)?.iter().map(|&v| v as i64).collect(),
            },
            "Concat" => Ir::Concat {
                xs: (0..n.input.len()).map(var).collect::<Result<_, _>>()?,
                y,
                axis: attr_int(n, "axis", 0),
            },
            "Identity" => Ir::Identity { x: var(0)?, y },
            _ => return Err(un("op not supported by the native engine")),
        };
        out.push(ir);
    }
    Ok(out)
}

/// Uses of each value (graph outputs count as a use that pins it).
fn uses(nodes: &[Option<Ir>], outputs: &[String]) -> HashMap<String, usize> {
    let mut u = HashMap::new();
    for n in nodes.iter().flatten() {
        for i in n.inputs() {
            *u.entry(i.to_string()).or_insert(0) += 1;
        }
    }
    for o in outputs {
        *u.entry(o.clone()).or_insert(0) += 1;
    }
    u
}

fn producers(nodes: &[Option<Ir>]) -> HashMap<String, usize> {
    nodes
        .iter()
        .enumerate()
        .filter_map(|(i, n)| n.as_ref().map(|n| (n.output().to_string(), i)))
        .collect()
}

/// Peephole fusions; each keeps the graph's values exactly (up to f32 rounding of the gains).
fn fuse(nodes: Vec<Ir>, outputs: &[String]) -> Vec<Ir> {
    let mut nodes: Vec<Option<Ir>> = nodes.into_iter().map(Some).collect();
    // 1. Act(Act(x)) -> Act(x) when the inner one keeps signs (Relu, then Mul: PRelu's rewrite).
    let single = |u: &HashMap<String, usize>, s: &str| u.get(s) == Some(&1);
    for i in 0..nodes.len() {
        let (u, p) = (uses(&nodes, outputs), producers(&nodes));
        let Some(Ir::Act { x, act, .. }) = &nodes[i] else {
            continue;
        };
        let Some(&j) = p.get(x.as_str()) else {
            continue;
        };
        if !single(&u, x) {
            continue;
        }
        if let Some(Ir::Act {
            x: inner_x,
            act: inner,
            ..
        }) = &nodes[j]
            && let Some(fused) = inner.then(act)
        {
            let inner_x = inner_x.clone();
            if let Some(Ir::Act { x, act, .. }) = &mut nodes[i] {
                *x = inner_x;
                *act = fused;
            }
            nodes[j] = None;
        }
    }
    // 2. Add(Act1(x), Act2(x)) -> Act(x) (a*x + (1-a)*Relu(x) is a PRelu).
    for i in 0..nodes.len() {
        let (u, p) = (uses(&nodes, outputs), producers(&nodes));
        let Some(Ir::Add { a, b, y, act: None }) = &nodes[i] else {
            continue;
        };
        let (Some(&ja), Some(&jb)) = (p.get(a.as_str()), p.get(b.as_str())) else {
            continue;
        };
        if ja == jb || !single(&u, a) || !single(&u, b) {
            continue;
        }
        if let (Some(Ir::Act { x: xa, act: aa, .. }), Some(Ir::Act { x: xb, act: ab, .. })) =
            (&nodes[ja], &nodes[jb])
            && xa == xb
            && let Some(sum) = aa.plus(ab)
        {
            let fused = Ir::Act {
                x: xa.clone(),
                y: y.clone(),
                act: sum,
            };
            nodes[i] = Some(fused);
            nodes[ja] = None;
            nodes[jb] = None;
        }
    }
    // 3. Add(r, Conv(x)) -> Conv(x) + r, run where the Add was.
    for i in 0..nodes.len() {
        let (u, p) = (uses(&nodes, outputs), producers(&nodes));
        let Some(Ir::Add { a, b, y, act: None }) = &nodes[i] else {
            continue;
        };
        let pick = [(b, a), (a, b)].into_iter().find_map(|(conv_out, other)| {
            let &j = p.get(conv_out.as_str())?;
            let ok = matches!(
                &nodes[j],
                Some(Ir::Conv {
                    res: None,
                    act: None,
                    ..
                })
            ) && single(&u, conv_out)
                && conv_out != other;
            ok.then(|| (j, other.clone()))
        });
        if let Some((j, other)) = pick {
            let y = y.clone();
            let mut conv = nodes[j].take().expect("producer");
            if let Ir::Conv { res, .. } = &mut conv {
                *res = Some(other);
            }
            conv.set_output(y);
            nodes[i] = Some(conv);
        }
    }
    // 4. Act(Conv/Add(..)) -> one op with the activation in its epilogue.
    for i in 0..nodes.len() {
        let (u, p) = (uses(&nodes, outputs), producers(&nodes));
        let Some(Ir::Act { x, y, act }) = &nodes[i] else {
            continue;
        };
        let Some(&j) = p.get(x.as_str()) else {
            continue;
        };
        if !single(&u, x) {
            continue;
        }
        let (y, new_act) = (y.clone(), act.clone());
        let fusable = matches!(
            &nodes[j],
            Some(Ir::Conv { act: None, .. }) | Some(Ir::Add { act: None, .. })
        );
        if fusable {
            let mut prod = nodes[j].take().expect("producer");
            match &mut prod {
                Ir::Conv { act, .. } | Ir::Add { act, .. } => *act = Some(new_act),
                _ => unreachable!("checked above"),
            }
            prod.set_output(y);
            nodes[i] = Some(prod);
        }
    }
    nodes.into_iter().flatten().collect()
}

/// A value during lowering: its buffer, logical batch-1 shape, and whether it is stored
/// channels-last (4-D logical NCHW held as NHWC).
#[derive(Clone, Debug)]
struct Val {
    buf: usize,
    shape: Vec<usize>,
    cl: bool,
}

struct Lowering {
    vals: HashMap<String, Val>,
    ops: Vec<Op>,
    buf_len: Vec<usize>,
}

impl Lowering {
    fn new_buf(&mut self, len: usize) -> usize {
        self.buf_len.push(len);
        self.buf_len.len() - 1
    }
    fn get(&self, name: &str) -> Result<Val, Unsupported> {
        self.vals
            .get(name)
            .cloned()
            .ok_or_else(|| Unsupported(format!("value {name} is used before it is produced")))
    }
    /// The value in row-major order of its logical shape.
    fn row_major(&mut self, v: Val) -> Val {
        if !v.cl {
            return v;
        }
        let (c, h, w) = (v.shape[1], v.shape[2], v.shape[3]);
        let y = self.new_buf(c * h * w);
        self.ops.push(Op::ToRowMajor {
            x: v.buf,
            y,
            h,
            w,
            c,
        });
        Val {
            buf: y,
            shape: v.shape,
            cl: false,
        }
    }
    /// A 4-D value channels-last (a copy if it is row-major NCHW).
    fn channels_last(&mut self, v: Val) -> Val {
        if v.cl || v.shape.len() != 4 {
            return v;
        }
        let (c, h, w) = (v.shape[1], v.shape[2], v.shape[3]);
        let y = self.new_buf(c * h * w);
        self.ops.push(Op::ToChannelsLast {
            x: v.buf,
            y,
            h,
            w,
            c,
        });
        Val {
            buf: y,
            shape: v.shape,
            cl: true,
        }
    }
    fn chw(v: &Val, what: &str) -> Result<(usize, usize, usize), Unsupported> {
        if !v.cl || v.shape.len() != 4 || v.shape[0] != 1 {
            return Err(Unsupported(format!(
                "{what} needs a batch-1 NCHW activation, got shape {:?}",
                v.shape
            )));
        }
        Ok((v.shape[1], v.shape[2], v.shape[3]))
    }

    fn lower(&mut self, ir: Ir) -> Result<(), Unsupported> {
        let name = ir.output().to_string();
        let un = |why: String| Unsupported(format!("{name}: {why}"));
        let val = match ir {
            Ir::Identity { x, .. } => self.get(&x)?,
            Ir::Transpose { x, perm, .. } => {
                let v = self.get(&x)?;
                if perm.iter().enumerate().all(|(i, &p)| p == i as i64) {
                    v
                } else if v.shape.len() == 4 && !v.cl && perm == [0, 3, 1, 2] {
                    let s = &v.shape;
                    Val {
                        buf: v.buf,
                        shape: vec![s[0], s[3], s[1], s[2]],
                        cl: true,
                    }
                } else if v.cl && perm == [0, 2, 3, 1] {
                    let s = &v.shape;
                    Val {
                        buf: v.buf,
                        shape: vec![s[0], s[2], s[3], s[1]],
                        cl: false,
                    }
                } else {
                    return Err(un(format!("Transpose {perm:?} of a {:?} tensor", v.shape)));
                }
            }
            Ir::Reshape { x, shape, .. } => {
                let v = self.get(&x)?;
                let v = self.row_major(v);
                let total: usize = v.shape.iter().product();
                let mut out: Vec<i64> = shape
                    .iter()
                    .enumerate()
                    .map(|(i, &d)| {
                        if d == 0 {
                            v.shape.get(i).map_or(0, |&s| s as i64)
                        } else {
                            d
                        }
                    })
                    .collect();
                if let Some(k) = out.iter().position(|&d| d == -1) {
                    let known: i64 = out.iter().filter(|&&d| d != -1).product();
                    out[k] = if known > 0 { total as i64 / known } else { 0 };
                }
                let out: Vec<usize> = out.iter().map(|&d| d.max(0) as usize).collect();
                if out.iter().product::<usize>() != total || out.first() != Some(&1) {
                    return Err(un(format!(
                        "Reshape {:?} -> {shape:?} must keep the size and a batch of 1",
                        v.shape
                    )));
                }
                Val {
                    buf: v.buf,
                    shape: out,
                    cl: false,
                }
            }
            Ir::Act { x, act, .. } => {
                let mut v = self.get(&x)?;
                if act.pos.len().max(act.neg.len()) > 1 {
                    v = self.channels_last(v);
                }
                let inner = if v.cl {
                    v.shape[1]
                } else {
                    *v.shape.last().unwrap_or(&1)
                };
                let per_channel = act.pos.len().max(act.neg.len()) > 1;
                if per_channel && !v.cl {
                    return Err(un("per-channel gains on a non-NCHW tensor".into()));
                }
                let act = act
                    .expanded(inner)
                    .ok_or_else(|| un(format!("gains do not match {inner} channels")))?;
                let n: usize = v.shape.iter().product();
                let y = self.new_buf(n);
                self.ops.push(Op::Act {
                    x: v.buf,
                    y,
                    n,
                    act,
                });
                Val { buf: y, ..v }
            }
            Ir::Add { a, b, act, .. } => {
                let (mut va, mut vb) = (self.get(&a)?, self.get(&b)?);
                if va.cl != vb.cl {
                    va = self.channels_last(va);
                    vb = self.channels_last(vb);
                }
                if va.shape != vb.shape || va.cl != vb.cl {
                    return Err(un(format!(
                        "Add of {:?} and {:?} (broadcasting is not supported)",
                        va.shape, vb.shape
                    )));
                }
                let inner = if va.cl {
                    va.shape[1]
                } else {
                    *va.shape.last().unwrap_or(&1)
                };
                let act = match act {
                    Some(a) => Some(a.expanded(inner).ok_or_else(|| un("gains".into()))?),
                    None => None,
                };
                let n: usize = va.shape.iter().product();
                let y = self.new_buf(n);
                self.ops.push(Op::Add {
                    a: va.buf,
                    b: vb.buf,
                    y,
                    n,
                    act,
                });
                Val { buf: y, ..va }
            }
            Ir::MaxPool { x, kernel, .. } => {
                let v = self.get(&x)?;
                let v = self.channels_last(v);
                let (c, ih, iw) = Self::chw(&v, "MaxPool")?;
                let (kh, kw) = (kernel[0] as usize, kernel[1] as usize);
                if kh == 0 || kw == 0 || kh > ih || kw > iw {
                    return Err(un(format!("kernel {kernel:?} on {ih}x{iw}")));
                }
                let (oh, ow) = (ih / kh, iw / kw);
                let y = self.new_buf(c * oh * ow);
                self.ops.push(Op::MaxPool {
                    x: v.buf,
                    y,
                    ih,
                    iw,
                    c,
                    oh,
                    ow,
                    kh,
                    kw,
                });
                Val {
                    buf: y,
                    shape: vec![1, c, oh, ow],
                    cl: true,
                }
            }
            Ir::Pad { x, pads, .. } => {
                let v = self.get(&x)?;
                let v = self.channels_last(v);
                let (ic, ih, iw) = Self::chw(&v, "Pad")?;
                if pads.len() != 8 || pads[0] != 0 || pads[4] != 0 || pads.iter().any(|&p| p < 0) {
                    return Err(un(format!("pads {pads:?}")));
                }
                let p: Vec<usize> = pads.iter().map(|&p| p as usize).collect();
                let (oc, oh, ow) = (ic + p[1] + p[5], ih + p[2] + p[6], iw + p[3] + p[7]);
                let y = self.new_buf(oc * oh * ow);
                self.ops.push(Op::Pad {
                    x: v.buf,
                    y,
                    ih,
                    iw,
                    ic,
                    oh,
                    ow,
                    oc,
                    before: [p[2], p[3], p[1]],
                });
                Val {
                    buf: y,
                    shape: vec![1, oc, oh, ow],
                    cl: true,
                }
            }
            Ir::Concat { xs, axis, .. } => {
                let vals: Vec<Val> = xs.iter().map(|x| self.get(x)).collect::<Result<_, _>>()?;
                let vals: Vec<Val> = vals.into_iter().map(|v| self.row_major(v)).collect();
                let rank = vals[0].shape.len() as i64;
                let axis = if axis < 0 { axis + rank } else { axis };
                if axis <= 0 || axis >= rank {
                    return Err(un(format!("Concat along axis {axis}")));
                }
                let axis = axis as usize;
                let mut shape = vals[0].shape.clone();
                shape[axis] = 0;
                for v in &vals {
                    let same = v.shape.len() == shape.len()
                        && (0..shape.len()).all(|i| i == axis || v.shape[i] == shape[i]);
                    if !same {
                        return Err(un(format!(
                            "Concat of {:?} and {:?}",
                            vals[0].shape, v.shape
                        )));
                    }
                    shape[axis] += v.shape[axis];
                }
                let outer: usize = shape[1..axis].iter().product();
                let xs = vals
                    .iter()
                    .map(|v| (v.buf, v.shape[axis..].iter().product()))
                    .collect();
                let y = self.new_buf(shape.iter().product());
                self.ops.push(Op::Concat { xs, y, outer });
                Val {
                    buf: y,
                    shape,
                    cl: false,
                }
            }
            Ir::Conv {
                x,
                res,
                w,
                b,
                strides,
                pads,
                group,
                act,
                ..
            } => {
                let v = self.get(&x)?;
                let v = self.channels_last(v);
                let (ic, ih, iw) = Self::chw(&v, "Conv")?;
                let ws = w.shape().to_vec();
                let (oc, wic, kh, kw) = (ws[0], ws[1], ws[2], ws[3]);
                if strides.len() != 2 || pads.len() != 4 || strides.iter().any(|&s| s < 1) {
                    return Err(un(format!("strides {strides:?} pads {pads:?}")));
                }
                if pads.iter().any(|&p| p < 0) {
                    return Err(un(format!("negative pads {pads:?}")));
                }
                let (sh, sw) = (strides[0] as usize, strides[1] as usize);
                let p: Vec<usize> = pads.iter().map(|&p| p as usize).collect();
                let (hp, wp) = (ih + p[0] + p[2], iw + p[1] + p[3]);
                if hp < kh || wp < kw {
                    return Err(un("kernel larger than the padded input".into()));
                }
                let (oh, ow) = ((hp - kh) / sh + 1, (wp - kw) / sw + 1);
                let kind = if group == 1 && wic == ic {
                    if kh == 1 && kw == 1 && sh == 1 && sw == 1 && p.iter().all(|&q| q == 0) {
                        ConvKind::Pointwise
                    } else {
                        ConvKind::Im2col
                    }
                } else if group as usize == ic && oc == ic && wic == 1 {
                    ConvKind::Depthwise
                } else {
                    return Err(un(format!(
                        "grouped convolution (group {group}, weights {ws:?}, {ic} channels)"
                    )));
                };
                // ONNX weights [oc, ic/g, kh, kw] -> [kh, kw, ic, oc] (or [kh, kw, c]).
                let wf = w.as_standard_layout();
                let wf = wf.as_slice().expect("standard layout");
                let mut wt = vec![0f32; w.len()];
                for o in 0..oc {
                    for i in 0..wic {
                        for y in 0..kh {
                            for xx in 0..kw {
                                let val = wf[((o * wic + i) * kh + y) * kw + xx] as f32;
                                let at = match kind {
                                    ConvKind::Depthwise => (y * kw + xx) * oc + o,
                                    _ => ((y * kw + xx) * ic + i) * oc + o,
                                };
                                wt[at] = val;
                            }
                        }
                    }
                }
                let bias = match &b {
                    Some(b) if b.len() == oc => f32s(b),
                    Some(b) => return Err(un(format!("bias of {} values for {oc}", b.len()))),
                    None => vec![0.0; oc],
                };
                let res_buf = match res {
                    Some(r) => {
                        let rv = self.get(&r)?;
                        let rv = self.channels_last(rv);
                        if !rv.cl || rv.shape != [1, oc, oh, ow] {
                            return Err(un(format!("residual of shape {:?}", rv.shape)));
                        }
                        Some(rv.buf)
                    }
                    None => None,
                };
                let act = match act {
                    Some(a) => Some(a.expanded(oc).ok_or_else(|| un("gains".into()))?),
                    None => None,
                };
                let y = self.new_buf(oc * oh * ow);
                self.ops.push(Op::Conv(Box::new(Conv {
                    x: v.buf,
                    y,
                    res: res_buf,
                    kind,
                    ih,
                    iw,
                    ic,
                    oh,
                    ow,
                    oc,
                    kh,
                    kw,
                    sh,
                    sw,
                    pt: p[0],
                    pl: p[1],
                    w: wt,
                    bias,
                    act,
                })));
                Val {
                    buf: y,
                    shape: vec![1, oc, oh, ow],
                    cl: true,
                }
            }
        };
        self.vals.insert(name, val);
        Ok(())
    }
}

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

/// Maps buffers to reusable slots by liveness.
fn assign_slots(
    low: Lowering,
    input_buf: usize,
    input_shape: Vec<usize>,
    outs: Vec<(String, Val)>,
) -> Plan {
    let nb = low.buf_len.len();
    let mut last = vec![0usize; nb];
    for (i, op) in low.ops.iter().enumerate() {
        for b in op.inputs() {
            last[b] = last[b].max(i);
        }
        last[op.output()] = last[op.output()].max(i);
    }
    for (_, v) in &outs {
        last[v.buf] = usize::MAX;
    }
    let mut slot_of = vec![usize::MAX; nb];
    let mut slot_len: Vec<usize> = Vec::new();
    let mut free: Vec<usize> = Vec::new();
    let take = |len: usize, free: &mut Vec<usize>, slot_len: &mut Vec<usize>| -> usize {
        // The smallest free slot that fits, else the largest free one (it grows), else a new one.
        let fit = free
            .iter()
            .enumerate()
            .filter(|(_, s)| slot_len[**s] >= len)
            .min_by_key(|(_, s)| slot_len[**s])
            .or_else(|| free.iter().enumerate().max_by_key(|(_, s)| slot_len[**s]))
            .map(|(i, _)| i);
        let s = match fit {
            Some(i) => free.swap_remove(i),
            None => {
                slot_len.push(0);
                slot_len.len() - 1
            }
        };
        slot_len[s] = slot_len[s].max(len);
        s
    };
    slot_of[input_buf] = take(low.buf_len[input_buf], &mut free, &mut slot_len);
    for (i, op) in low.ops.iter().enumerate() {
        let y = op.output();
        slot_of[y] = take(low.buf_len[y], &mut free, &mut slot_len);
        let mut ins = op.inputs();
        ins.sort_unstable();
        ins.dedup();
        for b in ins {
            if last[b] == i {
                free.push(slot_of[b]);
            }
        }
        if last[y] == i {
            free.push(slot_of[y]);
        }
    }
    let mut ops = low.ops;
    for op in &mut ops {
        op.remap(&|b| slot_of[b]);
    }
    Plan {
        input_slot: slot_of[input_buf],
        input_shape,
        ops,
        outputs: outs
            .into_iter()
            .map(|(name, v)| PlanOutput {
                name,
                slot: slot_of[v.buf],
                shape: v.shape,
            })
            .collect(),
        slot_len,
    }
}
