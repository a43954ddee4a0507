//! Runs a [`Plan`]: the forward pass, and the forward-mode JVP, which carries the P tangents
//! as a batch through the same ops right after each op's primal (linear ops on the batch,
//! activations by the primal pre-activation's sign, max-pools by the primal's argmax).

use super::Kernels;
use super::kernels::{self, Gate as EpiGate, Pool};
use super::plan::{Op, Plan};

/// A JVP output's tangents, written by the lanes at disjoint entries.
struct OutPtr(*mut f32);
// SAFETY: each lane writes only the entries it took (see `jvp_timed`).
unsafe impl Send for OutPtr {}
unsafe impl Sync for OutPtr {}

impl OutPtr {
    fn get(&self) -> *mut f32 {
        self.0
    }
}

/// One thread's tangent buffers (per plan slot) and patch scratch.
#[derive(Default)]
struct Lane {
    tan: Vec<Vec<f32>>,
    col: Vec<f32>,
}

/// What an op's tangents need from the primal, kept from the JVP's primal pass.
#[derive(Clone, Default)]
struct Gate {
    kind: GateKind,
    f: Vec<f32>,
    bits: Vec<u16>,
}

#[derive(Clone, Copy, Default, PartialEq)]
enum GateKind {
    #[default]
    None,
    /// `f`: the pre-activation, whose signs pick the activation's gains.
    Sign,
    /// `bits`: those signs as bits per 16-channel group (AVX2 and AVX-512 kernels).
    Bits,
    /// `f`: a max-pool's shares ([`kernels::Pool::shares`]).
    Shares,
    /// `bits`: a tie-free max-pool's selection masks (AVX2 and AVX-512 kernels).
    Masks,
}

/// Buffers reused across calls: one per plan slot for the primal and for the tangents, and
/// the patch matrix scratch.
pub(crate) struct Workspace {
    prim: Vec<Vec<f32>>,
    col: Vec<f32>,
    /// Tangent buffers, one set per thread of the JVP's tangent pass.
    lanes: Vec<Lane>,
    /// Per op, what the JVP's tangents need from the primal.
    gates: Vec<Gate>,
    /// The kernel set (one the CPU has).
    kernels: Kernels,
}

impl Workspace {
    pub fn new(slots: usize, kernels: Kernels) -> Self {
        Workspace {
            prim: vec![Vec::new(); slots],
            col: Vec::new(),
            lanes: Vec::new(),
            gates: Vec::new(),
            kernels,
        }
    }
}

fn out_len(op: &Op) -> usize {
    match op {
        Op::Conv(c) => c.oh * c.ow * c.oc,
        Op::Add { n, .. } | Op::Act { n, .. } => *n,
        Op::MaxPool { oh, ow, c, .. } => oh * ow * c,
        Op::Pad { oh, ow, oc, .. } => oh * ow * oc,
        Op::Concat { xs, outer, .. } => outer * xs.iter().map(|&(_, k)| k).sum::<usize>(),
        Op::ToChannelsLast { h, w, c, .. } | Op::ToRowMajor { h, w, c, .. } => h * w * c,
    }
}

/// Channels of the innermost axis of an op's output.
fn channels(op: &Op) -> usize {
    match op {
        Op::Conv(c) => c.oc,
        Op::Add { act, n, .. } => act.as_ref().map_or(*n, |a| a.pos.len()),
        Op::Act { act, .. } => act.pos.len(),
        _ => 1,
    }
}

fn take(v: &mut [Vec<f32>], slot: usize, len: usize) -> Vec<f32> {
    let mut b = std::mem::take(&mut v[slot]);
    if b.len() < len {
        b.resize(len, 0.0);
    }
    b
}

