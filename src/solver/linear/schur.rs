//! The Schur complement on an independent set of variable blocks (Ceres's SPARSE_SCHUR idea):
//! bundle adjustment's points eliminated, the reduced camera system factored densely or by
//! [`SparseState`].

use faer::linalg::solvers::Solve;
use faer::{Mat, Side};
use rayon::prelude::*;

use super::LinearStrategy;
use super::sparse::SparseState;
use crate::solver::SolverError;
use crate::solver::sparse::Layout;

/// In-place Cholesky A = L Lᵀ of a small row-major n × n block (lower triangle written, upper
/// left as is); false unless positive definite to working precision.
fn small_cholesky(a: &mut [f64], n: usize) -> bool {
    for j in 0..n {
        let mut diag = a[j * n + j];
        for k in 0..j {
            diag -= a[j * n + k] * a[j * n + k];
        }
        if !(diag > 0.0 && diag.is_finite()) {
            return false;
        }
        let l = diag.sqrt();
        a[j * n + j] = l;
        for i in j + 1..n {
            let mut v = a[i * n + j];
            for k in 0..j {
                v -= a[i * n + k] * a[j * n + k];
            }
            a[i * n + j] = v / l;
        }
    }
    true
}

/// x ← A⁻¹ x with the factor from [`small_cholesky`].
fn small_cholesky_solve(l: &[f64], n: usize, x: &mut [f64]) {
    for i in 0..n {
        let mut v = x[i];
        for k in 0..i {
            v -= l[i * n + k] * x[k];
        }
        x[i] = v / l[i * n + i];
    }
    for i in (0..n).rev() {
        let mut v = x[i];
        for k in i + 1..n {
            v -= l[k * n + i] * x[k];
        }
        x[i] = v / l[i * n + i];
    }
}

/// out (NI × NJ) −= Σ over `pairs` (s1, s2) of W_s1 (NI × NE) · Gᵀ_s2 (NE × NJ), with the
/// products summed in registers first.
fn subtract_products<const NI: usize, const NE: usize, const NJ: usize>(
    out: &mut [f64],
    pairs: &[(usize, usize)],
    w: &[f64],
    gt: &[f64],
    slot_off: &[usize],
) {
    let mut acc = [[0.0f64; NJ]; NI];
    for &(s1, s2) in pairs {
        let wi = &w[slot_off[s1]..][..NI * NE];
        let gj = &gt[slot_off[s2]..][..NE * NJ];
        for (a, row) in acc.iter_mut().enumerate() {
            for k in 0..NE {
                let wv = wi[a * NE + k];
                let grow = &gj[k * NJ..(k + 1) * NJ];
                for (o, &gv) in row.iter_mut().zip(grow) {
                    *o += wv * gv;
                }
            }
        }
    }
    for (orow, row) in out.chunks_exact_mut(NJ).zip(&acc) {
        for (o, &v) in orow.iter_mut().zip(row) {
            *o -= v;
        }
    }
}

/// out (NI rows of stride `stride`, NJ columns) += W (NI × NE) · Gᵀ (NE × NJ).
fn add_product_strided<const NI: usize, const NE: usize, const NJ: usize>(
    out: &mut [f64],
    stride: usize,
    w: &[f64],
    gt: &[f64],
) {
    let w = &w[..NI * NE];
    let gt = &gt[..NE * NJ];
    for a in 0..NI {
        let mut row = [0.0f64; NJ];
        for k in 0..NE {
            let wv = w[a * NE + k];
            for (o, &gv) in row.iter_mut().zip(&gt[k * NJ..(k + 1) * NJ]) {
                *o += wv * gv;
            }
        }
        for (o, v) in out[a * stride..a * stride + NJ].iter_mut().zip(row) {
            *o += v;
        }
    }
}

/// Splits `buf` into consecutive pieces of the given lengths.
fn split_lengths<'a>(mut buf: &'a mut [f64], lengths: &[usize]) -> Vec<&'a mut [f64]> {
    let mut out = Vec::with_capacity(lengths.len());
    for &len in lengths {
        let (a, b) = std::mem::take(&mut buf).split_at_mut(len);
        out.push(a);
        buf = b;
    }
    out
}

/// One stored block S_ij (i ≤ j, kept-block indices) of the reduced camera system.
struct ReducedBlock {
    row: usize,
    col: usize,
    offset: usize,
    /// The H block between the two kept blocks, if a residual couples them.
    h: Option<usize>,
    /// Its slot pairs (slot of i, slot of j) through a common eliminated block, a range of
    /// [`SchurState::pairs`].
    pairs: std::ops::Range<usize>,
}

