//! Camera files written by OpenCV's own `cv2.FileStorage` (OpenCV 4.6, 4.14 and 5.1; YAML, JSON
//! and XML; distortion as a 1-D array, 1xN and Nx1; double and float), each projecting as
//! `cv2.projectPoints` does with the camera OpenCV reads back from the same file, to 1e-9 px.
//! The corpus and its references: calib/scripts/gen_opencv_corpus.py.

use std::path::{Path, PathBuf};

use facesolve_calib::{CameraFileFormat, LensModel, parse_camera_str, read_camera_file};
use nalgebra::{Vector2, Vector3};
use serde_json::Value;

fn corpus() -> Vec<PathBuf> {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("fixtures/opencv_files");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| !p.to_string_lossy().ends_with(".projected.json"))
        .collect();
    files.sort();
    files
}

fn rows(v: &Value) -> Vec<Vec<f64>> {
    (v.as_array().unwrap().iter())
        .map(|r| {
            (r.as_array().unwrap().iter())
                .map(|x| x.as_f64().unwrap())
                .collect()
        })
        .collect()
}

fn expected_lens(name: &str) -> LensModel {
    let model = name.split('_').nth(1).unwrap();
    match model {
        "opencv4" => LensModel::OpenCv4,
        "opencv5" => LensModel::OpenCv5,
        "opencv8" => LensModel::OpenCv8,
        // 14 coefficients with zero tilt are the 12-coefficient model.
        "opencv12" | "opencv14" => LensModel::OpenCv12,
        other => panic!("{name}: unknown model {other} in the corpus"),
    }
}

fn check(path: &Path) -> f64 {
    let name = path.file_name().unwrap().to_string_lossy().into_owned();
    let text = std::fs::read_to_string(path).unwrap();
    let (cam, format) = parse_camera_str(&text, path).unwrap_or_else(|e| panic!("{name}: {e}"));
    let want_format = match path.extension().unwrap().to_str().unwrap() {
        "yml" => CameraFileFormat::OpenCvYaml,
        "json" => CameraFileFormat::OpenCvJson,
        "xml" => CameraFileFormat::OpenCvXml,
        other => panic!("{name}: unexpected extension {other}"),
    };
    assert_eq!(format, want_format, "{name}");
    assert_eq!(cam.lens, expected_lens(&name), "{name}");
    assert_eq!(cam.imager_size, (1280, 960), "{name}");
    // The same through the path-based entry point.
    assert_eq!(read_camera_file(path).unwrap(), cam, "{name}");

    let reference: Value = serde_json::from_str(
        &std::fs::read_to_string(format!("{}.projected.json", path.display())).unwrap(),
    )
    .unwrap();
    let (points, projected) = (rows(&reference["points"]), rows(&reference["projected"]));
    assert!(
        points.len() >= 20 && points.len() == projected.len(),
        "{name}"
    );
    let mut worst = 0.0f64;
    for (p, q) in points.iter().zip(&projected) {
        let got = cam.project(&Vector3::new(p[0], p[1], p[2]));
        worst = worst.max((got - Vector2::new(q[0], q[1])).norm());
    }
    worst
}

#[test]
fn files_written_by_cv2_filestorage_project_as_cv2_project_points() {
    let files = corpus();
    // The corpus holds every writer, format and array shape it claims to.
    for needle in [
        "opencv4.6.0_",
        "opencv4.14.0_",
        "opencv5.1.0_",
        ".yml",
        ".json",
        ".xml",
        "_1d",
        "_row",
        "_col",
        "_f32",
    ] {
        assert!(
            files.iter().any(|p| p.to_string_lossy().contains(needle)),
            "no {needle} file in the corpus"
        );
    }
    let nd = (files.iter())
        .filter(|p| {
            std::fs::read_to_string(p)
                .unwrap()
                .contains("opencv-nd-matrix")
        })
        .count();
    assert!(nd >= 9, "only {nd} files with an opencv-nd-matrix");
    let mut worst = (0.0f64, String::new());
    for path in &files {
        let w = check(path);
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        assert!(w <= 1e-9, "{name}: {w:e} px from cv2.projectPoints");
        if w >= worst.0 {
            worst = (w, name);
        }
    }
    eprintln!(
        "{} files: max |q - cv2.projectPoints| = {:.2e} px ({})",
        files.len(),
        worst.0,
        worst.1
    );
}
