//! Reverse mode: the vector-Jacobian product `J^T g` of the antialiased render for an adjoint
//! image `g`, accumulated per vertex over bands of rows in parallel, then pulled back through
//! the vertex normals and the camera transform.

use nalgebra::{Vector2, Vector3};
use rayon::prelude::*;

use super::antialias::{source_point_jacobians, source_shading};
use super::geometry::normal_adjoint;
use super::raster::{BAND_ROWS, NO_TRIANGLE};
use super::seams::{Smooth, smooth_shading};
use super::sh::SH_COUNT;
use super::shading::{Local, TRI_INPUTS};
use super::{Albedo, AlbedoParam, ParameterSet, Render, Renderer, Scene};

#[derive(Clone, Debug)]
pub struct Gradient {
    /// Parameter names, in `ParameterSet` order (as `TangentImages::names`).
    pub names: Vec<String>,
    pub values: Vec<f64>,
    /// d loss / d reference-frame vertex positions.
    pub positions: Vec<Vector3<f64>>,
    /// d loss / d SH coefficients, `[j][channel]`.
    pub lighting: [[f64; 3]; SH_COUNT],
    /// d loss / d every albedo entry, when any albedo parameter was asked for (else empty).
    pub albedo: Vec<[f64; 3]>,
}

/// Adjoints summed over a band: per triangle, of its tangent inputs (`shading::jacobian`),
/// which are pulled back to vertices once per triangle rather than once per pixel.
struct Accum {
    tri: Vec<[f64; TRI_INPUTS]>,
    /// d loss / d camera-frame vertex positions, from blends' nearest edge points.
    cam: Vec<Vector3<f64>>,
    lighting: [[f64; 3]; SH_COUNT],
    albedo: Vec<[f64; 3]>,
}

impl Accum {
    fn new(ntri: usize, nv: usize, nalbedo: usize) -> Self {
        Self {
            tri: vec![[0.0; TRI_INPUTS]; ntri],
            cam: vec![Vector3::zeros(); nv],
            lighting: [[0.0; 3]; SH_COUNT],
            albedo: vec![[0.0; 3]; nalbedo],
        }
    }

    fn add(mut self, o: Accum) -> Accum {
        for (a, b) in self.tri.iter_mut().zip(&o.tri) {
            for (x, y) in a.iter_mut().zip(b) {
                *x += y;
            }
        }
        for (a, b) in self.cam.iter_mut().zip(&o.cam) {
            *a += b;
        }
        for (a, b) in self.lighting.iter_mut().zip(&o.lighting) {
            for c in 0..3 {
                a[c] += b[c];
            }
        }
        for (a, b) in self.albedo.iter_mut().zip(&o.albedo) {
            for c in 0..3 {
                a[c] += b[c];
            }
        }
        self
    }
}

/// Adds `sum_ch g[ch] * shading::jacobian(l)[ch]` to `xb`, without forming the Jacobian.
#[inline]
fn accumulate(l: &Local, g: &[f64; 3], xb: &mut [f64; TRI_INPUTS]) {
    let mut w = [0.0; 3];
    let mut kn = [0.0; 3];
    for ch in 0..3 {
        let kb = &l.k_b[ch];
        let kbb = kb[0] * l.b[0] + kb[1] * l.b[1] + kb[2] * l.b[2];
        for i in 0..3 {
            w[i] += g[ch] * (kb[i] - kbb);
            kn[i] += g[ch] * l.k_n[ch][i];
        }
    }
    for i in 0..3 {
        let wi = w[i] * l.inv_s;
        xb[3 * i] += wi * l.r.x;
        xb[3 * i + 1] += wi * l.r.y;
        xb[3 * i + 2] += wi * l.r.z;
        xb[9 + i] += kn[i];
        xb[12 + i] += kn[i] * l.b[1];
        xb[15 + i] += kn[i] * l.b[2];
    }
}

