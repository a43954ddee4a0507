//! Forward mode: tangent images dF/dp for vertex-tangent, lighting and albedo parameters,
//! stored sparsely. Each pixel's local Jacobians are built once and contracted with every
//! parameter's tangent; per-triangle tangent setup is cached along the scanline.

use std::collections::HashMap;

use nalgebra::Vector3;
use rayon::prelude::*;

use super::antialias::AaItem;
use super::geometry::{Frame, normal_tangents};
use super::raster::{BAND_ROWS, NO_TRIANGLE};
use super::sh::SH_COUNT;
use super::shading::{Local, local};
use super::sparse::SparseImage;
use super::{Albedo, AlbedoParam, ParameterSet, Render, Renderer, Scene};

/// One sparse tangent image per parameter, in `ParameterSet` order.
#[derive(Clone, Debug)]
pub struct TangentImages {
    pub names: Vec<String>,
    pub images: Vec<SparseImage>,
}

impl TangentImages {
    pub fn get(&self, name: &str) -> Option<&SparseImage> {
        self.names
            .iter()
            .position(|n| n == name)
            .map(|i| &self.images[i])
    }

    /// Heap bytes held by the tangent images.
    pub fn bytes(&self) -> usize {
        self.images.iter().map(SparseImage::bytes).sum()
    }
}

/// A vertex parameter's tangents: camera-frame positions and reference-frame unit normals.
struct VertexParam {
    dcam: Vec<Vector3<f64>>,
    dnormal: Vec<Vector3<f64>>,
}

/// Triangle-level tangent setup of one vertex parameter.
#[derive(Clone, Copy, Default)]
struct TriParam {
    touched: bool,
    /// Tangents of the edge functions `c_i = P_j x P_k`.
    dc: [Vector3<f64>; 3],
    /// Normal tangent interpolation: dn_a + b1 (dn_b - dn_a) + b2 (dn_c - dn_a).
    dn: [Vector3<f64>; 3],
}

fn tri_param(frame: &Frame, verts: [usize; 3], vp: &VertexParam) -> TriParam {
    let dp = verts.map(|v| vp.dcam[v]);
    let dn = verts.map(|v| vp.dnormal[v]);
    let zero = Vector3::zeros();
    if dp.iter().chain(&dn).all(|d| *d == zero) {
        return TriParam::default();
    }
    let p = verts.map(|v| frame.cam[v]);
    let dc = std::array::from_fn(|i| {
        let (j, k) = ((i + 1) % 3, (i + 2) % 3);
        dp[j].cross(&p[k]) + p[j].cross(&dp[k])
    });
    TriParam {
        touched: true,
        dc,
        dn: [dn[0], dn[1] - dn[0], dn[2] - dn[0]],
    }
}

/// Colour tangent of the unblended pixel for a vertex parameter.
#[inline]
fn vertex_base(l: &Local, tp: &TriParam) -> [f64; 3] {
    let dm = [l.r.dot(&tp.dc[0]), l.r.dot(&tp.dc[1]), l.r.dot(&tp.dc[2])];
    let ds = dm[0] + dm[1] + dm[2];
    let db = std::array::from_fn::<f64, 3, _>(|i| (dm[i] - l.b[i] * ds) * l.inv_s);
    let dn = tp.dn[0] + tp.dn[1] * l.b[1] + tp.dn[2] * l.b[2];
    std::array::from_fn(|ch| {
        let kb = &l.k_b[ch];
        let kn = &l.k_n[ch];
        kb[0] * db[0] + kb[1] * db[1] + kb[2] * db[2] + kn[0] * dn.x + kn[1] * dn.y + kn[2] * dn.z
    })
}

/// Colour tangent of the unblended pixel for an albedo entry (zero if it does not reach it).
fn albedo_base(l: &Local, albedo: &Albedo, a: &AlbedoParam) -> [f64; 3] {
    let weight: f64 = match albedo {
        Albedo::PerVertex(_) => (0..3)
            .filter(|&i| l.verts[i] == a.index)
            .map(|i| l.b[i])
            .sum(),
        Albedo::Texture(_) => (0..4)
            .filter(|&k| l.footprint.texel[k] as usize == a.index)
            .map(|k| l.footprint.weight[k])
            .sum(),
    };
    let mut out = [0.0; 3];
    out[a.channel] = weight * l.shade[a.channel];
    out
}

/// Albedo entries (as flat `index * 3 + channel` keys) that can reach a shaded pixel.
fn albedo_keys(l: &Local, albedo: &Albedo, out: &mut Vec<usize>) {
    match albedo {
        Albedo::PerVertex(_) => {
            for v in l.verts {
                out.extend((0..3).map(|c| v * 3 + c));
            }
        }
        Albedo::Texture(_) => {
            for t in l.footprint.texel {
                out.extend((0..3).map(|c| t as usize * 3 + c));
            }
        }
    }
}

struct Source {
    item: AaItem,
    local: Option<Local>,
}

