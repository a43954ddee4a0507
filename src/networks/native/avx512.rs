//! AVX-512 kernels for the convolutions, with the epilogue (bias, residual, activation or the
//! tangents' activation gains) applied while the outputs are still in registers.
//!
//! Why hand-written: FaceMesh's layers have 3-128 channels and up to 96x96 pixels. Generic
//! matrix-product dispatch and separate epilogue passes cost more than the arithmetic there
//! (docs/benchmarks.md, "Networks", per-op profile). Register tiles of up to 12 pixels x 4
//! vectors of 16 output channels accumulate over the input channels and kernel taps directly
//! from the channels-last input (no patch matrix); partial vectors use AVX-512 masks, so any
//! channel count runs here. Work is split over the pool's threads once per op, in bands.

use std::arch::x86_64::*;

use super::kernels::{Epilogue, Gate};
use super::plan::Conv;
use super::tiling::{Geo, SendPtr, split};

/// Zeros standing in for the input pixels in the padding; the fast path needs ic <= its length.
static ZEROS: [f32; MAX_IC] = [0.0; MAX_IC];
pub(crate) const MAX_IC: usize = 2048;

/// Whether the CPU runs these kernels.
pub(crate) fn available() -> bool {
    std::is_x86_feature_detected!("avx512f")
}

/// Output channels per register tile column group: NV vectors of 16.
fn nv_for(oc: usize) -> usize {
    oc.div_ceil(16).min(4)
}

/// `y = epilogue(conv(x))` for `b` entries of any ungrouped convolution (pointwise or not).
/// `x` is [b, ih, iw, ic], `y` [b, oh, ow, oc], weights [kh, kw, ic, oc].
pub(crate) fn conv(x: &[f32], y: &mut [f32], b: usize, cv: &Conv, epi: &Epilogue) {
    let mut g = Geo::of(cv);
    assert!(g.ic <= MAX_IC);
    let pointwise = g.kh == 1 && g.kw == 1 && g.sh == 1 && g.sw == 1 && g.pt == 0 && g.pl == 0;
    let rows = if pointwise {
        // One long row: the tiles then never straddle row ends.
        let m = b * g.oh * g.ow;
        g.ih = 1;
        g.oh = 1;
        g.iw = m;
        g.ow = m;
        1
    } else {
        b * g.oh
    };
    let (ih, iw, ic) = (g.ih, g.iw, g.ic);
    let in_len = if pointwise { 0 } else { ih * iw * ic };
    assert!(x.len() >= if pointwise { g.iw * ic } else { b * in_len });
    assert!(y.len() >= rows * g.ow * g.oc);
    if let Some(r) = epi.res {
        assert!(r.len() >= rows * g.ow * g.oc);
    }
    match epi.gate {
        Gate::Own => {}
        Gate::Floats(z) => assert!(z.len() >= epi.per_entry * g.oc && epi.per_entry > 0),
        Gate::Bits(bits) => {
            assert!(bits.len() >= epi.per_entry * g.oc.div_ceil(16) && epi.per_entry > 0)
        }
    }
    assert!(epi.bias.is_none_or(|v| v.len() >= g.oc));
    assert!(
        epi.act
            .is_none_or(|a| a.pos.len() >= g.oc && a.neg.len() >= g.oc)
    );
    assert!(cv.w.len() >= g.kh * g.kw * ic * g.oc);
    let nv = nv_for(g.oc);
    let groups = g.oc.div_ceil(16 * nv);
    let fmas = rows * g.ow * g.kh * g.kw * ic * g.oc;
    let yp = SendPtr(y.as_mut_ptr());
    let oh = g.oh;
    split(rows, g.ow, groups, fmas, |rs, pxs, gs| {
        for r in rs {
            let (e, oy) = (r / oh, r % oh);
            // SAFETY: the asserts above bound every index the kernel forms; tasks write
            // disjoint (row, pixel, channel) blocks of y.
            unsafe {
                conv_row(
                    x.as_ptr().add(e * in_len),
                    &g,
                    oy,
                    r,
                    pxs.clone(),
                    gs.clone(),
                    nv,
                    &cv.w,
                    yp.get(),
                    epi,
                );
            }
        }
    });
}

