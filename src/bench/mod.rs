//! Synthetic benchmark problems and the `facesolve bench` measurements.

pub mod ba;
pub mod chain;
pub mod solver;