/// One op other than a convolution or max-pool on `b` batch entries of one buffer set.
fn run_linear_part(op: &Op, bufs: &[Vec<f32>], y: &mut [f32], b: usize) {
    match op {
        Op::Conv(_) => unreachable!("convolutions run with their epilogue"),
        Op::Add { a, n, .. } => y.copy_from_slice(&bufs[*a][..b * n]),
        Op::Act { x, n, .. } => y.copy_from_slice(&bufs[*x][..b * n]),
        Op::MaxPool { .. } => unreachable!("max-pools are not linear"),
        Op::Pad {
            x,
            ih,
            iw,
            ic,
            oh,
            ow,
            oc,
            before,
            ..
        } => kernels::pad(&bufs[*x], y, b, (*ih, *iw, *ic), (*oh, *ow, *oc), *before),
        Op::Concat { xs, outer, .. } => {
            let parts: Vec<(&[f32], usize)> =
                xs.iter().map(|&(s, k)| (bufs[s].as_slice(), k)).collect();
            kernels::concat(&parts, y, b, *outer);
        }
        Op::ToRowMajor { x, h, w, c, .. } => kernels::to_row_major(&bufs[*x], y, b, *h, *w, *c),
        Op::ToChannelsLast { x, h, w, c, .. } => {
            kernels::to_channels_last(&bufs[*x], y, b, *h, *w, *c)
        }
    }
}

fn pool_of(op: &Op) -> Option<(usize, Pool)> {
    match op {
        Op::MaxPool {
            x,
            ih,
            iw,
            c,
            oh,
            ow,
            kh,
            kw,
            ..
        } => Some((
            *x,
            Pool {
                ih: *ih,
                iw: *iw,
                c: *c,
                oh: *oh,
                ow: *ow,
                kh: *kh,
                kw: *kw,
            },
        )),
        _ => None,
    }
}

/// The primal of one op, stopping before its activation when `pre_activation`.
fn primal(op: &Op, ws: &mut Workspace, pre_activation: bool) {
    let len = out_len(op);
    let mut y = take(&mut ws.prim, op.output(), len);
    let ys = &mut y[..len];
    if let Some((x, pool)) = pool_of(op) {
        kernels::pool_forward(ws.kernels, &pool, &ws.prim[x], ys, 1);
    } else if let Op::Conv(cv) = op {
        let epi = kernels::Epilogue {
            bias: Some(&cv.bias),
            res: cv.res.map(|r| &ws.prim[r][..len]),
            act: if pre_activation {
                None
            } else {
                cv.act.as_ref()
            },
            gate: EpiGate::Own,
            per_entry: cv.oh * cv.ow,
        };
        kernels::conv(&ws.prim[cv.x], ys, 1, cv, &mut ws.col, &epi, ws.kernels);
    } else {
        run_linear_part(op, &ws.prim, ys, 1);
        let c = channels(op);
        match op {
            Op::Add { b, act, .. } => kernels::primal_epilogue(
                ys,
                c,
                None,
                Some(&ws.prim[*b][..len]),
                if pre_activation { None } else { act.as_ref() },
            ),
            Op::Act { act, .. } if !pre_activation => {
                kernels::primal_epilogue(ys, c, None, None, Some(act))
            }
            _ => {}
        }
    }
    ws.prim[op.output()] = y;
}

fn activation(op: &Op) -> Option<&super::plan::Act> {
    match op {
        Op::Conv(cv) => cv.act.as_ref(),
        Op::Add { act, .. } => act.as_ref(),
        Op::Act { act, .. } => Some(act),
        _ => None,
    }
}

/// Runs the forward pass on a batch-1 input; returns the outputs' data.
pub(crate) fn forward(plan: &Plan, ws: &mut Workspace, x: &[f32]) -> Vec<Vec<f32>> {
    forward_timed(plan, ws, x, |_, _| {})
}

/// [`forward`], calling `done(op index, seconds)` after each op (for profiles).
pub(crate) fn forward_timed(
    plan: &Plan,
    ws: &mut Workspace,
    x: &[f32],
    mut done: impl FnMut(usize, f64),
) -> Vec<Vec<f32>> {
    let n = x.len();
    let mut input = take(&mut ws.prim, plan.input_slot, n);
    input[..n].copy_from_slice(x);
    ws.prim[plan.input_slot] = input;
    with_team(ws.kernels, || {
        for (i, op) in plan.ops.iter().enumerate() {
            let start = std::time::Instant::now();
            primal(op, ws, false);
            done(i, start.elapsed().as_secs_f64());
        }
    });
    plan.outputs
        .iter()
        .map(|o| ws.prim[o.slot][..o.shape.iter().product::<usize>()].to_vec())
        .collect()
}

/// Runs one primal pass: the hand-written kernels split their ops over the spinning team
/// (everything else then stays on this thread); the portable ones keep rayon's pool.
fn with_team<R>(kernels: Kernels, f: impl FnOnce() -> R) -> R {
    if kernels == Kernels::Portable {
        f()
    } else {
        super::team::lead(|| kernels::serial(f))
    }
}

