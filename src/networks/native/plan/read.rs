//! The first pass: ONNX nodes of the converted graphs' op set read into an IR, constants folded
//! into the ops that take them.

use tract_onnx::pb;

use super::super::super::engine::ndarray::ArrayD;
use super::super::super::reference::{attr_int, attr_ints};
use super::{Act, Consts, Unsupported};

/// A node after the first reading, before layouts and buffers.
#[derive(Clone, Debug)]
#[allow(clippy::large_enum_variant)]
pub(super) enum Ir {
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
    pub(super) fn output(&self) -> &str {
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
    pub(super) fn inputs(&self) -> Vec<&str> {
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
    pub(super) fn set_output(&mut self, name: String) {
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

pub(super) fn f32s(a: &ArrayD<f64>) -> Vec<f32> {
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

pub(super) fn read_nodes(graph: &pb::GraphProto, consts: &Consts) -> Result<Vec<Ir>, Unsupported> {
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
