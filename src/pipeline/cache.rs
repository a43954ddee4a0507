//! Plate observations cached in the run directory, one JSON file per camera and frame
//! (`RUN/observations/CAM/NNNN.json`), keyed by the plate file's SHA-256, the two models' ONNX
//! checksums, the undistorted pinhole and the observation options. A rerun, a second stage or
//! `facesolve calib check` reads them instead of running the networks again; a changed plate or
//! model makes a new entry. Failures (no face, low presence) are cached too.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::PipelineError;
use super::run::write_atomic;
use crate::energies::{ObserveOptions, PlateObservation};
use crate::networks::crop::FaceCrop;
use crate::networks::detector::{BoundingBox, Detection};

/// What an observation depends on, beyond the code.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObservationKey {
    pub plate_sha256: String,
    pub models_sha256: Vec<String>,
    /// fx fy cx cy width height of the undistorted pinhole.
    pub pinhole: [f64; 6],
    pub crop_margin: f64,
    pub jitter: Vec<[f64; 2]>,
    pub min_presence: f64,
    /// Bumped when the observation code changes what it computes.
    pub version: u32,
}

pub const OBSERVATION_VERSION: u32 = 1;

impl ObservationKey {
    pub fn new(
        plate: &Path,
        models_sha256: Vec<String>,
        pinhole: &facesolve_calib::PinholeCamera,
        options: &ObserveOptions,
    ) -> Result<Self, PipelineError> {
        let plate_sha256 =
            crate::networks::store::sha256_file(plate).map_err(|e| PipelineError::File {
                path: plate.to_path_buf(),
                message: e.to_string(),
            })?;
        Ok(Self {
            plate_sha256,
            models_sha256,
            pinhole: [
                pinhole.fx,
                pinhole.fy,
                pinhole.cx,
                pinhole.cy,
                pinhole.width as f64,
                pinhole.height as f64,
            ],
            crop_margin: options.crop.margin,
            jitter: options.jitter.0.clone(),
            min_presence: options.min_presence,
            version: OBSERVATION_VERSION,
        })
    }
}

/// A cached observation: the networks' result on one plate, or why it failed.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct CachedObservation {
    pub key: ObservationKey,
    pub camera: String,
    pub frame: i64,
    pub plate: PathBuf,
    #[serde(flatten)]
    pub outcome: Outcome,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    Observed(StoredObservation),
    Failed(String),
}

/// [`PlateObservation`] in a stable serialised form (plate pixels of the undistorted pinhole).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct StoredObservation {
    pub score: f32,
    pub bbox: [f32; 4],
    pub keypoints: Vec<[f32; 2]>,
    /// centre x, centre y, side, roll.
    pub crop: [f64; 4],
    pub crops: Vec<[f64; 4]>,
    pub targets: Vec<[f64; 2]>,
    pub presence: Option<f64>,
    pub plate_size: [usize; 2],
}

fn crop_array(c: &FaceCrop) -> [f64; 4] {
    [c.centre[0], c.centre[1], c.size, c.roll]
}

fn crop_from(a: &[f64; 4]) -> FaceCrop {
    FaceCrop {
        centre: [a[0], a[1]],
        size: a[2],
        roll: a[3],
    }
}

impl StoredObservation {
    pub fn from_observation(o: &PlateObservation) -> Self {
        let b = &o.detection.bbox;
        Self {
            score: o.detection.score,
            bbox: [b.x0, b.y0, b.x1, b.y1],
            keypoints: o.detection.keypoints.to_vec(),
            crop: crop_array(&o.crop),
            crops: o.crops.iter().map(crop_array).collect(),
            targets: o.targets.clone(),
            presence: o.presence,
            plate_size: [o.plate_size.0, o.plate_size.1],
        }
    }

