//! `facesolve calib check` end to end on small synthetic tri-rig shoots (real networks, the
//! photo-textured actor), one with cam1 knocked mid-shoot by `facesolve synth --knock`, one
//! steady: the knocked camera and only it is found at its frame, its correction is near the
//! truth and the corrected model is a file `calib diff` reads; the steady rig is consistent;
//! a rerun reads the cached observations; bad input gets a clear error. Needs the fetched
//! assets (scripts/fetch-assets.sh).

mod common;

use common::{fails, ok};

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use serde_json::Value;

const FRAMES: u32 = 12;
const KNOCK_FRAME: i64 = 7;

/// A small tri-rig shoot (480x360, no motion blur), made once per knock.
fn shoot(knock: bool) -> &'static Path {
    static KNOCKED: OnceLock<PathBuf> = OnceLock::new();
    static STEADY: OnceLock<PathBuf> = OnceLock::new();
    let cell = if knock { &KNOCKED } else { &STEADY };
    cell.get_or_init(|| {
        let dir = std::env::temp_dir().join(format!(
            "facesolve-calib-check-{}-{}",
            if knock { "knocked" } else { "steady" },
            std::process::id()
        ));
        let _ = std::fs::remove_dir_all(&dir);
        let knock_arg = format!("cam1:0.5:1@{KNOCK_FRAME}");
        let frames = FRAMES.to_string();
        let mut args = vec![
            "synth",
            "--preset",
            "tri-rig",
            "--frames",
            &frames,
            "--seed",
            "3",
            "--size",
            "480x360",
            "--shutter-samples",
            "1",
            "--out",
            dir.to_str().unwrap(),
        ];
        if knock {
            args.extend(["--knock", &knock_arg]);
        }
        ok(&args);
        dir
    })
}

fn json(path: &Path) -> Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap()
}

fn check(shoot: &Path, out: &Path, extra: &[&str]) -> Value {
    let manifest = shoot.join("shoot.toml");
    let mut args = vec![
        "calib",
        "check",
        manifest.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ];
    args.extend(extra);
    ok(&args);
    json(&out.join("check.json"))
}

#[test]
fn a_knocked_camera_is_found_at_its_frame_and_corrected() {
    let dir = shoot(true);
    let knock = json(&dir.join("knock.json"));
    assert_eq!(knock["camera"], "cam1");
    assert_eq!(knock["frame"], KNOCK_FRAME);
    let out = dir.join("check");
    let _ = std::fs::remove_dir_all(&out);
    let c = check(dir, &out, &[]);
    let cams = &c["cameras"];
    for name in ["cam0", "cam2"] {
        assert_eq!(cams[name]["moved"], false, "{name}: {:#}", cams[name]);
    }
    let cam1 = &cams["cam1"];
    assert_eq!(cam1["moved"], true, "{cam1:#}");
    let at = cam1["moved_at_frame"].as_i64().unwrap();
    assert!((at - KNOCK_FRAME).abs() <= 1, "moved at {at}");
    let rot = cam1["correction"]["rotation_deg"].as_f64().unwrap();
    assert!(
        (rot - 0.4).abs() < 0.15,
        "correction {rot} deg for a 0.4 deg knock"
    );
    let before = cam1["reprojection_px"]["median"].as_f64().unwrap();
    let after = cam1["corrected_reprojection_px"]["median"]
        .as_f64()
        .unwrap();
    assert!(
        after < before,
        "the correction lowers the residual: {before} -> {after}"
    );
    // Pairs with the moved camera are inconsistent, the other one is not.
    for p in c["pairs"].as_array().unwrap() {
        let names: Vec<&str> = p["cameras"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_str().unwrap())
            .collect();
        assert_eq!(p["consistent"], !names.contains(&"cam1"), "{p:#}");
    }
    for f in [
        "check.md",
        "residuals.png",
        "vectors_cam0.png",
        "vectors_cam1.png",
    ] {
        assert!(out.join(f).is_file(), "{f}");
    }
    // The corrected model is an mrcal file `calib diff` compares with the original.
    let fixed = out.join("cam1.corrected.cameramodel");
    let original = dir.join("cameras/cam1.cameramodel");
    let diff = ok(&[
        "calib",
        "diff",
        original.to_str().unwrap(),
        fixed.to_str().unwrap(),
        "--focus-radius",
        "0",
    ]);
    assert!(!diff.is_empty());
    // A rerun into the same directory reads every observation from the cache.
    let again = check(dir, &out, &[]);
    assert_eq!(
        again["timing"]["cached_plates"], again["timing"]["plates"],
        "{:#}",
        again["timing"]
    );
    assert_eq!(again["cameras"]["cam1"]["moved_at_frame"], at);
}

#[test]
fn a_steady_rig_is_consistent() {
    let dir = shoot(false);
    assert!(!dir.join("knock.json").exists());
    let out = dir.join("check");
    let _ = std::fs::remove_dir_all(&out);
    let c = check(dir, &out, &[]);
    for name in ["cam0", "cam1", "cam2"] {
        assert_eq!(
            c["cameras"][name]["moved"], false,
            "{name}: {:#}",
            c["cameras"][name]
        );
    }
    for p in c["pairs"].as_array().unwrap() {
        assert_eq!(p["consistent"], true, "{p:#}");
    }
    assert!(c["verdict"].as_str().unwrap().starts_with("consistent"));
}

#[test]
fn bad_input_gets_a_clear_error() {
    let dir = shoot(false);
    let manifest = dir.join("shoot.toml");
    let m = manifest.to_str().unwrap();
    let out = dir.join("bad");
    let o = out.to_str().unwrap();
    let e = fails(&["calib", "check", m, "--out", o, "--cameras", "cam0"]);
    assert!(
        e.contains("at least two cameras") && e.contains("shoot.toml"),
        "{e}"
    );
    let e = fails(&["calib", "check", m, "--out", o, "--frames", "3-40"]);
    assert!(e.contains("outside the shoot") && e.contains("1-12"), "{e}");
    let e = fails(&["calib", "check", m, "--out", o, "--cameras", "cam0,cam9"]);
    assert!(e.contains("cam9"), "{e}");
    // A camera whose plates are not there.
    let text = std::fs::read_to_string(&manifest).unwrap();
    let broken = dir.join("no-plates.toml");
    std::fs::write(&broken, text.replace("plates/cam2/", "plates/gone/")).unwrap();
    let e = fails(&["calib", "check", broken.to_str().unwrap(), "--out", o]);
    assert!(e.contains("cam2") && e.contains("no plates"), "{e}");
    assert!(
        fails(&[
            "synth",
            "--preset",
            "stereo-witness",
            "--frames",
            "2",
            "--knock",
            "cam7:1:1",
            "--out",
            o
        ])
        .contains("cam7")
    );
}
