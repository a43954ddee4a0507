//! Readers and writers: mrcal `.cameramodel` files written by mrcal itself, OpenCV FileStorage
//! files written by OpenCV itself (calib/scripts/gen_mrcal_fixtures.py), hand-written files with
//! every syntax mrcal files use, and exact read-write-read round trips.

use std::path::{Path, PathBuf};

use facesolve_calib::{
    CalibError, CameraFileFormat, CameraModel, LensModel, parse_camera_str, parse_cameramodel_str,
    read_camera_file, write_cameramodel,
};
use nalgebra::{Vector2, Vector3};
use serde_json::Value;

fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("fixtures")
}

const MODELS: [&str; 8] = [
    "pinhole",
    "opencv4",
    "opencv5",
    "opencv8",
    "opencv12",
    "stereographic",
    "splined3",
    "splined2",
];

fn json(key: &str) -> Value {
    let text = std::fs::read_to_string(fixtures().join(format!("{key}.json"))).unwrap();
    serde_json::from_str(&text).unwrap()
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

fn tmp(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("calib-readers");
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

/// read, write, read: the second read equals the first; intrinsics and everything else bit for
/// bit, the Rodrigues vector to 4 ulps (it is stored as a rotation matrix in between).
fn assert_round_trip(cam: &CameraModel, name: &str) {
    let path = tmp(name);
    write_cameramodel(&path, cam).unwrap();
    let back = read_camera_file(&path).unwrap();
    assert_eq!(back.lens, cam.lens);
    assert_eq!(
        back.intrinsics, cam.intrinsics,
        "{name}: intrinsics not bit-exact"
    );
    assert_eq!(back.imager_size, cam.imager_size);
    assert_eq!(back.valid_intrinsics_region, cam.valid_intrinsics_region);
    assert_eq!(back.icam_intrinsics, cam.icam_intrinsics);
    assert_eq!(back.optimization_inputs, cam.optimization_inputs);
    let (a, b) = (cam.rt_cam_ref.to_rt(), back.rt_cam_ref.to_rt());
    for i in 0..6 {
        assert!(
            (a[i] - b[i]).abs() <= 4.0 * f64::EPSILON * a[i].abs().max(1.0),
            "{name}: rt[{i}] {} vs {}",
            a[i],
            b[i]
        );
    }
}

#[test]
fn reads_every_mrcal_written_model_exactly() {
    for key in MODELS {
        let path = fixtures().join(format!("{key}.cameramodel"));
        let cam = read_camera_file(&path).unwrap();
        let j = json(key);
        assert_eq!(cam.lens.name(), j["lensmodel"].as_str().unwrap());
        assert_eq!(cam.intrinsics, floats(&j["intrinsics"]), "{key}");
        assert_eq!(cam.imager_size, (1280, 960));
        let rt = cam.rt_cam_ref.to_rt();
        let want = [0.01, -0.02, 0.03, 0.1, -0.2, 0.3];
        for i in 0..6 {
            assert!((rt[i] - want[i]).abs() <= 1e-17, "{key}: rt {rt:?}");
        }
        assert_round_trip(&cam, &format!("{key}.cameramodel"));
    }
}

#[test]
fn opencv_files_written_by_opencv_load_into_the_same_model() {
    for key in ["opencv4", "opencv5", "opencv8", "opencv12"] {
        let mrcal = read_camera_file(&fixtures().join(format!("{key}.cameramodel"))).unwrap();
        for (ext, format) in [
            ("yml", CameraFileFormat::OpenCvYaml),
            ("json", CameraFileFormat::OpenCvJson),
        ] {
            let path = fixtures().join(format!("{key}_opencv.{ext}"));
            let text = std::fs::read_to_string(&path).unwrap();
            let (cam, got_format) = parse_camera_str(&text, &path).unwrap();
            assert_eq!(got_format, format);
            assert_eq!(cam.lens, mrcal.lens, "{key}.{ext}");
            assert_eq!(cam.intrinsics, mrcal.intrinsics, "{key}.{ext}");
            assert_eq!(cam.imager_size, mrcal.imager_size, "{key}.{ext}");
        }
    }
}

#[test]
fn opencv_models_match_cv_project_points() {
    for key in ["opencv4", "opencv5", "opencv8", "opencv12"] {
        let j = json(key);
        let cam = read_camera_file(&fixtures().join(format!("{key}_opencv.yml"))).unwrap();
        let pts = j["opencv_points"].as_array().unwrap();
        let qs = j["opencv_q"].as_array().unwrap();
        assert!(pts.len() >= 30);
        let mut worst = 0.0f64;
        for (p, q) in pts.iter().zip(qs) {
            let (p, q) = (floats(p), floats(q));
            let got = cam.project(&Vector3::new(p[0], p[1], p[2]));
            worst = worst.max((got - Vector2::new(q[0], q[1])).norm());
        }
        assert!(worst < 1e-6, "{key}: {worst} px from cv::projectPoints");
        eprintln!("{key}: max |q - cv::projectPoints| = {worst:.2e} px");
    }
}

#[test]
fn tilted_opencv_model_is_rejected_clearly() {
    let path = fixtures().join("tilted14_opencv.yml");
    match read_camera_file(&path) {
        Err(CalibError::Parse {
            path: p,
            line,
            message,
        }) => {
            assert_eq!(p, path);
            assert_eq!(line, 10);
            assert!(
                message.contains("14 coefficients") && message.contains("tilt"),
                "{message}"
            );
        }
        other => panic!("expected a parse error, got {other:?}"),
    }
}

const HAND: &str = r#"# A model in every syntax mrcal files use.
{
    "lens_model" : 'LENSMODEL_OPENCV4',   # legacy key, double-quoted
    'intrinsics': [ 1000, 1001.5, 6.395e2, 479.25,
                    -0.25, 0.0625, 1E-3, -2.5e-04, ],
    'extrinsics': ( 0.0, 0.0, 0.0, 1, -2, 3.5 ),
    'imagersize': [1280, 960,],
    'valid_intrinsics_region': [[0, 0], [1279, 0], [1279, 959.5], [0, 959],],
    'icam_intrinsics': 2,
    'optimization_inputs': b'\x93NUMPY\x00\x01\'quoted\'\\ and "double"\n',
}
"#;

#[test]
fn hand_written_model_with_every_syntax() {
    let cam = parse_cameramodel_str(HAND, Path::new("hand.cameramodel")).unwrap();
    assert_eq!(cam.lens, LensModel::OpenCv4);
    assert_eq!(
        cam.intrinsics,
        vec![1000.0, 1001.5, 639.5, 479.25, -0.25, 0.0625, 1e-3, -2.5e-4]
    );
    assert_eq!(cam.rt_cam_ref.translation, Vector3::new(1.0, -2.0, 3.5));
    assert_eq!(cam.valid_intrinsics_region.as_ref().unwrap().len(), 4);
    assert_eq!(cam.icam_intrinsics, Some(2));
    assert_eq!(
        cam.optimization_inputs.as_deref(),
        Some(&b"\x93NUMPY\x00\x01'quoted'\\ and \"double\"\n"[..])
    );
    assert_round_trip(&cam, "hand.cameramodel");
}

#[test]
fn legacy_distortion_model_key() {
    let text = "{'distortion_model': 'DISTORTION_OPENCV4', 'intrinsics': [1,1,0,0,0,0,0,0], \
                'extrinsics': [0,0,0,0,0,0], 'imagersize': [10, 10]}";
    let cam = parse_cameramodel_str(text, Path::new("old.cameramodel")).unwrap();
    assert_eq!(cam.lens, LensModel::OpenCv4);
    let text = text.replace(
        "DISTORTION_OPENCV4', 'intrinsics': [1,1,0,0,0,0,0,0]",
        "DISTORTION_NONE', 'intrinsics': [1,1,0,0]",
    );
    let cam = parse_cameramodel_str(&text, Path::new("old.cameramodel")).unwrap();
    assert_eq!(cam.lens, LensModel::Pinhole);
}

#[test]
fn full_precision_round_trip_of_awkward_numbers() {
    let mut cam = read_camera_file(&fixtures().join("opencv12.cameramodel")).unwrap();
    cam.intrinsics = vec![
        1234.567890123456,
        0.1 + 0.2,
        5e-324,
        -1.7976931348623157e308,
        1e-7,
        -0.0,
        1.0 / 3.0,
        2.0f64.sqrt(),
        123456789012345680.0,
        f64::MIN_POSITIVE,
        -2.2250738585072014e-300,
        1e23 * (1.0 - f64::EPSILON),
        0.0,
        7.0,
        -1.5,
        4.0,
    ];
    assert_round_trip(&cam, "awkward.cameramodel");
}

#[test]
fn optional_keys_as_mrcal_writes_them() {
    let cam = read_camera_file(&fixtures().join("optional_keys.cameramodel")).unwrap();
    let region = cam.valid_intrinsics_region.as_ref().unwrap();
    assert_eq!(region.len(), 6);
    assert_eq!(region[3], [640.5, 980.25]);
    assert_eq!(cam.icam_intrinsics, Some(1));
    let oi = cam.optimization_inputs.as_ref().unwrap();
    assert!(
        oi.len() > 500 && oi.starts_with(b"P)h>@"),
        "base-85 npz, {} bytes",
        oi.len()
    );
    assert_round_trip(&cam, "optional_keys.cameramodel");
}

#[test]
fn legacy_icam_key() {
    let text = "{'lensmodel': 'LENSMODEL_PINHOLE', 'intrinsics': [1, 1, 0, 0], \
                'extrinsics': [0, 0, 0, 0, 0, 0], 'imagersize': [10, 10], \
                'icam_intrinsics_optimization_inputs': 3}";
    let cam = parse_cameramodel_str(text, Path::new("old.cameramodel")).unwrap();
    assert_eq!(cam.icam_intrinsics, Some(3));
}

#[test]
fn byte_order_mark_is_ignored() {
    for key in [
        "opencv8.cameramodel",
        "opencv8_opencv.yml",
        "opencv8_opencv.json",
    ] {
        let path = fixtures().join(key);
        let text = format!("\u{feff}{}", std::fs::read_to_string(&path).unwrap());
        let (cam, _) = parse_camera_str(&text, &path).unwrap();
        assert_eq!(cam.lens, LensModel::OpenCv8, "{key}");
    }
}
