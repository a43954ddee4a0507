//! Triangle-triangle intersection of a mesh with itself. A renderer's edge antialiasing puts
//! bands on mesh edges only; where two surfaces cross, the intersection line is no edge, the
//! z-buffer switches between them without a band and the image jumps there as the mesh moves.
//! The demo rig's tests use this to keep the lips, the mouth interior and the teeth apart.
//!
//! The test is the interval method (two triangles meet iff each crosses the other's plane and
//! their segments on the line where the planes meet overlap), written here from that idea;
//! triangles sharing one vertex are compared by the directions of their wedges at it, triangles
//! sharing an edge are never reported (crossing there is a fold, see `no_shape_folds_the_skin`).

use nalgebra::Vector3;

/// Distances below this (metres, the rig's unit) count as touching, not crossing.
const TOUCH: f64 = 1e-9;

/// Whether triangles `a` and `b` (no vertex shared) cross: a segment of positive length, or a
/// coplanar overlap, lies in both.
pub fn triangles_intersect(a: &[Vector3<f64>; 3], b: &[Vector3<f64>; 3]) -> bool {
    let na = (a[1] - a[0]).cross(&(a[2] - a[0]));
    let nb = (b[1] - b[0]).cross(&(b[2] - b[0]));
    if na.norm() == 0.0 || nb.norm() == 0.0 {
        return false;
    }
    let (na, nb) = (na.normalize(), nb.normalize());
    // Signed distances of each triangle's corners to the other's plane.
    let db = b.map(|p| na.dot(&(p - a[0])));
    let da = a.map(|p| nb.dot(&(p - b[0])));
    let one_side = |d: &[f64; 3]| d.iter().all(|&x| x > TOUCH) || d.iter().all(|&x| x < -TOUCH);
    if one_side(&db) || one_side(&da) {
        return false;
    }
    let dir = na.cross(&nb);
    if dir.norm() < 1e-12 {
        return coplanar_overlap(a, b, &na);
    }
    let dir = dir.normalize();
    match (segment_on_line(a, &da, &dir), segment_on_line(b, &db, &dir)) {
        (Some((a0, a1)), Some((b0, b1))) => a0.max(b0) < a1.min(b1) - TOUCH,
        _ => false,
    }
}

/// The interval, along `dir`, of the triangle's points on the other plane (`d` are its corners'
/// signed distances to it).
fn segment_on_line(t: &[Vector3<f64>; 3], d: &[f64; 3], dir: &Vector3<f64>) -> Option<(f64, f64)> {
    let mut s = Vec::with_capacity(3);
    for k in 0..3 {
        let (i, j) = (k, (k + 1) % 3);
        let (di, dj) = (d[i], d[j]);
        if di.abs() <= TOUCH {
            s.push(dir.dot(&t[i]));
        }
        if (di > TOUCH && dj < -TOUCH) || (di < -TOUCH && dj > TOUCH) {
            let u = di / (di - dj);
            s.push(dir.dot(&(t[i] + (t[j] - t[i]) * u)));
        }
    }
    let lo = s.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = s.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    (lo <= hi).then_some((lo, hi))
}

/// Coplanar triangles overlap iff an edge of one crosses an edge of the other or a corner of one
/// lies inside the other (2-D, dropping the normal's largest axis).
fn coplanar_overlap(a: &[Vector3<f64>; 3], b: &[Vector3<f64>; 3], n: &Vector3<f64>) -> bool {
    let axis = n.iamax();
    let flat = |p: &Vector3<f64>| match axis {
        0 => (p.y, p.z),
        1 => (p.z, p.x),
        _ => (p.x, p.y),
    };
    let (a2, b2) = (a.map(|p| flat(&p)), b.map(|p| flat(&p)));
    let cross = |o: (f64, f64), p: (f64, f64), q: (f64, f64)| {
        (p.0 - o.0) * (q.1 - o.1) - (p.1 - o.1) * (q.0 - o.0)
    };
    let proper = |p: (f64, f64), q: (f64, f64), r: (f64, f64), s: (f64, f64)| {
        let (d1, d2) = (cross(p, q, r), cross(p, q, s));
        let (d3, d4) = (cross(r, s, p), cross(r, s, q));
        d1 * d2 < 0.0 && d3 * d4 < 0.0
    };
    for i in 0..3 {
        for j in 0..3 {
            if proper(a2[i], a2[(i + 1) % 3], b2[j], b2[(j + 1) % 3]) {
                return true;
            }
        }
    }
    let inside = |t: &[(f64, f64); 3], p: (f64, f64)| {
        let s = [0, 1, 2].map(|k| cross(t[k], t[(k + 1) % 3], p));
        s.iter().all(|&x| x > 0.0) || s.iter().all(|&x| x < 0.0)
    };
    inside(&b2, a2[0]) || inside(&a2, b2[0])
}

