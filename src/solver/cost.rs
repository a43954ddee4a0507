//! The cost function trait: a residual block's residuals and its Jacobians with respect to the
//! parameter blocks it touches.

/// A residual block's model: `num_residuals()` residuals of the parameter blocks whose sizes
/// `parameter_block_sizes()` lists, in the order the block was added to the problem with.
///
/// `evaluate` writes the residuals and, when `jacobians` is given, for every entry that is
/// `Some` the Jacobian with respect to that parameter block, row-major
/// `num_residuals × parameter_block_sizes()[i]` (row k holds ∂r_k/∂x). Entries are `None` for
/// blocks held constant, which need no derivatives.
///
/// Return a [`CostError`] saying why when the residuals cannot be evaluated at these
/// parameters (outside the model's domain, a point behind a camera): the solver then rejects
/// the step that led there, as Ceres does, and its [`Summary`](super::Summary) keeps the
/// reason. Implementations must be `Send + Sync`: blocks are evaluated in parallel.
pub trait CostFunction: Send + Sync {
    fn num_residuals(&self) -> usize;
    fn parameter_block_sizes(&self) -> &[usize];
    fn evaluate(
        &self,
        parameters: &[&[f64]],
        residuals: &mut [f64],
        jacobians: Option<&mut [Option<&mut [f64]>]>,
    ) -> Result<(), CostError>;
}

/// Why a residual block could not be evaluated at some parameters.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{reason}")]
pub struct CostError {
    pub reason: String,
}

impl CostError {
    pub fn new(reason: impl Into<String>) -> Self {
        CostError {
            reason: reason.into(),
        }
    }
}

/// A failed evaluation of a problem: which residual block, and why.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("residual block {block}: {reason}")]
pub struct EvaluationFailure {
    pub block: usize,
    pub reason: String,
}

/// Central-difference check of a cost function's Jacobians at `parameters`; returns the largest
/// absolute difference between analytic and numeric entries. For tests of cost functions.
pub fn max_jacobian_error(cost: &dyn CostFunction, parameters: &[&[f64]], step: f64) -> f64 {
    let m = cost.num_residuals();
    let sizes = cost.parameter_block_sizes().to_vec();
    let mut residuals = vec![0.0; m];
    let mut storage: Vec<Vec<f64>> = sizes.iter().map(|&n| vec![0.0; m * n]).collect();
    {
        let mut jac: Vec<Option<&mut [f64]>> =
            storage.iter_mut().map(|v| Some(v.as_mut_slice())).collect();
        if cost
            .evaluate(parameters, &mut residuals, Some(&mut jac))
            .is_err()
        {
            return f64::INFINITY;
        }
    }
    let mut worst: f64 = 0.0;
    let mut owned: Vec<Vec<f64>> = parameters.iter().map(|p| p.to_vec()).collect();
    let mut rp = vec![0.0; m];
    let mut rm = vec![0.0; m];
    for (b, &n) in sizes.iter().enumerate() {
        for c in 0..n {
            let x0 = owned[b][c];
            let h = step * x0.abs().max(1.0);
            owned[b][c] = x0 + h;
            let ok_p = {
                let refs: Vec<&[f64]> = owned.iter().map(|v| v.as_slice()).collect();
                cost.evaluate(&refs, &mut rp, None).is_ok()
            };
            owned[b][c] = x0 - h;
            let ok_m = {
                let refs: Vec<&[f64]> = owned.iter().map(|v| v.as_slice()).collect();
                cost.evaluate(&refs, &mut rm, None).is_ok()
            };
            owned[b][c] = x0;
            if !(ok_p && ok_m) {
                return f64::INFINITY;
            }
            for k in 0..m {
                let fd = (rp[k] - rm[k]) / (2.0 * h);
                worst = worst.max((fd - storage[b][k * n + c]).abs());
            }
        }
    }
    worst
}
