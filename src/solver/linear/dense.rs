//! Dense Cholesky of the whole regularised system: the choice for small problems.

use faer::linalg::solvers::Solve;
use faer::{Mat, Side};

use super::LinearStrategy;
use crate::solver::sparse::Layout;

pub(super) struct DenseCholesky;

impl LinearStrategy for DenseCholesky {
    fn solve(&mut self, layout: &Layout, hess: &[f64], d: &[f64], b: &[f64]) -> Option<Vec<f64>> {
        solve_dense(layout, hess, d, b)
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
