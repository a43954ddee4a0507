//! Per-frame geometry: camera-frame vertices, projections, smooth vertex normals (and their
//! tangents and adjoints), per-triangle setup, and the edge topology silhouettes are found with.

use std::collections::HashMap;

use facesolve_calib::PinholeCamera;
use nalgebra::{Matrix3, Vector2, Vector3};

use super::antialias::AaItem;
use super::seams::{TriLines, prepare_lines};
use super::sh::ShadePolynomial;
use super::{Albedo, RenderOptions, Scene};
use crate::mesh::TriangleMesh;

pub(crate) const NO_VERTEX: u32 = u32::MAX;

/// For each triangle edge, the vertex across it in the neighbouring triangle. Edge `e` of
/// triangle `(v0, v1, v2)` joins the two vertices other than `v_e`. Boundary and non-manifold
/// edges have no neighbour and always count as silhouettes.
#[derive(Clone, Debug)]
pub struct MeshTopology {
    pub(crate) opposite: Vec<[u32; 3]>,
    /// Triangles around each vertex (compressed rows: vertex `v`'s are
    /// `fan[fan_start[v]..fan_start[v + 1]]`), which edge smoothing draws on.
    pub(crate) fan_start: Vec<u32>,
    pub(crate) fan: Vec<u32>,
}

impl MeshTopology {
    pub fn new(triangles: &[[u32; 3]]) -> Self {
        let mut edges: HashMap<(u32, u32), Vec<(usize, usize)>> =
            HashMap::with_capacity(triangles.len() * 2);
        for (f, t) in triangles.iter().enumerate() {
            for e in 0..3 {
                let (a, b) = (t[(e + 1) % 3], t[(e + 2) % 3]);
                edges.entry((a.min(b), a.max(b))).or_default().push((f, e));
            }
        }
        let mut opposite = vec![[NO_VERTEX; 3]; triangles.len()];
        for sides in edges.values() {
            if let [(f0, e0), (f1, e1)] = sides[..] {
                opposite[f0][e0] = triangles[f1][e1];
                opposite[f1][e1] = triangles[f0][e0];
            }
        }
        let nv = triangles
            .iter()
            .flatten()
            .map(|&v| v as usize + 1)
            .max()
            .unwrap_or(0);
        let mut fan_start = vec![0u32; nv + 1];
        for &v in triangles.iter().flatten() {
            fan_start[v as usize + 1] += 1;
        }
        for v in 0..nv {
            fan_start[v + 1] += fan_start[v];
        }
        let mut fill = fan_start.clone();
        let mut fan = vec![0u32; fan_start[nv] as usize];
        for (f, t) in triangles.iter().enumerate() {
            for &v in t {
                fan[fill[v as usize] as usize] = f as u32;
                fill[v as usize] += 1;
            }
        }
        Self {
            opposite,
            fan_start,
            fan,
        }
    }

    /// The triangles that have `v` as a corner.
    pub(crate) fn fan(&self, v: u32) -> &[u32] {
        let v = v as usize;
        match (self.fan_start.get(v), self.fan_start.get(v + 1)) {
            (Some(&a), Some(&b)) => &self.fan[a as usize..b as usize],
            _ => &[],
        }
    }

    pub fn triangle_count(&self) -> usize {
        self.opposite.len()
    }
}

/// Unnormalised face normal (twice the area), counter-clockwise winding.
fn face_normal(p: &[Vector3<f64>], t: &[u32; 3]) -> Vector3<f64> {
    let a = p[t[0] as usize];
    (p[t[1] as usize] - a).cross(&(p[t[2] as usize] - a))
}

/// Area-weighted vertex normals: unit normals and the norms of the unnormalised sums.
pub(crate) fn vertex_normals(mesh: &TriangleMesh) -> (Vec<Vector3<f64>>, Vec<f64>) {
    let mut sum = vec![Vector3::zeros(); mesh.positions.len()];
    for t in &mesh.triangles {
        let n = face_normal(&mesh.positions, t);
        for &i in t {
            sum[i as usize] += n;
        }
    }
    let len: Vec<f64> = sum.iter().map(|n| n.norm()).collect();
    let unit = sum
        .iter()
        .zip(&len)
        .map(|(n, &l)| if l > 0.0 { n / l } else { Vector3::z() })
        .collect();
    (unit, len)
}

