//! The shoot manifest, `shoot.toml` (format: docs/shoot.md): the cameras with their calibration
//! files and plate patterns, the frame range, the frame rate, the rig and the reference
//! matchmove. Paths in the manifest are relative to the manifest's directory.

use std::path::{Path, PathBuf};

use facesolve_calib::CameraModel;
use serde::{Deserialize, Serialize};

use crate::{CameraSet, PlatePattern, PlateSequence, ShootCamera};

#[derive(Debug, thiserror::Error)]
pub enum ShootError {
    #[error("{path}: {message}")]
    Manifest { path: PathBuf, message: String },
    #[error("{path}: camera '{camera}': {message}")]
    Camera {
        path: PathBuf,
        camera: String,
        message: String,
    },
}

/// The most frames a shoot may hold: about 11.5 hours at 24 fps. Far beyond any face shoot, and a
/// bound on everything that is sized by the frame range.
pub const MAX_FRAMES: i64 = 1_000_000;

/// `[shoot]`: frame range, rate and reference camera.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShootInfo {
    pub name: String,
    pub fps: f64,
    pub first_frame: i64,
    pub last_frame: i64,
    /// The camera whose frame is the reference frame of the extrinsics and the matchmove.
    pub reference_camera: String,
}

/// `[rig]`: the rig the solver is given. `spec` is what `Rig::load` accepts (e.g. `demo`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RigInfo {
    pub spec: String,
}

/// `[matchmove]`: reference matchmoves, each optional.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MatchmoveInfo {
    /// Per-frame ground truth (rigid transform, jaw, blendshape weights, occlusion), JSON.
    pub truth_json: Option<PathBuf>,
    /// The same rigid transform as a Nuke .chan.
    pub truth_chan: Option<PathBuf>,
    /// A hand-tracked style reference: truth plus drift and jitter, Nuke .chan.
    pub artist_chan: Option<PathBuf>,
}

/// `[solve]`: settings of `facesolve solve` that belong to the shoot, each optional.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SolveInfo {
    /// The near-neutral frame the appearance (texture and lighting) is fitted on; chosen
    /// automatically when absent.
    pub appearance_frame: Option<i64>,
}

impl SolveInfo {
    pub fn is_empty(&self) -> bool {
        self.appearance_frame.is_none()
    }
}

/// One `[[camera]]` entry.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraEntry {
    pub name: String,
    /// mrcal `.cameramodel` (or OpenCV YAML/JSON) file.
    pub model: PathBuf,
    /// Linear (EXR) plate pattern, e.g. `plates/cam0/plate.%04d.exr`.
    pub plates: String,
    /// Optional display-referred copy of the plates (PNG, sRGB).
    pub plates_srgb: Option<String>,
}

/// The manifest as written on disk.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShootManifest {
    pub shoot: ShootInfo,
    pub rig: RigInfo,
    #[serde(default)]
    pub matchmove: MatchmoveInfo,
    #[serde(default, skip_serializing_if = "SolveInfo::is_empty")]
    pub solve: SolveInfo,
    pub camera: Vec<CameraEntry>,
}

/// A read manifest with its cameras loaded.
#[derive(Clone, Debug)]
pub struct Shoot {
    pub manifest: ShootManifest,
    /// The manifest's directory; relative paths resolve against it.
    pub root: PathBuf,
    pub cameras: CameraSet,
}

impl ShootManifest {
    /// The manifest's camera names, or those of `requested` in its order without repeats;
    /// the error names a camera the manifest does not have and lists the ones it has.
    pub fn select_cameras(&self, requested: Option<&[String]>) -> Result<Vec<String>, String> {
        let all: Vec<String> = self.camera.iter().map(|c| c.name.clone()).collect();
        let Some(list) = requested else {
            return Ok(all);
        };
        let mut names: Vec<String> = Vec::with_capacity(list.len());
        for n in list {
            if !all.contains(n) {
                return Err(format!("names no camera '{n}' (it has {})", all.join(", ")));
            }
            if !names.contains(n) {
                names.push(n.clone());
            }
        }
        Ok(names)
    }

    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("a manifest serialises to TOML")
    }

    pub fn write(&self, path: &Path) -> Result<(), ShootError> {
        std::fs::write(path, self.to_toml()).map_err(|e| ShootError::Manifest {
            path: path.to_path_buf(),
            message: e.to_string(),
        })
    }

    /// Parses and checks the manifest without touching the files it names.
    pub fn parse(text: &str, path: &Path) -> Result<Self, ShootError> {
        let bad = |message: String| ShootError::Manifest {
            path: path.to_path_buf(),
            message,
        };
        let m: ShootManifest = toml::from_str(text).map_err(|e| bad(e.to_string()))?;
        if m.camera.is_empty() {
            return Err(bad("no [[camera]] entries".into()));
        }
        if m.shoot.last_frame < m.shoot.first_frame {
            return Err(bad(format!(
                "frame range {}..={} is empty",
                m.shoot.first_frame, m.shoot.last_frame
            )));
        }
        let count = m.shoot.last_frame as i128 - m.shoot.first_frame as i128 + 1;
        if count > MAX_FRAMES as i128 {
            return Err(bad(format!(
                "frame range {}..={} holds {count} frames; a shoot has at most {MAX_FRAMES} frames",
                m.shoot.first_frame, m.shoot.last_frame
            )));
        }
        if !(m.shoot.fps.is_finite() && m.shoot.fps > 0.0) {
            return Err(bad(format!("fps must be positive, got {}", m.shoot.fps)));
        }
        for (i, c) in m.camera.iter().enumerate() {
            if m.camera[..i].iter().any(|o| o.name == c.name) {
                return Err(bad(format!("camera '{}' is listed twice", c.name)));
            }
        }
        if !m.camera.iter().any(|c| c.name == m.shoot.reference_camera) {
            return Err(bad(format!(
                "reference camera '{}' is not among the cameras",
                m.shoot.reference_camera
            )));
        }
        Ok(m)
    }
}

