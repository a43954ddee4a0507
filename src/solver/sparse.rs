//! Block-sparse storage: the Jacobian laid out per residual block, the upper block triangle of
//! the normal matrix JᵀJ, their parallel evaluation and assembly, and products with JᵀJ.

use rayon::prelude::*;

use super::cost::EvaluationFailure;
use super::loss::Corrector;
use super::problem::Problem;

/// Residual blocks with up to this many parameter blocks are evaluated without allocating.
const INLINE_BLOCKS: usize = 8;

/// `buf` split at consecutive `offsets` (first 0, last the length).
fn split_at_offsets<'a>(mut buf: &'a mut [f64], offsets: &[usize]) -> Vec<&'a mut [f64]> {
    let mut out = Vec::with_capacity(offsets.len().saturating_sub(1));
    for w in offsets.windows(2) {
        let (a, b) = std::mem::take(&mut buf).split_at_mut(w[1] - w[0]);
        out.push(a);
        buf = b;
    }
    out
}

/// (residual block, Jacobian offset of block i, Jacobian offset of block j).
type Contribution = (usize, usize, usize);

/// One stored block H_ij (i ≤ j, variable-block indices) of the normal matrix, row-major.
pub(crate) struct HBlock {
    pub row: usize,
    pub col: usize,
    pub offset: usize,
    /// (residual block, Jacobian offset of block i, Jacobian offset of block j).
    contributions: Vec<Contribution>,
}

/// Where everything lives for one problem's free parameters. Built once per solve.
pub(crate) struct Layout {
    /// Offset of each parameter block in the flat value vector (all blocks, constant included).
    pub param_offset: Vec<usize>,
    pub num_values: usize,
    /// Variable (free) block index → parameter block index.
    pub var_param: Vec<usize>,
    /// Parameter block index → variable block index (`usize::MAX` for constant blocks).
    pub var_of_param: Vec<usize>,
    /// Scalar offset of each variable block; `var_offset[nvar]` is the number of free scalars.
    pub var_offset: Vec<usize>,
    /// Residual offsets; last entry is the number of residuals.
    pub res_offset: Vec<usize>,
    /// Per residual block, per argument: `Some((variable block, Jacobian offset))` if free.
    pub jac_slots: Vec<Vec<Option<(usize, usize)>>>,
    /// Start of each residual block's Jacobian storage; last entry is the total length.
    pub jac_offset: Vec<usize>,
    pub hblocks: Vec<HBlock>,
    pub hess_len: usize,
    /// Per variable block: the residual blocks touching it and the Jacobian offset.
    var_jac: Vec<Vec<(usize, usize)>>,
}

