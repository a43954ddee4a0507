//! The native engine's kernels on channels-last f32 data, each over a batch of `b` entries.
//! Matrix products go to the `gemm` crate (runtime-dispatched AVX2/AVX-512 micro-kernels);
//! the rest are simple loops along contiguous channels, compiled per instruction set
//! (`simd!`) so the compiler vectorises them, and split over rayon's threads when large.

use rayon::prelude::*;

use super::Kernels;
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

/// Where the activation's gain for a value comes from.
#[derive(Clone, Copy)]
pub(crate) enum Gate<'a> {
    /// The primal: the sign of the value itself.
    Own,
    /// Tangents: the sign of the primal pre-activation, [per_entry, c] floats.
    Floats(&'a [f32]),
    /// Tangents: those signs as bits, one `u16` per pixel and 16 channels ([`sign_bits`]).
    Bits(&'a [u16]),
}

/// What happens to the accumulated convolution before it is stored, per output value at pixel
/// `q` (counted over the whole batch) and channel `o`: `v += bias[o]; v += res[q, o];` then the
/// activation's gain, chosen as `gate` says (for tangents, by the primal pre-activation at
/// pixel `q % per_entry`).
#[derive(Clone, Copy)]
pub(crate) struct Epilogue<'a> {
    pub bias: Option<&'a [f32]>,
    pub res: Option<&'a [f32]>,
    pub act: Option<&'a Act>,
    pub gate: Gate<'a>,
    /// Output pixels per batch entry (the gate's pixel count).
    pub per_entry: usize,
}

impl Epilogue<'_> {
    /// Applies the epilogue to a raw convolution output `y` of `c` channels. Every gate goes to
    /// its own pass: a tangent must never be gated by its own sign, which is the primal's rule.
    pub(crate) fn apply(&self, y: &mut [f32], c: usize) {
        match self.gate {
            Gate::Own => primal_epilogue(y, c, self.bias, self.res, self.act),
            Gate::Floats(_) | Gate::Bits(_) => {
                assert!(self.bias.is_none(), "tangents carry no bias");
                tangent_epilogue(y, self.per_entry * c, c, self.res, self.gate, self.act)
            }
        }
    }
}

/// Per pixel and 16-channel group of `z` ([pixels, c]), the lanes where z > 0, lane i in bit i:
/// the gate the tangents' activation gains are chosen by (32x less memory than z itself).
pub(crate) fn sign_bits(kernels: Kernels, z: &[f32], c: usize, bits: &mut Vec<u16>) {
    match kernels {
        #[cfg(target_arch = "x86_64")]
        Kernels::Avx512 => super::avx512::sign_bits(z, c, bits),
        #[cfg(target_arch = "x86_64")]
        Kernels::Avx2 => super::avx2::sign_bits(z, c, bits),
        _ => {
            let nv = c.div_ceil(16);
            bits.clear();
            bits.resize(z.len() / c * nv, 0);
            for (px, out) in z.chunks_exact(c).zip(bits.chunks_exact_mut(nv)) {
                for (ch, &v) in px.iter().enumerate() {
                    out[ch / 16] |= ((v > 0.0) as u16) << (ch % 16);
                }
            }
        }
    }
}

