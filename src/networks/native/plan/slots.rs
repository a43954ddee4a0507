//! The last pass: buffers mapped to reusable slots by liveness.

use super::lower::{Lowering, Val};
use super::{Plan, PlanOutput};

/// Maps buffers to reusable slots by liveness.
pub(super) fn assign_slots(
    low: Lowering,
    input_buf: usize,
    input_shape: Vec<usize>,
    outs: Vec<(String, Val)>,
) -> Plan {
    let nb = low.buf_len.len();
    let mut last = vec![0usize; nb];
    for (i, op) in low.ops.iter().enumerate() {
        for b in op.inputs() {
            last[b] = last[b].max(i);
        }
        last[op.output()] = last[op.output()].max(i);
    }
    for (_, v) in &outs {
        last[v.buf] = usize::MAX;
    }
    let mut slot_of = vec![usize::MAX; nb];
    let mut slot_len: Vec<usize> = Vec::new();
    let mut free: Vec<usize> = Vec::new();
    let take = |len: usize, free: &mut Vec<usize>, slot_len: &mut Vec<usize>| -> usize {
        // The smallest free slot that fits, else the largest free one (it grows), else a new one.
        let fit = free
            .iter()
            .enumerate()
            .filter(|(_, s)| slot_len[**s] >= len)
            .min_by_key(|(_, s)| slot_len[**s])
            .or_else(|| free.iter().enumerate().max_by_key(|(_, s)| slot_len[**s]))
            .map(|(i, _)| i);
        let s = match fit {
            Some(i) => free.swap_remove(i),
            None => {
                slot_len.push(0);
                slot_len.len() - 1
            }
        };
        slot_len[s] = slot_len[s].max(len);
        s
    };
    slot_of[input_buf] = take(low.buf_len[input_buf], &mut free, &mut slot_len);
    for (i, op) in low.ops.iter().enumerate() {
        let y = op.output();
        slot_of[y] = take(low.buf_len[y], &mut free, &mut slot_len);
        let mut ins = op.inputs();
        ins.sort_unstable();
        ins.dedup();
        for b in ins {
            if last[b] == i {
                free.push(slot_of[b]);
            }
        }
        if last[y] == i {
            free.push(slot_of[y]);
        }
    }
    let mut ops = low.ops;
    for op in &mut ops {
        op.remap(&|b| slot_of[b]);
    }
    Plan {
        input_slot: slot_of[input_buf],
        input_shape,
        ops,
        outputs: outs
            .into_iter()
            .map(|(name, v)| PlanOutput {
                name,
                slot: slot_of[v.buf],
                shape: v.shape,
            })
            .collect(),
        slot_len,
    }
}