impl Layout {
    pub fn new(problem: &Problem) -> Layout {
        let mut param_offset = Vec::with_capacity(problem.parameters.len());
        let mut num_values = 0;
        let mut var_of_param = vec![usize::MAX; problem.parameters.len()];
        let mut var_param = Vec::new();
        let mut var_offset = vec![0];
        for (p, b) in problem.parameters.iter().enumerate() {
            param_offset.push(num_values);
            num_values += b.values.len();
            if !b.constant && !b.values.is_empty() {
                var_of_param[p] = var_param.len();
                var_param.push(p);
                var_offset.push(var_offset.last().unwrap() + b.values.len());
            }
        }
        let nvar = var_param.len();
        let mut res_offset = vec![0];
        let mut jac_offset = vec![0];
        let mut jac_slots = Vec::with_capacity(problem.residuals.len());
        let mut var_jac = vec![Vec::new(); nvar];
        for (ri, rb) in problem.residuals.iter().enumerate() {
            let m = rb.cost.num_residuals();
            res_offset.push(res_offset.last().unwrap() + m);
            let mut off = *jac_offset.last().unwrap();
            let slots: Vec<Option<(usize, usize)>> = rb
                .blocks
                .iter()
                .map(|id| {
                    let v = var_of_param[id.0];
                    if v == usize::MAX {
                        None
                    } else {
                        let slot = (v, off);
                        var_jac[v].push((ri, off));
                        off += m * problem.parameters[id.0].values.len();
                        Some(slot)
                    }
                })
                .collect();
            jac_offset.push(off);
            jac_slots.push(slots);
        }

        // The block pattern of JᵀJ: diagonal blocks always, plus every pair a residual couples.
        // A stable sort by (row, column) groups the contributions and keeps them in residual
        // order; diagonal placeholders (residual `usize::MAX`) come first in each diagonal.
        let mut entries: Vec<(usize, usize, Contribution)> =
            (0..nvar).map(|v| (v, v, (usize::MAX, 0, 0))).collect();
        for (ri, slots) in jac_slots.iter().enumerate() {
            for &(va, oa) in slots.iter().flatten() {
                for &(vb, ob) in slots.iter().flatten() {
                    if va <= vb {
                        entries.push((va, vb, (ri, oa, ob)));
                    }
                }
            }
        }
        entries.sort_by_key(|e| (e.0, e.1));
        let mut hblocks: Vec<HBlock> = Vec::new();
        let mut hess_len = 0;
        for (i, j, c) in entries {
            let new_block = hblocks.last().is_none_or(|h| (h.row, h.col) != (i, j));
            if new_block {
                hblocks.push(HBlock {
                    row: i,
                    col: j,
                    offset: hess_len,
                    contributions: Vec::new(),
                });
                hess_len +=
                    (var_offset[i + 1] - var_offset[i]) * (var_offset[j + 1] - var_offset[j]);
            }
            if c.0 != usize::MAX {
                hblocks.last_mut().unwrap().contributions.push(c);
            }
        }
        Layout {
            param_offset,
            num_values,
            var_param,
            var_of_param,
            var_offset,
            res_offset,
            jac_slots,
            jac_offset,
            hblocks,
            hess_len,
            var_jac,
        }
    }

    pub fn num_vars(&self) -> usize {
        self.var_param.len()
    }

    pub fn num_free(&self) -> usize {
        *self.var_offset.last().unwrap()
    }

    pub fn num_residuals(&self) -> usize {
        *self.res_offset.last().unwrap()
    }

    pub fn var_size(&self, v: usize) -> usize {
        self.var_offset[v + 1] - self.var_offset[v]
    }

    /// True when JᵀJ is block-tridiagonal in the variable-block order.
    pub fn is_chain(&self) -> bool {
        self.hblocks
            .iter()
            .all(|h| h.col == h.row || h.col == h.row + 1)
    }

    /// Flat values of all parameter blocks.
    pub fn gather(&self, problem: &Problem) -> Vec<f64> {
        let mut x = Vec::with_capacity(self.num_values);
        for b in &problem.parameters {
            x.extend_from_slice(&b.values);
        }
        x
    }

    pub fn scatter(&self, x: &[f64], problem: &mut Problem) {
        for (p, b) in problem.parameters.iter_mut().enumerate() {
            let o = self.param_offset[p];
            let n = b.values.len();
            b.values.copy_from_slice(&x[o..o + n]);
        }
    }

    /// Flat-value index of free scalar `k` of variable block `v`.
    pub fn value_index(&self, v: usize, k: usize) -> usize {
        self.param_offset[self.var_param[v]] + k
    }

    /// x ← x + δ over the free scalars.
    pub fn plus(&self, x: &[f64], delta: &[f64]) -> Vec<f64> {
        let mut out = x.to_vec();
        for v in 0..self.num_vars() {
            let base = self.param_offset[self.var_param[v]];
            let d0 = self.var_offset[v];
            for k in 0..self.var_size(v) {
                out[base + k] += delta[d0 + k];
            }
        }
        out
    }

    /// Evaluates all residual blocks in parallel at `x`, returning the cost, or the first
    /// block that could not be evaluated or gave non-finite values, and why. With `jac`, the residuals and
    /// Jacobians written are the loss-corrected ones (see [`Corrector`]).
    pub fn evaluate(
        &self,
        problem: &Problem,
        x: &[f64],
        residuals: &mut [f64],
        jac: Option<&mut [f64]>,
    ) -> Result<f64, EvaluationFailure> {
        self.evaluate_keeping_raw(problem, x, residuals, jac, None)
    }

