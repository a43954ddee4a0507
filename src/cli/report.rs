//! `facesolve report`: errors of a solved track against a reference matchmove (docs/report.md).

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use clap::Args;
use facesolve::cameras::shoot::ShootManifest;
use facesolve::report::html::{input_dir, input_file, write_atomic};
use facesolve::report::output::{Baseline, Report, Role, TrackEntry, json_text, markdown, verdict};
use facesolve::report::page::{AccuracyPage, PageTrack, accuracy_page};
use facesolve::report::plot::{self, Compared, write_curve_plot, write_error_plot};
use facesolve::report::run::{CameraOverlays, FrameRecords, find_overlays, read_frame_records};
use facesolve::report::{Alignment, CompareOptions, Comparison, RotationOrder, Track, compare};
use facesolve::rig::Rig;
use nalgebra::Vector3;

#[derive(Args)]
pub struct ReportArgs {
    /// Reference track, a Nuke .chan or a matchmove .json [default with --shoot: the manifest's
    /// matchmove truth_json, else truth_chan].
    #[arg(long)]
    reference: Option<PathBuf>,
    /// A solved track, .chan or .json, as PATH or LABEL=PATH (e.g. stereo=run1/solved.json);
    /// repeatable: every track is compared with the same reference and shown side by side. The
    /// first is report.json's top level [default with --shoot: the manifest's artist_chan,
    /// until the solver writes its own].
    #[arg(long, value_name = "[LABEL=]PATH")]
    solved: Vec<String>,
    /// A further track compared with the same reference (e.g. the artist's matchmove), drawn in
    /// grey, as PATH or LABEL=PATH [default with --shoot and an explicit --solved: the
    /// manifest's artist_chan, unless it is one of the --solved tracks].
    #[arg(long, value_name = "[LABEL=]PATH")]
    baseline: Option<String>,
    /// A shoot.toml: defaults for the tracks (its [matchmove] section) and the rig.
    #[arg(long)]
    shoot: Option<PathBuf>,
    /// Output directory (report.json, report.md, report.html, errors.png, curves.png).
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
    /// The verdict's tolerance on each track's p95 rotation error over all frames, degrees.
    #[arg(long, default_value_t = 1.0)]
    tolerance_deg: f64,
    /// The verdict's tolerance on each track's p95 translation error over all frames, mm.
    #[arg(long, default_value_t = 3.0)]
    tolerance_mm: f64,
    /// Skip the PNG plots (report.html keeps its own).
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

/// `LABEL=PATH` or `PATH`. A string is a path when no label can be split off: no `=`, an empty
/// or path-like label, or the whole string names an existing file.
fn split_label(s: &str) -> (Option<String>, PathBuf) {
    if let Some((label, path)) = s.split_once('=')
        && !label.is_empty()
        && !path.is_empty()
        && !label.contains(['/', '\\'])
        && !Path::new(s).exists()
    {
        return (Some(label.to_string()), PathBuf::from(path));
    }
    (None, PathBuf::from(s))
}

fn stem_label(p: &Path) -> String {
    p.file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| p.display().to_string())
}

/// One track to compare: its label, file and role.
struct TrackSpec {
    label: String,
    path: PathBuf,
    role: Role,
}