/// Triangles sharing corner `a[0] == b[0]` cross beyond it iff the line where their planes meet
/// leaves that corner, in one of its two directions, inside both wedges.
fn wedges_cross(a: &[Vector3<f64>; 3], b: &[Vector3<f64>; 3]) -> bool {
    let (ea, fa) = (a[1] - a[0], a[2] - a[0]);
    let (eb, fb) = (b[1] - b[0], b[2] - b[0]);
    let (na, nb) = (ea.cross(&fa), eb.cross(&fb));
    if na.norm() == 0.0 || nb.norm() == 0.0 {
        return false;
    }
    let dir = na.normalize().cross(&nb.normalize());
    if dir.norm() < 1e-9 {
        // Coplanar at a shared corner: they overlap iff a wedge edge lies strictly inside the
        // other wedge; treated as a fold, as for a shared edge.
        return false;
    }
    // Strictly inside the wedge spanned by e, f (normal n): d = alpha e + beta f with both
    // components longer than a relative margin, so a direction along an edge only touches.
    let in_wedge = |d: &Vector3<f64>, e: &Vector3<f64>, f: &Vector3<f64>, n: &Vector3<f64>| {
        let s = n.dot(n);
        let alpha = d.cross(f).dot(n) / s;
        let beta = e.cross(d).dot(n) / s;
        alpha * e.norm() > 1e-9 * d.norm() && beta * f.norm() > 1e-9 * d.norm()
    };
    let cuts = |d: &Vector3<f64>| in_wedge(d, &ea, &fa, &na) && in_wedge(d, &eb, &fb, &nb);
    cuts(&dir) || cuts(&-dir)
}

/// Every pair of triangles `(i, j)`, `i < j`, that cross (see the module doc). Candidate pairs
/// come from a sweep over the triangles' x extents, so a demo rig is checked in milliseconds.
pub fn intersections(positions: &[Vector3<f64>], triangles: &[[u32; 3]]) -> Vec<(usize, usize)> {
    let corners = |t: &[u32; 3]| t.map(|v| positions[v as usize]);
    let boxes: Vec<(Vector3<f64>, Vector3<f64>)> = triangles
        .iter()
        .map(|t| {
            let c = corners(t);
            (c[0].inf(&c[1]).inf(&c[2]), c[0].sup(&c[1]).sup(&c[2]))
        })
        .collect();
    let mut order: Vec<usize> = (0..triangles.len()).collect();
    order.sort_by(|&i, &j| boxes[i].0.x.total_cmp(&boxes[j].0.x));
    let mut found = Vec::new();
    for (k, &i) in order.iter().enumerate() {
        for &j in &order[k + 1..] {
            if boxes[j].0.x > boxes[i].1.x {
                break;
            }
            let (lo, hi) = (boxes[i].0.sup(&boxes[j].0), boxes[i].1.inf(&boxes[j].1));
            if lo.x > hi.x || lo.y > hi.y || lo.z > hi.z {
                continue;
            }
            let (ti, tj) = (triangles[i], triangles[j]);
            let shared: Vec<(usize, usize)> = (0..3)
                .flat_map(|p| (0..3).map(move |q| (p, q)))
                .filter(|&(p, q)| ti[p] == tj[q])
                .collect();
            let crosses = match shared.as_slice() {
                [] => triangles_intersect(&corners(&ti), &corners(&tj)),
                [(p, q)] => {
                    let rot = |t: [u32; 3], s: usize| [t[s], t[(s + 1) % 3], t[(s + 2) % 3]];
                    wedges_cross(&corners(&rot(ti, *p)), &corners(&rot(tj, *q)))
                }
                _ => false,
            };
            if crosses {
                found.push((i.min(j), i.max(j)));
            }
        }
    }
    found.sort_unstable();
    found
}

