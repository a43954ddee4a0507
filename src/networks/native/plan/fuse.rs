//! The second pass: peephole fusions (activations into convolutions and adds, residual adds
//! into convolutions), each keeping the graph's values exactly up to f32 rounding of the gains.

use std::collections::HashMap;

use super::read::Ir;

/// Uses of each value (graph outputs count as a use that pins it).
fn uses(nodes: &[Option<Ir>], outputs: &[String]) -> HashMap<String, usize> {
    let mut u = HashMap::new();
    for n in nodes.iter().flatten() {
        for i in n.inputs() {
            *u.entry(i.to_string()).or_insert(0) += 1;
        }
    }
    for o in outputs {
        *u.entry(o.clone()).or_insert(0) += 1;
    }
    u
}

fn producers(nodes: &[Option<Ir>]) -> HashMap<String, usize> {
    nodes
        .iter()
        .enumerate()
        .filter_map(|(i, n)| n.as_ref().map(|n| (n.output().to_string(), i)))
        .collect()
}

/// Peephole fusions; each keeps the graph's values exactly (up to f32 rounding of the gains).
pub(super) fn fuse(nodes: Vec<Ir>, outputs: &[String]) -> Vec<Ir> {
    let mut nodes: Vec<Option<Ir>> = nodes.into_iter().map(Some).collect();
    // 1. Act(Act(x)) -> Act(x) when the inner one keeps signs (Relu, then Mul: PRelu's rewrite).
    let single = |u: &HashMap<String, usize>, s: &str| u.get(s) == Some(&1);
    for i in 0..nodes.len() {
        let (u, p) = (uses(&nodes, outputs), producers(&nodes));
        let Some(Ir::Act { x, act, .. }) = &nodes[i] else {
            continue;
        };
        let Some(&j) = p.get(x.as_str()) else {
            continue;
        };
        if !single(&u, x) {
            continue;
        }
        if let Some(Ir::Act {
            x: inner_x,
            act: inner,
            ..
        }) = &nodes[j]
            && let Some(fused) = inner.then(act)
        {
            let inner_x = inner_x.clone();
            if let Some(Ir::Act { x, act, .. }) = &mut nodes[i] {
                *x = inner_x;
                *act = fused;
            }
            nodes[j] = None;
        }
    }
    // 2. Add(Act1(x), Act2(x)) -> Act(x) (a*x + (1-a)*Relu(x) is a PRelu).
    for i in 0..nodes.len() {
        let (u, p) = (uses(&nodes, outputs), producers(&nodes));
        let Some(Ir::Add { a, b, y, act: None }) = &nodes[i] else {
            continue;
        };
        let (Some(&ja), Some(&jb)) = (p.get(a.as_str()), p.get(b.as_str())) else {
            continue;
        };
        if ja == jb || !single(&u, a) || !single(&u, b) {
            continue;
        }
        if let (Some(Ir::Act { x: xa, act: aa, .. }), Some(Ir::Act { x: xb, act: ab, .. })) =
            (&nodes[ja], &nodes[jb])
            && xa == xb
            && let Some(sum) = aa.plus(ab)
        {
            let fused = Ir::Act {
                x: xa.clone(),
                y: y.clone(),
                act: sum,
            };
            nodes[i] = Some(fused);
            nodes[ja] = None;
            nodes[jb] = None;
        }
    }
    // 3. Add(r, Conv(x)) -> Conv(x) + r, run where the Add was.
    for i in 0..nodes.len() {
        let (u, p) = (uses(&nodes, outputs), producers(&nodes));
        let Some(Ir::Add { a, b, y, act: None }) = &nodes[i] else {
            continue;
        };
        let pick = [(b, a), (a, b)].into_iter().find_map(|(conv_out, other)| {
            let &j = p.get(conv_out.as_str())?;
            let ok = matches!(
                &nodes[j],
                Some(Ir::Conv {
                    res: None,
                    act: None,
                    ..
                })
            ) && single(&u, conv_out)
                && conv_out != other;
            ok.then(|| (j, other.clone()))
        });
        if let Some((j, other)) = pick {
            let y = y.clone();
            let mut conv = nodes[j].take().expect("producer");
            if let Ir::Conv { res, .. } = &mut conv {
                *res = Some(other);
            }
            conv.set_output(y);
            nodes[i] = Some(conv);
        }
    }
    // 4. Act(Conv/Add(..)) -> one op with the activation in its epilogue.
    for i in 0..nodes.len() {
        let (u, p) = (uses(&nodes, outputs), producers(&nodes));
        let Some(Ir::Act { x, y, act }) = &nodes[i] else {
            continue;
        };
        let Some(&j) = p.get(x.as_str()) else {
            continue;
        };
        if !single(&u, x) {
            continue;
        }
        let (y, new_act) = (y.clone(), act.clone());
        let fusable = matches!(
            &nodes[j],
            Some(Ir::Conv { act: None, .. }) | Some(Ir::Add { act: None, .. })
        );
        if fusable {
            let mut prod = nodes[j].take().expect("producer");
            match &mut prod {
                Ir::Conv { act, .. } | Ir::Add { act, .. } => *act = Some(new_act),
                _ => unreachable!("checked above"),
            }
            prod.set_output(y);
            nodes[i] = Some(prod);
        }
    }
    nodes.into_iter().flatten().collect()
}