    /// [`Layout::evaluate`] that also copies the raw (uncorrected) residuals into `raw`.
    pub fn evaluate_keeping_raw(
        &self,
        problem: &Problem,
        x: &[f64],
        residuals: &mut [f64],
        jac: Option<&mut [f64]>,
        raw: Option<&mut [f64]>,
    ) -> Result<f64, EvaluationFailure> {
        let nres = problem.residuals.len();
        let rslices = split_at_offsets(residuals, &self.res_offset);
        let jslices: Vec<Option<&mut [f64]>> = match jac {
            Some(j) => split_at_offsets(j, &self.jac_offset)
                .into_iter()
                .map(Some)
                .collect(),
            None => (0..nres).map(|_| None).collect(),
        };
        let raws: Vec<Option<&mut [f64]>> = match raw {
            Some(r) => split_at_offsets(r, &self.res_offset)
                .into_iter()
                .map(Some)
                .collect(),
            None => (0..nres).map(|_| None).collect(),
        };
        rslices
            .into_par_iter()
            .zip(jslices.into_par_iter().zip(raws))
            .enumerate()
            .with_min_len(64)
            .map(|(ri, (r, (jac, raw)))| self.evaluate_block(problem, x, ri, r, jac, raw))
            .try_reduce(|| 0.0, |a, b| Ok(a + b))
    }

    fn evaluate_block(
        &self,
        problem: &Problem,
        x: &[f64],
        ri: usize,
        r: &mut [f64],
        jac: Option<&mut [f64]>,
        raw: Option<&mut [f64]>,
    ) -> Result<f64, EvaluationFailure> {
        let fail = |reason: String| EvaluationFailure { block: ri, reason };
        let rb = &problem.residuals[ri];
        let nb = rb.blocks.len();
        let size = |i: usize| problem.parameters[rb.blocks[i].0].values.len();
        // Argument lists on the stack for the usual few blocks: no allocation per block.
        let mut param_buf: [&[f64]; INLINE_BLOCKS] = [&[]; INLINE_BLOCKS];
        let mut param_vec: Vec<&[f64]>;
        let params: &mut [&[f64]] = if nb <= INLINE_BLOCKS {
            &mut param_buf[..nb]
        } else {
            param_vec = vec![&[]; nb];
            &mut param_vec
        };
        for (p, id) in params.iter_mut().zip(&rb.blocks) {
            let o = self.param_offset[id.0];
            *p = &x[o..o + problem.parameters[id.0].values.len()];
        }
        let m = r.len();
        let mut part_buf: [Option<&mut [f64]>; INLINE_BLOCKS] = [const { None }; INLINE_BLOCKS];
        let mut part_vec: Vec<Option<&mut [f64]>> = Vec::new();
        let mut parts: Option<&mut [Option<&mut [f64]>]> = match jac {
            None => None,
            Some(jac) => {
                let parts: &mut [Option<&mut [f64]>] = if nb <= INLINE_BLOCKS {
                    &mut part_buf[..nb]
                } else {
                    part_vec.resize_with(nb, || None);
                    &mut part_vec
                };
                let mut rest = jac;
                for (i, slot) in self.jac_slots[ri].iter().enumerate() {
                    if slot.is_some() {
                        let (a, b) = std::mem::take(&mut rest).split_at_mut(m * size(i));
                        parts[i] = Some(a);
                        rest = b;
                    }
                }
                Some(parts)
            }
        };
        rb.cost
            .evaluate(params, r, parts.as_deref_mut())
            .map_err(|e| fail(e.reason))?;
        if let Some(raw) = raw {
            raw.copy_from_slice(r);
        }
        let s: f64 = r.iter().map(|v| v * v).sum();
        if !s.is_finite() {
            return Err(fail("non-finite residuals".into()));
        }
        if let Some(parts) = &parts
            && parts
                .iter()
                .flatten()
                .any(|j| j.iter().any(|v| !v.is_finite()))
        {
            return Err(fail("non-finite Jacobian".into()));
        }
        if rb.loss.is_trivial() && rb.weight == 1.0 {
            return Ok(0.5 * s);
        }
        let mut rho = rb.loss.evaluate(s);
        for v in &mut rho {
            *v *= rb.weight;
        }
        if let Some(parts) = &mut parts {
            let c = Corrector::new(s, rho);
            for (i, part) in parts.iter_mut().enumerate() {
                if let Some(j) = part {
                    c.correct_jacobian(r, j, size(i));
                }
            }
            c.correct_residuals(r);
        }
        Ok(0.5 * rho[0])
    }