#[inline]
#[target_feature(enable = "avx512f")]
#[allow(clippy::too_many_arguments)]
unsafe fn conv_row(
    xe: *const f32,
    g: &Geo,
    oy: usize,
    r: usize,
    pxs: std::ops::Range<usize>,
    gs: std::ops::Range<usize>,
    nv: usize,
    w: &[f32],
    y: *mut f32,
    epi: &Epilogue,
) {
    for grp in gs {
        let oc0 = grp * 16 * nv;
        let left = g.oc - oc0;
        let vecs = left.div_ceil(16).min(nv);
        let mut ox = pxs.start;
        macro_rules! run {
            ($mr:literal, $nv:literal) => {{
                while ox + $mr <= pxs.end {
                    // SAFETY: as in `conv`.
                    unsafe { tile::<$mr, $nv>(xe, g, oy, r, ox, oc0, w, y, epi) };
                    ox += $mr;
                }
                while ox < pxs.end {
                    unsafe { tile::<1, $nv>(xe, g, oy, r, ox, oc0, w, y, epi) };
                    ox += 1;
                }
            }};
        }
        match vecs {
            1 => run!(12, 1),
            2 => run!(8, 2),
            3 => run!(6, 3),
            _ => run!(6, 4),
        }
    }
}

/// Lanes of output channels oc0 + 16 v .. that exist.
#[inline]
#[target_feature(enable = "avx512f")]
fn lane_mask(oc: usize, oc0: usize, v: usize) -> __mmask16 {
    let at = oc0 + 16 * v;
    if at >= oc {
        0
    } else if oc - at >= 16 {
        0xffff
    } else {
        ((1u32 << (oc - at)) - 1) as __mmask16
    }
}

