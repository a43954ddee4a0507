//! AVX2 + FMA kernels for the convolutions, depthwise convolutions and max-pool tangents, with
//! the epilogue (bias, residual, activation or the tangents' activation gains) applied while the
//! outputs are still in registers.
//!
//! The same design as `avx512.rs`, fitted to 8-lane vectors and 16 registers: tiles of 12 pixels
//! x 1 vector or 6 pixels x 2 vectors of 8 output channels (12 accumulators, the weights and one
//! broadcast input), and single pixels x 8 vectors where a row is shorter than a tile (the heads,
//! where one pixel's chain of dependent FMAs would wait on latency). AVX2 has no mask registers:
//! a channel group that ends inside a vector runs a separate instantiation that loads and stores
//! through lane masks, so the full groups pay nothing for it. Gates share the AVX-512 format (one
//! `u16` of sign bits per pixel and 16 channels), so the dispatch and tests treat both alike.
//!
//! Over 700 lines because it is one instruction set's kernels, kept together (as `avx512.rs` is)
//! so the two can be read side by side; their tests are in `kernels::tests`, against the f64
//! reference.

use std::arch::x86_64::*;

use super::kernels::{Epilogue, Gate, Pool};
use super::plan::Conv;
use super::tiling::{Geo, SendPtr, split};

/// Zeros standing in for the input pixels in the padding; the fast path needs ic <= its length.
static ZEROS: [f32; MAX_IC] = [0.0; MAX_IC];
pub(crate) const MAX_IC: usize = 2048;

/// Unaligned loads, broadcasts and stores that stay plain `vmovups` / `vbroadcastss` in the
/// project's dev profile, which keeps debug assertions on: there `_mm256_loadu_ps` goes through
/// `copy_nonoverlapping`'s checked wrapper, and raw-pointer reads in this crate get null and
/// alignment checks, which together tripled the inner loops (and kept the accumulators in
/// memory). `vlddqu` and `_mm_load_ss` are core's own, unchecked. For the same reason the hot
/// loops step pointers with `wrapping_add`; the bounds are asserted once per op.
macro_rules! rd {
    ($p:expr) => {
        _mm256_castsi256_ps(unsafe { _mm256_lddqu_si256($p as *const __m256i) })
    };
}
/// `*p = v` (8 lanes), through an alignment-1 type (stores are few; see [`rd`]).
macro_rules! wr {
    ($p:expr, $v:expr) => {
        unsafe { *($p as *mut V) = V($v) }
    };
}
/// `*p` broadcast to 8 lanes.
macro_rules! bc {
    ($p:expr) => {
        _mm256_broadcastss_ps(unsafe { _mm_load_ss($p) })
    };
}

#[derive(Clone, Copy)]
#[repr(C, packed)]
struct V(__m256);

/// Whether the CPU runs these kernels.
pub(crate) fn available() -> bool {
    std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")
}

/// The first `n` lanes (n clamped to 8) as a load/store mask.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn lanes(n: usize) -> __m256i {
    _mm256_cmpgt_epi32(
        _mm256_set1_epi32(n.min(8) as i32),
        _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7),
    )
}

/// Per byte, the lanes whose bit is set (lane i: bit i) as an all-ones/all-zeros mask: one
/// load per vector of tangents where computing it takes five instructions.
static BIT_LANES: [[u32; 8]; 256] = {
    let mut t = [[0u32; 8]; 256];
    let mut b = 0;
    while b < 256 {
        let mut i = 0;
        while i < 8 {
            if b >> i & 1 != 0 {
                t[b][i] = u32::MAX;
            }
            i += 1;
        }
        b += 1;
    }
    t
};

/// The lanes whose bit is set in `byte` (lane i: bit i), as a blend mask.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn bit_lanes(byte: u32) -> __m256 {
    rd!(BIT_LANES[(byte & 0xff) as usize].as_ptr())
}

