//! The native engine's kernels on channels-last f32 data, each over a batch of `b` entries.
//! Matrix products go to the `gemm` crate (runtime-dispatched AVX2/AVX-512 micro-kernels);
//! the rest are simple loops along contiguous channels, compiled per instruction set
//! (`simd!`) so the compiler vectorises them, and split over rayon's threads when large.

use rayon::prelude::*;

use super::plan::{Act, Conv};

/// Below this many output values an op runs on the calling thread (rayon's fork/join costs
/// more than it saves on FaceMesh's small late layers).
const PAR_MIN: usize = 1 << 14;

thread_local! {
    /// Set while a thread runs its own share of a JVP's tangents: ops then stay on it.
    static SERIAL: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Threads an op may split over: the pool's, or 1 inside [`serial`].
pub(crate) fn threads() -> usize {
    if SERIAL.with(|s| s.get()) {
        1
    } else {
        rayon::current_num_threads()
    }
}

/// Runs `f` with every op on the calling thread.
pub(crate) fn serial<R>(f: impl FnOnce() -> R) -> R {
    struct Reset(bool);
    impl Drop for Reset {
        fn drop(&mut self) {
            SERIAL.with(|s| s.set(self.0));
        }
    }
    let _reset = Reset(SERIAL.with(|s| s.replace(true)));
    f()
}

/// Compiles `$body` three times (AVX-512, AVX2+FMA, baseline) and picks one at run time.
macro_rules! simd {
    ($(#[$m:meta])* $vis:vis fn $name:ident($($arg:ident : $ty:ty),* $(,)?) $body:block) => {
        $(#[$m])*
        #[allow(clippy::too_many_arguments)]
        $vis fn $name($($arg: $ty),*) {
            #[inline(always)]
            #[allow(clippy::too_many_arguments)]
            fn imp($($arg: $ty),*) $body
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f,avx2,fma")]
                #[allow(clippy::too_many_arguments)]
                unsafe fn v4($($arg: $ty),*) { imp($($arg),*) }
                #[target_feature(enable = "avx2,fma")]
                #[allow(clippy::too_many_arguments)]
                unsafe fn v3($($arg: $ty),*) { imp($($arg),*) }
                if std::is_x86_feature_detected!("avx512f") {
                    // SAFETY: the CPU has the features v4 was compiled for.
                    return unsafe { v4($($arg),*) };
                }
                if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
                    // SAFETY: as above, for v3.
                    return unsafe { v3($($arg),*) };
                }
            }
            imp($($arg),*)
        }
    };
}

/// Rows of `row` values of `y`, in parallel when there is enough work.
fn for_rows(y: &mut [f32], row: usize, f: impl Fn(usize, &mut [f32]) + Sync) {
    if y.len() >= PAR_MIN && threads() > 1 {
        let per_task = (PAR_MIN / row).max(1) * row;
        y.par_chunks_mut(per_task)
            .enumerate()
            .for_each(|(t, chunk)| {
                let first = t * per_task / row;
                for (i, r) in chunk.chunks_mut(row).enumerate() {
                    f(first + i, r);
                }
            });
    } else {
        for (i, r) in y.chunks_mut(row).enumerate() {
            f(i, r);
        }
    }
}

/// c[m x n] = a[m x k] · b[k x n], all row-major.
pub(crate) fn matmul(m: usize, k: usize, n: usize, a: &[f32], b: &[f32], c: &mut [f32]) {
    assert!(a.len() >= m * k && b.len() >= k * n && c.len() >= m * n);
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        c[..m * n].fill(0.0);
        return;
    }
    let threads = threads();
    let par = if threads > 1 && m * n * k >= 1 << 17 {
        gemm::Parallelism::Rayon(threads)
    } else {
        gemm::Parallelism::None
    };
    // SAFETY: the asserts above keep every access in bounds; dst does not alias lhs/rhs.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            c.as_mut_ptr(),
            1,
            n as isize,
            false,
            a.as_ptr(),
            1,
            k as isize,
            b.as_ptr(),
            1,
            n as isize,
            0.0,
            1.0,
            false,
            false,
            false,
            par,
        );
    }
}