/// MR pixels ox.. of output row `r` (entry-local row `oy`) by NV vectors of output channels
/// from oc0.
#[inline]
#[target_feature(enable = "avx512f")]
#[allow(clippy::too_many_arguments)]
unsafe fn tile<const MR: usize, const NV: usize>(
    xe: *const f32,
    g: &Geo,
    oy: usize,
    r: usize,
    ox: usize,
    oc0: usize,
    w: &[f32],
    y: *mut f32,
    epi: &Epilogue,
) {
    let mut mask = [0 as __mmask16; NV];
    for (v, m) in mask.iter_mut().enumerate() {
        *m = lane_mask(g.oc, oc0, v);
    }
    let mut acc = [[_mm512_setzero_ps(); NV]; MR];
    let wp = w.as_ptr();
    // When every pixel's kernel row lies inside the input row, a row's kw taps are kw*ic
    // contiguous inputs against kw*ic contiguous weight rows: one run instead of kw.
    let ix_first = (ox * g.sw) as isize - g.pl as isize;
    let ix_last = ((ox + MR - 1) * g.sw + g.kw - 1) as isize - g.pl as isize;
    let (runs, run_len) = if ix_first >= 0 && ix_last < g.iw as isize {
        (1, g.kw * g.ic)
    } else {
        (g.kw, g.ic)
    };
    if runs == 1 {
        // Interior: pixel p's inputs start at base + p * stride, one base register for all.
        let stride = g.sw * g.ic;
        for ky in 0..g.kh {
            let iy = (oy * g.sh + ky) as isize - g.pt as isize;
            if iy < 0 || iy >= g.ih as isize {
                continue;
            }
            // SAFETY: the tile's pixels' kernel rows lie inside input row iy (checked above).
            let base = unsafe { xe.add((iy as usize * g.iw + ix_first as usize) * g.ic) };
            let wt = unsafe { wp.add(ky * g.kw * g.ic * g.oc + oc0) };
            for ci in 0..run_len {
                let mut wv = [_mm512_setzero_ps(); NV];
                for v in 0..NV {
                    wv[v] = unsafe { _mm512_maskz_loadu_ps(mask[v], wt.add(ci * g.oc + 16 * v)) };
                }
                let xc = unsafe { base.add(ci) };
                for (p, ap) in acc.iter_mut().enumerate() {
                    let xb = _mm512_set1_ps(unsafe { *xc.add(p * stride) });
                    for v in 0..NV {
                        ap[v] = _mm512_fmadd_ps(xb, wv[v], ap[v]);
                    }
                }
            }
        }
    }
    for ky in 0..g.kh {
        if runs == 1 {
            break;
        }
        let iy = (oy * g.sh + ky) as isize - g.pt as isize;
        if iy < 0 || iy >= g.ih as isize {
            continue;
        }
        for kx in 0..runs {
            let mut src = [ZEROS.as_ptr(); MR];
            for (p, s) in src.iter_mut().enumerate() {
                let ix = ((ox + p) * g.sw + kx) as isize - g.pl as isize;
                if ix >= 0 && ix < g.iw as isize {
                    // SAFETY: (iy, ix) lies in the entry's input (and, for a merged run, so
                    // do the kw - 1 pixels after it).
                    *s = unsafe { xe.add((iy as usize * g.iw + ix as usize) * g.ic) };
                }
            }
            // SAFETY: tap rows of the weights, in bounds by `conv`'s assert.
            let wt = unsafe { wp.add((ky * g.kw + kx) * g.ic * g.oc + oc0) };
            for ci in 0..run_len {
                let mut wv = [_mm512_setzero_ps(); NV];
                for v in 0..NV {
                    wv[v] = unsafe { _mm512_maskz_loadu_ps(mask[v], wt.add(ci * g.oc + 16 * v)) };
                }
                for p in 0..MR {
                    let xb = _mm512_set1_ps(unsafe { *src[p].add(ci) });
                    for v in 0..NV {
                        acc[p][v] = _mm512_fmadd_ps(xb, wv[v], acc[p][v]);
                    }
                }
            }
        }
    }
    // The epilogue, in registers.
    let q0 = r * g.ow + ox;
    // Gate pixels, wrapping at the entry's end (a tile may straddle two entries).
    let mut gq = [0usize; MR];
    let nvt = g.oc.div_ceil(16);
    if !matches!(epi.gate, Gate::Own) {
        let mut at = q0 % epi.per_entry;
        for slot in gq.iter_mut() {
            *slot = at;
            at += 1;
            if at == epi.per_entry {
                at = 0;
            }
        }
    }
    for v in 0..NV {
        let (m, c) = (mask[v], oc0 + 16 * v);
        let bias = epi
            .bias
            .map(|b| unsafe { _mm512_maskz_loadu_ps(m, b.as_ptr().add(c)) });
        let gains = epi.act.map(|a| unsafe {
            (
                _mm512_maskz_loadu_ps(m, a.pos.as_ptr().add(c)),
                _mm512_maskz_loadu_ps(m, a.neg.as_ptr().add(c)),
            )
        });
        for p in 0..MR {
            let q = q0 + p;
            let mut val = acc[p][v];
            if let Some(b) = bias {
                val = _mm512_add_ps(val, b);
            }
            if let Some(res) = epi.res {
                let rv = unsafe { _mm512_maskz_loadu_ps(m, res.as_ptr().add(q * g.oc + c)) };
                val = _mm512_add_ps(val, rv);
            }
            if let Some((pos, neg)) = gains {
                let positive = match epi.gate {
                    Gate::Bits(bits) => bits[gq[p] * nvt + c / 16],
                    Gate::Floats(z) => {
                        let zv =
                            unsafe { _mm512_maskz_loadu_ps(m, z.as_ptr().add(gq[p] * g.oc + c)) };
                        _mm512_cmp_ps_mask::<_CMP_GT_OQ>(zv, _mm512_setzero_ps())
                    }
                    Gate::Own => _mm512_cmp_ps_mask::<_CMP_GT_OQ>(val, _mm512_setzero_ps()),
                };
                val = _mm512_mul_ps(val, _mm512_mask_blend_ps(positive, neg, pos));
            }
            unsafe { _mm512_mask_storeu_ps(y.add(q * g.oc + c), m, val) };
        }
    }
}

