//! Heat maps of a scalar over a camera's imager (distortion magnitude, projection difference),
//! drawn by the report's one plotting path (`plot`): plotters lays out the pixel axes, the
//! title and a labelled viridis colour bar on either backend; the raster itself is an RGB image
//! placed in the plot area (copied into the bitmap for a PNG, a `data:` PNG `<image>` in SVG).

use std::path::Path;

use facesolve_cameras::validate::{ImagerGrid, viridis};
use plotters::coord::Shift;
use plotters::prelude::*;

use super::ReportError;
use super::html::base64;
use super::plot::{self, Drawn, FONT};

/// Colour of grid points where the quantity is undefined (NaN).
const UNDEFINED: [u8; 3] = [60, 60, 60];
/// Canvas around the image: margins, axis label areas, caption and the colour bar's column.
const MARGIN: u32 = 8;
const Y_LABELS: u32 = 56;
const X_LABELS: u32 = 36;
const CAPTION: u32 = 30;
const BAR_COLUMN: u32 = 96;

/// The top of the colour scale: `vmax` if given, else the grid's maximum; 1 if that is not a
/// positive number (an all-zero or all-NaN grid).
pub fn scale_top(grid: &ImagerGrid, vmax: Option<f64>) -> f64 {
    let v = vmax.unwrap_or_else(|| grid.max());
    if v.is_finite() && v > 0.0 { v } else { 1.0 }
}

/// The grid as colours at `width` x `height`, sampling bilinearly at each output pixel's
/// centre mapped onto the imager.
pub fn raster(grid: &ImagerGrid, vmax: f64, width: u32, height: u32) -> image::RgbImage {
    let (w, h) = (grid.imager_size.0 as f64, grid.imager_size.1 as f64);
    image::RgbImage::from_fn(width, height, |x, y| {
        let px = (x as f64 + 0.5) * w / width as f64 - 0.5;
        let py = (y as f64 + 0.5) * h / height as f64 - 0.5;
        let v = grid.at_pixel(px.clamp(0.0, w - 1.0), py.clamp(0.0, h - 1.0));
        image::Rgb(if v.is_finite() {
            viridis(v / vmax)
        } else {
            UNDEFINED
        })
    })
}

fn tick_label(v: f64, vmax: f64) -> String {
    if vmax >= 100.0 {
        format!("{v:.0}")
    } else if vmax >= 10.0 {
        format!("{v:.1}")
    } else if vmax >= 0.1 {
        format!("{v:.2}")
    } else if vmax >= 0.01 {
        format!("{v:.3}")
    } else {
        format!("{v:.1e}")
    }
}

/// An image area in canvas pixels: `(x, y, width, height)`.
type Area = (i32, i32, u32, u32);

/// A first guess of the canvas that gives an image area of `img` pixels.
fn canvas(img: (u32, u32)) -> (u32, u32) {
    (
        img.0 + Y_LABELS + 2 * MARGIN + BAR_COLUMN,
        img.1 + X_LABELS + CAPTION + 2 * MARGIN,
    )
}

/// The canvas that turns the image area `got` of canvas `guess` into `want`.
fn fit(guess: (u32, u32), want: (u32, u32), got: Area) -> (u32, u32) {
    (
        (guess.0 as i64 + want.0 as i64 - got.2 as i64).max(1) as u32,
        (guess.1 as i64 + want.1 as i64 - got.3 as i64).max(1) as u32,
    )
}

