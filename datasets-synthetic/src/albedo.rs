//! The actor's albedo texture from a real photograph (issue 6): scikit-image's astronaut.png
//! (NASA, public domain; pinned by scripts/fetch-assets.sh). BlazeFace and FaceMesh find the 468
//! landmarks on the photo; FaceMesh landmark i is canonical-mesh vertex i, so each mesh triangle
//! has a triangle in the photo and one in UV space, and the photo is warped into the texture by
//! the affine map between them with bilinear sampling. Triangles flipped in the photo (the face is
//! turned, so some fold over at the mask's rim) are not warped: their texels, and every texel no
//! triangle covers, are filled from neighbouring valid texels by push-pull. The lip opening is
//! painted dark (the mouth bag samples it) and a teeth patch is reserved (see `actor.rs`).
//!
//! Building runs the networks, so the texture is cached under the asset cache with the SHA-256 of
//! its inputs (photo, models, mesh, builder version); shoots reuse it. UV and texel conventions:
//! docs/conventions.md, "Rendering" and "Synthetic shoots".
//!
//! Over 700 lines because its unit tests live here (they use the private helpers); the code
//! is one stage and under 700 lines on its own.

// Colour channels are fixed 3-loops indexing several arrays in lockstep.
#![allow(clippy::needless_range_loop)]

use std::path::{Path, PathBuf};

use facesolve::networks::crop::{CropOptions, FaceCrop, FloatImage};
use facesolve::networks::detector::FaceDetector;
use facesolve::networks::landmarks::{FaceMeshLandmarks, landmarks_in_plate};
use facesolve::networks::store::{self, ModelId, ModelStore};
use facesolve::render::Texture;
use facesolve::rig::assets::CANONICAL_FACE_MESH;
use facesolve::rig::regions::{LIP_LOWER_INNER, LIP_UPPER_INNER};
use facesolve_cameras::plate::srgb_to_linear;
use facesolve_cameras::{ColorEncoding, LinearImage, Plate, SampleType};
use nalgebra::Vector2;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::SynthError;

/// Texture side in texels. The lip opening of the canonical UV layout is ~3 texels tall at 1024.
pub const TEXTURE_SIZE: u32 = 1024;
/// Bump when the builder's output changes, so cached textures are rebuilt.
const BUILDER_VERSION: &str = "actor-albedo-v1";
/// Mean luminance the face's texels are scaled to (the demo rig's skin albedo): the photo carries
/// its own exposure, the renderer's lighting sets the plate's.
pub const FACE_LUMINANCE: f64 = 0.45;
/// Linear RGB of the mouth interior and of the teeth.
pub const MOUTH_COLOUR: [f64; 3] = [0.10, 0.03, 0.03];
pub const TEETH_COLOUR: [f64; 3] = [0.80, 0.76, 0.68];
/// The teeth patch, in texels `[x0, x1) x [y0, y1)` (rows near v = 1, which the face never uses),
/// and the UV at its centre that teeth vertices get.
const TEETH_PATCH: [u32; 4] = [16, 48, 8, 40];

pub fn teeth_uv() -> Vector2<f64> {
    let s = TEXTURE_SIZE as f64;
    let [x0, x1, y0, y1] = TEETH_PATCH.map(|v| v as f64);
    Vector2::new(0.5 * (x0 + x1) / s, 1.0 - 0.5 * (y0 + y1) / s)
}

/// What a build recorded, stored beside the cached texture.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AlbedoInfo {
    /// SHA-256 over `inputs` (name=value lines), the cache key.
    pub inputs_sha256: String,
    pub inputs: Vec<(String, String)>,
    pub size: u32,
    pub detection_score: f32,
    pub facemesh_presence: f64,
    /// Triangles flipped (or degenerate) in the photo, filled rather than warped.
    pub flipped_triangles: usize,
    pub warped_texels: usize,
    pub gain: f64,
    /// SHA-256 of the cached texture EXR: a cached texture that does not match is rebuilt,
    /// never loaded.
    #[serde(default)]
    pub texture_sha256: String,
}

/// The texture and where it is cached.
#[derive(Clone, Debug)]
pub struct ActorAlbedo {
    pub texture: Texture,
    pub info: AlbedoInfo,
    pub path: PathBuf,
}

fn albedo_err(e: impl std::fmt::Display) -> SynthError {
    SynthError::Albedo(e.to_string())
}

