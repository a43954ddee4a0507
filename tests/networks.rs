//! The networks on real inputs: the tract engine against LiteRT's saved outputs, BlazeFace and
//! FaceMesh on scikit-image's astronaut.png, and the JVPs (of the engine `FACESOLVE_ENGINE`
//! selects, native by default) against f64 central differences.
//! Needs `scripts/fetch-assets.sh` (models + astronaut.png); fails with what to run otherwise.

use std::path::Path;

use facesolve::networks::crop::FloatImage;
use facesolve::networks::detector::{FaceDetector, INPUT_SIZE as BLAZEFACE_SIZE};
use facesolve::networks::landmarks::{FACEMESH_SIZE, FaceMeshLandmarks, LandmarkNetwork};
use facesolve::networks::ndarray::{ArrayD, IxDyn};
use facesolve::networks::tensor::Tensor;
use facesolve::networks::{
    ModelId, ModelStore, Network, OnnxModel, check_jvp, check_jvp_with, test_tangents,
};
use image::imageops::{FilterType, crop_imm, resize};

fn store() -> ModelStore {
    ModelStore::open_default().expect("cache directory")
}

fn astronaut() -> image::RgbImage {
    let path = facesolve::networks::store::astronaut_png().unwrap_or_else(|e| panic!("{e}"));
    image::open(&path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .to_rgb8()
}

/// A square crop around the face BlazeFace finds in astronaut.png (box ~ (179,82)-(274,177)),
/// 1.5x the box, resized to FaceMesh's input.
fn astronaut_face_crop() -> image::RgbImage {
    let img = astronaut();
    let c = crop_imm(&img, 155, 58, 142, 142).to_image();
    resize(
        &c,
        FACEMESH_SIZE as u32,
        FACEMESH_SIZE as u32,
        FilterType::Triangle,
    )
}

fn array(t: Tensor) -> ArrayD<f32> {
    ArrayD::from_shape_vec(IxDyn(&t.shape), t.data).unwrap()
}

fn facemesh() -> FaceMeshLandmarks<Network> {
    FaceMeshLandmarks::load(&store()).unwrap_or_else(|e| panic!("{e}"))
}

/// FaceMesh's input tensor [1,192,192,3] (0..1) for the astronaut crop.
fn facemesh_input(mesh: &FaceMeshLandmarks<Network>) -> ArrayD<f32> {
    array(mesh.input_tensor(&FloatImage::from_rgb8(&astronaut_face_crop())))
}

fn read_f32(path: &Path) -> Vec<f32> {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    bytes
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect()
}

#[test]
fn tract_matches_litert_on_the_fetch_time_references() {
    for id in ModelId::ALL {
        let files = store().model(id).unwrap_or_else(|e| panic!("{e}"));
        let model = OnnxModel::load(&files.onnx).unwrap();
        let manifest: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(files.reference_dir.join("reference.json")).unwrap(),
        )
        .unwrap();
        let cases = manifest["cases"].as_array().unwrap();
        assert!(!cases.is_empty());
        let mut worst = 0.0f32;
        for case in cases {
            let x = read_f32(&files.reference_dir.join(case["input"].as_str().unwrap()));
            let x = ArrayD::from_shape_vec(IxDyn(model.input_shape()), x).unwrap();
            let outs = model.run(x.view()).unwrap();
            for (name, out) in model.output_names().iter().zip(&outs) {
                let spec = &case["outputs"][name.as_str()];
                let want = read_f32(&files.reference_dir.join(spec["file"].as_str().unwrap()));
                assert_eq!(want.len(), out.len(), "{name}");
                let scale = want.iter().fold(0.0f32, |m, v| m.max(v.abs()));
                let diff = want
                    .iter()
                    .zip(out.iter())
                    .fold(0.0f32, |m, (a, b)| m.max((a - b).abs()));
                worst = worst.max(diff / scale);
            }
        }
        println!(
            "{}: tract vs LiteRT max relative error {worst:.3e}",
            id.name()
        );
        assert!(
            worst <= 1e-5,
            "{}: tract differs from LiteRT by {worst:.3e}",
            id.name()
        );
    }
}

