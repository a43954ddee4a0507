//! `facesolve report` end to end: two small tracks with a known offset.

use std::path::Path;

use serde_json::{Value, json};

mod common;

use common::facesolve;

/// The reference's head at frame `f`: (rz radians, translation metres), rx = 180 deg, ry = 0.
fn pose_at(f: i64) -> (f64, [f64; 3]) {
    let rz = (f as f64 * 0.7).sin() * 0.2;
    let t = [0.01 * (f as f64 * 0.3).cos(), -0.02, 0.9 + 0.001 * f as f64];
    (rz, t)
}

/// Reference: frames 1..=10 as matchmove.json, frame 4 occluded, 7 and 8 a fast turn. Solved: frames 2..=11 as .chan,
/// rotated 1 degree further about the camera's z axis and moved (3, 4, 0) mm, so every common
/// frame has a 1 degree geodesic error, 5 mm of translation error, and the head point
/// (0, 0, 0.1) (on the z axis of a face looking at the camera, ry = 0) moves 5 mm.
fn write_tracks(dir: &Path) {
    let frames: Vec<Value> = (1..=10)
        .map(|f| {
            let (rz, t) = pose_at(f);
            json!({ "frame": f, "rotation_xyz_rad": [std::f64::consts::PI, 0.0, rz],
                    "translation_m": t, "occluded": f == 4, "fast_turn": f == 7 || f == 8, "relit": false })
        })
        .collect();
    let truth = json!({ "fps": 24.0, "reference_camera": "cam0", "rig": "demo", "frames": frames });
    std::fs::write(dir.join("matchmove.json"), truth.to_string()).unwrap();
    let mut chan = String::new();
    for f in 2..=11 {
        let (rz, t) = pose_at(f);
        chan.push_str(&format!(
            "{f} {} {} {} 180 0 {}\n",
            t[0] + 0.003,
            t[1] + 0.004,
            t[2],
            rz.to_degrees() + 1.0
        ));
    }
    std::fs::write(dir.join("solved.chan"), chan).unwrap();
}

fn near(v: &Value, expected: f64, tol: f64) {
    let x = v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"));
    assert!((x - expected).abs() < tol, "{x} vs {expected}");
}