fn sha_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// The cache inputs: the photo (checked), both models (from the store's manifest), the mesh.
fn inputs(store: &ModelStore) -> Result<(PathBuf, Vec<(String, String)>), SynthError> {
    let photo = store::astronaut_png().map_err(albedo_err)?;
    let manifest = store.manifest().map_err(albedo_err)?;
    let mut v = vec![
        ("builder".to_string(), BUILDER_VERSION.to_string()),
        ("size".to_string(), TEXTURE_SIZE.to_string()),
        (
            "astronaut.png".to_string(),
            store::ASTRONAUT_SHA256.to_string(),
        ),
        (
            CANONICAL_FACE_MESH.file_name.to_string(),
            CANONICAL_FACE_MESH.sha256.to_string(),
        ),
    ];
    for id in ModelId::ALL {
        let e = manifest.models.get(id.stem()).ok_or_else(|| {
            albedo_err(format!(
                "the model manifest has no {}; run `facesolve models fetch`",
                id.stem()
            ))
        })?;
        v.push((format!("{}.onnx", id.stem()), e.onnx_sha256.clone()));
    }
    Ok((photo, v))
}

fn key_of(inputs: &[(String, String)]) -> String {
    let text: String = inputs.iter().map(|(k, v)| format!("{k}={v}\n")).collect();
    sha_hex(text.as_bytes())
}

impl ActorAlbedo {
    /// The cached texture, or a fresh build (networks on the photo) written to the cache.
    /// Errors say what to run when the photo, the mesh or the models are missing.
    pub fn load_or_build() -> Result<Self, SynthError> {
        let store = ModelStore::open_default().map_err(albedo_err)?;
        let (photo, inputs) = inputs(&store)?;
        let key = key_of(&inputs);
        let dir = store.root().join("derived");
        let stem = format!("actor_albedo-{}", &key[..16]);
        let exr = dir.join(format!("{stem}.exr"));
        let json = dir.join(format!("{stem}.json"));
        if let Some(a) = Self::read_cached(&exr, &json, &key) {
            tracing::debug!("actor albedo from the cache: {}", exr.display());
            return Ok(a);
        }
        tracing::info!(
            "building the actor's albedo texture from {}",
            photo.display()
        );
        let (texture, mut info) = build(&store, &photo)?;
        info.inputs_sha256 = key;
        info.inputs = inputs;
        std::fs::create_dir_all(&dir).map_err(|e| SynthError::io(&dir, e))?;
        // Write under temporary names, then rename: concurrent shoots never see half a file.
        // (The temporary keeps its extension: the plate writer picks the format by it.)
        let tmp = |p: &Path| {
            let ext = p.extension().and_then(|e| e.to_str()).unwrap_or("");
            p.with_extension(format!("tmp{}.{ext}", std::process::id()))
        };
        write_texture(&texture, &tmp(&exr))?;
        info.texture_sha256 = store::sha256_file(&tmp(&exr)).map_err(albedo_err)?;
        let text = serde_json::to_string_pretty(&info).expect("info serialises");
        std::fs::write(tmp(&json), text).map_err(|e| SynthError::io(&json, e))?;
        std::fs::rename(tmp(&exr), &exr).map_err(|e| SynthError::io(&exr, e))?;
        std::fs::rename(tmp(&json), &json).map_err(|e| SynthError::io(&json, e))?;
        Ok(Self {
            texture,
            info,
            path: exr,
        })
    }

    fn read_cached(exr: &Path, json: &Path, key: &str) -> Option<Self> {
        let info: AlbedoInfo = serde_json::from_str(&std::fs::read_to_string(json).ok()?).ok()?;
        if info.inputs_sha256 != key {
            return None;
        }
        let found = store::sha256_file(exr).ok()?;
        if found != info.texture_sha256 {
            tracing::warn!(
                "{}: SHA-256 {found} is not the recorded {}; rebuilding the texture",
                exr.display(),
                info.texture_sha256
            );
            return None;
        }
        let img = Plate::read(exr).ok()?.to_linear_f32();
        if img.width != TEXTURE_SIZE || img.height != TEXTURE_SIZE || img.channels != 3 {
            return None;
        }
        let texels = img
            .data
            .chunks_exact(3)
            .map(|c| [c[0] as f64, c[1] as f64, c[2] as f64])
            .collect();
        Some(Self {
            texture: Texture::new(img.width, img.height, texels).ok()?,
            info,
            path: exr.to_path_buf(),
        })
    }
}

fn write_texture(t: &Texture, path: &Path) -> Result<(), SynthError> {
    let img = LinearImage {
        width: t.width,
        height: t.height,
        channels: 3,
        data: t.texels.iter().flatten().map(|&v| v as f32).collect(),
    };
    Plate::from_linear_f32(&img, SampleType::F32, ColorEncoding::Linear)?.write(path)?;
    Ok(())
}

