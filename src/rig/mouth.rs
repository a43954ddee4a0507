//! The demo rig's mouth: the canonical mesh's triangles across the lip opening are removed, a dark
//! bag behind the lips is attached to the inner lip contour (its rim is the lips' own vertices, so
//! it stays sealed under every blendshape), and two rows of teeth follow the head and the jaw.

use nalgebra::{Vector2, Vector3};

use super::blendshapes::{CM, FaceGeometry, at_x};
use super::regions::{LIP_LOWER_INNER, LIP_UPPER_INNER};

/// Geometry appended after the face's vertices.
#[derive(Clone, Debug, Default)]
pub struct Extra {
    pub positions: Vec<Vector3<f64>>,
    pub jaw_weights: Vec<f64>,
    pub uvs: Vec<Vector2<f64>>,
    pub triangles: Vec<[u32; 3]>,
    /// Per new vertex: the face vertex whose blendshape deltas it carries, and the fraction.
    pub follows: Vec<Option<(usize, f64)>>,
}

/// The inner lip loop: upper contour corner to corner, then the lower contour back.
pub fn inner_lip_loop() -> Vec<usize> {
    let mut l: Vec<usize> = LIP_UPPER_INNER.to_vec();
    l.extend(LIP_LOWER_INNER[1..10].iter().rev());
    l
}

/// The face triangles without those spanning the lip opening (all three corners on the inner
/// lip contours, touching both lips).
pub fn open_mouth(triangles: &[[u32; 3]]) -> Vec<[u32; 3]> {
    let upper = |v: u32| LIP_UPPER_INNER.contains(&(v as usize));
    let lower = |v: u32| LIP_LOWER_INNER.contains(&(v as usize));
    triangles
        .iter()
        .filter(|t| {
            let inner = t.iter().all(|&v| upper(v) || lower(v));
            let only_upper = t.iter().all(|&v| upper(v));
            let only_lower = t.iter().all(|&v| lower(v));
            !(inner && !only_upper && !only_lower)
        })
        .copied()
        .collect()
}

/// Whether the face's triangles run along `a -> b` (rather than `b -> a`).
fn face_has_directed_edge(triangles: &[[u32; 3]], a: u32, b: u32) -> Option<bool> {
    for t in triangles {
        for k in 0..3 {
            let (p, q) = (t[k], t[(k + 1) % 3]);
            if (p, q) == (a, b) {
                return Some(true);
            }
            if (p, q) == (b, a) {
                return Some(false);
            }
        }
    }
    None
}

/// Rings behind the lips: depth and vertical bulge (cm), and lateral scale.
/// Fraction of the lip's blendshape motion each ring carries, so the inner lip moves with the lip.
const RING_FOLLOW: [f64; 4] = [0.7, 0.35, 0.1, 0.0];
const RINGS: [(f64, f64, f64); 4] = [
    (0.3, 0.6, 1.05),
    (1.0, 1.0, 1.1),
    (2.0, 1.1, 1.0),
    (3.0, 0.8, 0.7),
];
const CAP_DEPTH: f64 = 3.6;
/// Fraction by which each ring's jaw weight goes from its lip vertex's to its half's (0 or 1).
const RING_TO_HALF: [f64; 4] = [0.0, 0.5, 1.0, 1.0];
/// The teeth: depth behind the inner upper lip, near and far edge from the lips' parting line,
/// and half-width as a fraction of the inner mouth corners' (all cm but the last).
const TEETH_DEPTH: f64 = 0.9;
const TEETH_NEAR: f64 = 0.12;
const TEETH_FAR: f64 = 0.67;
const TEETH_WIDTH: f64 = 0.7;