/// `y = epilogue(conv(x))` for `b` batch entries; `col` is scratch for patches.
#[allow(clippy::too_many_arguments)]
pub(crate) fn conv(
    x: &[f32],
    y: &mut [f32],
    b: usize,
    cv: &Conv,
    col: &mut Vec<f32>,
    epi: &Epilogue,
    kernels: Kernels,
) {
    let m = b * cv.oh * cv.ow;
    #[cfg(target_arch = "x86_64")]
    if kernels != Kernels::Portable {
        use super::plan::ConvKind;
        use super::{avx2, avx512};
        match (kernels, cv.kind) {
            (Kernels::Avx512 | Kernels::Avx2, ConvKind::Depthwise) => {
                // Both sets add only the bias in registers (FaceMesh's depthwise convolutions
                // have nothing else); residual and activation, with the tangents' gate, go
                // through the one shared pass.
                if kernels == Kernels::Avx512 {
                    avx512::depthwise(x, y, b, cv, epi.bias);
                } else {
                    avx2::depthwise(x, y, b, cv, epi.bias);
                }
                Epilogue { bias: None, ..*epi }.apply(&mut y[..m * cv.oc], cv.oc);
                return;
            }
            (Kernels::Avx512, _) if cv.ic <= avx512::MAX_IC => {
                return avx512::conv(x, y, b, cv, epi);
            }
            (Kernels::Avx2, _) if cv.ic <= avx2::MAX_IC => return avx2::conv(x, y, b, cv, epi),
            _ => {}
        }
    }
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

simd! {
    fn tangent_rows_bits(t: &mut [f32], c: usize, res: Option<&[f32]>, bits: &[u16], act: Option<&Act>) {
        if let Some(r) = res {
            for (v, &rr) in t.iter_mut().zip(r) {
                *v += rr;
            }
        }
        if let Some(a) = act {
            let nv = c.div_ceil(16);
            for (px, bp) in t.chunks_exact_mut(c).zip(bits.chunks_exact(nv)) {
                for (ch, ((v, &p), &n)) in px.iter_mut().zip(&a.pos).zip(&a.neg).enumerate() {
                    *v *= if (bp[ch / 16] >> (ch % 16)) & 1 != 0 { p } else { n };
                }
            }
        }
    }
}

/// Tangents of `y = act(conv + res)` for `b` entries of `n` values: t = (t + t_res) · act'(z),
/// with z the primal pre-activation (batch 1, broadcast over the entries) given by `gate` as
/// floats or sign bits.
pub(crate) fn tangent_epilogue(
    t: &mut [f32],
    n: usize,
    c: usize,
    res: Option<&[f32]>,
    gate: Gate,
    act: Option<&Act>,
) {
    if res.is_none() && act.is_none() {
        return;
    }
    assert!(
        act.is_none() || !matches!(gate, Gate::Own),
        "a tangent's activation gain comes from the primal, not from the tangent"
    );
    let nv = c.div_ceil(16);
    let run = |e: usize, part: &mut [f32], off: usize| {
        let r = res.map(|r| &r[e * n + off..e * n + off + part.len()]);
        match gate {
            Gate::Bits(bits) => {
                let (p0, p1) = (off / c, (off + part.len()) / c);
                tangent_rows_bits(part, c, r, &bits[p0 * nv..p1 * nv], act)
            }
            Gate::Floats(z) => tangent_rows(part, c, r, Some(&z[off..off + part.len()]), act),
            Gate::Own => tangent_rows(part, c, r, None, None),
        }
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

/// A max-pool's selection for the tangents where the kernel set has it: per output pixel,
/// 16-channel group and window position, the lanes where the input equals the window's max.
/// False (no masks; use [`Pool::shares`]) on the portable kernels, or where a window has tied
/// maxima, which share the tangent instead.
pub(crate) fn pool_masks(
    kernels: Kernels,
    pool: &Pool,
    x: &[f32],
    y: &[f32],
    out: &mut Vec<u16>,
) -> bool {
    match kernels {
        #[cfg(target_arch = "x86_64")]
        Kernels::Avx512 => super::avx512::pool_masks(pool, x, y, out),
        #[cfg(target_arch = "x86_64")]
        Kernels::Avx2 => super::avx2::pool_masks(pool, x, y, out),
        _ => {
            let _ = (pool, x, y, out);
            false
        }
    }
}

/// Max-pool forward on the kernel set (the AVX-512 set uses the portable loop, which the
/// compiler vectorises for it).
pub(crate) fn pool_forward(kernels: Kernels, pool: &Pool, x: &[f32], y: &mut [f32], b: usize) {
    match kernels {
        #[cfg(target_arch = "x86_64")]
        Kernels::Avx2 => super::avx2::pool_forward(pool, x, y, b),
        _ => pool.forward(x, y, b),
    }
}

/// Max-pool tangents [b, out] from tangents [b, in] and tie-free [`pool_masks`].
pub(crate) fn pool_tangent(
    kernels: Kernels,
    pool: &Pool,
    masks: &[u16],
    tx: &[f32],
    ty: &mut [f32],
    b: usize,
) {
    match kernels {
        #[cfg(target_arch = "x86_64")]
        Kernels::Avx512 => super::avx512::pool_tangent(pool, masks, tx, ty, b),
        #[cfg(target_arch = "x86_64")]
        Kernels::Avx2 => super::avx2::pool_tangent(pool, masks, tx, ty, b),
        _ => {
            let _ = (pool, masks, tx, ty, b);
            unreachable!("pool masks come only from the AVX2 and AVX-512 kernels")
        }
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
