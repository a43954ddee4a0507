//! Appearance offsets (Bao et al. Sec. 3): at a reference track's parameters (the ground truth
//! of a synthetic shoot, or an artist's matchmove), how far the landmark network sees the
//! solver's render from the plate. Where the pose is right, every pixel of that offset is bias
//! the solve turns into pose error; it measures how well the run's appearance (its fitted
//! texture and lighting, or the rig's procedural albedo) stands in for the plate.
//!
//! The render is seen exactly as the solver sees it: composited over the undistorted plate,
//! through the plate observation's own crop, by `LandmarkBlock::evaluate_full`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use facesolve_cameras::{LinearImage, Shoot};
use serde::{Deserialize, Serialize};

use super::overlay::{render_landmarks, render_over_plate};
use super::run::{RunDir, write_atomic};
use super::stages::FrameView;
use super::{
    Context, PipelineError, SolveSettings, appearance_for_run, frame_views, load_context,
    track_frame_params,
};
use crate::energies::{Appearance, EnergyError, observe_plate_linear};
use crate::report::track::Track;
use crate::rig::RigParams;

/// One `facesolve offsets` invocation.
#[derive(Clone, Debug)]
pub struct OffsetsRequest {
    pub shoot: PathBuf,
    /// A run directory (its `settings.json` says which cameras and appearance; its
    /// `appearance.json` holds the fitted appearance).
    pub run: PathBuf,
    /// The parameters to render at (`matchmove.json` or `.chan`).
    pub reference: PathBuf,
    /// Inclusive frame range (the shoot's when `None`).
    pub frames: Option<(i64, i64)>,
    pub progress: bool,
}

/// Offsets of every landmark of one (camera, frame), plate pixels.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct OffsetStats {
    /// Median length of render-minus-plate landmark vectors.
    pub median_px: f64,
    pub p90_px: f64,
    /// Mean vector (x right, y down): a bias the whole face shares.
    pub mean_px: [f64; 2],
}

impl OffsetStats {
    pub fn of(render: &[[f64; 2]], plate: &[[f64; 2]]) -> Option<Self> {
        let d: Vec<[f64; 2]> = render
            .iter()
            .zip(plate)
            .map(|(r, p)| [r[0] - p[0], r[1] - p[1]])
            .filter(|d| d[0].is_finite() && d[1].is_finite())
            .collect();
        if d.is_empty() {
            return None;
        }
        let mut lengths: Vec<f64> = d.iter().map(|v| v[0].hypot(v[1])).collect();
        lengths.sort_by(f64::total_cmp);
        let n = d.len() as f64;
        Some(Self {
            median_px: quantile(&lengths, 0.5),
            p90_px: quantile(&lengths, 0.9),
            mean_px: [
                d.iter().map(|v| v[0]).sum::<f64>() / n,
                d.iter().map(|v| v[1]).sum::<f64>() / n,
            ],
        })
    }
}

/// Linear-interpolated quantile of sorted values.
fn quantile(sorted: &[f64], q: f64) -> f64 {
    let x = q * (sorted.len() - 1) as f64;
    let (i, f) = (x.floor() as usize, x.fract());
    let j = (i + 1).min(sorted.len() - 1);
    sorted[i] * (1.0 - f) + sorted[j] * f
}

/// One camera at one frame.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct FrameOffsets {
    pub camera: String,
    pub frame: i64,
    /// The appearance was fitted on this frame (its offset is not a held-out figure).
    pub fitting_frame: bool,
    /// Plate distance between the outer eye corners (FaceMesh 33 and 263), for scale.
    pub eye_distance_px: f64,
    /// With the run's appearance (fitted when the run fits one).
    pub run: OffsetStats,
    /// With the rig's procedural albedo and fixed light, for comparison (runs that fit an
    /// appearance only).
    pub procedural: Option<OffsetStats>,
    /// With the run's appearance, the whole composited render observed afresh (its own
    /// detection and crop, as `facesolve landmarks` on a render would): the solver's fixed
    /// crop is left out, so the detector's own scatter is in this figure. `None`: no face
    /// detected on the render.
    pub own_detection: Option<OffsetStats>,
}