fn same_file(a: &Path, b: &Path) -> bool {
    match (a.canonicalize(), b.canonicalize()) {
        (Ok(x), Ok(y)) => x == y,
        _ => a == b,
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
    let text = facesolve::calib::read_text(path)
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

/// The run directory of a track (where the solve pipeline writes `frames/` and `overlays/`):
/// the track's directory, when it has either.
fn run_dir(track: &Path) -> Option<PathBuf> {
    let dir = track.parent()?;
    let dir = if dir.as_os_str().is_empty() {
        Path::new(".")
    } else {
        dir
    };
    (dir.join("frames").is_dir() || dir.join("overlays").is_dir()).then(|| dir.to_path_buf())
}

/// The rig file(s) a spec names, for the inputs table ("demo" is built in).
fn rig_files(spec: &str) -> Vec<PathBuf> {
    let p = Path::new(spec);
    if p.is_file() {
        vec![p.to_path_buf()]
    } else if p.join("rig.toml").is_file() {
        vec![p.join("rig.toml")]
    } else {
        Vec::new()
    }
}

pub fn run(a: ReportArgs) -> anyhow::Result<()> {
    let defaults = a.shoot.as_deref().map(shoot_defaults).transpose()?;
    let from_shoot = |pick: fn(&ShootDefaults) -> Option<PathBuf>| defaults.as_ref().and_then(pick);
    let Some(reference_path) = a
        .reference
        .clone()
        .or_else(|| from_shoot(|d| d.reference.clone()))
    else {
        match &a.shoot {
            Some(shoot) => bail!(
                "no reference track: {} has no [matchmove] truth_json or truth_chan; give \
                 --reference",
                shoot.display()
            ),
            None => bail!(
                "no reference track: give --reference, or --shoot with a [matchmove] truth track"
            ),
        }
    };
    let mut specs: Vec<TrackSpec> = a
        .solved
        .iter()
        .map(|s| {
            let (label, path) = split_label(s);
            TrackSpec {
                label: label.unwrap_or_else(|| stem_label(&path)),
                path,
                role: Role::Solved,
            }
        })
        .collect();
    let explicit = !specs.is_empty();
    if !explicit {
        let Some(path) = from_shoot(|d| d.solved.clone()) else {
            bail!("no solved track: give --solved, or --shoot with a [matchmove] artist_chan");
        };
        specs.push(TrackSpec {
            label: "artist".into(),
            path,
            role: Role::Solved,
        });
    }
    if let Some(b) = &a.baseline {
        let (label, path) = split_label(b);
        specs.push(TrackSpec {
            label: label.unwrap_or_else(|| "baseline".into()),
            path,
            role: Role::Baseline,
        });
    } else if explicit
        && let Some(artist) = from_shoot(|d| d.solved.clone())
        && !specs.iter().any(|s| same_file(&s.path, &artist))
    {
        // The artist's matchmove is the default solved track until the solver writes one; once
        // a solved track is given, it becomes the baseline to beat.
        specs.push(TrackSpec {
            label: "artist".into(),
            path: artist,
            role: Role::Baseline,
        });
    }
    for (i, s) in specs.iter().enumerate() {
        if let Some(o) = specs[..i].iter().find(|o| o.label == s.label) {
            bail!(
                "two tracks are labelled '{}' ({} and {}): give them as LABEL=PATH",
                s.label,
                o.path.display(),
                s.path.display()
            );
        }
    }
    let read = |p: &Path| Track::read_with(p, a.chan_rotation_order.into());
    let reference = read(&reference_path)?;
    let tracks: Vec<Track> = specs
        .iter()
        .map(|s| read(&s.path))
        .collect::<Result<_, _>>()?;

    let rig_spec = a
        .rig
        .clone()
        .or_else(|| defaults.as_ref().map(|d| d.rig.clone()));
    let (points, points_note) = if !a.points.is_empty() {
        (
            a.points.clone(),
            Some(format!("{} given point(s)", a.points.len())),
        )
    } else if let Some(spec) = &rig_spec {
        let rig = Rig::load(spec).with_context(|| format!("loading rig '{spec}'"))?;
        let note = format!("rig {spec}: {} neutral vertices", rig.num_vertices());
        (rig.neutral().to_vec(), Some(note))
    } else {
        (Vec::new(), None)
    };

    let options = CompareOptions {
        alignment: a.align.into(),
        points,
    };
    let comparisons: Vec<Comparison> = tracks
        .iter()
        .map(|t| compare(&reference, t, &options))
        .collect::<Result<_, _>>()?;
    for (s, c) in specs.iter().zip(&comparisons) {
        tracing::info!(
            track = s.label,
            frames = c.frames.len(),
            only_in_reference = c.only_in_reference.len(),
            only_in_solved = c.only_in_solved.len(),
            "compared"
        );
    }
    // A run directory belongs to the first track read from it (`facesolve solve` writes
    // solved.json and baseline_pnp.json side by side; its records and overlays are the solve's).
    let mut seen: Vec<PathBuf> = Vec::new();
    let runs: Vec<Option<PathBuf>> = specs
        .iter()
        .map(|s| {
            let dir = run_dir(&s.path)?;
            let key = dir.canonicalize().unwrap_or_else(|_| dir.clone());
            if seen.contains(&key) {
                return None;
            }
            seen.push(key);
            Some(dir)
        })
        .collect();
    let records: Vec<Option<FrameRecords>> = runs
        .iter()
        .map(|r| {
            r.as_deref()
                .map(read_frame_records)
                .transpose()
                .map(Option::flatten)
        })
        .collect::<Result<_, _>>()?;
    let overlays: Vec<Vec<CameraOverlays>> = runs
        .iter()
        .map(|r| r.as_deref().map_or(Ok(Vec::new()), find_overlays))
        .collect::<Result<_, _>>()?;

    let mut inputs = vec![input_file("reference", &reference_path)?];
    for s in &specs {
        inputs.push(input_file(&format!("track {}", s.label), &s.path)?);
    }
    if let Some(shoot) = &a.shoot {
        inputs.push(input_file("shoot manifest", shoot)?);
    }
    if let Some(spec) = &rig_spec {
        for f in rig_files(spec) {
            inputs.push(input_file("rig", &f)?);
        }
    }
    for ((s, r), o) in specs.iter().zip(&records).zip(&overlays) {
        if let Some(r) = r {
            inputs.push(input_dir(
                &format!("track {} frame records", s.label),
                &r.dir,
                &r.files,
            )?);
        }
        for cam in o {
            let files: Vec<PathBuf> = cam.frames.iter().map(|f| f.1.clone()).collect();
            if let Some(dir) = files.first().and_then(|f| f.parent()) {
                inputs.push(input_dir(
                    &format!("track {} overlays {}", s.label, cam.camera),
                    dir,
                    &files,
                )?);
            }
        }
    }

    let labelled: Vec<(&str, &Comparison)> = specs
        .iter()
        .zip(&comparisons)
        .map(|(s, c)| (s.label.as_str(), c))
        .collect();
    let verdict = verdict(&labelled, a.tolerance_deg, a.tolerance_mm);
    let no_records = FrameRecords::default();
    let report = Report {
        reference: reference_path.display().to_string(),
        solved: specs[0].path.display().to_string(),
        points: points_note,
        comparison: &comparisons[0],
        baseline: specs
            .iter()
            .zip(&comparisons)
            .find(|(s, _)| s.role == Role::Baseline)
            .map(|(s, c)| Baseline {
                source: s.path.display().to_string(),
                comparison: c,
            }),
        tracks: specs
            .iter()
            .zip(&comparisons)
            .zip(&records)
            .map(|((s, c), r)| {
                let r = r.as_ref().unwrap_or(&no_records);
                TrackEntry {
                    label: s.label.clone(),
                    role: s.role,
                    source: s.path.display().to_string(),
                    failed: r.failed.clone(),
                    infilled: r.infilled.clone(),
                    comparison: c,
                }
            })
            .collect(),
        inputs,
        verdict,
    };
    let page_tracks: Vec<PageTrack> = specs
        .iter()
        .enumerate()
        .map(|(i, s)| PageTrack {
            label: &s.label,
            role: s.role,
            source: &s.path,
            colour: if s.role == Role::Baseline {
                plot::BASELINE
            } else {
                plot::track_colour(i)
            },
            comparison: &comparisons[i],
            records: records[i].as_ref(),
            overlays: &overlays[i],
        })
        .collect();
    // Everything is computed before anything is written; each file is written to a temporary
    // name and renamed, so bad input leaves no half-written page.
    let json_path = a.out.join("report.json");
    let json = json_text(&json_path, &report)?;
    let markdown = markdown(&report);
    let page = accuracy_page(&AccuracyPage {
        reference: &reference,
        tracks: &page_tracks,
        report: &report,
    })?;
    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("{}: cannot create the output directory", a.out.display()))?;
    write_atomic(&json_path, json.as_bytes())?;
    write_atomic(&a.out.join("report.md"), markdown.as_bytes())?;
    let html_path = a.out.join("report.html");
    write_atomic(&html_path, page.as_bytes())?;
    if !a.no_plots {
        let compared: Vec<Compared> = page_tracks
            .iter()
            .map(|t| Compared {
                label: t.label,
                colour: t.colour,
                comparison: t.comparison,
            })
            .collect();
        write_error_plot(&a.out.join("errors.png"), &compared)?;
        write_curve_plot(&a.out.join("curves.png"), &reference, &compared)?;
    }
    print!("{markdown}");
    println!(
        "\nwrote {} ({:.2} MB)",
        html_path.display(),
        page.len() as f64 / 1e6
    );
    Ok(())
}
