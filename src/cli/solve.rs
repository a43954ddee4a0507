//! `facesolve solve`: pose and expression of every frame of a shoot (docs/pipeline.md).

use std::path::PathBuf;

use anyhow::{Context, bail};
use clap::Args;
use facesolve::pipeline::temporal::{Refinement, TemporalSettings};
use facesolve::pipeline::{DEFAULT_KEYFRAME_INTERVAL, SolveRequest, SolveSettings, solve};

#[derive(Args)]
pub struct SolveArgs {
    /// The shoot's manifest (docs/shoot.md).
    shoot: PathBuf,
    /// Run directory: frames/, observations/, solved.json, solved.chan, weights.csv,
    /// baseline_pnp.json, run.json. A rerun into it keeps every finished frame.
    #[arg(long)]
    out: PathBuf,
    /// Inclusive frame range `A-B` (or one frame) [default: the manifest's]. Processes given
    /// disjoint ranges of one run do not collide; the last one assembles solved.json.
    #[arg(long, value_parser = parse_range)]
    frames: Option<(i64, i64)>,
    /// Frames to draw overlays of (`A-B` or a comma list), into RUN/overlays/CAM/NNNN.png.
    #[arg(long, value_parser = parse_range, value_delimiter = ',')]
    overlays: Vec<(i64, i64)>,
    /// Only assemble solved.json and the other tracks from the run's finished frames.
    #[arg(long, conflicts_with = "prepare")]
    merge: bool,
    /// Only record the run's settings and fit the appearance, no frames (a farm job's first
    /// task, so its chunks do not each fit it).
    #[arg(long)]
    prepare: bool,
    /// Keyframe segments solved in parallel.
    #[arg(long, default_value_t = 1)]
    jobs: usize,
    #[command(flatten)]
    options: SolveOptions,
    #[command(flatten)]
    temporal: TemporalOptions,
}

/// The temporal stage's options (docs/pipeline.md, "Temporal stage"). They change only the
/// assembled tracks, so `--merge` can assemble a finished run again with others.
#[derive(Args, Clone, Debug, Default, PartialEq)]
pub struct TemporalOptions {
    /// Leave the frames without a solve out of the tracks instead of infilling them from the
    /// plate flow.
    #[arg(long)]
    pub no_infill: bool,
    /// Sweeps over each gap of frames without a solve, alternately forward and backward
    /// [default: 2].
    #[arg(long)]
    pub infill_sweeps: Option<usize>,
    /// How solved.json's head track is refined over time: none, average (three-frame),
    /// quadratic (a local quadratic fit), plate-flow, hybrid (average, then plate flow) or
    /// plate-flow-average (plate flow, then average) [default: plate-flow-average].
    #[arg(long)]
    pub refine: Option<Refinement>,
    /// Frames either side of a frame in the quadratic fit [default: 3].
    #[arg(long)]
    pub refine_half_width: Option<usize>,
    /// Averaging and the quadratic fit leave out frames whose head acceleration exceeds this
    /// many robust standard deviations of the shoot's (0: smooth every frame) [default: 3].
    #[arg(long)]
    pub motion_limit: Option<f64>,
    /// Sweeps of plate-flow smoothing [default: 2].
    #[arg(long)]
    pub refine_sweeps: Option<usize>,
    /// Jacobi sweeps of plate-flow smoothing (each frame sees its neighbours' previous values)
    /// instead of Gauss-Seidel.
    #[arg(long)]
    pub jacobi: bool,
    /// Fit each solved frame's jaw and blendshape weights again to its landmarks with the
    /// refined head held (Bao et al. App. A.1).
    #[arg(long)]
    pub reestimate: bool,
}

impl TemporalOptions {
    pub fn settings(&self) -> anyhow::Result<TemporalSettings> {
        let mut t = TemporalSettings {
            infill: !self.no_infill,
            gauss_seidel: !self.jacobi,
            reestimate_expression: self.reestimate,
            ..Default::default()
        };
        if let Some(n) = self.infill_sweeps {
            if n == 0 {
                bail!("--infill-sweeps must be at least 1");
            }
            t.infill_sweeps = n;
        }
        if let Some(r) = self.refine {
            t.refinement = r;
        }
        if let Some(m) = self.refine_half_width {
            if m < 2 {
                bail!("--refine-half-width must be at least 2 (a quadratic through 5 frames)");
            }
            t.refine_half_width = m;
        }
        if let Some(k) = self.motion_limit {
            if !(k >= 0.0 && k.is_finite()) {
                bail!("--motion-limit must be 0 or positive, not {k}");
            }
            t.motion_limit_sigmas = k;
        }
        if let Some(n) = self.refine_sweeps {
            if n == 0 {
                bail!("--refine-sweeps must be at least 1");
            }
            t.refine_sweeps = n;
        }
        Ok(t)
    }

