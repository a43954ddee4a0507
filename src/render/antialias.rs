//! Analytic antialiasing of silhouette and self-occlusion edges by bands around them, in the
//! manner of DEODR's edge overdraw but with a Euclidean distance `d` to the edge segment. Over
//! the background the band straddles the edge with coverage `1 - smoothstep(s + 1/2)` of the
//! signed distance `s` (> 0 outside): a pixel centre outside (`d < 1/2`) is blended toward the
//! front triangle's shading at the nearest edge point `q`, one inside toward the background at
//! the pixel, both with weight `1 - smoothstep(d + 1/2)`, half and half on the edge, so
//! silhouettes are not dilated. Over a surface behind the edge (self-occlusion) only the
//! outside is blended, toward the front triangle at `q` with weight `1 - smoothstep(d)` over
//! `d < 1`. Over all silhouette edges the nearest one wins. The image is continuous in the
//! vertices (also where consecutive edges meet, since they share the vertex and its shading).
//! "Shading at `q`" is the surface's colour there blended across interior edges (`seams.rs`),
//! as the pixels just inside the edge are.
//! docs/conventions.md, "Rendering", states the rule.

use facesolve_calib::PinholeCamera;
use nalgebra::{Matrix2, Matrix3, Matrix3x2, Vector2, Vector3};
use rayon::prelude::*;

use super::geometry::{Frame, PixelRect, ray};
use super::raster::NO_TRIANGLE;
use super::seams::{Smooth, smooth_colour, smooth_shading};
use super::shading::Local;
use super::{Background, RgbImage, Scene};

/// One blend: `image[target] += beta * (c_source - c_target)`, with `c_target` the unblended
/// colour and `c_source` the front triangle's shading at `q` (outer pixels), or the colour
/// behind the front triangle at the pixel, the background (inner pixels).
#[derive(Clone, Copy, Debug)]
pub(crate) struct AaItem {
    pub target: u32,
    /// The triangle shading `c_source`: the front triangle owning the silhouette edge (outer
    /// pixels), or `NO_TRIANGLE` for the background (inner pixels).
    pub source_tri: u32,
    /// Vertices `a`, `b` of the silhouette edge.
    pub edge: [u32; 2],
    /// Position of the nearest edge point `q = a + lambda (b - a)` (pixels), `lambda` in [0, 1].
    pub lambda: f64,
    /// The nearest point is strictly inside the segment (else it is an end vertex).
    pub interior: bool,
    pub beta: f64,
    /// d beta / d (camera-frame position of edge vertex a or b).
    pub dbeta_da: Vector3<f64>,
    pub dbeta_db: Vector3<f64>,
    pub c_target: [f64; 3],
    pub c_source: [f64; 3],
}

/// A silhouette edge of a drawn triangle, in pixels.
struct Segment {
    tri: u32,
    a: u32,
    b: u32,
    third: u32,
}

/// Nearest point of segment `[a, b]` to `p`: `(lambda, interior, distance)`.
fn nearest(p: &Vector2<f64>, a: &Vector2<f64>, b: &Vector2<f64>) -> (f64, bool, f64) {
    let e = b - a;
    let l2 = e.norm_squared();
    let t = if l2 > 0.0 { (p - a).dot(&e) / l2 } else { 0.0 };
    let (lambda, interior) = if t <= 0.0 {
        (0.0, false)
    } else if t >= 1.0 {
        (1.0, false)
    } else {
        (t, true)
    };
    (lambda, interior, (p - (a + e * lambda)).norm())
}

/// A candidate blend of one pixel by one silhouette edge.
#[derive(Clone, Copy)]
struct Cand {
    target: u32,
    d: f64,
    seg: u32,
    lambda: f64,
    interior: bool,
    /// What the blend moves toward: the edge triangle at `q` from a pixel seeing the background
    /// (`OUTER`) or a surface (`OCCLUDED`), or from an inner pixel the background
    /// (`NO_TRIANGLE`).
    source: u32,
}

const OUTER: u32 = u32::MAX - 1;
const OCCLUDED: u32 = u32::MAX - 2;

/// The band's half width (pixels).
const HALF: f64 = 0.5;