/// `y = depthwise(x) + bias` for `b` entries; `x` [b, ih, iw, c], weights [kh, kw, c].
pub(crate) fn depthwise(x: &[f32], y: &mut [f32], b: usize, cv: &Conv, bias: Option<&[f32]>) {
    let g = Geo::of(cv);
    let (in_len, row) = (g.ih * g.iw * g.ic, g.ow * g.oc);
    assert!(x.len() >= b * in_len && y.len() >= b * g.oh * row);
    assert!(cv.w.len() >= g.kh * g.kw * g.ic && g.oc == g.ic);
    assert!(bias.is_none_or(|v| v.len() >= g.oc));
    let rows = b * g.oh;
    let yp = SendPtr(y.as_mut_ptr());
    split(rows, 1, 1, rows * row * g.kh * g.kw, |rs, _, gs| {
        if gs.is_empty() {
            // A band of channel groups with nothing in it (depthwise runs as one group).
            return;
        }
        for r in rs {
            let (e, oy) = (r / g.oh, r % g.oh);
            // SAFETY: bounded by the asserts above; each task writes its own rows.
            unsafe {
                let (xe, yr) = (x.as_ptr().add(e * in_len), yp.get().add(r * row));
                if g.kh == 3 && g.kw == 3 {
                    dw_row::<3, 3>(xe, &g, oy, &cv.w, bias, yr)
                } else {
                    dw_row_any(xe, &g, oy, &cv.w, bias, yr)
                }
            }
        }
    });
}

#[inline]
#[target_feature(enable = "avx512f")]
#[allow(clippy::needless_range_loop)] // wv[ky][kx] and xr[ky] side by side
unsafe fn dw_row<const KH: usize, const KW: usize>(
    xe: *const f32,
    g: &Geo,
    oy: usize,
    w: &[f32],
    bias: Option<&[f32]>,
    yr: *mut f32,
) {
    let c = g.ic;
    for c0 in (0..c).step_by(16) {
        let m = lane_mask(c, c0, 0);
        let mut wv = [[_mm512_setzero_ps(); KW]; KH];
        for (ky, wr) in wv.iter_mut().enumerate() {
            for (kx, wk) in wr.iter_mut().enumerate() {
                *wk = unsafe { _mm512_maskz_loadu_ps(m, w.as_ptr().add((ky * KW + kx) * c + c0)) };
            }
        }
        let b0 = bias.map_or(_mm512_setzero_ps(), |b| unsafe {
            _mm512_maskz_loadu_ps(m, b.as_ptr().add(c0))
        });
        // Rows of the input this output row reads, None in the padding.
        let mut xr = [None; KH];
        for (ky, slot) in xr.iter_mut().enumerate() {
            let iy = (oy * g.sh + ky) as isize - g.pt as isize;
            if iy >= 0 && iy < g.ih as isize {
                *slot = Some(unsafe { xe.add(iy as usize * g.iw * c + c0) });
            }
        }
        // Blocks of B pixels whose taps all lie inside the row run without checks and with B
        // independent accumulators (one chain of KH*KW dependent FMAs would be latency-bound).
        const B: usize = 8;
        // Pixels lo..hi have all their taps inside the row.
        let lo = g.pl.div_ceil(g.sw).min(g.ow);
        let hi = if g.iw + g.pl >= KW {
            ((g.iw + g.pl - KW) / g.sw + 1).clamp(lo, g.ow)
        } else {
            lo
        };
        let mut ox = 0;
        while ox < g.ow {
            let ix0 = (ox * g.sw) as isize - g.pl as isize;
            if ox >= lo && ox < hi && hi - lo >= B {
                // The last block steps back to end at hi (recomputing a few pixels).
                let start = ox.min(hi - B);
                let ix0 = (start * g.sw) as isize - g.pl as isize;
                let mut acc = [b0; B];
                for ky in 0..KH {
                    let Some(row) = xr[ky] else { continue };
                    // SAFETY: every tap of the block is inside the row (lo..hi).
                    let at = unsafe { row.add(ix0 as usize * c) };
                    for kx in 0..KW {
                        let wk = wv[ky][kx];
                        for (p, a) in acc.iter_mut().enumerate() {
                            let xv =
                                unsafe { _mm512_maskz_loadu_ps(m, at.add((p * g.sw + kx) * c)) };
                            *a = _mm512_fmadd_ps(xv, wk, *a);
                        }
                    }
                }
                for (p, a) in acc.iter().enumerate() {
                    unsafe { _mm512_mask_storeu_ps(yr.add((start + p) * c + c0), m, *a) };
                }
                ox = start + B;
                continue;
            }
            let mut acc = b0;
            for ky in 0..KH {
                let Some(row) = xr[ky] else { continue };
                for kx in 0..KW {
                    let ix = ix0 + kx as isize;
                    if ix < 0 || ix >= g.iw as isize {
                        continue;
                    }
                    let xv = unsafe { _mm512_maskz_loadu_ps(m, row.add(ix as usize * c)) };
                    acc = _mm512_fmadd_ps(xv, wv[ky][kx], acc);
                }
            }
            unsafe { _mm512_mask_storeu_ps(yr.add(ox * c + c0), m, acc) };
            ox += 1;
        }
    }
}