/// Medians over the held-out (not fitting) frames of one camera.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct CameraSummary {
    pub frames: usize,
    /// Median of the per-frame medians, and their range.
    pub median_px: f64,
    pub median_range_px: [f64; 2],
    pub p90_median_px: f64,
    /// Range of the per-frame mean vectors, x then y.
    pub mean_x_range_px: [f64; 2],
    pub mean_y_range_px: [f64; 2],
    pub procedural_median_px: Option<f64>,
    pub own_detection_median_px: Option<f64>,
}

/// `offsets.json`.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct OffsetsReport {
    pub shoot: PathBuf,
    pub run: PathBuf,
    pub reference: PathBuf,
    /// "fitted" or "procedural".
    pub appearance: String,
    pub fitting_frames: Vec<i64>,
    /// Frames the reference lacks or where a camera saw no face (with the reason).
    pub skipped: Vec<(String, i64, String)>,
    pub cameras: BTreeMap<String, CameraSummary>,
    /// Median over every held-out (camera, frame) of its median offset.
    pub held_out_median_px: Option<f64>,
    pub frames: Vec<FrameOffsets>,
}

/// Landmarks of the whole render at `params`, composited over the plate and observed afresh.
fn observed_render_landmarks(
    ctx: &Context,
    view: &FrameView,
    params: &RigParams,
) -> Result<Option<Vec<[f64; 2]>>, PipelineError> {
    let render = render_over_plate(&ctx.solver, view, params)?;
    let image = LinearImage {
        width: view.plate.width,
        height: view.plate.height,
        channels: 3,
        data: render
            .pixels
            .iter()
            .flat_map(|p| p.map(|v| v as f32))
            .collect(),
    };
    match observe_plate_linear(
        &ctx.observer.detector,
        ctx.solver.network.as_ref(),
        &image,
        &view.camera,
        view.observation.frame,
        &ctx.observer.options,
    ) {
        Ok(o) => Ok(Some(o.targets)),
        Err(EnergyError::NoFace { .. }) => Ok(None),
        Err(e) => Err(e.into()),
    }
}

fn read_settings(run: &Path, shoot: &Path) -> Result<(Vec<String>, SolveSettings), PipelineError> {
    let path = run.join("settings.json");
    let file = |message: String| PipelineError::File {
        path: path.clone(),
        message,
    };
    let text = std::fs::read_to_string(&path).map_err(|e| {
        file(format!(
            "{e}; make the run first (`facesolve solve SHOOT --out RUN`, or with --prepare)"
        ))
    })?;
    let record: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| file(format!("unreadable ({e})")))?;
    let manifest_sha = super::sha256_of(shoot);
    if record["manifest_sha256"].as_str() != Some(manifest_sha.as_str()) {
        return Err(file(format!(
            "this run was made from another manifest than {}",
            shoot.display()
        )));
    }
    let cameras: Vec<String> = serde_json::from_value(record["cameras"].clone())
        .map_err(|e| file(format!("no camera list ({e})")))?;
    let settings: SolveSettings = serde_json::from_value(record["settings"].clone())
        .map_err(|e| file(format!("unreadable settings ({e})")))?;
    Ok((cameras, settings))
}

