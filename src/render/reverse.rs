//! Reverse mode: the vector-Jacobian product `J^T g` of the antialiased render for an adjoint
//! image `g`, accumulated per vertex over bands of rows in parallel, then pulled back through
//! the vertex normals and the camera transform.

use nalgebra::Vector3;
use rayon::prelude::*;

use super::geometry::normal_adjoint;
use super::raster::{BAND_ROWS, NO_TRIANGLE};
use super::sh::SH_COUNT;
use super::shading::local;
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

struct Accum {
    cam: Vec<Vector3<f64>>,
    normal: Vec<Vector3<f64>>,
    lighting: [[f64; 3]; SH_COUNT],
    albedo: Vec<[f64; 3]>,
}

impl Accum {
    fn new(nv: usize, nalbedo: usize) -> Self {
        Self {
            cam: vec![Vector3::zeros(); nv],
            normal: vec![Vector3::zeros(); nv],
            lighting: [[0.0; 3]; SH_COUNT],
            albedo: vec![[0.0; 3]; nalbedo],
        }
    }

    fn add(mut self, o: Accum) -> Accum {
        for (a, b) in self.cam.iter_mut().zip(&o.cam) {
            *a += b;
        }
        for (a, b) in self.normal.iter_mut().zip(&o.normal) {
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
    let want_albedo = !albedo_params.is_empty();
    let nalbedo = if want_albedo { scene.albedo.len() } else { 0 };

    // Blends: out[T] += beta (c_S - c_T). Their colour adjoints go to the unblended pixels;
    // their weight adjoints go straight to the edge vertices.
    let mut edge_cam = vec![Vector3::zeros(); nv];
    let mut extra: Vec<(u32, [f64; 3])> = Vec::with_capacity(2 * frame.aa.len());
    for it in &frame.aa {
        let g = adjoint[it.target as usize];
        let gd: f64 = (0..3)
            .map(|c| g[c] * (it.c_source[c] - it.c_target[c]))
            .sum();
        edge_cam[it.edge[0] as usize] += it.dbeta_da * gd;
        edge_cam[it.edge[1] as usize] += it.dbeta_db * gd;
        extra.push((it.source, g.map(|v| v * it.beta)));
        extra.push((it.target, g.map(|v| -v * it.beta)));
    }
    extra.sort_by_key(|e| e.0);

    let nbands = h.div_ceil(BAND_ROWS);
    let acc = (0..nbands)
        .into_par_iter()
        .fold(
            || Accum::new(nv, nalbedo),
            |mut acc, band| {
                let y0 = band * BAND_ROWS;
                let y1 = (y0 + BAND_ROWS).min(h);
                let mut cursor = extra.partition_point(|e| (e.0 as usize) < y0 * w);
                for y in y0..y1 {
                    for x in 0..w {
                        let p = y * w + x;
                        let mut g = adjoint[p];
                        while cursor < extra.len() && extra[cursor].0 as usize == p {
                            for c in 0..3 {
                                g[c] += extra[cursor].1[c];
                            }
                            cursor += 1;
                        }
                        let id = frame.tri_id[p];
                        if id == NO_TRIANGLE || g == [0.0; 3] {
                            continue;
                        }
                        let l = local(frame, camera, scene, id as usize, x, y, true);
                        let mut bbar = [0.0; 3];
                        let mut nbar = Vector3::zeros();
                        for c in 0..3 {
                            for i in 0..3 {
                                bbar[i] += g[c] * l.k_b[c][i];
                            }
                            nbar += Vector3::from(l.k_n[c]) * g[c];
                        }
                        for i in 0..3 {
                            acc.normal[l.verts[i]] += nbar * l.b[i];
                        }
                        // b_i = m_i / S: m_bar_j = (b_bar_j - sum_i b_bar_i b_i) / S.
                        let bb: f64 = (0..3).map(|i| bbar[i] * l.b[i]).sum();
                        let cbar: [Vector3<f64>; 3] =
                            std::array::from_fn(|j| l.r * ((bbar[j] - bb) * l.inv_s));
                        // c_i = P_j x P_k: P_j_bar += P_k x c_bar, P_k_bar += c_bar x P_j.
                        for i in 0..3 {
                            let (j, k) = ((i + 1) % 3, (i + 2) % 3);
                            let (pj, pk) = (frame.cam[l.verts[j]], frame.cam[l.verts[k]]);
                            acc.cam[l.verts[j]] += pk.cross(&cbar[i]);
                            acc.cam[l.verts[k]] += cbar[i].cross(&pj);
                        }
                        if params.lighting {
                            for j in 0..SH_COUNT {
                                for c in 0..3 {
                                    acc.lighting[j][c] += g[c] * l.albedo[c] * l.transfer[j];
                                }
                            }
                        }
                        if want_albedo {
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
                }
                acc
            },
        )
        .reduce(|| Accum::new(nv, nalbedo), Accum::add);

    let rt = frame.rot.transpose();
    let mut positions: Vec<Vector3<f64>> = acc
        .cam
        .iter()
        .zip(&edge_cam)
        .map(|(a, e)| rt * (a + e))
        .collect();
    normal_adjoint(
        scene.mesh,
        &frame.normals,
        &frame.normal_len,
        &acc.normal,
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
