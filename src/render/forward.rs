//! Forward mode: tangent images dF/dp for vertex-tangent, lighting and albedo parameters,
//! stored sparsely. Each pixel's local Jacobians are built once and contracted with every
//! parameter's tangent; per-triangle tangent setup is cached along the scanline.

use std::collections::HashMap;

use nalgebra::{Vector2, Vector3};
use rayon::prelude::*;

use super::antialias::{AaItem, source_point_jacobians, source_shading};
use super::geometry::{Frame, normal_tangents};
use super::raster::{BAND_ROWS, NO_TRIANGLE};
use super::seams::{Smooth, blended, smooth_shading};
use super::sh::SH_COUNT;
use super::shading::{Local, PixelJacobian, TRI_INPUTS, contract, jacobian};
use super::sparse::{Span, SparseImage};
use super::{Albedo, AlbedoParam, ParameterSet, Render, Renderer, Scene};

/// One sparse tangent image per parameter, in `ParameterSet` order.
#[derive(Clone, Debug, Default)]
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

/// Triangle-level tangent inputs of one vertex parameter (see `shading::jacobian`).
#[derive(Clone, Copy)]
struct TriParam {
    touched: bool,
    x: [f64; TRI_INPUTS],
}

fn tri_param(frame: &Frame, verts: [usize; 3], vp: &VertexParam) -> TriParam {
    let dp = verts.map(|v| vp.dcam[v]);
    let dn = verts.map(|v| vp.dnormal[v]);
    let zero = Vector3::zeros();
    let mut x = [0.0; TRI_INPUTS];
    if dp.iter().chain(&dn).all(|d| *d == zero) {
        return TriParam { touched: false, x };
    }
    let p = verts.map(|v| frame.cam[v]);
    for i in 0..3 {
        let (j, k) = ((i + 1) % 3, (i + 2) % 3);
        let dc = dp[j].cross(&p[k]) + p[j].cross(&dp[k]);
        x[3 * i..3 * i + 3].copy_from_slice(dc.as_slice());
    }
    x[9..12].copy_from_slice(dn[0].as_slice());
    x[12..15].copy_from_slice((dn[1] - dn[0]).as_slice());
    x[15..18].copy_from_slice((dn[2] - dn[0]).as_slice());
    TriParam { touched: true, x }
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

/// A smoothed colour with each part's local Jacobian and triangle-cache slot.
#[derive(Default)]
struct Shaded {
    sm: Smooth,
    jacs: Vec<PixelJacobian>,
    slots: Vec<usize>,
}

impl Shaded {
    fn prepare(&mut self, cache: &mut TriCache, frame: &Frame, vparams: &[VertexParam]) {
        self.jacs.clear();
        self.slots.clear();
        for part in self.sm.parts() {
            if !vparams.is_empty() {
                self.jacs.push(jacobian(&part.local));
            }
            self.slots.push(cache.get(frame, vparams, &part.local));
        }
    }

    /// Colour tangent along vertex parameter `k`.
    fn tangent(&self, store: &[TriParam], k: usize, vp: &VertexParam) -> [f64; 3] {
        let mut v = self.sm.weight_tangent(&vp.dcam);
        for (i, part) in self.sm.parts().iter().enumerate() {
            let tp = &store[self.slots[i] + k];
            if tp.touched {
                let c = contract(&self.jacs[i], &tp.x);
                for ch in 0..3 {
                    v[ch] += part.share * c[ch];
                }
            }
        }
        v
    }

    /// Colour tangent along SH coefficient `j` of channel `c`.
    fn lighting_tangent(&self, j: usize, c: usize) -> f64 {
        self.sm
            .parts()
            .iter()
            .map(|p| p.share * p.local.albedo[c] * p.local.transfer[j])
            .sum()
    }

    fn albedo_tangent(&self, albedo: &Albedo, a: &AlbedoParam) -> [f64; 3] {
        let mut v = [0.0; 3];
        for p in self.sm.parts() {
            let b = albedo_base(&p.local, albedo, a);
            for ch in 0..3 {
                v[ch] += p.share * b[ch];
            }
        }
        v
    }

    fn albedo_keys(&self, albedo: &Albedo, out: &mut Vec<usize>) {
        for p in self.sm.parts() {
            albedo_keys(&p.local, albedo, out);
        }
    }
}

struct Source {
    item: AaItem,
    /// `None` for a background source.
    shaded: Option<Shaded>,
    /// d c_source / d camera-frame edge vertices, through the nearest edge point.
    dq: [nalgebra::Matrix3<f64>; 2],
}

/// Which pixels a vertex parameter reaches: a triangle is touched when any of its corners
/// moves or turns its normal; a smoothed colour when a triangle around its own is (`fan`); a
/// blend when its edge moves or a triangle around its source is touched.
struct Reach {
    moves: Vec<bool>,
    tri: Vec<bool>,
    fan: Vec<bool>,
}

impl Reach {
    fn new(scene: &Scene, vp: &VertexParam) -> Self {
        let zero = Vector3::zeros();
        let moves: Vec<bool> = vp.dcam.iter().map(|d| *d != zero).collect();
        let turns: Vec<bool> = vp.dnormal.iter().map(|d| *d != zero).collect();
        let tri = scene
            .mesh
            .triangles
            .iter()
            .map(|t| t.iter().any(|&v| moves[v as usize] || turns[v as usize]))
            .collect::<Vec<bool>>();
        let near: Vec<bool> = (0..moves.len() as u32)
            .map(|v| scene.topology.fan(v).iter().any(|&t| tri[t as usize]))
            .collect();
        let fan = scene
            .mesh
            .triangles
            .iter()
            .map(|t| t.iter().any(|&v| near[v as usize]))
            .collect();
        Self { moves, tri, fan }
    }

    fn pixel(&self, own: u32, own_blended: bool, items: &[AaItem]) -> bool {
        (own != NO_TRIANGLE
            && if own_blended {
                self.fan[own as usize]
            } else {
                self.tri[own as usize]
            })
            || items.iter().any(|it| {
                self.moves[it.edge[0] as usize]
                    || self.moves[it.edge[1] as usize]
                    || (it.source_tri != NO_TRIANGLE && self.fan[it.source_tri as usize])
            })
    }
}

/// Writes one parameter's pixels of one band into its preallocated slice.
struct BandWriter<'a> {
    spans: Vec<Span>,
    values: &'a mut [[f32; 3]],
    pos: usize,
}

