//! `facesolve flow A B --out flow.exr --viz flow.png`: dense optical flow between two images.

use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::Args;

use facesolve::networks::crop::FloatImage;
use facesolve::networks::flow::dis::{DisFlow, DisPreset};
use facesolve::networks::flow::{OpticalFlow, viz};

#[derive(Args)]
pub struct FlowArgs {
    /// First image (the flow says where its pixels went).
    pub a: PathBuf,
    /// Second image, same size.
    pub b: PathBuf,
    /// Two-channel float EXR (channels u, v in pixels).
    #[arg(long)]
    pub out: PathBuf,
    /// Colour-coded PNG of the flow (Middlebury colour wheel).
    #[arg(long)]
    pub viz: Option<PathBuf>,
    /// Flow magnitude that saturates the colour wheel; default: the largest in the field.
    #[arg(long)]
    pub viz_max: Option<f64>,
    /// DIS quality preset.
    #[arg(long, value_enum, default_value = "medium")]
    pub preset: PresetArg,
}

/// `--preset`: the command line's names for `DisPreset`.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum PresetArg {
    Ultrafast,
    Fast,
    Medium,
}

impl From<PresetArg> for DisPreset {
    fn from(p: PresetArg) -> Self {
        match p {
            PresetArg::Ultrafast => DisPreset::Ultrafast,
            PresetArg::Fast => DisPreset::Fast,
            PresetArg::Medium => DisPreset::Medium,
        }
    }
}

/// An image through the plate reader (PNG, JPEG, TIFF or OpenEXR, with its checks), as 8-bit
/// sRGB RGB: what DIS runs on.
pub fn read_rgb(path: &Path) -> anyhow::Result<FloatImage> {
    use facesolve::cameras::{ColorEncoding, Plate, PlateData, SampleType};
    let plate = Plate::read(path)?
        .convert(SampleType::U8, ColorEncoding::Srgb)
        .with_context(|| format!("{}", path.display()))?;
    let PlateData::U8(d) = &plate.data else {
        anyhow::bail!("{}: not converted to 8 bits", path.display());
    };
    let ch = plate.channels as usize;
    let rgb: Vec<u8> = d
        .chunks_exact(ch)
        .flat_map(|p| {
            if ch < 3 {
                [p[0]; 3]
            } else {
                [p[0], p[1], p[2]]
            }
        })
        .collect();
    let img = image::RgbImage::from_raw(plate.width, plate.height, rgb)
        .with_context(|| format!("{}: pixel buffer does not match its size", path.display()))?;
    Ok(FloatImage::from_rgb8(&img))
}

pub fn run(args: FlowArgs) -> anyhow::Result<()> {
    let a = read_rgb(&args.a)?;
    let b = read_rgb(&args.b)?;
    let preset = DisPreset::from(args.preset);
    let engine = DisFlow::new(preset)?;
    let t = std::time::Instant::now();
    let flow = engine
        .flow(&a, &b)
        .with_context(|| format!("flow from {} to {}", args.a.display(), args.b.display()))?;
    tracing::info!(
        "DIS {:?} flow {}x{} in {:.1} ms",
        preset,
        flow.width,
        flow.height,
        t.elapsed().as_secs_f64() * 1e3
    );
    flow.write_exr(&args.out)?;
    if let Some(v) = &args.viz {
        viz::write_png(&flow, args.viz_max, v)?;
    }
    let n = flow.data.len().max(1) as f64;
    let mean = flow.data.iter().fold([0.0f64; 2], |m, f| {
        [m[0] + f[0] as f64 / n, m[1] + f[1] as f64 / n]
    });
    println!(
        "{}: {}x{}, mean flow ({:.3}, {:.3}) px",
        args.out.display(),
        flow.width,
        flow.height,
        mean[0],
        mean[1]
    );
    Ok(())
}
