//! What the AVX2 and AVX-512 kernels share: the convolution geometry they see and the split of
//! an op's output over the pool's threads.

use rayon::prelude::*;

use super::plan::Conv;

/// Below this many multiply-adds an op runs on the calling thread.
pub(super) const PAR_FMAS: usize = 1 << 17;

/// The convolution geometry the kernels see. A pointwise convolution over b entries is one row
/// of b*h*w pixels.
#[derive(Clone, Copy)]
pub(super) struct Geo {
    pub(super) ih: usize,
    pub(super) iw: usize,
    pub(super) ic: usize,
    pub(super) oh: usize,
    pub(super) ow: usize,
    pub(super) oc: usize,
    pub(super) kh: usize,
    pub(super) kw: usize,
    pub(super) sh: usize,
    pub(super) sw: usize,
    pub(super) pt: usize,
    pub(super) pl: usize,
}

impl Geo {
    pub(super) fn of(cv: &Conv) -> Self {
        Geo {
            ih: cv.ih,
            iw: cv.iw,
            ic: cv.ic,
            oh: cv.oh,
            ow: cv.ow,
            oc: cv.oc,
            kh: cv.kh,
            kw: cv.kw,
            sh: cv.sh,
            sw: cv.sw,
            pt: cv.pt,
            pl: cv.pl,
        }
    }
}

#[derive(Clone, Copy)]
pub(super) struct SendPtr(pub(super) *mut f32);
// SAFETY: the tasks holding it write disjoint parts of the buffer it points into.
unsafe impl Send for SendPtr {}
unsafe impl Sync for SendPtr {}

impl SendPtr {
    /// (A method, so closures capture the wrapper, not the raw pointer inside.)
    pub(super) fn get(&self) -> *mut f32 {
        self.0
    }
}

/// Runs `f(rows, pixels, vector groups)` over the output, split over the threads in bands of
/// rows, else of pixels within the row, else of output-channel groups: over the spinning team
/// when the calling thread leads one ([`super::team`]), else over rayon's pool.
pub(super) fn split(
    rows: usize,
    ow: usize,
    groups: usize,
    fmas: usize,
    f: impl Fn(std::ops::Range<usize>, std::ops::Range<usize>, std::ops::Range<usize>) + Sync,
) {
    let team = super::team::members();
    let threads = if team > 1 {
        team
    } else {
        super::kernels::threads()
    };
    if threads <= 1 || fmas < PAR_FMAS {
        return f(0..rows, 0..ow, 0..groups);
    }
    // The team claims bands as members come free, so more of them even out a late member.
    let parts = match (team > 1, fmas >= 16 * PAR_FMAS) {
        (true, true) => 4 * threads,
        (true, false) | (false, true) => 2 * threads,
        (false, false) => threads,
    };
    let band = |n: usize, align: usize, i: usize| {
        let per = n.div_ceil(parts).div_ceil(align) * align;
        (i * per).min(n)..((i + 1) * per).min(n)
    };
    let part = |i: usize| {
        if rows >= parts {
            f(band(rows, 1, i), 0..ow, 0..groups)
        } else if ow >= 16 * parts {
            for r in 0..rows {
                f(r..r + 1, band(ow, 16, i), 0..groups)
            }
        } else {
            f(0..rows, 0..ow, band(groups, 1, i))
        }
    };
    if team > 1 {
        super::team::run(parts, &part);
    } else {
        (0..parts).into_par_iter().for_each(part);
    }
}