    pub fn to_observation(
        &self,
        camera: &str,
        frame: i64,
        plate: &Path,
    ) -> Option<PlateObservation> {
        let keypoints = self.keypoints.clone().try_into().ok()?;
        if self.crops.is_empty() || self.targets.is_empty() {
            return None;
        }
        Some(PlateObservation {
            camera: camera.into(),
            frame,
            plate: Some(plate.to_path_buf()),
            detection: Detection {
                score: self.score,
                bbox: BoundingBox {
                    x0: self.bbox[0],
                    y0: self.bbox[1],
                    x1: self.bbox[2],
                    y1: self.bbox[3],
                },
                keypoints,
            },
            crop: crop_from(&self.crop),
            crops: self.crops.iter().map(crop_from).collect(),
            targets: self.targets.clone(),
            presence: self.presence,
            plate_size: (self.plate_size[0], self.plate_size[1]),
        })
    }
}

/// The cache directory of one run.
pub struct ObservationCache {
    dir: PathBuf,
}

impl ObservationCache {
    pub fn new(run: &Path) -> Self {
        Self {
            dir: run.join("observations"),
        }
    }

    pub fn path(&self, camera: &str, frame: i64) -> PathBuf {
        self.dir.join(camera).join(format!("{frame:04}.json"))
    }

    /// The cached entry for `key`, `None` when absent or made from other inputs. An entry that
    /// cannot be parsed is an error naming the file (the cache is written atomically, so a
    /// broken entry was edited or damaged by something else).
    pub fn get(
        &self,
        camera: &str,
        frame: i64,
        key: &ObservationKey,
    ) -> Result<Option<CachedObservation>, PipelineError> {
        let path = self.path(camera, frame);
        let text = match std::fs::read_to_string(&path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => {
                return Err(PipelineError::File {
                    path,
                    message: format!("cannot read the cached observation: {e}"),
                });
            }
        };
        let entry: CachedObservation =
            serde_json::from_str(&text).map_err(|e| PipelineError::File {
                path: path.clone(),
                message: format!(
                    "unreadable cached observation ({e}); delete it to recompute the plate's observation"
                ),
            })?;
        if entry.key != *key || entry.camera != camera || entry.frame != frame {
            tracing::info!(path = %path.display(), "cached observation is stale; recomputing");
            return Ok(None);
        }
        Ok(Some(entry))
    }

    pub fn put(&self, entry: &CachedObservation) -> Result<(), PipelineError> {
        let path = self.path(&entry.camera, entry.frame);
        let text = serde_json::to_string_pretty(entry).expect("observations serialise");
        write_atomic(&path, text.as_bytes())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn key() -> ObservationKey {
        ObservationKey {
            plate_sha256: "ab".into(),
            models_sha256: vec!["cd".into()],
            pinhole: [1.0, 1.0, 0.0, 0.0, 4.0, 3.0],
            crop_margin: 1.5,
            jitter: vec![[0.0, 0.0]],
            min_presence: 0.5,
            version: OBSERVATION_VERSION,
        }
    }

    #[test]
    fn entries_round_trip_go_stale_and_name_broken_files() {
        let dir = tempfile::tempdir().unwrap();
        let cache = ObservationCache::new(dir.path());
        assert!(cache.get("cam0", 3, &key()).unwrap().is_none());
        let entry = CachedObservation {
            key: key(),
            camera: "cam0".into(),
            frame: 3,
            plate: "p.exr".into(),
            outcome: Outcome::Failed("no face".into()),
        };
        cache.put(&entry).unwrap();
        let got = cache.get("cam0", 3, &key()).unwrap().unwrap();
        assert!(matches!(got.outcome, Outcome::Failed(ref m) if m == "no face"));
        let mut other = key();
        other.plate_sha256 = "ef".into();
        assert!(cache.get("cam0", 3, &other).unwrap().is_none());
        std::fs::write(cache.path("cam0", 3), "{ not json").unwrap();
        let e = cache.get("cam0", 3, &key()).unwrap_err().to_string();
        assert!(e.contains("0003.json") && e.contains("unreadable"), "{e}");
    }
}
