//! Do the pretrained networks see the actor? BlazeFace and FaceMesh on every 8-bit sRGB plate of
//! a written shoot, as a user would run them (issue 6's detection bar: the face is found on at
//! least 95% of the non-occluded plates and not found under the hand). Only the shoot's files
//! are used: the manifest, the camera models, the PNG plates and `matchmove.json`.

use std::path::Path;

use facesolve::networks::crop::{CropOptions, FaceCrop, FloatImage};
use facesolve::networks::detector::FaceDetector;
use facesolve::networks::landmarks::{FaceMeshLandmarks, landmarks_in_plate};
use facesolve::networks::{ModelStore, Network};
use facesolve::rig::Rig;
use facesolve::rig::demo::CANONICAL_VERTICES;
use facesolve_cameras::{PlatePattern, Shoot};

use crate::SynthError;
use crate::truth::{read_truth, truth_params};

/// FaceMesh's face-presence probability above which the crop holds a face.
pub const MIN_PRESENCE: f64 = 0.5;

/// The networks' verdict on one plate.
#[derive(Clone, Debug)]
pub struct PlateDetection {
    pub camera: String,
    pub frame: i64,
    pub occluded: bool,
    /// Best BlazeFace score of a detection centred on the true face, if any.
    pub score: Option<f32>,
    /// FaceMesh presence on that detection's crop.
    pub presence: Option<f64>,
}

impl PlateDetection {
    /// The face was found: a detection on the true face whose crop FaceMesh accepts.
    pub fn found(&self) -> bool {
        self.presence.is_some_and(|p| p >= MIN_PRESENCE)
    }
}

#[derive(Clone, Debug, Default)]
pub struct DetectionReport {
    pub plates: Vec<PlateDetection>,
}

impl DetectionReport {
    /// (found, total) over the occluded or the non-occluded plates.
    pub fn count(&self, occluded: bool) -> (usize, usize) {
        let sel: Vec<_> = self
            .plates
            .iter()
            .filter(|p| p.occluded == occluded)
            .collect();
        (sel.iter().filter(|p| p.found()).count(), sel.len())
    }

    pub fn summary(&self) -> String {
        let (f, n) = self.count(false);
        let (fo, no) = self.count(true);
        let pct = |a: usize, b: usize| {
            if b == 0 {
                0.0
            } else {
                100.0 * a as f64 / b as f64
            }
        };
        format!(
            "face found on {f}/{n} non-occluded plates ({:.1}%), on {fo}/{no} occluded plates ({:.1}%)",
            pct(f, n),
            pct(fo, no)
        )
    }
}

fn net_err(e: impl std::fmt::Display) -> SynthError {
    SynthError::Options(format!("networks: {e}"))
}

/// The networks loaded once, for checking several shoots.
pub struct Networks {
    detector: FaceDetector<Network>,
    facemesh: FaceMeshLandmarks<Network>,
}

impl Networks {
    /// The pinned BlazeFace and FaceMesh (`facesolve models fetch`).
    pub fn load() -> Result<Self, SynthError> {
        let store = ModelStore::open_default().map_err(net_err)?;
        Ok(Self {
            detector: FaceDetector::load(&store).map_err(net_err)?,
            facemesh: FaceMeshLandmarks::load(&store).map_err(net_err)?,
        })
    }

    /// The verdict on one 8-bit RGB plate whose true face box is `face` (x0, y0, x1, y1).
    pub fn check_plate(
        &self,
        rgb: &image::RgbImage,
        face: [f64; 4],
    ) -> Result<(Option<f32>, Option<f64>), SynthError> {
        let plate = FloatImage::from_rgb8(rgb);
        let on_face = self
            .detector
            .detect(&plate)
            .map_err(net_err)?
            .into_iter()
            .find(|d| {
                let [cx, cy] = d.bbox.centre().map(|v| v as f64);
                (face[0]..=face[2]).contains(&cx) && (face[1]..=face[3]).contains(&cy)
            });
        let Some(det) = on_face else {
            return Ok((None, None));
        };
        let crop = FaceCrop::from_detection(&det, &CropOptions::default());
        let lm = landmarks_in_plate(&self.facemesh, &plate, &crop).map_err(net_err)?;
        Ok((Some(det.score), Some(lm.presence.unwrap_or(0.0))))
    }

    /// Every sRGB plate of the shoot whose manifest is `dir/shoot.toml`.
    pub fn check_shoot(&self, dir: &Path) -> Result<DetectionReport, SynthError> {
        let shoot = Shoot::read(&dir.join("shoot.toml"))?;
        let truth_path = shoot.resolve(
            shoot
                .manifest
                .matchmove
                .truth_json
                .as_deref()
                .ok_or_else(|| SynthError::Options("the shoot has no truth_json".into()))?,
        );
        let truth = read_truth(&truth_path)?;
        let rig_spec = (truth.rig.as_deref())
            .ok_or_else(|| SynthError::Options(format!("{}: no rig", truth_path.display())))?;
        let rig = Rig::load(rig_spec)?;
        let mut report = DetectionReport::default();
        for entry in &shoot.manifest.camera {
            let camera = shoot
                .cameras
                .get(&entry.name)
                .map_err(|e| SynthError::Camera(format!("{}: {e}", entry.name)))?;
            let pattern = entry.plates_srgb.as_deref().ok_or_else(|| {
                SynthError::Options(format!("camera {} has no plates_srgb", entry.name))
            })?;
            let pattern = PlatePattern::parse(pattern)
                .map_err(|e| SynthError::Camera(format!("{}: {e}", entry.name)))?;
            for (&frame, t) in &truth.track.frames {
                let path = shoot.resolve(&pattern.path(frame));
                let rgb = image::open(&path)
                    .map_err(|e| SynthError::Format {
                        path: path.clone(),
                        message: e.to_string(),
                    })?
                    .to_rgb8();
                let x = rig.evaluate(&truth_params(t))?.positions;
                let mut face = [
                    f64::INFINITY,
                    f64::INFINITY,
                    f64::NEG_INFINITY,
                    f64::NEG_INFINITY,
                ];
                for p in &x[..CANONICAL_VERTICES.min(x.len())] {
                    let q = camera.model.project_reference(p);
                    face = [
                        face[0].min(q.x),
                        face[1].min(q.y),
                        face[2].max(q.x),
                        face[3].max(q.y),
                    ];
                }
                let (score, presence) = self.check_plate(&rgb, face)?;
                let occluded = t.occluded.unwrap_or(false);
                tracing::debug!(
                    "{} frame {frame}: occluded {occluded}, score {score:?}, presence {presence:?}",
                    entry.name,
                );
                report.plates.push(PlateDetection {
                    camera: entry.name.clone(),
                    frame,
                    occluded,
                    score,
                    presence,
                });
            }
        }
        Ok(report)
    }
}
