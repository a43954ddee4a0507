//! The problem: parameter blocks (values, constancy, bounds), residual blocks (a cost function,
//! a loss, a weight, the blocks it touches).
//!
//! Parameter blocks are ordered by the order they were added (see docs/conventions.md, section
//! "Solver parameter-block order"): the block-tridiagonal solver relies on it, so add a
//! sequence's per-frame blocks frame by frame.

use super::SolverError;
use super::cost::CostFunction;
use super::loss::Loss;

/// Handle of a parameter block in its [`Problem`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct ParameterBlockId(pub(crate) usize);

/// Handle of a residual block in its [`Problem`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct ResidualBlockId(pub(crate) usize);

impl ParameterBlockId {
    pub fn index(self) -> usize {
        self.0
    }
}

impl ResidualBlockId {
    pub fn index(self) -> usize {
        self.0
    }
}

pub(crate) struct ParameterBlock {
    pub values: Vec<f64>,
    pub constant: bool,
    /// Per-coordinate bounds; −∞/+∞ where unbounded.
    pub lower: Vec<f64>,
    pub upper: Vec<f64>,
}

impl ParameterBlock {
    pub fn is_bounded(&self) -> bool {
        self.lower.iter().any(|v| v.is_finite()) || self.upper.iter().any(|v| v.is_finite())
    }
}

pub(crate) struct ResidualBlock {
    pub cost: Box<dyn CostFunction>,
    pub loss: Loss,
    /// Multiplies the block's cost: ½ · weight · ρ(|r|²).
    pub weight: f64,
    pub blocks: Vec<ParameterBlockId>,
}

/// A nonlinear least-squares problem: minimise Σ ½ wᵢ ρᵢ(|rᵢ(x)|²) subject to l ≤ x ≤ u.
#[derive(Default)]
pub struct Problem {
    pub(crate) parameters: Vec<ParameterBlock>,
    pub(crate) residuals: Vec<ResidualBlock>,
    /// Blocks the Schur solver eliminates first, if the caller chose them.
    pub(crate) elimination_group: Option<Vec<ParameterBlockId>>,
}

impl Problem {
    pub fn new() -> Problem {
        Problem::default()
    }

    /// Adds a parameter block with these initial values.
    pub fn add_parameter_block(&mut self, values: &[f64]) -> ParameterBlockId {
        let n = values.len();
        self.parameters.push(ParameterBlock {
            values: values.to_vec(),
            constant: false,
            lower: vec![f64::NEG_INFINITY; n],
            upper: vec![f64::INFINITY; n],
        });
        ParameterBlockId(self.parameters.len() - 1)
    }

    /// Adds a residual block over `blocks`, whose sizes must match the cost function's.
    pub fn add_residual_block(
        &mut self,
        cost: impl CostFunction + 'static,
        loss: Loss,
        blocks: &[ParameterBlockId],
    ) -> Result<ResidualBlockId, SolverError> {
        self.add_boxed_residual_block(Box::new(cost), loss, blocks)
    }

    pub fn add_boxed_residual_block(
        &mut self,
        cost: Box<dyn CostFunction>,
        loss: Loss,
        blocks: &[ParameterBlockId],
    ) -> Result<ResidualBlockId, SolverError> {
        let sizes = cost.parameter_block_sizes();
        if sizes.len() != blocks.len() {
            return Err(SolverError::InvalidProblem(format!(
                "cost function takes {} parameter blocks, {} given",
                sizes.len(),
                blocks.len()
            )));
        }
        for (i, (&id, &n)) in blocks.iter().zip(sizes).enumerate() {
            let b = self.block(id)?;
            if b.values.len() != n {
                return Err(SolverError::InvalidProblem(format!(
                    "parameter block {} has {} values but the cost function's argument {i} has {n}",
                    id.0,
                    b.values.len()
                )));
            }
            if blocks[..i].contains(&id) {
                return Err(SolverError::InvalidProblem(format!(
                    "parameter block {} is passed twice to one residual block",
                    id.0
                )));
            }
        }
        if cost.num_residuals() == 0 {
            return Err(SolverError::InvalidProblem(
                "a residual block needs at least one residual".into(),
            ));
        }
        loss.validate().map_err(SolverError::InvalidProblem)?;
        self.residuals.push(ResidualBlock {
            cost,
            loss,
            weight: 1.0,
            blocks: blocks.to_vec(),
        });
        Ok(ResidualBlockId(self.residuals.len() - 1))
    }

    fn block(&self, id: ParameterBlockId) -> Result<&ParameterBlock, SolverError> {
        self.parameters
            .get(id.0)
            .ok_or(SolverError::UnknownParameterBlock(id.0))
    }

    fn block_mut(&mut self, id: ParameterBlockId) -> Result<&mut ParameterBlock, SolverError> {
        self.parameters
            .get_mut(id.0)
            .ok_or(SolverError::UnknownParameterBlock(id.0))
    }

    /// Holds a block fixed: stages of a pipeline solve subsets of the parameters.
    pub fn set_parameter_block_constant(
        &mut self,
        id: ParameterBlockId,
    ) -> Result<(), SolverError> {
        self.block_mut(id)?.constant = true;
        Ok(())
    }

    pub fn set_parameter_block_variable(
        &mut self,
        id: ParameterBlockId,
    ) -> Result<(), SolverError> {
        self.block_mut(id)?.constant = false;
        Ok(())
    }

    pub fn is_parameter_block_constant(&self, id: ParameterBlockId) -> Result<bool, SolverError> {
        Ok(self.block(id)?.constant)
    }

