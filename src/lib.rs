//! facesolve: a face rig's pose and expression from calibrated multi-camera plates, by the
//! deep energies of Bao et al. See docs/architecture.md for how data flows through the modules.

pub use facesolve_calib as calib;
pub use facesolve_cameras as cameras;

// Benchmark problems for `facesolve bench` and the solver's tests; not the library's surface.
#[doc(hidden)]
pub mod bench;
pub mod energies;
pub mod logging;
pub mod mesh;
pub mod networks;
pub mod preview;
pub mod progress;
pub mod render;
pub mod report;
pub mod rig;
pub mod solver;
