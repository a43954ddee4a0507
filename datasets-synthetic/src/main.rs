//! `facesolve-synth`: writes a synthetic shoot. Usually run as `facesolve synth ...`, which
//! forwards here (docs/architecture.md, "Synthetic shoots").

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use clap::Parser;
use facesolve_synthetic::{Generator, Preset, SynthOptions};

/// Generate a synthetic witness-camera shoot with ground-truth matchmoves (docs/shoot.md).
#[derive(Parser)]
#[command(name = "facesolve synth", version)]
struct Args {
    /// stereo-witness, tri-rig or mono.
    #[arg(long, default_value = "stereo-witness")]
    preset: String,
    #[arg(long, default_value_t = 48)]
    frames: u32,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Plate size WxH (e.g. 720x540, 2880x2160).
    #[arg(long, default_value = "720x540")]
    size: String,
    /// First frame number.
    #[arg(long, default_value_t = 1)]
    first_frame: i64,
    #[arg(long, default_value_t = 24.0)]
    fps: f64,
    /// Renders per frame across the 180-degree shutter (1 disables motion blur).
    #[arg(long, default_value_t = 3)]
    shutter_samples: u32,
    /// Undistorted render resolution over the plate's (default 2, 1.5 above 1920 wide).
    #[arg(long)]
    supersample: Option<f64>,
    /// Clean plates without sensor noise.
    #[arg(long)]
    no_noise: bool,
    /// Colour the actor with the rig's per-vertex albedo instead of the texture built from the
    /// astronaut photograph (which needs `facesolve models fetch` and scripts/fetch-assets.sh).
    #[arg(long)]
    vertex_albedo: bool,
    /// After writing, run BlazeFace and FaceMesh on every PNG plate and print how often they
    /// find the face, on the non-occluded and on the occluded frames (issue 6's detection bar).
    #[arg(long)]
    check_detection: bool,
    /// Knock a camera: from FRAME on (the whole shoot without @FRAME) CAM's plates are rendered
    /// through a camera rotated DEG degrees about a seeded axis and shifted MM millimetres,
    /// while its .cameramodel keeps the calibrated pose. The truth goes to knock.json.
    #[arg(long, value_name = "CAM:DEG:MM[@FRAME]")]
    knock: Option<String>,
    /// Output directory (created).
    #[arg(long)]
    out: PathBuf,
    /// More log output (-v info, -vv debug, -vvv trace).
    #[arg(short, long, action = clap::ArgAction::Count)]
    verbose: u8,
}

fn parse_size(s: &str) -> anyhow::Result<(u32, u32)> {
    let (w, h) = s
        .split_once(['x', 'X'])
        .with_context(|| format!("--size '{s}': expected WxH, e.g. 720x540"))?;
    Ok((
        w.parse()
            .with_context(|| format!("--size '{s}': bad width"))?,
        h.parse()
            .with_context(|| format!("--size '{s}': bad height"))?,
    ))
}

fn run(a: Args) -> anyhow::Result<()> {
    let preset = Preset::parse(&a.preset)?;
    let mut o = SynthOptions::new(preset, a.frames, a.seed, parse_size(&a.size)?);
    o.first_frame = a.first_frame;
    o.fps = a.fps;
    o.shutter_samples = a.shutter_samples;
    if let Some(s) = a.supersample {
        o.supersample = s;
    }
    o.noise = !a.no_noise;
    o.photo_albedo = !a.vertex_albedo;
    o.knock = a
        .knock
        .as_deref()
        .map(facesolve_synthetic::knock::KnockSpec::parse)
        .transpose()?;
    let t0 = Instant::now();
    let g = Generator::new(o)?;
    let bar = facesolve::progress::bar(a.frames as u64, "frames");
    g.write(&a.out, &|| bar.inc(1))
        .with_context(|| format!("writing the shoot to {}", a.out.display()))?;
    bar.finish_and_clear();
    tracing::info!(
        "wrote {} frames x {} cameras to {} in {:.1} s",
        a.frames,
        g.cameras.len(),
        a.out.display(),
        t0.elapsed().as_secs_f64()
    );
    println!(
        "{}: {} frames, {} camera(s), {:.1} s",
        a.out.join("shoot.toml").display(),
        a.frames,
        g.cameras.len(),
        t0.elapsed().as_secs_f64()
    );
    if a.check_detection {
        let report = facesolve_synthetic::check::Networks::load()?.check_shoot(&a.out)?;
        for p in &report.plates {
            tracing::info!(
                "{} frame {}: occluded {}, score {:?}, presence {:?}",
                p.camera,
                p.frame,
                p.occluded,
                p.score,
                p.presence
            );
        }
        println!("{}", report.summary());
    }
    Ok(())
}

fn main() -> std::process::ExitCode {
    let a = Args::parse();
    facesolve::logging::run_main(a.verbose, "facesolve_synthetic", || run(a))
}
