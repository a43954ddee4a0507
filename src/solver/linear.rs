//! Solvers for the regularised normal equations (H + diag(d)) x = b, where H's upper block
//! triangle is stored as in [`Layout`]: dense Cholesky, sparse Cholesky with the symbolic
//! factorisation computed once per solve, and block-tridiagonal elimination for chains.

use faer::linalg::solvers::Solve;
use faer::sparse::linalg::solvers::{Llt as SparseLlt, SymbolicLlt};
use faer::sparse::{SparseColMatRef, SymbolicSparseColMat};
use faer::{Mat, Side};
use rayon::prelude::*;

use super::SolverError;
use super::options::LinearSolverType;
use super::sparse::Layout;

pub(crate) enum NormalSolver {
    Dense,
    Sparse(Box<SparseState>),
    Chain(ChainState),
}

pub(crate) struct SparseState {
    pattern: SymbolicSparseColMat<usize>,
    symbolic: SymbolicLlt<usize>,
    /// Index into the stored Hessian of every CSC value (upper triangle).
    src: Vec<usize>,
    /// CSC position of each diagonal entry.
    diag_pos: Vec<usize>,
    values: Vec<f64>,
}

pub(crate) struct ChainState {
    diag: Vec<usize>,
    /// Stored block (i, i+1) if any residual couples i and i+1.
    upper: Vec<Option<usize>>,
}

impl NormalSolver {
    pub fn new(
        kind: LinearSolverType,
        layout: &Layout,
        dense_max: usize,
    ) -> Result<(NormalSolver, LinearSolverType), SolverError> {
        let kind = match kind {
            LinearSolverType::Auto if layout.num_free() <= dense_max => {
                LinearSolverType::DenseCholesky
            }
            LinearSolverType::Auto if layout.is_chain() => LinearSolverType::BlockTridiagonal,
            LinearSolverType::Auto => LinearSolverType::SparseCholesky,
            k => k,
        };
        let solver = match kind {
            LinearSolverType::DenseCholesky => NormalSolver::Dense,
            LinearSolverType::SparseCholesky => {
                NormalSolver::Sparse(Box::new(SparseState::new(layout)?))
            }
            LinearSolverType::BlockTridiagonal => {
                if !layout.is_chain() {
                    return Err(SolverError::InvalidProblem(
                        "the block-tridiagonal solver needs every residual block to couple at most two consecutive free parameter blocks".into(),
                    ));
                }
                NormalSolver::Chain(ChainState::new(layout))
            }
            LinearSolverType::Auto => unreachable!("resolved above"),
        };
        Ok((solver, kind))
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
        let x = match self {
            NormalSolver::Dense => solve_dense(layout, hess, d, b),
            NormalSolver::Sparse(s) => s.solve(layout, hess, d, b),
            NormalSolver::Chain(c) => c.solve(layout, hess, d, b),
        }?;
        x.iter().all(|v| v.is_finite()).then_some(x)
    }
}

fn solve_dense(layout: &Layout, hess: &[f64], d: &[f64], b: &[f64]) -> Option<Vec<f64>> {
    let n = layout.num_free();
    let full = layout.dense_hessian(hess);
    let a = Mat::from_fn(n, n, |i, j| {
        full[j * n + i] + if i == j { d[i] } else { 0.0 }
    });
    let llt = a.llt(Side::Lower).ok()?;
    let mut x = Mat::from_fn(n, 1, |i, _| b[i]);
    llt.solve_in_place(x.as_mut());
    Some((0..n).map(|i| x[(i, 0)]).collect())
}

impl SparseState {
    fn new(layout: &Layout) -> Result<SparseState, SolverError> {
        let n = layout.num_free();
        let cols = layout.column_blocks();
        let mut col_ptr = Vec::with_capacity(n + 1);
        col_ptr.push(0usize);
        let mut row_idx = Vec::new();
        let mut src = Vec::new();
        let mut diag_pos = vec![0; n];
        for (j, blocks) in cols.iter().enumerate() {
            let nj = layout.var_size(j);
            for bcol in 0..nj {
                let c = layout.var_offset[j] + bcol;
                for &k in blocks {
                    let h = &layout.hblocks[k];
                    let oi = layout.var_offset[h.row];
                    let rows = if h.row == j {
                        bcol + 1
                    } else {
                        layout.var_size(h.row)
                    };
                    for a in 0..rows {
                        if oi + a == c {
                            diag_pos[c] = row_idx.len();
                        }
                        row_idx.push(oi + a);
                        src.push(h.offset + a * nj + bcol);
                    }
                }
                col_ptr.push(row_idx.len());
            }
        }
        let pattern = SymbolicSparseColMat::new_checked(n, n, col_ptr, None, row_idx);
        let symbolic = SymbolicLlt::try_new(pattern.as_ref(), Side::Upper)
            .map_err(|e| SolverError::LinearSolver(format!("symbolic Cholesky: {e:?}")))?;
        let values = vec![0.0; src.len()];
        Ok(SparseState {
            pattern,
            symbolic,
            src,
            diag_pos,
            values,
        })
    }