#[inline]
#[target_feature(enable = "avx512f")]
unsafe fn dw_row_any(
    xe: *const f32,
    g: &Geo,
    oy: usize,
    w: &[f32],
    bias: Option<&[f32]>,
    yr: *mut f32,
) {
    let c = g.ic;
    for c0 in (0..c).step_by(16) {
        let m = lane_mask(c, c0, 0);
        let b0 = bias.map_or(_mm512_setzero_ps(), |b| unsafe {
            _mm512_maskz_loadu_ps(m, b.as_ptr().add(c0))
        });
        for ox in 0..g.ow {
            let mut acc = b0;
            for ky in 0..g.kh {
                let iy = (oy * g.sh + ky) as isize - g.pt as isize;
                if iy < 0 || iy >= g.ih as isize {
                    continue;
                }
                for kx in 0..g.kw {
                    let ix = (ox * g.sw + kx) as isize - g.pl as isize;
                    if ix < 0 || ix >= g.iw as isize {
                        continue;
                    }
                    let at = (iy as usize * g.iw + ix as usize) * c + c0;
                    let xv = unsafe { _mm512_maskz_loadu_ps(m, xe.add(at)) };
                    let wk = unsafe {
                        _mm512_maskz_loadu_ps(m, w.as_ptr().add((ky * g.kw + kx) * c + c0))
                    };
                    acc = _mm512_fmadd_ps(xv, wk, acc);
                }
            }
            unsafe { _mm512_mask_storeu_ps(yr.add(ox * c + c0), m, acc) };
        }
    }
}

/// Per pixel and 16-channel vector of `z` ([pixels, c]), the lanes where z > 0: the gate
/// the tangents' activation gains are chosen by (16x less memory traffic than z itself).
pub(crate) fn sign_bits(z: &[f32], c: usize, bits: &mut Vec<u16>) {
    let pixels = z.len() / c;
    let nv = c.div_ceil(16);
    bits.clear();
    bits.resize(pixels * nv, 0);
    // SAFETY: z has pixels * c values and bits pixels * nv.
    unsafe { sign_bits_imp(z, c, nv, bits) }
}

#[target_feature(enable = "avx512f")]
unsafe fn sign_bits_imp(z: &[f32], c: usize, nv: usize, bits: &mut [u16]) {
    for (px, out) in z.chunks_exact(c).zip(bits.chunks_exact_mut(nv)) {
        for (v, o) in out.iter_mut().enumerate() {
            let m = lane_mask(c, 0, v);
            let zv = unsafe { _mm512_maskz_loadu_ps(m, px.as_ptr().add(16 * v)) };
            *o = _mm512_cmp_ps_mask::<_CMP_GT_OQ>(zv, _mm512_setzero_ps());
        }
    }
}

/// A max-pool's selection for the tangents: per output pixel, 16-channel vector and window
/// position, the lanes where the input equals the window's max. Returns false (and the masks
/// are not to be used) if some window has tied maxima, which share the tangent instead.
pub(crate) fn pool_masks(
    pool: &super::kernels::Pool,
    x: &[f32],
    y: &[f32],
    out: &mut Vec<u16>,
) -> bool {
    let (c, kk) = (pool.c, pool.kh * pool.kw);
    let nv = c.div_ceil(16);
    assert!(x.len() >= pool.ih * pool.iw * c && y.len() >= pool.oh * pool.ow * c);
    assert!(pool.oh * pool.kh <= pool.ih && pool.ow * pool.kw <= pool.iw);
    out.clear();
    out.resize(pool.oh * pool.ow * nv * kk, 0);
    // SAFETY: bounded by the asserts above.
    unsafe { pool_masks_imp(pool, x, y, out) }
}