/// Vectors of 8 output channels per tile: 2 (tiles of 6 pixels) or 1 (12 pixels); 8 vectors of
/// single pixels when rows are shorter than a tile.
fn nv_for(oc: usize, ow: usize) -> usize {
    if ow < 6 { 8 } else { oc.div_ceil(8).min(2) }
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
    let nv = nv_for(g.oc, g.ow);
    let groups = g.oc.div_ceil(8 * nv);
    let fmas = rows * g.ow * g.kh * g.kw * ic * g.oc;
    let yp = SendPtr(y.as_mut_ptr());
    let oh = g.oh;
    split(rows, g.ow, groups, fmas, |rs, pxs, gs| {
        for r in rs {
            let (e, oy) = (r / oh, r % oh);
            // SAFETY: the asserts above bound every index the kernel forms; tasks write
            // disjoint (row, pixel, channel) blocks of y; `available()` was checked by the
            // dispatch.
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
#[target_feature(enable = "avx2,fma")]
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
        let oc0 = grp * 8 * nv;
        let left = g.oc - oc0;
        let vecs = left.div_ceil(8).min(nv);
        let part = left < 8 * vecs;
        let mut ox = pxs.start;
        // Full tiles, then one tile of the pixels left (its own instantiation, so a short row
        // still has that many independent accumulator chains).
        macro_rules! run {
            ($mr:literal, $nv:literal, $part:literal; $($k:literal)*) => {{
                while pxs.end - ox >= $mr {
                    // SAFETY: as in `conv`.
                    unsafe { tile::<$mr, $nv, $part>(xe, g, oy, r, ox, oc0, w, y, epi) };
                    ox += $mr;
                }
                match pxs.end - ox {
                    0 => {}
                    $($k => unsafe { tile::<$k, $nv, $part>(xe, g, oy, r, ox, oc0, w, y, epi) },)*
                    _ => unreachable!("fewer pixels left than a tile"),
                }
            }};
        }
        if nv == 8 {
            // A group of fewer than 8 vectors is the last one: the masked instantiation
            // skips the vectors past the end.
            if left < 64 {
                run!(1, 8, true;)
            } else {
                run!(1, 8, false;)
            }
        } else {
            match (vecs, part) {
                (1, false) => run!(12, 1, false; 1 2 3 4 5 6 7 8 9 10 11),
                (1, true) => run!(12, 1, true; 1 2 3 4 5 6 7 8 9 10 11),
                (_, false) => run!(6, 2, false; 1 2 3 4 5),
                (_, true) => run!(6, 2, true; 1 2 3 4 5),
            }
        }
    }
}

/// MR pixels ox.. of output row `r` (entry-local row `oy`) by NV vectors of output channels
/// from oc0; PART: some of those channels lie past the end (masked loads and stores).
#[inline]
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
unsafe fn tile<const MR: usize, const NV: usize, const PART: bool>(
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
    let mut mask = [_mm256_setzero_si256(); NV];
    if PART {
        for (v, m) in mask.iter_mut().enumerate() {
            *m = lanes(g.oc.saturating_sub(oc0 + 8 * v));
        }
    }
    macro_rules! ld {
        ($p:expr, $v:expr) => {
            if PART {
                unsafe { _mm256_maskload_ps($p, mask[$v]) }
            } else {
                rd!($p)
            }
        };
    }
    let mut acc = [[_mm256_setzero_ps(); NV]; MR];
    let wp = w.as_ptr();
    // When every pixel's kernel row lies inside the input row, a row's kw taps are kw*ic
    // contiguous inputs against kw*ic contiguous weight rows: one run instead of kw.
    let ix_first = (ox * g.sw) as isize - g.pl as isize;
    let ix_last = ((ox + MR - 1) * g.sw + g.kw - 1) as isize - g.pl as isize;
    let interior = ix_first >= 0 && ix_last < g.iw as isize;
    if interior {
        // Pixel p's inputs start at base + p * stride, one base register for all.
        let (stride, run_len) = (g.sw * g.ic, g.kw * g.ic);
        for ky in 0..g.kh {
            let iy = (oy * g.sh + ky) as isize - g.pt as isize;
            if iy < 0 || iy >= g.ih as isize {
                continue;
            }
            // In bounds: the tile's pixels' kernel rows lie inside input row iy (checked
            // above), and the weights' tap rows by `conv`'s assert.
            let base = xe.wrapping_add((iy as usize * g.iw + ix_first as usize) * g.ic);
            let mut src = [base; MR];
            for (p, s) in src.iter_mut().enumerate() {
                *s = base.wrapping_add(p * stride);
            }
            let mut wt = wp.wrapping_add(ky * g.kw * g.ic * g.oc + oc0);
            for _ in 0..run_len {
                let mut wv = [_mm256_setzero_ps(); NV];
                for (v, wk) in wv.iter_mut().enumerate() {
                    *wk = ld!(wt.wrapping_add(8 * v), v);
                }
                for (ap, s) in acc.iter_mut().zip(src.iter_mut()) {
                    let xb = bc!(*s);
                    *s = s.wrapping_add(1);
                    for v in 0..NV {
                        ap[v] = _mm256_fmadd_ps(xb, wv[v], ap[v]);
                    }
                }
                wt = wt.wrapping_add(g.oc);
            }
        }
    } else {
        for ky in 0..g.kh {
            let iy = (oy * g.sh + ky) as isize - g.pt as isize;
            if iy < 0 || iy >= g.ih as isize {
                continue;
            }
            for kx in 0..g.kw {
                let mut src = [ZEROS.as_ptr(); MR];
                for (p, s) in src.iter_mut().enumerate() {
                    let ix = ((ox + p) * g.sw + kx) as isize - g.pl as isize;
                    if ix >= 0 && ix < g.iw as isize {
                        // (iy, ix) lies in the entry's input.
                        *s = xe.wrapping_add((iy as usize * g.iw + ix as usize) * g.ic);
                    }
                }
                // Tap rows of the weights, in bounds by `conv`'s assert.
                let mut wt = wp.wrapping_add((ky * g.kw + kx) * g.ic * g.oc + oc0);
                for _ in 0..g.ic {
                    let mut wv = [_mm256_setzero_ps(); NV];
                    for (v, wk) in wv.iter_mut().enumerate() {
                        *wk = ld!(wt.wrapping_add(8 * v), v);
                    }
                    for (ap, s) in acc.iter_mut().zip(src.iter_mut()) {
                        let xb = bc!(*s);
                        // The padding's stand-in is ZEROS, ic long: it steps along too.
                        *s = s.wrapping_add(1);
                        for v in 0..NV {
                            ap[v] = _mm256_fmadd_ps(xb, wv[v], ap[v]);
                        }
                    }
                    wt = wt.wrapping_add(g.oc);
                }
            }
        }
    }
    // The epilogue, in registers.
    let q0 = r * g.ow + ox;
    // Per pixel, the offset of its outputs (and residuals) and of its gate's values; gate
    // pixels wrap at the entry's end (a tile may straddle two entries). With one entry per
    // call, as the JVP's lanes run, the wrap never happens and needs no division.
    let mut yo = [0usize; MR];
    let mut go = [0usize; MR];
    let mut gw = [0usize; MR];
    let nvt = g.oc.div_ceil(16);
    let mut at = if matches!(epi.gate, Gate::Own) || q0 < epi.per_entry {
        q0
    } else {
        q0 % epi.per_entry
    };
    for p in 0..MR {
        yo[p] = (q0 + p) * g.oc + oc0;
        go[p] = at * g.oc + oc0;
        gw[p] = at * nvt;
        at += 1;
        if at == epi.per_entry {
            at = 0;
        }
    }
    let zero = _mm256_setzero_ps();
    for v in 0..NV {
        let c = oc0 + 8 * v;
        if PART && c >= g.oc {
            break;
        }
        // Matches, not Option::map: the loads must stay in this function's AVX2 context.
        #[allow(clippy::manual_map)]
        let bias = match epi.bias {
            Some(b) => Some(ld!(b.as_ptr().wrapping_add(c), v)),
            None => None,
        };
        #[allow(clippy::manual_map)]
        let gains = match epi.act {
            Some(a) => Some((
                ld!(a.pos.as_ptr().wrapping_add(c), v),
                ld!(a.neg.as_ptr().wrapping_add(c), v),
            )),
            None => None,
        };
        for p in 0..MR {
            let mut val = acc[p][v];
            if let Some(b) = bias {
                val = _mm256_add_ps(val, b);
            }
            if let Some(res) = epi.res {
                val = _mm256_add_ps(val, ld!(res.as_ptr().wrapping_add(yo[p] + 8 * v), v));
            }
            if let Some((pos, neg)) = gains {
                let positive = match epi.gate {
                    // Channel c is a multiple of 8: its byte of its 16-channel word.
                    Gate::Bits(bits) => {
                        bit_lanes(((bits[gw[p] + c / 16] >> (c % 16)) & 0xff) as u32)
                    }
                    Gate::Floats(z) => {
                        let zv = ld!(z.as_ptr().wrapping_add(go[p] + 8 * v), v);
                        _mm256_cmp_ps::<_CMP_GT_OQ>(zv, zero)
                    }
                    Gate::Own => _mm256_cmp_ps::<_CMP_GT_OQ>(val, zero),
                };
                val = _mm256_mul_ps(val, _mm256_blendv_ps(neg, pos, positive));
            }
            let out = y.wrapping_add(yo[p] + 8 * v);
            if PART {
                unsafe { _mm256_maskstore_ps(out, mask[v], val) };
            } else {
                wr!(out, val);
            }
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
                for c0 in (0..g.ic).step_by(8) {
                    match (g.kh, g.kw, g.ic - c0 < 8) {
                        (3, 3, false) => dw_slice::<3, 3, false>(xe, &g, oy, &cv.w, bias, yr, c0),
                        (3, 3, true) => dw_slice::<3, 3, true>(xe, &g, oy, &cv.w, bias, yr, c0),
                        _ => dw_slice_any(xe, &g, oy, &cv.w, bias, yr, c0),
                    }
                }
            }
        }
    });
}