/// Axes, title and colour bar; returns the image area in canvas pixels `(x, y, w, h)`.
fn frame<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    imager: (u32, u32),
    vmax: f64,
    title: &str,
    unit: &str,
) -> Result<Area, Box<dyn std::error::Error>>
where
    DB::ErrorType: 'static,
{
    let (cw, _) = root.dim_in_pixel();
    let (left, right) = root.split_horizontally(cw - BAR_COLUMN);
    let (w, h) = (imager.0 as f64, imager.1 as f64);
    // Rows grow downwards in an image: the chart's y is minus the row, so the axis' round key
    // points are round rows and the labels read from the top.
    let mut chart = ChartBuilder::on(&left)
        .margin(MARGIN)
        .caption(title, (FONT, 18))
        .x_label_area_size(X_LABELS)
        .y_label_area_size(Y_LABELS)
        .build_cartesian_2d(-0.5..w - 0.5, -(h - 0.5)..0.5)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .x_desc("x (px)")
        .y_desc("y (px)")
        .x_label_formatter(&|x| format!("{x:.0}"))
        // + 0.0 turns -0 into 0.
        .y_label_formatter(&|y| format!("{:.0}", -y + 0.0))
        .label_style((FONT, 13))
        .draw()?;
    let (xr, yr) = chart.plotting_area().get_pixel_range();
    // The colour bar: a column of viridis steps from 0 (bottom) to vmax, labelled at quarters
    // on its right.
    let mut bar = ChartBuilder::on(&right)
        .margin_top(MARGIN + CAPTION)
        .margin_bottom(MARGIN + X_LABELS)
        .margin_left(10)
        .margin_right(4)
        .right_y_label_area_size(58)
        .build_cartesian_2d(0.0..1.0, 0.0..vmax)?;
    bar.configure_mesh()
        .disable_mesh()
        .disable_x_axis()
        .y_labels(5)
        .y_desc(unit)
        .y_label_formatter(&|v| tick_label(*v, vmax))
        .label_style((FONT, 13))
        .draw()?;
    const STEPS: usize = 64;
    bar.draw_series((0..STEPS).map(|i| {
        let (a, b) = (i as f64 / STEPS as f64, (i + 1) as f64 / STEPS as f64);
        let [r, g, bl] = viridis((a + b) / 2.0);
        Rectangle::new(
            [(0.0, a * vmax), (1.0, b * vmax)],
            RGBColor(r, g, bl).filled(),
        )
    }))?;
    let width = (xr.end - xr.start).max(1) as u32;
    let height = (yr.end - yr.start).max(1) as u32;
    Ok((xr.start, yr.start, width, height))
}

/// The heat map as an RGB image whose image area has `size` pixels (up to a pixel where the
/// font's layout rounds), `(image, vmax, image area (x, y, w, h))`.
fn heat_image(
    grid: &ImagerGrid,
    vmax: f64,
    title: &str,
    size: (u32, u32),
) -> Result<(image::RgbImage, Area), String> {
    // Lay out once, then grow the canvas by what the labels took, so the image area is `size`.
    let draw = |canvas: (u32, u32)| {
        let mut area = (0, 0, 0, 0);
        let img = plot::bitmap(canvas.0, canvas.1, |root| -> Drawn {
            area = frame(root, grid.imager_size, vmax, title, "px")?;
            Ok(())
        })?;
        Ok::<_, String>((img, area))
    };
    let guess = canvas(size);
    let (_, a) = draw(guess)?;
    let (mut img, area) = draw(fit(guess, size, a))?;
    let (x, y, w, h) = area;
    image::imageops::replace(&mut img, &raster(grid, vmax, w, h), x as i64, y as i64);
    Ok((img, area))
}

/// A heat-map PNG of `grid` with the image at the imager's resolution, pixel axes and a colour
/// bar from 0 to `vmax` (the grid's maximum if `None`). Returns the scale's top.
pub fn write_png(
    grid: &ImagerGrid,
    vmax: Option<f64>,
    title: &str,
    path: &Path,
) -> Result<f64, ReportError> {
    let vmax = scale_top(grid, vmax);
    let fail = |message: String| ReportError::Write {
        path: path.to_path_buf(),
        message,
    };
    let (img, _) = heat_image(grid, vmax, title, grid.imager_size).map_err(fail)?;
    let bytes = plot::png_bytes(&img).map_err(fail)?;
    super::html::write_atomic(path, &bytes)?;
    Ok(vmax)
}

