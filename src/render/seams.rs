//! Smoothing across interior triangle edges ("seams"). Vertex-interpolated albedo and normals
//! are continuous across an edge shared by two triangles but their slopes are not, so a pixel
//! whose centre crosses the edge as the mesh moves would have a kinked colour. Near edges the
//! unblended colour is therefore a partition of unity over the triangles around the pixel's
//! own triangle, each shaded through the pixel's ray on its own plane:
//!
//! `c(p) = (eps c_A(p) + sum_T w_T(p) c_T(p)) / (eps + sum_T w_T(p))`,
//! `w_T(p) = chi_T prod_f psi(s_f(p) / b)`,
//!
//! over the six lines `f` of `T` (its three edges, and three corner lines through each vertex
//! perpendicular to the angle's bisector, which keep the support within `b sqrt 2` of `T`),
//! `s_f` the signed pixel distance to the line (positive toward `T`), `psi` a smoothstep from 0
//! at `-b` to 1 at `+b`, and `chi_T` a smoothstep in the triangle's thickness that takes edge-on
//! and back-facing triangles out. The weights are C1 in the pixel and in the vertices, and two
//! triangles' shadings agree on their shared edge, so the colour is C1 across interior edges.
//! The rule is stated in docs/conventions.md, "Rendering".

use facesolve_calib::PinholeCamera;
use nalgebra::{Matrix2, Vector2, Vector3};

use super::Scene;
use super::geometry::{Frame, MeshTopology, ray};
use super::shading::{Local, colour, local_ray_into};

/// Half width `b` of the blend across an edge (pixels).
pub(crate) const SEAM_HALF: f64 = 0.0625;
/// Every triangle's weight vanishes farther than `b` from it, except within `b sqrt 2` of its
/// corners (the corner lines cut the dilated corners off there).
const CORNER_REACH: f64 = SEAM_HALF * std::f64::consts::SQRT_2;
/// Thickness `rho = 2 area / sqrt(sum of squared edge lengths)` (pixels) below which a triangle
/// takes no part, and above which its full part.
const THIN: f64 = 0.5 * SEAM_HALF;
const FAT: f64 = 2.0 * SEAM_HALF;
/// Weight of the owning triangle's own shading, which keeps the blend defined where every other
/// weight vanishes (edge-on triangles at silhouettes).
const OWN: f64 = 1e-3;

/// Per triangle and frame: its thickness weight and its six lines `s = n . p + c`, edges
/// (edge `i` opposite corner `i`) then corners.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct TriLines {
    pub chi: f64,
    /// Pixel corners.
    pub q: [Vector2<f64>; 3],
    /// Bounding box of the weight's support (the corners' box grown by `b sqrt 2`).
    pub lo: Vector2<f64>,
    pub hi: Vector2<f64>,
    pub n: [Vector2<f64>; 6],
    pub c: [f64; 6],
}

/// `smoothstep((u + 1) / 2)` and its derivative in `u`.
#[inline]
fn psi(u: f64) -> (f64, f64) {
    let t = ((u + 1.0) * 0.5).clamp(0.0, 1.0);
    (t * t * (3.0 - 2.0 * t), 3.0 * t * (1.0 - t))
}

/// `smoothstep` of the thickness between `THIN` and `FAT`, and its derivative in `rho`.
#[inline]
fn thickness_weight(rho: f64) -> (f64, f64) {
    let t = ((rho - THIN) / (FAT - THIN)).clamp(0.0, 1.0);
    (t * t * (3.0 - 2.0 * t), 6.0 * t * (1.0 - t) / (FAT - THIN))
}

#[inline]
fn cross(a: &Vector2<f64>, b: &Vector2<f64>) -> f64 {
    a.x * b.y - a.y * b.x
}

/// Signed doubled area, negative for a triangle that faces the camera (docs/conventions.md,
/// "Rendering": meshes wind counter-clockwise seen from outside, and image y points down).
#[inline]
fn doubled_area(q: &[Vector2<f64>; 3]) -> f64 {
    cross(&(q[1] - q[0]), &(q[2] - q[0]))
}