/// Channels c0..c0+8 of one output row of a KHxKW depthwise convolution.
#[inline]
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::needless_range_loop)] // wv[ky][kx] and xr[ky] side by side
unsafe fn dw_slice<const KH: usize, const KW: usize, const PART: bool>(
    xe: *const f32,
    g: &Geo,
    oy: usize,
    w: &[f32],
    bias: Option<&[f32]>,
    yr: *mut f32,
    c0: usize,
) {
    let c = g.ic;
    let m = lanes(c - c0);
    macro_rules! ld {
        ($p:expr) => {
            if PART {
                unsafe { _mm256_maskload_ps($p, m) }
            } else {
                rd!($p)
            }
        };
    }
    macro_rules! st {
        ($p:expr, $v:expr) => {
            if PART {
                unsafe { _mm256_maskstore_ps($p, m, $v) }
            } else {
                wr!($p, $v)
            }
        };
    }
    let mut wv = [[_mm256_setzero_ps(); KW]; KH];
    for (ky, wr) in wv.iter_mut().enumerate() {
        for (kx, wk) in wr.iter_mut().enumerate() {
            *wk = ld!(w.as_ptr().wrapping_add((ky * KW + kx) * c + c0));
        }
    }
    let b0 = match bias {
        Some(b) => ld!(b.as_ptr().wrapping_add(c0)),
        None => _mm256_setzero_ps(),
    };
    // Rows of the input this output row reads, None in the padding.
    let mut xr = [None; KH];
    for (ky, slot) in xr.iter_mut().enumerate() {
        let iy = (oy * g.sh + ky) as isize - g.pt as isize;
        if iy >= 0 && iy < g.ih as isize {
            *slot = Some(xe.wrapping_add(iy as usize * g.iw * c + c0));
        }
    }
    // Blocks of B pixels whose taps all lie inside the row run without checks and with B
    // independent accumulators (one chain of KH*KW dependent FMAs would be latency-bound).
    const B: usize = 8;
    // Offsets of the block's pixels' first taps, and of the taps within a row.
    let mut poff = [0usize; B];
    for (p, o) in poff.iter_mut().enumerate() {
        *o = p * g.sw * c;
    }
    let mut koff = [0usize; KW];
    for (kx, o) in koff.iter_mut().enumerate() {
        *o = kx * c;
    }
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
                // Every tap of the block is inside the row (lo..hi).
                let at = row.wrapping_add(ix0 as usize * c);
                for kx in 0..KW {
                    let wk = wv[ky][kx];
                    let atk = at.wrapping_add(koff[kx]);
                    for (p, a) in acc.iter_mut().enumerate() {
                        let xv = ld!(atk.wrapping_add(poff[p]));
                        *a = _mm256_fmadd_ps(xv, wk, *a);
                    }
                }
            }
            let out = yr.wrapping_add(start * c + c0);
            for (p, a) in acc.iter().enumerate() {
                st!(out.wrapping_add(p * c), *a);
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
                let xv = ld!(row.wrapping_add(ix as usize * c));
                acc = _mm256_fmadd_ps(xv, wv[ky][kx], acc);
            }
        }
        st!(yr.wrapping_add(ox * c + c0), acc);
        ox += 1;
    }
}

