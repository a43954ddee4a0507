//! A knocked camera (`facesolve synth --knock CAM:DEG:MM@FRAME`): from `FRAME` on, `CAM`'s
//! plates are rendered through a camera rotated by `DEG` degrees about a seeded axis and shifted
//! by `MM` millimetres in a seeded direction, while its written `.cameramodel` keeps the
//! calibrated pose. The truth goes to `knock.json` (docs/shoot.md, "knock.json").
//!
//! Convention (docs/conventions.md, "Synthetic shoots"): the knock is the rigid transform
//! `x_knocked = R(axis, DEG) x_calibrated + t` between the calibrated and the knocked camera
//! frames, so the knocked camera's `rt_cam_ref` is `knock ∘ rt_cam_ref`; `t` is `MM` long.

use std::path::Path;

use facesolve_calib::RigidTransform;
use nalgebra::{Rotation3, Unit, Vector3};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::SynthError;

/// What `--knock` asks for.
#[derive(Clone, Debug, PartialEq)]
pub struct KnockSpec {
    pub camera: String,
    pub rotation_deg: f64,
    pub translation_mm: f64,
    /// First knocked frame; `None`: the whole shoot.
    pub frame: Option<i64>,
}

impl KnockSpec {
    /// Parses `CAM:DEG:MM` or `CAM:DEG:MM@FRAME`.
    pub fn parse(s: &str) -> Result<Self, SynthError> {
        let bad = |m: &str| {
            SynthError::Options(format!(
                "--knock '{s}': {m} (expected CAM:DEG:MM or CAM:DEG:MM@FRAME, e.g. cam1:0.25:2@12)"
            ))
        };
        let (body, frame) = match s.split_once('@') {
            Some((b, f)) => (
                b,
                Some(
                    f.trim()
                        .parse::<i64>()
                        .map_err(|_| bad(&format!("frame '{f}' is not an integer")))?,
                ),
            ),
            None => (s, None),
        };
        let parts: Vec<&str> = body.split(':').collect();
        if parts.len() != 3 || parts[0].trim().is_empty() {
            return Err(bad("needs a camera name, degrees and millimetres"));
        }
        let num = |t: &str, what: &str| -> Result<f64, SynthError> {
            let v = t
                .trim()
                .parse::<f64>()
                .map_err(|_| bad(&format!("{what} '{t}' is not a number")))?;
            if !v.is_finite() || v < 0.0 {
                return Err(bad(&format!("{what} must be finite and not negative")));
            }
            Ok(v)
        };
        Ok(Self {
            camera: parts[0].trim().to_string(),
            rotation_deg: num(parts[1], "degrees")?,
            translation_mm: num(parts[2], "millimetres")?,
            frame,
        })
    }
}

/// The knock that was applied (`knock.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct KnockTruth {
    pub camera: String,
    /// First knocked frame (the shoot's first frame when the knock holds throughout).
    pub frame: i64,
    pub rotation_deg: f64,
    /// Unit rotation axis, calibrated camera frame.
    pub axis: [f64; 3],
    /// `t` of `x_knocked = R x_calibrated + t`, millimetres.
    pub translation_mm: [f64; 3],
    /// The same transform in mrcal's `rt` form (radians, metres): knocked from calibrated.
    pub rt_knocked_calibrated: [f64; 6],
}

fn unit(rng: &mut ChaCha8Rng) -> Vector3<f64> {
    loop {
        let v = Vector3::new(
            rng.random::<f64>() * 2.0 - 1.0,
            rng.random::<f64>() * 2.0 - 1.0,
            rng.random::<f64>() * 2.0 - 1.0,
        );
        let n = v.norm();
        if (0.1..=1.0).contains(&n) {
            return v / n;
        }
    }
}

impl KnockTruth {
    /// The seeded axis and shift direction for `spec` on a shoot starting at `first_frame`.
    pub fn seeded(spec: &KnockSpec, seed: u64, first_frame: i64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x4B0C_4ED0);
        let axis = unit(&mut rng);
        let dir = unit(&mut rng);
        let t = dir * spec.translation_mm;
        let rotation =
            Rotation3::from_axis_angle(&Unit::new_normalize(axis), spec.rotation_deg.to_radians());
        let tr = RigidTransform {
            rotation,
            translation: t / 1000.0,
        };
        Self {
            camera: spec.camera.clone(),
            frame: spec.frame.unwrap_or(first_frame),
            rotation_deg: spec.rotation_deg,
            axis: axis.into(),
            translation_mm: t.into(),
            rt_knocked_calibrated: tr.to_rt(),
        }
    }

    /// Knocked camera frame from calibrated camera frame.
    pub fn transform(&self) -> RigidTransform {
        RigidTransform::from_rt(self.rt_knocked_calibrated)
    }

    pub fn write(&self, path: &Path) -> Result<(), SynthError> {
        let text = serde_json::to_string_pretty(self).expect("serialises") + "\n";
        std::fs::write(path, text).map_err(|e| SynthError::io(path, e))
    }

    pub fn read(path: &Path) -> Result<Self, SynthError> {
        let text = std::fs::read_to_string(path).map_err(|e| SynthError::io(path, e))?;
        serde_json::from_str(&text).map_err(|e| SynthError::Format {
            path: path.to_path_buf(),
            message: e.to_string(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn specs_parse_and_bad_ones_say_what_is_wrong() {
        let k = KnockSpec::parse("cam1:0.25:2@12").unwrap();
        assert_eq!(
            k,
            KnockSpec {
                camera: "cam1".into(),
                rotation_deg: 0.25,
                translation_mm: 2.0,
                frame: Some(12)
            }
        );
        assert_eq!(KnockSpec::parse("cam0:1:0").unwrap().frame, None);
        for bad in ["cam1:0.25", "cam1:x:2", ":1:2", "cam1:1:2@x", "cam1:-1:2"] {
            let e = KnockSpec::parse(bad).unwrap_err().to_string();
            assert!(e.contains(bad) && e.contains("CAM:DEG:MM"), "{e}");
        }
    }

    #[test]
    fn the_seeded_knock_has_the_asked_size() {
        let k = KnockSpec::parse("cam2:0.25:2@5").unwrap();
        let t = KnockTruth::seeded(&k, 3, 1);
        assert_eq!(t.frame, 5);
        let tr = t.transform();
        assert!((tr.rotation.angle().to_degrees() - 0.25).abs() < 1e-12);
        assert!((tr.translation.norm() * 1000.0 - 2.0).abs() < 1e-12);
        assert!((Vector3::from(t.translation_mm).norm() - 2.0).abs() < 1e-12);
        let whole = KnockTruth::seeded(&KnockSpec { frame: None, ..k }, 3, 7);
        assert_eq!(whole.frame, 7);
        assert_eq!(whole.axis, t.axis);
    }
}
