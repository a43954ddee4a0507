//! Deep-energy residual blocks (Bao et al., extended to calibrated multi-camera capture): the
//! "residual blocks" room of docs/architecture.md.
//!
//! - [`observation`]: the targets `N(F*)`: detect the face on an undistorted plate, fix the crop
//!   and run the landmark network once.
//! - [`encode`]: how linear-light images (plates, renders) become network pixel values, with the
//!   derivative that carries render tangents along.
//! - [`weights`]: per-landmark weights (interior landmarks over the mask's rim).
//! - [`blocks`]: what every block shares: the rig's shading ([`Appearance`]), the solver
//!   parameter blocks a block holds ([`RigBlocks`]), the robust map of a residual vector.
//! - [`prior`]: quadratic priors and L2 regularisers on parameter blocks.
//! - [`landmark`]: [`LandmarkBlock`], one residual block per (camera, frame):
//!   `r = N(F(p)) - N(F*)` in plate pixels, Jacobian by the network's JVP of the render's
//!   tangent images, implementing [`crate::solver::CostFunction`].
//! - [`photometric`]: [`PhotometricBlock`], `r = (F(p) - I) / sigma` per pixel over a window
//!   around the face, with the fitted appearance: the refinement once the render looks like
//!   the plate.
//! - [`stereo`]: [`StereoBlock`], per frame seen by two cameras: one plate's colour minus the
//!   other's at points of the rig's surface, `(I_a(pi_a(X)) - I_b(pi_b(X))) / sigma`, which
//!   needs no texture.
//!
//! Units, sign and weights: docs/conventions.md, section "Landmark residuals". Measurements:
//! docs/energies.md.
//!
//! # Example: rigid alignment of one frame seen by two cameras
//!
//! ```no_run
//! use std::sync::Arc;
//! use facesolve::calib::PinholeCamera;
//! use facesolve::cameras::LinearImage;
//! use facesolve::energies::*;
//! use facesolve::networks::{ModelStore, detector::FaceDetector, landmarks::FaceMeshLandmarks};
//! use facesolve::render::MeshTopology;
//! use facesolve::rig::{DemoOptions, Rig, RigParams};
//! use facesolve::solver::{Loss, Problem, SolverOptions};
//! use nalgebra::Vector3;
//!
//! /// `views`: (camera name, undistorted pinhole camera, undistorted plate) per camera.
//! fn solve_rigid(
//!     views: &[(&str, PinholeCamera, LinearImage)],
//!     frame: i64,
//!     initial: &RigParams,
//! ) -> anyhow::Result<RigParams> {
//!     let store = ModelStore::open_default()?;
//!     let detector = FaceDetector::load(&store)?;
//!     let network: SharedNetwork = Arc::new(FaceMeshLandmarks::load(&store)?);
//!     let rig = Arc::new(Rig::demo(&DemoOptions::default())?);
//!     let topology = Arc::new(MeshTopology::new(rig.triangles()));
//!     let appearance = Arc::new(Appearance::for_rig(&rig, Vector3::new(0.3, -0.5, -1.0)));
//!     let weights = LandmarkWeights::facemesh_interior_over_rim(0.25);
//!     let options = ObserveOptions { jitter: CropJitter::grid(2, 1.0), ..Default::default() };
//!
//!     let mut problem = Problem::new();
//!     let pose = problem.add_parameter_block(&RigBlocks::rigid().values(initial)[0]);
//!     for (name, camera, plate) in views {
//!         let obs = observe_plate_linear(&detector, network.as_ref(), plate, name, frame, &options)?;
//!         let block = LandmarkBlock::new(
//!             rig.clone(), topology.clone(), appearance.clone(), network.clone(),
//!             *camera, obs, &weights, RigBlocks::rigid(), initial.clone(),
//!         )?;
//!         problem.add_residual_block(block, Loss::Huber(3.0), &[pose])?;
//!     }
//!     problem.solve(&SolverOptions {
//!         max_iterations: 20,
//!         initial_trust_region_radius: 1.0, // Jacobi-scaled units
//!         ..Default::default()
//!     })?;
//!     let mut solved = initial.clone();
//!     RigBlocks::rigid().apply(&mut solved, &[problem.parameters(pose)]);
//!     Ok(solved)
//! }
//! ```

pub mod blocks;
pub mod encode;
pub mod flow;
pub mod landmark;
pub mod observation;
pub mod photometric;
pub mod prior;
pub mod stereo;
pub mod weights;