/// Adds the adjoint `g` of the colour shaded by `l` to the triangle, lighting and albedo sums.
fn add_shaded(
    acc: &mut Accum,
    l: &Local,
    g: &[f64; 3],
    lighting: bool,
    scene: &Scene,
    albedo: bool,
) {
    accumulate(l, g, &mut acc.tri[l.tri]);
    if lighting {
        for j in 0..SH_COUNT {
            for c in 0..3 {
                acc.lighting[j][c] += g[c] * l.albedo[c] * l.transfer[j];
            }
        }
    }
    if albedo {
        let gs: [f64; 3] = std::array::from_fn(|c| g[c] * l.shade[c]);
        match scene.albedo {
            Albedo::PerVertex(_) => {
                for i in 0..3 {
                    for c in 0..3 {
                        acc.albedo[l.verts[i]][c] += gs[c] * l.b[i];
                    }
                }
            }
            Albedo::Texture(_) => {
                for k in 0..4 {
                    let t = l.footprint.texel[k] as usize;
                    for c in 0..3 {
                        acc.albedo[t][c] += gs[c] * l.footprint.weight[k];
                    }
                }
            }
        }
    }
}

/// Adds the adjoint `g` of a smoothed colour: each part's shading takes its share, and the
/// weights' motion goes to the parts' corners.
fn add_smooth(
    acc: &mut Accum,
    sm: &Smooth,
    g: &[f64; 3],
    lighting: bool,
    scene: &Scene,
    albedo: bool,
) {
    for part in sm.parts() {
        let gs = g.map(|v| v * part.share);
        add_shaded(acc, &part.local, &gs, lighting, scene, albedo);
        if sm.blended {
            let gd: f64 = (0..3)
                .map(|c| g[c] * (part.local.colour[c] - sm.colour[c]))
                .sum();
            for i in 0..3 {
                acc.cam[part.local.verts[i]] += part.dw_cam[i] * gd;
            }
        }
    }
}

