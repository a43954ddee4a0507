//! The example rig's calibration checks against mrcal 2.2's own numbers
//! (examples/stereo-witness/mrcal-reference.json, written by mrcal_reference.py).

use std::path::Path;

use facesolve_cameras::validate::{DiffOptions, projection_diff, stereo_check};

fn rig(name: &str) -> facesolve_calib::CameraModel {
    let p = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("examples/stereo-witness")
        .join(name);
    facesolve_calib::read_camera_file(&p).unwrap()
}

fn reference() -> serde_json::Value {
    let p =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/stereo-witness/mrcal-reference.json");
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

fn close(got: f64, want: f64, rel: f64) -> bool {
    (got - want).abs() <= rel * want.abs()
}

#[test]
fn projection_diff_matches_mrcal() {
    let r = reference();
    let cam0 = rig("cam0.cameramodel");
    let mut drift = cam0.clone();
    let d = &r["drift"];
    let scale = d["focal_scale"].as_f64().unwrap();
    drift.intrinsics[0] *= scale;
    drift.intrinsics[1] *= scale;
    drift.intrinsics[2] += d["cx_px"].as_f64().unwrap();
    drift.intrinsics[4] += d["k1"].as_f64().unwrap();
    for (key, distance) in [("infinity", None), ("1m", Some(1.0))] {
        let want = &r["diff"][key];
        let got = projection_diff(
            &cam0,
            &drift,
            &DiffOptions {
                distance,
                ..Default::default()
            },
        )
        .unwrap();
        let (rms, max) = (got.difflen.rms(), got.difflen.max());
        let angle = got.implied.rotation.angle().to_degrees();
        let (wr, wm, wa) = (
            want["rms_px"].as_f64().unwrap(),
            want["max_px"].as_f64().unwrap(),
            want["rotation_deg"].as_f64().unwrap(),
        );
        eprintln!(
            "{key}: rms {rms:.5} (mrcal {wr:.5}), max {max:.5} (mrcal {wm:.5}), rotation {angle:.6} deg (mrcal {wa:.6})"
        );
        // mrcal fits with a Huber loss, we by least squares: the same to within ~1%.
        assert!(close(rms, wr, 0.015), "{key} rms {rms} vs {wr}");
        assert!(close(max, wm, 0.015), "{key} max {max} vs {wm}");
        assert!(close(angle, wa, 0.05), "{key} rotation {angle} vs {wa}");
    }
}

#[test]
fn stereo_geometry_matches_mrcal() {
    let r = reference();
    let s = stereo_check(
        &rig("cam0.cameramodel"),
        &rig("cam1.cameramodel"),
        500,
        (0.4, 3.0),
    )
    .unwrap();
    let want = &r["stereo"];
    assert!((s.baseline_m - want["baseline_m"].as_f64().unwrap()).abs() < 1e-9);
    assert!((s.rotation_deg - want["rotation_deg"].as_f64().unwrap()).abs() < 1e-7);
    assert!(s.vertical_max_px < 1e-6, "{}", s.vertical_max_px);
}
