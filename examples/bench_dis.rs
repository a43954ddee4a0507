//! DIS optical flow timing and accuracy per preset on a synthetic 640x480 pair with a known
//! sub-pixel shift. Run through benchmarks/flow_dis.sh (release build).

use std::time::Instant;

use facesolve::networks::crop::FloatImage;
use facesolve::networks::flow::dis::{DisFlow, DisPreset};
use facesolve::networks::flow::{FlowField, OpticalFlow};

const W: usize = 640;
const H: usize = 480;

fn texture(x: f64, y: f64) -> f64 {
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
    let v: f64 = waves
        .iter()
        .map(|(fx, fy, ph)| (fx * x + fy * y + ph).sin())
        .sum();
    127.5 + 107.5 * v / waves.len() as f64 * 2.0_f64.sqrt()
}

fn render(t: [f64; 2]) -> FloatImage {
    let data = (0..W * H)
        .map(|i| {
            let (x, y) = ((i % W) as f64, (i / W) as f64);
            texture(x - t[0], y - t[1]).round().clamp(0.0, 255.0) as f32
        })
        .collect();
    FloatImage::new(W, H, 1, data).expect("sized")
}

fn main() -> anyhow::Result<()> {
    let runs: usize = std::env::args()
        .nth(1)
        .map(|s| s.parse())
        .transpose()?
        .unwrap_or(15);
    let shift = [3.25, -1.5];
    let (a, b) = (render([0.0, 0.0]), render(shift));
    let truth = FlowField::from_fn(W, H, |_, _| [shift[0] as f32, shift[1] as f32]);
    println!("DIS {W}x{H}, true shift {shift:?}, {runs} runs after one warm-up");
    for preset in [DisPreset::Ultrafast, DisPreset::Fast, DisPreset::Medium] {
        let dis = DisFlow::new(preset)?;
        let f = dis.flow(&a, &b)?;
        let mut ms: Vec<f64> = (0..runs)
            .map(|_| {
                let t = Instant::now();
                dis.flow(&a, &b).expect("flow");
                t.elapsed().as_secs_f64() * 1e3
            })
            .collect();
        ms.sort_by(f64::total_cmp);
        println!(
            "{preset:?}: median {:.2} ms (min {:.2}, max {:.2}), EPE {:.4} px (24 px border excluded)",
            ms[ms.len() / 2],
            ms[0],
            ms[ms.len() - 1],
            f.mean_epe(&truth, 24)?
        );
    }
    Ok(())
}