simd! {
    /// One output row of a depthwise convolution (no bias).
    fn depthwise_row(x: &[f32], out: &mut [f32], oy: usize, cv: &Conv) {
        let c = cv.ic;
        out.fill(0.0);
        for ky in 0..cv.kh {
            let iy = (oy * cv.sh + ky) as isize - cv.pt as isize;
            if iy < 0 || iy >= cv.ih as isize {
                continue;
            }
            let xrow = &x[iy as usize * cv.iw * c..(iy as usize + 1) * cv.iw * c];
            for kx in 0..cv.kw {
                let wk = &cv.w[(ky * cv.kw + kx) * c..(ky * cv.kw + kx + 1) * c];
                for (ox, o) in out.chunks_exact_mut(c).enumerate() {
                    let ix = (ox * cv.sw + kx) as isize - cv.pl as isize;
                    if ix < 0 || ix >= cv.iw as isize {
                        continue;
                    }
                    let xv = &xrow[ix as usize * c..(ix as usize + 1) * c];
                    for ((o, &xi), &wi) in o.iter_mut().zip(xv).zip(wk) {
                        *o += xi * wi;
                    }
                }
            }
        }
    }
}

/// y[b, oh, ow, c] = depthwise(x) without bias.
pub(crate) fn depthwise(x: &[f32], y: &mut [f32], b: usize, cv: &Conv) {
    let (in_len, row) = (cv.ih * cv.iw * cv.ic, cv.ow * cv.oc);
    for_rows(&mut y[..b * cv.oh * row], row, |r, out| {
        let (e, oy) = (r / cv.oh, r % cv.oh);
        depthwise_row(&x[e * in_len..(e + 1) * in_len], out, oy, cv);
    });
}

simd! {
    /// The patch matrix of one output row: per output pixel, (ky, kx, ci) in order.
    fn im2col_row(x: &[f32], out: &mut [f32], oy: usize, cv: &Conv) {
        let c = cv.ic;
        let k = cv.kh * cv.kw * c;
        for (ox, patch) in out.chunks_exact_mut(k).enumerate() {
            for ky in 0..cv.kh {
                let iy = (oy * cv.sh + ky) as isize - cv.pt as isize;
                for kx in 0..cv.kw {
                    let ix = (ox * cv.sw + kx) as isize - cv.pl as isize;
                    let dst = &mut patch[(ky * cv.kw + kx) * c..(ky * cv.kw + kx + 1) * c];
                    if iy < 0 || iy >= cv.ih as isize || ix < 0 || ix >= cv.iw as isize {
                        dst.fill(0.0);
                    } else {
                        let at = (iy as usize * cv.iw + ix as usize) * c;
                        dst.copy_from_slice(&x[at..at + c]);
                    }
                }
            }
        }
    }
}

pub(crate) fn im2col(x: &[f32], col: &mut [f32], b: usize, cv: &Conv) {
    let in_len = cv.ih * cv.iw * cv.ic;
    let row = cv.ow * cv.kh * cv.kw * cv.ic;
    for_rows(&mut col[..b * cv.oh * row], row, |r, out| {
        let (e, oy) = (r / cv.oh, r % cv.oh);
        im2col_row(&x[e * in_len..(e + 1) * in_len], out, oy, cv);
    });
}

/// What happens to the accumulated convolution before it is stored, per output value at pixel
/// `q` (counted over the whole batch) and channel `o`: `v += bias[o]; v += res[q, o];` then the
/// activation's gain, chosen by the sign of `v` itself or, for tangents, of the primal
/// pre-activation `gate[q % per_entry, o]`.
#[derive(Clone, Copy)]
pub(crate) struct Epilogue<'a> {
    pub bias: Option<&'a [f32]>,
    pub res: Option<&'a [f32]>,
    pub act: Option<&'a Act>,
    pub gate: Option<&'a [f32]>,
    /// The gate as sign bits per pixel and 16-channel vector (AVX-512 kernels only; see
    /// `avx512::sign_bits`), used instead of `gate` when given.
    pub bits: Option<&'a [u16]>,
    /// Output pixels per batch entry (the gate's pixel count).
    pub per_entry: usize,
}

impl Epilogue<'_> {
    /// Applies the epilogue to a raw convolution output `y` of `c` channels.
    fn apply(&self, y: &mut [f32], c: usize) {
        match self.gate {
            None => primal_epilogue(y, c, self.bias, self.res, self.act),
            Some(z) => {
                debug_assert!(self.bias.is_none(), "tangents carry no bias");
                let n = self.per_entry * c;
                tangent_epilogue(y, n, c, self.res, Some(&z[..n]), self.act)
            }
        }
    }
}