/// Weight of a blend at distance `d` from the edge, and its derivative in `d`: over the
/// background the coverage `1 - smoothstep(d + 1/2)` of a band straddling the edge; over a
/// surface `1 - smoothstep(d)`, a band of width 1 outside the edge.
fn weight(d: f64, source: u32) -> (f64, f64) {
    let v = if source == OCCLUDED { d } else { d + HALF };
    (1.0 - v * v * (3.0 - 2.0 * v), -6.0 * v * (1.0 - v))
}

/// Outward unit normal of the edge `[a, b]` in the image (away from the third vertex).
fn outward(frame: &Frame, seg_a: u32, seg_b: u32, third: u32) -> Vector2<f64> {
    let (a, b) = (frame.proj[seg_a as usize], frame.proj[seg_b as usize]);
    let e = b - a;
    let mut u = Vector2::new(e.y, -e.x);
    if u.dot(&(frame.proj[third as usize] - a)) > 0.0 {
        u = -u;
    }
    u.try_normalize(0.0).unwrap_or_else(Vector2::zeros)
}

/// Candidate blends of one silhouette edge.
fn band(frame: &Frame, triangles: &[[u32; 3]], seg: &Segment, s: u32, out: &mut Vec<Cand>) {
    let (w, h) = (frame.width as usize, frame.height as usize);
    let (a, b) = (frame.proj[seg.a as usize], frame.proj[seg.b as usize]);
    let (za, zb) = (frame.cam[seg.a as usize].z, frame.cam[seg.b as usize].z);
    let x0 = (a.x.min(b.x) - 1.0).ceil().max(0.0);
    let x1 = (a.x.max(b.x) + 1.0).floor().min(w as f64 - 1.0);
    let y0 = (a.y.min(b.y) - 1.0).ceil().max(0.0);
    let y1 = (a.y.max(b.y) + 1.0).floor().min(h as f64 - 1.0);
    if x0 > x1 || y0 > y1 {
        return;
    }
    // The front surface next to the edge: the triangle itself and the fans of its end vertices.
    let front = |id: u32| {
        id == seg.tri
            || triangles[id as usize]
                .iter()
                .any(|&v| v == seg.a || v == seg.b)
    };
    let n_out = outward(frame, seg.a, seg.b, seg.third);
    for y in y0 as usize..=y1 as usize {
        for x in x0 as usize..=x1 as usize {
            let p = Vector2::new(x as f64, y as f64);
            let (lambda, interior, d) = nearest(&p, &a, &b);
            if d >= 1.0 {
                continue;
            }
            let i = y * w + x;
            let id = frame.tri_id[i];
            // Perspective-correct depth of q: 1/z is linear along the projected edge.
            let zq = 1.0 / ((1.0 - lambda) / za + lambda / zb);
            let source = if id == NO_TRIANGLE {
                if d >= HALF {
                    continue;
                }
                OUTER
            } else if !front(id) {
                if frame.depth[i] <= zq {
                    continue;
                }
                OCCLUDED
            } else {
                if d >= HALF {
                    continue;
                }
                // An inner pixel: what lies behind the front triangle here is what the pixel a
                // pixel across the edge shows. Only the background is blended in: the triangle
                // shown across switches as the edge moves, and with it its extended shading.
                let q = a + (b - a) * lambda;
                let dir = if d > 1e-9 { (q - p) / d } else { n_out };
                let c = q + dir;
                let (cx, cy) = (c.x.round(), c.y.round());
                if cx < 0.0 || cy < 0.0 || cx > w as f64 - 1.0 || cy > h as f64 - 1.0 {
                    NO_TRIANGLE
                } else {
                    let j = cy as usize * w + cx as usize;
                    if frame.tri_id[j] != NO_TRIANGLE {
                        continue;
                    }
                    NO_TRIANGLE
                }
            };
            out.push(Cand {
                target: i as u32,
                d,
                seg: s,
                lambda,
                interior,
                source,
            });
        }
    }
}

/// The unit direction from `q` to the pixel centre `p`: the direction in which `d` grows
/// (the outward normal, or the inward one for an inner pixel, when `p` is on the edge).
fn away(n_out: Vector2<f64>, inner: bool, p: &Vector2<f64>, q: &Vector2<f64>) -> Vector2<f64> {
    let d = p - q;
    let n = d.norm();
    if n > 1e-12 {
        d / n
    } else if inner {
        -n_out
    } else {
        n_out
    }
}