pub(crate) fn tangents(
    renderer: &Renderer,
    scene: &Scene,
    render: &Render,
    params: &ParameterSet,
    albedo_params: &[AlbedoParam],
) -> TangentImages {
    let frame = &render.frame;
    let camera = &renderer.camera;
    let (w, h) = (frame.width as usize, frame.height as usize);
    let vparams: Vec<VertexParam> = params
        .vertex
        .map(|t| {
            t.tangents
                .par_iter()
                .map(|dx| VertexParam {
                    dcam: dx.iter().map(|d| frame.rot * d).collect(),
                    dnormal: normal_tangents(scene.mesh, &frame.normals, &frame.normal_len, dx),
                })
                .collect()
        })
        .unwrap_or_default();
    let nv = vparams.len();
    let nl = if params.lighting { 3 * SH_COUNT } else { 0 };
    let albedo_index: HashMap<usize, usize> = albedo_params
        .iter()
        .enumerate()
        .map(|(q, a)| (a.index * 3 + a.channel, nv + nl + q))
        .collect();
    let np = nv + nl + albedo_params.len();
    let aa = &frame.aa;
    let nbands = h.div_ceil(BAND_ROWS);

    let bands: Vec<Vec<SparseImage>> = (0..nbands)
        .into_par_iter()
        .map(|band| {
            let mut out = vec![SparseImage::new(frame.width, frame.height); np];
            let y0 = band * BAND_ROWS;
            let y1 = (y0 + BAND_ROWS).min(h);
            let mut cursor = aa.partition_point(|it| (it.target as usize) < y0 * w);
            let mut cache_tri = usize::MAX;
            let mut cache: Vec<TriParam> = vec![TriParam::default(); nv];
            let mut sources: Vec<Source> = Vec::new();
            let mut keys: Vec<usize> = Vec::new();
            for y in y0..y1 {
                for x in 0..w {
                    let p = y * w + x;
                    let id = frame.tri_id[p];
                    sources.clear();
                    while cursor < aa.len() && aa[cursor].target as usize == p {
                        let item = aa[cursor];
                        let s = item.source as usize;
                        let sid = frame.tri_id[s];
                        let local = (sid != NO_TRIANGLE)
                            .then(|| local(frame, camera, scene, sid as usize, s % w, s / w, true));
                        sources.push(Source { item, local });
                        cursor += 1;
                    }
                    if id == NO_TRIANGLE && sources.is_empty() {
                        continue;
                    }
                    let own = (id != NO_TRIANGLE)
                        .then(|| local(frame, camera, scene, id as usize, x, y, true));
                    if let Some(l) = &own
                        && l.tri != cache_tri
                    {
                        cache_tri = l.tri;
                        for (c, vp) in cache.iter_mut().zip(&vparams) {
                            *c = tri_param(frame, l.verts, vp);
                        }
                    }
                    let beta_sum: f64 = sources.iter().map(|s| s.item.beta).sum();

                    // Vertex parameters.
                    for k in 0..nv {
                        let mut touched = false;
                        let base = match &own {
                            Some(l) if cache[k].touched => {
                                touched = true;
                                vertex_base(l, &cache[k])
                            }
                            _ => [0.0; 3],
                        };
                        let mut v = base;
                        for s in &sources {
                            let it = &s.item;
                            let vp = &vparams[k];
                            let dbeta = it.dbeta_da.dot(&vp.dcam[it.edge[0] as usize])
                                + it.dbeta_db.dot(&vp.dcam[it.edge[1] as usize]);
                            let src = s.local.as_ref().and_then(|sl| {
                                let tp = tri_param(frame, sl.verts, vp);
                                tp.touched.then(|| vertex_base(sl, &tp))
                            });
                            if dbeta != 0.0 || src.is_some() {
                                touched = true;
                            }
                            let src = src.unwrap_or([0.0; 3]);
                            for c in 0..3 {
                                v[c] +=
                                    dbeta * (it.c_source[c] - it.c_target[c]) + it.beta * src[c];
                            }
                        }
                        if touched {
                            for c in 0..3 {
                                v[c] -= beta_sum * base[c];
                            }
                            out[k].push(p as u32, v.map(|x| x as f32));
                        }
                    }

                    // Lighting: colour = albedo * sum_j L_j transfer_j, per channel.
                    if nl > 0 {
                        for j in 0..SH_COUNT {
                            for c in 0..3 {
                                let at = |l: &Option<Local>| {
                                    l.as_ref().map_or(0.0, |l| l.albedo[c] * l.transfer[j])
                                };
                                let base = at(&own);
                                let mut v = base * (1.0 - beta_sum);
                                for s in &sources {
                                    v += s.item.beta * at(&s.local);
                                }
                                let mut px = [0.0f32; 3];
                                px[c] = v as f32;
                                out[nv + 3 * j + c].push(p as u32, px);
                            }
                        }
                    }

                    // Albedo entries reaching this pixel or its blend sources.
                    if !albedo_index.is_empty() {
                        keys.clear();
                        if let Some(l) = &own {
                            albedo_keys(l, scene.albedo, &mut keys);
                        }
                        for s in &sources {
                            if let Some(l) = &s.local {
                                albedo_keys(l, scene.albedo, &mut keys);
                            }
                        }
                        keys.sort_unstable();
                        keys.dedup();
                        for key in &keys {
                            let Some(&q) = albedo_index.get(key) else {
                                continue;
                            };
                            let a = &albedo_params[q - nv - nl];
                            let at = |l: &Option<Local>| {
                                l.as_ref()
                                    .map_or([0.0; 3], |l| albedo_base(l, scene.albedo, a))
                            };
                            let base = at(&own);
                            let mut v = base.map(|b| b * (1.0 - beta_sum));
                            for s in &sources {
                                let sv = at(&s.local);
                                for c in 0..3 {
                                    v[c] += s.item.beta * sv[c];
                                }
                            }
                            out[q].push(p as u32, v.map(|x| x as f32));
                        }
                    }
                }
            }
            out
        })
        .collect();

    let mut images: Vec<SparseImage> = vec![SparseImage::new(frame.width, frame.height); np];
    for band in bands {
        for (img, part) in images.iter_mut().zip(band) {
            img.append(part);
        }
    }
    for img in &mut images {
        img.shrink_to_fit();
    }
    TangentImages {
        names: params.names(albedo_params),
        images,
    }
}