/// Whether the AVX-512 kernels run: asked for (`fast`) and the CPU has them.
pub(crate) fn fast_kernels(fast: bool) -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        fast && super::avx512::available()
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = fast;
        false
    }
}

/// `y = epilogue(conv(x))` for `b` batch entries; `col` is scratch for patches; `fast` picks
/// the AVX-512 kernels (when the CPU has them).
pub(crate) fn conv(
    x: &[f32],
    y: &mut [f32],
    b: usize,
    cv: &Conv,
    col: &mut Vec<f32>,
    epi: &Epilogue,
    fast: bool,
) {
    let m = b * cv.oh * cv.ow;
    #[cfg(target_arch = "x86_64")]
    if fast_kernels(fast) && cv.ic <= super::avx512::MAX_IC {
        use super::avx512;
        match cv.kind {
            super::plan::ConvKind::Depthwise => {
                avx512::depthwise(x, y, b, cv, epi.bias);
                if epi.res.is_some() || epi.act.is_some() {
                    let rest = Epilogue { bias: None, ..*epi };
                    rest.apply(&mut y[..m * cv.oc], cv.oc);
                }
            }
            _ => avx512::conv(x, y, b, cv, epi),
        }
        return;
    }
    assert!(
        epi.bits.is_none(),
        "sign-bit gates need the AVX-512 kernels"
    );
    match cv.kind {
        super::plan::ConvKind::Pointwise => matmul(m, cv.ic, cv.oc, x, &cv.w, y),
        super::plan::ConvKind::Depthwise => depthwise(x, y, b, cv),
        super::plan::ConvKind::Im2col => {
            let k = cv.kh * cv.kw * cv.ic;
            // A kernel covering the whole unpadded input at its stride is already its patch.
            if cv.oh == 1
                && cv.ow == 1
                && cv.pt == 0
                && cv.pl == 0
                && cv.kh == cv.ih
                && cv.kw == cv.iw
            {
                matmul(m, k, cv.oc, x, &cv.w, y);
            } else {
                if col.len() < m * k {
                    col.resize(m * k, 0.0);
                }
                im2col(x, col, b, cv);
                matmul(m, k, cv.oc, col, &cv.w, y);
            }
        }
    }
    epi.apply(&mut y[..m * cv.oc], cv.oc);
}

simd! {
    fn primal_rows(y: &mut [f32], c: usize, bias: Option<&[f32]>, res: Option<&[f32]>, act: Option<&Act>) {
        for (i, px) in y.chunks_exact_mut(c).enumerate() {
            if let Some(b) = bias {
                for (v, &bb) in px.iter_mut().zip(b) {
                    *v += bb;
                }
            }
            if let Some(r) = res {
                for (v, &rr) in px.iter_mut().zip(&r[i * c..(i + 1) * c]) {
                    *v += rr;
                }
            }
            if let Some(a) = act {
                for ((v, &p), &n) in px.iter_mut().zip(&a.pos).zip(&a.neg) {
                    *v *= if *v > 0.0 { p } else { n };
                }
            }
        }
    }
}

/// y = act(y + bias + res), per pixel of `c` channels.
pub(crate) fn primal_epilogue(
    y: &mut [f32],
    c: usize,
    bias: Option<&[f32]>,
    res: Option<&[f32]>,
    act: Option<&Act>,
) {
    if bias.is_none() && res.is_none() && act.is_none() {
        return;
    }
    let chunk = (PAR_MIN / c).max(1) * c;
    if y.len() >= PAR_MIN && threads() > 1 {
        y.par_chunks_mut(chunk).enumerate().for_each(|(t, part)| {
            let r = res.map(|r| &r[t * chunk..t * chunk + part.len()]);
            primal_rows(part, c, bias, r, act);
        });
    } else {
        primal_rows(y, c, bias, res, act);
    }
}

simd! {
    fn tangent_rows(t: &mut [f32], c: usize, res: Option<&[f32]>, z: Option<&[f32]>, act: Option<&Act>) {
        if let Some(r) = res {
            for (v, &rr) in t.iter_mut().zip(r) {
                *v += rr;
            }
        }
        if let (Some(z), Some(a)) = (z, act) {
            for (px, zp) in t.chunks_exact_mut(c).zip(z.chunks_exact(c)) {
                for (((v, &zz), &p), &n) in px.iter_mut().zip(zp).zip(&a.pos).zip(&a.neg) {
                    *v *= if zz > 0.0 { p } else { n };
                }
            }
        }
    }
}

