//! `facesolve flow A B --out flow.exr --viz flow.png` end to end on a shifted texture pair.

mod common;

use facesolve::networks::flow::FlowField;

fn texture_png(path: &std::path::Path, shift: [f64; 2]) {
    let img = image::RgbImage::from_fn(160, 120, |x, y| {
        let (x, y) = (x as f64 - shift[0], y as f64 - shift[1]);
        let v = 128.0
            + 40.0 * ((0.21 * x + 0.05 * y).sin() + (-0.11 * x + 0.17 * y + 1.1).sin())
            + 30.0 * (0.07 * x - 0.23 * y + 2.0).sin();
        let v = v.round().clamp(0.0, 255.0) as u8;
        image::Rgb([v, v, v])
    });
    img.save(path).unwrap();
}

#[test]
fn flow_cli_writes_exr_and_colour_png() {
    let tmp = common::tempdir();
    let dir = tmp.path();
    let (a, b) = (dir.join("a.png"), dir.join("b.png"));
    texture_png(&a, [0.0, 0.0]);
    texture_png(&b, [2.5, 1.0]);
    let (exr, png) = (dir.join("flow.exr"), dir.join("flow.png"));
    let out = common::command()
        .args(["flow", a.to_str().unwrap(), b.to_str().unwrap(), "--out"])
        .arg(&exr)
        .arg("--viz")
        .arg(&png)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let f = FlowField::read_exr(&exr).unwrap();
    assert_eq!((f.width, f.height), (160, 120));
    let truth = FlowField::from_fn(160, 120, |_, _| [2.5, 1.0]);
    let epe = f.mean_epe(&truth, 20).unwrap();
    assert!(epe < 0.1, "EPE {epe}");
    let viz = image::open(&png).unwrap().to_rgb8();
    assert_eq!(viz.dimensions(), (160, 120));
    // bad input names the file
    let out = common::command()
        .args(["flow", "/nonexistent/x.png", b.to_str().unwrap(), "--out"])
        .arg(&exr)
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent/x.png"));
}