pub use blocks::{Appearance, EvalTimes, RigBlock, RigBlocks};
pub use flow::{FlowBlock, FlowOptions};
pub use landmark::{LandmarkBlock, LandmarkBlockEval, RenderPath, SharedNetwork};
pub use observation::{
    CropJitter, ObserveOptions, PlateObservation, observe_plate, observe_plate_linear,
};
pub use photometric::PhotometricBlock;
pub use prior::PriorBlock;
pub use stereo::{StereoBlock, StereoOptions};
pub use weights::{FACEMESH_FACE_OVAL, LandmarkWeights};

use std::path::PathBuf;

use crate::solver::CostError;

/// Residuals and, per parameter block asked for, the row-major `residuals x size` Jacobian.
pub type BlockEval = (Vec<f64>, Vec<Option<Vec<f64>>>);

/// The [`crate::solver::CostFunction::evaluate`] adapter of the energy blocks: asks `evaluate`
/// for the Jacobians the solver wants (of `blocks` parameter blocks), copies what it gives into
/// the solver's buffers, and turns its error into the reason the solver reports.
pub(crate) fn evaluate_into(
    blocks: usize,
    residuals: &mut [f64],
    jacobians: Option<&mut [Option<&mut [f64]>]>,
    evaluate: impl FnOnce(&[bool]) -> Result<BlockEval, EnergyError>,
) -> Result<(), CostError> {
    let want: Vec<bool> = match &jacobians {
        Some(j) => j.iter().map(Option::is_some).collect(),
        None => vec![false; blocks],
    };
    let (r, jac) = evaluate(&want).map_err(|e| CostError::new(e.to_string()))?;
    residuals.copy_from_slice(&r);
    if let Some(dst) = jacobians {
        for (d, s) in dst.iter_mut().zip(jac) {
            if let (Some(d), Some(s)) = (d.as_deref_mut(), s) {
                d.copy_from_slice(&s);
            }
        }
    }
    Ok(())
}

/// What failed while building or evaluating a deep-energy term. Names the camera and frame.
#[derive(Debug, thiserror::Error)]
pub enum EnergyError {
    #[error(
        "no face detected on the plate{} of camera '{camera}' at frame {frame}",
        plate_suffix(plate)
    )]
    NoFace {
        camera: String,
        frame: i64,
        plate: Option<PathBuf>,
    },
    #[error(
        "camera '{camera}' frame {frame}{}: {network} face presence {presence:.3} is below {threshold}",
        plate_suffix(plate)
    )]
    LowPresence {
        camera: String,
        frame: i64,
        plate: Option<PathBuf>,
        network: String,
        presence: f64,
        threshold: f64,
    },
    #[error("camera '{camera}' frame {frame}: face detection failed: {source}")]
    Detector {
        camera: String,
        frame: i64,
        #[source]
        source: crate::networks::detector::DetectorError,
    },
    #[error("camera '{camera}' frame {frame}: landmark network failed: {source}")]
    Landmarks {
        camera: String,
        frame: i64,
        #[source]
        source: crate::networks::landmarks::LandmarkError,
    },
    #[error("camera '{camera}' frame {frame}: render failed: {source}")]
    Render {
        camera: String,
        frame: i64,
        #[source]
        source: crate::render::RenderError,
    },
    #[error("camera '{camera}' frame {frame}: rig evaluation failed: {source}")]
    Rig {
        camera: String,
        frame: i64,
        #[source]
        source: crate::rig::RigError,
    },
    #[error("camera '{camera}' frame {frame}: cannot read the plate: {source}")]
    Plate {
        camera: String,
        frame: i64,
        #[source]
        source: facesolve_cameras::CameraSetError,
    },
    #[error("camera '{camera}' frame {frame}: cannot undistort the plate {}: {source}", plate.display())]
    Undistort {
        camera: String,
        frame: i64,
        plate: PathBuf,
        #[source]
        source: facesolve_cameras::UndistortError,
    },
    #[error("camera '{camera}' frame {frame}: {message}")]
    Invalid {
        camera: String,
        frame: i64,
        message: String,
    },
}

impl EnergyError {
    /// Names the plate file in a "no face" or "low presence" error, e.g.
    /// `observe_plate_linear(..).map_err(|e| e.at_plate(&path))`.
    pub fn at_plate(mut self, path: impl Into<PathBuf>) -> Self {
        if let EnergyError::NoFace { plate, .. } | EnergyError::LowPresence { plate, .. } =
            &mut self
        {
            *plate = Some(path.into());
        }
        self
    }
}

fn plate_suffix(plate: &Option<PathBuf>) -> String {
    match plate {
        Some(p) => format!(" {}", p.display()),
        None => String::new(),
    }
}
