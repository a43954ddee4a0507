//! Appearance (Bao et al. Sec. 3): an albedo texture in the rig's UV space and 9 SH lighting
//! coefficients per camera, fitted by least squares through the renderer on one near-neutral
//! frame at its solved pose, so that the solver's render looks like the plate to the networks
//! (eyes, brows and lips where the procedural albedo has none).
//!
//! The render is linear in the albedo and, separately, in the lighting, so the fit alternates:
//! - lighting per camera: one Gauss-Newton step on the 27 coefficients from the renderer's
//!   lighting tangents, exact for a linear model;
//! - texture over all cameras at once: `min sum_c |F_c(a) - I_c|^2 + lambda |a - a0|^2`, by
//!   majorise-minimise steps `a += (J^T r - lambda (a - a0)) / (J^T J 1 + lambda)` with `J^T r`
//!   from the renderer's VJP. The rows of `J` are non-negative, so `diag(J^T J 1)` bounds `J^T J`
//!   and every step lowers the cost. `a0` is the rig's procedural albedo baked into the texture:
//!   texels no camera sees keep it.
//!
//! Every render is composited over the undistorted plate, as the landmark blocks' are.

use std::sync::Arc;

use facesolve_calib::PinholeCamera;
use facesolve_cameras::LinearImage;
use nalgebra::Vector2;
use serde::{Deserialize, Serialize};

use super::PipelineError;
use crate::energies::Appearance;
use crate::mesh::TriangleMesh;
use crate::render::{
    Albedo, AlbedoSelection, Background, MeshTopology, ParameterSet, RenderOptions, Renderer,
    RgbImage, Scene, ShLighting, Texture,
};
use crate::rig::regions::{LIP_LOWER_INNER, LIP_UPPER_INNER};
use crate::rig::{Rig, RigParams, Surface};

/// How the appearance is fitted.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct AppearanceOptions {
    /// Texture side in texels.
    pub texture_size: u32,
    /// Alternations of lighting and texture fits.
    pub rounds: usize,
    /// Texture steps per round.
    pub texture_steps: usize,
    /// Pull of each texel toward the procedural albedo (in units of squared plate pixels'
    /// colour: a texel seen by one pixel at unit shading has weight 1).
    pub texture_prior: f64,
    /// Ridge on the lighting step (keeps unobserved SH bands put).
    pub lighting_ridge: f64,
    /// Alternations of the appearance frame's rigid solve and the appearance fit: each round
    /// fits the texture at the pose the previous appearance gave, so the pose the procedural
    /// albedo biased is not baked into the texture.
    pub pose_rounds: usize,
    /// Near-neutral frames fitted together: one texture must explain every camera at every
    /// one of them, which a pose error at one frame cannot satisfy.
    pub frames: usize,
}

impl Default for AppearanceOptions {
    fn default() -> Self {
        Self {
            texture_size: 256,
            rounds: 3,
            texture_steps: 8,
            texture_prior: 0.02,
            lighting_ridge: 1e-3,
            pose_rounds: 4,
            frames: 3,
        }
    }
}

/// A fitted appearance: one texture, one lighting per camera.
#[derive(Clone, Debug)]
pub struct FittedAppearance {
    pub texture: Texture,
    pub lighting: Vec<ShLighting>,
    /// RMS colour residual over the face pixels of all cameras, before and after the fit.
    pub rms_before: f64,
    pub rms_after: f64,
}

impl FittedAppearance {
    /// The appearance the landmark blocks of camera `c` use.
    pub fn for_camera(&self, c: usize, base: &Appearance) -> Appearance {
        Appearance {
            albedo: Albedo::Texture(self.texture.clone()),
            lighting: self.lighting[c],
            background: base.background,
            options: base.options,
        }
    }
}

