//! `facesolve report`: errors of a solved track against a reference matchmove (docs/report.md).

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use clap::Args;
use facesolve::cameras::shoot::ShootManifest;
use facesolve::report::output::{Baseline, Report, write_json, write_markdown};
use facesolve::report::plot::{write_curve_plot, write_error_plot};
use facesolve::report::{Alignment, CompareOptions, RotationOrder, Track, compare};
use facesolve::rig::Rig;
use nalgebra::Vector3;

#[derive(Args)]
pub struct ReportArgs {
    /// Reference track, a Nuke .chan or a matchmove .json [default with --shoot: the manifest's
    /// matchmove truth_json, else truth_chan].
    #[arg(long)]
    reference: Option<PathBuf>,
    /// Solved track, .chan or .json [default with --shoot: the manifest's artist_chan, until the
    /// solver writes its own].
    #[arg(long)]
    solved: Option<PathBuf>,
    /// A second track compared with the same reference (e.g. the artist's matchmove), drawn in
    /// grey [default with --shoot and an explicit --solved: the manifest's artist_chan].
    #[arg(long)]
    baseline: Option<PathBuf>,
    /// A shoot.toml: defaults for the tracks (its [matchmove] section) and the rig.
    #[arg(long)]
    shoot: Option<PathBuf>,
    /// Output directory (report.json, report.md, errors.png, curves.png).
    #[arg(long)]
    out: PathBuf,
    /// How the solved track is lined up with the reference first.
    #[arg(long, value_enum, default_value_t = AlignArg::None)]
    align: AlignArg,
    /// Face-point error over this rig's neutral vertices ('demo', a rig directory, a .glb)
    /// [default with --shoot: the manifest's rig].
    #[arg(long)]
    rig: Option<String>,
    /// A face point in head (rig) coordinates, metres, as `x,y,z`; repeatable. Used instead of
    /// the rig's vertices.
    #[arg(long = "point", value_parser = parse_point)]
    points: Vec<Vector3<f64>>,
    /// Rotation order of the .chan inputs (Nuke's knob; first letter applied first). facesolve
    /// and facesolve synth write xyz; Nuke's cameras and axes default to zxy.
    #[arg(long, value_enum, default_value_t = OrderArg::Xyz)]
    chan_rotation_order: OrderArg,
    /// Skip the plots.
    #[arg(long)]
    no_plots: bool,
}

/// `--align`: the command line's names for `report::Alignment`.
#[derive(Clone, Copy, clap::ValueEnum)]
enum AlignArg {
    /// Compare the poses as they are: both must share the reference camera frame and the head
    /// origin.
    None,
    /// Premultiply every solved pose by the one reference-frame transform `A = F_0 S_0^-1` that
    /// makes the first common frame agree: removes a constant offset of the whole scene (e.g. a
    /// different world/camera origin); errors then show drift from the first frame.
    FirstFrame,
    /// Postmultiply every solved pose by the one head-frame transform `B = S_0^-1 F_0`: removes
    /// a constant offset between the two heads' origins (a rig authored with its pivot elsewhere
    /// than the matchmove's head locator).
    FirstFrameHead,
}

impl From<AlignArg> for Alignment {
    fn from(a: AlignArg) -> Self {
        match a {
            AlignArg::None => Alignment::None,
            AlignArg::FirstFrame => Alignment::FirstFrame,
            AlignArg::FirstFrameHead => Alignment::FirstFrameHead,
        }
    }
}

/// `--chan-rotation-order`: the command line's names for `report::RotationOrder`.
#[derive(Clone, Copy, clap::ValueEnum)]
enum OrderArg {
    Xyz,
    Xzy,
    Yxz,
    Yzx,
    Zxy,
    Zyx,
}

impl From<OrderArg> for RotationOrder {
    fn from(o: OrderArg) -> Self {
        match o {
            OrderArg::Xyz => RotationOrder::Xyz,
            OrderArg::Xzy => RotationOrder::Xzy,
            OrderArg::Yxz => RotationOrder::Yxz,
            OrderArg::Yzx => RotationOrder::Yzx,
            OrderArg::Zxy => RotationOrder::Zxy,
            OrderArg::Zyx => RotationOrder::Zyx,
        }
    }
}

