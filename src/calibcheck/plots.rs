//! The check's plots, through the reports' plotting path (`report::plot`):
//! `residuals.png`, each camera's residual over frames (joint, held-out and corrected medians)
//! with its change point shaded and the pairs' epipolar distances; `vectors_CAM.png`, each
//! camera's mean residual vector per landmark over its image, exaggerated to be seen.

use std::path::Path;

use plotters::prelude::*;

use super::analysis::{CheckInput, CheckResult};
use crate::pipeline::PipelineError;
use crate::pipeline::run::write_atomic;
use crate::report::plot::{self, Band, FONT, Series, bitmap, png_bytes, track_colour};

fn fail(path: &Path) -> impl Fn(String) -> PipelineError + '_ {
    move |message| PipelineError::File {
        path: path.to_path_buf(),
        message,
    }
}

/// Writes `residuals.png` and one `vectors_CAM.png` per camera.
pub fn write_all(
    out: &Path,
    result: &CheckResult,
    input: &CheckInput,
) -> Result<(), PipelineError> {
    let path = out.join("residuals.png");
    let rows = result.cameras.len() + 1;
    let img = bitmap(1200, 260 * rows as u32, |root| {
        let areas = root.split_evenly((rows, 1));
        for (c, (cam, area)) in result.cameras.iter().zip(&areas).enumerate() {
            let pts = |f: &dyn Fn(&super::analysis::CameraFrame) -> f64| {
                cam.per_frame
                    .iter()
                    .map(|p| (p.frame as f64, f(p)))
                    .collect::<Vec<_>>()
            };
            let mut series = vec![Series {
                label: "median (all cameras)".into(),
                colour: track_colour(c),
                points: pts(&|p| p.median_px),
            }];
            if cam.per_frame.iter().any(|p| p.held_out_px.is_finite()) {
                series.push(Series {
                    label: "held out".into(),
                    colour: plot::BASELINE,
                    points: pts(&|p| p.held_out_px),
                });
            }
            if cam
                .per_frame
                .iter()
                .any(|p| p.corrected_median_px.is_some())
            {
                series.push(Series {
                    label: "corrected".into(),
                    colour: RGBColor(44, 160, 44),
                    points: pts(&|p| p.corrected_median_px.unwrap_or(f64::NAN)),
                });
            }
            let bands: Vec<Band> = cam
                .moved_at_frame
                .filter(|_| cam.moved)
                .map(|f| Band {
                    label: "moved",
                    colour: RGBColor(250, 190, 190),
                    frames: vec![f],
                })
                .into_iter()
                .collect();
            let title = format!(
                "{}: reprojection residual{}",
                cam.name,
                if cam.moved { " (moved)" } else { "" }
            );
            plot::panel(area, &title, "px", &series, &bands, true)?;
        }
        let series: Vec<Series> = result
            .pairs
            .iter()
            .enumerate()
            .map(|(i, p)| Series {
                label: format!("{}-{}", p.cameras[0], p.cameras[1]),
                colour: track_colour(i + 3),
                points: result
                    .frames
                    .iter()
                    .zip(&p.epipolar_px)
                    .map(|(f, v)| (*f as f64, *v))
                    .collect(),
            })
            .collect();
        let bands: Vec<Band> = result
            .pairs
            .iter()
            .filter(|p| !p.consistent)
            .filter_map(|p| p.test.frame)
            .map(|f| Band {
                label: "inconsistent from",
                colour: RGBColor(253, 224, 160),
                frames: vec![f],
            })
            .take(1)
            .collect();
        plot::panel(
            &areas[rows - 1],
            "pairs: symmetric epipolar distance",
            "px",
            &series,
            &bands,
            true,
        )
    })
    .map_err(fail(&path))?;
    write_atomic(&path, &png_bytes(&img).map_err(fail(&path))?)?;
    for (c, cam) in result.cameras.iter().enumerate() {
        let path = out.join(format!("vectors_{}.png", cam.name));
        let (w, h) = (
            input.cameras[c].width as f64,
            input.cameras[c].height as f64,
        );
        let mut lengths: Vec<f64> = cam.vectors.iter().map(|v| v.1[0].hypot(v.1[1])).collect();
        lengths.sort_by(f64::total_cmp);
        let typical = lengths
            .get(lengths.len() / 2)
            .copied()
            .unwrap_or(1.0)
            .max(1e-3);
        // The median arrow is 3 % of the image width.
        let gain = 0.03 * w / typical;
        let img = bitmap(900, (900.0 * h / w) as u32 + 60, |root| {
            let mut chart = ChartBuilder::on(root)
                .caption(
                    format!(
                        "{}: mean residual per landmark (target - reprojection) x {gain:.0}; median {typical:.2} px",
                        cam.name
                    ),
                    (FONT, 18),
                )
                .margin(10)
                .x_label_area_size(28)
                .y_label_area_size(44)
                .build_cartesian_2d(0.0..w, h..0.0)?;
            chart.configure_mesh().label_style((FONT, 12)).draw()?;
            let colour = track_colour(c);
            chart.draw_series(cam.vectors.iter().map(|(p, v)| {
                PathElement::new(
                    vec![(p[0], p[1]), (p[0] + gain * v[0], p[1] + gain * v[1])],
                    colour.stroke_width(1),
                )
            }))?;
            chart.draw_series(
                cam.vectors
                    .iter()
                    .map(|(p, _)| Circle::new((p[0], p[1]), 1, BLACK.filled())),
            )?;
            Ok(())
        })
        .map_err(fail(&path))?;
        write_atomic(&path, &png_bytes(&img).map_err(fail(&path))?)?;
    }
    Ok(())
}