pub(super) enum ReducedSolver {
    Empty,
    Dense,
    Sparse(Box<SparseState>),
}

/// Schur complement on an independent set E of variable blocks (no H block between two of
/// them, so H_EE is block-diagonal): S = H_KK − H_KE H_EE⁻¹ H_EK is factored (dense Cholesky
/// when small, else sparse with a symbolic factorisation made once), then the eliminated blocks
/// follow by back substitution. Every step runs in parallel over blocks, and all workspaces are
/// allocated once per solve. Algebraically the same solution as the plain Cholesky paths.
pub(super) struct SchurState {
    /// Eliminated variable blocks, their diagonal H blocks and their slots.
    elim: Vec<usize>,
    elim_diag: Vec<usize>,
    elim_slots: Vec<std::ops::Range<usize>>,
    /// Compact offsets of each eliminated block's scalars, and of its factor (n_e² each).
    elim_off: Vec<usize>,
    fac_off: Vec<usize>,
    /// A slot is one H block between an eliminated block e and a kept block a.
    slot_keep: Vec<usize>,
    slot_h: Vec<usize>,
    /// True when the stored block is H_ea (e before a) rather than H_ae.
    slot_transposed: Vec<bool>,
    /// Offset of the slot's matrices Gᵀ = H_ea (n_e × n_a) and W = H_ae H_ee⁻¹ (n_a × n_e).
    slot_off: Vec<usize>,
    /// The slot's eliminated block (index into `elim`) and its size n_e.
    slot_elim: Vec<usize>,
    slot_ne: Vec<usize>,
    /// Per eliminated block, the length of its slots' G (and W) storage.
    elim_wg_len: Vec<usize>,
    /// Kept variable blocks, their offsets in the reduced system, and their slots.
    keep: Vec<usize>,
    keep_offset: Vec<usize>,
    keep_slots: Vec<Vec<usize>>,
    rblocks: Vec<ReducedBlock>,
    pairs: Vec<(usize, usize)>,
    rblock_len: Vec<usize>,
    pub(super) backend: ReducedSolver,
    // Workspaces.
    fac: Vec<f64>,
    y: Vec<f64>,
    g: Vec<f64>,
    w: Vec<f64>,
    s: Vec<f64>,
}