    /// The command-line arguments that give these options back (for a farm task's command).
    pub fn to_args(&self) -> Vec<String> {
        let mut a: Vec<String> = Vec::new();
        for (name, on) in [
            ("no-infill", self.no_infill),
            ("jacobi", self.jacobi),
            ("reestimate", self.reestimate),
        ] {
            if on {
                a.push(format!("--{name}"));
            }
        }
        let refine = self.refine.map(|r| {
            serde_json::to_value(r)
                .ok()
                .and_then(|v| v.as_str().map(str::to_string))
                .expect("a refinement serialises to its name")
        });
        for (name, value) in [
            ("infill-sweeps", self.infill_sweeps.map(|v| v.to_string())),
            ("refine", refine),
            (
                "refine-half-width",
                self.refine_half_width.map(|v| v.to_string()),
            ),
            ("motion-limit", self.motion_limit.map(|v| v.to_string())),
            ("refine-sweeps", self.refine_sweeps.map(|v| v.to_string())),
        ] {
            if let Some(v) = value {
                a.extend([format!("--{name}"), v]);
            }
        }
        a
    }
}

/// The options that make a run what it is (recorded in RUN/settings.json): every process of
/// one run, farm tasks included, must be given the same.
#[derive(Args, Clone, Debug, Default, PartialEq)]
pub struct SolveOptions {
    /// Cameras to solve with, comma-separated [default: all of the manifest's].
    #[arg(long, value_delimiter = ',')]
    pub cameras: Option<Vec<String>>,
    /// Start every frame cold from its own PnP (no warm start from the previous frame).
    #[arg(long)]
    pub cold: bool,
    /// Frames between cold-start keyframes (0: only the shoot's first frame); every other
    /// frame warm-starts from its predecessor, whatever chunk it runs in [default: 12].
    #[arg(long)]
    pub keyframe_interval: Option<usize>,
    /// Render with the rig's procedural albedo instead of fitting a texture and lighting.
    #[arg(long)]
    pub no_appearance: bool,
    /// Average the landmarks over an N x N grid of sub-pixel crop shifts.
    #[arg(long)]
    pub crop_jitter: Option<usize>,
    /// Huber scale of each landmark's residual, plate pixels.
    #[arg(long)]
    pub huber_px: Option<f64>,
    /// L2 regularisation weight of the blendshape weights.
    #[arg(long)]
    pub weight_lambda: Option<f64>,
    /// Fit the appearance at this track's head pose of the appearance frame (a matchmove.json
    /// or .chan, e.g. the artist's matchmove) instead of the rigid solve's.
    #[arg(long)]
    pub appearance_track: Option<PathBuf>,
    /// Start every frame this track has (a matchmove.json or .chan: an artist's matchmove, an
    /// earlier solve) from its head pose, jaw and weights (those it has), with the warm
    /// schedule: a solve that refines an existing track. Frames it lacks start as usual.
    #[arg(long)]
    pub start_track: Option<PathBuf>,
    /// Scale every stage's iteration cap (docs/pipeline.md's table).
    #[arg(long)]
    pub iteration_scale: Option<f64>,
    /// The Dogleg's initial trust-region radius (Jacobi-scaled units).
    #[arg(long)]
    pub trust_radius: Option<f64>,
    /// Add the photometric stages (head and jaw from the pixels once the appearance is fitted,
    /// docs/pipeline.md); without, landmarks only, as in the paper.
    #[arg(long)]
    pub photometric: bool,
    /// Near-neutral frames the appearance is fitted on together.
    #[arg(long)]
    pub appearance_frames: Option<usize>,
    /// Linear-light colour difference worth one unit of photometric residual.
    #[arg(long)]
    pub photometric_sigma: Option<f64>,
    /// The landmarks' weight in the stereo stages, relative to the landmark stages' [default: 0.3].
    #[arg(long)]
    pub stereo_landmark_scale: Option<f64>,
    /// Leave out the stereo stages (where two or more cameras see a frame, the head and jaw
    /// opening from where the cameras agree on the skin's colour, docs/pipeline.md).
    #[arg(long)]
    pub no_stereo: bool,
    /// Keep the rig's own neutral shape: do not fit the actor's shape (a smooth correction
    /// along the skin's normals, fitted with two or more cameras, docs/pipeline.md).
    #[arg(long)]
    pub no_shape: bool,
    /// Highest degree of the shape correction's polynomial basis [default: 2].
    #[arg(long)]
    pub shape_degree: Option<u32>,
}