#[cfg(test)]
mod tests {
    use super::*;

    fn v(x: f64, y: f64, z: f64) -> Vector3<f64> {
        Vector3::new(x, y, z)
    }

    #[test]
    fn crossing_and_separate_triangles() {
        let a = [v(0.0, 0.0, 0.0), v(1.0, 0.0, 0.0), v(0.0, 1.0, 0.0)];
        // Pierces a's interior.
        let b = [v(0.2, 0.2, -1.0), v(0.3, 0.2, 1.0), v(0.2, 0.3, 1.0)];
        assert!(triangles_intersect(&a, &b));
        assert!(triangles_intersect(&b, &a));
        // Crosses a's plane, but beside a (beyond the hypotenuse).
        let c = [v(0.8, 0.8, -1.0), v(0.9, 0.8, 1.0), v(0.8, 0.9, 1.0)];
        assert!(!triangles_intersect(&a, &c));
        // Wholly above a's plane.
        let d = [v(0.2, 0.2, 0.1), v(0.3, 0.2, 1.0), v(0.2, 0.3, 1.0)];
        assert!(!triangles_intersect(&a, &d));
        // Only touches a's plane at one corner inside a: a point, not a crossing.
        let e = [v(0.2, 0.2, 0.0), v(0.3, 0.2, 1.0), v(0.2, 0.3, 1.0)];
        assert!(!triangles_intersect(&a, &e));
        // Coplanar overlap and coplanar apart.
        let f = [v(0.1, 0.1, 0.0), v(2.0, 0.1, 0.0), v(0.1, 2.0, 0.0)];
        assert!(triangles_intersect(&a, &f));
        let g = [v(2.0, 2.0, 0.0), v(3.0, 2.0, 0.0), v(2.0, 3.0, 0.0)];
        assert!(!triangles_intersect(&a, &g));
        // An edge passing through the other's interior, the rest on both sides.
        let h = [v(0.25, -0.5, 0.5), v(0.25, 2.0, 0.5), v(0.25, 0.25, -0.5)];
        assert!(triangles_intersect(&a, &h));
    }

    #[test]
    fn mesh_pairs_with_shared_corners() {
        // A flat fan around the origin, then a fin through it from the shared corner.
        let mut p = vec![
            v(0.0, 0.0, 0.0),
            v(1.0, 0.0, 0.0),
            v(0.0, 1.0, 0.0),
            v(-1.0, 0.0, 0.0),
        ];
        let mut tris = vec![[0, 1, 2], [0, 2, 3]];
        assert!(
            intersections(&p, &tris).is_empty(),
            "a shared edge is no crossing"
        );
        // Fin at the shared corner 0 going down through the first triangle's interior.
        p.push(v(0.5, 0.3, 0.5));
        p.push(v(0.3, 0.5, -0.5));
        tris.push([0, 4, 5]);
        assert_eq!(intersections(&p, &tris), vec![(0, 2)]);
        // The same fin lifted out of the plane: it only touches at the corner.
        p[5] = v(0.3, 0.5, 0.2);
        assert!(intersections(&p, &tris).is_empty());
        // A separate triangle piercing the fan's second triangle.
        p.extend([v(-0.3, 0.3, -1.0), v(-0.2, 0.3, 1.0), v(-0.3, 0.4, 1.0)]);
        tris.push([6, 7, 8]);
        assert_eq!(intersections(&p, &tris), vec![(1, 3)]);
    }
}