/// The forward pass and the P tangents' directional derivatives.
pub(crate) fn jvp(
    plan: &Plan,
    ws: &mut Workspace,
    x: &[f32],
    t: &[f32],
    p: usize,
) -> (Vec<Vec<f32>>, Vec<Vec<f32>>) {
    jvp_timed(plan, ws, x, t, p, |_, _| {})
}

/// Tangent entries pushed through the whole network together. Small groups keep the early
/// 96x96 layers' tangents in the cores' caches; the batch still amortises the late layers'
/// per-op costs (docs/benchmarks.md, "Networks").
fn tangent_group(p: usize) -> usize {
    std::env::var("FACESOLVE_NATIVE_GROUP")
        .ok()
        .and_then(|s| s.parse().ok())
        .filter(|&g| g >= 1)
        .unwrap_or(1)
        .min(p)
}

/// [`jvp`], calling `done(op index, seconds)` once per op (primal and all tangents).
///
/// Two passes: the primal, keeping per op what the tangents need from it (the pre-activation,
/// whose signs pick the activation's gains, and the max-pools' shares), then the tangents in
/// groups of [`tangent_group`] entries through all ops.
pub(crate) fn jvp_timed(
    plan: &Plan,
    ws: &mut Workspace,
    x: &[f32],
    t: &[f32],
    p: usize,
    mut done: impl FnMut(usize, f64),
) -> (Vec<Vec<f32>>, Vec<Vec<f32>>) {
    let n = x.len();
    let mut seconds = vec![0.0f64; plan.ops.len()];
    let mut input = take(&mut ws.prim, plan.input_slot, n);
    input[..n].copy_from_slice(x);
    ws.prim[plan.input_slot] = input;
    if ws.gates.len() < plan.ops.len() {
        ws.gates.resize(plan.ops.len(), Gate::default());
    }
    with_team(ws.kernels, || {
        for (i, op) in plan.ops.iter().enumerate() {
            let start = std::time::Instant::now();
            let act = activation(op);
            // Primal up to the activation: z, whose signs give the tangents' gains.
            primal(op, ws, act.is_some());
            let len = out_len(op);
            let gate = &mut ws.gates[i];
            gate.kind = GateKind::None;
            if let Some((x, pool)) = pool_of(op) {
                if kernels::pool_masks(
                    ws.kernels,
                    &pool,
                    &ws.prim[x],
                    &ws.prim[op.output()],
                    &mut gate.bits,
                ) {
                    gate.kind = GateKind::Masks;
                }
                if gate.kind == GateKind::None {
                    pool.shares(&ws.prim[x], &ws.prim[op.output()], &mut gate.f);
                    gate.kind = GateKind::Shares;
                }
            } else if let Some(a) = act {
                let z = &ws.prim[op.output()][..len];
                // Bits where the kernels read them; the portable ones keep the floats.
                if ws.kernels != Kernels::Portable && matches!(op, Op::Conv(_)) {
                    kernels::sign_bits(ws.kernels, z, channels(op), &mut gate.bits);
                    gate.kind = GateKind::Bits;
                }
                if gate.kind == GateKind::None {
                    gate.f.clear();
                    gate.f.extend_from_slice(z);
                    gate.kind = GateKind::Sign;
                }
                let y = &mut ws.prim[op.output()][..len];
                kernels::primal_epilogue(y, channels(op), None, None, Some(a));
            }
            seconds[i] += start.elapsed().as_secs_f64();
        }
    });
    let outs: Vec<Vec<f32>> = plan
        .outputs
        .iter()
        .map(|o| ws.prim[o.slot][..o.shape.iter().product::<usize>()].to_vec())
        .collect();
    // The tangents: each thread takes groups of entries through the whole network with every
    // op on that thread (no fork/join per op, and each core's cache keeps its own entry's
    // activations). Groups are handed out as threads come free, so a core another process
    // holds up does less of the work.
    let lanes = kernels::threads().clamp(1, p);
    if ws.lanes.len() < lanes {
        ws.lanes.resize_with(lanes, Lane::default);
    }
    let mut tans: Vec<Vec<f32>> = plan
        .outputs
        .iter()
        .map(|o| vec![0.0; p * o.shape.iter().product::<usize>()])
        .collect();
    let out_ptrs: Vec<(OutPtr, usize)> = plan
        .outputs
        .iter()
        .zip(&mut tans)
        .map(|(o, v)| (OutPtr(v.as_mut_ptr()), o.shape.iter().product::<usize>()))
        .collect();
    let group = tangent_group(p.div_ceil(lanes));
    let next = std::sync::atomic::AtomicUsize::new(0);
    let (gates, kernel_set) = (&ws.gates[..], ws.kernels);
    let run_lane = |lane: &mut Lane| {
        let mut secs = vec![0.0f64; plan.ops.len()];
        if lane.tan.len() < plan.slot_len.len() {
            lane.tan.resize(plan.slot_len.len(), Vec::new());
        }
        loop {
            let e = next.fetch_add(group, std::sync::atomic::Ordering::Relaxed);
            if e >= p {
                break;
            }
            let g = group.min(p - e);
            let mut tin = take(&mut lane.tan, plan.input_slot, g * n);
            tin[..g * n].copy_from_slice(&t[e * n..(e + g) * n]);
            lane.tan[plan.input_slot] = tin;
            for (i, op) in plan.ops.iter().enumerate() {
                let start = std::time::Instant::now();
                tangents(op, lane, &gates[i], g, kernel_set);
                secs[i] += start.elapsed().as_secs_f64();
            }
            for (o, (ptr, len)) in plan.outputs.iter().zip(&out_ptrs) {
                let src = &lane.tan[o.slot][..g * len];
                // SAFETY: entries e..e+g of this output are this group's alone, and the
                // output holds p entries of `len` values.
                unsafe {
                    std::ptr::copy_nonoverlapping(src.as_ptr(), ptr.get().add(e * len), g * len)
                };
            }
        }
        secs
    };
    let lane_secs: Vec<Vec<f64>> = if lanes == 1 {
        vec![run_lane(&mut ws.lanes[0])]
    } else {
        use rayon::prelude::*;
        ws.lanes[..lanes]
            .par_iter_mut()
            .map(|lane| kernels::serial(|| run_lane(lane)))
            .collect()
    };
    // Per op: thread time averaged over the lanes (they run side by side).
    for secs in &lane_secs {
        for (s, &x) in seconds.iter_mut().zip(secs) {
            *s += x / lanes as f64;
        }
    }
    for (i, s) in seconds.into_iter().enumerate() {
        done(i, s);
    }
    (outs, tans)
}

