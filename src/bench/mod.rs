//! Benchmark problems and the `facesolve bench` measurements: the NIST StRD nonlinear
//! regressions (`nist`), synthetic chain and bundle-adjustment problems, and the solver runs
//! over them. Benchmark code, not part of the library's surface: `facesolve::bench` is hidden
//! from the docs and may change with the benchmarks.

pub mod ba;
pub mod chain;
pub mod nist;
pub mod solver;
