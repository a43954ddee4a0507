//! Undistortion of plates and pixels to an ideal pinhole camera (docs/conventions.md, section
//! "Undistortion"). OPENCV4/5/8/12 plates go through OpenCV's `initUndistortRectifyMap` and
//! `remap`; the other lens models get their remap tables from calib's own projection.
//!
//! Over 700 lines because its unit tests live here (they use the private helpers); the code
//! is one stage and under 700 lines on its own.

use facesolve_calib::{CameraModel, LensModel, PinholeCamera};
use nalgebra::{Vector2, Vector3};
use opencv::core::{self, Mat, MatTraitConst, MatTraitConstManual, MatTraitManual, Scalar};
use rayon::prelude::*;

use crate::plate::{ColorEncoding, LinearImage, Plate, PlateData, PlateError};

#[derive(Debug, thiserror::Error)]
pub enum UndistortError {
    #[error("OpenCV: {0}")]
    OpenCv(#[from] opencv::Error),
    #[error(transparent)]
    Plate(#[from] PlateError),
    #[error("{0}")]
    Invalid(String),
}

/// How much of the distorted field of view the undistorted pinhole camera keeps.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum FovPolicy {
    /// Same focal lengths as the lens model; the principal point stays where it was (shifted by
    /// half the size change if the output size differs). Pixels near the centre keep their
    /// scale, which is what matchmove packages expect; corners may be cropped or left black.
    #[default]
    KeepFocal,
    /// The whole distorted imager fits inside the output (OpenCV's alpha = 1): nothing is lost,
    /// the output has black borders where the lens saw nothing.
    FitAll,
    /// Only pixels the lens saw (OpenCV's alpha = 0): no black borders, the edges are cropped.
    CropValid,
}

/// Resampling filter for plates.
/// Cubic is the default: on band-limited plates it is about 1.5x more accurate than linear.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Interpolation {
    Linear,
    #[default]
    Cubic,
    Lanczos4,
}

impl Interpolation {
    fn cv(self) -> i32 {
        match self {
            Self::Linear => opencv::imgproc::INTER_LINEAR,
            Self::Cubic => opencv::imgproc::INTER_CUBIC,
            Self::Lanczos4 => opencv::imgproc::INTER_LANCZOS4,
        }
    }
}

/// OpenCV's distortion coefficients for the OPENCV models: mrcal and OpenCV order them the same
/// way (k1 k2 p1 p2 [k3 [k4 k5 k6 [s1 s2 s3 s4]]]). `None` for the other models.
pub fn opencv_distortion(model: &CameraModel) -> Option<&[f64]> {
    match model.lens {
        LensModel::OpenCv4 | LensModel::OpenCv5 | LensModel::OpenCv8 | LensModel::OpenCv12 => {
            Some(&model.intrinsics[4..])
        }
        _ => None,
    }
}