/// All blends of a frame, sorted by target pixel, and the rectangle of their targets.
pub(crate) fn find_edges(
    frame: &Frame,
    camera: &PinholeCamera,
    scene: &Scene,
    image: &RgbImage,
) -> (Vec<AaItem>, Option<PixelRect>) {
    let w = frame.width as usize;
    let segments: Vec<Segment> = scene
        .mesh
        .triangles
        .iter()
        .enumerate()
        .filter(|(f, _)| frame.tri_drawn[*f] && frame.tri_silhouette[*f] != 0)
        .flat_map(|(f, t)| {
            let mask = frame.tri_silhouette[f];
            (0..3)
                .filter(move |e| mask & (1 << e) != 0)
                .map(move |e| Segment {
                    tri: f as u32,
                    a: t[(e + 1) % 3],
                    b: t[(e + 2) % 3],
                    third: t[e],
                })
        })
        .filter(|s| {
            frame.proj[s.a as usize].iter().all(|v| v.is_finite())
                && frame.proj[s.b as usize].iter().all(|v| v.is_finite())
        })
        .collect();
    let mut cands: Vec<Cand> = segments
        .par_iter()
        .enumerate()
        .fold(Vec::new, |mut out, (s, seg)| {
            band(frame, &scene.mesh.triangles, seg, s as u32, &mut out);
            out
        })
        .flatten()
        .collect();
    // Per pixel the nearest edge (ties: the lower edge index, for determinism).
    cands.par_sort_unstable_by(|x, y| {
        (x.target, x.d, x.seg)
            .partial_cmp(&(y.target, y.d, y.seg))
            .unwrap_or(std::cmp::Ordering::Equal)
    });
    cands.dedup_by_key(|c| c.target);
    let mut rect: Option<PixelRect> = None;
    for c in &cands {
        let (x, y) = (c.target as usize % w, c.target as usize / w);
        let r = PixelRect {
            x0: x,
            x1: x,
            y0: y,
            y1: y,
        };
        rect = Some(rect.map_or(r, |q| q.union(r)));
    }
    let items = cands
        .par_iter()
        .map_init(Vec::new, |scratch, c| {
            let seg = &segments[c.seg as usize];
            let t = c.target as usize;
            let p = Vector2::new((t % w) as f64, (t / w) as f64);
            let (pa, pb) = (frame.proj[seg.a as usize], frame.proj[seg.b as usize]);
            let q = pa + (pb - pa) * c.lambda;
            let inner = c.source == NO_TRIANGLE;
            let u = away(outward(frame, seg.a, seg.b, seg.third), inner, &p, &q);
            // d = |p - q| with q nearest: by the envelope theorem dd = -u . ((1 - l) da + l db).
            // The weight is flat where the band ends, so the image is also differentiable where
            // a pixel centre leaves the band; at d = 0 both sides blend half and half.
            let (beta, dbeta_dd) = weight(c.d, c.source);
            let ja = camera.project_jacobian(&frame.cam[seg.a as usize]);
            let jb = camera.project_jacobian(&frame.cam[seg.b as usize]);
            let (source_tri, c_source) = if inner {
                let bg = match scene.background {
                    Background::Colour(c) => *c,
                    Background::Image(img) => img.pixels[t],
                };
                (NO_TRIANGLE, bg)
            } else {
                let r = ray(camera, q.x, q.y);
                let c = smooth_colour(frame, scene, seg.tri as usize, &q, r, scratch);
                (seg.tri, c)
            };
            AaItem {
                target: c.target,
                source_tri,
                edge: [seg.a, seg.b],
                lambda: c.lambda,
                interior: c.interior,
                beta,
                dbeta_da: ja.transpose() * (u * (-dbeta_dd * (1.0 - c.lambda))),
                dbeta_db: jb.transpose() * (u * (-dbeta_dd * c.lambda)),
                c_target: image.pixels[t],
                c_source,
            }
        })
        .collect();
    (items, rect)
}

