//! Plate flow between two frames of one camera, on the undistorted plates, cached in the run:
//! `RUN/flow/CAM/AAAA-BBBB.exr` (the flow from frame A's plate to frame B's, `u` and `v`
//! channels, undistorted pixels; docs/conventions.md "Pixels") beside `AAAA-BBBB.json`, its
//! key (both plates' SHA-256, the undistorted pinhole and the engine). A cached flow whose key
//! differs (a plate replaced, another engine) is computed again.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use facesolve_calib::PinholeCamera;
use facesolve_cameras::CameraSet;
use serde::{Deserialize, Serialize};

use super::PipelineError;
use super::camera::SolveCamera;
use super::run::write_atomic;
use crate::energies::encode::encode_plate;
use crate::networks::flow::dis::{DisFlow, DisPreset};
use crate::networks::flow::{FlowField, OpticalFlow};

/// What a cached flow was computed from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct FlowKey {
    plates_sha256: [String; 2],
    pinhole: [f64; 4],
    size: [u32; 2],
    engine: String,
}

/// The run's plate flows.
pub struct PlateFlows {
    root: PathBuf,
    engine: DisFlow,
    engine_name: &'static str,
    /// Plate files' SHA-256, by path, for this process.
    plate_sha256: Mutex<HashMap<PathBuf, String>>,
}

impl PlateFlows {
    /// DIS (OpenCV's Dense Inverse Search, medium preset) on the plates' 8-bit luma.
    pub fn new(run_root: &Path) -> Result<Self, PipelineError> {
        let engine = DisFlow::new(DisPreset::Medium)
            .map_err(|e| PipelineError::Invalid(format!("plate flow engine: {e}")))?;
        Ok(Self {
            root: run_root.join("flow"),
            engine,
            engine_name: "opencv-dis-medium",
            plate_sha256: Mutex::new(HashMap::new()),
        })
    }

    fn paths(&self, camera: &str, a: i64, b: i64) -> (PathBuf, PathBuf) {
        let dir = self.root.join(camera);
        (
            dir.join(format!("{a:04}-{b:04}.exr")),
            dir.join(format!("{a:04}-{b:04}.json")),
        )
    }

    fn key(
        &self,
        set: &CameraSet,
        cam: &SolveCamera,
        a: i64,
        b: i64,
    ) -> Result<FlowKey, PipelineError> {
        let sha = |frame: i64| -> Result<String, PipelineError> {
            let path = cam.require_plate_path(set, frame)?;
            // Every frame's plate is keyed into the flows to both its neighbours, both ways,
            // for the check, the infill and each refinement sweep: hashed once.
            if let Some(h) = self.plate_sha256.lock().expect("hash memo").get(&path) {
                return Ok(h.clone());
            }
            let h =
                crate::networks::store::sha256_file(&path).map_err(|e| PipelineError::Plate {
                    camera: cam.name().into(),
                    frame,
                    path: path.clone(),
                    message: format!("cannot read: {e}"),
                })?;
            self.plate_sha256
                .lock()
                .expect("hash memo")
                .insert(path, h.clone());
            Ok(h)
        };
        let p: &PinholeCamera = &cam.pinhole;
        Ok(FlowKey {
            plates_sha256: [sha(a)?, sha(b)?],
            pinhole: [p.fx, p.fy, p.cx, p.cy],
            size: [p.width, p.height],
            engine: self.engine_name.into(),
        })
    }

    /// The flow from `a`'s undistorted plate to `b`'s, from the cache or computed (then cached).
    pub fn flow(
        &self,
        set: &CameraSet,
        cam: &SolveCamera,
        a: i64,
        b: i64,
    ) -> Result<FlowField, PipelineError> {
        let key = self.key(set, cam, a, b)?;
        let (exr, json) = self.paths(cam.name(), a, b);
        if let Ok(text) = std::fs::read_to_string(&json)
            && serde_json::from_str::<FlowKey>(&text).ok().as_ref() == Some(&key)
            && exr.is_file()
        {
            let field = FlowField::read_exr(&exr).map_err(|e| PipelineError::File {
                path: exr.clone(),
                message: format!("{e}; delete it to compute the flow again"),
            })?;
            if (field.width, field.height) == (key.size[0] as usize, key.size[1] as usize) {
                return Ok(field);
            }
        }
        let encoded = |frame: i64| -> Result<_, PipelineError> {
            let plate = cam.undistorted_plate(set, frame)?;
            encode_plate(&plate).map_err(|message| PipelineError::Plate {
                camera: cam.name().into(),
                frame,
                path: cam.plate_path(set, frame).unwrap_or_default(),
                message,
            })
        };
        let field =
            self.engine
                .flow(&encoded(a)?, &encoded(b)?)
                .map_err(|e| PipelineError::Camera {
                    camera: cam.name().into(),
                    message: format!("plate flow {a} -> {b}: {e}"),
                })?;
        // The EXR first: a key without its flow is never left behind.
        let tmp = exr.with_extension("exr.tmp");
        std::fs::create_dir_all(exr.parent().unwrap_or(Path::new("."))).map_err(|e| {
            PipelineError::File {
                path: exr.clone(),
                message: format!("cannot write: {e}"),
            }
        })?;
        field.write_exr(&tmp).map_err(|e| PipelineError::File {
            path: tmp.clone(),
            message: e.to_string(),
        })?;
        std::fs::rename(&tmp, &exr).map_err(|e| PipelineError::File {
            path: exr.clone(),
            message: format!("cannot write: {e}"),
        })?;
        write_atomic(
            &json,
            (serde_json::to_string_pretty(&key).expect("serialises") + "\n").as_bytes(),
        )?;
        Ok(field)
    }
}