/// The same heat map as an SVG for an HTML page, the image area `display_width` pixels wide;
/// the raster is embedded as a PNG `data:` URI. Returns the SVG and the scale's top.
pub fn svg(
    grid: &ImagerGrid,
    vmax: Option<f64>,
    title: &str,
    display_width: u32,
) -> Result<(String, f64), String> {
    let vmax = scale_top(grid, vmax);
    let (iw, ih) = grid.imager_size;
    let dh = ((display_width as f64) * ih as f64 / iw as f64)
        .round()
        .max(1.0) as u32;
    let draw = |canvas: (u32, u32)| {
        let mut area = (0, 0, 0, 0);
        let text = plot::svg(canvas.0, canvas.1, |root| -> Drawn {
            area = frame(root, grid.imager_size, vmax, title, "px")?;
            Ok(())
        })?;
        Ok::<_, String>((text, area))
    };
    let guess = canvas((display_width, dh));
    let (_, a) = draw(guess)?;
    let (mut text, (x, y, w, h)) = draw(fit(guess, (display_width, dh), a))?;
    let png = plot::png_bytes(&raster(grid, vmax, w, h))?;
    // The image goes last so it is drawn over the (empty, meshless) plot area only.
    let image = format!(
        "<image x=\"{x}\" y=\"{y}\" width=\"{w}\" height=\"{h}\" preserveAspectRatio=\"none\" \
         href=\"data:image/png;base64,{}\"/>\n",
        base64(&png)
    );
    let end = text
        .rfind("</svg>")
        .ok_or_else(|| "plotters wrote no closing </svg>".to_string())?;
    text.insert_str(end, &image);
    Ok((text, vmax))
}

#[cfg(test)]
mod tests {
    use super::*;
    use facesolve_calib::{CameraModel, LensModel, RigidTransform};
    use facesolve_cameras::validate::distortion_magnitude;

    fn ramp() -> ImagerGrid {
        let m = CameraModel::new(
            LensModel::Pinhole,
            vec![1000.0, 1001.0, 359.5, 269.5],
            RigidTransform::identity(),
            (720, 540),
        )
        .unwrap();
        let mut g = distortion_magnitude(&m, 20);
        for (i, v) in g.values.iter_mut().enumerate() {
            *v = i as f64 * 0.01;
        }
        g
    }

    #[test]
    fn png_has_the_image_at_imager_resolution_and_a_labelled_bar() {
        let g = ramp();
        let vmax = scale_top(&g, None);
        let (img, (x, y, w, h)) = heat_image(&g, vmax, "distortion", (720, 540)).unwrap();
        assert_eq!((w, h), (720, 540));
        // The grid's first value (0) at the image's top left, its maximum at the bottom right.
        let near = |p: &image::Rgb<u8>, c: [u8; 3]| {
            p.0.iter()
                .zip(c)
                .all(|(a, b)| (*a as i32 - b as i32).abs() <= 3)
        };
        assert!(near(img.get_pixel(x as u32, y as u32), viridis(0.0)));
        assert!(near(
            img.get_pixel(x as u32 + w - 1, y as u32 + h - 1),
            viridis(1.0)
        ));
        // Text was drawn in black around the image (labels, title) and the bar's ends are
        // the colour map's.
        let dark = img.pixels().filter(|p| p.0.iter().all(|&c| c < 80)).count();
        assert!(dark > 200, "{dark} dark pixels");
        let count = |c: [u8; 3]| img.pixels().filter(|p| near(p, c)).count();
        assert!(count(viridis(1.0 / 128.0)) > 20 && count(viridis(1.0 - 1.0 / 128.0)) > 20);

        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("heat.png");
        let top = write_png(&g, None, "distortion", &path).unwrap();
        assert!((top - g.max()).abs() < 1e-12);
        let back = image::open(&path).unwrap().to_rgb8();
        assert_eq!(back.dimensions(), img.dimensions());
    }

    #[test]
    fn svg_embeds_the_raster_inside_the_canvas() {
        let g = ramp();
        let (text, vmax) = svg(&g, Some(2.0), "diff", 360).unwrap();
        assert_eq!(vmax, 2.0);
        let i = text.find("<image ").expect("an image element");
        assert!(i < text.rfind("</svg>").unwrap());
        assert!(text.contains("href=\"data:image/png;base64,"));
        // Bar ticks labelled in the grid's unit with the scale's precision.
        assert!(
            text.contains("\n2.00\n") && text.contains("\n0.00\n"),
            "bar labels"
        );
        assert!(!text.contains("NaN"));
    }

    #[test]
    fn undefined_points_are_grey_and_the_scale_survives_an_empty_grid() {
        let mut g = ramp();
        g.values.iter_mut().for_each(|v| *v = f64::NAN);
        assert_eq!(scale_top(&g, None), 1.0);
        let img = raster(&g, 1.0, 10, 8);
        assert!(img.pixels().all(|p| p.0 == UNDEFINED));
    }
}