#[test]
fn blazeface_scores_the_astronaut_face_high() {
    let det = FaceDetector::load(&store()).unwrap_or_else(|e| panic!("{e}"));
    let small = resize(
        &astronaut(),
        BLAZEFACE_SIZE as u32,
        BLAZEFACE_SIZE as u32,
        FilterType::Triangle,
    );
    let x = Tensor {
        shape: vec![1, BLAZEFACE_SIZE, BLAZEFACE_SIZE, 3],
        data: small
            .as_raw()
            .iter()
            .map(|&v| v as f32 / 127.5 - 1.0)
            .collect(),
    };
    let (regressors, logits) = det.raw(&x).unwrap();
    let (best, logit) = logits
        .iter()
        .enumerate()
        .fold((0, f32::MIN), |b, (i, &l)| if l > b.1 { (i, l) } else { b });
    let score = 1.0 / (1.0 + (-logit).exp());
    // The short-range model's anchors: 16x16 cells with 2 anchors, then 8x8 cells with 6.
    let (cell, grid) = if best < 512 {
        (best / 2, 16)
    } else {
        ((best - 512) / 6, 8)
    };
    let ax = ((cell % grid) as f32 + 0.5) / grid as f32 * 512.0;
    let ay = ((cell / grid) as f32 + 0.5) / grid as f32 * 512.0;
    let r = regressors[best];
    let (cx, cy, w) = (ax + r[0] * 4.0, ay + r[1] * 4.0, r[2] * 4.0);
    println!(
        "best anchor {best}: score {score:.3}, box centre ({cx:.1}, {cy:.1}), width {w:.1} px"
    );
    assert!(score > 0.85, "score {score}");
    // The face in the 512x512 photo is centred near (226, 129) and ~95 px wide.
    assert!(
        (cx - 226.0).abs() < 15.0 && (cy - 129.0).abs() < 15.0,
        "centre ({cx}, {cy})"
    );
    assert!((w - 95.0).abs() < 20.0, "width {w}");
    // Far from the face nothing scores: the anchors at the image corners stay low.
    for corner in [0, 31, 480, 511] {
        assert!(
            logits[corner] < 0.0,
            "corner anchor {corner} logit {}",
            logits[corner]
        );
    }
}

#[test]
fn facemesh_lands_on_the_astronaut_face() {
    let mesh = facemesh();
    let out = mesh
        .run(&FloatImage::from_rgb8(&astronaut_face_crop()))
        .unwrap();
    assert_eq!(out.points.len(), 468);
    let presence = out.presence.unwrap();
    println!("presence {presence:.4}");
    assert!(presence > 0.9, "presence {presence}");
    // The face fills the middle of the 1.5x crop: landmarks within it, spanning about 2/3 of it.
    let (xs, ys): (Vec<f64>, Vec<f64>) = out.points.iter().map(|p| (p[0], p[1])).unzip();
    let span = |v: &[f64]| {
        v.iter().cloned().fold(f64::MIN, f64::max) - v.iter().cloned().fold(f64::MAX, f64::min)
    };
    assert!(xs.iter().chain(&ys).all(|&v| (-0.5..191.5).contains(&v)));
    assert!(
        (90.0..170.0).contains(&span(&xs)) && (90.0..170.0).contains(&span(&ys)),
        "span {} {}",
        span(&xs),
        span(&ys)
    );
    // Landmark 1 (nose tip) below landmarks 159/386 (upper eyelids), above 13/14 (lips).
    let y = |i: usize| out.points[i][1];
    assert!(y(159) < y(1) && y(386) < y(1) && y(1) < y(13) && y(13) < y(14) + 1.0);
    // 33 is the right eye's outer corner (image left), 263 the left eye's.
    assert!(out.points[33][0] < out.points[263][0]);
}

#[test]
fn facemesh_jvp_matches_f64_central_differences() {
    let mesh = facemesh();
    let net = &mesh.engine;
    let mut x = facemesh_input(&mesh);
    let t = test_tangents(x.shape(), 4);
    // On the raw 8-bit crop the f32 landmark JVP is 0.8-2% off the f64 differences (measured;
    // the same graph in f64 is exact to 2.5e-8, docs/accuracy.md): flat regions leave PReLU
    // inputs and max-pool gaps within f32 rounding of a kink, so f32 picks a neighbouring linear
    // piece. A dither of a quarter of an 8-bit level (as sensor noise gives) moves off them.
    let raw = check_jvp_with(net, x.view(), t.view(), 1e-7).unwrap();
    println!("undithered: {raw}");
    let dither = test_tangents(x.shape(), 8);
    x.zip_mut_with(
        &dither.slice(facesolve::networks::ndarray::s![7..8, .., .., ..]),
        |v, n| *v += 1e-3 * n,
    );
    let report = check_jvp_with(net, x.view(), t.view(), 1e-7).unwrap();
    println!("{:?} engine, dithered: {report}", net.engine());
    assert_eq!(report.directions.len(), 4);
    assert!(report.max_rel_error < 1e-5, "{report}");
}

