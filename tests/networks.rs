//! The networks on real inputs: the tract engine against LiteRT's saved outputs, BlazeFace and
//! FaceMesh on scikit-image's astronaut.png, and the JVPs against f64 central differences.
//! Needs `scripts/fetch-assets.sh` (models + astronaut.png); fails with what to run otherwise.

use std::path::Path;

use facesolve::networks::blazeface::{BLAZEFACE_SIZE, BlazeFace, blazeface_input};
use facesolve::networks::facemesh::{FACEMESH_SIZE, FaceMesh, facemesh_input};
use facesolve::networks::ndarray::{ArrayD, IxDyn};
use facesolve::networks::{ModelId, ModelStore, OnnxModel, check_jvp_with, test_tangents};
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
    let net = BlazeFace::load(&store()).unwrap_or_else(|e| panic!("{e}"));
    let small = resize(
        &astronaut(),
        BLAZEFACE_SIZE as u32,
        BLAZEFACE_SIZE as u32,
        FilterType::Triangle,
    );
    let raw = net
        .forward(blazeface_input(&small).unwrap().into_dyn().view())
        .unwrap();
    let (best, logit) = raw
        .logits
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
    let r = raw.regressors[best];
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
            raw.logits[corner] < 0.0,
            "corner anchor {corner} logit {}",
            raw.logits[corner]
        );
    }
}

#[test]
fn facemesh_lands_on_the_astronaut_face() {
    let net = FaceMesh::load(&store()).unwrap_or_else(|e| panic!("{e}"));
    let out = net
        .forward(
            facemesh_input(&astronaut_face_crop())
                .unwrap()
                .into_dyn()
                .view(),
        )
        .unwrap();
    assert_eq!(out.landmarks.len(), 468);
    println!("presence {:.4}", out.presence());
    assert!(out.presence() > 0.9, "presence {}", out.presence());
    // The face fills the middle of the 1.5x crop: landmarks within it, spanning about 2/3 of it.
    let (xs, ys): (Vec<f32>, Vec<f32>) = out.landmarks.iter().map(|p| (p[0], p[1])).unzip();
    let span = |v: &[f32]| {
        v.iter().cloned().fold(f32::MIN, f32::max) - v.iter().cloned().fold(f32::MAX, f32::min)
    };
    assert!(xs.iter().chain(&ys).all(|&v| (0.0..192.0).contains(&v)));
    assert!(
        (90.0..170.0).contains(&span(&xs)) && (90.0..170.0).contains(&span(&ys)),
        "span {} {}",
        span(&xs),
        span(&ys)
    );
    // Landmark 1 (nose tip) below landmarks 159/386 (upper eyelids), above 13/14 (lips).
    let y = |i: usize| out.landmarks[i][1];
    assert!(y(159) < y(1) && y(386) < y(1) && y(1) < y(13) && y(13) < y(14) + 1.0);
    // 33 is the right eye's outer corner (image left), 263 the left eye's.
    assert!(out.landmarks[33][0] < out.landmarks[263][0]);
}

#[test]
fn facemesh_jvp_matches_f64_central_differences() {
    let net = FaceMesh::load(&store()).unwrap_or_else(|e| panic!("{e}"));
    let mut x = facemesh_input(&astronaut_face_crop()).unwrap().into_dyn();
    let t = test_tangents(x.shape(), 4);
    // On the raw 8-bit crop the landmark JVP is 0.8-2% off the f64 differences (measured), from
    // flat regions whose near-tied max-pool windows and near-zero PReLU inputs float32 cannot
    // order as float64 does. A dither of a quarter of an 8-bit level (as sensor noise gives)
    // moves the image off them; then the linearisation itself is what is measured.
    let raw = check_jvp_with(net.network(), x.view(), t.view(), 1e-7).unwrap();
    println!("undithered: {raw}");
    let dither = test_tangents(x.shape(), 8);
    x.zip_mut_with(
        &dither.slice(facesolve::networks::ndarray::s![7..8, .., .., ..]),
        |v, n| *v += 1e-3 * n,
    );
    let report = check_jvp_with(net.network(), x.view(), t.view(), 1e-7).unwrap();
    println!("dithered: {report}");
    assert_eq!(report.directions.len(), 4);
    assert!(report.max_rel_error < 1e-5, "{report}");
}

#[test]
fn blazeface_jvp_matches_f64_central_differences() {
    let net = BlazeFace::load(&store()).unwrap_or_else(|e| panic!("{e}"));
    let small = resize(
        &astronaut(),
        BLAZEFACE_SIZE as u32,
        BLAZEFACE_SIZE as u32,
        FilterType::Triangle,
    );
    let x = blazeface_input(&small).unwrap().into_dyn();
    let t = test_tangents(x.shape(), 4);
    let report = check_jvp_with(net.network(), x.view(), t.view(), 1e-7).unwrap();
    println!("{report}");
    assert!(report.max_rel_error < 1e-5, "{report}");
}

#[test]
fn jvp_is_consistent_across_tangent_batches() {
    let net = FaceMesh::load(&store()).unwrap_or_else(|e| panic!("{e}"));
    let x = facemesh_input(&astronaut_face_crop()).unwrap().into_dyn();
    let t3 = test_tangents(x.shape(), 3);
    let j3 = net.jvp(x.view(), t3.view()).unwrap();
    let fwd = net.forward(x.view()).unwrap();
    // The JVP graph's primal is the forward model's output.
    for (a, b) in j3.output.landmarks.iter().zip(&fwd.landmarks) {
        for c in 0..3 {
            assert!(
                (a[c] - b[c]).abs() <= 1e-4 * (1.0 + b[c].abs()),
                "{a:?} vs {b:?}"
            );
        }
    }
    // One tangent at a time (P = 1) gives the same columns as the batch (P = 3), and scaling a
    // tangent scales its derivative (linearity).
    for k in 0..3 {
        let tk = t3
            .slice(facesolve::networks::ndarray::s![k..k + 1, .., .., ..])
            .mapv(|v| 2.0 * v);
        let j1 = net.jvp(x.view(), tk.view().into_dyn()).unwrap();
        let scale = j3.d_landmarks[k]
            .iter()
            .flatten()
            .fold(0.0f32, |m, v| m.max(v.abs()));
        for (a, b) in j1.d_landmarks[0].iter().zip(&j3.d_landmarks[k]) {
            for c in 0..3 {
                assert!(
                    (a[c] - 2.0 * b[c]).abs() <= 1e-4 * scale,
                    "direction {k}: {a:?} vs 2 x {b:?}"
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
    let generic = facesolve::networks::Network::from_onnx(&store, &files.onnx).unwrap();
    let pinned = facesolve::networks::Network::from_store(&store, ModelId::BlazeFace).unwrap();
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