/// Tangents of `y = act(conv + res)` for `b` entries of `n` values: t = (t + t_res) · act'(z),
/// with z the primal pre-activation (batch 1, broadcast over the entries).
pub(crate) fn tangent_epilogue(
    t: &mut [f32],
    n: usize,
    c: usize,
    res: Option<&[f32]>,
    z: Option<&[f32]>,
    act: Option<&Act>,
) {
    if res.is_none() && act.is_none() {
        return;
    }
    let run = |e: usize, part: &mut [f32], off: usize| {
        let r = res.map(|r| &r[e * n + off..e * n + off + part.len()]);
        tangent_rows(part, c, r, z.map(|z| &z[off..off + part.len()]), act);
    };
    let chunk = (PAR_MIN / c).max(1) * c;
    if t.len() >= PAR_MIN && threads() > 1 {
        t.par_chunks_mut(n).enumerate().for_each(|(e, entry)| {
            entry
                .par_chunks_mut(chunk)
                .enumerate()
                .for_each(|(k, part)| run(e, part, k * chunk));
        });
    } else {
        for (e, entry) in t.chunks_mut(n).enumerate() {
            run(e, entry, 0);
        }
    }
}

/// Max over each window and, for the tangents, the mean tangent over the window's maxima
/// (ties share, as in the linearised graph's rule).
pub(crate) struct Pool {
    pub ih: usize,
    pub iw: usize,
    pub c: usize,
    pub oh: usize,
    pub ow: usize,
    pub kh: usize,
    pub kw: usize,
}

impl Pool {
    fn in_len(&self) -> usize {
        self.ih * self.iw * self.c
    }
    fn out_len(&self) -> usize {
        self.oh * self.ow * self.c
    }

    pub fn forward(&self, x: &[f32], y: &mut [f32], b: usize) {
        let row = self.ow * self.c;
        for_rows(&mut y[..b * self.out_len()], row, |r, out| {
            let (e, oy) = (r / self.oh, r % self.oh);
            let xe = &x[e * self.in_len()..(e + 1) * self.in_len()];
            pool_row(self, xe, out, oy);
        });
    }

    /// Per output value and window position, [oh, ow, kh*kw, c]: the share of the input
    /// tangent there that the output takes, 1/ties at the window's maxima and 0 elsewhere,
    /// from the primal input `x` and max `y` (batch 1).
    pub fn shares(&self, x: &[f32], y: &[f32], s: &mut Vec<f32>) {
        let (c, kk) = (self.c, self.kh * self.kw);
        let len = self.out_len() * kk;
        if s.len() < len {
            s.resize(len, 0.0);
        }
        for_rows(&mut s[..len], self.ow * kk * c, |oy, out| {
            let mut count = vec![0u32; c];
            for (ox, o) in out.chunks_exact_mut(kk * c).enumerate() {
                let ym = &y[(oy * self.ow + ox) * c..(oy * self.ow + ox + 1) * c];
                count.fill(0);
                for ky in 0..self.kh {
                    for kx in 0..self.kw {
                        let at = ((oy * self.kh + ky) * self.iw + ox * self.kw + kx) * c;
                        let sk = &mut o[(ky * self.kw + kx) * c..(ky * self.kw + kx + 1) * c];
                        for (ch, v) in sk.iter_mut().enumerate() {
                            let hit = x[at + ch] == ym[ch];
                            *v = if hit { 1.0 } else { 0.0 };
                            count[ch] += hit as u32;
                        }
                    }
                }
                for sk in o.chunks_exact_mut(c) {
                    for (v, &n) in sk.iter_mut().zip(&count) {
                        if n > 1 {
                            *v /= n as f32;
                        }
                    }
                }
            }
        });
    }

    /// Tangents [b, out] from tangents [b, in] and the [`Pool::shares`] of the primal.
    pub fn tangent(&self, shares: &[f32], tx: &[f32], ty: &mut [f32], b: usize) {
        let row = self.ow * self.c;
        for_rows(&mut ty[..b * self.out_len()], row, |r, out| {
            let (e, oy) = (r / self.oh, r % self.oh);
            let te = &tx[e * self.in_len()..(e + 1) * self.in_len()];
            pool_tangent_row(self, shares, te, out, oy);
        });
    }
}