    /// Box bounds for a whole block (use ±∞ for unbounded coordinates), e.g. `[0, 1]` for
    /// blendshape weights.
    pub fn set_bounds(
        &mut self,
        id: ParameterBlockId,
        lower: &[f64],
        upper: &[f64],
    ) -> Result<(), SolverError> {
        let b = self.block_mut(id)?;
        let n = b.values.len();
        if lower.len() != n || upper.len() != n {
            return Err(SolverError::InvalidProblem(format!(
                "bounds for parameter block {} need {n} values, got {} and {}",
                id.0,
                lower.len(),
                upper.len()
            )));
        }
        for i in 0..n {
            if lower[i].is_nan() || upper[i].is_nan() || lower[i] > upper[i] {
                return Err(SolverError::InvalidProblem(format!(
                    "parameter block {} coordinate {i}: bounds [{}, {}] are empty",
                    id.0, lower[i], upper[i]
                )));
            }
        }
        b.lower.copy_from_slice(lower);
        b.upper.copy_from_slice(upper);
        Ok(())
    }

    /// Same bounds on every coordinate of a block.
    pub fn set_uniform_bounds(
        &mut self,
        id: ParameterBlockId,
        lower: f64,
        upper: f64,
    ) -> Result<(), SolverError> {
        let n = self.block(id)?.values.len();
        self.set_bounds(id, &vec![lower; n], &vec![upper; n])
    }

    /// Names the blocks the Schur linear solver eliminates (Ceres's elimination group 0): for
    /// bundle adjustment the points; in a shot, per-frame blocks that no residual couples to
    /// each other, leaving the shared blocks (lighting, albedo, identity) in the reduced system.
    /// No residual block may touch two free blocks of the group (checked when solving); constant
    /// blocks in it are ignored. Setting a group makes `LinearSolverType::Auto` consider it.
    pub fn set_elimination_group(
        &mut self,
        blocks: &[ParameterBlockId],
    ) -> Result<(), SolverError> {
        for &id in blocks {
            self.block(id)?;
        }
        let mut group = blocks.to_vec();
        group.sort_unstable();
        group.dedup();
        self.elimination_group = Some(group);
        Ok(())
    }

    /// Back to the automatic choice of eliminated blocks.
    pub fn clear_elimination_group(&mut self) {
        self.elimination_group = None;
    }

    /// Multiplies a residual block's cost by `weight` (≥ 0).
    pub fn set_residual_weight(
        &mut self,
        id: ResidualBlockId,
        weight: f64,
    ) -> Result<(), SolverError> {
        if !(weight >= 0.0 && weight.is_finite()) {
            return Err(SolverError::InvalidProblem(format!(
                "residual block {} weight must be finite and non-negative, got {weight}",
                id.0
            )));
        }
        let r = self
            .residuals
            .get_mut(id.0)
            .ok_or(SolverError::UnknownResidualBlock(id.0))?;
        r.weight = weight;
        Ok(())
    }

    pub fn set_loss(&mut self, id: ResidualBlockId, loss: Loss) -> Result<(), SolverError> {
        loss.validate().map_err(SolverError::InvalidProblem)?;
        let r = self
            .residuals
            .get_mut(id.0)
            .ok_or(SolverError::UnknownResidualBlock(id.0))?;
        r.loss = loss;
        Ok(())
    }

    /// A block's current values (the solution after `solve`).
    pub fn parameters(&self, id: ParameterBlockId) -> &[f64] {
        &self.parameters[id.0].values
    }

    pub fn set_parameters(
        &mut self,
        id: ParameterBlockId,
        values: &[f64],
    ) -> Result<(), SolverError> {
        let b = self.block_mut(id)?;
        if b.values.len() != values.len() {
            return Err(SolverError::InvalidProblem(format!(
                "parameter block {} has {} values, {} given",
                id.0,
                b.values.len(),
                values.len()
            )));
        }
        b.values.copy_from_slice(values);
        Ok(())
    }

    pub fn num_parameter_blocks(&self) -> usize {
        self.parameters.len()
    }

    pub fn num_parameters(&self) -> usize {
        self.parameters.iter().map(|b| b.values.len()).sum()
    }

    pub fn num_residual_blocks(&self) -> usize {
        self.residuals.len()
    }

    pub fn num_residuals(&self) -> usize {
        self.residuals.iter().map(|r| r.cost.num_residuals()).sum()
    }

    /// The cost Σ ½ wᵢ ρᵢ(|rᵢ|²) at the current values.
    pub fn cost(&self) -> Result<f64, SolverError> {
        let mut total = 0.0;
        let mut r = Vec::new();
        for (i, rb) in self.residuals.iter().enumerate() {
            r.resize(rb.cost.num_residuals(), 0.0);
            let params: Vec<&[f64]> = rb
                .blocks
                .iter()
                .map(|id| self.parameters[id.0].values.as_slice())
                .collect();
            rb.cost.evaluate(&params, &mut r, None).map_err(|e| {
                SolverError::EvaluationFailed(super::EvaluationFailure {
                    block: i,
                    reason: e.reason,
                })
            })?;
            let s: f64 = r.iter().map(|v| v * v).sum();
            total += 0.5 * rb.weight * rb.loss.evaluate(s)[0];
        }
        Ok(total)
    }

    /// Solves in place with the trust-region dogleg; the blocks then hold the solution.
    pub fn solve(&mut self, options: &super::SolverOptions) -> Result<super::Summary, SolverError> {
        super::dogleg::solve(self, options)
    }
}