/// The bag behind the lips. `face_triangles` must already have the opening (see [`open_mouth`]);
/// new vertices are numbered from `first`.
pub fn mouth_bag(
    p: &[Vector3<f64>],
    face_triangles: &[[u32; 3]],
    jaw: &[f64],
    uvs: &[Vector2<f64>],
    first: u32,
) -> Extra {
    let rim = inner_lip_loop();
    let m = rim.len();
    let centre: Vector3<f64> = rim.iter().map(|&i| p[i]).sum::<Vector3<f64>>() / m as f64;
    let side = |j: usize| -> f64 {
        if j == 0 || j == 10 {
            0.0
        } else if j < 10 {
            1.0
        } else {
            -1.0
        }
    };
    let mut e = Extra::default();
    let mut ring_index: Vec<Vec<u32>> = vec![rim.iter().map(|&i| i as u32).collect()];
    for ((&(depth, bulge, scale), &follow), &to_half) in
        RINGS.iter().zip(&RING_FOLLOW).zip(&RING_TO_HALF)
    {
        let mut ids = Vec::with_capacity(m);
        for (j, &i) in rim.iter().enumerate() {
            let o = p[i] - centre;
            let q = Vector3::new(
                centre.x + o.x * scale,
                centre.y + o.y + side(j) * bulge * CM,
                p[i].z - depth * CM,
            );
            ids.push(first + e.positions.len() as u32);
            e.positions.push(q);
            // Deeper rings go over to the skinning of their half (0 above, like the upper
            // teeth; 1 below, like the lower teeth), so the teeth stay inside as the jaw moves.
            let half = 0.5 * (1.0 - side(j));
            e.jaw_weights.push(jaw[i] + (half - jaw[i]) * to_half);
            e.follows.push((follow > 0.0).then_some((i, follow)));
            e.uvs.push(uvs[i]);
        }
        ring_index.push(ids);
    }
    let cap = first + e.positions.len() as u32;
    e.positions
        .push(Vector3::new(centre.x, centre.y, centre.z - CAP_DEPTH * CM));
    e.jaw_weights.push(0.5);
    e.follows.push(None);
    e.uvs.push(uvs[rim[0]]);
    let forward = face_has_directed_edge(face_triangles, rim[0] as u32, rim[1] as u32)
        .expect("the inner lip contour borders the face");
    let mut push = |t: [u32; 3]| {
        e.triangles
            .push(if forward { t } else { [t[1], t[0], t[2]] });
    };
    for k in 0..RINGS.len() {
        for j in 0..m {
            let j1 = (j + 1) % m;
            let (a, b) = (ring_index[k][j], ring_index[k][j1]);
            let (d, c) = (ring_index[k + 1][j], ring_index[k + 1][j1]);
            push([b, a, d]);
            push([b, d, c]);
        }
    }
    let last = &ring_index[RINGS.len()];
    for j in 0..m {
        push([last[(j + 1) % m], last[j], cap]);
    }
    e
}

/// Upper teeth (jaw weight 0) and lower teeth (weight 1): curved bands following the inner lips
/// `TEETH_DEPTH` behind them, facing forward, kept inside the bag under every expression.
pub fn teeth(g: &FaceGeometry, uvs: &[Vector2<f64>], first: u32) -> Extra {
    let p = g.p;
    let upper: Vec<Vector3<f64>> = LIP_UPPER_INNER.iter().map(|&i| p[i]).collect();
    let centre_x = 0.5 * (upper[0].x + upper[10].x);
    let nearest_uv = |q: &Vector3<f64>| {
        let k = LIP_UPPER_INNER
            .iter()
            .chain(&LIP_LOWER_INNER)
            .min_by(|&&a, &&b| (p[a] - q).norm().total_cmp(&(p[b] - q).norm()))
            .copied()
            .expect("non-empty contour");
        uvs[k]
    };
    let columns = 11;
    let mut e = Extra::default();
    for (weight, near, far) in [(0.0, TEETH_NEAR, TEETH_FAR), (1.0, -TEETH_NEAR, -TEETH_FAR)] {
        let base = first + e.positions.len() as u32;
        for c in 0..columns {
            let t = c as f64 / (columns - 1) as f64;
            let x = centre_x + (upper[0].x - centre_x) * TEETH_WIDTH * (1.0 - 2.0 * t);
            let (line, _) = g.lip_line(x);
            let z = at_x(&upper, x).z - TEETH_DEPTH * CM;
            for dy in [near, far] {
                let q = Vector3::new(x, line + dy * CM, z);
                e.uvs.push(nearest_uv(&q));
                e.follows.push(None);
                e.positions.push(q);
                e.jaw_weights.push(weight);
            }
        }
        for c in 0..columns as u32 - 1 {
            let (n0, f0, n1, f1) = (
                base + 2 * c,
                base + 2 * c + 1,
                base + 2 * c + 2,
                base + 2 * c + 3,
            );
            // Counter-clockwise seen from the front (+z); columns run in increasing x.
            if weight == 0.0 {
                e.triangles.push([n0, n1, f1]);
                e.triangles.push([n0, f1, f0]);
            } else {
                e.triangles.push([n0, f1, n1]);
                e.triangles.push([n0, f0, f1]);
            }
        }
    }
    e
}