/// Tangent of the unit vertex normals along position tangent `dx`.
pub(crate) fn normal_tangents(
    mesh: &TriangleMesh,
    normals: &[Vector3<f64>],
    normal_len: &[f64],
    dx: &[Vector3<f64>],
) -> Vec<Vector3<f64>> {
    let p = &mesh.positions;
    let mut dsum = vec![Vector3::zeros(); p.len()];
    for t in &mesh.triangles {
        let [a, b, c] = t.map(|i| i as usize);
        let (dxa, dxb, dxc) = (dx[a], dx[b], dx[c]);
        if dxa == Vector3::zeros() && dxb == Vector3::zeros() && dxc == Vector3::zeros() {
            continue;
        }
        let e1 = p[b] - p[a];
        let e2 = p[c] - p[a];
        let dn = (dxb - dxa).cross(&e2) + e1.cross(&(dxc - dxa));
        for i in [a, b, c] {
            dsum[i] += dn;
        }
    }
    dsum.iter()
        .enumerate()
        .map(|(i, d)| {
            if normal_len[i] > 0.0 {
                let n = normals[i];
                (d - n * n.dot(d)) / normal_len[i]
            } else {
                Vector3::zeros()
            }
        })
        .collect()
}

/// Adjoint of `vertex_normals`: adds d loss / d positions to `grad` given d loss / d unit normals.
pub(crate) fn normal_adjoint(
    mesh: &TriangleMesh,
    normals: &[Vector3<f64>],
    normal_len: &[f64],
    normal_bar: &[Vector3<f64>],
    grad: &mut [Vector3<f64>],
) {
    let sum_bar: Vec<Vector3<f64>> = normal_bar
        .iter()
        .enumerate()
        .map(|(i, g)| {
            if normal_len[i] > 0.0 {
                let n = normals[i];
                (g - n * n.dot(g)) / normal_len[i]
            } else {
                Vector3::zeros()
            }
        })
        .collect();
    let p = &mesh.positions;
    for t in &mesh.triangles {
        let [a, b, c] = t.map(|i| i as usize);
        let nb = sum_bar[a] + sum_bar[b] + sum_bar[c];
        if nb == Vector3::zeros() {
            continue;
        }
        let e1 = p[b] - p[a];
        let e2 = p[c] - p[a];
        let e1b = e2.cross(&nb);
        let e2b = nb.cross(&e1);
        grad[b] += e1b;
        grad[c] += e2b;
        grad[a] -= e1b + e2b;
    }
}

/// Inclusive pixel rectangle `[x0, x1] x [y0, y1]`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct PixelRect {
    pub x0: usize,
    pub x1: usize,
    pub y0: usize,
    pub y1: usize,
}

impl PixelRect {
    pub fn union(self, o: PixelRect) -> PixelRect {
        PixelRect {
            x0: self.x0.min(o.x0),
            x1: self.x1.max(o.x1),
            y0: self.y0.min(o.y0),
            y1: self.y1.max(o.y1),
        }
    }

    pub fn contains_row(&self, y: usize) -> bool {
        (self.y0..=self.y1).contains(&y)
    }
}

/// Per triangle, the ray-space forms of its interpolated attributes: with `c_i` its edge
/// functions and `r` a pixel's ray, `sum_i a_i b_i = (r . sum_i a_i c_i) / (r . s)`,
/// `s = c_0 + c_1 + c_2`, so a plain render's pixel needs no per-vertex lookups
/// (`shading::colour`).
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct TriShade {
    pub s: Vector3<f64>,
    /// `sum_i n_i c_i^T`: times `r`, the unnormalised normal times `r . s`.
    pub normal: Matrix3<f64>,
    /// Per-vertex albedo: one row per channel; texture: the u and v rows (the third is zero).
    pub attr: [Vector3<f64>; 3],
}

