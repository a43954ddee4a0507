//! facesolve: a face rig's pose and expression from calibrated multi-camera plates, by the
//! deep energies of Bao et al. See docs/architecture.md for how data flows through the modules.
//!
//! For: the rig, the differentiable renderer, the networks and their JVPs, the energies, the
//! solver, and the reports, as a library the `facesolve` binary (`src/cli/`) drives. Not for:
//! lens models and camera files (`facesolve-calib`, re-exported as `calib`), plates and
//! undistortion (`facesolve-cameras`, as `cameras`), synthetic shoots (`facesolve-synthetic`,
//! which depends on this crate), or argument parsing (the CLI maps its arguments onto the types
//! here). `bench` holds benchmark problems and is not part of the surface.

pub use facesolve_calib as calib;
pub use facesolve_cameras as cameras;

// Benchmark problems for `facesolve bench` and the solver's tests; not the library's surface.
#[doc(hidden)]
pub mod bench;
pub mod calibcheck;
pub mod energies;
pub mod farm;
pub mod logging;
pub mod mesh;
pub mod networks;
pub mod pipeline;
pub mod preview;
pub mod progress;
pub mod render;
pub mod report;
pub mod rig;
pub mod solver;