/// The rig with the solve's texture layout: its own UVs on the skin; the mouth bag's inner
/// vertices on the midline of the inner-lip opening (texels no skin triangle covers); the teeth
/// on a reserved patch in the texture's emptiest corner. Rigs without UVs cannot be textured.
pub fn texture_rig(rig: &Rig) -> Result<Rig, PipelineError> {
    let Some(uvs) = rig.uvs() else {
        return Err(PipelineError::Invalid(format!(
            "rig '{}' has no texture coordinates; the appearance fit needs them",
            rig.name()
        )));
    };
    let mut uvs = uvs.to_vec();
    let tris = rig.triangles();
    let mut on_skin = vec![false; uvs.len()];
    let mut surface_of = vec![None; uvs.len()];
    for part in rig.parts() {
        for t in &tris[part.triangles.clone()] {
            for &v in t {
                if part.surface == Surface::Skin {
                    on_skin[v as usize] = true;
                }
                surface_of[v as usize].get_or_insert(part.surface);
            }
        }
    }
    let skin_uvs: Vec<Vector2<f64>> = (0..uvs.len())
        .filter(|&v| on_skin[v])
        .map(|v| uvs[v])
        .collect();
    let corner = [
        Vector2::new(0.03, 0.03),
        Vector2::new(0.97, 0.03),
        Vector2::new(0.03, 0.97),
        Vector2::new(0.97, 0.97),
    ]
    .into_iter()
    .max_by(|a, b| {
        let d = |c: &Vector2<f64>| {
            skin_uvs
                .iter()
                .map(|u| (u - c).norm())
                .fold(f64::INFINITY, f64::min)
        };
        d(a).total_cmp(&d(b))
    })
    .expect("four corners");
    let canonical = rig.num_vertices() > LIP_LOWER_INNER.iter().max().copied().unwrap_or(0);
    let midline: Vec<(f64, Vector2<f64>)> = if canonical {
        LIP_UPPER_INNER
            .iter()
            .zip(&LIP_LOWER_INNER)
            .map(|(&a, &b)| {
                (
                    0.5 * (rig.neutral()[a].x + rig.neutral()[b].x),
                    0.5 * (uvs[a] + uvs[b]),
                )
            })
            .collect()
    } else {
        Vec::new()
    };
    for v in 0..uvs.len() {
        if on_skin[v] {
            continue;
        }
        match surface_of[v] {
            Some(Surface::Teeth) => uvs[v] = corner,
            Some(Surface::MouthInterior) if !midline.is_empty() => {
                let x = rig.neutral()[v].x;
                uvs[v] = midline
                    .iter()
                    .min_by(|a, b| (a.0 - x).abs().total_cmp(&(b.0 - x).abs()))
                    .map(|m| m.1)
                    .expect("midline has points");
            }
            _ => {}
        }
    }
    rig.clone()
        .with_uvs(uvs)
        .map_err(|e| PipelineError::Invalid(e.to_string()))
}

/// The rig's procedural albedo baked into a texture of side `size`: skin triangles rasterised
/// in UV space with their vertex colours, every other texel the mean colour of the non-skin
/// vertices (the mouth interior and teeth patch).
pub fn bake_texture(rig: &Rig, size: u32) -> Result<Texture, PipelineError> {
    let uvs = rig
        .uvs()
        .ok_or_else(|| PipelineError::Invalid("the rig has no texture coordinates".into()))?;
    let n = rig.num_vertices();
    let colour = |v: usize| -> [f64; 3] {
        rig.vertex_albedo()
            .map(|a| [a[v].x as f64, a[v].y as f64, a[v].z as f64])
            .unwrap_or([0.7, 0.6, 0.55])
    };
    let tris = rig.triangles();
    let mut fill = [0.0; 3];
    let mut fill_count = 0.0;
    let mut skin_tris = Vec::new();
    for part in rig.parts() {
        for t in &tris[part.triangles.clone()] {
            if part.surface == Surface::Skin {
                skin_tris.push(*t);
            } else if part.surface == Surface::Teeth {
                for &v in t {
                    let c = colour(v as usize);
                    for ch in 0..3 {
                        fill[ch] += c[ch];
                    }
                    fill_count += 1.0;
                }
            }
        }
    }
    let fill = if fill_count > 0.0 {
        fill.map(|f| f / fill_count)
    } else {
        [0.05; 3]
    };
    let s = size as usize;
    let mut texels = vec![[0.0; 3]; s * s];
    let mut covered = vec![false; s * s];
    let texel_of = |u: &Vector2<f64>| -> (f64, f64) {
        (u.x * size as f64 - 0.5, (1.0 - u.y) * size as f64 - 0.5)
    };
    for t in &skin_tris {
        let [a, b, c] = t.map(|v| v as usize);
        if a >= n || b >= n || c >= n {
            continue;
        }
        let (pa, pb, pc) = (texel_of(&uvs[a]), texel_of(&uvs[b]), texel_of(&uvs[c]));
        let area = (pb.0 - pa.0) * (pc.1 - pa.1) - (pc.0 - pa.0) * (pb.1 - pa.1);
        if area.abs() < 1e-12 {
            continue;
        }
        let x0 = pa.0.min(pb.0).min(pc.0).floor().max(0.0) as usize;
        let x1 = (pa.0.max(pb.0).max(pc.0).ceil() as usize).min(s - 1);
        let y0 = pa.1.min(pb.1).min(pc.1).floor().max(0.0) as usize;
        let y1 = (pa.1.max(pb.1).max(pc.1).ceil() as usize).min(s - 1);
        let (ca, cb, cc) = (colour(a), colour(b), colour(c));
        for y in y0..=y1 {
            for x in x0..=x1 {
                let (px, py) = (x as f64, y as f64);
                let wb = ((px - pa.0) * (pc.1 - pa.1) - (pc.0 - pa.0) * (py - pa.1)) / area;
                let wc = ((pb.0 - pa.0) * (py - pa.1) - (px - pa.0) * (pb.1 - pa.1)) / area;
                let wa = 1.0 - wb - wc;
                // A texel within half a texel of the triangle counts, so bilinear taps at
                // triangle borders read baked colours.
                let tol = -0.75 / area.abs().sqrt().max(1.0);
                if wa >= tol && wb >= tol && wc >= tol {
                    let i = y * s + x;
                    texels[i] = std::array::from_fn(|ch| wa * ca[ch] + wb * cb[ch] + wc * cc[ch]);
                    covered[i] = true;
                }
            }
        }
    }
    // Dark, as the inside of a mouth is, where no skin is.
    let interior = [0.04, 0.02, 0.02];
    for (i, t) in texels.iter_mut().enumerate() {
        if !covered[i] {
            *t = interior;
        }
    }
    // The teeth patch: the corner texture_rig puts the teeth on.
    if let Some(teeth_uv) = rig
        .parts()
        .iter()
        .find(|p| p.surface == Surface::Teeth)
        .and_then(|p| tris[p.triangles.clone()].first())
        .map(|t| uvs[t[0] as usize])
    {
        let (tx, ty) = texel_of(&teeth_uv);
        let r = (size as f64 * 0.02).max(2.0);
        for y in 0..s {
            for x in 0..s {
                if (x as f64 - tx).hypot(y as f64 - ty) <= r && !covered[y * s + x] {
                    texels[y * s + x] = fill;
                }
            }
        }
    }
    Texture::new(size, size, texels).map_err(|e| PipelineError::Invalid(e.to_string()))
}