impl BandWriter<'_> {
    #[inline]
    fn push(&mut self, index: u32, value: [f64; 3]) {
        match self.spans.last_mut() {
            Some(s) if s.start + s.len == index => s.len += 1,
            _ => self.spans.push(Span {
                start: index,
                len: 1,
            }),
        }
        self.values[self.pos] = value.map(|v| v as f32);
        self.pos += 1;
    }
}

/// Triangle tangent setup of every vertex parameter, computed once per triangle and band.
struct TriCache {
    slot: Vec<u32>,
    store: Vec<TriParam>,
}

impl TriCache {
    /// Index of the triangle's first parameter entry in `store`.
    fn get(&mut self, frame: &Frame, vparams: &[VertexParam], l: &Local) -> usize {
        let nv = vparams.len();
        if self.slot[l.tri] == u32::MAX {
            self.slot[l.tri] = (self.store.len() / nv.max(1)) as u32;
            self.store
                .extend(vparams.iter().map(|vp| tri_param(frame, l.verts, vp)));
        }
        self.slot[l.tri] as usize * nv
    }
}

/// The blend items targeting the pixels of rows `y0..y1`.
fn band_items(aa: &[AaItem], w: usize, y0: usize, y1: usize) -> &[AaItem] {
    let a = aa.partition_point(|it| (it.target as usize) < y0 * w);
    let b = aa.partition_point(|it| (it.target as usize) < y1 * w);
    &aa[a..b]
}

