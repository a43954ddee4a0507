//! Sparse Cholesky (faer) of the whole regularised system, the symbolic factorisation made
//! once per solve; also the Schur path's backend for large reduced systems.

use faer::linalg::solvers::Solve;
use faer::sparse::linalg::solvers::{Llt as SparseLlt, SymbolicLlt};
use faer::sparse::{SparseColMatRef, SymbolicSparseColMat};
use faer::{Mat, Side};
use rayon::prelude::*;

use super::LinearStrategy;
use crate::solver::SolverError;
use crate::solver::sparse::Layout;

pub(super) struct SparseState {
    pattern: SymbolicSparseColMat<usize>,
    symbolic: SymbolicLlt<usize>,
    /// Index into the stored Hessian of every CSC value (upper triangle).
    src: Vec<usize>,
    /// CSC position of each diagonal entry.
    diag_pos: Vec<usize>,
    values: Vec<f64>,
}

impl SparseState {
    pub(super) fn for_layout(layout: &Layout) -> Result<SparseState, SolverError> {
        let blocks: Vec<(usize, usize, usize)> = layout
            .hblocks
            .iter()
            .map(|h| (h.row, h.col, h.offset))
            .collect();
        SparseState::from_blocks(&layout.var_offset, &blocks)
    }

    /// The symmetric matrix whose upper block triangle is `blocks` (block row ≤ block column,
    /// each stored row-major at its offset), with block `i` spanning scalars
    /// `offsets[i]..offsets[i + 1]`; every diagonal block must be present.
    pub(super) fn from_blocks(
        offsets: &[usize],
        blocks: &[(usize, usize, usize)],
    ) -> Result<SparseState, SolverError> {
        let nb = offsets.len() - 1;
        let n = offsets[nb];
        let size = |i: usize| offsets[i + 1] - offsets[i];
        let mut cols: Vec<Vec<usize>> = vec![Vec::new(); nb];
        for (k, &(_, c, _)) in blocks.iter().enumerate() {
            cols[c].push(k);
        }
        for c in &mut cols {
            c.sort_by_key(|&k| blocks[k].0);
        }
        let mut col_ptr = Vec::with_capacity(n + 1);
        col_ptr.push(0usize);
        let mut row_idx = Vec::new();
        let mut src = Vec::new();
        let mut diag_pos = vec![usize::MAX; n];
        for (j, list) in cols.iter().enumerate() {
            let nj = size(j);
            for bcol in 0..nj {
                let c = offsets[j] + bcol;
                for &k in list {
                    let (row, _, offset) = blocks[k];
                    let oi = offsets[row];
                    let rows = if row == j { bcol + 1 } else { size(row) };
                    for a in 0..rows {
                        if oi + a == c {
                            diag_pos[c] = row_idx.len();
                        }
                        row_idx.push(oi + a);
                        src.push(offset + a * nj + bcol);
                    }
                }
                col_ptr.push(row_idx.len());
            }
        }
        if diag_pos.contains(&usize::MAX) {
            return Err(SolverError::LinearSolver(
                "sparse pattern without a diagonal block".into(),
            ));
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

    /// Solves (A + diag(d)) x = b with A's blocks read from `stored`.
    pub(super) fn solve_stored(
        &mut self,
        stored: &[f64],
        d: &[f64],
        b: &[f64],
    ) -> Option<Vec<f64>> {
        let n = d.len();
        self.values
            .par_iter_mut()
            .zip(self.src.par_iter())
            .with_min_len(4096)
            .for_each(|(v, &s)| *v = stored[s]);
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

impl LinearStrategy for SparseState {
    fn solve(&mut self, _layout: &Layout, hess: &[f64], d: &[f64], b: &[f64]) -> Option<Vec<f64>> {
        self.solve_stored(hess, d, b)
    }
}