impl Shoot {
    /// Reads `shoot.toml` and the camera models it names.
    pub fn read(path: &Path) -> Result<Self, ShootError> {
        let text = facesolve_calib::read_text(path).map_err(|e| ShootError::Manifest {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        let manifest = ShootManifest::parse(&text, path)?;
        let root = path
            .parent()
            .map(Path::to_path_buf)
            .unwrap_or_else(|| PathBuf::from("."));
        let mut set: Option<CameraSet> = None;
        let mut others = Vec::new();
        for c in &manifest.camera {
            let bad = |message: String| ShootError::Camera {
                path: path.to_path_buf(),
                camera: c.name.clone(),
                message,
            };
            let model = CameraModel::read(&root.join(&c.model)).map_err(|e| bad(e.to_string()))?;
            let pattern = PlatePattern::parse(&c.plates).map_err(|e| bad(e.to_string()))?;
            let plates = PlateSequence::new(
                pattern,
                manifest.shoot.first_frame,
                manifest.shoot.last_frame,
            )
            .map_err(|e| bad(e.to_string()))?;
            let cam = ShootCamera {
                name: c.name.clone(),
                model,
                plates: Some(plates),
            };
            if c.name == manifest.shoot.reference_camera {
                set = Some(CameraSet::new(cam, root.clone()));
            } else {
                others.push(cam);
            }
        }
        let mut cameras = set.expect("parse checked the reference camera is listed");
        for cam in others {
            let name = cam.name.clone();
            cameras.add(cam).map_err(|e| ShootError::Camera {
                path: path.to_path_buf(),
                camera: name,
                message: e.to_string(),
            })?;
        }
        Ok(Self {
            manifest,
            root,
            cameras,
        })
    }

    /// A path from the manifest, resolved against its directory.
    pub fn resolve(&self, p: &Path) -> PathBuf {
        self.root.join(p)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn camera_selection_keeps_order_drops_repeats_and_names_unknown_cameras() {
        let shoot = ShootManifest::parse(GOOD, Path::new("shoot.toml")).unwrap();
        let names: Vec<String> = shoot.camera.iter().map(|c| c.name.clone()).collect();
        assert_eq!(shoot.select_cameras(None).unwrap(), names);
        let first = names[0].clone();
        let picked = shoot
            .select_cameras(Some(&[first.clone(), first.clone()]))
            .unwrap();
        assert_eq!(picked, vec![first]);
        let err = shoot
            .select_cameras(Some(&["nope".to_string()]))
            .unwrap_err();
        assert!(err.contains("'nope'") && err.contains(&names[0]), "{err}");
    }

    const GOOD: &str = r#"
[shoot]
name = "t"
fps = 24.0
first_frame = 1
last_frame = 4
reference_camera = "cam0"

[rig]
spec = "demo"

[[camera]]
name = "cam0"
model = "cameras/cam0.cameramodel"
plates = "plates/cam0/plate.%04d.exr"
"#;

    #[test]
    fn parses_and_round_trips() {
        let m = ShootManifest::parse(GOOD, Path::new("shoot.toml")).unwrap();
        assert_eq!(m.shoot.last_frame, 4);
        assert_eq!(m.camera[0].plates, "plates/cam0/plate.%04d.exr");
        let again = ShootManifest::parse(&m.to_toml(), Path::new("x.toml")).unwrap();
        assert_eq!(again, m);
    }

    #[test]
    fn rejects_unknown_reference_and_names_the_file() {
        let bad = GOOD.replace("reference_camera = \"cam0\"", "reference_camera = \"cam9\"");
        let e = ShootManifest::parse(&bad, Path::new("dir/shoot.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("dir/shoot.toml") && e.contains("cam9"), "{e}");
        let empty = GOOD.replace("last_frame = 4", "last_frame = 0");
        assert!(ShootManifest::parse(&empty, Path::new("s.toml")).is_err());
    }
}