/// Fills `out`, reusing its buffers: fresh pages cost more than the arithmetic here.
pub(crate) fn tangents_into(
    renderer: &Renderer,
    scene: &Scene,
    render: &Render,
    params: &ParameterSet,
    albedo_params: &[AlbedoParam],
    out: &mut TangentImages,
) {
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
    let reach: Vec<Reach> = vparams.par_iter().map(|vp| Reach::new(scene, vp)).collect();
    let nv = vparams.len();
    let nl = if params.lighting { 3 * SH_COUNT } else { 0 };
    let ntri = scene.mesh.triangles.len();
    // Per triangle, the vertex parameters that reach it (compressed rows).
    let mut tri_reach_start = Vec::with_capacity(ntri + 1);
    let mut tri_reach: Vec<u32> = Vec::new();
    for t in 0..ntri {
        tri_reach_start.push(tri_reach.len() as u32);
        tri_reach.extend((0..nv as u32).filter(|&k| reach[k as usize].tri[t]));
    }
    tri_reach_start.push(tri_reach.len() as u32);
    let all_params: Vec<u32> = (0..nv as u32).collect();
    let nbands = h.div_ceil(BAND_ROWS);
    let aa = &frame.aa;
    let ids = &frame.tri_id;
    let point = |p: usize| Vector2::new((p % w) as f64, (p / w) as f64);

    // Pass 1: how many pixels each band stores for each vertex parameter, and how many pixels
    // it shades at all (what every lighting parameter stores).
    let counts: Vec<(Vec<usize>, usize)> = (0..nbands)
        .into_par_iter()
        .map(|band| {
            let y0 = band * BAND_ROWS;
            let y1 = (y0 + BAND_ROWS).min(h);
            let items = band_items(aa, w, y0, y1);
            let mut cursor = 0;
            let mut hist = vec![0u32; ntri];
            let mut seen = Vec::new();
            let mut counts = vec![0usize; nv];
            let mut shaded = 0;
            let (rows, xs) = match frame.touched() {
                Some(r) => (y0.max(r.y0)..y1.min(r.y1 + 1), r.x0..r.x1 + 1),
                None => (0..0, 0..0),
            };
            for p in rows.flat_map(|y| xs.clone().map(move |x| y * w + x)) {
                let start = cursor;
                while cursor < items.len() && items[cursor].target as usize == p {
                    cursor += 1;
                }
                let mine = &items[start..cursor];
                let id = ids[p];
                if id == NO_TRIANGLE && mine.is_empty() {
                    continue;
                }
                shaded += 1;
                let own_blended = id != NO_TRIANGLE && blended(frame, id as usize, &point(p));
                if mine.is_empty() && !own_blended {
                    if hist[id as usize] == 0 {
                        seen.push(id as usize);
                    }
                    hist[id as usize] += 1;
                } else {
                    for (c, r) in counts.iter_mut().zip(&reach) {
                        *c += r.pixel(id, own_blended, mine) as usize;
                    }
                }
            }
            for &t in &seen {
                for (c, r) in counts.iter_mut().zip(&reach) {
                    if r.tri[t] {
                        *c += hist[t] as usize;
                    }
                }
            }
            (counts, shaded)
        })
        .collect();

    // One exact allocation per image, split into band slices.
    let totals: Vec<usize> = (0..nv + nl)
        .map(|k| {
            counts
                .iter()
                .map(|(c, s)| if k < nv { c[k] } else { *s })
                .sum()
        })
        .collect();
    let mut old = std::mem::take(&mut out.images);
    old.truncate(totals.len());
    old.resize_with(totals.len(), SparseImage::default);
    let mut reused_spans = Vec::with_capacity(totals.len());
    let mut storage: Vec<Vec<[f32; 3]>> = Vec::with_capacity(totals.len());
    for (img, &n) in old.iter_mut().zip(&totals) {
        let mut v = std::mem::take(&mut img.values);
        v.clear();
        v.resize(n, [0.0; 3]);
        storage.push(v);
        let mut s = std::mem::take(&mut img.spans);
        s.clear();
        reused_spans.push(s);
    }
    let mut band_slices: Vec<Vec<&mut [[f32; 3]]>> = (0..nbands).map(|_| Vec::new()).collect();
    for (k, buf) in storage.iter_mut().enumerate() {
        let mut rest: &mut [[f32; 3]] = buf.as_mut_slice();
        for (band, (c, s)) in counts.iter().enumerate() {
            let n = if k < nv { c[k] } else { *s };
            let (head, tail) = rest.split_at_mut(n);
            band_slices[band].push(head);
            rest = tail;
        }
    }
    let albedo_index: HashMap<usize, usize> = albedo_params
        .iter()
        .enumerate()
        .map(|(q, a)| (a.index * 3 + a.channel, q))
        .collect();

    // Pass 2: the values.
    let band_spans: Vec<(Vec<Vec<Span>>, Vec<SparseImage>)> = band_slices
        .into_par_iter()
        .enumerate()
        .map(|(band, slices)| {
            let mut writers: Vec<BandWriter> = slices
                .into_iter()
                .map(|values| BandWriter {
                    spans: Vec::new(),
                    values,
                    pos: 0,
                })
                .collect();
            let mut albedo_out =
                vec![SparseImage::new(frame.width, frame.height); albedo_params.len()];
            let y0 = band * BAND_ROWS;
            let y1 = (y0 + BAND_ROWS).min(h);
            let items = band_items(aa, w, y0, y1);
            let mut cursor = 0;
            // Triangle tangent setup, computed once per triangle and band.
            let mut cache = TriCache {
                slot: vec![u32::MAX; ntri],
                store: Vec::new(),
            };
            let mut sources: Vec<Source> = Vec::new();
            let mut keys: Vec<usize> = Vec::new();
            let mut own = Shaded::default();
            let mut scratch = Vec::new();
            // Blends lie in the touched rectangle, so it holds every pixel with a tangent.
            let (rows, xs) = match frame.touched() {
                Some(r) => (y0.max(r.y0)..y1.min(r.y1 + 1), r.x0..r.x1 + 1),
                None => (0..0, 0..0),
            };
            for y in rows {
                for x in xs.clone() {
                    let p = y * w + x;
                    let id = ids[p];
                    let start = cursor;
                    while cursor < items.len() && items[cursor].target as usize == p {
                        cursor += 1;
                    }
                    let mine = &items[start..cursor];
                    if id == NO_TRIANGLE && mine.is_empty() {
                        continue;
                    }
                    sources.clear();
                    for item in mine {
                        // Blends show the source surface at the nearest edge point, or the
                        // background (antialias.rs).
                        if item.source_tri == NO_TRIANGLE {
                            sources.push(Source {
                                item: *item,
                                shaded: None,
                                dq: [nalgebra::Matrix3::zeros(); 2],
                            });
                            continue;
                        }
                        let mut sh = Shaded::default();
                        source_shading(frame, camera, scene, item, &mut scratch, &mut sh.sm);
                        let dq = source_point_jacobians(frame, camera, item, &sh.sm);
                        sh.prepare(&mut cache, frame, &vparams);
                        sources.push(Source {
                            item: *item,
                            shaded: Some(sh),
                            dq,
                        });
                    }
                    let has_own = id != NO_TRIANGLE;
                    if has_own {
                        let px = point(p);
                        smooth_shading(
                            frame,
                            camera,
                            scene,
                            id as usize,
                            &px,
                            &mut scratch,
                            &mut own.sm,
                        );
                        own.prepare(&mut cache, frame, &vparams);
                    }
                    let own_blended = has_own && own.sm.blended;
                    let store = &cache.store;
                    let beta_sum: f64 = sources.iter().map(|s| s.item.beta).sum();

                    // Vertex parameters.
                    // Without blends or smoothing a pixel is reached exactly by its triangle's
                    // parameters.
                    let ks: &[u32] = if !mine.is_empty() || own_blended {
                        &all_params
                    } else if has_own {
                        let t = id as usize;
                        &tri_reach[tri_reach_start[t] as usize..tri_reach_start[t + 1] as usize]
                    } else {
                        &[]
                    };
                    for &k in ks {
                        let k = k as usize;
                        if (!mine.is_empty() || own_blended)
                            && !reach[k].pixel(id, own_blended, mine)
                        {
                            continue;
                        }
                        let vp = &vparams[k];
                        let base = if has_own {
                            own.tangent(store, k, vp)
                        } else {
                            [0.0; 3]
                        };
                        let mut v = base.map(|b| b * (1.0 - beta_sum));
                        for s in &sources {
                            let it = &s.item;
                            let dbeta = it.dbeta_da.dot(&vp.dcam[it.edge[0] as usize])
                                + it.dbeta_db.dot(&vp.dcam[it.edge[1] as usize]);
                            let mut src = match &s.shaded {
                                Some(sh) => sh.tangent(store, k, vp),
                                None => [0.0; 3],
                            };
                            let dqv = s.dq[0] * vp.dcam[it.edge[0] as usize]
                                + s.dq[1] * vp.dcam[it.edge[1] as usize];
                            for c in 0..3 {
                                src[c] += dqv[c];
                            }
                            for c in 0..3 {
                                v[c] +=
                                    dbeta * (it.c_source[c] - it.c_target[c]) + it.beta * src[c];
                            }
                        }
                        writers[k].push(p as u32, v);
                    }

                    // Lighting: colour = albedo * sum_j L_j transfer_j, per channel.
                    if nl > 0 {
                        for j in 0..SH_COUNT {
                            for c in 0..3 {
                                let mut v = if has_own {
                                    own.lighting_tangent(j, c) * (1.0 - beta_sum)
                                } else {
                                    0.0
                                };
                                for s in &sources {
                                    if let Some(sh) = &s.shaded {
                                        v += s.item.beta * sh.lighting_tangent(j, c);
                                    }
                                }
                                let mut px = [0.0; 3];
                                px[c] = v;
                                writers[nv + 3 * j + c].push(p as u32, px);
                            }
                        }
                    }

                    // Albedo entries reaching this pixel or its blend sources.
                    if !albedo_index.is_empty() {
                        keys.clear();
                        if has_own {
                            own.albedo_keys(scene.albedo, &mut keys);
                        }
                        for s in &sources {
                            if let Some(sh) = &s.shaded {
                                sh.albedo_keys(scene.albedo, &mut keys);
                            }
                        }
                        keys.sort_unstable();
                        keys.dedup();
                        for key in &keys {
                            let Some(&q) = albedo_index.get(key) else {
                                continue;
                            };
                            let a = &albedo_params[q];
                            let mut v = if has_own {
                                own.albedo_tangent(scene.albedo, a)
                                    .map(|b| b * (1.0 - beta_sum))
                            } else {
                                [0.0; 3]
                            };
                            for s in &sources {
                                if let Some(sh) = &s.shaded {
                                    let sv = sh.albedo_tangent(scene.albedo, a);
                                    for c in 0..3 {
                                        v[c] += s.item.beta * sv[c];
                                    }
                                }
                            }
                            albedo_out[q].push(p as u32, v.map(|x| x as f32));
                        }
                    }
                }
            }
            debug_assert!(writers.iter().all(|wr| wr.pos == wr.values.len()));
            (writers.into_iter().map(|wr| wr.spans).collect(), albedo_out)
        })
        .collect();

    let mut images: Vec<SparseImage> = storage
        .into_iter()
        .zip(reused_spans)
        .map(|(values, spans)| SparseImage {
            width: frame.width,
            height: frame.height,
            spans,
            values,
        })
        .collect();
    let mut albedo_images = vec![SparseImage::new(frame.width, frame.height); albedo_params.len()];
    for (spans, albedo_part) in band_spans {
        for (img, s) in images.iter_mut().zip(spans) {
            img.append_spans(s);
        }
        for (img, part) in albedo_images.iter_mut().zip(albedo_part) {
            img.append(part);
        }
    }
    for img in &mut albedo_images {
        img.shrink_to_fit();
    }
    images.extend(albedo_images);
    out.names = params.names(albedo_params);
    out.images = images;
}
