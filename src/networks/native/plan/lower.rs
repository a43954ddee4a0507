//! The third pass: the IR lowered to ops over numbered buffers, each 4-D value kept
//! channels-last (NHWC) where that makes the converter's transposes free.

use std::collections::HashMap;

use super::read::{Ir, f32s};
use super::{Conv, ConvKind, Op, Unsupported};

/// A value during lowering: its buffer, logical batch-1 shape, and whether it is stored
/// channels-last (4-D logical NCHW held as NHWC).
#[derive(Clone, Debug)]
pub(super) struct Val {
    pub(super) buf: usize,
    pub(super) shape: Vec<usize>,
    pub(super) cl: bool,
}

pub(super) struct Lowering {
    pub(super) vals: HashMap<String, Val>,
    pub(super) ops: Vec<Op>,
    pub(super) buf_len: Vec<usize>,
}

impl Lowering {
    pub(super) fn new_buf(&mut self, len: usize) -> usize {
        self.buf_len.push(len);
        self.buf_len.len() - 1
    }
    pub(super) fn get(&self, name: &str) -> Result<Val, Unsupported> {
        self.vals
            .get(name)
            .cloned()
            .ok_or_else(|| Unsupported(format!("value {name} is used before it is produced")))
    }
    /// The value in row-major order of its logical shape.
    pub(super) fn row_major(&mut self, v: Val) -> Val {
        if !v.cl {
            return v;
        }
        let (c, h, w) = (v.shape[1], v.shape[2], v.shape[3]);
        let y = self.new_buf(c * h * w);
        self.ops.push(Op::ToRowMajor {
            x: v.buf,
            y,
            h,
            w,
            c,
        });
        Val {
            buf: y,
            shape: v.shape,
            cl: false,
        }
    }
    /// A 4-D value channels-last (a copy if it is row-major NCHW).
    fn channels_last(&mut self, v: Val) -> Val {
        if v.cl || v.shape.len() != 4 {
            return v;
        }
        let (c, h, w) = (v.shape[1], v.shape[2], v.shape[3]);
        let y = self.new_buf(c * h * w);
        self.ops.push(Op::ToChannelsLast {
            x: v.buf,
            y,
            h,
            w,
            c,
        });
        Val {
            buf: y,
            shape: v.shape,
            cl: true,
        }
    }
    fn chw(v: &Val, what: &str) -> Result<(usize, usize, usize), Unsupported> {
        if !v.cl || v.shape.len() != 4 || v.shape[0] != 1 {
            return Err(Unsupported(format!(
                "{what} needs a batch-1 NCHW activation, got shape {:?}",
                v.shape
            )));
        }
        Ok((v.shape[1], v.shape[2], v.shape[3]))
    }