/// A linear-RGB photo, row-major, pixel centres at integers.
pub struct Photo {
    pub width: usize,
    pub height: usize,
    pub pixels: Vec<[f64; 3]>,
}

impl Photo {
    /// Bilinear sample at a photo point, clamped at the borders.
    fn sample(&self, p: [f64; 2]) -> [f64; 3] {
        let x = p[0].clamp(0.0, (self.width - 1) as f64);
        let y = p[1].clamp(0.0, (self.height - 1) as f64);
        let (x0, y0) = (x.floor() as usize, y.floor() as usize);
        let (x1, y1) = ((x0 + 1).min(self.width - 1), (y0 + 1).min(self.height - 1));
        let (fx, fy) = (x - x0 as f64, y - y0 as f64);
        let px = |x: usize, y: usize| self.pixels[y * self.width + x];
        let (a, b, c, d) = (px(x0, y0), px(x1, y0), px(x0, y1), px(x1, y1));
        std::array::from_fn(|k| {
            (a[k] * (1.0 - fx) + b[k] * fx) * (1.0 - fy) + (c[k] * (1.0 - fx) + d[k] * fx) * fy
        })
    }
}

/// Runs the networks on the photo and warps it (the cache fields of the info are left empty).
fn build(store: &ModelStore, photo_path: &Path) -> Result<(Texture, AlbedoInfo), SynthError> {
    let rgb = image::open(photo_path)
        .map_err(|e| albedo_err(format!("{}: {e}", photo_path.display())))?
        .to_rgb8();
    let plate = FloatImage::from_rgb8(&rgb);
    let detector = FaceDetector::load(store).map_err(albedo_err)?;
    let facemesh = FaceMeshLandmarks::load(store).map_err(albedo_err)?;
    let det = detector
        .detect(&plate)
        .map_err(albedo_err)?
        .into_iter()
        .next()
        .ok_or_else(|| albedo_err(format!("{}: no face found", photo_path.display())))?;
    let crop = FaceCrop::from_detection(&det, &CropOptions::default());
    let lm = landmarks_in_plate(&facemesh, &plate, &crop).map_err(albedo_err)?;
    let presence = lm.presence.unwrap_or(1.0);
    if presence < 0.5 {
        return Err(albedo_err(format!(
            "{}: FaceMesh face presence {presence:.2} on the detected face",
            photo_path.display()
        )));
    }
    let photo = Photo {
        width: rgb.width() as usize,
        height: rgb.height() as usize,
        pixels: rgb
            .pixels()
            .map(|p| p.0.map(|v| srgb_to_linear(v as f32 / 255.0) as f64))
            .collect(),
    };
    let (_, triangles, uvs) = facesolve::rig::demo::canonical_mesh()?;
    let warp = warp_to_uv(&photo, &lm.points, &uvs, &triangles, TEXTURE_SIZE as usize);
    let mut texels = warp.texels.clone();
    let gain = normalise_luminance(&mut texels, &warp.covered, FACE_LUMINANCE);
    let near = dilate(
        &mut texels,
        &warp.covered,
        TEXTURE_SIZE as usize,
        DILATION_RINGS,
    );
    push_pull_fill(&mut texels, &near, TEXTURE_SIZE as usize)?;
    paint_mouth(&mut texels, &uvs, TEXTURE_SIZE as usize);
    paint_teeth(&mut texels, TEXTURE_SIZE as usize);
    // The cache stores f32: round now so a fresh build and a cached one render identically.
    for t in &mut texels {
        *t = t.map(|v| v as f32 as f64);
    }
    let info = AlbedoInfo {
        inputs_sha256: String::new(),
        inputs: Vec::new(),
        size: TEXTURE_SIZE,
        detection_score: det.score,
        facemesh_presence: presence,
        flipped_triangles: warp.flipped,
        warped_texels: warp.covered.iter().filter(|&&c| c).count(),
        gain,
        texture_sha256: String::new(),
    };
    tracing::info!(
        "actor albedo: face score {:.2}, presence {:.3}, {} of {} triangles flipped in the photo",
        det.score,
        presence,
        warp.flipped,
        triangles.len()
    );
    Ok((Texture::new(TEXTURE_SIZE, TEXTURE_SIZE, texels)?, info))
}

/// The photo warped into UV space, before filling.
pub struct Warp {
    pub texels: Vec<[f64; 3]>,
    /// Texels whose centre lies in a triangle that is not flipped in the photo.
    pub covered: Vec<bool>,
    pub flipped: usize,
}

