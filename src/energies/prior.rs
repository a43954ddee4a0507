//! Quadratic priors on parameter blocks: the expression stage's regulariser on the blendshape
//! weights (`r = sqrt(lambda) w`, Bao et al. Sec. 5) and its prior tying the head pose to the
//! rigid stage's result (`r = (x - x_rigid) / sigma`). Units: docs/conventions.md, "Priors".

use crate::solver::{CostError, CostFunction};

/// `r_i = s_i (x_i - target_i)` over one parameter block, with `s_i = 1 / sigma_i`.
#[derive(Clone, Debug)]
pub struct PriorBlock {
    target: Vec<f64>,
    scale: Vec<f64>,
    sizes: [usize; 1],
}

impl PriorBlock {
    /// A prior with one `sigma` per entry (in the parameter's unit: radians, metres, weight).
    /// `None` when the lengths differ or a sigma is not positive and finite.
    pub fn new(target: Vec<f64>, sigma: &[f64]) -> Option<Self> {
        if target.len() != sigma.len() || target.is_empty() {
            return None;
        }
        if !sigma.iter().all(|s| s.is_finite() && *s > 0.0) || !target.iter().all(|t| t.is_finite())
        {
            return None;
        }
        let n = target.len();
        Some(Self {
            target,
            scale: sigma.iter().map(|s| 1.0 / s).collect(),
            sizes: [n],
        })
    }

    /// L2 regularisation toward zero: `r = sqrt(lambda) x`, cost `lambda |x|^2` (the solver
    /// halves it like every residual).
    pub fn l2(size: usize, lambda: f64) -> Option<Self> {
        if !(lambda > 0.0 && lambda.is_finite()) {
            return None;
        }
        Self::new(vec![0.0; size], &vec![1.0 / lambda.sqrt(); size])
    }
}

impl CostFunction for PriorBlock {
    fn num_residuals(&self) -> usize {
        self.target.len()
    }

    fn parameter_block_sizes(&self) -> &[usize] {
        &self.sizes
    }

    fn evaluate(
        &self,
        parameters: &[&[f64]],
        residuals: &mut [f64],
        jacobians: Option<&mut [Option<&mut [f64]>]>,
    ) -> Result<(), CostError> {
        let x = parameters[0];
        let n = self.target.len();
        for i in 0..n {
            residuals[i] = self.scale[i] * (x[i] - self.target[i]);
        }
        if let Some(j) = jacobians
            && let Some(j) = j[0].as_deref_mut()
        {
            j.fill(0.0);
            for i in 0..n {
                j[i * n + i] = self.scale[i];
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::solver::cost::max_jacobian_error;

    #[test]
    fn prior_residuals_and_jacobian() {
        let p = PriorBlock::new(vec![1.0, -2.0], &[0.5, 2.0]).unwrap();
        let mut r = [0.0; 2];
        p.evaluate(&[&[2.0, 0.0]], &mut r, None).unwrap();
        assert_eq!(r, [2.0, 1.0]);
        assert!(max_jacobian_error(&p, &[&[0.3, 0.7]], 1e-6) < 1e-9);
        let l2 = PriorBlock::l2(3, 4.0).unwrap();
        let mut r = [0.0; 3];
        l2.evaluate(&[&[1.0, 0.5, -1.0]], &mut r, None).unwrap();
        assert_eq!(r, [2.0, 1.0, -2.0]);
        assert!(PriorBlock::new(vec![0.0], &[0.0]).is_none());
        assert!(PriorBlock::l2(2, -1.0).is_none());
    }
}