    /// cost(new) − cost(old) from raw residuals at two points, summed block by block from
    /// differences of residuals, (r_new − r_old)(r_new + r_old), so near a minimum it keeps the
    /// digits that subtracting two rounded totals would lose.
    pub fn cost_change(&self, problem: &Problem, old: &[f64], new: &[f64]) -> f64 {
        problem
            .residuals
            .par_iter()
            .enumerate()
            .with_min_len(64)
            .map(|(ri, rb)| {
                let span = self.res_offset[ri]..self.res_offset[ri + 1];
                let (o, n) = (&old[span.clone()], &new[span]);
                let ds: f64 = o.iter().zip(n).map(|(a, b)| (b - a) * (b + a)).sum();
                if rb.loss.is_trivial() {
                    0.5 * rb.weight * ds
                } else {
                    let so: f64 = o.iter().map(|v| v * v).sum();
                    let sn: f64 = n.iter().map(|v| v * v).sum();
                    0.5 * rb.weight * (rb.loss.evaluate(sn)[0] - rb.loss.evaluate(so)[0])
                }
            })
            .sum()
    }

    /// `x` (one value per free scalar) split into one mutable slice per variable block.
    fn per_var_mut<'a>(&self, x: &'a mut [f64]) -> Vec<&'a mut [f64]> {
        let mut slices = Vec::with_capacity(self.num_vars());
        let mut rest = x;
        for v in 0..self.num_vars() {
            let (a, b) = rest.split_at_mut(self.var_size(v));
            slices.push(a);
            rest = b;
        }
        slices
    }

    /// g = Jᵀr over the free scalars, from corrected residuals and Jacobians.
    pub fn gradient(&self, residuals: &[f64], jac: &[f64]) -> Vec<f64> {
        let mut g = vec![0.0; self.num_free()];
        self.per_var_mut(&mut g)
            .into_par_iter()
            .enumerate()
            .with_min_len(64)
            .for_each(|(v, gv)| {
                let n = gv.len();
                for &(ri, off) in &self.var_jac[v] {
                    let r = &residuals[self.res_offset[ri]..self.res_offset[ri + 1]];
                    let j = &jac[off..off + r.len() * n];
                    for (row, &rk) in j.chunks_exact(n).zip(r) {
                        for (g, &jv) in gv.iter_mut().zip(row) {
                            *g += jv * rk;
                        }
                    }
                }
            });
        g
    }

    /// The stored upper block triangle of JᵀJ, assembled in parallel over its blocks.
    pub fn assemble_hessian(&self, jac: &[f64], hess: &mut [f64]) {
        let mut slices: Vec<&mut [f64]> = Vec::with_capacity(self.hblocks.len());
        let mut rest = hess;
        for h in &self.hblocks {
            let len = self.var_size(h.row) * self.var_size(h.col);
            let (a, b) = rest.split_at_mut(len);
            slices.push(a);
            rest = b;
        }
        slices
            .into_par_iter()
            .zip(self.hblocks.par_iter())
            .with_min_len(16)
            .for_each(|(out, h)| {
                out.fill(0.0);
                let ni = self.var_size(h.row);
                let nj = self.var_size(h.col);
                for &(ri, oa, ob) in &h.contributions {
                    let m = self.res_offset[ri + 1] - self.res_offset[ri];
                    let ja = &jac[oa..oa + m * ni];
                    let jb = &jac[ob..ob + m * nj];
                    for k in 0..m {
                        let ra = &ja[k * ni..(k + 1) * ni];
                        let rb = &jb[k * nj..(k + 1) * nj];
                        for (a, &va) in ra.iter().enumerate() {
                            if va == 0.0 {
                                continue;
                            }
                            let orow = &mut out[a * nj..(a + 1) * nj];
                            for (o, &vb) in orow.iter_mut().zip(rb) {
                                *o += va * vb;
                            }
                        }
                    }
                }
            });
    }

    /// Diagonal of the stored normal matrix.
    pub fn hessian_diagonal(&self, hess: &[f64]) -> Vec<f64> {
        let mut d = vec![0.0; self.num_free()];
        for h in self.hblocks.iter().filter(|h| h.row == h.col) {
            let n = self.var_size(h.row);
            let o = self.var_offset[h.row];
            for a in 0..n {
                d[o + a] = hess[h.offset + a * n + a];
            }
        }
        d
    }

    /// H ← diag(s) H diag(s), in parallel over blocks.
    pub fn scale_hessian(&self, hess: &mut [f64], s: &[f64]) {
        let mut slices: Vec<&mut [f64]> = Vec::with_capacity(self.hblocks.len());
        let mut rest = hess;
        for h in &self.hblocks {
            let (a, b) = rest.split_at_mut(self.var_size(h.row) * self.var_size(h.col));
            slices.push(a);
            rest = b;
        }
        slices
            .into_par_iter()
            .zip(self.hblocks.par_iter())
            .with_min_len(64)
            .for_each(|(out, h)| {
                let nj = self.var_size(h.col);
                let si = &s[self.var_offset[h.row]..self.var_offset[h.row + 1]];
                let sj = &s[self.var_offset[h.col]..self.var_offset[h.col + 1]];
                for (row, &a) in out.chunks_exact_mut(nj).zip(si) {
                    for (v, &b) in row.iter_mut().zip(sj) {
                        *v *= a * b;
                    }
                }
            });
    }

    /// Removes free scalars from the step: their rows and columns become those of the identity.
    pub fn fix_scalars(&self, hess: &mut [f64], fixed: &[bool]) {
        for h in &self.hblocks {
            let nj = self.var_size(h.col);
            let oi = self.var_offset[h.row];
            let oj = self.var_offset[h.col];
            for a in 0..self.var_size(h.row) {
                for b in 0..nj {
                    if fixed[oi + a] || fixed[oj + b] {
                        hess[h.offset + a * nj + b] = if oi + a == oj + b { 1.0 } else { 0.0 };
                    }
                }
            }
        }
    }

    /// xᵀ H y for the symmetric matrix whose upper block triangle is stored: one pass over the
    /// stored blocks in parallel, no output vector (the dogleg needs only such forms).
    pub fn hess_form(&self, hess: &[f64], x: &[f64], y: &[f64]) -> f64 {
        self.hblocks
            .par_iter()
            .with_min_len(256)
            .map(|h| {
                let nj = self.var_size(h.col);
                let blk = &hess[h.offset..h.offset + self.var_size(h.row) * nj];
                let (oi, oj) = (self.var_offset[h.row], self.var_offset[h.col]);
                let (xi, yi) = (&x[oi..oi + blk.len() / nj], &y[oi..oi + blk.len() / nj]);
                let (xj, yj) = (&x[oj..oj + nj], &y[oj..oj + nj]);
                let mut total = 0.0;
                if h.row == h.col {
                    for (row, &xa) in blk.chunks_exact(nj).zip(xi) {
                        total += xa * row.iter().zip(yj).map(|(b, y)| b * y).sum::<f64>();
                    }
                } else {
                    // x_iᵀ B y_j + x_jᵀ Bᵀ y_i.
                    for (row, (&xa, &ya)) in blk.chunks_exact(nj).zip(xi.iter().zip(yi)) {
                        let (mut by, mut bx) = (0.0, 0.0);
                        for ((b, y), x) in row.iter().zip(yj).zip(xj) {
                            by += b * y;
                            bx += b * x;
                        }
                        total += xa * by + ya * bx;
                    }
                }
                total
            })
            .sum()
    }

    pub fn hess_block<'h>(&self, hess: &'h [f64], k: usize) -> &'h [f64] {
        let h = &self.hblocks[k];
        &hess[h.offset..h.offset + self.var_size(h.row) * self.var_size(h.col)]
    }

    /// Dense copy of the full symmetric matrix, column-major n × n.
    pub fn dense_hessian(&self, hess: &[f64]) -> Vec<f64> {
        let n = self.num_free();
        let mut d = vec![0.0; n * n];
        for (k, h) in self.hblocks.iter().enumerate() {
            let blk = self.hess_block(hess, k);
            let nj = self.var_size(h.col);
            let oi = self.var_offset[h.row];
            let oj = self.var_offset[h.col];
            for a in 0..self.var_size(h.row) {
                for b in 0..nj {
                    let v = blk[a * nj + b];
                    d[(oj + b) * n + oi + a] = v;
                    d[(oi + a) * n + oj + b] = v;
                }
            }
        }
        d
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::solver::{CostError, CostFunction, Loss};

    /// r = A [x_a; x_b] − t over two blocks of sizes 2 and 3.
    struct Pair {
        a: [f64; 10],
    }

    impl CostFunction for Pair {
        fn num_residuals(&self) -> usize {
            2
        }
        fn parameter_block_sizes(&self) -> &[usize] {
            &[2, 3]
        }
        fn evaluate(
            &self,
            p: &[&[f64]],
            r: &mut [f64],
            j: Option<&mut [Option<&mut [f64]>]>,
        ) -> Result<(), CostError> {
            let x = [p[0][0], p[0][1], p[1][0], p[1][1], p[1][2]];
            for (rk, row) in r.iter_mut().zip(self.a.chunks_exact(5)) {
                *rk = row.iter().zip(&x).map(|(a, x)| a * x).sum::<f64>() - 1.0;
            }
            if let Some(j) = j {
                if let Some(ja) = j[0].as_deref_mut() {
                    for k in 0..2 {
                        ja[k * 2..k * 2 + 2].copy_from_slice(&self.a[k * 5..k * 5 + 2]);
                    }
                }
                if let Some(jb) = j[1].as_deref_mut() {
                    for k in 0..2 {
                        jb[k * 3..k * 3 + 3].copy_from_slice(&self.a[k * 5 + 2..k * 5 + 5]);
                    }
                }
            }
            Ok(())
        }
    }

    #[test]
    fn hessian_form_matches_the_dense_matrix() {
        let mut p = Problem::new();
        let blocks: Vec<_> = (0..4)
            .map(|i| {
                if i % 2 == 0 {
                    p.add_parameter_block(&[0.1 * i as f64, 0.2])
                } else {
                    p.add_parameter_block(&[0.3, -0.1 * i as f64, 0.5])
                }
            })
            .collect();
        // Blocks 0,2 have size 2 and 1,3 size 3; couple (0,1), (2,1), (2,3), (0,3).
        for (k, (a, b)) in [(0, 1), (2, 1), (2, 3), (0, 3)].into_iter().enumerate() {
            let mut m = [0.0; 10];
            for (c, v) in m.iter_mut().enumerate() {
                *v = ((k * 10 + c) as f64 * 0.37).sin();
            }
            p.add_residual_block(Pair { a: m }, Loss::Trivial, &[blocks[a], blocks[b]])
                .unwrap();
        }
        let layout = Layout::new(&p);
        let x = layout.gather(&p);
        let mut r = vec![0.0; layout.num_residuals()];
        let mut jac = vec![0.0; *layout.jac_offset.last().unwrap()];
        let mut raw = vec![0.0; layout.num_residuals()];
        layout
            .evaluate_keeping_raw(&p, &x, &mut r, Some(&mut jac), Some(&mut raw))
            .unwrap();
        assert_eq!(r, raw, "trivial loss: corrected residuals are the raw ones");
        let mut hess = vec![0.0; layout.hess_len];
        layout.assemble_hessian(&jac, &mut hess);
        let n = layout.num_free();
        let dense = layout.dense_hessian(&hess);
        let u: Vec<f64> = (0..n).map(|i| (i as f64 * 0.7).cos()).collect();
        let v: Vec<f64> = (0..n).map(|i| (i as f64 * 1.3).sin()).collect();
        let mut expected = 0.0;
        for i in 0..n {
            for j in 0..n {
                expected += u[i] * dense[j * n + i] * v[j];
            }
        }
        let got = layout.hess_form(&hess, &u, &v);
        assert!(
            (got - expected).abs() <= 1e-12 * expected.abs().max(1.0),
            "{got} vs {expected}"
        );
    }
}
