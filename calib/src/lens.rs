//! mrcal's lens models (docs/conventions.md, "Lens models"). Intrinsics are laid out exactly as
//! mrcal lays them out: `[fx, fy, cx, cy, distortion...]`.

use nalgebra::{DMatrix, Matrix2x3, Vector2, Vector3};

use crate::CalibError;

/// Parameters of `LENSMODEL_SPLINED_STEREOGRAPHIC_order=O_Nx=X_Ny=Y_fov_x_deg=F`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SplineConfig {
    pub order: u8,
    pub nx: usize,
    pub ny: usize,
    pub fov_x_deg: f64,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub enum LensModel {
    Pinhole,
    OpenCv4,
    OpenCv5,
    OpenCv8,
    OpenCv12,
    Stereographic,
    SplinedStereographic(SplineConfig),
}

/// A projected pixel with its analytic Jacobians.
#[derive(Clone, Debug)]
pub struct Projection {
    pub q: Vector2<f64>,
    /// dq / dp, p the point in the camera frame.
    pub dq_dp: Matrix2x3<f64>,
    /// dq / dintrinsics, 2 x num_intrinsics.
    pub dq_dintrinsics: DMatrix<f64>,
}

impl LensModel {
    /// Parses mrcal's model name, e.g. `LENSMODEL_OPENCV8` or
    /// `LENSMODEL_SPLINED_STEREOGRAPHIC_order=3_Nx=16_Ny=12_fov_x_deg=100`.
    pub fn parse(name: &str) -> Result<Self, CalibError> {
        let unknown = || CalibError::UnknownLensModel(name.to_string());
        Ok(match name {
            "LENSMODEL_PINHOLE" => Self::Pinhole,
            "LENSMODEL_OPENCV4" => Self::OpenCv4,
            "LENSMODEL_OPENCV5" => Self::OpenCv5,
            "LENSMODEL_OPENCV8" => Self::OpenCv8,
            "LENSMODEL_OPENCV12" => Self::OpenCv12,
            "LENSMODEL_STEREOGRAPHIC" => Self::Stereographic,
            _ => {
                let rest = name
                    .strip_prefix("LENSMODEL_SPLINED_STEREOGRAPHIC_")
                    .ok_or_else(unknown)?;
                let mut order = None;
                let mut nx = None;
                let mut ny = None;
                let mut fov = None;
                // Keys are separated by '_', but "fov_x_deg" itself contains underscores.
                let rest = rest.replace("fov_x_deg=", "fovxdeg=");
                for kv in rest.split('_') {
                    let (k, v) = kv.split_once('=').ok_or_else(unknown)?;
                    match k {
                        "order" => order = v.parse::<u8>().ok(),
                        "Nx" => nx = v.parse::<usize>().ok(),
                        "Ny" => ny = v.parse::<usize>().ok(),
                        "fovxdeg" => fov = v.parse::<f64>().ok(),
                        _ => return Err(unknown()),
                    }
                }
                let cfg = SplineConfig {
                    order: order.ok_or_else(unknown)?,
                    nx: nx.ok_or_else(unknown)?,
                    ny: ny.ok_or_else(unknown)?,
                    fov_x_deg: fov.ok_or_else(unknown)?,
                };
                let valid = matches!(cfg.order, 2 | 3)
                    && cfg.nx >= 4
                    && cfg.ny >= 4
                    && cfg.nx <= 1000
                    && cfg.ny <= 1000
                    && cfg.fov_x_deg > 0.0
                    && cfg.fov_x_deg < 360.0;
                if !valid {
                    return Err(unknown());
                }
                Self::SplinedStereographic(cfg)
            }
        })
    }

    /// mrcal's name for this model.
    pub fn name(&self) -> String {
        match self {
            Self::Pinhole => "LENSMODEL_PINHOLE".into(),
            Self::OpenCv4 => "LENSMODEL_OPENCV4".into(),
            Self::OpenCv5 => "LENSMODEL_OPENCV5".into(),
            Self::OpenCv8 => "LENSMODEL_OPENCV8".into(),
            Self::OpenCv12 => "LENSMODEL_OPENCV12".into(),
            Self::Stereographic => "LENSMODEL_STEREOGRAPHIC".into(),
            Self::SplinedStereographic(c) => format!(
                "LENSMODEL_SPLINED_STEREOGRAPHIC_order={}_Nx={}_Ny={}_fov_x_deg={}",
                c.order, c.nx, c.ny, c.fov_x_deg
            ),
        }
    }

    pub fn num_intrinsics(&self) -> usize {
        match self {
            Self::Pinhole | Self::Stereographic => 4,
            Self::OpenCv4 => 8,
            Self::OpenCv5 => 9,
            Self::OpenCv8 => 12,
            Self::OpenCv12 => 16,
            Self::SplinedStereographic(c) => 4 + 2 * c.nx * c.ny,
        }
    }

    /// Projects a camera-frame point to pixels, with Jacobians.
    pub fn project(&self, intrinsics: &[f64], p: &Vector3<f64>) -> Projection {
        debug_assert_eq!(intrinsics.len(), self.num_intrinsics());
        match self {
            Self::Pinhole => project_pinhole(intrinsics, p),
            other => unimplemented!("projection for {}", other.name()),
        }
    }

    /// Unprojects a pixel to a unit-length observation vector in the camera frame.
    pub fn unproject(&self, intrinsics: &[f64], q: &Vector2<f64>) -> Vector3<f64> {
        match self {
            Self::Pinhole => {
                let (fx, fy, cx, cy) = (intrinsics[0], intrinsics[1], intrinsics[2], intrinsics[3]);
                Vector3::new((q.x - cx) / fx, (q.y - cy) / fy, 1.0).normalize()
            }
            other => unimplemented!("unprojection for {}", other.name()),
        }
    }
}

fn project_pinhole(intrinsics: &[f64], p: &Vector3<f64>) -> Projection {
    let (fx, fy, cx, cy) = (intrinsics[0], intrinsics[1], intrinsics[2], intrinsics[3]);
    let iz = 1.0 / p.z;
    let (u, v) = (p.x * iz, p.y * iz);
    let q = Vector2::new(fx * u + cx, fy * v + cy);
    let dq_dp = Matrix2x3::new(fx * iz, 0.0, -fx * u * iz, 0.0, fy * iz, -fy * v * iz);
    let mut dq_dintrinsics = DMatrix::zeros(2, 4);
    dq_dintrinsics[(0, 0)] = u;
    dq_dintrinsics[(1, 1)] = v;
    dq_dintrinsics[(0, 2)] = 1.0;
    dq_dintrinsics[(1, 3)] = 1.0;
    Projection {
        q,
        dq_dp,
        dq_dintrinsics,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip() {
        for name in [
            "LENSMODEL_PINHOLE",
            "LENSMODEL_OPENCV8",
            "LENSMODEL_SPLINED_STEREOGRAPHIC_order=3_Nx=16_Ny=12_fov_x_deg=100",
        ] {
            assert_eq!(LensModel::parse(name).unwrap().name(), name);
        }
        assert!(LensModel::parse("LENSMODEL_FOO").is_err());
    }
}