/// The tangents of one op for `b` entries, from the primal's gate of that op.
fn tangents(op: &Op, ws: &mut Lane, gate: &Gate, b: usize, kernel_set: Kernels) {
    let act = activation(op);
    let len = out_len(op);
    let mut ty = take(&mut ws.tan, op.output(), b * len);
    let tys = &mut ty[..b * len];
    let epi_gate = match gate.kind {
        GateKind::Sign => EpiGate::Floats(&gate.f[..len]),
        GateKind::Bits => EpiGate::Bits(&gate.bits[..]),
        GateKind::None | GateKind::Shares | GateKind::Masks => {
            assert!(act.is_none(), "an activation without the primal's gate");
            EpiGate::Own
        }
    };
    if let Some((x, pool)) = pool_of(op) {
        match gate.kind {
            GateKind::Masks => {
                kernels::pool_tangent(kernel_set, &pool, &gate.bits, &ws.tan[x], tys, b)
            }
            _ => pool.tangent(&gate.f, &ws.tan[x], tys, b),
        }
    } else if let Op::Conv(cv) = op {
        let epi = kernels::Epilogue {
            bias: None,
            res: cv.res.map(|r| &ws.tan[r][..b * len]),
            act,
            gate: epi_gate,
            per_entry: cv.oh * cv.ow,
        };
        kernels::conv(&ws.tan[cv.x], tys, b, cv, &mut ws.col, &epi, kernel_set);
    } else {
        run_linear_part(op, &ws.tan, tys, b);
        let res = match op {
            Op::Add { b, .. } => Some(*b),
            _ => None,
        };
        if act.is_some() || res.is_some() {
            kernels::tangent_epilogue(
                tys,
                len,
                channels(op),
                res.map(|r| &ws.tan[r][..b * len]),
                epi_gate,
                act,
            );
        }
    }
    ws.tan[op.output()] = ty;
}