simd! {
    fn pool_row(pool: &Pool, xe: &[f32], out: &mut [f32], oy: usize) {
        let c = pool.c;
        out.fill(f32::NEG_INFINITY);
        for ky in 0..pool.kh {
            let iy = oy * pool.kh + ky;
            for (ox, o) in out.chunks_exact_mut(c).enumerate() {
                for kx in 0..pool.kw {
                    let at = (iy * pool.iw + ox * pool.kw + kx) * c;
                    for (o, &v) in o.iter_mut().zip(&xe[at..at + c]) {
                        *o = o.max(v);
                    }
                }
            }
        }
    }
}

simd! {
    fn pool_tangent_row(pool: &Pool, shares: &[f32], te: &[f32], out: &mut [f32], oy: usize) {
        let (c, kk) = (pool.c, pool.kh * pool.kw);
        for (ox, o) in out.chunks_exact_mut(c).enumerate() {
            o.fill(0.0);
            let sh = &shares[(oy * pool.ow + ox) * kk * c..(oy * pool.ow + ox + 1) * kk * c];
            for ky in 0..pool.kh {
                for kx in 0..pool.kw {
                    let at = ((oy * pool.kh + ky) * pool.iw + ox * pool.kw + kx) * c;
                    let sk = &sh[(ky * pool.kw + kx) * c..(ky * pool.kw + kx + 1) * c];
                    for ((o, &s), &t) in o.iter_mut().zip(sk).zip(&te[at..at + c]) {
                        *o += s * t;
                    }
                }
            }
        }
    }
}

/// Zero padding of channels-last entries: [ih, iw, ic] -> [oh, ow, oc], `before` = (h, w, c).
#[allow(clippy::too_many_arguments)]
pub(crate) fn pad(
    x: &[f32],
    y: &mut [f32],
    b: usize,
    (ih, iw, ic): (usize, usize, usize),
    (oh, ow, oc): (usize, usize, usize),
    before: [usize; 3],
) {
    let row = ow * oc;
    for_rows(&mut y[..b * oh * row], row, |r, out| {
        let (e, oy) = (r / oh, r % oh);
        out.fill(0.0);
        if oy < before[0] || oy - before[0] >= ih {
            return;
        }
        let iy = oy - before[0];
        let xrow = &x[(e * ih + iy) * iw * ic..(e * ih + iy + 1) * iw * ic];
        for ix in 0..iw {
            let at = ((ix + before[1]) * oc) + before[2];
            out[at..at + ic].copy_from_slice(&xrow[ix * ic..(ix + 1) * ic]);
        }
    });
}

/// Channels-last [b, h, w, c] to row-major [b, c, h, w].
pub(crate) fn to_row_major(x: &[f32], y: &mut [f32], b: usize, h: usize, w: usize, c: usize) {
    let n = h * w * c;
    for e in 0..b {
        let (xe, ye) = (&x[e * n..(e + 1) * n], &mut y[e * n..(e + 1) * n]);
        for p in 0..h * w {
            for ch in 0..c {
                ye[ch * h * w + p] = xe[p * c + ch];
            }
        }
    }
}

/// Row-major [b, c, h, w] to channels-last [b, h, w, c].
pub(crate) fn to_channels_last(x: &[f32], y: &mut [f32], b: usize, h: usize, w: usize, c: usize) {
    let n = h * w * c;
    for e in 0..b {
        let (xe, ye) = (&x[e * n..(e + 1) * n], &mut y[e * n..(e + 1) * n]);
        for p in 0..h * w {
            for ch in 0..c {
                ye[p * c + ch] = xe[ch * h * w + p];
            }
        }
    }
}

/// Row-major concat of `xs` = (data, chunk) along one axis: per entry, `outer` blocks.
pub(crate) fn concat(xs: &[(&[f32], usize)], y: &mut [f32], b: usize, outer: usize) {
    let mut at = 0;
    for e in 0..b {
        for o in 0..outer {
            for &(x, chunk) in xs {
                let from = (e * outer + o) * chunk;
                y[at..at + chunk].copy_from_slice(&x[from..from + chunk]);
                at += chunk;
            }
        }
    }
}