/// [`dw_slice`] for any kernel size (none in the MediaPipe graphs), always through masks.
#[inline]
#[target_feature(enable = "avx2,fma")]
unsafe fn dw_slice_any(
    xe: *const f32,
    g: &Geo,
    oy: usize,
    w: &[f32],
    bias: Option<&[f32]>,
    yr: *mut f32,
    c0: usize,
) {
    let c = g.ic;
    let m = lanes(c - c0);
    let b0 = match bias {
        Some(b) => unsafe { _mm256_maskload_ps(b.as_ptr().add(c0), m) },
        None => _mm256_setzero_ps(),
    };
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
                let xv = unsafe { _mm256_maskload_ps(xe.add(at), m) };
                let wk =
                    unsafe { _mm256_maskload_ps(w.as_ptr().add((ky * g.kw + kx) * c + c0), m) };
                acc = _mm256_fmadd_ps(xv, wk, acc);
            }
        }
        unsafe { _mm256_maskstore_ps(yr.add(ox * c + c0), m, acc) };
    }
}

/// [`super::kernels::sign_bits`]: per pixel and 16-channel group of `z` ([pixels, c]), the lanes
/// where z > 0, lane i in bit i (the AVX-512 kernels' format).
pub(crate) fn sign_bits(z: &[f32], c: usize, bits: &mut Vec<u16>) {
    let pixels = z.len() / c;
    let nv = c.div_ceil(16);
    bits.clear();
    bits.resize(pixels * nv, 0);
    // SAFETY: z has pixels * c values and bits pixels * nv; the dispatch checked the CPU.
    unsafe { sign_bits_imp(z, c, nv, bits) }
}