/// Everything a render computes that its derivative passes reuse.
pub(crate) struct Frame {
    pub width: u32,
    pub height: u32,
    /// Rotation reference -> camera.
    pub rot: Matrix3<f64>,
    pub cam: Vec<Vector3<f64>>,
    pub proj: Vec<Vector2<f64>>,
    pub normals: Vec<Vector3<f64>>,
    pub normal_len: Vec<f64>,
    /// Per triangle `c_i = P_j x P_k` (cyclic): the ray-space edge functions. The
    /// perspective-correct barycentrics through ray `r` are `r . c_i / r . (c_0 + c_1 + c_2)`.
    pub tri_c: Vec<[Vector3<f64>; 3]>,
    /// Per triangle, the normal and albedo in ray-space form (plain renders).
    pub tri_shade: Vec<TriShade>,
    /// Triangle is drawn (in front of the near plane, and facing the camera when culling).
    pub tri_drawn: Vec<bool>,
    /// Bit `e` set: edge `e` of the triangle is a silhouette (no neighbour across it, or the
    /// neighbour folds to the same side of the eye-edge plane, i.e. faces away).
    pub tri_silhouette: Vec<u8>,
    pub tri_id: Vec<u32>,
    pub depth: Vec<f64>,
    /// Pixel centres any drawn triangle's bounding box reaches; outside it `tri_id` is
    /// `NO_TRIANGLE` and `depth` infinite. `None`: nothing drawn.
    pub covered: Option<PixelRect>,
    pub aa: Vec<AaItem>,
    /// Pixels the blends write; `None` without blends.
    pub aa_rect: Option<PixelRect>,
    /// Per triangle, the lines of its edge-smoothing weight (`seams.rs`).
    pub tri_lines: Vec<TriLines>,
    /// Edge smoothing is on (`RenderOptions::smooth_seams`).
    pub smooth: bool,
    /// The scene's lighting, folded into one quadratic per channel (every shading pass).
    pub shade: ShadePolynomial,
}

impl Frame {
    pub fn empty() -> Self {
        Self {
            width: 0,
            height: 0,
            rot: Matrix3::identity(),
            cam: Vec::new(),
            proj: Vec::new(),
            normals: Vec::new(),
            normal_len: Vec::new(),
            tri_c: Vec::new(),
            tri_shade: Vec::new(),
            tri_drawn: Vec::new(),
            tri_silhouette: Vec::new(),
            tri_id: Vec::new(),
            depth: Vec::new(),
            covered: None,
            aa: Vec::new(),
            aa_rect: None,
            tri_lines: Vec::new(),
            smooth: false,
            shade: ShadePolynomial::default(),
        }
    }

    /// Per-vertex and per-triangle setup, reusing this frame's allocations. The pixel buffers
    /// are sized here and cleared by the rasterizer.
    pub fn prepare(&mut self, camera: &PinholeCamera, options: &RenderOptions, scene: &Scene) {
        let mesh = scene.mesh;
        let rt = camera.rt_cam_ref;
        let resized = self.width != camera.width || self.height != camera.height;
        self.width = camera.width;
        self.height = camera.height;
        self.rot = rt.matrix();
        self.cam.clear();
        self.cam.extend(mesh.positions.iter().map(|x| rt.apply(x)));
        self.proj.clear();
        self.proj.extend(self.cam.iter().map(|p| {
            if p.z > 0.0 {
                camera.project(p)
            } else {
                Vector2::new(f64::NAN, f64::NAN)
            }
        }));
        let (normals, normal_len) = vertex_normals(mesh);
        self.normals = normals;
        self.normal_len = normal_len;
        self.tri_c.clear();
        self.tri_shade.clear();
        self.tri_drawn.clear();
        self.tri_silhouette.clear();
        for (f, t) in mesh.triangles.iter().enumerate() {
            let p = t.map(|i| self.cam[i as usize]);
            let [a, b, c] = p;
            let cs = [b.cross(&c), c.cross(&a), a.cross(&b)];
            // Facing the camera: the eye (origin) is on the outer side, a . N < 0.
            let facing = a.dot(&(cs[0] + cs[1] + cs[2])) < 0.0;
            let in_front = a.z > options.near && b.z > options.near && c.z > options.near;
            self.tri_drawn
                .push(in_front && (facing || !options.cull_back_faces));
            let v = t.map(|i| i as usize);
            let attr = match &scene.albedo {
                Albedo::PerVertex(colours) => std::array::from_fn(|ch| {
                    (0..3)
                        .map(|i| cs[i] * colours[v[i]][ch])
                        .sum::<Vector3<f64>>()
                }),
                Albedo::Texture(_) => {
                    let uvs = mesh.uvs.as_ref().expect("validated: texture needs UVs");
                    let row = |k: usize| (0..3).map(|i| cs[i] * uvs[v[i]][k]).sum::<Vector3<f64>>();
                    [row(0), row(1), Vector3::zeros()]
                }
            };
            self.tri_shade.push(TriShade {
                s: cs[0] + cs[1] + cs[2],
                normal: (0..3)
                    .map(|i| self.normals[v[i]] * cs[i].transpose())
                    .sum::<Matrix3<f64>>(),
                attr,
            });
            self.tri_c.push(cs);
            let mut mask = 0u8;
            for e in 0..3 {
                let opp = scene.topology.opposite[f][e];
                let silhouette = opp == NO_VERTEX || {
                    // det(P_a, P_b, X) = X . (P_a x P_b) = X . c_e for edge e = (a, b).
                    let (pa, pb) = (p[(e + 1) % 3], p[(e + 2) % 3]);
                    let plane = pa.cross(&pb);
                    plane.dot(&p[e]) * plane.dot(&self.cam[opp as usize]) >= 0.0
                };
                mask |= (silhouette as u8) << e;
            }
            self.tri_silhouette.push(mask);
        }
        self.smooth = options.smooth_seams;
        self.shade = ShadePolynomial::new(scene.lighting);
        let mut lines = std::mem::take(&mut self.tri_lines);
        prepare_lines(self, &mesh.triangles, &mut lines);
        self.tri_lines = lines;
        let npix = camera.width as usize * camera.height as usize;
        // The rasterizer clears only the previous frame's `covered` rectangle, so a new size
        // starts from clean buffers.
        if resized || self.tri_id.len() != npix || self.depth.len() != npix {
            self.tri_id.clear();
            self.tri_id.resize(npix, super::raster::NO_TRIANGLE);
            self.depth.clear();
            self.depth.resize(npix, f64::INFINITY);
            self.covered = None;
        }
        self.aa.clear();
        self.aa_rect = None;
    }