fn parse_point(s: &str) -> Result<Vector3<f64>, String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|x| x.trim().parse::<f64>().map_err(|e| format!("'{x}': {e}")))
        .collect::<Result<_, _>>()?;
    match v[..] {
        [x, y, z] if v.iter().all(|c| c.is_finite()) => Ok(Vector3::new(x, y, z)),
        _ => Err(format!(
            "'{s}': expected three finite numbers x,y,z (metres)"
        )),
    }
}

struct ShootDefaults {
    reference: Option<PathBuf>,
    solved: Option<PathBuf>,
    rig: String,
}

fn shoot_defaults(path: &Path) -> anyhow::Result<ShootDefaults> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("{}: cannot read", path.display()))?;
    let m = ShootManifest::parse(&text, path)?;
    let root = path.parent().unwrap_or(Path::new("."));
    let at = |p: &Option<PathBuf>| p.as_ref().map(|p| root.join(p));
    Ok(ShootDefaults {
        reference: at(&m.matchmove.truth_json).or_else(|| at(&m.matchmove.truth_chan)),
        solved: at(&m.matchmove.artist_chan),
        rig: m.rig.spec,
    })
}

pub fn run(a: ReportArgs) -> anyhow::Result<()> {
    let defaults = a.shoot.as_deref().map(shoot_defaults).transpose()?;
    let from_shoot = |pick: fn(&ShootDefaults) -> Option<PathBuf>| defaults.as_ref().and_then(pick);
    let Some(reference_path) = a
        .reference
        .clone()
        .or_else(|| from_shoot(|d| d.reference.clone()))
    else {
        bail!("no reference track: give --reference, or --shoot with a [matchmove] truth track");
    };
    let Some(solved_path) = a
        .solved
        .clone()
        .or_else(|| from_shoot(|d| d.solved.clone()))
    else {
        bail!("no solved track: give --solved, or --shoot with a [matchmove] artist_chan");
    };
    // The artist's matchmove is the default solved track until the solver writes one; once a
    // solved track is given, it becomes the baseline to beat.
    let baseline_path = a.baseline.clone().or_else(|| {
        a.solved
            .as_ref()
            .and_then(|_| from_shoot(|d| d.solved.clone()))
            .filter(|p| *p != solved_path)
    });
    let read = |p: &Path| Track::read_with(p, a.chan_rotation_order.into());
    let reference = read(&reference_path)?;
    let solved = read(&solved_path)?;
    let baseline = baseline_path.as_deref().map(read).transpose()?;

    let rig_spec = a
        .rig
        .clone()
        .or_else(|| defaults.as_ref().map(|d| d.rig.clone()));
    let (points, points_note) = if !a.points.is_empty() {
        (
            a.points.clone(),
            Some(format!("{} given point(s)", a.points.len())),
        )
    } else if let Some(spec) = rig_spec {
        let rig = Rig::load(&spec).with_context(|| format!("loading rig '{spec}'"))?;
        let note = format!("rig {spec}: {} neutral vertices", rig.num_vertices());
        (rig.neutral().to_vec(), Some(note))
    } else {
        (Vec::new(), None)
    };

    let options = CompareOptions {
        alignment: a.align.into(),
        points,
    };
    let comparison = compare(&reference, &solved, &options)?;
    let baseline_comparison = baseline
        .as_ref()
        .map(|b| compare(&reference, b, &options))
        .transpose()?;
    tracing::info!(
        frames = comparison.frames.len(),
        only_in_reference = comparison.only_in_reference.len(),
        only_in_solved = comparison.only_in_solved.len(),
        "compared"
    );
    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("{}: cannot create the output directory", a.out.display()))?;
    let report = Report {
        reference: reference_path.display().to_string(),
        solved: solved_path.display().to_string(),
        points: points_note,
        comparison: &comparison,
        baseline: baseline_path
            .as_ref()
            .zip(baseline_comparison.as_ref())
            .map(|(p, c)| Baseline {
                source: p.display().to_string(),
                comparison: c,
            }),
    };
    write_json(&a.out.join("report.json"), &report)?;
    write_markdown(&a.out.join("report.md"), &report)?;
    if !a.no_plots {
        let b = baseline_comparison.as_ref();
        write_error_plot(&a.out.join("errors.png"), &comparison, b)?;
        write_curve_plot(&a.out.join("curves.png"), &comparison, &reference, b)?;
    }
    print!("{}", facesolve::report::output::markdown(&report));
    Ok(())
}