/// The lines of a triangle with pixel corners `q`; `None` when it takes no part.
pub(crate) fn tri_lines(q: &[Vector2<f64>; 3], drawn: bool) -> TriLines {
    let none = TriLines::default();
    if !drawn || !q.iter().all(|v| v.iter().all(|x| x.is_finite())) {
        return none;
    }
    let a2 = doubled_area(q);
    let l2: f64 = (0..3)
        .map(|i| (q[(i + 2) % 3] - q[(i + 1) % 3]).norm_squared())
        .sum();
    if l2 <= 0.0 {
        return none;
    }
    let rho = -a2 / l2.sqrt();
    let (chi, _) = thickness_weight(rho);
    if chi <= 0.0 {
        return none;
    }
    let grow = Vector2::new(CORNER_REACH, CORNER_REACH);
    let mut out = TriLines {
        chi,
        q: *q,
        lo: q[0].inf(&q[1]).inf(&q[2]) - grow,
        hi: q[0].sup(&q[1]).sup(&q[2]) + grow,
        ..none
    };
    for i in 0..3 {
        let (a, b) = (q[(i + 1) % 3], q[(i + 2) % 3]);
        let e = b - a;
        // Facing triangles have cross(e, inside - a) < 0: the inward normal is -perp(e) / |e|.
        let n = Vector2::new(e.y, -e.x) / e.norm();
        out.n[i] = n;
        out.c[i] = -n.dot(&a);
        let d1 = (q[(i + 1) % 3] - q[i]).normalize();
        let d2 = (q[(i + 2) % 3] - q[i]).normalize();
        let k = (d1 + d2).normalize();
        out.n[3 + i] = k;
        out.c[3 + i] = -k.dot(&q[i]);
    }
    out
}

pub(crate) fn prepare_lines(frame: &Frame, mesh_triangles: &[[u32; 3]], out: &mut Vec<TriLines>) {
    out.clear();
    out.extend(
        mesh_triangles
            .iter()
            .enumerate()
            .map(|(f, t)| tri_lines(&t.map(|v| frame.proj[v as usize]), frame.tri_drawn[f])),
    );
}

#[inline]
fn weight(l: &TriLines, p: &Vector2<f64>) -> f64 {
    if l.chi <= 0.0 || p.x < l.lo.x || p.y < l.lo.y || p.x > l.hi.x || p.y > l.hi.y {
        return 0.0;
    }
    let mut w = l.chi;
    for f in 0..6 {
        w *= psi((l.n[f].dot(p) + l.c[f]) / SEAM_HALF).0;
        if w == 0.0 {
            return 0.0;
        }
    }
    w
}

/// Whether a point of triangle `owner` is blended with its neighbours (else its colour is the
/// owner's own shading): it lies within `b` of an edge or `b sqrt 2` of a corner, where other
/// triangles' weights reach, or the owner is too thin to take part.
#[inline]
pub(crate) fn blended(frame: &Frame, owner: usize, p: &Vector2<f64>) -> bool {
    if !frame.smooth {
        return false;
    }
    let l = &frame.tri_lines[owner];
    if l.chi <= 0.0 {
        return true;
    }
    let s = [0, 1, 2].map(|i| l.n[i].dot(p) + l.c[i]);
    // A corner within reach lies on two edges within reach: most pixels stop here.
    if s.iter().all(|&d| d >= CORNER_REACH) {
        return false;
    }
    s.iter().any(|&d| d < SEAM_HALF)
        || l.q
            .iter()
            .any(|q| (p - q).norm_squared() < CORNER_REACH * CORNER_REACH)
}

/// The triangles around `owner` (its corners' fans, `owner` first) with their weights at `p`,
/// the owner's including `OWN`. Only nonzero weights are kept.
pub(crate) fn weights(
    frame: &Frame,
    topology: &MeshTopology,
    triangles: &[[u32; 3]],
    owner: usize,
    p: &Vector2<f64>,
    out: &mut Vec<(u32, f64)>,
) {
    out.clear();
    out.push((owner as u32, OWN + weight(&frame.tri_lines[owner], p)));
    let [a, b, c] = triangles[owner];
    for (k, &v) in [a, b, c].iter().enumerate() {
        for &t in topology.fan(v) {
            // Triangles around an earlier corner were seen there.
            let tri = &triangles[t as usize];
            if t as usize == owner || (k >= 1 && tri.contains(&a)) || (k == 2 && tri.contains(&b)) {
                continue;
            }
            let lines = &frame.tri_lines[t as usize];
            let w = weight(lines, p);
            // A triangle of the fan folded over or under the owner (near the end of a
            // self-occlusion edge) is another sheet of the surface there, not a neighbour.
            if w > 0.0 && !overlaps(&frame.tri_lines[owner], lines) {
                out.push((t, w));
            }
        }
    }
}