impl SolveOptions {
    /// The solve settings these options ask for; bad values are errors naming the option.
    pub fn settings(&self) -> anyhow::Result<SolveSettings> {
        let mut settings = SolveSettings {
            fit_appearance: !self.no_appearance,
            crop_jitter: self.crop_jitter.unwrap_or(1),
            cold_every_frame: self.cold,
            keyframe_interval: self.keyframe_interval.unwrap_or(DEFAULT_KEYFRAME_INTERVAL),
            appearance_track: self.appearance_track.clone(),
            start_track: self.start_track.clone(),
            ..Default::default()
        };
        let positive = |name: &str, v: f64| -> anyhow::Result<f64> {
            if !(v > 0.0 && v.is_finite()) {
                bail!("--{name} must be positive, not {v}");
            }
            Ok(v)
        };
        if let Some(h) = self.huber_px {
            settings.stages.huber_px = positive("huber-px", h)?;
        }
        if let Some(l) = self.weight_lambda {
            settings.stages.weight_lambda = positive("weight-lambda", l)?;
        }
        if let Some(k) = self.iteration_scale {
            settings.stages.iteration_scale = positive("iteration-scale", k)?;
        }
        if let Some(r) = self.trust_radius {
            settings.stages.initial_trust_radius = positive("trust-radius", r)?;
        }
        settings.stages.photometric = self.photometric;
        settings.stages.stereo = !self.no_stereo;
        settings.shape.fit = !self.no_shape;
        if let Some(d) = self.shape_degree {
            if d > 6 {
                bail!("--shape-degree must be at most 6, not {d}");
            }
            settings.shape.degree = d;
        }
        if let Some(n) = self.appearance_frames {
            if n == 0 {
                bail!("--appearance-frames must be at least 1");
            }
            settings.appearance.frames = n;
        }
        if let Some(s) = self.stereo_landmark_scale {
            settings.stages.stereo_landmark_scale = positive("stereo-landmark-scale", s)?;
        }
        if let Some(s) = self.photometric_sigma {
            settings.stages.photometric_sigma = positive("photometric-sigma", s)?;
        }
        if settings.crop_jitter == 0 {
            bail!("--crop-jitter must be at least 1");
        }
        Ok(settings)
    }

    /// The command-line arguments that give these options back (for a farm task's command).
    /// Paths are made absolute: a farm task does not run in this directory.
    pub fn to_args(&self) -> anyhow::Result<Vec<String>> {
        let mut a: Vec<String> = Vec::new();
        let mut flag = |name: &str, on: bool| {
            if on {
                a.push(format!("--{name}"));
            }
        };
        flag("cold", self.cold);
        flag("no-appearance", self.no_appearance);
        flag("photometric", self.photometric);
        flag("no-stereo", self.no_stereo);
        flag("no-shape", self.no_shape);
        if let Some(c) = &self.cameras {
            a.extend(["--cameras".into(), c.join(",")]);
        }
        let mut value = |name: &str, v: Option<String>| {
            if let Some(v) = v {
                a.extend([format!("--{name}"), v]);
            }
        };
        value(
            "keyframe-interval",
            self.keyframe_interval.map(|v| v.to_string()),
        );
        value("crop-jitter", self.crop_jitter.map(|v| v.to_string()));
        value("huber-px", self.huber_px.map(|v| v.to_string()));
        value("weight-lambda", self.weight_lambda.map(|v| v.to_string()));
        value(
            "iteration-scale",
            self.iteration_scale.map(|v| v.to_string()),
        );
        value("trust-radius", self.trust_radius.map(|v| v.to_string()));
        value(
            "appearance-frames",
            self.appearance_frames.map(|v| v.to_string()),
        );
        value(
            "photometric-sigma",
            self.photometric_sigma.map(|v| v.to_string()),
        );
        value("shape-degree", self.shape_degree.map(|v| v.to_string()));
        value(
            "stereo-landmark-scale",
            self.stereo_landmark_scale.map(|v| v.to_string()),
        );
        if let Some(p) = &self.appearance_track {
            let p = std::path::absolute(p)
                .with_context(|| format!("--appearance-track {}", p.display()))?;
            a.extend(["--appearance-track".into(), p.display().to_string()]);
        }
        if let Some(p) = &self.start_track {
            let p =
                std::path::absolute(p).with_context(|| format!("--start-track {}", p.display()))?;
            a.extend(["--start-track".into(), p.display().to_string()]);
        }
        Ok(a)
    }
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
    let settings = args.options.settings()?;
    let overlays = args.overlays.iter().flat_map(|&(a, b)| a..=b).collect();
    let request = SolveRequest {
        shoot: args.shoot.clone(),
        out: args.out.clone(),
        cameras: args.options.cameras.clone(),
        frames: args.frames,
        overlays,
        merge_only: args.merge,
        prepare_only: args.prepare,
        jobs: args.jobs,
        settings,
        temporal: args.temporal.settings()?,
        progress: std::io::IsTerminal::is_terminal(&std::io::stderr()),
    };
    let fresh = !args.out.exists();
    let outcome = solve(&request);
    if outcome.is_err() && fresh {
        remove_if_nothing_solved(&args.out);
    }
    let outcome = outcome.with_context(|| format!("solving {}", args.shoot.display()))?;
    if args.prepare {
        println!(
            "{}: prepared (settings recorded{}), {} frames finished, {} not yet solved, {:.1} s",
            args.out.display(),
            if request.settings.fit_appearance {
                ", appearance fitted"
            } else {
                ""
            },
            outcome.kept,
            outcome.missing,
            outcome.seconds
        );
        return Ok(());
    }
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

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Wrap {
        #[command(flatten)]
        options: SolveOptions,
    }