/// One plate for the fit: a camera at a frame, at that frame's solved parameters.
pub struct AppearanceView<'a> {
    pub camera: PinholeCamera,
    /// The undistorted, linear plate.
    pub plate: &'a LinearImage,
    pub params: RigParams,
    /// Which lighting the view is shaded with: one per camera, shared by its frames (the
    /// lighting is in the reference frame and the camera does not move).
    pub lighting: usize,
}

/// Fits the texture and `lightings` lightings to `views` (every camera at one or more
/// frames): one texture explains every view, so a pose error at one frame shows as a
/// disagreement with the others instead of being painted into the texture.
pub fn fit_appearance(
    rig: &Rig,
    topology: &Arc<MeshTopology>,
    views: &[AppearanceView],
    lightings: usize,
    initial_lighting: &ShLighting,
    render_options: RenderOptions,
    options: &AppearanceOptions,
) -> Result<FittedAppearance, PipelineError> {
    let render_err = |e: crate::render::RenderError| PipelineError::Invalid(e.to_string());
    if let Some(v) = views.iter().find(|v| v.lighting >= lightings) {
        return Err(PipelineError::Invalid(format!(
            "a view asks for lighting {} of {lightings}",
            v.lighting
        )));
    }
    let meshes: Vec<TriangleMesh> = views
        .iter()
        .map(|v| rig.evaluate(&v.params))
        .collect::<Result<_, _>>()
        .map_err(|e| PipelineError::Invalid(e.to_string()))?;
    let a0 = bake_texture(rig, options.texture_size)?;
    let mut texture = a0.clone();
    let mut lighting = vec![*initial_lighting; lightings];
    let targets: Vec<RgbImage> = views
        .iter()
        .map(|v| RgbImage::from_linear(v.plate))
        .collect();
    let backgrounds: Vec<Background> = targets.iter().cloned().map(Background::Image).collect();
    let renderers: Vec<Renderer> = views
        .iter()
        .map(|v| Renderer::new(v.camera, render_options))
        .collect();
    let light_of = |c: usize| views[c].lighting;
    let render = |c: usize, tex: &Texture, light: &ShLighting| {
        let albedo = Albedo::Texture(tex.clone());
        let scene = Scene {
            mesh: &meshes[c],
            topology,
            albedo: &albedo,
            lighting: light,
            background: &backgrounds[c],
        };
        renderers[c].render(&scene).map(|r| (r, albedo))
    };
    // Face pixels: where the render shows a triangle.
    let residual = |c: usize, r: &crate::render::Render| -> (Vec<[f64; 3]>, f64, usize) {
        let w = r.image().width;
        let mut out = vec![[0.0; 3]; r.image().pixels.len()];
        let mut sq = 0.0;
        let mut count = 0;
        for (i, (p, t)) in r.image().pixels.iter().zip(&targets[c].pixels).enumerate() {
            let (x, y) = (i as u32 % w, i as u32 / w);
            if r.triangle_at(x, y).is_none() {
                continue;
            }
            let d = [t[0] - p[0], t[1] - p[1], t[2] - p[2]];
            sq += d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
            count += 3;
            out[i] = d;
        }
        (out, sq, count)
    };
    let rms_of = |tex: &Texture, light: &[ShLighting]| -> Result<f64, PipelineError> {
        let (mut sq, mut n) = (0.0, 0);
        for c in 0..views.len() {
            let (r, _) = render(c, tex, &light[light_of(c)]).map_err(render_err)?;
            let (_, s, k) = residual(c, &r);
            sq += s;
            n += k;
        }
        Ok((sq / n.max(1) as f64).sqrt())
    };
    let rms_before = rms_of(&texture, &lighting)?;
    for _round in 0..options.rounds {
        // Lighting per camera, over its views: the render is linear in the coefficients.
        let k = 27;
        let mut ata = vec![nalgebra::DMatrix::<f64>::zeros(k, k); lightings];
        let mut atb = vec![nalgebra::DVector::<f64>::zeros(k); lightings];
        for c in 0..views.len() {
            let l = light_of(c);
            let (r, albedo) = render(c, &texture, &lighting[l]).map_err(render_err)?;
            let scene = Scene {
                mesh: &meshes[c],
                topology,
                albedo: &albedo,
                lighting: &lighting[l],
                background: &backgrounds[c],
            };
            let tangents = renderers[c]
                .tangents(
                    &scene,
                    &r,
                    &ParameterSet {
                        vertex: None,
                        lighting: true,
                        albedo: None,
                    },
                )
                .map_err(render_err)?;
            let (res, _, _) = residual(c, &r);
            // Rows: the face pixels' channels, compactly.
            let w = r.image().width;
            let mut row_of = vec![usize::MAX; res.len()];
            let mut rows = 0;
            for (i, slot) in row_of.iter_mut().enumerate() {
                if r.triangle_at(i as u32 % w, i as u32 / w).is_some() {
                    *slot = rows;
                    rows += 1;
                }
            }
            debug_assert_eq!(tangents.images.len(), k);
            let mut jac = vec![[0.0f64; 3]; rows * k];
            for (a, t) in tangents.images.iter().enumerate() {
                for (i, v) in t.iter() {
                    if row_of[i] != usize::MAX {
                        jac[row_of[i] * k + a] = v.map(f64::from);
                    }
                }
            }
            for (i, &row) in row_of.iter().enumerate() {
                if row == usize::MAX {
                    continue;
                }
                let jr = &jac[row * k..(row + 1) * k];
                for ch in 0..3 {
                    for a in 0..k {
                        let ja = jr[a][ch];
                        if ja == 0.0 {
                            continue;
                        }
                        atb[l][a] += ja * res[i][ch];
                        for b in a..k {
                            ata[l][(a, b)] += ja * jr[b][ch];
                        }
                    }
                }
            }
        }
        for (l, (mut ata, atb)) in ata.into_iter().zip(atb).enumerate() {
            let scale = (0..k).map(|a| ata[(a, a)]).fold(0.0, f64::max).max(1e-12);
            for a in 0..k {
                for b in 0..a {
                    ata[(a, b)] = ata[(b, a)];
                }
                ata[(a, a)] += options.lighting_ridge * scale;
            }
            if let Some(step) = ata.cholesky().map(|ch| ch.solve(&atb)) {
                // Tangent order: `sh{j}.{r,g,b}`, j major (ParameterSet).
                for (idx, d) in step.iter().enumerate() {
                    lighting[l].coefficients[idx / 3][idx % 3] += d;
                }
            }
        }
        // Texture over all cameras.
        let selection = AlbedoSelection::All;
        let params = ParameterSet {
            vertex: None,
            lighting: false,
            albedo: Some(&selection),
        };
        // diag bound: J^T (J 1), with J 1 = F(1) - F(0).
        let ones = Texture::new(
            texture.width,
            texture.height,
            vec![[1.0; 3]; texture.texels.len()],
        )
        .map_err(render_err)?;
        let zeros = Texture::new(
            texture.width,
            texture.height,
            vec![[0.0; 3]; texture.texels.len()],
        )
        .map_err(render_err)?;
        let mut diag = vec![[0.0; 3]; texture.texels.len()];
        for c in 0..views.len() {
            let light = &lighting[light_of(c)];
            let (r1, albedo) = render(c, &ones, light).map_err(render_err)?;
            let (r0, _) = render(c, &zeros, light).map_err(render_err)?;
            let j1: Vec<[f64; 3]> = r1
                .image()
                .pixels
                .iter()
                .zip(&r0.image().pixels)
                .map(|(a, b)| [a[0] - b[0], a[1] - b[1], a[2] - b[2]])
                .collect();
            let scene = Scene {
                mesh: &meshes[c],
                topology,
                albedo: &albedo,
                lighting: light,
                background: &backgrounds[c],
            };
            let g = renderers[c]
                .vjp(&scene, &r1, &params, &j1)
                .map_err(render_err)?;
            for (d, v) in diag.iter_mut().zip(&g.albedo) {
                for ch in 0..3 {
                    d[ch] += v[ch].max(0.0);
                }
            }
        }
        for _ in 0..options.texture_steps {
            let mut grad = vec![[0.0; 3]; texture.texels.len()];
            for c in 0..views.len() {
                let light = &lighting[light_of(c)];
                let (r, albedo) = render(c, &texture, light).map_err(render_err)?;
                let (res, _, _) = residual(c, &r);
                let scene = Scene {
                    mesh: &meshes[c],
                    topology,
                    albedo: &albedo,
                    lighting: light,
                    background: &backgrounds[c],
                };
                let g = renderers[c]
                    .vjp(&scene, &r, &params, &res)
                    .map_err(render_err)?;
                for (acc, v) in grad.iter_mut().zip(&g.albedo) {
                    for ch in 0..3 {
                        acc[ch] += v[ch];
                    }
                }
            }
            let lambda = options.texture_prior;
            for (i, t) in texture.texels.iter_mut().enumerate() {
                for ch in 0..3 {
                    let step = (grad[i][ch] - lambda * (t[ch] - a0.texels[i][ch]))
                        / (diag[i][ch] + lambda);
                    t[ch] = (t[ch] + step).clamp(0.0, 4.0);
                }
            }
        }
    }
    let rms_after = rms_of(&texture, &lighting)?;
    tracing::info!(rms_before, rms_after, "appearance fitted");
    Ok(FittedAppearance {
        texture,
        lighting,
        rms_before,
        rms_after,
    })
}