    pub(super) fn lower(&mut self, ir: Ir) -> Result<(), Unsupported> {
        let name = ir.output().to_string();
        let un = |why: String| Unsupported(format!("{name}: {why}"));
        let val = match ir {
            Ir::Identity { x, .. } => self.get(&x)?,
            Ir::Transpose { x, perm, .. } => {
                let v = self.get(&x)?;
                if perm.iter().enumerate().all(|(i, &p)| p == i as i64) {
                    v
                } else if v.shape.len() == 4 && !v.cl && perm == [0, 3, 1, 2] {
                    let s = &v.shape;
                    Val {
                        buf: v.buf,
                        shape: vec![s[0], s[3], s[1], s[2]],
                        cl: true,
                    }
                } else if v.cl && perm == [0, 2, 3, 1] {
                    let s = &v.shape;
                    Val {
                        buf: v.buf,
                        shape: vec![s[0], s[2], s[3], s[1]],
                        cl: false,
                    }
                } else {
                    return Err(un(format!("Transpose {perm:?} of a {:?} tensor", v.shape)));
                }
            }
            Ir::Reshape { x, shape, .. } => {
                let v = self.get(&x)?;
                let v = self.row_major(v);
                let total: usize = v.shape.iter().product();
                let mut out: Vec<i64> = shape
                    .iter()
                    .enumerate()
                    .map(|(i, &d)| {
                        if d == 0 {
                            v.shape.get(i).map_or(0, |&s| s as i64)
                        } else {
                            d
                        }
                    })
                    .collect();
                if let Some(k) = out.iter().position(|&d| d == -1) {
                    let known: i64 = out.iter().filter(|&&d| d != -1).product();
                    out[k] = if known > 0 { total as i64 / known } else { 0 };
                }
                let out: Vec<usize> = out.iter().map(|&d| d.max(0) as usize).collect();
                if out.iter().product::<usize>() != total || out.first() != Some(&1) {
                    return Err(un(format!(
                        "Reshape {:?} -> {shape:?} must keep the size and a batch of 1",
                        v.shape
                    )));
                }
                Val {
                    buf: v.buf,
                    shape: out,
                    cl: false,
                }
            }
            Ir::Act { x, act, .. } => {
                let mut v = self.get(&x)?;
                if act.pos.len().max(act.neg.len()) > 1 {
                    v = self.channels_last(v);
                }
                let inner = if v.cl {
                    v.shape[1]
                } else {
                    *v.shape.last().unwrap_or(&1)
                };
                let per_channel = act.pos.len().max(act.neg.len()) > 1;
                if per_channel && !v.cl {
                    return Err(un("per-channel gains on a non-NCHW tensor".into()));
                }
                let act = act
                    .expanded(inner)
                    .ok_or_else(|| un(format!("gains do not match {inner} channels")))?;
                let n: usize = v.shape.iter().product();
                let y = self.new_buf(n);
                self.ops.push(Op::Act {
                    x: v.buf,
                    y,
                    n,
                    act,
                });
                Val { buf: y, ..v }
            }
            Ir::Add { a, b, act, .. } => {
                let (mut va, mut vb) = (self.get(&a)?, self.get(&b)?);
                if va.cl != vb.cl {
                    va = self.channels_last(va);
                    vb = self.channels_last(vb);
                }
                if va.shape != vb.shape || va.cl != vb.cl {
                    return Err(un(format!(
                        "Add of {:?} and {:?} (broadcasting is not supported)",
                        va.shape, vb.shape
                    )));
                }
                let inner = if va.cl {
                    va.shape[1]
                } else {
                    *va.shape.last().unwrap_or(&1)
                };
                let act = match act {
                    Some(a) => Some(a.expanded(inner).ok_or_else(|| un("gains".into()))?),
                    None => None,
                };
                let n: usize = va.shape.iter().product();
                let y = self.new_buf(n);
                self.ops.push(Op::Add {
                    a: va.buf,
                    b: vb.buf,
                    y,
                    n,
                    act,
                });
                Val { buf: y, ..va }
            }
            Ir::MaxPool { x, kernel, .. } => {
                let v = self.get(&x)?;
                let v = self.channels_last(v);
                let (c, ih, iw) = Self::chw(&v, "MaxPool")?;
                let (kh, kw) = (kernel[0] as usize, kernel[1] as usize);
                if kh == 0 || kw == 0 || kh > ih || kw > iw {
                    return Err(un(format!("kernel {kernel:?} on {ih}x{iw}")));
                }
                let (oh, ow) = (ih / kh, iw / kw);
                let y = self.new_buf(c * oh * ow);
                self.ops.push(Op::MaxPool {
                    x: v.buf,
                    y,
                    ih,
                    iw,
                    c,
                    oh,
                    ow,
                    kh,
                    kw,
                });
                Val {
                    buf: y,
                    shape: vec![1, c, oh, ow],
                    cl: true,
                }
            }
            Ir::Pad { x, pads, .. } => {
                let v = self.get(&x)?;
                let v = self.channels_last(v);
                let (ic, ih, iw) = Self::chw(&v, "Pad")?;
                if pads.len() != 8 || pads[0] != 0 || pads[4] != 0 || pads.iter().any(|&p| p < 0) {
                    return Err(un(format!("pads {pads:?}")));
                }
                let p: Vec<usize> = pads.iter().map(|&p| p as usize).collect();
                let (oc, oh, ow) = (ic + p[1] + p[5], ih + p[2] + p[6], iw + p[3] + p[7]);
                let y = self.new_buf(oc * oh * ow);
                self.ops.push(Op::Pad {
                    x: v.buf,
                    y,
                    ih,
                    iw,
                    ic,
                    oh,
                    ow,
                    oc,
                    before: [p[2], p[3], p[1]],
                });
                Val {
                    buf: y,
                    shape: vec![1, oc, oh, ow],
                    cl: true,
                }
            }
            Ir::Concat { xs, axis, .. } => {
                let vals: Vec<Val> = xs.iter().map(|x| self.get(x)).collect::<Result<_, _>>()?;
                let vals: Vec<Val> = vals.into_iter().map(|v| self.row_major(v)).collect();
                let rank = vals[0].shape.len() as i64;
                let axis = if axis < 0 { axis + rank } else { axis };
                if axis <= 0 || axis >= rank {
                    return Err(un(format!("Concat along axis {axis}")));
                }
                let axis = axis as usize;
                let mut shape = vals[0].shape.clone();
                shape[axis] = 0;
                for v in &vals {
                    let same = v.shape.len() == shape.len()
                        && (0..shape.len()).all(|i| i == axis || v.shape[i] == shape[i]);
                    if !same {
                        return Err(un(format!(
                            "Concat of {:?} and {:?}",
                            vals[0].shape, v.shape
                        )));
                    }
                    shape[axis] += v.shape[axis];
                }
                let outer: usize = shape[1..axis].iter().product();
                let xs = vals
                    .iter()
                    .map(|v| (v.buf, v.shape[axis..].iter().product()))
                    .collect();
                let y = self.new_buf(shape.iter().product());
                self.ops.push(Op::Concat { xs, y, outer });
                Val {
                    buf: y,
                    shape,
                    cl: false,
                }
            }
            Ir::Conv {
                x,
                res,
                w,
                b,
                strides,
                pads,
                group,
                act,
                ..
            } => {
                let v = self.get(&x)?;
                let v = self.channels_last(v);
                let (ic, ih, iw) = Self::chw(&v, "Conv")?;
                let ws = w.shape().to_vec();
                let (oc, wic, kh, kw) = (ws[0], ws[1], ws[2], ws[3]);
                if strides.len() != 2 || pads.len() != 4 || strides.iter().any(|&s| s < 1) {
                    return Err(un(format!("strides {strides:?} pads {pads:?}")));
                }
                if pads.iter().any(|&p| p < 0) {
                    return Err(un(format!("negative pads {pads:?}")));
                }
                let (sh, sw) = (strides[0] as usize, strides[1] as usize);
                let p: Vec<usize> = pads.iter().map(|&p| p as usize).collect();
                let (hp, wp) = (ih + p[0] + p[2], iw + p[1] + p[3]);
                if hp < kh || wp < kw {
                    return Err(un("kernel larger than the padded input".into()));
                }
                let (oh, ow) = ((hp - kh) / sh + 1, (wp - kw) / sw + 1);
                let kind = if group == 1 && wic == ic {
                    if kh == 1 && kw == 1 && sh == 1 && sw == 1 && p.iter().all(|&q| q == 0) {
                        ConvKind::Pointwise
                    } else {
                        ConvKind::Im2col
                    }
                } else if group as usize == ic && oc == ic && wic == 1 {
                    ConvKind::Depthwise
                } else {
                    return Err(un(format!(
                        "grouped convolution (group {group}, weights {ws:?}, {ic} channels)"
                    )));
                };
                // ONNX weights [oc, ic/g, kh, kw] -> [kh, kw, ic, oc] (or [kh, kw, c]).
                let wf = w.as_standard_layout();
                let wf = wf.as_slice().expect("standard layout");
                let mut wt = vec![0f32; w.len()];
                for o in 0..oc {
                    for i in 0..wic {
                        for y in 0..kh {
                            for xx in 0..kw {
                                let val = wf[((o * wic + i) * kh + y) * kw + xx] as f32;
                                let at = match kind {
                                    ConvKind::Depthwise => (y * kw + xx) * oc + o,
                                    _ => ((y * kw + xx) * ic + i) * oc + o,
                                };
                                wt[at] = val;
                            }
                        }
                    }
                }
                let bias = match &b {
                    Some(b) if b.len() == oc => f32s(b),
                    Some(b) => return Err(un(format!("bias of {} values for {oc}", b.len()))),
                    None => vec![0.0; oc],
                };
                let res_buf = match res {
                    Some(r) => {
                        let rv = self.get(&r)?;
                        let rv = self.channels_last(rv);
                        if !rv.cl || rv.shape != [1, oc, oh, ow] {
                            return Err(un(format!("residual of shape {:?}", rv.shape)));
                        }
                        Some(rv.buf)
                    }
                    None => None,
                };
                let act = match act {
                    Some(a) => Some(a.expanded(oc).ok_or_else(|| un("gains".into()))?),
                    None => None,
                };
                let y = self.new_buf(oc * oh * ow);
                self.ops.push(Op::Conv(Box::new(Conv {
                    x: v.buf,
                    y,
                    res: res_buf,
                    kind,
                    ih,
                    iw,
                    ic,
                    oh,
                    ow,
                    oc,
                    kh,
                    kw,
                    sh,
                    sw,
                    pt: p[0],
                    pl: p[1],
                    w: wt,
                    bias,
                    act,
                })));
                Val {
                    buf: y,
                    shape: vec![1, oc, oh, ow],
                    cl: true,
                }
            }
        };
        self.vals.insert(name, val);
        Ok(())
    }
}