    /// The pixels a render may have drawn or blended: outside it, tangents and adjoints vanish.
    pub fn touched(&self) -> Option<PixelRect> {
        match (self.covered, self.aa_rect) {
            (Some(a), Some(b)) => Some(a.union(b)),
            (a, b) => a.or(b),
        }
    }
}

/// Ray direction through pixel `(x, y)` with unit z.
#[inline]
pub(crate) fn ray(camera: &PinholeCamera, x: f64, y: f64) -> Vector3<f64> {
    Vector3::new(
        (x - camera.cx) / camera.fx,
        (y - camera.cy) / camera.fy,
        1.0,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::primitives;

    #[test]
    fn normal_tangent_and_adjoint_match_finite_differences() {
        let mesh = primitives::bumpy_sphere(0.1, 12, 16, 0.2);
        let dx: Vec<Vector3<f64>> = (0..mesh.positions.len())
            .map(|i| Vector3::new((i as f64).sin(), (i as f64 * 0.7).cos(), 0.3))
            .collect();
        let (n, len) = vertex_normals(&mesh);
        let dn = normal_tangents(&mesh, &n, &len, &dx);
        let h = 1e-7;
        let shifted = |s: f64| {
            let mut m = mesh.clone();
            for (p, d) in m.positions.iter_mut().zip(&dx) {
                *p += d * s;
            }
            vertex_normals(&m).0
        };
        let (np, nm) = (shifted(h), shifted(-h));
        for i in 0..n.len() {
            let fd = (np[i] - nm[i]) / (2.0 * h);
            assert!((fd - dn[i]).norm() < 1e-5 * (1.0 + fd.norm()), "vertex {i}");
        }
        // Dot-product test of the adjoint.
        let nbar: Vec<Vector3<f64>> = (0..n.len())
            .map(|i| Vector3::new(0.3, (i as f64).cos(), -0.2))
            .collect();
        let mut g = vec![Vector3::zeros(); n.len()];
        normal_adjoint(&mesh, &n, &len, &nbar, &mut g);
        let lhs: f64 = dn.iter().zip(&nbar).map(|(a, b)| a.dot(b)).sum();
        let rhs: f64 = g.iter().zip(&dx).map(|(a, b)| a.dot(b)).sum();
        assert!(
            (lhs - rhs).abs() < 1e-10 * lhs.abs().max(1.0),
            "{lhs} {rhs}"
        );
    }

    #[test]
    fn topology_finds_neighbours_and_boundaries() {
        let quad = primitives::quad(1.0, 1.0, 1, 1);
        let t = MeshTopology::new(&quad.triangles);
        let boundary = t
            .opposite
            .iter()
            .flatten()
            .filter(|&&v| v == NO_VERTEX)
            .count();
        assert_eq!(boundary, 4);
        let sphere = primitives::uv_sphere(1.0, 8, 12);
        let t = MeshTopology::new(&sphere.triangles);
        assert!(t.opposite.iter().flatten().all(|&v| v != NO_VERTEX));
    }
}