#[target_feature(enable = "avx2,fma")]
unsafe fn sign_bits_imp(z: &[f32], c: usize, nv: usize, bits: &mut [u16]) {
    let zero = _mm256_setzero_ps();
    for (px, out) in z.chunks_exact(c).zip(bits.chunks_exact_mut(nv)) {
        for c0 in (0..c).step_by(8) {
            // Lanes past the end load as 0.0, which is not > 0: their bits stay clear.
            let zv = unsafe { _mm256_maskload_ps(px.as_ptr().add(c0), lanes(c - c0)) };
            let hit = _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_GT_OQ>(zv, zero)) as u16;
            out[c0 / 16] |= hit << (c0 % 16);
        }
    }
}

/// A max-pool's selection for the tangents, in the AVX-512 kernels' format: per output pixel,
/// 16-channel group and window position, the lanes where the input equals the window's max.
/// Returns false (and the masks are not to be used) if some window has tied maxima, which
/// share the tangent instead.
pub(crate) fn pool_masks(pool: &Pool, x: &[f32], y: &[f32], out: &mut Vec<u16>) -> bool {
    let (c, kk) = (pool.c, pool.kh * pool.kw);
    let nv = c.div_ceil(16);
    assert!(x.len() >= pool.ih * pool.iw * c && y.len() >= pool.oh * pool.ow * c);
    assert!(pool.oh * pool.kh <= pool.ih && pool.ow * pool.kw <= pool.iw);
    out.clear();
    out.resize(pool.oh * pool.ow * nv * kk, 0);
    // SAFETY: bounded by the asserts above; the dispatch checked the CPU.
    unsafe { pool_masks_imp(pool, x, y, out) }
}

#[target_feature(enable = "avx2,fma")]
unsafe fn pool_masks_imp(pool: &Pool, x: &[f32], y: &[f32], out: &mut [u16]) -> bool {
    let (c, kk) = (pool.c, pool.kh * pool.kw);
    let nv = c.div_ceil(16);
    let mut unique = true;
    for oy in 0..pool.oh {
        for ox in 0..pool.ow {
            let q = oy * pool.ow + ox;
            for c0 in (0..c).step_by(8) {
                let m = lanes(c - c0);
                let real = _mm256_movemask_ps(_mm256_castsi256_ps(m)) as u32;
                let ym = unsafe { _mm256_maskload_ps(y.as_ptr().add(q * c + c0), m) };
                let mut seen = 0u32;
                for ky in 0..pool.kh {
                    for kx in 0..pool.kw {
                        let at = ((oy * pool.kh + ky) * pool.iw + ox * pool.kw + kx) * c + c0;
                        let xv = unsafe { _mm256_maskload_ps(x.as_ptr().add(at), m) };
                        let eq = _mm256_cmp_ps::<_CMP_EQ_OQ>(xv, ym);
                        let hit = _mm256_movemask_ps(eq) as u32 & real;
                        unique &= hit & seen == 0;
                        seen |= hit;
                        out[(q * nv + c0 / 16) * kk + ky * pool.kw + kx] |=
                            (hit << (c0 % 16)) as u16;
                    }
                }
            }
        }
    }
    unique
}

