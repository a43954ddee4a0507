//! `facesolve landmarks IMAGE --out lm.json --overlay OUT.png --check-jvp` end to end on
//! scikit-image's astronaut.png: the lm.json layout the issue names, the overlay, and the JVP
//! check's report.

mod common;

use facesolve::networks::store;

fn number_after(text: &str, marker: &str) -> f64 {
    let at = text
        .find(marker)
        .unwrap_or_else(|| panic!("no {marker:?} in:\n{text}"));
    text[at + marker.len()..]
        .split_whitespace()
        .next()
        .and_then(|w| w.parse().ok())
        .unwrap_or_else(|| panic!("no number after {marker:?} in:\n{text}"))
}

#[test]
fn landmarks_cli_writes_json_overlay_and_checks_the_jvp() {
    let astronaut = store::astronaut_png().unwrap_or_else(|e| {
        panic!("{e}\nthe real-model tests need the fetched assets: run scripts/fetch-assets.sh")
    });
    let tmp = common::tempdir();
    let dir = tmp.path();
    let (json, overlay) = (dir.join("lm.json"), dir.join("overlay.png"));
    let out = common::command()
        .arg("landmarks")
        .arg(&astronaut)
        .arg("--out")
        .arg(&json)
        .arg("--overlay")
        .arg(&overlay)
        .arg("--check-jvp")
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );

    let lm: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    let images = lm["images"].as_array().unwrap();
    assert_eq!(images.len(), 1);
    assert_eq!(images[0]["path"].as_str(), astronaut.to_str());
    let faces = images[0]["faces"].as_array().unwrap();
    assert_eq!(faces.len(), 1, "exactly one face on astronaut.png");
    let face = &faces[0];
    assert!(face["score"].as_f64().unwrap() > 0.8);
    let b: Vec<f64> = face["box"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert_eq!(b.len(), 4);
    assert!(b[0] < b[2] && b[1] < b[3], "box {b:?}");
    let points = face["landmarks"].as_array().unwrap();
    assert_eq!(points.len(), 468, "FaceMesh order, 468 points");
    let (bw, bh) = (b[2] - b[0], b[3] - b[1]);
    for p in points {
        let p: Vec<f64> = p
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        assert_eq!(p.len(), 3, "[x, y, z]");
        // plate pixels, on the detected face (the box is tight; allow a quarter box around it)
        assert!(
            p[0] > b[0] - 0.25 * bw && p[0] < b[2] + 0.25 * bw,
            "x {p:?} box {b:?}"
        );
        assert!(
            p[1] > b[1] - 0.25 * bh && p[1] < b[3] + 0.25 * bh,
            "y {p:?} box {b:?}"
        );
    }

    let ov = image::open(&overlay).unwrap();
    let src = image::open(&astronaut).unwrap();
    assert_eq!(
        (ov.width(), ov.height()),
        (src.width(), src.height()),
        "overlay at plate size"
    );
    assert_ne!(ov.to_rgb8(), src.to_rgb8(), "overlay draws something");

    // The report: per-direction errors, the dithered re-check, and the final line. (The
    // figures themselves are asserted in tests/networks.rs on fixed crops: at f32 near-kinks a
    // 1e-3 dither's figure depends on its realisation; docs/accuracy.md, "Networks".)
    assert!(stdout.contains("direction 3: relative error"), "{stdout}");
    let dithered = number_after(
        &stdout,
        "dither (off float32-unresolvable kinks): max relative error",
    );
    assert!(
        dithered.is_finite() && dithered < 1e-2,
        "dithered JVP error {dithered}:\n{stdout}"
    );
    let last = stdout.lines().last().unwrap();
    assert!(last.starts_with("max relative error: "), "{last}");
    let raw = number_after(last, "max relative error:");
    assert!(raw.is_finite() && raw < 0.1, "{last}");

    // bad input names the file
    let out = common::command()
        .args(["landmarks", "/nonexistent/plate.png", "--out"])
        .arg(&json)
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent/plate.png"));
}
