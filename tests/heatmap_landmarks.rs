//! The heatmap landmark path (3D-FAN style) on a tiny ONNX heatmap model the asset step writes
//! (tests/fixtures/make_heatmap_model.py via scripts/fetch-assets.sh): soft-argmax, x4 rescale,
//! uncrop, and the JVP through the soft-argmax against f64 central differences.

use std::path::PathBuf;

use facesolve::networks::crop::{FaceCrop, FloatImage};
use facesolve::networks::landmarks::{
    HeatmapConfig, HeatmapLandmarks, LandmarkNetwork, crop_for, heatmap_to_crop,
    landmarks_in_plate, landmarks_jvp_in_plate, soft_argmax_f64,
};
use facesolve::networks::ndarray::{ArrayD, IxDyn};
use facesolve::networks::reference::ReferenceGraph;
use facesolve::networks::{ModelStore, Network, store};

fn fixture() -> (HeatmapLandmarks<Network>, PathBuf) {
    let fail = |e: &dyn std::fmt::Display| -> ! {
        panic!("{e}\nthe heatmap tests need the fetched assets: run scripts/fetch-assets.sh")
    };
    let path = store::cache_root()
        .unwrap_or_else(|e| fail(&e))
        .join("fixtures")
        .join("heatmap_tiny.onnx");
    if !path.exists() {
        fail(&format!("{} is missing", path.display()));
    }
    let st = ModelStore::open_default().unwrap_or_else(|e| fail(&e));
    let net = HeatmapLandmarks::load(&st, HeatmapConfig::new(&path)).unwrap_or_else(|e| fail(&e));
    (net, path)
}

/// A dark plate with one Gaussian dot per colour channel at `dots[c]`.
fn dots_plate(w: usize, h: usize, dots: &[[f64; 2]; 3]) -> FloatImage {
    let mut img = FloatImage::zeros(w, h, 3);
    for y in 0..h {
        for x in 0..w {
            for (c, d) in dots.iter().enumerate() {
                let r2 = (x as f64 - d[0]).powi(2) + (y as f64 - d[1]).powi(2);
                img.data[(y * w + x) * 3 + c] =
                    10.0 + 240.0 * (-r2 / (2.0 * 2.5f64.powi(2))).exp() as f32;
            }
        }
    }
    img
}

#[test]
fn heatmap_landmarks_find_dots_through_a_rolled_crop() {
    let (net, _) = fixture();
    assert_eq!(net.input_size(), 64);
    assert_eq!(net.cell_size(), 4.0);
    // A rolled crop of a larger plate; put each dot where a heatmap cell centre lands.
    let crop = FaceCrop {
        centre: [70.0, 55.0],
        size: 80.0,
        roll: 0.2,
    };
    let m = crop.crop_to_plate(64);
    let cells = [[4.0, 6.0], [11.0, 3.0], [8.0, 12.0]];
    let dots = cells.map(|c| m.apply(heatmap_to_crop(c, 16, 64)));
    let plate = dots_plate(150, 120, &dots);
    let lm = landmarks_in_plate(&net, &plate, &crop).unwrap();
    assert_eq!(lm.points.len(), 3);
    for (p, d) in lm.points.iter().zip(&dots) {
        let e = (p[0] - d[0]).hypot(p[1] - d[1]);
        println!("landmark {p:?} dot {d:?}: {e:.3} px");
        // one heatmap cell is 80/16 = 5 plate px; the soft-argmax must land well inside it
        assert!(e < 1.5, "{e} px");
    }
}

/// `dots_plate` over a smooth, non-constant background. On a flat background every 2x2 max-pool
/// window is a tie (the f32 network breaks it by rounding, a central difference by the tangent's
/// sign), so the function is not differentiable there and no oracle can check the JVP.
fn textured_dots_plate(w: usize, h: usize, dots: &[[f64; 2]; 3]) -> FloatImage {
    let mut img = dots_plate(w, h, dots);
    for y in 0..h {
        for x in 0..w {
            for c in 0..3 {
                let (xf, yf, cf) = (x as f64, y as f64, c as f64);
                let ripple = 6.0 * (0.37 * xf + 0.23 * yf + cf).sin()
                    + 4.0 * (0.11 * xf - 0.29 * yf + 2.0 * cf).cos();
                img.data[(y * w + x) * 3 + c] += ripple as f32;
            }
        }
    }
    img
}

