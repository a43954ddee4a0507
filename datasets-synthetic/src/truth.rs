//! Ground-truth files: `matchmove.chan`, `matchmove.json` and `artist_matchmove.chan`
//! (formats in docs/shoot.md; units, axes and rotation order in docs/conventions.md,
//! "Synthetic shoots").

use std::path::Path;

use facesolve::rig::{EulerXyz, Pose, RigParams};
use nalgebra::Vector3;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::SynthError;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TruthJaw {
    pub rotation_xyz_rad: [f64; 3],
    pub translation_m: [f64; 3],
}

/// One frame of `matchmove.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TruthFrame {
    pub frame: i64,
    /// Head pose in the reference camera's frame: `x_ref = R x_rig + t`, `R = Rz Ry Rx`.
    pub rotation_xyz_rad: [f64; 3],
    pub translation_m: [f64; 3],
    pub jaw: TruthJaw,
    /// Every blendshape weight, by name, in the rig's order.
    pub weights: Vec<(String, f64)>,
    /// A hand hides the lower face (the detector is expected to fail).
    pub occluded: bool,
    pub fast_turn: bool,
    pub relit: bool,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TruthFile {
    pub fps: f64,
    pub reference_camera: String,
    /// The rig the parameters drive (`Rig::load` spec).
    pub rig: String,
    pub frames: Vec<TruthFrame>,
}

impl TruthFrame {
    pub fn pose(&self) -> Pose {
        Pose {
            rotation: EulerXyz::from_array(self.rotation_xyz_rad),
            translation: Vector3::from(self.translation_m),
        }
    }

    pub fn from_params(
        frame: i64,
        p: &RigParams,
        names: &[String],
        flags: (bool, bool, bool),
    ) -> Self {
        Self {
            frame,
            rotation_xyz_rad: p.pose.rotation.as_array(),
            translation_m: p.pose.translation.into(),
            jaw: TruthJaw {
                rotation_xyz_rad: p.jaw.rotation.as_array(),
                translation_m: p.jaw.translation.into(),
            },
            weights: names
                .iter()
                .cloned()
                .zip(p.weights.0.iter().copied())
                .collect(),
            occluded: flags.0,
            fast_turn: flags.1,
            relit: flags.2,
        }
    }
}

impl TruthFile {
    pub fn read(path: &Path) -> Result<Self, SynthError> {
        let text = std::fs::read_to_string(path).map_err(|e| SynthError::io(path, e))?;
        serde_json::from_str(&text).map_err(|e| SynthError::Format {
            path: path.to_path_buf(),
            message: e.to_string(),
        })
    }
}

/// One line of a .chan: `frame tx ty tz rx ry rz`, metres and degrees.
pub fn chan_line(frame: i64, pose: &Pose) -> String {
    let r = pose.rotation.as_array().map(f64::to_degrees);
    let t = pose.translation;
    format!(
        "{frame} {:.9} {:.9} {:.9} {:.9} {:.9} {:.9}\n",
        t.x, t.y, t.z, r[0], r[1], r[2]
    )
}

pub fn write_chan(path: &Path, poses: &[(i64, Pose)]) -> Result<(), SynthError> {
    let mut s = String::new();
    for (f, p) in poses {
        s.push_str(&chan_line(*f, p));
    }
    std::fs::write(path, s).map_err(|e| SynthError::io(path, e))
}

/// Reads a .chan written by `write_chan` (or Nuke): 7 numbers per non-empty line.
pub fn read_chan(path: &Path) -> Result<Vec<(i64, Pose)>, SynthError> {
    let text = std::fs::read_to_string(path).map_err(|e| SynthError::io(path, e))?;
    let mut out = Vec::new();
    for (n, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let v: Result<Vec<f64>, _> = line.split_whitespace().map(str::parse::<f64>).collect();
        let v = match v {
            Ok(v) if v.len() == 7 => v,
            _ => {
                return Err(SynthError::Format {
                    path: path.to_path_buf(),
                    message: format!("line {}: expected `frame tx ty tz rx ry rz`", n + 1),
                });
            }
        };
        out.push((
            v[0] as i64,
            Pose {
                rotation: EulerXyz::new(v[4].to_radians(), v[5].to_radians(), v[6].to_radians()),
                translation: Vector3::new(v[1], v[2], v[3]),
            },
        ));
    }
    Ok(out)
}

/// Hand-tracking style error: a slow drift (a few mm, under a degree) plus per-frame jitter.
pub fn artist_poses(truth: &[(i64, Pose)], fps: f64, seed: u64) -> Vec<(i64, Pose)> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xA271_57A7);
    let mut slow = || {
        let f = 0.05 + 0.25 * rng.random::<f64>();
        let ph = std::f64::consts::TAU * rng.random::<f64>();
        (f, ph)
    };
    let drift: Vec<(f64, f64)> = (0..6).map(|_| slow()).collect();
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x0717_7E12);
    let mut gauss = || {
        let u1: f64 = rng.random::<f64>().max(1e-12);
        let u2: f64 = rng.random::<f64>();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    };
    let first = truth.first().map(|t| t.0).unwrap_or(0);
    truth
        .iter()
        .map(|(f, p)| {
            let t = (*f - first) as f64 / fps;
            let d = |k: usize| (std::f64::consts::TAU * drift[k].0 * t + drift[k].1).sin();
            let dt = Vector3::new(0.003 * d(0), 0.003 * d(1), 0.006 * d(2))
                + Vector3::new(gauss(), gauss(), gauss()) * 0.0005;
            let dr = Vector3::new(0.5 * d(3), 0.5 * d(4), 0.3 * d(5)).map(f64::to_radians)
                + Vector3::new(gauss(), gauss(), gauss()) * 0.1f64.to_radians();
            let r = p.rotation.as_array();
            (
                *f,
                Pose {
                    rotation: EulerXyz::new(r[0] + dr.x, r[1] + dr.y, r[2] + dr.z),
                    translation: p.translation + dt,
                },
            )
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chan_round_trips_and_artist_error_is_small_but_nonzero() {
        let dir = tempfile::tempdir().unwrap();
        let poses: Vec<(i64, Pose)> = (1..=30)
            .map(|f| {
                (
                    f,
                    Pose {
                        rotation: EulerXyz::new(3.0, 0.1 * f as f64 / 30.0, -0.05),
                        translation: Vector3::new(0.01, -0.02, 0.9),
                    },
                )
            })
            .collect();
        let p = dir.path().join("m.chan");
        write_chan(&p, &poses).unwrap();
        let back = read_chan(&p).unwrap();
        assert_eq!(back.len(), 30);
        for ((fa, a), (fb, b)) in poses.iter().zip(&back) {
            assert_eq!(fa, fb);
            assert!((a.translation - b.translation).norm() < 1e-8);
            assert!((a.matrix() - b.matrix()).norm() < 1e-8);
        }
        let art = artist_poses(&poses, 24.0, 5);
        let mut max_t: f64 = 0.0;
        for ((_, a), (_, b)) in poses.iter().zip(&art) {
            let e = (a.translation - b.translation).norm();
            max_t = max_t.max(e);
            assert!(e < 0.02, "{e}");
        }
        assert!(max_t > 1e-4, "{max_t}");
        std::fs::write(&p, "1 2 3\n").unwrap();
        let e = read_chan(&p).unwrap_err().to_string();
        assert!(e.contains("m.chan") && e.contains("line 1"), "{e}");
    }
}