/// Max-pool forward: y [b, out] from x [b, in].
pub(crate) fn pool_forward(pool: &Pool, x: &[f32], y: &mut [f32], b: usize) {
    let (c, kk) = (pool.c, pool.kh * pool.kw);
    let (in_len, row) = (pool.ih * pool.iw * c, pool.ow * c);
    assert!(x.len() >= b * in_len && y.len() >= b * pool.oh * row);
    assert!(pool.oh * pool.kh <= pool.ih && pool.ow * pool.kw <= pool.iw);
    let rows = b * pool.oh;
    let yp = SendPtr(y.as_mut_ptr());
    split(rows, 1, 1, rows * row * kk, |rs, _, gs| {
        if gs.is_empty() {
            return;
        }
        for r in rs {
            let (e, oy) = (r / pool.oh, r % pool.oh);
            // SAFETY: bounded by the asserts above; each task writes its own rows.
            unsafe { pool_row(pool, x.as_ptr().add(e * in_len), oy, yp.get().add(r * row)) }
        }
    });
}

#[target_feature(enable = "avx2,fma")]
unsafe fn pool_row(pool: &Pool, xe: *const f32, oy: usize, out: *mut f32) {
    let c = pool.c;
    for ox in 0..pool.ow {
        for c0 in (0..c).step_by(8) {
            let m = lanes(c - c0);
            let full = c - c0 >= 8;
            let mut acc = _mm256_set1_ps(f32::NEG_INFINITY);
            for ky in 0..pool.kh {
                let at = ((oy * pool.kh + ky) * pool.iw + ox * pool.kw) * c + c0;
                let mut src = xe.wrapping_add(at);
                for _ in 0..pool.kw {
                    let v = if full {
                        rd!(src)
                    } else {
                        unsafe { _mm256_maskload_ps(src, m) }
                    };
                    acc = _mm256_max_ps(acc, v);
                    src = src.wrapping_add(c);
                }
            }
            let o = out.wrapping_add(ox * c + c0);
            if full {
                wr!(o, acc);
            } else {
                unsafe { _mm256_maskstore_ps(o, m, acc) };
            }
        }
    }
}

/// Max-pool tangents [b, out] from tangents [b, in] and tie-free [`pool_masks`].
pub(crate) fn pool_tangent(pool: &Pool, masks: &[u16], tx: &[f32], ty: &mut [f32], b: usize) {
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

#[target_feature(enable = "avx2,fma")]
unsafe fn pool_tangent_row(pool: &Pool, masks: &[u16], te: *const f32, oy: usize, out: *mut f32) {
    let (c, kk) = (pool.c, pool.kh * pool.kw);
    let nv = c.div_ceil(16);
    for ox in 0..pool.ow {
        let q = oy * pool.ow + ox;
        for c0 in (0..c).step_by(8) {
            let mut acc = _mm256_setzero_ps();
            for ky in 0..pool.kh {
                for kx in 0..pool.kw {
                    let word = masks[(q * nv + c0 / 16) * kk + ky * pool.kw + kx];
                    let hit = bit_lanes(((word >> (c0 % 16)) & 0xff) as u32);
                    let at = ((oy * pool.kh + ky) * pool.iw + ox * pool.kw + kx) * c + c0;
                    // Hits lie inside the channels (pool_masks), so the load stays in bounds.
                    let tv = unsafe { _mm256_maskload_ps(te.add(at), _mm256_castps_si256(hit)) };
                    acc = _mm256_blendv_ps(acc, tv, hit);
                }
            }
            let o = out.wrapping_add(ox * c + c0);
            if c - c0 >= 8 {
                wr!(o, acc);
            } else {
                unsafe { _mm256_maskstore_ps(o, lanes(c - c0), acc) };
            }
        }
    }
}