pub(crate) fn vjp(
    renderer: &Renderer,
    scene: &Scene,
    render: &Render,
    params: &ParameterSet,
    albedo_params: &[AlbedoParam],
    adjoint: &[[f64; 3]],
) -> Gradient {
    let frame = &render.frame;
    let camera = &renderer.camera;
    let (w, h) = (frame.width as usize, frame.height as usize);
    let nv = scene.mesh.positions.len();
    let ntri = scene.mesh.triangles.len();
    let want_albedo = !albedo_params.is_empty();
    let nalbedo = if want_albedo { scene.albedo.len() } else { 0 };

    // Blends: out[T] += beta (c_S - c_T). Their weight adjoints go straight to the edge
    // vertices; the source colour's is taken at the nearest edge point (antialias.rs).
    let mut edge_cam = vec![Vector3::zeros(); nv];
    for it in &frame.aa {
        let g = adjoint[it.target as usize];
        let gd: f64 = (0..3)
            .map(|c| g[c] * (it.c_source[c] - it.c_target[c]))
            .sum();
        edge_cam[it.edge[0] as usize] += it.dbeta_da * gd;
        edge_cam[it.edge[1] as usize] += it.dbeta_db * gd;
    }

    let nbands = h.div_ceil(BAND_ROWS);
    // Few folds: each holds per-triangle sums that the reduction adds up.
    let acc = (0..nbands)
        .into_par_iter()
        .with_min_len(nbands.div_ceil(8).max(1))
        .fold(
            || Accum::new(ntri, nv, nalbedo),
            |mut acc, band| {
                let mut scratch = Vec::new();
                let mut sm = Smooth::default();
                let y0 = band * BAND_ROWS;
                let y1 = (y0 + BAND_ROWS).min(h);
                // Only pixels seeing a triangle have colour adjoints to pass on, and they lie
                // in the drawn rectangle. A blend leaves its target's own colour the weight
                // 1 - beta.
                let aa = &frame.aa;
                let rows = match frame.covered {
                    Some(r) => (y0.max(r.y0)..y1.min(r.y1 + 1), r.x0..r.x1 + 1),
                    None => (0..0, 0..0),
                };
                for y in rows.0 {
                    let xs = rows.1.clone();
                    let mut cursor =
                        aa.partition_point(|it| (it.target as usize) < y * w + xs.start);
                    for x in xs {
                        let p = y * w + x;
                        let g0 = adjoint[p];
                        let mut g = g0;
                        while cursor < aa.len() && aa[cursor].target as usize == p {
                            for c in 0..3 {
                                g[c] -= aa[cursor].beta * g0[c];
                            }
                            cursor += 1;
                        }
                        let id = frame.tri_id[p];
                        if id == NO_TRIANGLE || g == [0.0; 3] {
                            continue;
                        }
                        let px = Vector2::new(x as f64, y as f64);
                        smooth_shading(
                            frame,
                            camera,
                            scene,
                            id as usize,
                            &px,
                            &mut scratch,
                            &mut sm,
                        );
                        add_smooth(&mut acc, &sm, &g, params.lighting, scene, want_albedo);
                    }
                }
                let a = frame.aa.partition_point(|it| (it.target as usize) < y0 * w);
                let b = frame.aa.partition_point(|it| (it.target as usize) < y1 * w);
                for it in &frame.aa[a..b] {
                    let g = adjoint[it.target as usize].map(|v| v * it.beta);
                    if g == [0.0; 3] || it.source_tri == NO_TRIANGLE {
                        continue;
                    }
                    source_shading(frame, camera, scene, it, &mut scratch, &mut sm);
                    add_smooth(&mut acc, &sm, &g, params.lighting, scene, want_albedo);
                    let [ja, jb] = source_point_jacobians(frame, camera, it, &sm);
                    let gv = Vector3::from(g);
                    acc.cam[it.edge[0] as usize] += ja.transpose() * gv;
                    acc.cam[it.edge[1] as usize] += jb.transpose() * gv;
                }
                acc
            },
        )
        .reduce(|| Accum::new(ntri, nv, nalbedo), Accum::add);

    // Triangle input adjoints to camera-frame positions and unit vertex normals:
    // dc_i = dP_j x P_k + P_j x dP_k, so P_j_bar += P_k x c_bar_i and P_k_bar += c_bar_i x P_j.
    let mut cam_bar = edge_cam;
    for (a, b) in cam_bar.iter_mut().zip(&acc.cam) {
        *a += b;
    }
    let mut normal_bar = vec![Vector3::zeros(); nv];
    for (t, xb) in scene.mesh.triangles.iter().zip(&acc.tri) {
        if xb.iter().all(|v| *v == 0.0) {
            continue;
        }
        let v = t.map(|i| i as usize);
        for i in 0..3 {
            let (j, k) = ((i + 1) % 3, (i + 2) % 3);
            let cb = Vector3::new(xb[3 * i], xb[3 * i + 1], xb[3 * i + 2]);
            let (pj, pk) = (frame.cam[v[j]], frame.cam[v[k]]);
            cam_bar[v[j]] += pk.cross(&cb);
            cam_bar[v[k]] += cb.cross(&pj);
        }
        let na = Vector3::new(xb[9], xb[10], xb[11]);
        let nb = Vector3::new(xb[12], xb[13], xb[14]);
        let nc = Vector3::new(xb[15], xb[16], xb[17]);
        normal_bar[v[0]] += na - nb - nc;
        normal_bar[v[1]] += nb;
        normal_bar[v[2]] += nc;
    }

    let rt = frame.rot.transpose();
    let mut positions: Vec<Vector3<f64>> = cam_bar.iter().map(|a| rt * a).collect();
    normal_adjoint(
        scene.mesh,
        &frame.normals,
        &frame.normal_len,
        &normal_bar,
        &mut positions,
    );

    let mut values = Vec::new();
    if let Some(t) = params.vertex {
        for tk in &t.tangents {
            values.push(tk.iter().zip(&positions).map(|(d, g)| d.dot(g)).sum());
        }
    }
    if params.lighting {
        for j in 0..SH_COUNT {
            for c in 0..3 {
                values.push(acc.lighting[j][c]);
            }
        }
    }
    for a in albedo_params {
        values.push(acc.albedo[a.index][a.channel]);
    }
    Gradient {
        names: params.names(albedo_params),
        values,
        positions,
        lighting: acc.lighting,
        albedo: acc.albedo,
    }
}
