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

/// Both kernel sets against an independent path on every CPU: the portable kernels (and the
/// AVX-512 ones where the CPU has them) against the f64 interpreter, forward and the JVP on a
/// smooth input (f64 central differences). Where both kernel sets run, also against each other,
/// forward and JVP, with max-pool ties (a quantised input, where central differences are
/// undefined) and a tangent count that leaves a partial group.
#[test]
fn fast_and_portable_kernels_agree() {
    let dir = tmpdir("kernels");
    let path = block_graph(dir.path());
    let reference = ReferenceGraph::load(&path).unwrap();
    let portable = NativeNetwork::load(&path).unwrap().with_portable_kernels();
    let fast = kernels::fast_kernels(true).then(|| NativeNetwork::load(&path).unwrap());
    let p = 7;
    let t = values(p * N, 21, 1.0);
    let tangents = Tensor::new(vec![p, 12, 10, 3], t.clone()).unwrap();
    let smooth = values(N, 20, 1.0);
    let x = Tensor::new(SHAPE.to_vec(), smooth.clone()).unwrap();
    let f64_run = |x: &[f32], dir: Option<(&[f32], f64)>| {
        let xs = x.iter().enumerate().map(|(i, &a)| match dir {
            Some((d, h)) => a as f64 + h * d[i] as f64,
            None => a as f64,
        });
        let xs = ArrayD::from_shape_vec(IxDyn(&SHAPE), xs.collect()).unwrap();
        reference.run(xs.view()).unwrap()
    };
    let want = f64_run(&smooth, None);
    let h = 1e-7;
    for (name, net) in
        std::iter::once(("portable", &portable)).chain(fast.iter().map(|f| ("avx-512", f)))
    {
        for (g, w) in net.forward(&x).unwrap().iter().zip(&want) {
            let w: Vec<f64> = w.iter().copied().collect();
            let e = rel_err(&g.data, &w);
            assert!(
                e < 1e-5,
                "{name}: forward against f64, relative error {e:.3e}"
            );
        }
        let j = net.jvp(&x, &tangents).unwrap();
        for k in 0..p {
            let d = &t[k * N..(k + 1) * N];
            let (plus, minus) = (
                f64_run(&smooth, Some((d, h))),
                f64_run(&smooth, Some((d, -h))),
            );
            for (i, (a, b)) in plus.iter().zip(&minus).enumerate() {
                let cd: Vec<f64> = a
                    .iter()
                    .zip(b.iter())
                    .map(|(a, b)| (a - b) / (2.0 * h))
                    .collect();
                let e = rel_err(j.tangents[i].batch_entry(k), &cd);
                assert!(
                    e < 1e-5,
                    "{name}: tangent {k}, output {i} against f64, relative error {e:.3e}"
                );
            }
        }
    }
    let Some(fast) = fast else {
        eprintln!("no AVX-512 on this CPU: the portable kernels were checked against f64 only");
        return;
    };
    for (tag, x) in [
        ("smooth", smooth.clone()),
        (
            "ties",
            values(N, 22, 1.0)
                .iter()
                .map(|v| (v * 2.0).round() / 2.0)
                .collect(),
        ),
    ] {
        let x = Tensor::new(SHAPE.to_vec(), x).unwrap();
        let (a, b) = (fast.forward(&x).unwrap(), portable.forward(&x).unwrap());
        for (g, w) in a.iter().zip(&b) {
            let w: Vec<f64> = w.data.iter().map(|&v| v as f64).collect();
            let e = rel_err(&g.data, &w);
            assert!(e < 1e-5, "{tag}: forward, relative error {e:.3e}");
        }
        let (a, b) = (
            fast.jvp(&x, &tangents).unwrap(),
            portable.jvp(&x, &tangents).unwrap(),
        );
        assert_eq!(
            a.outputs,
            fast.forward(&x).unwrap(),
            "{tag}: the JVP's primal"
        );
        for (g, w) in a.tangents.iter().zip(&b.tangents) {
            assert_eq!(g.shape, w.shape);
            let w: Vec<f64> = w.data.iter().map(|&v| v as f64).collect();
            let e = rel_err(&g.data, &w);
            assert!(e < 1e-5, "{tag}: tangents, relative error {e:.3e}");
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