/// What `RUN/appearance.json` holds (the texture itself is `RUN/appearance_texture.f32`, raw
/// little-endian RGB f32, row 0 at the top, and `appearance_texture.png` for viewing).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct AppearanceRecord {
    /// The first (best) appearance frame.
    pub frame: i64,
    /// Every frame the appearance was fitted on.
    #[serde(default)]
    pub frames: Vec<i64>,
    pub cameras: Vec<String>,
    pub texture_size: u32,
    pub lighting: Vec<Vec<[f64; 3]>>,
    pub rms_before: f64,
    pub rms_after: f64,
    pub options: AppearanceOptions,
}

pub fn texture_bytes(t: &Texture) -> Vec<u8> {
    t.texels
        .iter()
        .flat_map(|c| c.map(|v| (v as f32).to_le_bytes()))
        .flatten()
        .collect()
}

pub fn texture_from_bytes(size: u32, bytes: &[u8]) -> Option<Texture> {
    let n = size as usize * size as usize;
    if bytes.len() != n * 12 {
        return None;
    }
    let texels = bytes
        .chunks_exact(12)
        .map(|c| {
            std::array::from_fn(|ch| {
                f32::from_le_bytes(c[4 * ch..4 * ch + 4].try_into().expect("4 bytes")) as f64
            })
        })
        .collect();
    Texture::new(size, size, texels).ok()
}

/// The texture as an 8-bit sRGB PNG.
pub fn texture_png(t: &Texture) -> image::RgbImage {
    image::RgbImage::from_fn(t.width, t.height, |x, y| {
        let c = t.texels[(y * t.width + x) as usize];
        image::Rgb(c.map(|v| {
            (facesolve_cameras::plate::linear_to_srgb(v.clamp(0.0, 1.0) as f32) * 255.0).round()
                as u8
        }))
    })
}
