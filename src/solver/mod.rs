//! Sparse trust-region dogleg nonlinear least squares over parameter and residual blocks, in
//! the manner of Ceres Solver: every stage of the pipeline (one frame or a whole sequence) is
//! a [`Problem`] of parameter blocks (per-frame pose, jaw, blendshape weights; shared blocks)
//! and residual blocks (landmarks per camera and frame, flow coupling frames f and f±1,
//! priors), each with a [`Loss`] and a weight.
//!
//! - [`problem`]: blocks, constancy, bounds, weights.
//! - [`cost`]: the [`CostFunction`] trait (residuals and Jacobians).
//! - [`loss`]: trivial, Huber, Cauchy, soft-L1 and the Triggs correction.
//! - [`dogleg`]: Powell's and the subspace dogleg, regularised Gauss-Newton step, Jacobi
//!   scaling, bounds, stopping rules.
//! - `sparse` / `linear`: block-sparse Jacobian and normal equations (assembled in parallel),
//!   dense and sparse (faer) Cholesky, block-tridiagonal chains.
//! - [`options`], [`summary`]: settings and per-iteration records, `full_report()`.
//!
//! Not here: the benchmark problems (NIST StRD, chains, bundle adjustment) are `crate::bench`.
//!
//! # Example
//!
//! Fit y = b₁ exp(b₂ x) to data, with a Huber loss and the rate bounded:
//!
//! ```
//! use facesolve::solver::{CostError, CostFunction, Loss, Problem, SolverOptions, TerminationType};
//!
//! struct ExpResidual { x: f64, y: f64 }
//!
//! impl CostFunction for ExpResidual {
//!     fn num_residuals(&self) -> usize { 1 }
//!     fn parameter_block_sizes(&self) -> &[usize] { &[2] }
//!     fn evaluate(&self, p: &[&[f64]], r: &mut [f64], jac: Option<&mut [Option<&mut [f64]>]>) -> Result<(), CostError> {
//!         let (b1, b2) = (p[0][0], p[0][1]);
//!         let e = (b2 * self.x).exp();
//!         r[0] = b1 * e - self.y;
//!         if let Some(jac) = jac {
//!             if let Some(j) = jac[0].as_deref_mut() {
//!                 j[0] = e;
//!                 j[1] = b1 * self.x * e;
//!             }
//!         }
//!         Ok(())
//!     }
//! }
//!
//! let mut problem = Problem::new();
//! let b = problem.add_parameter_block(&[1.0, 0.0]);
//! for i in 0..20 {
//!     let x = i as f64 * 0.1;
//!     let y = 2.0 * (0.3 * x).exp();
//!     problem.add_residual_block(ExpResidual { x, y }, Loss::Huber(1.0), &[b]).unwrap();
//! }
//! problem.set_bounds(b, &[f64::NEG_INFINITY, -1.0], &[f64::INFINITY, 1.0]).unwrap();
//! let summary = problem.solve(&SolverOptions::default()).unwrap();
//! assert_eq!(summary.termination, TerminationType::Convergence);
//! let p = problem.parameters(b);
//! assert!((p[0] - 2.0).abs() < 1e-6 && (p[1] - 0.3).abs() < 1e-6);
//! println!("{}", summary.full_report());
//! ```

pub mod cost;
pub mod dogleg;
mod linear;
pub mod loss;
pub mod options;
pub mod problem;
mod sparse;
pub mod summary;

pub use cost::{CostError, CostFunction, EvaluationFailure};
pub use loss::Loss;
pub use options::{DoglegType, LinearSolverType, SolverOptions};
pub use problem::{ParameterBlockId, Problem, ResidualBlockId};
pub use summary::{IterationSummary, Summary, TerminationType};

#[derive(Debug, thiserror::Error)]
pub enum SolverError {
    #[error("invalid problem: {0}")]
    InvalidProblem(String),
    #[error("invalid solver options: {0}")]
    InvalidOptions(String),
    #[error("unknown parameter block {0}")]
    UnknownParameterBlock(usize),
    #[error("unknown residual block {0}")]
    UnknownResidualBlock(usize),
    #[error("could not be evaluated: {0}")]
    EvaluationFailed(EvaluationFailure),
    #[error("could not be evaluated at the initial point: {0}")]
    EvaluationFailedAtStart(EvaluationFailure),
    #[error("the Jacobian could not be evaluated at an accepted point: {0}")]
    JacobianEvaluationFailed(EvaluationFailure),
    #[error("linear solver: {0}")]
    LinearSolver(String),
}

#[cfg(test)]
mod tests;