impl SchurState {
    /// `reduced_dense_max`: reduced systems up to this many unknowns are factored densely.
    pub(super) fn new(
        layout: &Layout,
        elim: &[usize],
        reduced_dense_max: usize,
    ) -> Result<SchurState, SolverError> {
        let nv = layout.num_vars();
        let mut is_elim = vec![false; nv];
        for &e in elim {
            if e >= nv || is_elim[e] {
                return Err(SolverError::InvalidProblem(
                    "the Schur elimination group lists a block twice".into(),
                ));
            }
            is_elim[e] = true;
        }
        let mut elim: Vec<usize> = elim.to_vec();
        elim.sort_unstable();
        let mut elim_index = vec![usize::MAX; nv];
        for (i, &e) in elim.iter().enumerate() {
            elim_index[e] = i;
        }
        let keep: Vec<usize> = (0..nv).filter(|&v| !is_elim[v]).collect();
        let mut keep_index = vec![usize::MAX; nv];
        for (i, &v) in keep.iter().enumerate() {
            keep_index[v] = i;
        }
        let mut keep_offset = vec![0];
        for &v in &keep {
            keep_offset.push(keep_offset.last().unwrap() + layout.var_size(v));
        }
        // Slots per eliminated block.
        let mut elim_diag = vec![usize::MAX; elim.len()];
        let mut per_elim: Vec<Vec<(usize, usize, bool)>> = vec![Vec::new(); elim.len()];
        let mut kept_pairs: Vec<((usize, usize), usize)> = Vec::new();
        for (k, h) in layout.hblocks.iter().enumerate() {
            match (is_elim[h.row], is_elim[h.col]) {
                (true, true) if h.row == h.col => elim_diag[elim_index[h.row]] = k,
                (true, true) => {
                    return Err(SolverError::InvalidProblem(format!(
                        "the Schur elimination group must be independent, but variable blocks {} and {} share a residual block",
                        layout.var_param[h.row], layout.var_param[h.col]
                    )));
                }
                (true, false) => per_elim[elim_index[h.row]].push((keep_index[h.col], k, true)),
                (false, true) => per_elim[elim_index[h.col]].push((keep_index[h.row], k, false)),
                (false, false) => kept_pairs.push(((keep_index[h.row], keep_index[h.col]), k)),
            }
        }
        let mut slot_keep = Vec::new();
        let mut slot_h = Vec::new();
        let mut slot_transposed = Vec::new();
        let mut slot_off = Vec::new();
        let mut slot_elim = Vec::new();
        let mut slot_ne = Vec::new();
        let mut elim_wg_len = Vec::with_capacity(elim.len());
        let mut elim_slots = Vec::with_capacity(elim.len());
        let mut elim_off = vec![0];
        let mut fac_off = vec![0];
        let mut wg_len = 0;
        let mut keep_slots = vec![Vec::new(); keep.len()];
        for (i, list) in per_elim.iter_mut().enumerate() {
            let ne = layout.var_size(elim[i]);
            list.sort_unstable();
            let first = slot_keep.len();
            let wg_start = wg_len;
            for &(a, k, transposed) in list.iter() {
                slot_elim.push(i);
                slot_ne.push(ne);
                keep_slots[a].push(slot_keep.len());
                slot_keep.push(a);
                slot_h.push(k);
                slot_transposed.push(transposed);
                slot_off.push(wg_len);
                wg_len += layout.var_size(keep[a]) * ne;
            }
            elim_slots.push(first..slot_keep.len());
            elim_wg_len.push(wg_len - wg_start);
            elim_off.push(elim_off.last().unwrap() + ne);
            fac_off.push(fac_off.last().unwrap() + ne * ne);
        }
        // The reduced pattern: kept-kept H blocks, plus every pair joined through an
        // eliminated block. Entries (row, column, s1, s2): s1 = MAX marks the H block s2 (or,
        // with s2 = MAX too, a diagonal placeholder). A stable sort groups them per block and
        // keeps the pairs in elimination order.
        const NONE: usize = usize::MAX;
        let mut entries: Vec<(usize, usize, usize, usize)> =
            (0..keep.len()).map(|a| (a, a, NONE, NONE)).collect();
        for &(key, k) in &kept_pairs {
            entries.push((key.0, key.1, NONE, k));
        }
        for range in &elim_slots {
            for s1 in range.clone() {
                for s2 in range.clone() {
                    if slot_keep[s1] <= slot_keep[s2] {
                        entries.push((slot_keep[s1], slot_keep[s2], s1, s2));
                    }
                }
            }
        }
        entries.sort_by_key(|e| (e.0, e.1));
        let mut rblocks: Vec<ReducedBlock> = Vec::new();
        let mut pairs: Vec<(usize, usize)> = Vec::new();
        for (row, col, s1, s2) in entries {
            if rblocks.last().is_none_or(|r| (r.row, r.col) != (row, col)) {
                rblocks.push(ReducedBlock {
                    row,
                    col,
                    offset: 0,
                    h: None,
                    pairs: pairs.len()..pairs.len(),
                });
            }
            let r = rblocks.last_mut().unwrap();
            if s1 != NONE {
                pairs.push((s1, s2));
                r.pairs.end = pairs.len();
            } else if s2 != NONE {
                r.h = Some(s2);
            }
        }
        let mut s_len = 0;
        let mut rblock_len = Vec::with_capacity(rblocks.len());
        for r in &mut rblocks {
            r.offset = s_len;
            let len = layout.var_size(keep[r.row]) * layout.var_size(keep[r.col]);
            rblock_len.push(len);
            s_len += len;
        }
        let nr = *keep_offset.last().unwrap();
        // Dense when small or when the reduced matrix is mostly filled anyway.
        let backend = if nr == 0 {
            ReducedSolver::Empty
        } else if nr <= reduced_dense_max || 4 * s_len >= nr * nr {
            ReducedSolver::Dense
        } else {
            let blocks: Vec<(usize, usize, usize)> =
                rblocks.iter().map(|r| (r.row, r.col, r.offset)).collect();
            ReducedSolver::Sparse(Box::new(SparseState::from_blocks(&keep_offset, &blocks)?))
        };
        Ok(SchurState {
            fac: vec![0.0; *fac_off.last().unwrap()],
            y: vec![0.0; *elim_off.last().unwrap()],
            g: vec![0.0; wg_len],
            w: vec![0.0; wg_len],
            s: vec![0.0; s_len],
            elim,
            elim_diag,
            elim_slots,
            elim_off,
            fac_off,
            slot_keep,
            slot_h,
            slot_transposed,
            slot_off,
            slot_elim,
            slot_ne,
            elim_wg_len,
            keep,
            keep_offset,
            keep_slots,
            rblocks,
            pairs,
            rblock_len,
            backend,
        })
    }