#[test]
fn report_measures_a_known_offset_and_draws_plots() {
    let dir = common::tempdir();
    write_tracks(dir.path());
    let out = dir.path().join("out");
    let (ok, stdout, err) = facesolve(&[
        "report",
        "--reference",
        dir.path().join("matchmove.json").to_str().unwrap(),
        "--solved",
        dir.path().join("solved.chan").to_str().unwrap(),
        "--point",
        "0,0,0.1",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    assert!(
        stdout.contains("| all | rotation (deg) | 9 | 1.000 |"),
        "{stdout}"
    );

    let r: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(r["alignment"], "none");
    assert_eq!(r["only_in_reference"], json!([1]));
    assert_eq!(r["only_in_solved"], json!([11]));
    assert_eq!(r["frames"].as_array().unwrap().len(), 9);
    for key in ["median", "p90", "max", "rms"] {
        near(&r["all"]["rotation_deg"][key], 1.0, 1e-6);
        near(&r["all"]["translation_mm"][key], 5.0, 1e-6);
        near(&r["all"]["point_mean_mm"][key], 5.0, 1e-6);
    }
    near(&r["frames"][0]["translation_axis_mm"][0], 3.0, 1e-6);
    near(&r["frames"][0]["translation_axis_mm"][1], 4.0, 1e-6);
    near(&r["frames"][0]["rotation_axis_deg"][2], 1.0, 1e-6);
    assert_eq!(r["all"]["rotation_deg"]["count"], 9);
    assert_eq!(r["occluded"]["rotation_deg"]["count"], 1);
    assert_eq!(r["visible"]["rotation_deg"]["count"], 8);
    assert_eq!(r["fast_turn"]["rotation_deg"]["count"], 2);
    assert_eq!(r["frames"][5]["fast_turn"], true);
    assert_eq!(r["frames"][2]["frame"], 4);
    assert_eq!(r["frames"][2]["occluded"], true);
    assert!(out.join("report.md").exists());

    for name in ["errors.png", "curves.png"] {
        let img = image::open(out.join(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert!(img.width() >= 1000 && img.height() >= 600, "{name}");
        // Drawn, not blank: more than a few distinct colours.
        let rgb = img.to_rgb8();
        let mut colours: Vec<[u8; 3]> = rgb.pixels().map(|p| p.0).collect();
        colours.sort();
        colours.dedup();
        assert!(colours.len() > 20, "{name}: {} colours", colours.len());
    }

    // Aligned at the first common frame: the rotation offset vanishes everywhere; what is left of
    // the translation offset is the scene rotation Rz(-1 deg) acting on the head's travel since
    // frame 2 (under 20 mm here, so under 0.35 mm).
    let out2 = dir.path().join("out2");
    let (ok, _, err) = facesolve(&[
        "report",
        "--reference",
        dir.path().join("matchmove.json").to_str().unwrap(),
        "--solved",
        dir.path().join("solved.chan").to_str().unwrap(),
        "--align",
        "first-frame",
        "--no-plots",
        "--out",
        out2.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    let r: Value =
        serde_json::from_str(&std::fs::read_to_string(out2.join("report.json")).unwrap()).unwrap();
    near(&r["all"]["rotation_deg"]["max"], 0.0, 1e-6);
    near(&r["frames"][0]["translation_mm"], 0.0, 1e-9);
    let max_t = r["all"]["translation_mm"]["max"].as_f64().unwrap();
    assert!(max_t > 0.01 && max_t < 0.35, "{max_t}");
    assert!(r["all"]["point_mean_mm"].is_null());
}

#[test]
fn report_errors_name_the_file_and_line() {
    let dir = common::tempdir();
    write_tracks(dir.path());
    let bad = dir.path().join("bad.chan");
    std::fs::write(&bad, "1 0 0 0.9 180 0 0\n2 0 0 0.9 180 zero 0\n").unwrap();
    let (ok, _, err) = facesolve(&[
        "report",
        "--reference",
        dir.path().join("matchmove.json").to_str().unwrap(),
        "--solved",
        bad.to_str().unwrap(),
        "--out",
        dir.path().join("o").to_str().unwrap(),
    ]);
    assert!(!ok);
    assert!(err.contains("bad.chan: line 2: column 6: 'zero'"), "{err}");
}

/// `--shoot` takes the tracks from `[matchmove]` (truth_json against artist_chan) and the face
/// points from `[rig]`. The demo rig needs the canonical mesh of scripts/fetch-assets.sh.
#[test]
fn report_takes_defaults_from_the_shoot_manifest() {
    let dir = common::tempdir();
    write_tracks(dir.path());
    let manifest = r#"
[shoot]
name = "t"
fps = 24.0
first_frame = 1
last_frame = 10
reference_camera = "cam0"

[rig]
spec = "demo"

[matchmove]
truth_json = "matchmove.json"
artist_chan = "solved.chan"

[[camera]]
name = "cam0"
model = "cameras/cam0.cameramodel"
plates = "plates/cam0/plate.%04d.exr"
"#;
    std::fs::write(dir.path().join("shoot.toml"), manifest).unwrap();
    let out = dir.path().join("out");
    let (ok, stdout, err) = facesolve(&[
        "report",
        "--shoot",
        dir.path().join("shoot.toml").to_str().unwrap(),
        "--no-plots",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    assert!(
        stdout.contains("rig demo: 593 neutral vertices"),
        "{stdout}"
    );
    let r: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    assert!(r["reference"].as_str().unwrap().ends_with("matchmove.json"));
    assert!(r["solved"].as_str().unwrap().ends_with("solved.chan"));
    assert_eq!(r["num_points"], 593);
    near(&r["all"]["rotation_deg"]["median"], 1.0, 1e-6);
    // Vertices off the camera's z axis through the head origin add the 1 degree turn's chord
    // (under 0.1 m * 1 deg = 1.75 mm for a face-sized rig) to the 5 mm translation, in varying
    // directions, so the mean stays within 5 +- 1.75 mm.
    let mean = r["all"]["point_mean_mm"]["median"].as_f64().unwrap();
    assert!((mean - 5.0).abs() < 100.0 * 1f64.to_radians(), "{mean}");
    assert!(!out.join("errors.png").exists());
    assert!(r["baseline"].is_null());

    // Once a solved track is given, the manifest's artist_chan becomes the baseline.
    let exact = dir.path().join("exact.chan");
    let mut chan = String::new();
    for f in 1..=10 {
        let (rz, t) = pose_at(f);
        chan.push_str(&format!(
            "{f} {} {} {} 180 0 {}\n",
            t[0],
            t[1],
            t[2],
            rz.to_degrees()
        ));
    }
    std::fs::write(&exact, chan).unwrap();
    let out = dir.path().join("out_baseline");
    let (ok, stdout, err) = facesolve(&[
        "report",
        "--shoot",
        dir.path().join("shoot.toml").to_str().unwrap(),
        "--solved",
        exact.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    assert!(stdout.contains("## Baseline"), "{stdout}");
    let r: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    near(&r["all"]["rotation_deg"]["max"], 0.0, 1e-6);
    assert_eq!(r["all"]["rotation_deg"]["count"], 10);
    assert!(
        r["baseline"]["source"]
            .as_str()
            .unwrap()
            .ends_with("solved.chan")
    );
    near(&r["baseline"]["all"]["rotation_deg"]["median"], 1.0, 1e-6);
    near(&r["baseline"]["all"]["translation_mm"]["median"], 5.0, 1e-6);
    assert!(image::open(out.join("errors.png")).is_ok());
}
