//! `facesolve offsets`: how far the landmark network sees a run's render from the plate at a
//! reference track's parameters (docs/pipeline.md, "Appearance offsets").

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;
use facesolve::pipeline::offsets::{OffsetsRequest, appearance_offsets, write_offsets};

use super::solve::parse_range;

#[derive(Args)]
pub struct OffsetsArgs {
    /// The shoot's manifest.
    #[arg(long)]
    shoot: PathBuf,
    /// A run directory of that shoot (`facesolve solve SHOOT --out RUN`, or `--prepare` for
    /// its appearance alone). Its cameras and appearance settings are used.
    #[arg(long)]
    run: PathBuf,
    /// The track to render at: the shoot's `matchmove.json` (ground truth) or an artist's
    /// matchmove (`.json` or `.chan`).
    #[arg(long)]
    reference: PathBuf,
    /// Inclusive frame range `A-B` [default: the shoot's].
    #[arg(long, value_parser = parse_range)]
    frames: Option<(i64, i64)>,
    /// Output directory for offsets.json and offsets.md [default: RUN/offsets].
    #[arg(long)]
    out: Option<PathBuf>,
}

pub fn run(args: OffsetsArgs) -> anyhow::Result<()> {
    let request = OffsetsRequest {
        shoot: args.shoot.clone(),
        run: args.run.clone(),
        reference: args.reference.clone(),
        frames: args.frames,
        progress: std::io::IsTerminal::is_terminal(&std::io::stderr()),
    };
    let report = appearance_offsets(&request)
        .with_context(|| format!("measuring the offsets of {}", args.run.display()))?;
    let out = args.out.unwrap_or_else(|| args.run.join("offsets"));
    write_offsets(&out, &report)?;
    for (name, c) in &report.cameras {
        println!(
            "{name}: held-out median offset {:.2} px over {} frames (per-frame medians {:.2}-{:.2}, \
             mean y {:+.2}..{:+.2}){}{}",
            c.median_px,
            c.frames,
            c.median_range_px[0],
            c.median_range_px[1],
            c.mean_y_range_px[0],
            c.mean_y_range_px[1],
            c.procedural_median_px
                .map_or(String::new(), |p| format!("; procedural albedo {p:.2} px")),
            c.own_detection_median_px.map_or(String::new(), |p| format!(
                "; render observed afresh {p:.2} px"
            ))
        );
    }
    if report.cameras.is_empty() {
        println!("no held-out frame had a face in any camera");
    }
    println!("wrote {}", out.join("offsets.json").display());
    Ok(())
}
