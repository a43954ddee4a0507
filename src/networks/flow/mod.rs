//! Dense optical flow between two images behind one trait, flow fields and their EXR files.
//!
//! A flow `w = flow(a, b)` says where each pixel of `a` went in `b`: `a(p) ≈ b(p + w(p))`, in
//! pixels, `u` right and `v` down (docs/conventions.md, section "Pixels").

pub mod dis;
pub mod onnx;
pub mod viz;

use std::path::{Path, PathBuf};

use thiserror::Error;

use crate::networks::crop::FloatImage;

#[derive(Debug, Error)]
pub enum FlowError {
    #[error("flow images differ in size: {0}x{1} and {2}x{3}")]
    SizeMismatch(usize, usize, usize, usize),
    #[error("flow image is empty or has {0} channels (need 1 or 3)")]
    BadImage(usize),
    #[error("OpenCV: {0}")]
    OpenCv(String),
    #[error("{path}: {message}")]
    File { path: PathBuf, message: String },
    #[error("flow engine: {0}")]
    Engine(String),
}

/// A dense flow field: per pixel `(u, v)`, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct FlowField {
    pub width: usize,
    pub height: usize,
    pub data: Vec<[f32; 2]>,
}

impl FlowField {
    pub fn zeros(width: usize, height: usize) -> Self {
        FlowField {
            width,
            height,
            data: vec![[0.0; 2]; width * height],
        }
    }

    pub fn from_fn(width: usize, height: usize, f: impl Fn(usize, usize) -> [f32; 2]) -> Self {
        let data = (0..width * height)
            .map(|i| f(i % width, i / width))
            .collect();
        FlowField {
            width,
            height,
            data,
        }
    }

    pub fn at(&self, x: usize, y: usize) -> [f32; 2] {
        self.data[y * self.width + x]
    }

    /// Mean end-point error against `truth` over pixels at least `margin` from every border.
    pub fn mean_epe(&self, truth: &FlowField, margin: usize) -> Result<f64, FlowError> {
        if (self.width, self.height) != (truth.width, truth.height) {
            return Err(FlowError::SizeMismatch(
                self.width,
                self.height,
                truth.width,
                truth.height,
            ));
        }
        let mut sum = 0.0;
        let mut n = 0usize;
        for y in margin..self.height.saturating_sub(margin) {
            for x in margin..self.width.saturating_sub(margin) {
                let a = self.at(x, y);
                let b = truth.at(x, y);
                sum += ((a[0] - b[0]) as f64).hypot((a[1] - b[1]) as f64);
                n += 1;
            }
        }
        Ok(if n == 0 { 0.0 } else { sum / n as f64 })
    }

    /// Writes a two-channel (`u`, `v`) 32-bit float OpenEXR file.
    pub fn write_exr(&self, path: &Path) -> Result<(), FlowError> {
        use exr::prelude::*;
        let channels = SpecificChannels::build()
            .with_channel("u")
            .with_channel("v")
            .with_pixel_fn(|p: Vec2<usize>| {
                let f = self.data[p.y() * self.width + p.x()];
                (f[0], f[1])
            });
        Image::from_channels((self.width, self.height), channels)
            .write()
            .to_file(path)
            .map_err(|e| FlowError::File {
                path: path.to_owned(),
                message: format!("cannot write flow EXR: {e}"),
            })
    }

    /// Reads a flow EXR with channels `u` and `v` (as [`FlowField::write_exr`] writes).
    pub fn read_exr(path: &Path) -> Result<FlowField, FlowError> {
        use exr::prelude::*;
        let bad = |message: String| FlowError::File {
            path: path.to_owned(),
            message,
        };
        crate::cameras::check_exr_size(path).map_err(|e| bad(format!("not a flow EXR: {e}")))?;
        let image = read()
            .no_deep_data()
            .largest_resolution_level()
            .specific_channels()
            .required("u")
            .required("v")
            .collect_pixels(
                |res: Vec2<usize>, _| FlowField::zeros(res.width(), res.height()),
                |f: &mut FlowField, p: Vec2<usize>, (u, v): (f32, f32)| {
                    let w = f.width;
                    f.data[p.y() * w + p.x()] = [u, v];
                },
            )
            .first_valid_layer()
            .all_attributes()
            .from_file(path)
            .map_err(|e| FlowError::File {
                path: path.to_owned(),
                message: format!("not a flow EXR with float channels u and v: {e}"),
            })?;
        let field = image.layer_data.channel_data.pixels;
        if let Some(i) = field
            .data
            .iter()
            .position(|p| !p.iter().all(|v| v.is_finite()))
        {
            return Err(bad(format!(
                "flow at x {}, y {} is not finite ({:?})",
                i % field.width,
                i / field.width,
                field.data[i]
            )));
        }
        Ok(field)
    }
}

/// A dense optical flow engine.
pub trait OpticalFlow {
    /// The flow from `a` to `b` (same size; grey or RGB, values 0..255).
    fn flow(&self, a: &FloatImage, b: &FloatImage) -> Result<FlowField, FlowError>;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exr_round_trip_is_exact() {
        let f = FlowField::from_fn(13, 7, |x, y| [x as f32 * 0.25 - 1.0, -(y as f32) / 3.0]);
        let dir = std::env::temp_dir().join(format!("facesolve-flow-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("f.exr");
        f.write_exr(&path).unwrap();
        let g = FlowField::read_exr(&path).unwrap();
        assert_eq!(f, g);
        std::fs::write(dir.join("bad.exr"), b"not an exr").unwrap();
        let e = FlowField::read_exr(&dir.join("bad.exr")).unwrap_err();
        assert!(e.to_string().contains("bad.exr"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn epe_ignores_borders() {
        let t = FlowField::zeros(10, 10);
        let mut f = FlowField::zeros(10, 10);
        f.data[0] = [30.0, 40.0];
        assert_eq!(f.mean_epe(&t, 1).unwrap(), 0.0);
        assert!((f.mean_epe(&t, 0).unwrap() - 0.5).abs() < 1e-12);
        assert!(f.mean_epe(&FlowField::zeros(9, 10), 0).is_err());
    }
}