#[test]
fn blazeface_jvp_matches_f64_central_differences() {
    let net = Network::from_store(&store(), ModelId::BlazeFace).unwrap_or_else(|e| panic!("{e}"));
    let small = resize(
        &astronaut(),
        BLAZEFACE_SIZE as u32,
        BLAZEFACE_SIZE as u32,
        FilterType::Triangle,
    );
    let x = ArrayD::from_shape_vec(
        IxDyn(&[1, BLAZEFACE_SIZE, BLAZEFACE_SIZE, 3]),
        small
            .as_raw()
            .iter()
            .map(|&v| v as f32 / 127.5 - 1.0)
            .collect(),
    )
    .unwrap();
    // What `--check-jvp` runs: 4 directions at h = 1e-7, on the image and on it dithered.
    let report = check_jvp(&net, x.view()).unwrap();
    println!("{report}");
    assert_eq!(report.directions.len(), 4);
    assert!(
        report
            .to_string()
            .ends_with(&format!("max relative error: {:.3e}", report.max_rel_error))
    );
    assert!(report.max_rel_error < 1e-5, "{report}");
    assert!(
        report.dithered_max_rel_error.is_some_and(|d| d < 1e-5),
        "{report}"
    );
}

#[test]
fn jvp_is_consistent_across_tangent_batches() {
    let mesh = facemesh();
    let net = &mesh.engine;
    let x = facemesh_input(&mesh);
    let t3 = test_tangents(x.shape(), 3);
    let j3 = net.jvp(x.view(), t3.view()).unwrap();
    let fwd = net.forward(x.view()).unwrap();
    // The JVP's primal is the forward model's output.
    for (a, b) in j3.outputs.iter().zip(&fwd) {
        for (u, v) in a.iter().zip(b.iter()) {
            assert!((u - v).abs() <= 1e-4 * (1.0 + v.abs()), "{u} vs {v}");
        }
    }
    // One tangent at a time (P = 1) gives the same columns as the batch (P = 3), and scaling a
    // tangent scales its derivative (linearity).
    for k in 0..3 {
        let tk = t3
            .slice(facesolve::networks::ndarray::s![k..k + 1, .., .., ..])
            .mapv(|v| 2.0 * v);
        let j1 = net.jvp(x.view(), tk.view().into_dyn()).unwrap();
        for (a, b) in j1.tangents.iter().zip(&j3.tangents) {
            let b = b.index_axis(facesolve::networks::ndarray::Axis(0), k);
            let scale = b.iter().fold(0.0f32, |m, v| m.max(v.abs()));
            for (u, v) in a.iter().zip(b.iter()) {
                assert!(
                    (u - 2.0 * v).abs() <= 1e-4 * scale,
                    "direction {k}: {u} vs 2 x {v}"
                );
            }
        }
    }
}

#[test]
fn any_onnx_file_gets_the_same_linearisation_and_bad_shapes_are_errors() {
    let store = store();
    let files = store
        .model(ModelId::BlazeFace)
        .unwrap_or_else(|e| panic!("{e}"));
    // Network::from_onnx linearises on first use (the fetched venv's Python), then caches by SHA-256.
    // Both run on tract, whose JVP evaluates the linearised graph: with the native engine
    // (the default) both would answer through the same native plan and could not differ.
    let tract = facesolve::networks::EngineKind::Tract;
    let mut generic = facesolve::networks::Network::from_onnx(&store, &files.onnx).unwrap();
    generic.set_engine(tract).unwrap();
    let mut pinned = facesolve::networks::Network::from_store(&store, ModelId::BlazeFace).unwrap();
    pinned.set_engine(tract).unwrap();
    let x = ArrayD::from_shape_fn(IxDyn(&[1, 128, 128, 3]), |d| {
        ((d[1] * 7 + d[2] * 3 + d[3]) % 17) as f32 / 8.5 - 1.0
    });
    let t = test_tangents(x.shape(), 2);
    let (a, b) = (
        generic.jvp(x.view(), t.view()).unwrap(),
        pinned.jvp(x.view(), t.view()).unwrap(),
    );
    for (u, v) in a.tangents.iter().zip(&b.tangents) {
        assert_eq!(u, v);
    }
    let wrong = ArrayD::<f32>::zeros(IxDyn(&[2, 64, 64, 3]));
    let err = pinned.jvp(x.view(), wrong.view()).unwrap_err().to_string();
    assert!(
        err.contains("tangents") && err.contains("[2, 64, 64, 3]"),
        "{err}"
    );
    let err = pinned.forward(wrong.view()).unwrap_err().to_string();
    assert!(err.contains("image"), "{err}");
}