/// Measures the offsets of a run's appearance at a reference's parameters over a shoot's
/// frames. Fits the run's appearance first when the run fits one and has none yet.
pub fn appearance_offsets(request: &OffsetsRequest) -> Result<OffsetsReport, PipelineError> {
    let (names, settings) = read_settings(&request.run, &request.shoot)?;
    let shoot = Shoot::read(&request.shoot).map_err(|e| PipelineError::Invalid(e.to_string()))?;
    let (first, last) = (
        shoot.manifest.shoot.first_frame,
        shoot.manifest.shoot.last_frame,
    );
    let (a, b) = request.frames.unwrap_or((first, last));
    if a > b || a < first || b > last {
        return Err(PipelineError::File {
            path: request.shoot.clone(),
            message: format!("frames {a}-{b} are outside the shoot's {first}-{last}"),
        });
    }
    let track =
        Track::read(&request.reference).map_err(|e| PipelineError::Invalid(e.to_string()))?;
    let run = RunDir::new(&request.run);
    let ctx = load_context(shoot, &names, &run, &settings)?;
    let appearances = appearance_for_run(&ctx, &run)?;
    let procedural = Arc::new(ctx.base_appearance.clone());
    // Read back after `appearance_for_run`, which fits and stores it when the run has none.
    let fitting_frames = match super::read_appearance_record(&run)? {
        Some(rec) if settings.fit_appearance && rec.frames.is_empty() => vec![rec.frame],
        Some(rec) if settings.fit_appearance => rec.frames,
        _ => Vec::new(),
    };
    let bar = request
        .progress
        .then(|| crate::progress::bar((b - a + 1) as u64, "offsets"));
    let mut frames = Vec::new();
    let mut skipped = Vec::new();
    for frame in a..=b {
        if let Some(bar) = &bar {
            bar.inc(1);
        }
        let Some(reference) = track.frames.get(&frame) else {
            skipped.push(("*".into(), frame, "not in the reference".into()));
            continue;
        };
        let params = track_frame_params(&ctx.solver.rig, &request.reference, reference)?;
        let (views, failures) = frame_views(&ctx, frame, &appearances)?;
        for (camera, reason) in failures {
            skipped.push((camera, frame, reason));
        }
        for view in &views {
            let targets = &view.observation.targets;
            let stats = |appearance: Arc<Appearance>| -> Result<_, PipelineError> {
                let landmarks = render_landmarks(&ctx.solver, view, appearance, &params)?;
                OffsetStats::of(&landmarks, targets).ok_or_else(|| {
                    PipelineError::Invalid(format!(
                        "camera '{}' frame {frame}: no finite landmark on the render",
                        view.camera
                    ))
                })
            };
            let run_stats = stats(view.appearance.clone())?;
            let procedural_stats = if settings.fit_appearance {
                Some(stats(procedural.clone())?)
            } else {
                None
            };
            let own = observed_render_landmarks(&ctx, view, &params)?
                .and_then(|l| OffsetStats::of(&l, targets));
            let eye = |i: usize| targets.get(i).copied().unwrap_or([f64::NAN; 2]);
            let (l, r) = (eye(33), eye(263));
            frames.push(FrameOffsets {
                camera: view.camera.clone(),
                frame,
                fitting_frame: fitting_frames.contains(&frame),
                eye_distance_px: (l[0] - r[0]).hypot(l[1] - r[1]),
                run: run_stats,
                procedural: procedural_stats,
                own_detection: own,
            });
        }
    }
    if let Some(bar) = &bar {
        bar.finish_and_clear();
    }
    let cameras = names
        .iter()
        .filter_map(|name| {
            let held: Vec<&FrameOffsets> = frames
                .iter()
                .filter(|f| &f.camera == name && !f.fitting_frame)
                .collect();
            summarise(&held).map(|s| (name.clone(), s))
        })
        .collect();
    let mut held_out: Vec<f64> = frames
        .iter()
        .filter(|f| !f.fitting_frame)
        .map(|f| f.run.median_px)
        .collect();
    held_out.sort_by(f64::total_cmp);
    Ok(OffsetsReport {
        shoot: request.shoot.clone(),
        run: request.run.clone(),
        reference: request.reference.clone(),
        appearance: if settings.fit_appearance {
            "fitted"
        } else {
            "procedural"
        }
        .into(),
        fitting_frames,
        skipped,
        cameras,
        held_out_median_px: (!held_out.is_empty()).then(|| quantile(&held_out, 0.5)),
        frames,
    })
}

