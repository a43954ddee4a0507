//! The native engine on small graphs built here, against the independent f64 interpreter
//! (`reference.rs`): forward values, JVPs against f64 central differences, fusions and refusals.

use prost::Message;
use tract_onnx::pb;

use super::*;
use crate::networks::engine::ndarray::{ArrayD, IxDyn};
use crate::networks::reference::ReferenceGraph;

fn attr_ints(name: &str, v: &[i64]) -> pb::AttributeProto {
    pb::AttributeProto {
        name: name.into(),
        r#type: pb::attribute_proto::AttributeType::Ints as i32,
        ints: v.to_vec(),
        ..Default::default()
    }
}
fn attr_int(name: &str, v: i64) -> pb::AttributeProto {
    pb::AttributeProto {
        name: name.into(),
        r#type: pb::attribute_proto::AttributeType::Int as i32,
        i: v,
        ..Default::default()
    }
}
fn node(op: &str, ins: &[&str], out: &str, attrs: Vec<pb::AttributeProto>) -> pb::NodeProto {
    pb::NodeProto {
        op_type: op.into(),
        input: ins.iter().map(|s| s.to_string()).collect(),
        output: vec![out.into()],
        name: out.into(),
        attribute: attrs,
        ..Default::default()
    }
}
fn value_info(name: &str, shape: &[i64]) -> pb::ValueInfoProto {
    use pb::tensor_shape_proto::{Dimension, dimension::Value};
    pb::ValueInfoProto {
        name: name.into(),
        r#type: Some(pb::TypeProto {
            value: Some(pb::type_proto::Value::TensorType(pb::type_proto::Tensor {
                elem_type: 1,
                shape: Some(pb::TensorShapeProto {
                    dim: shape
                        .iter()
                        .map(|&d| Dimension {
                            value: Some(Value::DimValue(d)),
                            ..Default::default()
                        })
                        .collect(),
                }),
            })),
            ..Default::default()
        }),
        ..Default::default()
    }
}