#[test]
fn heatmap_jvp_matches_f64_central_differences() {
    let (net, path) = fixture();
    let reference = ReferenceGraph::load(&path).unwrap();
    let crop = FaceCrop {
        centre: [70.0, 55.0],
        size: 80.0,
        roll: 0.2,
    };
    let m = crop.crop_to_plate(64);
    // dots between cell centres, so several patch cells carry weight
    let dots = [[4.4, 6.3], [10.6, 3.5], [8.3, 11.6]].map(|c| m.apply(heatmap_to_crop(c, 16, 64)));
    let plate = textured_dots_plate(150, 120, &dots);
    let tangents: Vec<FloatImage> = (0..3)
        .map(|k| {
            let mut t = FloatImage::zeros(150, 120, 3);
            for (i, v) in t.data.iter_mut().enumerate() {
                let (x, y) = (((i / 3) % 150) as f64, ((i / 3) / 150) as f64);
                *v = (0.05 * (k as f64 + 1.0) * x + 0.07 * y + i as f64 % 3.0).sin() as f32 * 20.0;
            }
            t
        })
        .collect();
    let (lm, d) = landmarks_jvp_in_plate(&net, &plate, &crop, &tangents).unwrap();
    // Oracle: f64 forward graph, f64 soft-argmax on the same patches, uncrop, central differences.
    let s = crop.resampler(150, 120, 3, 64, net.border()).unwrap();
    let c0 = crop_for(&net, &plate, &crop).unwrap();
    let eval = |img: &[f64]| -> Vec<[f64; 2]> {
        let x = ArrayD::from_shape_fn(IxDyn(&[1, 3, 64, 64]), |ix| {
            img[(ix[2] * 64 + ix[3]) * 3 + ix[1]] / 255.0
        });
        let out = reference.run(x.view()).unwrap();
        let h = out[0].as_slice().unwrap().to_vec();
        (0..3)
            .map(|k| {
                let sa = soft_argmax_f64(&h[k * 256..(k + 1) * 256], 16, 16, 50.0);
                m.apply(heatmap_to_crop(sa.xy, 16, 64))
            })
            .collect()
    };
    let base: Vec<f64> = c0.data.iter().map(|&v| v as f64).collect();
    let b = eval(&base);
    for (p, q) in lm.points.iter().zip(&b) {
        assert!(
            (p[0] - q[0]).abs() < 1e-3 && (p[1] - q[1]).abs() < 1e-3,
            "{p:?} vs {q:?}"
        );
    }
    let mut worst = 0.0f64;
    for (k, t) in tangents.iter().enumerate() {
        let tc = s.apply(t).unwrap();
        let step = 1e-6;
        let plus: Vec<f64> = base
            .iter()
            .zip(&tc.data)
            .map(|(a, &t)| a + step * t as f64)
            .collect();
        let minus: Vec<f64> = base
            .iter()
            .zip(&tc.data)
            .map(|(a, &t)| a - step * t as f64)
            .collect();
        let (fp, fm) = (eval(&plus), eval(&minus));
        let cd: Vec<[f64; 2]> = fp
            .iter()
            .zip(&fm)
            .map(|(a, b)| [(a[0] - b[0]) / (2.0 * step), (a[1] - b[1]) / (2.0 * step)])
            .collect();
        let scale = cd.iter().flatten().fold(0.0f64, |m, v| m.max(v.abs()));
        assert!(scale > 1e-3, "tangent {k} moves no landmark");
        let diff = cd.iter().zip(&d[k]).fold(0.0f64, |m, (a, b)| {
            m.max((a[0] - b[0]).abs()).max((a[1] - b[1]).abs())
        });
        println!(
            "tangent {k}: |cd| {scale:.3e}, relative error {:.3e}",
            diff / scale
        );
        worst = worst.max(diff / scale);
    }
    println!("max relative error: {worst:.3e}");
    assert!(worst < 1e-5, "relative error {worst}");
}