fn summarise(frames: &[&FrameOffsets]) -> Option<CameraSummary> {
    if frames.is_empty() {
        return None;
    }
    let sorted = |f: &dyn Fn(&FrameOffsets) -> f64| {
        let mut v: Vec<f64> = frames.iter().map(|x| f(x)).collect();
        v.sort_by(f64::total_cmp);
        v
    };
    let medians = sorted(&|f| f.run.median_px);
    let p90 = sorted(&|f| f.run.p90_px);
    let mx = sorted(&|f| f.run.mean_px[0]);
    let my = sorted(&|f| f.run.mean_px[1]);
    let procedural: Vec<f64> = {
        let mut v: Vec<f64> = frames
            .iter()
            .filter_map(|f| f.procedural.map(|p| p.median_px))
            .collect();
        v.sort_by(f64::total_cmp);
        v
    };
    let own: Vec<f64> = {
        let mut v: Vec<f64> = frames
            .iter()
            .filter_map(|f| f.own_detection.map(|p| p.median_px))
            .collect();
        v.sort_by(f64::total_cmp);
        v
    };
    let range = |v: &[f64]| [v[0], v[v.len() - 1]];
    Some(CameraSummary {
        frames: frames.len(),
        median_px: quantile(&medians, 0.5),
        median_range_px: range(&medians),
        p90_median_px: quantile(&p90, 0.5),
        mean_x_range_px: range(&mx),
        mean_y_range_px: range(&my),
        procedural_median_px: (!procedural.is_empty()).then(|| quantile(&procedural, 0.5)),
        own_detection_median_px: (!own.is_empty()).then(|| quantile(&own, 0.5)),
    })
}

/// `offsets.md`: the summary and one row per (camera, frame).
pub fn offsets_markdown(r: &OffsetsReport) -> String {
    let mut s = format!(
        "# Appearance offsets\n\nRun `{}` ({} appearance), rendered at `{}`; plate pixels, \
         render minus plate, every landmark. Fitting frames: {:?} (not held out).\n\n\
         ![median offset per frame](offsets.png)\n\n",
        r.run.display(),
        r.appearance,
        r.reference.display(),
        r.fitting_frames
    );
    s += "| camera | held-out frames | median (range) | p90 | mean x range | mean y range | procedural median | own detection median |\n|---|---|---|---|---|---|---|---|\n";
    for (name, c) in &r.cameras {
        s += &format!(
            "| {name} | {} | {:.2} ({:.2}-{:.2}) | {:.2} | {:+.2}..{:+.2} | {:+.2}..{:+.2} | {} | {} |\n",
            c.frames,
            c.median_px,
            c.median_range_px[0],
            c.median_range_px[1],
            c.p90_median_px,
            c.mean_x_range_px[0],
            c.mean_x_range_px[1],
            c.mean_y_range_px[0],
            c.mean_y_range_px[1],
            c.procedural_median_px
                .map_or("-".into(), |v| format!("{v:.2}")),
            c.own_detection_median_px
                .map_or("-".into(), |v| format!("{v:.2}")),
        );
    }
    s += "\n| camera | frame | fitting | eye distance | median | p90 | mean | procedural median | own detection median |\n|---|---|---|---|---|---|---|---|---|\n";
    for f in &r.frames {
        s += &format!(
            "| {} | {} | {} | {:.1} | {:.2} | {:.2} | ({:+.2}, {:+.2}) | {} | {} |\n",
            f.camera,
            f.frame,
            if f.fitting_frame { "yes" } else { "" },
            f.eye_distance_px,
            f.run.median_px,
            f.run.p90_px,
            f.run.mean_px[0],
            f.run.mean_px[1],
            f.procedural
                .map_or("-".into(), |p| format!("{:.2}", p.median_px)),
            f.own_detection
                .map_or("-".into(), |p| format!("{:.2}", p.median_px)),
        );
    }
    if !r.skipped.is_empty() {
        s += "\nSkipped:\n";
        for (camera, frame, reason) in &r.skipped {
            s += &format!("- camera {camera} frame {frame}: {reason}\n");
        }
    }
    s
}

