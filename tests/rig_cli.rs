//! `facesolve rig` end to end. The demo rig needs the canonical mesh that scripts/fetch-assets.sh
//! caches; without it these tests fail with the error that says to run that script.

mod common;

use common::facesolve;

#[test]
fn rig_info_describes_the_demo_rig() {
    let (ok, out, err) = facesolve(&["rig", "info", "--rig", "demo"]);
    assert!(ok, "{err}");
    assert!(out.contains("vertices: 593"), "{out}");
    assert!(out.contains("triangles: 1100"), "{out}");
    assert!(out.contains("part mouth_interior: MouthInterior"), "{out}");
    assert!(out.contains("jaw preset jaw_open"), "{out}");
    for shape in ["smile_L", "blink_R", "lips_press", "funnel"] {
        assert!(out.contains(shape), "{shape} missing from {out}");
    }
    let (ok, out, _) = facesolve(&["rig", "info", "--subdivide", "1"]);
    assert!(ok && out.contains("triangles: 4400"), "{out}");
}

#[test]
fn rig_info_explains_a_bad_rig_path() {
    let (ok, _, err) = facesolve(&["rig", "info", "--rig", "/no/such/rig"]);
    assert!(!ok);
    assert!(
        err.contains("/no/such/rig") && err.contains("rig.toml"),
        "{err}"
    );
}

#[test]
fn rig_pictures_writes_one_png_per_shape() {
    let dir = common::tempdir();
    let out_dir = dir.path().join("img");
    let (ok, out, err) = facesolve(&["rig", "pictures", "--out", out_dir.to_str().unwrap()]);
    assert!(ok, "{err}");
    let pngs = std::fs::read_dir(&out_dir)
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .unwrap()
                .path()
                .extension()
                .is_some_and(|x| x == "png")
        })
        .count();
    // 17 blendshapes, 4 jaw presets, the jaw weights and the mouth interior.
    assert_eq!(pngs, 23, "{out}");
    assert!(out_dir.join("jaw_open.png").exists() && out_dir.join("smile_L.png").exists());
}
