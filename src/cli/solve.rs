//! `facesolve solve`: pose and expression of every frame of a shoot (docs/pipeline.md).

use std::path::PathBuf;

use anyhow::{Context, bail};
use clap::Args;
use facesolve::pipeline::{SolveRequest, SolveSettings, solve};

#[derive(Args)]
pub struct SolveArgs {
    /// The shoot's manifest (docs/shoot.md).
    shoot: PathBuf,
    /// Run directory: frames/, observations/, solved.json, solved.chan, weights.csv,
    /// baseline_pnp.json, run.json. A rerun into it keeps every finished frame.
    #[arg(long)]
    out: PathBuf,
    /// Cameras to solve with, comma-separated [default: all of the manifest's].
    #[arg(long, value_delimiter = ',')]
    cameras: Option<Vec<String>>,
    /// Inclusive frame range `A-B` (or one frame) [default: the manifest's]. Processes given
    /// disjoint ranges of one run do not collide; the last one assembles solved.json.
    #[arg(long, value_parser = parse_range)]
    frames: Option<(i64, i64)>,
    /// Frames to draw overlays of (`A-B` or a comma list), into RUN/overlays/CAM/NNNN.png.
    #[arg(long, value_parser = parse_range, value_delimiter = ',')]
    overlays: Vec<(i64, i64)>,
    /// Only assemble solved.json and the other tracks from the run's finished frames.
    #[arg(long)]
    merge: bool,
    /// Frame chunks solved in parallel (each chunk's first frame starts cold).
    #[arg(long, default_value_t = 1)]
    jobs: usize,
    /// Start every frame cold from its own PnP (no warm start from the previous frame).
    #[arg(long)]
    cold: bool,
    /// Render with the rig's procedural albedo instead of fitting a texture and lighting.
    #[arg(long)]
    no_appearance: bool,
    /// Average the landmarks over an N x N grid of sub-pixel crop shifts.
    #[arg(long, default_value_t = 1)]
    crop_jitter: usize,
    /// Huber scale of each landmark's residual, plate pixels.
    #[arg(long)]
    huber_px: Option<f64>,
    /// L2 regularisation weight of the blendshape weights.
    #[arg(long)]
    weight_lambda: Option<f64>,
    /// Fit the appearance at this track's head pose of the appearance frame (a matchmove.json
    /// or .chan, e.g. the artist's matchmove) instead of the rigid solve's.
    #[arg(long)]
    appearance_track: Option<PathBuf>,
    /// Scale every stage's iteration cap (docs/pipeline.md's table).
    #[arg(long)]
    iteration_scale: Option<f64>,
    /// The Dogleg's initial trust-region radius (Jacobi-scaled units).
    #[arg(long)]
    trust_radius: Option<f64>,
    /// Add the photometric stages (head and jaw from the pixels once the appearance is fitted,
    /// docs/pipeline.md); without, landmarks only, as in the paper.
    #[arg(long)]
    photometric: bool,
    /// Near-neutral frames the appearance is fitted on together.
    #[arg(long)]
    appearance_frames: Option<usize>,
    /// Linear-light colour difference worth one unit of photometric residual.
    #[arg(long)]
    photometric_sigma: Option<f64>,
}

pub(crate) fn parse_range(s: &str) -> Result<(i64, i64), String> {
    let parse = |x: &str| {
        x.trim()
            .parse::<i64>()
            .map_err(|e| format!("'{x}' is not a frame number: {e}"))
    };
    match s.split_once('-') {
        Some((a, b)) if !a.is_empty() => {
            let (a, b) = (parse(a)?, parse(b)?);
            if a > b {
                return Err(format!("range {s} is empty"));
            }
            Ok((a, b))
        }
        _ => parse(s).map(|f| (f, f)),
    }
}

pub fn run(args: SolveArgs) -> anyhow::Result<()> {
    let mut settings = SolveSettings {
        fit_appearance: !args.no_appearance,
        crop_jitter: args.crop_jitter,
        cold_every_frame: args.cold,
        appearance_track: args.appearance_track.clone(),
        ..Default::default()
    };
    if let Some(h) = args.huber_px {
        if !(h > 0.0 && h.is_finite()) {
            bail!("--huber-px must be positive, not {h}");
        }
        settings.stages.huber_px = h;
    }
    if let Some(l) = args.weight_lambda {
        if !(l > 0.0 && l.is_finite()) {
            bail!("--weight-lambda must be positive, not {l}");
        }
        settings.stages.weight_lambda = l;
    }
    if let Some(k) = args.iteration_scale {
        if !(k > 0.0 && k.is_finite()) {
            bail!("--iteration-scale must be positive, not {k}");
        }
        settings.stages.iteration_scale = k;
    }
    if let Some(r) = args.trust_radius {
        if !(r > 0.0 && r.is_finite()) {
            bail!("--trust-radius must be positive, not {r}");
        }
        settings.stages.initial_trust_radius = r;
    }
    settings.stages.photometric = args.photometric;
    if let Some(n) = args.appearance_frames {
        if n == 0 {
            bail!("--appearance-frames must be at least 1");
        }
        settings.appearance.frames = n;
    }
    if let Some(s) = args.photometric_sigma {
        if !(s > 0.0 && s.is_finite()) {
            bail!("--photometric-sigma must be positive, not {s}");
        }
        settings.stages.photometric_sigma = s;
    }
    if args.crop_jitter == 0 {
        bail!("--crop-jitter must be at least 1");
    }
    let overlays = args.overlays.iter().flat_map(|&(a, b)| a..=b).collect();
    let request = SolveRequest {
        shoot: args.shoot.clone(),
        out: args.out.clone(),
        cameras: args.cameras,
        frames: args.frames,
        overlays,
        merge_only: args.merge,
        jobs: args.jobs,
        settings,
        progress: std::io::IsTerminal::is_terminal(&std::io::stderr()),
    };
    let fresh = !args.out.exists();
    let outcome = solve(&request);
    if outcome.is_err() && fresh {
        remove_if_nothing_solved(&args.out);
    }
    let outcome = outcome.with_context(|| format!("solving {}", args.shoot.display()))?;
    println!(
        "{}: {} frames solved, {} failed, {} kept from an earlier run, {} not yet solved, {:.1} s",
        args.out.display(),
        outcome.solved,
        outcome.failed,
        outcome.kept,
        outcome.missing,
        outcome.seconds
    );
    if outcome.missing == 0 {
        println!("wrote {}", args.out.join("solved.json").display());
    }
    Ok(())
}

/// A run directory this process created and that holds no finished frame is removed when the
/// solve fails, so a failed solve leaves no partial output; one with finished frames is kept for
/// the rerun to continue from.
fn remove_if_nothing_solved(out: &std::path::Path) {
    let frames = out.join("frames");
    let any_frame = std::fs::read_dir(&frames).is_ok_and(|mut d| d.next().is_some());
    if !any_frame {
        let _ = std::fs::remove_dir_all(out);
    }
}
