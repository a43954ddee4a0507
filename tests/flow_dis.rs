//! DIS optical flow against the known flow of synthetic translation and rotation pairs.

use facesolve::networks::crop::FloatImage;
use facesolve::networks::flow::dis::{DisFlow, DisPreset};
use facesolve::networks::flow::{FlowField, OpticalFlow};

const W: usize = 320;
const H: usize = 240;

/// A band-limited texture: a sum of sinusoids with periods 9..40 px, range 20..235.
fn texture(x: f64, y: f64) -> f64 {
    let mut v = 0.0;
    let waves = [
        (0.21, 0.05, 0.3),
        (-0.11, 0.17, 1.1),
        (0.07, -0.23, 2.0),
        (0.31, 0.29, 0.7),
        (-0.27, 0.13, 2.9),
        (0.15, 0.41, 1.7),
        (0.43, -0.09, 0.2),
        (0.03, 0.19, 2.4),
    ];
    for (fx, fy, ph) in waves {
        v += (fx * x + fy * y + ph).sin();
    }
    127.5 + 107.5 * v / waves.len() as f64 * 2.0_f64.sqrt()
}

/// Renders `texture(M^-1 q)` at every pixel q, quantised to 8 bits: the image of the texture
/// after the similarity M (rotation `angle` about the image centre, then shift `t`).
fn render(angle: f64, t: [f64; 2]) -> FloatImage {
    let c = [(W as f64 - 1.0) / 2.0, (H as f64 - 1.0) / 2.0];
    let (s, co) = angle.sin_cos();
    let mut data = Vec::with_capacity(W * H);
    for y in 0..H {
        for x in 0..W {
            let qx = x as f64 - t[0] - c[0];
            let qy = y as f64 - t[1] - c[1];
            let px = co * qx + s * qy + c[0];
            let py = -s * qx + co * qy + c[1];
            data.push(texture(px, py).round().clamp(0.0, 255.0) as f32);
        }
    }
    FloatImage::new(W, H, 1, data).unwrap()
}

fn truth(angle: f64, t: [f64; 2]) -> FlowField {
    let c = [(W as f64 - 1.0) / 2.0, (H as f64 - 1.0) / 2.0];
    let (s, co) = angle.sin_cos();
    FlowField::from_fn(W, H, |x, y| {
        let (px, py) = (x as f64 - c[0], y as f64 - c[1]);
        let qx = co * px - s * py + c[0] + t[0];
        let qy = s * px + co * py + c[1] + t[1];
        [(qx - x as f64) as f32, (qy - y as f64) as f32]
    })
}

fn epe(preset: DisPreset, angle: f64, t: [f64; 2]) -> f64 {
    let a = render(0.0, [0.0, 0.0]);
    let b = render(angle, t);
    let dis = DisFlow::new(preset).unwrap();
    let f = dis.flow(&a, &b).unwrap();
    f.mean_epe(&truth(angle, t), 24).unwrap()
}

#[test]
fn dis_translation_within_a_tenth_of_a_pixel() {
    let e = epe(DisPreset::Medium, 0.0, [3.25, -1.5]);
    println!("translation EPE {e:.4} px");
    assert!(e < 0.1, "EPE {e}");
}

#[test]
fn dis_rotation_within_a_tenth_of_a_pixel() {
    // 2 degrees about the centre plus a shift: up to ~6 px of motion at the corners.
    let e = epe(DisPreset::Medium, 2.0f64.to_radians(), [1.5, 0.75]);
    println!("rotation EPE {e:.4} px");
    assert!(e < 0.1, "EPE {e}");
}