#[target_feature(enable = "avx512f")]
unsafe fn pool_masks_imp(
    pool: &super::kernels::Pool,
    x: &[f32],
    y: &[f32],
    out: &mut [u16],
) -> bool {
    let (c, kk) = (pool.c, pool.kh * pool.kw);
    let nv = c.div_ceil(16);
    let mut unique = true;
    for oy in 0..pool.oh {
        for ox in 0..pool.ow {
            let q = oy * pool.ow + ox;
            for v in 0..nv {
                let m = lane_mask(c, 0, v);
                let ym = unsafe { _mm512_maskz_loadu_ps(m, y.as_ptr().add(q * c + 16 * v)) };
                let mut seen: __mmask16 = 0;
                for ky in 0..pool.kh {
                    for kx in 0..pool.kw {
                        let at = ((oy * pool.kh + ky) * pool.iw + ox * pool.kw + kx) * c + 16 * v;
                        let xv = unsafe { _mm512_maskz_loadu_ps(m, x.as_ptr().add(at)) };
                        let hit = _mm512_mask_cmp_ps_mask::<_CMP_EQ_OQ>(m, xv, ym);
                        unique &= hit & seen == 0;
                        seen |= hit;
                        out[(q * nv + v) * kk + ky * pool.kw + kx] = hit;
                    }
                }
            }
        }
    }
    unique
}

/// Max-pool tangents [b, out] from tangents [b, in] and tie-free [`pool_masks`].
pub(crate) fn pool_tangent(
    pool: &super::kernels::Pool,
    masks: &[u16],
    tx: &[f32],
    ty: &mut [f32],
    b: usize,
) {
    let (c, kk) = (pool.c, pool.kh * pool.kw);
    let nv = c.div_ceil(16);
    let (in_len, row) = (pool.ih * pool.iw * c, pool.ow * c);
    assert!(tx.len() >= b * in_len && ty.len() >= b * pool.oh * row);
    assert!(masks.len() >= pool.oh * pool.ow * nv * kk);
    assert!(pool.oh * pool.kh <= pool.ih && pool.ow * pool.kw <= pool.iw);
    let rows = b * pool.oh;
    let yp = SendPtr(ty.as_mut_ptr());
    split(rows, 1, 1, rows * row * kk, |rs, _, gs| {
        if gs.is_empty() {
            return;
        }
        for r in rs {
            let (e, oy) = (r / pool.oh, r % pool.oh);
            // SAFETY: bounded by the asserts above; each task writes its own rows.
            unsafe {
                pool_tangent_row(
                    pool,
                    masks,
                    tx.as_ptr().add(e * in_len),
                    oy,
                    yp.get().add(r * row),
                )
            }
        }
    });
}

#[target_feature(enable = "avx512f")]
unsafe fn pool_tangent_row(
    pool: &super::kernels::Pool,
    masks: &[u16],
    te: *const f32,
    oy: usize,
    out: *mut f32,
) {
    let (c, kk) = (pool.c, pool.kh * pool.kw);
    let nv = c.div_ceil(16);
    for ox in 0..pool.ow {
        let q = oy * pool.ow + ox;
        for v in 0..nv {
            let m = lane_mask(c, 0, v);
            let mut acc = _mm512_setzero_ps();
            for ky in 0..pool.kh {
                for kx in 0..pool.kw {
                    let hit = masks[(q * nv + v) * kk + ky * pool.kw + kx];
                    let at = ((oy * pool.kh + ky) * pool.iw + ox * pool.kw + kx) * c + 16 * v;
                    acc = unsafe { _mm512_mask_loadu_ps(acc, hit, te.add(at)) };
                }
            }
            unsafe { _mm512_mask_storeu_ps(out.add(ox * c + 16 * v), m, acc) };
        }
    }
}