/// The nearest edge point of a blend with a triangle source, in pixels.
fn source_point(frame: &Frame, it: &AaItem) -> Vector2<f64> {
    let (pa, pb) = (
        frame.proj[it.edge[0] as usize],
        frame.proj[it.edge[1] as usize],
    );
    pa + (pb - pa) * it.lambda
}

/// The source surface's smoothed shading, with derivatives, at the blend's nearest edge point:
/// what forward and reverse mode differentiate `c_source` through. Not for background sources.
pub(crate) fn source_shading(
    frame: &Frame,
    camera: &PinholeCamera,
    scene: &Scene,
    it: &AaItem,
    scratch: &mut Vec<(u32, f64)>,
    out: &mut Smooth,
) {
    let q = source_point(frame, it);
    smooth_shading(
        frame,
        camera,
        scene,
        it.source_tri as usize,
        &q,
        scratch,
        out,
    );
}

/// d colour / d (pixel point) of one triangle's shading `l` through the barycentrics of the ray
/// through the point: db_i/dq_x = (c_i.x - b_i S.x) / (fx S'), S' = r . S; likewise y.
fn colour_point_jacobian(frame: &Frame, camera: &PinholeCamera, l: &Local) -> Matrix3x2<f64> {
    let c = &frame.tri_c[l.tri];
    let s = c[0] + c[1] + c[2];
    let mut dc_dq = Matrix3x2::<f64>::zeros();
    for i in 0..3 {
        let dbx = (c[i].x - l.b[i] * s.x) * l.inv_s / camera.fx;
        let dby = (c[i].y - l.b[i] * s.y) * l.inv_s / camera.fy;
        for ch in 0..3 {
            dc_dq[(ch, 0)] += l.k_b[ch][i] * dbx;
            dc_dq[(ch, 1)] += l.k_b[ch][i] * dby;
        }
    }
    dc_dq
}

/// d c_source / d (camera-frame positions of edge vertices a and b) through the motion of the
/// nearest point q, with `sm` the source's smoothed shading at q (with derivatives).
pub(crate) fn source_point_jacobians(
    frame: &Frame,
    camera: &PinholeCamera,
    it: &AaItem,
    sm: &Smooth,
) -> [Matrix3<f64>; 2] {
    let w = frame.width as usize;
    let t = it.target as usize;
    let p = Vector2::new((t % w) as f64, (t / w) as f64);
    let (a, b) = (
        frame.proj[it.edge[0] as usize],
        frame.proj[it.edge[1] as usize],
    );
    let lam = it.lambda;
    // dq / d(pixel a), dq / d(pixel b).
    let (dqa, dqb) = if it.interior {
        let e = b - a;
        let l2 = e.norm_squared();
        let ga = (e * (2.0 * lam - 1.0) - (p - a)) / l2;
        let gb = ((p - a) - e * (2.0 * lam)) / l2;
        (
            Matrix2::identity() * (1.0 - lam) + e * ga.transpose(),
            Matrix2::identity() * lam + e * gb.transpose(),
        )
    } else if lam == 0.0 {
        (Matrix2::identity(), Matrix2::zeros())
    } else {
        (Matrix2::zeros(), Matrix2::identity())
    };
    // The point moves every part's shading and, when blended, the weights.
    let mut dc_dq = Matrix3x2::<f64>::zeros();
    for part in sm.parts() {
        dc_dq += colour_point_jacobian(frame, camera, &part.local) * part.share;
        if sm.blended {
            let dc = Vector3::from(std::array::from_fn(|ch| {
                part.local.colour[ch] - sm.colour[ch]
            }));
            dc_dq += dc * part.dw_dp.transpose();
        }
    }
    let ja = camera.project_jacobian(&frame.cam[it.edge[0] as usize]);
    let jb = camera.project_jacobian(&frame.cam[it.edge[1] as usize]);
    [dc_dq * dqa * ja, dc_dq * dqb * jb]
}

pub(crate) fn apply(items: &[AaItem], image: &mut RgbImage) {
    for it in items {
        let px = &mut image.pixels[it.target as usize];
        for c in 0..3 {
            px[c] += it.beta * (it.c_source[c] - it.c_target[c]);
        }
    }
}