/// OpenCV's 3x3 camera matrix.
pub fn camera_matrix(fx: f64, fy: f64, cx: f64, cy: f64) -> Result<Mat, opencv::Error> {
    Mat::from_slice_2d(&[[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
}

fn model_matrix(model: &CameraModel) -> Result<Mat, opencv::Error> {
    let (fx, fy) = model.focal_lengths();
    let (cx, cy) = model.principal_point();
    camera_matrix(fx, fy, cx, cy)
}

fn pinhole_matrix(p: &PinholeCamera) -> Result<Mat, opencv::Error> {
    camera_matrix(p.fx, p.fy, p.cx, p.cy)
}

/// The iteration criterion for `undistortPointsIter`: OpenCV's default of 5 iterations leaves
/// ~1e-4 (normalised) near the corners; this gets below 1e-9.
fn tight_criterion() -> Result<core::TermCriteria, opencv::Error> {
    core::TermCriteria::new(
        core::TermCriteria_COUNT + core::TermCriteria_EPS,
        500,
        1e-12,
    )
}

/// Unit observation vectors (camera frame) of distorted pixels. OPENCV models go through
/// `cv::undistortPointsIter` with a tight criterion, the others through calib's unprojection.
/// Pixels a model cannot unproject give NaN vectors.
pub fn unproject_pixels(
    model: &CameraModel,
    pixels: &[Vector2<f64>],
) -> Result<Vec<Vector3<f64>>, UndistortError> {
    let Some(dist) = opencv_distortion(model) else {
        return Ok(pixels.par_iter().map(|q| model.unproject(q)).collect());
    };
    let src: core::Vector<core::Point2d> = pixels
        .iter()
        .map(|q| core::Point2d::new(q.x, q.y))
        .collect();
    let mut dst = core::Vector::<core::Point2d>::new();
    let dist = Mat::from_slice(dist)?;
    opencv::calib3d::undistort_points_iter(
        &src,
        &mut dst,
        &model_matrix(model)?,
        &dist,
        &core::no_array(),
        &core::no_array(),
        tight_criterion()?,
    )?;
    Ok(dst
        .iter()
        .map(|p| Vector3::new(p.x, p.y, 1.0).normalize())
        .collect())
}

/// Distorted pixels of `model` to pixels of the undistorted camera `target` (same camera
/// frame). Pixels whose ray points behind the camera give NaN.
pub fn undistort_pixels(
    model: &CameraModel,
    target: &PinholeCamera,
    pixels: &[Vector2<f64>],
) -> Result<Vec<Vector2<f64>>, UndistortError> {
    Ok(unproject_pixels(model, pixels)?
        .iter()
        .map(|v| {
            if v.z > 0.0 {
                target.project(v)
            } else {
                Vector2::from_element(f64::NAN)
            }
        })
        .collect())
}

/// The undistorted pinhole camera for `model` under `policy`, with the output size (the
/// model's imager size by default). Keeps the model's pixel aspect `fy / fx` and extrinsics.
pub fn undistorted_pinhole(
    model: &CameraModel,
    policy: FovPolicy,
    output_size: Option<(u32, u32)>,
) -> Result<PinholeCamera, UndistortError> {
    let (w, h) = model.imager_size;
    let (ow, oh) = output_size.unwrap_or((w, h));
    if ow == 0 || oh == 0 {
        return Err(UndistortError::Invalid(
            "output size must be positive".into(),
        ));
    }
    let (fx, fy) = model.focal_lengths();
    let (cx, cy) = model.principal_point();
    let aspect = fy / fx;
    let (fx, fy, cx, cy) = match policy {
        FovPolicy::KeepFocal => (
            fx,
            fy,
            cx + (ow as f64 - w as f64) / 2.0,
            cy + (oh as f64 - h as f64) / 2.0,
        ),
        FovPolicy::FitAll | FovPolicy::CropValid => {
            let b = border_rectangles(model)?;
            let [x0, x1, y0, y1] = if policy == FovPolicy::FitAll {
                b.outer
            } else {
                b.inner
            };
            if !(x1 > x0 && y1 > y0) {
                return Err(UndistortError::Invalid(format!(
                    "{}: the undistorted imager has no valid interior",
                    model.lens.name()
                )));
            }
            let sx = (ow as f64 - 1.0) / (x1 - x0);
            let sy = (oh as f64 - 1.0) / ((y1 - y0) * aspect);
            let s = if policy == FovPolicy::FitAll {
                sx.min(sy)
            } else {
                sx.max(sy)
            };
            let f_y = s * aspect;
            (
                s,
                f_y,
                (ow as f64 - 1.0) / 2.0 - s * (x0 + x1) / 2.0,
                (oh as f64 - 1.0) / 2.0 - f_y * (y0 + y1) / 2.0,
            )
        }
    };
    Ok(PinholeCamera {
        fx,
        fy,
        cx,
        cy,
        width: ow,
        height: oh,
        rt_cam_ref: model.rt_cam_ref,
    })
}

/// Rectangles `[x0, x1, y0, y1]` in normalised coordinates (x/z, y/z) of the undistorted imager
/// border: `outer` holds every border pixel, `inner` only points inside the border.
struct BorderRectangles {
    outer: [f64; 4],
    inner: [f64; 4],
}

fn border_rectangles(model: &CameraModel) -> Result<BorderRectangles, UndistortError> {
    let (w, h) = model.imager_size;
    let (wm, hm) = (w as f64 - 1.0, h as f64 - 1.0);
    // Pixel centres along each edge, about every 4 px, corners included.
    let n = |len: f64| ((len / 4.0).ceil() as usize).max(2);
    let edge = |a: Vector2<f64>, b: Vector2<f64>, k: usize| -> Vec<Vector2<f64>> {
        (0..=k)
            .map(|i| a + (b - a) * (i as f64 / k as f64))
            .collect()
    };
    let left = edge(Vector2::new(0.0, 0.0), Vector2::new(0.0, hm), n(hm));
    let right = edge(Vector2::new(wm, 0.0), Vector2::new(wm, hm), n(hm));
    let top = edge(Vector2::new(0.0, 0.0), Vector2::new(wm, 0.0), n(wm));
    let bottom = edge(Vector2::new(0.0, hm), Vector2::new(wm, hm), n(wm));
    let norm = |pts: &[Vector2<f64>]| -> Result<Vec<Vector2<f64>>, UndistortError> {
        unproject_pixels(model, pts)?
            .into_iter()
            .map(|v| {
                if v.z > 1e-9 && v.iter().all(|c| c.is_finite()) {
                    Ok(Vector2::new(v.x / v.z, v.y / v.z))
                } else {
                    Err(UndistortError::Invalid(format!(
                        "{}: the imager border does not unproject in front of the camera \
                         (field of view of 180 degrees or more?); use KeepFocal",
                        model.lens.name()
                    )))
                }
            })
            .collect()
    };
    let (l, r, t, b) = (norm(&left)?, norm(&right)?, norm(&top)?, norm(&bottom)?);
    let all = l.iter().chain(&r).chain(&t).chain(&b);
    let mut outer = [
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    ];
    for p in all {
        outer[0] = outer[0].min(p.x);
        outer[1] = outer[1].max(p.x);
        outer[2] = outer[2].min(p.y);
        outer[3] = outer[3].max(p.y);
    }
    let inner = [
        l.iter().map(|p| p.x).fold(f64::NEG_INFINITY, f64::max),
        r.iter().map(|p| p.x).fold(f64::INFINITY, f64::min),
        t.iter().map(|p| p.y).fold(f64::NEG_INFINITY, f64::max),
        b.iter().map(|p| p.y).fold(f64::INFINITY, f64::min),
    ];
    Ok(BorderRectangles { outer, inner })
}

/// Remap tables from one lens model to one pinhole camera, built once and applied to every
/// plate of a sequence.
pub struct Undistorter {
    pub source: CameraModel,
    pub target: PinholeCamera,
    pub interpolation: Interpolation,
    map_x: Mat,
    map_y: Mat,
}

impl Undistorter {
    pub fn new(
        model: &CameraModel,
        policy: FovPolicy,
        output_size: Option<(u32, u32)>,
    ) -> Result<Self, UndistortError> {
        let target = undistorted_pinhole(model, policy, output_size)?;
        Self::with_target(model, target)
    }

    /// Maps from `model` to a given pinhole camera (same camera frame).
    pub fn with_target(model: &CameraModel, target: PinholeCamera) -> Result<Self, UndistortError> {
        let size = core::Size::new(target.width as i32, target.height as i32);
        let (map_x, map_y) = if let Some(dist) = opencv_distortion(model) {
            let mut mx = Mat::default();
            let mut my = Mat::default();
            opencv::calib3d::init_undistort_rectify_map(
                &model_matrix(model)?,
                &Mat::from_slice(dist)?,
                &core::no_array(),
                &pinhole_matrix(&target)?,
                size,
                core::CV_32FC1,
                &mut mx,
                &mut my,
            )?;
            (mx, my)
        } else {
            let (w, h) = (target.width as usize, target.height as usize);
            let rows: Vec<(Vec<f32>, Vec<f32>)> = (0..h)
                .into_par_iter()
                .map(|y| {
                    let mut xs = Vec::with_capacity(w);
                    let mut ys = Vec::with_capacity(w);
                    for x in 0..w {
                        let ray = Vector3::new(
                            (x as f64 - target.cx) / target.fx,
                            (y as f64 - target.cy) / target.fy,
                            1.0,
                        );
                        let q = model.project(&ray);
                        // Anything non-finite samples the border (black).
                        let ok = q.iter().all(|c| c.is_finite() && c.abs() < 1e7);
                        xs.push(if ok { q.x as f32 } else { -1e6 });
                        ys.push(if ok { q.y as f32 } else { -1e6 });
                    }
                    (xs, ys)
                })
                .collect();
            let mut mx = Mat::new_rows_cols_with_default(
                h as i32,
                w as i32,
                core::CV_32FC1,
                Scalar::all(0.0),
            )?;
            let mut my = mx.try_clone()?;
            {
                let dx = mx.data_typed_mut::<f32>()?;
                let dy = my.data_typed_mut::<f32>()?;
                for (y, (xs, ys)) in rows.iter().enumerate() {
                    dx[y * w..(y + 1) * w].copy_from_slice(xs);
                    dy[y * w..(y + 1) * w].copy_from_slice(ys);
                }
            }
            (mx, my)
        };
        Ok(Self {
            source: model.clone(),
            target,
            interpolation: Interpolation::default(),
            map_x,
            map_y,
        })
    }

    /// Where output pixel `(x, y)` samples the distorted plate.
    pub fn source_pixel(&self, x: u32, y: u32) -> Result<Vector2<f64>, UndistortError> {
        let (x, y) = (x as i32, y as i32);
        Ok(Vector2::new(
            *self.map_x.at_2d::<f32>(y, x)? as f64,
            *self.map_y.at_2d::<f32>(y, x)? as f64,
        ))
    }

    /// Undistorts a plate. The result has the plate's sample type and encoding; sRGB plates are
    /// resampled in linear light. Pixels the lens did not see are zero.
    pub fn apply(&self, plate: &Plate) -> Result<Plate, UndistortError> {
        let (w, h) = self.source.imager_size;
        if (plate.width, plate.height) != (w, h) {
            return Err(UndistortError::Invalid(format!(
                "plate is {}x{}, the camera's imager is {w}x{h}",
                plate.width, plate.height
            )));
        }
        if plate.encoding == ColorEncoding::Srgb {
            let lin = plate.to_linear_f32();
            let out = self.remap_f32(&lin.data, plate.width, plate.height, plate.channels)?;
            let img = LinearImage {
                width: self.target.width,
                height: self.target.height,
                channels: plate.channels,
                data: out,
            };
            return Ok(Plate::from_linear_f32(
                &img,
                plate.sample_type(),
                plate.encoding,
            )?);
        }
        let ch = plate.channels as i32;
        let data = match &plate.data {
            PlateData::U8(d) => PlateData::U8(self.remap_typed(d, core::CV_8U, ch, plate)?),
            PlateData::U16(d) => PlateData::U16(self.remap_typed(d, core::CV_16U, ch, plate)?),
            PlateData::F32(d) => {
                PlateData::F32(self.remap_f32(d, plate.width, plate.height, plate.channels)?)
            }
            PlateData::F16(d) => {
                let f: Vec<f32> = d.iter().map(|v| v.to_f32()).collect();
                let out = self.remap_f32(&f, plate.width, plate.height, plate.channels)?;
                PlateData::F16(out.into_iter().map(exr::prelude::f16::from_f32).collect())
            }
        };
        Ok(Plate::new(
            self.target.width,
            self.target.height,
            plate.channels,
            plate.encoding,
            data,
        )?)
    }

    fn remap_f32(
        &self,
        data: &[f32],
        width: u32,
        height: u32,
        channels: u8,
    ) -> Result<Vec<f32>, UndistortError> {
        let mut src = Mat::new_rows_cols_with_default(
            height as i32,
            width as i32,
            core::CV_MAKETYPE(core::CV_32F, channels as i32),
            Scalar::all(0.0),
        )?;
        copy_into(&mut src, data)?;
        let dst = self.remap_mat(&src)?;
        Ok(copy_out(&dst)?)
    }

    fn remap_typed<T: Copy + Default + core::DataType>(
        &self,
        data: &[T],
        depth: i32,
        ch: i32,
        plate: &Plate,
    ) -> Result<Vec<T>, UndistortError> {
        let mut src = Mat::new_rows_cols_with_default(
            plate.height as i32,
            plate.width as i32,
            core::CV_MAKETYPE(depth, ch),
            Scalar::all(0.0),
        )?;
        copy_into(&mut src, data)?;
        let dst = self.remap_mat(&src)?;
        Ok(copy_out(&dst)?)
    }

    fn remap_mat(&self, src: &Mat) -> Result<Mat, opencv::Error> {
        let mut dst = Mat::default();
        opencv::imgproc::remap(
            src,
            &mut dst,
            &self.map_x,
            &self.map_y,
            self.interpolation.cv(),
            core::BORDER_CONSTANT,
            Scalar::all(0.0),
        )?;
        Ok(dst)
    }
}

/// Copies interleaved samples into a continuous multi-channel Mat of the same element type.
fn copy_into<T: Copy>(m: &mut Mat, data: &[T]) -> Result<(), opencv::Error> {
    let bytes = m.data_bytes_mut()?;
    let n = std::mem::size_of_val(data);
    assert_eq!(bytes.len(), n, "Mat and plate sizes agree by construction");
    // SAFETY: `T` is a plain sample type (u8/u16/f32) and the Mat holds exactly `n` bytes.
    let src = unsafe { std::slice::from_raw_parts(data.as_ptr() as *const u8, n) };
    bytes.copy_from_slice(src);
    Ok(())
}

fn copy_out<T: Copy + Default>(m: &Mat) -> Result<Vec<T>, opencv::Error> {
    let bytes = m.data_bytes()?;
    let n = bytes.len() / std::mem::size_of::<T>();
    let mut out = vec![T::default(); n];
    // SAFETY: as in `copy_into`; `out` holds exactly `bytes.len()` bytes.
    unsafe {
        std::ptr::copy_nonoverlapping(bytes.as_ptr(), out.as_mut_ptr() as *mut u8, bytes.len())
    };
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plate::SampleType;
    use facesolve_calib::RigidTransform;

    fn opencv5() -> CameraModel {
        CameraModel::new(
            LensModel::OpenCv5,
            vec![
                400.0, 402.0, 241.3, 178.6, -0.28, 0.09, 0.0012, -0.0008, -0.012,
            ],
            RigidTransform::identity(),
            (480, 360),
        )
        .unwrap()
    }

    /// A checkerboard on the z = 1 plane, in normalised coordinates, 40 (dark) to 215 (light),
    /// squares of 0.1 (40 px at f = 400). `edge` sets the sharpness: the squares' edges are
    /// tanh ramps about 0.1 / (pi edge) wide, i.e. 40 / (pi edge) px; infinity is a hard edge.
    fn checker(x: f64, y: f64, edge: f64) -> f64 {
        let s = 0.1;
        let w = |t: f64| {
            let v = (std::f64::consts::PI * t / s).sin();
            if edge.is_infinite() {
                v.signum()
            } else {
                (edge * v).tanh()
            }
        };
        127.5 + 87.5 * w(x) * w(y)
    }

    const SS: usize = 4;

    fn sub_offsets() -> Vec<f64> {
        (0..SS)
            .map(|i| (i as f64 + 0.5) / SS as f64 - 0.5)
            .collect()
    }

    #[test]
    fn checkerboard_round_trip_is_within_half_a_grey_level() {
        // Edges about 1.6 px wide, as a lens and sensor band-limit a real plate. (Hard-edged
        // squares alias: 1.9 grey levels mean with linear, 2.2 with cubic resampling.)
        let model = opencv5();
        let cubic = checkerboard_round_trip(&model, 8.0, Interpolation::Cubic, false);
        assert!(cubic < 0.5, "cubic: mean error {cubic}");
        let linear = checkerboard_round_trip(&model, 8.0, Interpolation::Linear, false);
        assert!(linear < 0.75, "linear: mean error {linear}");
    }

    #[test]
    fn opencv8_plate_distorted_by_calib_undistorts_through_opencv() {
        // The example rig's lens scaled to 480x360: calib's unprojection renders the distorted
        // plate, OpenCV's maps undistort it; the two implementations must agree.
        let model = CameraModel::new(
            LensModel::OpenCv8,
            vec![
                603.5, 603.1, 240.9, 178.7, -0.142, 0.081, 0.00041, -0.00027, -0.0125, 0.0018,
                0.0011, 0.0004,
            ],
            RigidTransform::identity(),
            (480, 360),
        )
        .unwrap();
        let mean = checkerboard_round_trip(&model, 8.0, Interpolation::Cubic, true);
        assert!(mean < 0.5, "mean error {mean}");
    }

    #[test]
    fn stereographic_and_splined_maps_invert_calib_unprojection() {
        let fixtures = concat!(env!("CARGO_MANIFEST_DIR"), "/../calib/fixtures");
        for name in ["stereographic", "splined2", "splined3"] {
            let path = std::path::Path::new(fixtures).join(format!("{name}.cameramodel"));
            let model = facesolve_calib::read_camera_file(&path).unwrap();
            let und = Undistorter::new(&model, FovPolicy::KeepFocal, None).unwrap();
            let (w, h) = (und.target.width, und.target.height);
            let mut checked = 0;
            for (x, y) in [
                (w / 2, h / 2),
                (w / 4, h / 3),
                (3 * w / 4, 2 * h / 3),
                (w / 8, h / 8),
            ] {
                let s = und.source_pixel(x, y).unwrap();
                if !(s.x >= 0.0 && s.y >= 0.0 && s.x < w as f64 && s.y < h as f64) {
                    continue;
                }
                let back = undistort_pixels(&model, &und.target, &[s]).unwrap()[0];
                // f32 maps: ~1e-4 px.
                assert!(
                    (back - Vector2::new(x as f64, y as f64)).norm() < 2e-3,
                    "{name}: {back}"
                );
                checked += 1;
            }
            assert!(checked >= 3, "{name}");
        }
    }

    fn checkerboard_round_trip(
        model: &CameraModel,
        edge: f64,
        interp: Interpolation,
        render_with_calib: bool,
    ) -> f64 {
        let (w, h) = model.imager_size;
        // The distorted plate: every sub-sample of every pixel unprojected through OpenCV.
        let off = sub_offsets();
        let mut subs = Vec::with_capacity((w * h) as usize * SS * SS);
        for y in 0..h {
            for x in 0..w {
                for dy in &off {
                    for dx in &off {
                        subs.push(Vector2::new(x as f64 + dx, y as f64 + dy));
                    }
                }
            }
        }
        let rays = if render_with_calib {
            subs.par_iter().map(|q| model.unproject(q)).collect()
        } else {
            unproject_pixels(model, &subs).unwrap()
        };
        let distorted: Vec<u8> = rays
            .chunks(SS * SS)
            .map(|c| {
                let m = c
                    .iter()
                    .map(|v| checker(v.x / v.z, v.y / v.z, edge))
                    .sum::<f64>()
                    / (SS * SS) as f64;
                m.round() as u8
            })
            .collect();
        let plate = Plate::new(w, h, 1, ColorEncoding::Linear, PlateData::U8(distorted)).unwrap();

        let mut und = Undistorter::new(model, FovPolicy::CropValid, None).unwrap();
        und.interpolation = interp;
        let out = und.apply(&plate).unwrap();
        let PlateData::U8(got) = &out.data else {
            panic!("sample type changed")
        };
        let t = und.target;
        let border = 8;
        let mut sum = 0.0;
        let mut n = 0usize;
        for y in border..h - border {
            for x in border..w - border {
                let mut ideal = 0.0;
                for dy in &off {
                    for dx in &off {
                        let v = t.unproject(&Vector2::new(x as f64 + dx, y as f64 + dy));
                        ideal += checker(v.x / v.z, v.y / v.z, edge);
                    }
                }
                ideal /= (SS * SS) as f64;
                sum += (got[(y * w + x) as usize] as f64 - ideal).abs();
                n += 1;
            }
        }
        let mean = sum / n as f64;
        eprintln!("checkerboard round trip: mean |error| {mean:.3} grey levels over {n} px");
        mean
    }

    #[test]
    fn points_undistort_consistently_with_the_maps() {
        let model = opencv5();
        let und = Undistorter::new(&model, FovPolicy::FitAll, None).unwrap();
        // The map says where output pixel p samples the plate; undistorting that source pixel
        // must land back on p.
        let mut src = Vec::new();
        let mut want = Vec::new();
        for (x, y) in [(5, 7), (240, 180), (470, 350), (100, 300)] {
            src.push(und.source_pixel(x, y).unwrap());
            want.push(Vector2::new(x as f64, y as f64));
        }
        let got = undistort_pixels(&model, &und.target, &src).unwrap();
        for (g, w) in got.iter().zip(&want) {
            // The maps are f32: ~1e-4 px at these magnitudes.
            assert!((g - w).norm() < 1e-3, "{g} vs {w}");
        }
    }

    #[test]
    fn fov_policies_order_the_focal_lengths() {
        let model = opencv5();
        let keep = undistorted_pinhole(&model, FovPolicy::KeepFocal, None).unwrap();
        let fit = undistorted_pinhole(&model, FovPolicy::FitAll, None).unwrap();
        let crop = undistorted_pinhole(&model, FovPolicy::CropValid, None).unwrap();
        assert_eq!((keep.fx, keep.cx), (400.0, 241.3));
        // Barrel distortion: seeing everything needs a shorter focal length, cropping a longer.
        assert!(
            fit.fx < keep.fx && crop.fx > fit.fx,
            "{} {} {}",
            fit.fx,
            keep.fx,
            crop.fx
        );
        assert!((fit.fy / fit.fx - 402.0 / 400.0).abs() < 1e-12);
        // FitAll: every border pixel lands inside the output.
        let border: Vec<Vector2<f64>> = (0..480)
            .step_by(7)
            .flat_map(|x| [Vector2::new(x as f64, 0.0), Vector2::new(x as f64, 359.0)])
            .collect();
        for q in undistort_pixels(&model, &fit, &border).unwrap() {
            assert!(
                q.x > -1e-6 && q.x < 479.0 + 1e-6 && q.y > -1e-6 && q.y < 359.0 + 1e-6,
                "{q}"
            );
        }
        // CropValid: every output pixel samples inside the plate.
        let und = Undistorter::with_target(&model, crop).unwrap();
        for (x, y) in [(0, 0), (479, 0), (0, 359), (479, 359), (240, 0), (0, 180)] {
            let s = und.source_pixel(x, y).unwrap();
            assert!(
                s.x > -0.51 && s.x < 479.51 && s.y > -0.51 && s.y < 359.51,
                "{s}"
            );
        }
    }

    #[test]
    fn pinhole_maps_come_from_calib_and_keep_types() {
        let model = CameraModel::new(
            LensModel::Pinhole,
            vec![300.0, 300.0, 31.5, 23.5],
            RigidTransform::identity(),
            (64, 48),
        )
        .unwrap();
        let und = Undistorter::new(&model, FovPolicy::KeepFocal, None).unwrap();
        // A pinhole undistorts to itself: the map is the identity.
        for (x, y) in [(0, 0), (63, 47), (17, 30)] {
            let s = und.source_pixel(x, y).unwrap();
            assert!((s - Vector2::new(x as f64, y as f64)).norm() < 1e-4);
        }
        let data: Vec<u16> = (0..64 * 48 * 3).map(|i| (i * 37 % 65536) as u16).collect();
        let plate = Plate::new(64, 48, 3, ColorEncoding::Linear, PlateData::U16(data)).unwrap();
        assert_eq!(und.apply(&plate).unwrap(), plate);
        let f16p = plate
            .convert(SampleType::F16, ColorEncoding::Linear)
            .unwrap();
        assert_eq!(und.apply(&f16p).unwrap(), f16p);
        let srgb = plate.convert(SampleType::U8, ColorEncoding::Srgb).unwrap();
        assert_eq!(und.apply(&srgb).unwrap(), srgb);
        let wrong = Plate::new(2, 2, 1, ColorEncoding::Linear, PlateData::U8(vec![0; 4])).unwrap();
        assert!(und.apply(&wrong).unwrap_err().to_string().contains("64x48"));
    }
}