    fn solve(&mut self, layout: &Layout, hess: &[f64], d: &[f64], b: &[f64]) -> Option<Vec<f64>> {
        let n = layout.num_free();
        self.values
            .par_iter_mut()
            .zip(self.src.par_iter())
            .with_min_len(4096)
            .for_each(|(v, &s)| *v = hess[s]);
        for (c, &p) in self.diag_pos.iter().enumerate() {
            self.values[p] += d[c];
        }
        let mat = SparseColMatRef::new(self.pattern.as_ref(), &self.values);
        let llt = SparseLlt::try_new_with_symbolic(self.symbolic.clone(), mat, Side::Upper).ok()?;
        let mut x = Mat::from_fn(n, 1, |i, _| b[i]);
        llt.solve_in_place(x.as_mut());
        Some((0..n).map(|i| x[(i, 0)]).collect())
    }
}

impl ChainState {
    fn new(layout: &Layout) -> ChainState {
        let nv = layout.num_vars();
        let mut diag = vec![0; nv];
        let mut upper = vec![None; nv];
        for (k, h) in layout.hblocks.iter().enumerate() {
            if h.row == h.col {
                diag[h.row] = k;
            } else {
                upper[h.row] = Some(k);
            }
        }
        ChainState { diag, upper }
    }

    /// Block elimination along the chain: S₀ = A₀, Sᵢ₊₁ = Aᵢ₊₁ − Bᵢᵀ Sᵢ⁻¹ Bᵢ, then back
    /// substitution. Work and memory are linear in the number of blocks.
    fn solve(&self, layout: &Layout, hess: &[f64], d: &[f64], b: &[f64]) -> Option<Vec<f64>> {
        let nv = layout.num_vars();
        // X_i = S_i⁻¹ B_i and z_i = S_i⁻¹ y_i, kept for the back substitution.
        let mut xs: Vec<Option<Mat<f64>>> = Vec::with_capacity(nv);
        let mut zs: Vec<Mat<f64>> = Vec::with_capacity(nv);
        let mut prev: Option<(Mat<f64>, Mat<f64>, Mat<f64>)> = None; // (B, X, y) of block i-1
        for i in 0..nv {
            let n = layout.var_size(i);
            let o = layout.var_offset[i];
            let blk = layout.hess_block(hess, self.diag[i]);
            let mut s = Mat::from_fn(n, n, |a, c| {
                let v = if a <= c {
                    blk[a * n + c]
                } else {
                    blk[c * n + a]
                };
                v + if a == c { d[o + a] } else { 0.0 }
            });
            let mut y = Mat::from_fn(n, 1, |a, _| b[o + a]);
            if let Some((bp, xp, yp)) = prev.take() {
                s -= bp.transpose() * &xp;
                y -= xp.transpose() * &yp;
            }
            let llt = s.llt(Side::Lower).ok()?;
            let z = llt.solve(&y);
            let x = self.upper[i].map(|k| {
                let nj = layout.var_size(i + 1);
                let ub = layout.hess_block(hess, k);
                let bm = Mat::from_fn(n, nj, |a, c| ub[a * nj + c]);
                let x = llt.solve(&bm);
                prev = Some((bm, x.clone(), y.clone()));
                x
            });
            xs.push(x);
            zs.push(z);
        }
        let mut out = vec![0.0; layout.num_free()];
        let mut next: Option<Mat<f64>> = None;
        for i in (0..nv).rev() {
            let mut xi = zs[i].clone();
            if let (Some(x), Some(xn)) = (&xs[i], &next) {
                xi -= x * xn;
            }
            let o = layout.var_offset[i];
            for a in 0..layout.var_size(i) {
                out[o + a] = xi[(a, 0)];
            }
            next = Some(xi);
        }
        Some(out)
    }
}