/// Whether two triangles' interiors overlap in the image (no edge line of either separates
/// them; triangles sharing an edge or a corner only touch).
fn overlaps(a: &TriLines, b: &TriLines) -> bool {
    const TOUCH: f64 = 1e-9;
    let separates = |l: &TriLines, other: &TriLines| {
        (0..3).any(|e| other.q.iter().all(|q| l.n[e].dot(q) + l.c[e] <= TOUCH))
    };
    !(separates(a, b) || separates(b, a))
}

/// The colour of `owner`'s surface at pixel point `p` seen through ray `r`, for plain renders.
pub(crate) fn smooth_colour(
    frame: &Frame,
    scene: &Scene,
    owner: usize,
    p: &Vector2<f64>,
    r: Vector3<f64>,
    scratch: &mut Vec<(u32, f64)>,
) -> [f64; 3] {
    if !blended(frame, owner, p) {
        return colour(frame, scene, owner, r);
    }
    weights(
        frame,
        scene.topology,
        &scene.mesh.triangles,
        owner,
        p,
        scratch,
    );
    let total: f64 = scratch.iter().map(|(_, w)| w).sum();
    let mut out = [0.0; 3];
    for &(t, w) in scratch.iter() {
        let c = colour(frame, scene, t as usize, r);
        for ch in 0..3 {
            out[ch] += w / total * c[ch];
        }
    }
    out
}

/// One triangle's share of a smoothed colour, with what its derivatives need.
#[derive(Clone, Debug, Default)]
pub(crate) struct Part {
    pub local: Local,
    /// `w_T / W`, `W` the sum of the weights.
    pub share: f64,
    /// `(d w_T / d camera-frame corner i) / W`, and `(d w_T / d p) / W`; zero when unblended.
    pub dw_cam: [Vector3<f64>; 3],
    pub dw_dp: Vector2<f64>,
}

/// A smoothed colour: `colour = sum_T share_T c_T`, and
/// `d colour = sum_T share_T d c_T + sum_T (c_T - colour) (d w_T / W)`.
#[derive(Clone, Debug, Default)]
pub(crate) struct Smooth {
    pub colour: [f64; 3],
    /// Storage reused across pixels: the first `len` are this colour's parts.
    store: Vec<Part>,
    len: usize,
    /// Whether the weights move with the vertices (else one part with share 1).
    pub blended: bool,
}

impl Smooth {
    pub fn parts(&self) -> &[Part] {
        &self.store[..self.len]
    }

    /// A fresh part slot (its fields are overwritten by the caller).
    fn next(&mut self) -> &mut Part {
        if self.len == self.store.len() {
            self.store.push(Part::default());
        }
        self.len += 1;
        &mut self.store[self.len - 1]
    }

    /// Colour tangent from the weights' motion: `sum_T (c_T - colour) dw_T`, given camera-frame
    /// vertex tangents.
    #[inline]
    pub fn weight_tangent(&self, dcam: &[Vector3<f64>]) -> [f64; 3] {
        let mut out = [0.0; 3];
        if !self.blended {
            return out;
        }
        for part in self.parts() {
            let dw: f64 = (0..3)
                .map(|i| part.dw_cam[i].dot(&dcam[part.local.verts[i]]))
                .sum();
            for ch in 0..3 {
                out[ch] += dw * (part.local.colour[ch] - self.colour[ch]);
            }
        }
        out
    }
}

