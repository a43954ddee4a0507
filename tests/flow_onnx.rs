//! An ONNX flow network through the engine (tiny fixture from tests/fixtures/make_flow_model.py,
//! written by scripts/fetch-assets.sh): stacking, upsampling, and the JVP along tangents of the
//! second frame against f64 central differences of the forward graph.

use facesolve::networks::crop::FloatImage;
use facesolve::networks::flow::OpticalFlow;
use facesolve::networks::flow::onnx::OnnxFlow;
use facesolve::networks::ndarray::{ArrayD, IxDyn};
use facesolve::networks::reference::ReferenceGraph;
use facesolve::networks::{ModelStore, store};

fn image(seed: f64) -> FloatImage {
    let mut img = FloatImage::zeros(32, 32, 3);
    for (i, v) in img.data.iter_mut().enumerate() {
        let (x, y, c) = ((i / 3) % 32, (i / 3) / 32, i % 3);
        *v = 128.0
            + 100.0 * ((0.3 + 0.1 * c as f64) * x as f64 + 0.2 * y as f64 + seed).sin() as f32;
    }
    img
}

#[test]
fn onnx_flow_forward_and_jvp_match_the_f64_reference() {
    let fail = |e: &dyn std::fmt::Display| -> ! {
        panic!("{e}\nthe ONNX flow test needs the fetched assets: run scripts/fetch-assets.sh")
    };
    let path = store::cache_root()
        .unwrap_or_else(|e| fail(&e))
        .join("fixtures")
        .join("flow_tiny.onnx");
    if !path.exists() {
        fail(&format!("{} is missing", path.display()));
    }
    let st = ModelStore::open_default().unwrap_or_else(|e| fail(&e));
    let net = OnnxFlow::load(&st, &path, (0.0, 1.0)).unwrap_or_else(|e| fail(&e));
    let reference = ReferenceGraph::load(&path).unwrap();
    let (a, b) = (image(0.0), image(0.7));
    let stack = |a: &[f64], b: &[f64]| {
        ArrayD::from_shape_fn(IxDyn(&[1, 6, 32, 32]), |ix| {
            let src = if ix[1] < 3 { a } else { b };
            src[(ix[2] * 32 + ix[3]) * 3 + ix[1] % 3] / 255.0
        })
    };
    let a64: Vec<f64> = a.data.iter().map(|&v| v as f64).collect();
    let b64: Vec<f64> = b.data.iter().map(|&v| v as f64).collect();
    let raw = |b: &[f64]| -> Vec<f64> {
        reference.run(stack(&a64, b).view()).unwrap()[0]
            .iter()
            .copied()
            .collect()
    };
    // forward: the engine's flow is the reference's, upsampled x2 with flow values doubled
    let f = net.flow(&a, &b).unwrap();
    assert_eq!((f.width, f.height), (32, 32));
    let r = net.to_field(&raw(&b64).iter().map(|&v| v as f32).collect::<Vec<_>>());
    let fmax = r.data.iter().flatten().fold(0.0f32, |m, v| m.max(v.abs()));
    assert!(fmax > 0.1);
    for (p, q) in f.data.iter().zip(&r.data) {
        assert!((p[0] - q[0]).abs() < 1e-4 * fmax && (p[1] - q[1]).abs() < 1e-4 * fmax);
    }
    // JVP along two tangents of the second frame
    let ts = [image(2.0), image(-1.3)];
    let j = net.jvp_second(&a, &b, &ts).unwrap();
    let mut worst = 0.0f64;
    for (k, t) in ts.iter().enumerate() {
        let h = 1e-6;
        let p: Vec<f64> = b64
            .iter()
            .zip(&t.data)
            .map(|(x, &t)| x + h * t as f64)
            .collect();
        let m: Vec<f64> = b64
            .iter()
            .zip(&t.data)
            .map(|(x, &t)| x - h * t as f64)
            .collect();
        let cd: Vec<f32> = raw(&p)
            .iter()
            .zip(raw(&m))
            .map(|(a, b)| ((a - b) / (2.0 * h)) as f32)
            .collect();
        let cd = net.to_field(&cd);
        let scale = cd.data.iter().flatten().fold(0.0f32, |m, v| m.max(v.abs())) as f64;
        assert!(scale > 1e-3);
        let diff = cd
            .data
            .iter()
            .flatten()
            .zip(j.d_flow[k].data.iter().flatten())
            .fold(0.0f64, |m, (a, b)| m.max((a - b).abs() as f64));
        println!("tangent {k}: relative error {:.3e}", diff / scale);
        worst = worst.max(diff / scale);
    }
    assert!(worst < 1e-4, "relative error {worst}");
}