/// Deterministic pseudo-random values in -scale..scale.
fn values(n: usize, seed: u64, scale: f32) -> Vec<f32> {
    let mut z = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    (0..n)
        .map(|_| {
            z ^= z << 13;
            z ^= z >> 7;
            z ^= z << 17;
            ((z >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0) * scale
        })
        .collect()
}

struct Builder {
    g: pb::GraphProto,
    seed: u64,
}

impl Builder {
    fn new(input: &[i64]) -> Self {
        let mut g = pb::GraphProto {
            name: "test".into(),
            ..Default::default()
        };
        g.input.push(value_info("image", input));
        Builder { g, seed: 1 }
    }
    fn f32_const(&mut self, name: &str, dims: &[i64], data: Vec<f32>) -> String {
        self.g.initializer.push(pb::TensorProto {
            name: name.into(),
            dims: dims.to_vec(),
            data_type: 1,
            raw_data: data.iter().flat_map(|v| v.to_le_bytes()).collect(),
            ..Default::default()
        });
        name.into()
    }
    fn i64_const(&mut self, name: &str, data: &[i64]) -> String {
        self.g.initializer.push(pb::TensorProto {
            name: name.into(),
            dims: vec![data.len() as i64],
            data_type: 7,
            raw_data: data.iter().flat_map(|v| v.to_le_bytes()).collect(),
            ..Default::default()
        });
        name.into()
    }
    fn random(&mut self, name: &str, dims: &[i64], scale: f32) -> String {
        self.seed += 1;
        let n = dims.iter().product::<i64>() as usize;
        let v = values(n, self.seed, scale);
        self.f32_const(name, dims, v)
    }
    fn add(&mut self, n: pb::NodeProto) -> String {
        let out = n.output[0].clone();
        self.g.node.push(n);
        out
    }
    #[allow(clippy::too_many_arguments)]
    fn conv(
        &mut self,
        x: &str,
        out: &str,
        cin: i64,
        cout: i64,
        k: i64,
        stride: i64,
        pads: [i64; 4],
        depthwise: bool,
    ) -> String {
        let wshape = [cout, if depthwise { 1 } else { cin }, k, k];
        let w = self.random(&format!("{out}_w"), &wshape, 0.5);
        let b = self.random(&format!("{out}_b"), &[cout], 0.2);
        self.add(node(
            "Conv",
            &[x, &w, &b],
            out,
            vec![
                attr_ints("kernel_shape", &[k, k]),
                attr_ints("strides", &[stride, stride]),
                attr_ints("pads", &pads),
                attr_int("group", if depthwise { cin } else { 1 }),
            ],
        ))
    }
    fn write(mut self, outputs: &[(&str, &[i64])], dir: &std::path::Path) -> std::path::PathBuf {
        for (o, s) in outputs {
            self.g.output.push(value_info(o, s));
        }
        let m = pb::ModelProto {
            ir_version: 8,
            opset_import: vec![pb::OperatorSetIdProto {
                domain: String::new(),
                version: 13,
            }],
            producer_name: "facesolve-native-tests".into(),
            graph: Some(self.g),
            ..Default::default()
        };
        let path = dir.join("model.onnx");
        std::fs::write(&path, m.encode_to_vec()).unwrap();
        path
    }
}

/// A FaceMesh-like block stack: NHWC input, a strided 3x3 stem with a PRelu in the converter's
/// a*x + (1-a)*Relu(x) form, depthwise + pointwise residual blocks, a channel pad into a
/// residual add, a max-pool, a spatial pad, a 3x3/stride-3 head, and Reshape + Concat tails.
fn block_graph(dir: &std::path::Path) -> std::path::PathBuf {
    let mut b = Builder::new(&[1, 12, 10, 3]);
    b.add(node(
        "Transpose",
        &["image"],
        "nchw",
        vec![attr_ints("perm", &[0, 3, 1, 2])],
    ));
    b.conv("nchw", "stem", 3, 8, 3, 2, [0, 0, 1, 1], false); // -> 8 x 6 x 5
    let slope = values(8, 99, 0.4);
    let one_minus: Vec<f32> = slope.iter().map(|a| 1.0 - a).collect();
    let a = b.f32_const("slope", &[8, 1, 1], slope);
    let om = b.f32_const("one_minus", &[8, 1, 1], one_minus);
    b.add(node("Mul", &["stem", &a], "ax", vec![]));
    b.add(node("Relu", &["stem"], "r", vec![]));
    b.add(node("Mul", &["r", &om], "rx", vec![]));
    b.add(node("Add", &["ax", "rx"], "p0", vec![]));
    b.conv("p0", "dw", 8, 8, 3, 1, [1, 1, 1, 1], true);
    b.conv("dw", "pw", 8, 8, 1, 1, [0, 0, 0, 0], false);
    b.add(node("Add", &["p0", "pw"], "sum", vec![]));
    let s2 = b.random("slope2", &[8, 1, 1], 0.4);
    b.add(node("PRelu", &["sum", &s2], "p1", vec![]));
    b.conv("p1", "dw2", 8, 8, 3, 2, [0, 0, 1, 1], true); // -> 8 x 3 x 2
    b.conv("dw2", "pw2", 8, 12, 1, 1, [0, 0, 0, 0], false); // -> 12 x 3 x 2
    let pool = vec![
        attr_ints("kernel_shape", &[2, 2]),
        attr_ints("strides", &[2, 2]),
    ];
    b.add(node("MaxPool", &["p1"], "mp", pool)); // -> 8 x 3 x 2
    let pads = b.i64_const("pads", &[0, 0, 0, 0, 0, 4, 0, 0]);
    b.add(node("Pad", &["mp", &pads], "padded", vec![])); // -> 12 x 3 x 2
    b.add(node("Add", &["padded", "pw2"], "sum2", vec![]));
    b.add(node("Relu", &["sum2"], "p2", vec![]));
    let pads = b.i64_const("pads_w", &[0, 0, 0, 1, 0, 0, 0, 0]);
    b.add(node("Pad", &["p2", &pads], "p2w", vec![])); // -> 12 x 3 x 3
    b.conv("p2w", "head", 12, 5, 3, 3, [0, 0, 0, 0], false); // -> 5 x 1 x 1
    b.add(node(
        "Transpose",
        &["head"],
        "head_nhwc",
        vec![attr_ints("perm", &[0, 2, 3, 1])],
    ));
    b.add(node("Identity", &["head_nhwc"], "out_head", vec![]));
    let s = b.i64_const("shape0", &[1, 5]);
    b.add(node("Reshape", &["head", &s], "out_flat", vec![]));
    b.add(node(
        "Transpose",
        &["p2"],
        "p2_nhwc",
        vec![attr_ints("perm", &[0, 2, 3, 1])],
    ));
    let s = b.i64_const("shape", &[1, 18, 4]);
    b.add(node("Reshape", &["p2_nhwc", &s], "flat", vec![]));
    b.add(node(
        "Transpose",
        &["pw2"],
        "pw2_nhwc",
        vec![attr_ints("perm", &[0, 2, 3, 1])],
    ));
    let s = b.i64_const("shape2", &[1, -1, 4]);
    b.add(node("Reshape", &["pw2_nhwc", &s], "flat2", vec![]));
    b.add(node(
        "Concat",
        &["flat", "flat2"],
        "out_cat",
        vec![attr_int("axis", 1)],
    ));
    b.write(
        &[
            ("out_head", &[1, 1, 1, 5][..]),
            ("out_flat", &[1, 5][..]),
            ("out_cat", &[1, 36, 4][..]),
        ],
        dir,
    )
}

const SHAPE: [usize; 4] = [1, 12, 10, 3];
const N: usize = 360;

fn tmpdir(tag: &str) -> tempfile::TempDir {
    tempfile::Builder::new()
        .prefix(&format!("facesolve-native-{tag}-"))
        .tempdir()
        .unwrap()
}

fn rel_err(a: &[f32], b: &[f64]) -> f64 {
    let scale = b.iter().fold(0.0f64, |m, v| m.max(v.abs())).max(1e-12);
    a.iter()
        .zip(b)
        .fold(0.0f64, |m, (&x, &y)| m.max((x as f64 - y).abs()))
        / scale
}

#[test]
fn block_graph_plans_into_fused_ops() {
    let dir = tmpdir("plan");
    let net = NativeNetwork::load(&block_graph(dir.path())).unwrap();
    // The PRelu rewrite, the first residual add and both PRelus fold into the convs; pw2 feeds
    // two ops, so its add stays (with the Relu fused); the head's Reshape needs a row-major copy.
    assert_eq!(
        net.op_summary(),
        "conv 2, depthwise 2, conv1x1 2, maxpool 1, pad 2, add 1, to_row_major 1, concat 1",
        "{net:?}"
    );
    assert_eq!(net.input_shape(), SHAPE.to_vec());
    assert_eq!(
        net.output_shapes(),
        vec![vec![1, 1, 1, 5], vec![1, 5], vec![1, 36, 4]]
    );
}

#[test]
fn forward_matches_the_f64_interpreter() {
    let dir = tmpdir("fwd");
    let path = block_graph(dir.path());
    let net = NativeNetwork::load(&path).unwrap();
    let reference = ReferenceGraph::load(&path).unwrap();
    for seed in 0..3 {
        let x = values(N, 100 + seed, 1.0);
        let got = net
            .forward(&Tensor::new(SHAPE.to_vec(), x.clone()).unwrap())
            .unwrap();
        let xd =
            ArrayD::from_shape_vec(IxDyn(&SHAPE), x.iter().map(|&v| v as f64).collect()).unwrap();
        let want = reference.run(xd.view()).unwrap();
        for (g, w) in got.iter().zip(&want) {
            assert_eq!(g.shape, w.shape());
            let w: Vec<f64> = w.iter().copied().collect();
            let e = rel_err(&g.data, &w);
            assert!(e < 1e-5, "seed {seed}: relative error {e:.3e}");
        }
    }
}

#[test]
fn jvp_matches_f64_central_differences() {
    let dir = tmpdir("jvp");
    let path = block_graph(dir.path());
    let net = NativeNetwork::load(&path).unwrap();
    let reference = ReferenceGraph::load(&path).unwrap();
    let x = values(N, 7, 1.0);
    let p = 3;
    let t = values(p * N, 8, 1.0);
    let j = net
        .jvp(
            &Tensor::new(SHAPE.to_vec(), x.clone()).unwrap(),
            &Tensor::new(vec![p, 12, 10, 3], t.clone()).unwrap(),
        )
        .unwrap();
    let fwd = net
        .forward(&Tensor::new(SHAPE.to_vec(), x.clone()).unwrap())
        .unwrap();
    assert_eq!(j.outputs, fwd, "the JVP's primal is the forward pass");
    let h = 1e-7;
    for k in 0..p {
        let eval = |sign: f64| {
            let xs: Vec<f64> = x
                .iter()
                .zip(&t[k * N..(k + 1) * N])
                .map(|(&a, &d)| a as f64 + sign * h * d as f64)
                .collect();
            reference
                .run(ArrayD::from_shape_vec(IxDyn(&SHAPE), xs).unwrap().view())
                .unwrap()
        };
        let (plus, minus) = (eval(1.0), eval(-1.0));
        for i in 0..3 {
            let cd: Vec<f64> = plus[i]
                .iter()
                .zip(minus[i].iter())
                .map(|(a, b)| (a - b) / (2.0 * h))
                .collect();
            let got = j.tangents[i].batch_entry(k);
            let e = rel_err(got, &cd);
            assert!(e < 1e-5, "tangent {k}, output {i}: relative error {e:.3e}");
        }
    }
    assert_eq!(j.tangents[0].shape, vec![p, 1, 1, 5]);
    assert_eq!(j.tangents[2].shape, vec![p, 36, 4]);
}

/// The edge cases of the kernels: channel counts that end inside vectors (5, 13, 9, 20, 70),
/// rows whose pixel counts leave partial tiles, a depthwise convolution with a Relu and one with
/// a residual and a PRelu (their tangents must be gated by the primal, not by themselves), a
/// strided depthwise, a max-pool and a head whose kernel covers its whole input (rows shorter
/// than a tile).
fn edge_graph(dir: &std::path::Path) -> std::path::PathBuf {
    let mut b = Builder::new(&EDGE_SHAPE.map(|d| d as i64));
    b.add(node(
        "Transpose",
        &["image"],
        "nchw",
        vec![attr_ints("perm", &[0, 3, 1, 2])],
    ));
    b.conv("nchw", "stem", 5, 13, 3, 1, [1, 1, 1, 1], false); // 13 x 9 x 19
    let s = b.random("s_stem", &[13, 1, 1], 0.4);
    b.add(node("PRelu", &["stem", &s], "p0", vec![]));
    b.conv("p0", "pw1", 13, 9, 1, 1, [0, 0, 0, 0], false); // 9 x 9 x 19
    b.add(node("Relu", &["pw1"], "r1", vec![]));
    b.conv("r1", "dw1", 9, 9, 3, 1, [1, 1, 1, 1], true);
    b.add(node("Relu", &["dw1"], "d1", vec![]));
    b.conv("d1", "dw2", 9, 9, 3, 1, [1, 1, 1, 1], true);
    b.add(node("Add", &["r1", "dw2"], "sum", vec![]));
    let s = b.random("s_sum", &[9, 1, 1], 0.4);
    b.add(node("PRelu", &["sum", &s], "d2", vec![]));
    b.conv("d2", "dw3", 9, 9, 3, 2, [0, 0, 1, 1], true); // 9 x 4 x 9
    b.add(node("Relu", &["dw3"], "d3", vec![]));
    b.conv("d3", "pw2", 9, 20, 1, 1, [0, 0, 0, 0], false); // 20 x 4 x 9
    let s = b.random("s_pw2", &[20, 1, 1], 0.4);
    b.add(node("PRelu", &["pw2", &s], "p2", vec![]));
    let pool = vec![
        attr_ints("kernel_shape", &[2, 2]),
        attr_ints("strides", &[2, 2]),
    ];
    b.add(node("MaxPool", &["p2"], "mp", pool)); // 20 x 2 x 4
    let w = b.random("head_w", &[70, 20, 2, 4], 0.3);
    let hb = b.random("head_b", &[70], 0.2);
    b.add(node(
        "Conv",
        &["mp", &w, &hb],
        "head",
        vec![
            attr_ints("kernel_shape", &[2, 4]),
            attr_ints("strides", &[1, 1]),
            attr_ints("pads", &[0, 0, 0, 0]),
            attr_int("group", 1),
        ],
    )); // 70 x 1 x 1
    b.add(node("Relu", &["head"], "head_r", vec![]));
    b.add(node(
        "Transpose",
        &["head_r"],
        "out_head",
        vec![attr_ints("perm", &[0, 2, 3, 1])],
    ));
    b.add(node(
        "Transpose",
        &["d3"],
        "out_d3",
        vec![attr_ints("perm", &[0, 2, 3, 1])],
    ));
    b.write(
        &[
            ("out_head", &[1, 1, 1, 70][..]),
            ("out_d3", &[1, 4, 9, 9][..]),
        ],
        dir,
    )
}

const EDGE_SHAPE: [usize; 4] = [1, 9, 19, 5];

/// The network at `path` on every kernel set this CPU runs (and only on those).
fn on_every_kernel_set(path: &std::path::Path) -> Vec<NativeNetwork> {
    let nets: Vec<NativeNetwork> = Kernels::available()
        .into_iter()
        .map(|k| NativeNetwork::load(path).unwrap().with_kernels(k).unwrap())
        .collect();
    let names: Vec<&str> = nets.iter().map(|n| n.kernels().name()).collect();
    eprintln!("kernel sets checked: {}", names.join(", "));
    nets
}

/// Forward against the f64 interpreter, and the JVP (P tangents, a count that leaves partial
/// tangent groups) against f64 central differences, on every kernel set this CPU runs.
fn check_every_kernel_set(path: &std::path::Path, shape: &[usize], seed: u64) {
    let reference = ReferenceGraph::load(path).unwrap();
    let n: usize = shape.iter().product();
    let p = 7;
    let t = values(p * n, seed + 1, 1.0);
    let mut tshape = shape.to_vec();
    tshape[0] = p;
    let tangents = Tensor::new(tshape, t.clone()).unwrap();
    let smooth = values(n, seed, 1.0);
    let x = Tensor::new(shape.to_vec(), smooth.clone()).unwrap();
    let f64_run = |dir: Option<(&[f32], f64)>| {
        let xs = smooth.iter().enumerate().map(|(i, &a)| match dir {
            Some((d, h)) => a as f64 + h * d[i] as f64,
            None => a as f64,
        });
        let xs = ArrayD::from_shape_vec(IxDyn(shape), xs.collect()).unwrap();
        reference.run(xs.view()).unwrap()
    };
    let want = f64_run(None);
    let h = 1e-7;
    let cds: Vec<Vec<Vec<f64>>> = (0..p)
        .map(|k| {
            let d = &t[k * n..(k + 1) * n];
            let (plus, minus) = (f64_run(Some((d, h))), f64_run(Some((d, -h))));
            plus.iter()
                .zip(&minus)
                .map(|(a, b)| {
                    a.iter()
                        .zip(b.iter())
                        .map(|(a, b)| (a - b) / (2.0 * h))
                        .collect()
                })
                .collect()
        })
        .collect();
    for net in on_every_kernel_set(path) {
        let name = net.kernels().name();
        let fwd = net.forward(&x).unwrap();
        for (g, w) in fwd.iter().zip(&want) {
            assert_eq!(g.shape, w.shape());
            let w: Vec<f64> = w.iter().copied().collect();
            let e = rel_err(&g.data, &w);
            assert!(
                e < 1e-5,
                "{name}: forward against f64, relative error {e:.3e}"
            );
        }
        let j = net.jvp(&x, &tangents).unwrap();
        assert_eq!(
            j.outputs, fwd,
            "{name}: the JVP's primal is the forward pass"
        );
        for (k, cd) in cds.iter().enumerate() {
            for (i, cd) in cd.iter().enumerate() {
                let e = rel_err(j.tangents[i].batch_entry(k), cd);
                assert!(
                    e < 1e-5,
                    "{name}: tangent {k}, output {i} against f64, relative error {e:.3e}"
                );
            }
        }
    }
}

#[test]
fn every_kernel_set_matches_f64_on_the_block_graph() {
    let dir = tmpdir("kernels");
    check_every_kernel_set(&block_graph(dir.path()), &SHAPE, 20);
}

#[test]
fn every_kernel_set_matches_f64_on_the_edge_graph() {
    let dir = tmpdir("edges");
    let path = edge_graph(dir.path());
    let net = NativeNetwork::load(&path).unwrap();
    // The graph must reach the cases it is for: depthwise convolutions carrying an activation,
    // one with a residual too, and a head of one pixel.
    let dw: Vec<&plan::Conv> = net
        .plan
        .ops
        .iter()
        .filter_map(|op| match op {
            plan::Op::Conv(c) if c.kind == plan::ConvKind::Depthwise => Some(&**c),
            _ => None,
        })
        .collect();
    assert_eq!(dw.len(), 3, "{}", net.op_summary());
    assert!(dw.iter().all(|c| c.act.is_some()), "{}", net.op_summary());
    assert!(dw.iter().any(|c| c.res.is_some()), "{}", net.op_summary());
    for seed in [30, 40] {
        check_every_kernel_set(&path, &EDGE_SHAPE, seed);
    }
}

/// Max-pool tangents on every kernel set against the rule computed here: each window's output
/// takes the mean of the tangents at its maxima. Distinct values take the kernels' selection
/// masks; a quantised input has ties, which fall back to shared weights.
#[test]
fn every_kernel_set_pools_tangents_by_the_tie_rule() {
    const S: [usize; 4] = [1, 4, 6, 20];
    let dir = tmpdir("pool");
    let mut b = Builder::new(&S.map(|d| d as i64));
    b.add(node(
        "Transpose",
        &["image"],
        "nchw",
        vec![attr_ints("perm", &[0, 3, 1, 2])],
    ));
    let pool = vec![
        attr_ints("kernel_shape", &[2, 2]),
        attr_ints("strides", &[2, 2]),
    ];
    b.add(node("MaxPool", &["nchw"], "mp", pool));
    b.add(node(
        "Transpose",
        &["mp"],
        "out",
        vec![attr_ints("perm", &[0, 2, 3, 1])],
    ));
    let path = b.write(&[("out", &[1, 2, 3, 20][..])], dir.path());
    let n: usize = S.iter().product();
    let (p, c) = (3, S[3]);
    let t = values(p * n, 51, 1.0);
    let tangents = Tensor::new(vec![p, 4, 6, 20], t.clone()).unwrap();
    let distinct = values(n, 50, 1.0);
    let ties: Vec<f32> = distinct.iter().map(|v| (v * 1.5).round()).collect();
    let at = |y: usize, x: usize, ch: usize| (y * S[2] + x) * c + ch;
    for (tag, xv) in [("distinct", &distinct), ("ties", &ties)] {
        let mut want = vec![0.0f64; p * 2 * 3 * c];
        let mut tied = 0;
        for k in 0..p {
            let tk = &t[k * n..(k + 1) * n];
            for (oy, ox, ch) in
                (0..2).flat_map(|y| (0..3).flat_map(move |x| (0..c).map(move |ch| (y, x, ch))))
            {
                let win: Vec<usize> = (0..4)
                    .map(|i| at(2 * oy + i / 2, 2 * ox + i % 2, ch))
                    .collect();
                let m = win.iter().map(|&i| xv[i]).fold(f32::NEG_INFINITY, f32::max);
                let hits: Vec<usize> = win.into_iter().filter(|&i| xv[i] == m).collect();
                tied += (hits.len() > 1) as usize;
                want[k * 6 * c + (oy * 3 + ox) * c + ch] =
                    hits.iter().map(|&i| tk[i] as f64).sum::<f64>() / hits.len() as f64;
            }
        }
        assert_eq!(tied > 0, tag == "ties", "{tag}: {tied} tied windows");
        let x = Tensor::new(S.to_vec(), xv.clone()).unwrap();
        for net in on_every_kernel_set(&path) {
            let j = net.jvp(&x, &tangents).unwrap();
            let e = rel_err(&j.tangents[0].data, &want);
            assert!(
                e < 1e-6,
                "{} {tag}: relative error {e:.3e}",
                net.kernels().name()
            );
        }
    }
}

#[test]
fn kernel_sets_parse_and_refuse_what_the_cpu_lacks() {
    assert_eq!("AVX2".parse::<Kernels>(), Ok(Kernels::Avx2));
    assert_eq!(" avx-512 ".parse::<Kernels>(), Ok(Kernels::Avx512));
    assert_eq!("portable".parse::<Kernels>(), Ok(Kernels::Portable));
    let e = "sse2".parse::<Kernels>().unwrap_err();
    assert!(e.contains(KERNELS_ENV) && e.contains("sse2"), "{e}");
    let have = Kernels::available();
    assert_eq!(have.last(), Some(&Kernels::Portable));
    assert_eq!(have[0], Kernels::best());
    #[cfg(target_arch = "x86_64")]
    {
        let avx2 = std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma");
        assert_eq!(have.contains(&Kernels::Avx2), avx2);
        assert_eq!(
            have.contains(&Kernels::Avx512),
            std::is_x86_feature_detected!("avx512f")
        );
    }
    let dir = tmpdir("sets");
    let path = block_graph(dir.path());
    for k in Kernels::ALL {
        match NativeNetwork::load(&path).unwrap().with_kernels(k) {
            Ok(net) => {
                assert!(have.contains(&k));
                assert_eq!(net.kernels(), k);
            }
            Err(e) => {
                assert!(!have.contains(&k), "{e}");
                let msg = e.to_string();
                assert!(msg.contains(k.name()) && msg.contains("portable"), "{msg}");
            }
        }
    }
}

#[test]
fn unsupported_ops_are_named() {
    let dir = tmpdir("unsup");
    let mut b = Builder::new(&[1, 4]);
    b.add(node("Sigmoid", &["image"], "y", vec![]));
    let path = b.write(&[("y", &[1, 4][..])], dir.path());
    let err = NativeNetwork::load(&path).unwrap_err();
    assert!(matches!(err, NativeError::Unsupported { .. }), "{err}");
    let msg = err.to_string();
    assert!(
        msg.contains("model.onnx") && msg.contains("Sigmoid"),
        "{msg}"
    );
    let err = NativeNetwork::load(&dir.path().join("missing.onnx")).unwrap_err();
    assert!(matches!(err, NativeError::Load { .. }), "{err}");
}

#[test]
fn bad_shapes_are_errors() {
    let dir = tmpdir("shape");
    let net = NativeNetwork::load(&block_graph(dir.path())).unwrap();
    let x = Tensor::new(vec![1, 10, 12, 3], vec![0.0; N]).unwrap();
    let e = net.forward(&x).unwrap_err().to_string();
    assert!(e.contains("[1, 10, 12, 3]"), "{e}");
    let x = Tensor::new(SHAPE.to_vec(), vec![0.0; N]).unwrap();
    let t = Tensor::new(vec![0, 12, 10, 3], vec![]).unwrap();
    assert!(net.jvp(&x, &t).is_err());
}

#[test]
fn engine_names_parse() {
    assert_eq!("tract".parse::<EngineKind>(), Ok(EngineKind::Tract));
    assert_eq!(" Native ".parse::<EngineKind>(), Ok(EngineKind::Native));
    let e = "onnxruntime".parse::<EngineKind>().unwrap_err();
    assert!(e.contains(ENGINE_ENV) && e.contains("onnxruntime"), "{e}");
}