/// `offsets.png`: per camera, each frame's median offset with the run's appearance, the
/// procedural albedo and the render observed afresh; the fitting frames shaded.
pub fn offsets_plot(r: &OffsetsReport) -> Result<Vec<u8>, String> {
    use crate::report::plot::{
        Band, PanelSpec, Series, bitmap, panel_grid, png_bytes, track_colour,
    };
    let cameras: Vec<&String> = r.cameras.keys().collect();
    let (first, last) = (
        r.frames.iter().map(|f| f.frame).min().unwrap_or(0),
        r.frames.iter().map(|f| f.frame).max().unwrap_or(0),
    );
    // Every frame of the range, NaN where the camera saw no face: the line breaks there.
    let curve = |camera: &str, pick: &dyn Fn(&FrameOffsets) -> Option<f64>| -> Vec<(f64, f64)> {
        (first..=last)
            .map(|frame| {
                let v = r
                    .frames
                    .iter()
                    .find(|f| f.camera == camera && f.frame == frame)
                    .and_then(pick);
                (frame as f64, v.unwrap_or(f64::NAN))
            })
            .collect()
    };
    let panels: Vec<PanelSpec> = cameras
        .iter()
        .map(|camera| {
            let mut series = vec![Series {
                label: format!("{} appearance", r.appearance),
                colour: track_colour(0),
                points: curve(camera, &|f| Some(f.run.median_px)),
            }];
            if r.frames.iter().any(|f| f.procedural.is_some()) {
                series.push(Series {
                    label: "procedural albedo".into(),
                    colour: track_colour(1),
                    points: curve(camera, &|f| f.procedural.map(|p| p.median_px)),
                });
            }
            series.push(Series {
                label: "render observed afresh".into(),
                colour: track_colour(2),
                points: curve(camera, &|f| f.own_detection.map(|p| p.median_px)),
            });
            PanelSpec {
                include_zero: true,
                title: format!("{camera}: median landmark offset at the reference pose"),
                unit: "px".into(),
                series,
            }
        })
        .collect();
    let bands = [Band {
        label: "fitting frame",
        colour: plotters::style::RGBColor(253, 224, 160),
        frames: r.fitting_frames.clone(),
    }];
    let bands: Vec<Band> = bands.into_iter().filter(|b| !b.frames.is_empty()).collect();
    let rows = panels.len().max(1) as u32;
    let img = bitmap(900, 280 * rows, |root| panel_grid(root, 1, &panels, &bands))?;
    png_bytes(&img)
}

/// Writes `offsets.json`, `offsets.md` and `offsets.png` into `dir`.
pub fn write_offsets(dir: &Path, r: &OffsetsReport) -> Result<(), PipelineError> {
    std::fs::create_dir_all(dir).map_err(|e| PipelineError::File {
        path: dir.to_path_buf(),
        message: e.to_string(),
    })?;
    let json = serde_json::to_string_pretty(r).expect("offsets serialise") + "\n";
    write_atomic(&dir.join("offsets.json"), json.as_bytes())?;
    write_atomic(&dir.join("offsets.md"), offsets_markdown(r).as_bytes())?;
    let png = offsets_plot(r).map_err(|e| PipelineError::File {
        path: dir.join("offsets.png"),
        message: e,
    })?;
    write_atomic(&dir.join("offsets.png"), &png)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stats_of_a_known_offset_field() {
        // Nine landmarks moved by (3, 4) (length 5) and one by (30, 40): the median and the
        // mean see them differently.
        let plate: Vec<[f64; 2]> = (0..10).map(|i| [i as f64, 2.0 * i as f64]).collect();
        let mut render: Vec<[f64; 2]> = plate.iter().map(|p| [p[0] + 3.0, p[1] + 4.0]).collect();
        render[9] = [plate[9][0] + 30.0, plate[9][1] + 40.0];
        let s = OffsetStats::of(&render, &plate).unwrap();
        assert_eq!(s.median_px, 5.0);
        assert!(
            (s.p90_px - (5.0 + 0.1 * 45.0)).abs() < 1e-12,
            "{}",
            s.p90_px
        );
        assert!((s.mean_px[0] - 5.7).abs() < 1e-12 && (s.mean_px[1] - 7.6).abs() < 1e-12);
    }

    #[test]
    fn stats_skip_non_finite_landmarks_and_refuse_none() {
        let plate = [[0.0, 0.0], [1.0, 1.0]];
        let render = [[f64::NAN, 0.0], [2.0, 1.0]];
        assert_eq!(OffsetStats::of(&render, &plate).unwrap().median_px, 1.0);
        assert!(OffsetStats::of(&[[f64::NAN, 0.0]], &[[0.0, 0.0]]).is_none());
    }
}