/// UV to continuous texel coordinates (texel centres at integers, row 0 at v = 1), as
/// `render::Texture` samples.
fn uv_to_texel(uv: &Vector2<f64>, size: usize) -> [f64; 2] {
    let s = size as f64;
    [uv.x * s - 0.5, (1.0 - uv.y) * s - 0.5]
}

fn cross(a: [f64; 2], b: [f64; 2], c: [f64; 2]) -> f64 {
    (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
}

/// Warps `photo` into a `size` x `size` texture: for each triangle, texel centres inside its UV
/// triangle take the photo at the same barycentric point of its photo triangle (`points[i]` is
/// vertex i's photo position). A triangle whose photo orientation disagrees with the majority's
/// (flipped), or whose photo area is under a quarter pixel, is skipped.
pub fn warp_to_uv(
    photo: &Photo,
    points: &[[f64; 2]],
    uvs: &[Vector2<f64>],
    triangles: &[[u32; 3]],
    size: usize,
) -> Warp {
    let n = size * size;
    let mut texels = vec![[0.0; 3]; n];
    let mut covered = vec![false; n];
    let tex: Vec<[f64; 2]> = uvs.iter().map(|u| uv_to_texel(u, size)).collect();
    // Orientation of each triangle in the photo relative to UV space.
    let relative: Vec<f64> = triangles
        .iter()
        .map(|t| {
            let [a, b, c] = t.map(|i| i as usize);
            cross(points[a], points[b], points[c]) * cross(tex[a], tex[b], tex[c]).signum()
        })
        .collect();
    let majority = relative.iter().filter(|&&r| r > 0.0).count() * 2 >= relative.len();
    let sign = if majority { 1.0 } else { -1.0 };
    let mut flipped = 0;
    for (t, &rel) in triangles.iter().zip(&relative) {
        // Twice the signed area in photo pixels, in the majority's orientation.
        if rel * sign < 0.5 {
            flipped += 1;
            continue;
        }
        let [a, b, c] = t.map(|i| i as usize);
        let (ta, tb, tc) = (tex[a], tex[b], tex[c]);
        let area = cross(ta, tb, tc);
        if area.abs() < 1e-12 {
            continue;
        }
        let lo = |k: usize| ta[k].min(tb[k]).min(tc[k]).ceil().max(0.0) as usize;
        let hi = |k: usize| (ta[k].max(tb[k]).max(tc[k]).floor()).min(size as f64 - 1.0);
        let (x1, y1) = (hi(0), hi(1));
        if x1 < 0.0 || y1 < 0.0 {
            continue;
        }
        for y in lo(1)..=y1 as usize {
            for x in lo(0)..=x1 as usize {
                let q = [x as f64, y as f64];
                let l0 = cross(tb, tc, q) / area;
                let l1 = cross(tc, ta, q) / area;
                let l2 = 1.0 - l0 - l1;
                // Inclusive edges (shared edges map continuously, so either side is right).
                if l0 < -1e-9 || l1 < -1e-9 || l2 < -1e-9 {
                    continue;
                }
                let p = [
                    l0 * points[a][0] + l1 * points[b][0] + l2 * points[c][0],
                    l0 * points[a][1] + l1 * points[b][1] + l2 * points[c][1],
                ];
                let k = y * size + x;
                texels[k] = photo.sample(p);
                covered[k] = true;
            }
        }
    }
    Warp {
        texels,
        covered,
        flipped,
    }
}

fn luminance(c: &[f64; 3]) -> f64 {
    0.2126 * c[0] + 0.7152 * c[1] + 0.0722 * c[2]
}

/// Scales the covered texels so their mean luminance is `target`; returns the gain.
fn normalise_luminance(texels: &mut [[f64; 3]], covered: &[bool], target: f64) -> f64 {
    let (sum, n) = texels
        .iter()
        .zip(covered)
        .filter(|(_, c)| **c)
        .fold((0.0, 0usize), |(s, n), (t, _)| (s + luminance(t), n + 1));
    if n == 0 || sum <= 0.0 {
        return 1.0;
    }
    let gain = target / (sum / n as f64);
    for (t, &c) in texels.iter_mut().zip(covered) {
        if c {
            *t = t.map(|v| (v * gain).min(1.0));
        }
    }
    gain
}

/// Rings of texels around the warped ones filled by dilation before push-pull takes the rest.
const DILATION_RINGS: usize = 48;

/// Grows the valid region by `rings` texels: each invalid texel next to valid ones (8-neighbours)
/// takes their mean, ring by ring, so gaps and flipped triangles get their nearest colours.
/// Returns the grown mask.
pub fn dilate(texels: &mut [[f64; 3]], valid: &[bool], size: usize, rings: usize) -> Vec<bool> {
    let mut mask = valid.to_vec();
    for _ in 0..rings {
        let mut grown = Vec::new();
        for y in 0..size {
            for x in 0..size {
                if mask[y * size + x] {
                    continue;
                }
                let (mut sum, mut n) = ([0.0; 3], 0);
                for (dx, dy) in [
                    (-1, -1),
                    (0, -1),
                    (1, -1),
                    (-1, 0),
                    (1, 0),
                    (-1, 1),
                    (0, 1),
                    (1, 1),
                ] {
                    let (nx, ny) = (x as i64 + dx, y as i64 + dy);
                    if nx < 0 || ny < 0 || nx >= size as i64 || ny >= size as i64 {
                        continue;
                    }
                    let k = ny as usize * size + nx as usize;
                    if mask[k] {
                        for c in 0..3 {
                            sum[c] += texels[k][c];
                        }
                        n += 1;
                    }
                }
                if n > 0 {
                    grown.push((y * size + x, sum.map(|v| v / n as f64)));
                }
            }
        }
        if grown.is_empty() {
            break;
        }
        for (k, c) in grown {
            texels[k] = c;
            mask[k] = true;
        }
    }
    mask
}

/// Push-pull hole filling (Gortler et al. 1996): average the valid texels down a pyramid, then
/// fill each invalid texel from the bilinearly upsampled coarser level. Valid texels keep their
/// values exactly; holes get smooth colours continuing their surroundings.
pub fn push_pull_fill(
    texels: &mut [[f64; 3]],
    valid: &[bool],
    size: usize,
) -> Result<(), SynthError> {
    // Level k: premultiplied colour and weight, side `sides[k]`.
    let mut sides = vec![size];
    let mut pre: Vec<Vec<[f64; 3]>> = vec![
        texels
            .iter()
            .zip(valid)
            .map(|(t, &v)| if v { *t } else { [0.0; 3] })
            .collect(),
    ];
    let mut wt: Vec<Vec<f64>> = vec![valid.iter().map(|&v| if v { 1.0 } else { 0.0 }).collect()];
    while *sides.last().expect("non-empty") > 1 {
        let s = *sides.last().expect("non-empty");
        let h = s.div_ceil(2);
        let (p, w) = (
            pre.last().expect("non-empty"),
            wt.last().expect("non-empty"),
        );
        let mut np = vec![[0.0; 3]; h * h];
        let mut nw = vec![0.0; h * h];
        for y in 0..s {
            for x in 0..s {
                let (i, j) = (y * s + x, (y / 2) * h + x / 2);
                // Each level's weight is capped at 1 so dense regions do not swamp sparse ones.
                let a = w[i].min(1.0);
                let scale = if w[i] > 0.0 { a / w[i] } else { 0.0 };
                for k in 0..3 {
                    np[j][k] += p[i][k] * scale;
                }
                nw[j] += a;
            }
        }
        sides.push(h);
        pre.push(np);
        wt.push(nw);
    }
    let top = pre.len() - 1;
    if wt[top][0] <= 0.0 {
        return Err(SynthError::Albedo(
            "no texel of the texture was warped from the photo".into(),
        ));
    }
    let mut colour: Vec<[f64; 3]> = vec![pre[top][0].map(|v| v / wt[top][0])];
    for k in (0..top).rev() {
        let (s, cs) = (sides[k], sides[k + 1]);
        let coarse = &colour;
        let up = |x: usize, y: usize| -> [f64; 3] {
            let fx = ((x as f64 + 0.5) * 0.5 - 0.5).clamp(0.0, (cs - 1) as f64);
            let fy = ((y as f64 + 0.5) * 0.5 - 0.5).clamp(0.0, (cs - 1) as f64);
            let (x0, y0) = (fx.floor() as usize, fy.floor() as usize);
            let (x1, y1) = ((x0 + 1).min(cs - 1), (y0 + 1).min(cs - 1));
            let (ax, ay) = (fx - x0 as f64, fy - y0 as f64);
            let c = |x: usize, y: usize| coarse[y * cs + x];
            std::array::from_fn(|ch| {
                (c(x0, y0)[ch] * (1.0 - ax) + c(x1, y0)[ch] * ax) * (1.0 - ay)
                    + (c(x0, y1)[ch] * (1.0 - ax) + c(x1, y1)[ch] * ax) * ay
            })
        };
        let mut next = vec![[0.0; 3]; s * s];
        for y in 0..s {
            for x in 0..s {
                let i = y * s + x;
                let w = wt[k][i];
                let a = w.min(1.0);
                let u = up(x, y);
                next[i] = std::array::from_fn(|ch| {
                    let own = if w > 0.0 { pre[k][i][ch] / w } else { 0.0 };
                    own * a + u[ch] * (1.0 - a)
                });
            }
        }
        colour = next;
    }
    for ((t, &v), c) in texels.iter_mut().zip(valid).zip(&colour) {
        if !v {
            *t = *c;
        }
    }
    Ok(())
}

/// The inner lip polygon in texel coordinates (upper contour, then the lower one back) and the
/// centre line between the contours (the mouth bag's UVs lie on it, see `actor.rs`).
pub fn lip_opening(uvs: &[Vector2<f64>], size: usize) -> (Vec<[f64; 2]>, Vec<[f64; 2]>) {
    let t = |i: usize| uv_to_texel(&uvs[i], size);
    let mut polygon: Vec<[f64; 2]> = LIP_UPPER_INNER.iter().map(|&i| t(i)).collect();
    polygon.extend(
        LIP_LOWER_INNER[1..LIP_LOWER_INNER.len() - 1]
            .iter()
            .rev()
            .map(|&i| t(i)),
    );
    let centre = LIP_UPPER_INNER
        .iter()
        .zip(&LIP_LOWER_INNER)
        .map(|(&a, &b)| {
            let (p, q) = (t(a), t(b));
            [0.5 * (p[0] + q[0]), 0.5 * (p[1] + q[1])]
        })
        .collect();
    (polygon, centre)
}

fn inside(poly: &[[f64; 2]], q: [f64; 2]) -> bool {
    let mut c = false;
    for i in 0..poly.len() {
        let (a, b) = (poly[i], poly[(i + 1) % poly.len()]);
        if (a[1] > q[1]) != (b[1] > q[1])
            && q[0] < a[0] + (q[1] - a[1]) * (b[0] - a[0]) / (b[1] - a[1])
        {
            c = !c;
        }
    }
    c
}

fn distance_to_polyline(line: &[[f64; 2]], q: [f64; 2]) -> f64 {
    line.windows(2)
        .map(|w| {
            let (a, b) = (w[0], w[1]);
            let ab = [b[0] - a[0], b[1] - a[1]];
            let l2 = ab[0] * ab[0] + ab[1] * ab[1];
            let t = if l2 > 0.0 {
                (((q[0] - a[0]) * ab[0] + (q[1] - a[1]) * ab[1]) / l2).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let d = [q[0] - a[0] - t * ab[0], q[1] - a[1] - t * ab[1]];
            (d[0] * d[0] + d[1] * d[1]).sqrt()
        })
        .fold(f64::INFINITY, f64::min)
}

/// Texels inside the lip opening, or within 2 texels of its centre line (so bilinear samples
/// near the line, whose footprint reaches a texel diagonal away, read only mouth colour), become
/// the mouth interior's colour.
pub fn paint_mouth(texels: &mut [[f64; 3]], uvs: &[Vector2<f64>], size: usize) {
    let (poly, centre) = lip_opening(uvs, size);
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for p in &poly {
        for k in 0..2 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    let y0 = (lo[1] - 2.0).floor().max(0.0) as usize;
    let y1 = ((hi[1] + 2.0).ceil() as usize).min(size - 1);
    let x0 = (lo[0] - 2.0).floor().max(0.0) as usize;
    let x1 = ((hi[0] + 2.0).ceil() as usize).min(size - 1);
    for y in y0..=y1 {
        for x in x0..=x1 {
            let q = [x as f64, y as f64];
            if inside(&poly, q) || distance_to_polyline(&centre, q) <= 2.0 {
                texels[y * size + x] = MOUTH_COLOUR;
            }
        }
    }
}

fn paint_teeth(texels: &mut [[f64; 3]], size: usize) {
    let [x0, x1, y0, y1] = TEETH_PATCH.map(|v| v as usize);
    for y in y0..y1 {
        for x in x0..x1 {
            texels[y * size + x] = TEETH_COLOUR;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A cached texture is loaded only when its SHA-256 is the recorded one: truncated or
    /// altered, it is rebuilt (read_cached gives None), never loaded.
    #[test]
    fn cached_texture_is_verified_before_it_is_loaded() {
        let dir = tempfile::tempdir().unwrap();
        let (exr, json) = (dir.path().join("a.exr"), dir.path().join("a.json"));
        let n = TEXTURE_SIZE as usize;
        let texels = (0..n * n)
            .map(|i| [(i % 7) as f64 * 0.125, 0.25, 0.5])
            .collect();
        let texture = Texture::new(TEXTURE_SIZE, TEXTURE_SIZE, texels).unwrap();
        write_texture(&texture, &exr).unwrap();
        let info = AlbedoInfo {
            inputs_sha256: "k".into(),
            inputs: Vec::new(),
            size: TEXTURE_SIZE,
            detection_score: 0.9,
            facemesh_presence: 1.0,
            flipped_triangles: 0,
            warped_texels: 0,
            gain: 1.0,
            texture_sha256: store::sha256_file(&exr).unwrap(),
        };
        std::fs::write(&json, serde_json::to_string(&info).unwrap()).unwrap();
        let cached = ActorAlbedo::read_cached(&exr, &json, "k").expect("a whole file loads");
        assert_eq!(cached.texture.texels, texture.texels);
        let bytes = std::fs::read(&exr).unwrap();
        std::fs::write(&exr, &bytes[..bytes.len() - 1000]).unwrap();
        assert!(
            ActorAlbedo::read_cached(&exr, &json, "k").is_none(),
            "truncated"
        );
        let mut flipped = bytes.clone();
        let last = flipped.len() - 1;
        flipped[last] ^= 1;
        std::fs::write(&exr, &flipped).unwrap();
        assert!(
            ActorAlbedo::read_cached(&exr, &json, "k").is_none(),
            "one bit changed"
        );
        std::fs::write(&exr, &bytes).unwrap();
        assert!(ActorAlbedo::read_cached(&exr, &json, "k").is_some());
    }

    /// A smooth colour field over the plane.
    fn field(p: [f64; 2]) -> [f64; 3] {
        [
            0.5 + 0.3 * (p[0] * 0.05).sin(),
            0.5 + 0.3 * (p[1] * 0.07).cos(),
            0.2 + 0.001 * (p[0] + p[1]),
        ]
    }

    fn photo() -> Photo {
        let (w, h) = (200, 160);
        Photo {
            width: w,
            height: h,
            pixels: (0..w * h)
                .map(|i| field([(i % w) as f64, (i / w) as f64]))
                .collect(),
        }
    }

    /// Two triangles covering a UV square, seen in the photo through an affine map; a third
    /// triangle is flipped in the photo.
    #[test]
    fn warp_is_the_affine_map_and_flipped_triangles_are_skipped() {
        let uvs = vec![
            Vector2::new(0.1, 0.1),
            Vector2::new(0.9, 0.1),
            Vector2::new(0.9, 0.9),
            Vector2::new(0.1, 0.9),
            Vector2::new(0.5, 0.98),
        ];
        // photo = A texel + b, with a rotation and a non-uniform scale.
        let size = 64;
        let map = |t: [f64; 2]| {
            [
                20.0 + 2.0 * t[0] + 0.3 * t[1],
                15.0 - 0.2 * t[0] + 1.8 * t[1],
            ]
        };
        let mut points: Vec<[f64; 2]> = uvs.iter().map(|u| map(uv_to_texel(u, size))).collect();
        // Vertex 4 is pulled across edge 3-2 in the photo, folding its triangle over.
        points[4] = map(uv_to_texel(&Vector2::new(0.5, 0.8), size));
        let tris = [[0, 1, 2], [0, 2, 3], [3, 2, 4]];
        let w = warp_to_uv(&photo(), &points, &uvs, &tris, size);
        assert_eq!(w.flipped, 1);
        let mut checked = 0;
        for y in 0..size {
            for x in 0..size {
                let k = y * size + x;
                let u = Vector2::new(
                    (x as f64 + 0.5) / size as f64,
                    1.0 - (y as f64 + 0.5) / size as f64,
                );
                let in_square = (0.1..=0.9).contains(&u.x) && (0.1..=0.9).contains(&u.y);
                assert_eq!(w.covered[k], in_square, "texel {x},{y}");
                if in_square {
                    let want = photo().sample(map([x as f64, y as f64]));
                    for ch in 0..3 {
                        assert!((w.texels[k][ch] - want[ch]).abs() < 1e-9);
                    }
                    checked += 1;
                }
            }
        }
        assert!(checked > 1500, "{checked}");
    }

    #[test]
    fn dilation_takes_the_nearest_colours_and_push_pull_the_rest() {
        let size = 16;
        let mut t = vec![[0.0; 3]; size * size];
        let mut valid = vec![false; size * size];
        for y in 0..size {
            for x in 0..size {
                let k = y * size + x;
                if x < 4 {
                    t[k] = [1.0, 0.0, 0.0];
                    valid[k] = true;
                } else if x >= 12 {
                    t[k] = [0.0, 0.0, 1.0];
                    valid[k] = true;
                }
            }
        }
        let before = t.clone();
        let grown = dilate(&mut t, &valid, size, 2);
        for y in 0..size {
            for x in 0..size {
                let k = y * size + x;
                assert_eq!(grown[k], !(6..10).contains(&x), "{x} {y}");
                if valid[k] {
                    assert_eq!(t[k], before[k]);
                } else if x < 6 {
                    assert_eq!(t[k], [1.0, 0.0, 0.0]);
                } else if x >= 10 {
                    assert_eq!(t[k], [0.0, 0.0, 1.0]);
                }
            }
        }
        push_pull_fill(&mut t, &grown, size).unwrap();
        // The middle strip is a blend, redder on the red side.
        assert!(t[3 * size + 6][0] > t[3 * size + 9][0]);
        assert!(t.iter().all(|c| (c.iter().sum::<f64>() - 1.0).abs() < 1e-9));
    }

    #[test]
    fn push_pull_keeps_valid_texels_and_fills_holes_from_their_neighbours() {
        let size = 32;
        let mut t = vec![[0.0; 3]; size * size];
        let mut valid = vec![false; size * size];
        for y in 0..size {
            for x in 0..size {
                // Valid on the left half (red) and a small blue block at the right edge.
                let k = y * size + x;
                if x < 16 {
                    t[k] = [1.0, 0.0, 0.0];
                    valid[k] = true;
                } else if x >= 30 && (10..14).contains(&y) {
                    t[k] = [0.0, 0.0, 1.0];
                    valid[k] = true;
                }
            }
        }
        let before = t.clone();
        push_pull_fill(&mut t, &valid, size).unwrap();
        for k in 0..t.len() {
            if valid[k] {
                assert_eq!(t[k], before[k]);
            }
            let sum: f64 = t[k].iter().sum();
            assert!((sum - 1.0).abs() < 1e-9, "fills are convex blends");
        }
        // Next to the blue block the fill is bluer than far from it (push-pull alone is blurry:
        // `dilate` gives the nearest colours first).
        assert!(t[12 * size + 29][2] > 0.4, "{:?}", t[12 * size + 29]);
        assert!(t[12 * size + 29][2] > 2.0 * t[28 * size + 29][2]);
        assert!(t[5 * size + 17][0] > t[5 * size + 29][0]);
        let mut empty = vec![[0.0; 3]; 16];
        assert!(push_pull_fill(&mut empty, &[false; 16], 4).is_err());
    }

    #[test]
    fn the_mouth_opening_is_dark_and_the_teeth_patch_is_free_of_the_face() {
        let (_, tris, uvs) =
            facesolve::rig::demo::canonical_mesh().unwrap_or_else(|e| panic!("{e}"));
        let size = TEXTURE_SIZE as usize;
        let mut t = vec![[0.5; 3]; size * size];
        paint_mouth(&mut t, &uvs, size);
        let (_, centre) = lip_opening(&uvs, size);
        let dark = t.iter().filter(|c| **c == MOUTH_COLOUR).count();
        assert!(dark > 200, "{dark} mouth texels");
        // The centre line's bilinear footprint is all mouth colour.
        for w in centre.windows(2) {
            for s in 0..10 {
                let a = s as f64 / 10.0;
                let q = [
                    w[0][0] + a * (w[1][0] - w[0][0]),
                    w[0][1] + a * (w[1][1] - w[0][1]),
                ];
                for (dx, dy) in [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0, 1.0)] {
                    let (x, y) = ((q[0].floor() + dx) as usize, (q[1].floor() + dy) as usize);
                    assert_eq!(t[y * size + x], MOUTH_COLOUR, "centre line at {q:?}");
                }
            }
        }
        // No face triangle reaches the teeth patch (with a texel of margin).
        let tex: Vec<[f64; 2]> = uvs.iter().map(|u| uv_to_texel(u, size)).collect();
        let [x0, x1, y0, y1] = TEETH_PATCH.map(|v| v as f64);
        for tri in &tris {
            let ys = tri.map(|i| tex[i as usize][1]);
            let xs = tri.map(|i| tex[i as usize][0]);
            let overlaps = xs.iter().cloned().fold(f64::MIN, f64::max) > x0 - 2.0
                && xs.iter().cloned().fold(f64::MAX, f64::min) < x1 + 2.0
                && ys.iter().cloned().fold(f64::MIN, f64::max) > y0 - 2.0
                && ys.iter().cloned().fold(f64::MAX, f64::min) < y1 + 2.0;
            assert!(!overlaps, "triangle {tri:?} reaches the teeth patch");
        }
    }
}