    fn parse(args: &[&str]) -> SolveOptions {
        Wrap::try_parse_from(std::iter::once("x").chain(args.iter().copied()))
            .unwrap()
            .options
    }

    #[test]
    fn options_survive_the_round_trip_through_a_task_command() {
        let cases: Vec<Vec<&str>> = vec![
            vec![],
            vec!["--cameras", "cam0,cam1", "--no-appearance", "--cold"],
            vec![
                "--keyframe-interval",
                "6",
                "--crop-jitter",
                "3",
                "--huber-px",
                "2.5",
                "--weight-lambda",
                "10",
                "--iteration-scale",
                "0.5",
                "--trust-radius",
                "2",
                "--photometric",
                "--appearance-frames",
                "2",
                "--photometric-sigma",
                "0.03",
                "--appearance-track",
                "/abs/track.chan",
                "--start-track",
                "/abs/matchmove.json",
                "--stereo-landmark-scale",
                "1",
            ],
        ];
        for case in cases {
            let o = parse(&case);
            let args = o.to_args().unwrap();
            let back = parse(&args.iter().map(String::as_str).collect::<Vec<_>>());
            assert_eq!(back, o, "{case:?} -> {args:?}");
            assert_eq!(back.settings().unwrap(), o.settings().unwrap());
        }
        // A relative path is made absolute for the farm node.
        let o = parse(&["--appearance-track", "track.chan"]);
        let args = o.to_args().unwrap();
        assert!(Path::new(&args[1]).is_absolute(), "{args:?}");
        assert!(parse(&["--huber-px=-1"]).settings().is_err());
    }

    #[derive(Parser)]
    struct WrapTemporal {
        #[command(flatten)]
        temporal: TemporalOptions,
    }

    fn parse_temporal(args: &[&str]) -> TemporalOptions {
        WrapTemporal::try_parse_from(std::iter::once("x").chain(args.iter().copied()))
            .unwrap()
            .temporal
    }

    #[test]
    fn temporal_options_survive_the_round_trip_through_a_task_command() {
        let cases: Vec<Vec<&str>> = vec![
            vec![],
            vec!["--no-infill", "--jacobi", "--reestimate"],
            vec![
                "--infill-sweeps",
                "3",
                "--refine",
                "plate-flow",
                "--refine-half-width",
                "4",
                "--motion-limit",
                "2.5",
                "--refine-sweeps",
                "1",
            ],
        ];
        for case in cases {
            let o = parse_temporal(&case);
            let args = o.to_args();
            let back = parse_temporal(&args.iter().map(String::as_str).collect::<Vec<_>>());
            assert_eq!(back, o, "{case:?} -> {args:?}");
            assert_eq!(back.settings().unwrap(), o.settings().unwrap());
        }
    }

    use std::path::Path;
}