    fn solve_schur(
        &mut self,
        layout: &Layout,
        hess: &[f64],
        d: &[f64],
        b: &[f64],
    ) -> Option<Vec<f64>> {
        let t0 = std::time::Instant::now();
        let (elim, elim_diag, elim_slots) = (&self.elim, &self.elim_diag, &self.elim_slots);
        let (slot_keep, slot_h, slot_tr, slot_off, slot_ne) = (
            &self.slot_keep,
            &self.slot_h,
            &self.slot_transposed,
            &self.slot_off,
            &self.slot_ne,
        );
        let keep = &self.keep;
        let keep_size = |a: usize| layout.var_size(keep[a]);
        // 1. Per eliminated block: factor A = H_ee + D_e, y = A⁻¹ b_e, G = H_ae, W = G A⁻¹.
        let fac_len: Vec<usize> = self.fac_off.windows(2).map(|w| w[1] - w[0]).collect();
        let y_len: Vec<usize> = self.elim_off.windows(2).map(|w| w[1] - w[0]).collect();
        let facs = split_lengths(&mut self.fac, &fac_len);
        let ys = split_lengths(&mut self.y, &y_len);
        let gs = split_lengths(&mut self.g, &self.elim_wg_len);
        let ws = split_lengths(&mut self.w, &self.elim_wg_len);
        let ok = facs
            .into_par_iter()
            .zip(ys)
            .zip(gs.into_par_iter().zip(ws))
            .enumerate()
            .with_min_len(64)
            .all(|(i, ((fac, y), (g, w)))| {
                let e = elim[i];
                let ne = layout.var_size(e);
                let oe = layout.var_offset[e];
                fac.copy_from_slice(layout.hess_block(hess, elim_diag[i]));
                for k in 0..ne {
                    fac[k * ne + k] += d[oe + k];
                }
                if !small_cholesky(fac, ne) {
                    return false;
                }
                y.copy_from_slice(&b[oe..oe + ne]);
                small_cholesky_solve(fac, ne, y);
                // A⁻¹ explicitly (ne solves), so each W = G A⁻¹ is a plain product rather than
                // n_a triangular solves.
                let mut inv_buf = [0.0f64; 64];
                let mut inv_vec = Vec::new();
                let inv: &mut [f64] = if ne * ne <= inv_buf.len() {
                    &mut inv_buf[..ne * ne]
                } else {
                    inv_vec.resize(ne * ne, 0.0);
                    &mut inv_vec
                };
                for (k, col) in inv.chunks_exact_mut(ne).enumerate() {
                    col[k] = 1.0;
                    small_cholesky_solve(fac, ne, col);
                }
                let inv: &[f64] = inv;
                let range = elim_slots[i].clone();
                let base = if range.is_empty() {
                    0
                } else {
                    slot_off[range.start]
                };
                for s in range {
                    let na = keep_size(slot_keep[s]);
                    let o = slot_off[s] - base;
                    let gt = &mut g[o..o + na * ne];
                    let blk = layout.hess_block(hess, slot_h[s]);
                    if slot_tr[s] {
                        // Stored as H_ea, ne × na, the layout kept here.
                        gt.copy_from_slice(blk);
                    } else {
                        for r in 0..na {
                            for k in 0..ne {
                                gt[k * na + r] = blk[r * ne + k];
                            }
                        }
                    }
                    // W[r, :] = Σ_k G[r, k] A⁻¹[k, :], with G[r, k] = Gᵀ[k, r].
                    let wm = &mut w[o..o + na * ne];
                    for (r, row) in wm.chunks_exact_mut(ne).enumerate() {
                        row.fill(0.0);
                        for (k, irow) in inv.chunks_exact(ne).enumerate() {
                            let gv = gt[k * na + r];
                            for (v, &iv) in row.iter_mut().zip(irow) {
                                *v += gv * iv;
                            }
                        }
                    }
                }
                true
            });
        if !ok {
            return None;
        }
        let t1 = t0.elapsed();
        // 2. S = H_KK − Σ_e W_ie G_jeᵀ, block by block; the reduced right-hand side
        //    r = b_K − Σ_e G_ie y_e, block row by block row.
        let (g, w, y, pairs) = (&self.g, &self.w, &self.y, &self.pairs);
        let elim_off = &self.elim_off;
        let slot_elim = &self.slot_elim;
        let dense_backend = matches!(self.backend, ReducedSolver::Dense);
        let nr = *self.keep_offset.last().unwrap();
        // Dense reduced system: the Σ W Gᵀ products are accumulated point by point (each point's
        // W and G are contiguous, so this streams through memory) into a few thread-local dense
        // matrices, summed at the end. Entry (i, j), i ≤ j, of the upper block triangle.
        let dense_products: Option<Vec<f64>> = dense_backend.then(|| {
            // Two chunks per thread for balance, but at most ~16 M doubles of accumulators.
            let chunks = (2 * rayon::current_num_threads())
                .min(elim.len())
                .min((1 << 24) / (nr * nr).max(1))
                .max(1);
            let per = elim.len().div_ceil(chunks);
            let keep_offset = &self.keep_offset;
            (0..chunks)
                .into_par_iter()
                .map(|c| {
                    let mut acc = vec![0.0; nr * nr];
                    for range in
                        &elim_slots[(c * per).min(elim.len())..((c + 1) * per).min(elim.len())]
                    {
                        for s1 in range.clone() {
                            for s2 in range.clone() {
                                let (ka, kb) = (slot_keep[s1], slot_keep[s2]);
                                if ka > kb {
                                    continue;
                                }
                                let (na, nb, ne) = (keep_size(ka), keep_size(kb), slot_ne[s1]);
                                let wa = &w[slot_off[s1]..slot_off[s1] + na * ne];
                                let gb = &g[slot_off[s2]..slot_off[s2] + nb * ne];
                                let out = &mut acc[keep_offset[ka] * nr + keep_offset[kb]..];
                                if (na, ne, nb) == (6, 3, 6) {
                                    add_product_strided::<6, 3, 6>(out, nr, wa, gb);
                                } else {
                                    for (p, wrow) in wa.chunks_exact(ne).enumerate() {
                                        let orow = &mut out[p * nr..p * nr + nb];
                                        for (&wv, grow) in wrow.iter().zip(gb.chunks_exact(nb)) {
                                            for (o, &gv) in orow.iter_mut().zip(grow) {
                                                *o += wv * gv;
                                            }
                                        }
                                    }
                                }
                            }
                        }
                    }
                    acc
                })
                .reduce_with(|mut a, b| {
                    a.iter_mut().zip(&b).for_each(|(x, y)| *x += y);
                    a
                })
                .unwrap_or_else(|| vec![0.0; nr * nr])
        });
        let sparse_blocks: &[ReducedBlock] = if dense_backend { &[] } else { &self.rblocks };
        split_lengths(&mut self.s, &self.rblock_len)
            .into_par_iter()
            .zip(sparse_blocks.par_iter())
            .with_min_len(16)
            .for_each(|(out, r)| {
                match r.h {
                    Some(k) => out.copy_from_slice(layout.hess_block(hess, k)),
                    None => out.fill(0.0),
                }
                let ni = keep_size(r.row);
                let nj = keep_size(r.col);
                let block_pairs = &pairs[r.pairs.clone()];
                // Bundle adjustment's shape (6-parameter cameras, 3-parameter points) gets a
                // kernel of fixed sizes the compiler unrolls and vectorises.
                if ni == 6 && nj == 6 && block_pairs.iter().all(|&(s1, _)| slot_ne[s1] == 3) {
                    subtract_products::<6, 3, 6>(out, block_pairs, w, g, slot_off);
                    return;
                }
                for &(s1, s2) in block_pairs {
                    let ne = slot_ne[s1];
                    let wi = &w[slot_off[s1]..slot_off[s1] + ni * ne];
                    let gtj = &g[slot_off[s2]..slot_off[s2] + nj * ne];
                    // out −= W_i G_jᵀ, row by row: contiguous rows of G_jᵀ.
                    for (wrow, orow) in wi.chunks_exact(ne).zip(out.chunks_exact_mut(nj)) {
                        for (&wv, grow) in wrow.iter().zip(gtj.chunks_exact(nj)) {
                            for (o, &gv) in orow.iter_mut().zip(grow) {
                                *o -= wv * gv;
                            }
                        }
                    }
                }
            });
        let mut rhs = vec![0.0; nr];
        let mut dk = vec![0.0; nr];
        let keep_len: Vec<usize> = (0..keep.len()).map(keep_size).collect();
        split_lengths(&mut rhs, &keep_len)
            .into_par_iter()
            .zip(split_lengths(&mut dk, &keep_len))
            .enumerate()
            .with_min_len(16)
            .for_each(|(a, (ra, da))| {
                let o = layout.var_offset[keep[a]];
                let na = ra.len();
                ra.copy_from_slice(&b[o..o + na]);
                da.copy_from_slice(&d[o..o + na]);
                for &s in &self.keep_slots[a] {
                    let ne = slot_ne[s];
                    let ie = slot_elim[s];
                    let ye = &y[elim_off[ie]..elim_off[ie] + ne];
                    let gt = &g[slot_off[s]..slot_off[s] + na * ne];
                    for (&yv, grow) in ye.iter().zip(gt.chunks_exact(na)) {
                        for (rv, &gv) in ra.iter_mut().zip(grow) {
                            *rv -= gv * yv;
                        }
                    }
                }
            });
        let t2 = t0.elapsed();
        // 3. The reduced system.
        let xk = match &mut self.backend {
            ReducedSolver::Empty => Vec::new(),
            ReducedSolver::Dense => {
                let acc = dense_products
                    .as_deref()
                    .expect("dense products accumulated");
                let mut a = Mat::from_fn(nr, nr, |i, j| -acc[i.min(j) * nr + i.max(j)]);
                for r in &self.rblocks {
                    let Some(k) = r.h else { continue };
                    let ni = keep_size(r.row);
                    let nj = keep_size(r.col);
                    let (oi, oj) = (self.keep_offset[r.row], self.keep_offset[r.col]);
                    let blk = layout.hess_block(hess, k);
                    for p in 0..ni {
                        for q in 0..nj {
                            a[(oi + p, oj + q)] += blk[p * nj + q];
                            if r.row != r.col {
                                a[(oj + q, oi + p)] += blk[p * nj + q];
                            }
                        }
                    }
                }
                for (i, v) in dk.iter().enumerate() {
                    a[(i, i)] += v;
                }
                let llt = a.llt(Side::Lower).ok()?;
                let mut x = Mat::from_fn(nr, 1, |i, _| rhs[i]);
                llt.solve_in_place(x.as_mut());
                (0..nr).map(|i| x[(i, 0)]).collect()
            }
            ReducedSolver::Sparse(sp) => sp.solve_stored(&self.s, &dk, &rhs)?,
        };
        let t3 = t0.elapsed();
        // 4. Back substitution: x_e = y_e − Σ_a W_aeᵀ x_a.
        let mut out = vec![0.0; layout.num_free()];
        for (a, &v) in keep.iter().enumerate() {
            let o = layout.var_offset[v];
            let ko = self.keep_offset[a];
            out[o..o + keep_len[a]].copy_from_slice(&xk[ko..ko + keep_len[a]]);
        }
        let mut xe = self.y.clone();
        let keep_offset = &self.keep_offset;
        split_lengths(&mut xe, &y_len)
            .into_par_iter()
            .enumerate()
            .with_min_len(64)
            .for_each(|(i, xi)| {
                let ne = xi.len();
                for s in elim_slots[i].clone() {
                    let a = slot_keep[s];
                    let na = keep_len[a];
                    let xa = &xk[keep_offset[a]..keep_offset[a] + na];
                    let wm = &w[slot_off[s]..slot_off[s] + na * ne];
                    for (row, &xv) in wm.chunks_exact(ne).zip(xa) {
                        for (o, &wv) in xi.iter_mut().zip(row) {
                            *o -= wv * xv;
                        }
                    }
                }
            });
        for (i, &e) in elim.iter().enumerate() {
            let o = layout.var_offset[e];
            let ne = layout.var_size(e);
            out[o..o + ne].copy_from_slice(&xe[elim_off[i]..elim_off[i] + ne]);
        }
        tracing::trace!(
            eliminate = t1.as_secs_f64(),
            reduce = (t2 - t1).as_secs_f64(),
            factor = (t3 - t2).as_secs_f64(),
            back = (t0.elapsed() - t3).as_secs_f64(),
            "schur solve stages (s)"
        );
        Some(out)
    }
}

impl LinearStrategy for SchurState {
    fn solve(&mut self, layout: &Layout, hess: &[f64], d: &[f64], b: &[f64]) -> Option<Vec<f64>> {
        self.solve_schur(layout, hess, d, b)
    }

    fn num_eliminated_blocks(&self) -> usize {
        self.elim.len()
    }
}
