//! Solvers for the regularised normal equations (H + diag(d)) x = b, where H's upper block
//! triangle is stored as in [`Layout`], one strategy per file behind [`LinearStrategy`], as
//! Ceres keeps them: dense Cholesky (`dense`), sparse Cholesky with the symbolic factorisation
//! computed once per solve (`sparse`), block-tridiagonal elimination for chains (`chain`), and
//! the Schur complement that eliminates an independent set of blocks (`schur`, Ceres's
//! SPARSE_SCHUR idea). [`NormalSolver`] picks one for a problem.

mod chain;
mod dense;
mod schur;
mod sparse;
#[cfg(test)]
mod tests;

use super::SolverError;
use super::options::LinearSolverType;
use super::sparse::Layout;
use chain::ChainState;
use dense::DenseCholesky;
use schur::SchurState;
use sparse::SparseState;

/// Reduced (Schur) systems up to this size are factored densely: a dense Cholesky of 1,000
/// unknowns takes a few milliseconds, less than a sparse one's bookkeeping.
const REDUCED_DENSE_MAX: usize = 1000;

/// One way of solving (H + diag(d)) x = b for a fixed [`Layout`] (its state is built once per
/// solve and reused every iteration).
pub(crate) trait LinearStrategy: Send {
    /// `None` when the factorisation fails (not positive definite to working precision).
    fn solve(&mut self, layout: &Layout, hess: &[f64], d: &[f64], b: &[f64]) -> Option<Vec<f64>>;

    /// Number of variable blocks the strategy eliminates first (the Schur path).
    fn num_eliminated_blocks(&self) -> usize {
        0
    }
}

/// The linear solver of one minimisation: the strategy the options and the layout chose.
pub(crate) struct NormalSolver {
    strategy: Box<dyn LinearStrategy>,
}

impl NormalSolver {
    /// Dense Cholesky (also what an empty problem gets).
    pub fn dense() -> NormalSolver {
        NormalSolver::with(DenseCholesky)
    }

    fn with(strategy: impl LinearStrategy + 'static) -> NormalSolver {
        NormalSolver {
            strategy: Box::new(strategy),
        }
    }

    /// `group`: the variable blocks the user named for elimination (Schur), if any.
    pub fn new(
        kind: LinearSolverType,
        layout: &Layout,
        dense_max: usize,
        group: Option<&[usize]>,
    ) -> Result<(NormalSolver, LinearSolverType), SolverError> {
        let elimination = || match group {
            Some(g) => g.to_vec(),
            None => automatic_elimination_group(layout),
        };
        let kind = match kind {
            LinearSolverType::Auto if layout.num_free() <= dense_max => {
                LinearSolverType::DenseCholesky
            }
            LinearSolverType::Auto if layout.is_chain() && group.is_none() => {
                LinearSolverType::BlockTridiagonal
            }
            LinearSolverType::Auto => {
                let elim = elimination();
                let eliminated: usize = elim.iter().map(|&v| layout.var_size(v)).sum();
                // Worth it when most unknowns go: the reduced system is then small (bundle
                // adjustment: the points), or no worse than the full one.
                if 2 * eliminated >= layout.num_free() {
                    let state = SchurState::new(layout, &elim, dense_max.max(REDUCED_DENSE_MAX))?;
                    return Ok((NormalSolver::with(state), LinearSolverType::Schur));
                }
                LinearSolverType::SparseCholesky
            }
            k => k,
        };
        let solver = match kind {
            LinearSolverType::DenseCholesky => NormalSolver::dense(),
            LinearSolverType::SparseCholesky => {
                NormalSolver::with(SparseState::for_layout(layout)?)
            }
            LinearSolverType::BlockTridiagonal => {
                if !layout.is_chain() {
                    return Err(SolverError::InvalidProblem(
                        "the block-tridiagonal solver needs every residual block to couple at most two consecutive free parameter blocks".into(),
                    ));
                }
                NormalSolver::with(ChainState::new(layout))
            }
            LinearSolverType::Schur => NormalSolver::with(SchurState::new(
                layout,
                &elimination(),
                dense_max.max(REDUCED_DENSE_MAX),
            )?),
            LinearSolverType::Auto => unreachable!("resolved above"),
        };
        Ok((solver, kind))
    }

    /// Number of variable blocks the Schur path eliminates (0 for the other solvers).
    pub fn num_eliminated_blocks(&self) -> usize {
        self.strategy.num_eliminated_blocks()
    }

    /// Solves (H + diag(d)) x = b; `None` when the factorisation fails (not positive definite
    /// to working precision) or the solution is not finite.
    pub fn solve(
        &mut self,
        layout: &Layout,
        hess: &[f64],
        d: &[f64],
        b: &[f64],
    ) -> Option<Vec<f64>> {
        let x = self.strategy.solve(layout, hess, d, b)?;
        x.iter().all(|v| v.is_finite()).then_some(x)
    }
}

/// A maximal independent set of variable blocks in the graph of JᵀJ, taken greedily by
/// increasing degree (then size, then order), as Ceres's automatic Schur ordering does: in
/// bundle adjustment these are the points, each seen by a few cameras.
pub(crate) fn automatic_elimination_group(layout: &Layout) -> Vec<usize> {
    let nv = layout.num_vars();
    let mut adj = vec![Vec::new(); nv];
    for h in layout.hblocks.iter().filter(|h| h.row != h.col) {
        adj[h.row].push(h.col);
        adj[h.col].push(h.row);
    }
    let mut order: Vec<usize> = (0..nv).collect();
    order.sort_by_key(|&v| (adj[v].len(), layout.var_size(v), v));
    let mut blocked = vec![false; nv];
    let mut group = Vec::new();
    for v in order {
        if blocked[v] {
            continue;
        }
        group.push(v);
        blocked[v] = true;
        for &u in &adj[v] {
            blocked[u] = true;
        }
    }
    group.sort_unstable();
    group
}
