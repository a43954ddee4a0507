//! A plate's observation (detector, crop, landmark targets) through the run's cache
//! ([`super::cache`]): `facesolve solve` and `facesolve calib check` both observe plates here,
//! so one run directory's `observations/` serves both.

use std::path::Path;
use std::sync::Arc;

use facesolve_cameras::{CameraSet, LinearImage};

use super::PipelineError;
use super::cache::{
    CachedObservation, ObservationCache, ObservationKey, Outcome, StoredObservation,
};
use super::camera::SolveCamera;
use crate::energies::observe_plate_linear;
use crate::energies::{EnergyError, ObserveOptions, PlateObservation, SharedNetwork};
use crate::networks::detector::FaceDetector;
use crate::networks::engine::Network;
use crate::networks::landmarks::FaceMeshLandmarks;
use crate::networks::store::ModelStore;

/// The networks, their checksums, the observation options and the cache.
pub struct Observer {
    pub detector: FaceDetector<Network>,
    pub network: SharedNetwork,
    pub models_sha256: Vec<String>,
    pub options: ObserveOptions,
    pub cache: ObservationCache,
}

/// A camera's plate at a frame: the observation or why there is none, and the undistorted
/// plate when it was asked for or had to be read.
pub struct Observed {
    pub observation: Result<PlateObservation, String>,
    pub plate: Option<Arc<LinearImage>>,
    /// The observation came from the cache.
    pub cached: bool,
}

impl Observer {
    /// Loads the networks from the default model store; the cache is `run/observations`.
    pub fn load(run: &Path, options: ObserveOptions) -> Result<Self, PipelineError> {
        let store =
            ModelStore::open_default().map_err(|e| PipelineError::Invalid(e.to_string()))?;
        let models_sha256 = super::models_sha256(&store)?;
        let detector =
            FaceDetector::load(&store).map_err(|e| PipelineError::Invalid(e.to_string()))?;
        let network: SharedNetwork = Arc::new(
            FaceMeshLandmarks::load(&store).map_err(|e| PipelineError::Invalid(e.to_string()))?,
        );
        Ok(Self {
            detector,
            network,
            models_sha256,
            options,
            cache: ObservationCache::new(run),
        })
    }

    /// The observation of `cam`'s plate at `frame`, from the cache or the networks (then
    /// cached). With `need_plate` the undistorted plate is returned too; without it a cached
    /// observation does not read more of the plate than its checksum.
    pub fn observe(
        &self,
        set: &CameraSet,
        cam: &SolveCamera,
        frame: i64,
        need_plate: bool,
    ) -> Result<Observed, PipelineError> {
        let path = cam.require_plate_path(set, frame)?;
        if !path.is_file() {
            return Err(PipelineError::Plate {
                camera: cam.name().into(),
                frame,
                path,
                message: "missing".into(),
            });
        }
        let mut plate = if need_plate {
            Some(Arc::new(cam.undistorted_plate(set, frame)?))
        } else {
            None
        };
        let key = ObservationKey::new(
            &path,
            self.models_sha256.clone(),
            &cam.pinhole,
            &self.options,
        )?;
        if let Some(entry) = self.cache.get(cam.name(), frame, &key)? {
            let observation = match entry.outcome {
                Outcome::Observed(o) => o
                    .to_observation(cam.name(), frame, &path)
                    .ok_or_else(|| PipelineError::File {
                        path: self.cache.path(cam.name(), frame),
                        message: "cached observation has no crop or landmarks".into(),
                    })
                    .map(Ok)?,
                Outcome::Failed(m) => Err(m),
            };
            return Ok(Observed {
                observation,
                plate,
                cached: true,
            });
        }
        let linear = match &plate {
            Some(p) => p.clone(),
            None => Arc::new(cam.undistorted_plate(set, frame)?),
        };
        let observation = match observe_plate_linear(
            &self.detector,
            self.network.as_ref(),
            &linear,
            cam.name(),
            frame,
            &self.options,
        ) {
            Ok(o) => Ok(o.with_plate_path(&path)),
            Err(e @ (EnergyError::NoFace { .. } | EnergyError::LowPresence { .. })) => {
                Err(e.at_plate(&path).to_string())
            }
            Err(e) => return Err(e.into()),
        };
        self.cache.put(&CachedObservation {
            key,
            camera: cam.name().into(),
            frame,
            plate: path,
            outcome: match &observation {
                Ok(o) => Outcome::Observed(StoredObservation::from_observation(o)),
                Err(m) => Outcome::Failed(m.clone()),
            },
        })?;
        if need_plate {
            plate = Some(linear);
        }
        Ok(Observed {
            observation,
            plate,
            cached: false,
        })
    }
}
