//! Block-tridiagonal elimination for chains (every residual couples at most two consecutive
//! free blocks, e.g. a sequence's temporal terms): work and memory linear in the blocks.

use faer::linalg::solvers::Solve;
use faer::{Mat, Side};

use super::LinearStrategy;
use crate::solver::sparse::Layout;

pub(super) struct ChainState {
    diag: Vec<usize>,
    /// Stored block (i, i+1) if any residual couples i and i+1.
    upper: Vec<Option<usize>>,
}

impl ChainState {
    pub(super) fn new(layout: &Layout) -> ChainState {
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
    fn solve_chain(&self, layout: &Layout, hess: &[f64], d: &[f64], b: &[f64]) -> Option<Vec<f64>> {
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

impl LinearStrategy for ChainState {
    fn solve(&mut self, layout: &Layout, hess: &[f64], d: &[f64], b: &[f64]) -> Option<Vec<f64>> {
        self.solve_chain(layout, hess, d, b)
    }
}