/// The weight of triangle `tri` at `p` and its gradients in the triangle's pixel corners and in
/// `p`.
fn weight_gradient(
    frame: &Frame,
    corners: [usize; 3],
    lines: &TriLines,
    p: &Vector2<f64>,
) -> (f64, [Vector2<f64>; 3], Vector2<f64>) {
    let zero = (0.0, [Vector2::zeros(); 3], Vector2::zeros());
    if lines.chi <= 0.0 {
        return zero;
    }
    let q = corners.map(|v| frame.proj[v]);
    // Each factor's value, its derivative in s, and ds / d(corners, p).
    let mut value = [0.0; 7];
    let mut ds_dq = [[Vector2::zeros(); 3]; 7];
    let mut ds_dp = [Vector2::zeros(); 7];
    let mut slope = [0.0; 7];
    for i in 0..3 {
        // Edge opposite corner i, from a = q[i+1] to b = q[i+2]: s = -cross(e, p - a) / |e|.
        let (ia, ib) = ((i + 1) % 3, (i + 2) % 3);
        let e = q[ib] - q[ia];
        let u = p - q[ia];
        let len = e.norm();
        let f = cross(&e, &u);
        let s = -f / len;
        let df_de = Vector2::new(u.y, -u.x);
        let df_du = Vector2::new(-e.y, e.x);
        let ds_de = -df_de / len + e * (f / (len * len * len));
        let ds_du = -df_du / len;
        let (v, dv) = psi(s / SEAM_HALF);
        value[i] = v;
        slope[i] = dv / SEAM_HALF;
        ds_dp[i] = ds_du;
        ds_dq[i][ib] = ds_de;
        ds_dq[i][ia] = -ds_de - ds_du;
        // Corner line at q[i]: s = k . (p - q[i]), k the unit bisector into the triangle.
        let (r1, r2) = (q[ia] - q[i], q[ib] - q[i]);
        let (l1, l2) = (r1.norm(), r2.norm());
        let (d1, d2) = (r1 / l1, r2 / l2);
        let m = d1 + d2;
        let ml = m.norm();
        let k = m / ml;
        let r = p - q[i];
        let s = k.dot(&r);
        let gm = (r - k * k.dot(&r)) / ml;
        let g1 = (Matrix2::identity() - d1 * d1.transpose()) * gm / l1;
        let g2 = (Matrix2::identity() - d2 * d2.transpose()) * gm / l2;
        let (v, dv) = psi(s / SEAM_HALF);
        value[3 + i] = v;
        slope[3 + i] = dv / SEAM_HALF;
        ds_dp[3 + i] = k;
        ds_dq[3 + i][ia] = g1;
        ds_dq[3 + i][ib] = g2;
        ds_dq[3 + i][i] = -k - g1 - g2;
    }
    // Thickness rho = -A2 / sqrt(Q), Q the sum of squared edge lengths.
    let a2 = doubled_area(&q);
    let (e1, e2) = (q[1] - q[0], q[2] - q[0]);
    let da2 = [
        -Vector2::new(e2.y, -e2.x) - Vector2::new(-e1.y, e1.x),
        Vector2::new(e2.y, -e2.x),
        Vector2::new(-e1.y, e1.x),
    ];
    let mut dq2 = [Vector2::zeros(); 3];
    let mut q2 = 0.0;
    for i in 0..3 {
        let (ia, ib) = ((i + 1) % 3, (i + 2) % 3);
        let e = q[ib] - q[ia];
        q2 += e.norm_squared();
        dq2[ib] += e * 2.0;
        dq2[ia] -= e * 2.0;
    }
    let sq = q2.sqrt();
    let (chi, dchi) = thickness_weight(-a2 / sq);
    value[6] = chi;
    slope[6] = dchi;
    for j in 0..3 {
        ds_dq[6][j] = -da2[j] / sq + dq2[j] * (0.5 * a2 / (q2 * sq));
    }
    let w: f64 = value.iter().product();
    if w == 0.0 {
        return zero;
    }
    let mut d_q = [Vector2::zeros(); 3];
    let mut d_p = Vector2::zeros();
    for f in 0..7 {
        // The product of the other factors (no division: a factor may be tiny).
        let others: f64 = (0..7).filter(|&g| g != f).map(|g| value[g]).product();
        let c = others * slope[f];
        if c == 0.0 {
            continue;
        }
        for j in 0..3 {
            d_q[j] += ds_dq[f][j] * c;
        }
        d_p += ds_dp[f] * c;
    }
    (w, d_q, d_p)
}

/// The smoothed colour of `owner`'s surface at pixel point `p`, with derivatives: what the
/// forward and reverse passes differentiate the unblended colour through.
pub(crate) fn smooth_shading(
    frame: &Frame,
    camera: &PinholeCamera,
    scene: &Scene,
    owner: usize,
    p: &Vector2<f64>,
    scratch: &mut Vec<(u32, f64)>,
    out: &mut Smooth,
) {
    let r = ray(camera, p.x, p.y);
    out.len = 0;
    out.blended = blended(frame, owner, p);
    if !out.blended {
        let part = out.next();
        local_ray_into(frame, camera, scene, owner, r, true, &mut part.local);
        part.share = 1.0;
        let colour = part.local.colour;
        out.colour = colour;
        return;
    }
    weights(
        frame,
        scene.topology,
        &scene.mesh.triangles,
        owner,
        p,
        scratch,
    );
    let total: f64 = scratch.iter().map(|(_, w)| w).sum();
    let mut colour = [0.0; 3];
    for &(t, w) in scratch.iter() {
        let t = t as usize;
        let corners = scene.mesh.triangles[t].map(|v| v as usize);
        let (_, d_q, d_p) = weight_gradient(frame, corners, &frame.tri_lines[t], p);
        let share = w / total;
        let part = out.next();
        local_ray_into(frame, camera, scene, t, r, true, &mut part.local);
        for ch in 0..3 {
            colour[ch] += share * part.local.colour[ch];
        }
        part.share = share;
        part.dw_cam = std::array::from_fn(|i| {
            camera.project_jacobian(&frame.cam[corners[i]]).transpose() * (d_q[i] / total)
        });
        part.dw_dp = d_p / total;
    }
    out.colour = colour;
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The analytic weight gradient against central differences of the weight.
    #[test]
    fn weight_gradient_matches_central_differences() {
        let q = [
            Vector2::new(10.0, 10.0),
            Vector2::new(10.6, 14.0),
            Vector2::new(14.0, 10.3),
        ];
        assert!(doubled_area(&q) < 0.0, "a facing triangle");
        let mut frame = Frame::empty();
        frame.proj = q.to_vec();
        frame.smooth = true;
        let w_at = |q: &[Vector2<f64>; 3], p: &Vector2<f64>| weight(&tri_lines(q, true), p);
        let h = 1e-6;
        let mut checked = 0;
        // A grid over the triangle and its surroundings, finer than the band.
        let grid = (0..120).flat_map(|i| (0..120).map(move |j| (i, j)));
        for p in grid.map(|(i, j)| Vector2::new(9.9 + 0.0371 * i as f64, 9.9 + 0.0371 * j as f64)) {
            let lines = tri_lines(&q, true);
            let (w, d_q, d_p) = weight_gradient(&frame, [0, 1, 2], &lines, &p);
            assert!((w - w_at(&q, &p)).abs() < 1e-12);
            for axis in 0..2 {
                let mut pp = p;
                let mut pm = p;
                pp[axis] += h;
                pm[axis] -= h;
                let fd = (w_at(&q, &pp) - w_at(&q, &pm)) / (2.0 * h);
                assert!(
                    (fd - d_p[axis]).abs() < 1e-6,
                    "p {p:?} axis {axis}: {fd} vs {}",
                    d_p[axis]
                );
                for j in 0..3 {
                    let (mut qp, mut qm) = (q, q);
                    qp[j][axis] += h;
                    qm[j][axis] -= h;
                    let fd = (w_at(&qp, &p) - w_at(&qm, &p)) / (2.0 * h);
                    assert!(
                        (fd - d_q[j][axis]).abs() < 1e-6,
                        "p {p:?} corner {j} axis {axis}: {fd} vs {}",
                        d_q[j][axis]
                    );
                }
            }
            if w > 0.0 && d_p.norm() > 1e-3 {
                checked += 1;
            }
        }
        assert!(checked >= 100, "only {checked} points with a sloped weight");
    }

    #[test]
    fn weights_vanish_beyond_the_support_and_are_one_inside() {
        let q = [
            Vector2::new(0.0, 0.0),
            Vector2::new(0.0, 8.0),
            Vector2::new(8.0, 0.0),
        ];
        let l = tri_lines(&q, true);
        assert_eq!(l.chi, 1.0);
        assert_eq!(weight(&l, &Vector2::new(2.0, 2.0)), 1.0);
        // Beyond b sqrt 2 of the triangle (past an edge, and past a corner).
        assert_eq!(weight(&l, &Vector2::new(-SEAM_HALF - 1e-9, 4.0)), 0.0);
        let beyond = -(SEAM_HALF + 0.01);
        assert_eq!(weight(&l, &Vector2::new(beyond, beyond)), 0.0);
        // On an edge, away from the corners: one half.
        assert!((weight(&l, &Vector2::new(0.0, 4.0)) - 0.5).abs() < 1e-12);
        // Back-facing (clockwise in the image) triangles take no part.
        let back = [q[0], q[2], q[1]];
        assert_eq!(tri_lines(&back, true).chi, 0.0);
    }
}
