//! Per-pixel shading: perspective-correct barycentrics from ray-space edge functions, albedo
//! (per-vertex or bilinear texture), SH Lambertian shading; and the local Jacobians the
//! derivative passes contract with parameter tangents or adjoints.

use facesolve_calib::PinholeCamera;
use nalgebra::{Vector2, Vector3};
use rayon::prelude::*;

use super::geometry::{Frame, PixelRect, ray};
use super::raster::NO_TRIANGLE;
use super::seams::smooth_colour;
use super::sh::{SH_COUNT, sh_transfer};
use super::texture::Footprint;
use super::{Albedo, Background, RgbImage, Scene};

/// The shading of one pixel centre and, when asked, its derivatives.
#[derive(Clone, Debug, Default)]
pub(crate) struct Local {
    pub tri: usize,
    pub verts: [usize; 3],
    pub r: Vector3<f64>,
    /// Perspective-correct barycentrics.
    pub b: [f64; 3],
    pub inv_s: f64,
    pub albedo: [f64; 3],
    /// Outgoing radiance of a unit albedo.
    pub shade: [f64; 3],
    pub colour: [f64; 3],
    pub transfer: [f64; SH_COUNT],
    /// d colour[ch] / d b_i (all other inputs fixed).
    pub k_b: [[f64; 3]; 3],
    /// d colour[ch] / d (sum_i b_i n_i), the unnormalised interpolated normal.
    pub k_n: [[f64; 3]; 3],
    pub footprint: Footprint,
}

/// The shading through ray `r` (unit z) on the plane of triangle `tri`, into `out`: at a pixel
/// centre, an edge point between pixel centres, or a neighbour's pixel (`seams.rs`). Fields
/// that only derivatives use (`k_b`, `k_n`) are left as they were when `derivs` is false.
#[inline]
pub(crate) fn local_ray_into(
    frame: &Frame,
    _camera: &PinholeCamera,
    scene: &Scene,
    tri: usize,
    r: Vector3<f64>,
    derivs: bool,
    out: &mut Local,
) {
    let t = scene.mesh.triangles[tri];
    let verts = t.map(|i| i as usize);
    let c = &frame.tri_c[tri];
    let m = [r.dot(&c[0]), r.dot(&c[1]), r.dot(&c[2])];
    let inv_s = 1.0 / (m[0] + m[1] + m[2]);
    let b = m.map(|v| v * inv_s);
    let nsum: Vector3<f64> = (0..3).map(|i| frame.normals[verts[i]] * b[i]).sum();
    let nlen = nsum.norm();
    let n = nsum / nlen;
    let transfer = sh_transfer(&n);
    out.tri = tri;
    out.verts = verts;
    out.r = r;
    out.b = b;
    out.inv_s = inv_s;
    out.transfer = transfer;
    out.albedo = [0.0; 3];
    // d albedo[ch] / d b_i
    let mut da_db = [[0.0; 3]; 3];
    match scene.albedo {
        Albedo::PerVertex(colours) => {
            for i in 0..3 {
                let a = colours[verts[i]];
                for ch in 0..3 {
                    out.albedo[ch] += b[i] * a[ch];
                    da_db[ch][i] = a[ch];
                }
            }
        }
        Albedo::Texture(tex) => {
            let uvs = scene
                .mesh
                .uvs
                .as_ref()
                .expect("validated: texture needs UVs");
            let uv = uvs[verts[0]] * b[0] + uvs[verts[1]] * b[1] + uvs[verts[2]] * b[2];
            let (a, d_uv, fp) = tex.sample(&uv);
            out.albedo = a;
            out.footprint = fp;
            for i in 0..3 {
                let uvi = uvs[verts[i]];
                for ch in 0..3 {
                    da_db[ch][i] = d_uv[ch][0] * uvi.x + d_uv[ch][1] * uvi.y;
                }
            }
        }
    }
    if derivs {
        let (shade, grad) = frame.shade.shade_with_gradient(&n);
        out.shade = shade;
        for ch in 0..3 {
            let g = Vector3::from(grad[ch]);
            // Shading sees the normalised normal: project onto the tangent plane, scale by 1/|n|.
            let gp = (g - n * n.dot(&g)) / nlen;
            let kn = gp * out.albedo[ch];
            out.k_n[ch] = [kn.x, kn.y, kn.z];
            for i in 0..3 {
                out.k_b[ch][i] = shade[ch] * da_db[ch][i] + kn.dot(&frame.normals[verts[i]]);
            }
        }
    } else {
        out.shade = frame.shade.shade(&n);
    }
    for ch in 0..3 {
        out.colour[ch] = out.albedo[ch] * out.shade[ch];
    }
}

/// Number of triangle-level tangent inputs of a pixel's colour: the tangents of the three
/// edge functions `c_i` and of the interpolated normal (`dn_a`, `dn_b - dn_a`, `dn_c - dn_a`).
pub(crate) const TRI_INPUTS: usize = 18;

/// d colour / d (triangle tangent inputs) in factored form: with `dm_i = r . dc_i` and
/// `dn = dn_a + b1 (dn_b - dn_a) + b2 (dn_c - dn_a)`, a colour tangent is
/// `q . dm + kn . dn`, from `db_i = (dm_i - b_i sum_j dm_j) / S`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct PixelJacobian {
    rx: f64,
    ry: f64,
    b1: f64,
    b2: f64,
    q: [[f64; 3]; 3],
    kn: [[f64; 3]; 3],
}

pub(crate) fn jacobian(l: &Local) -> PixelJacobian {
    let mut q = [[0.0; 3]; 3];
    for ch in 0..3 {
        let kb = &l.k_b[ch];
        let kbb = kb[0] * l.b[0] + kb[1] * l.b[1] + kb[2] * l.b[2];
        for i in 0..3 {
            q[ch][i] = (kb[i] - kbb) * l.inv_s;
        }
    }
    PixelJacobian {
        rx: l.r.x,
        ry: l.r.y,
        b1: l.b[1],
        b2: l.b[2],
        q,
        kn: l.k_n,
    }
}

#[inline]
pub(crate) fn contract(j: &PixelJacobian, x: &[f64; TRI_INPUTS]) -> [f64; 3] {
    let dm = [
        x[0] * j.rx + x[1] * j.ry + x[2],
        x[3] * j.rx + x[4] * j.ry + x[5],
        x[6] * j.rx + x[7] * j.ry + x[8],
    ];
    let dn = [
        x[9] + j.b1 * x[12] + j.b2 * x[15],
        x[10] + j.b1 * x[13] + j.b2 * x[16],
        x[11] + j.b1 * x[14] + j.b2 * x[17],
    ];
    std::array::from_fn(|ch| {
        let (q, kn) = (&j.q[ch], &j.kn[ch]);
        q[0] * dm[0] + q[1] * dm[1] + q[2] * dm[2] + kn[0] * dn[0] + kn[1] * dn[1] + kn[2] * dn[2]
    })
}

/// Colour at a pixel centre: the lean path of `local` for plain renders.
#[inline]
pub(crate) fn colour(frame: &Frame, scene: &Scene, tri: usize, r: Vector3<f64>) -> [f64; 3] {
    let ts = &frame.tri_shade[tri];
    let inv_s = 1.0 / r.dot(&ts.s);
    let nsum = ts.normal * r * inv_s;
    let n = nsum / nsum.norm();
    let shade = frame.shade.shade(&n);
    let albedo = match scene.albedo {
        Albedo::PerVertex(_) => ts.attr.map(|a| a.dot(&r) * inv_s),
        Albedo::Texture(tex) => {
            tex.sample_colour(&(Vector2::new(ts.attr[0].dot(&r), ts.attr[1].dot(&r)) * inv_s))
        }
    };
    std::array::from_fn(|ch| albedo[ch] * shade[ch])
}

/// What the next `shade_image` into the same image may skip: outside `dirty` the image holds
/// the background `colour` (`dirty` is `None` when nothing was drawn).
#[derive(Clone, Copy, Debug)]
pub(crate) struct BackgroundState {
    colour: [f64; 3],
    dirty: Option<PixelRect>,
}

/// The image before antialiasing: surface colour at covered pixel centres, background elsewhere.
/// Over a constant background colour, only the previous render's drawn rectangle is refilled.
pub(crate) fn shade_image(
    frame: &Frame,
    camera: &PinholeCamera,
    scene: &Scene,
    out: &mut RgbImage,
    state: &mut Option<BackgroundState>,
) {
    let w = frame.width as usize;
    let h = frame.height as usize;
    let resized =
        out.width != frame.width || out.height != frame.height || out.pixels.len() != w * h;
    out.width = frame.width;
    out.height = frame.height;
    out.pixels.resize(w * h, [0.0; 3]);
    let reuse = match (scene.background, *state) {
        (Background::Colour(c), Some(s)) if !resized && s.colour == *c => Some(s.dirty),
        _ => None,
    };
    let covered = frame.covered;
    // The same values `ray` gives, without a division per pixel.
    let ray_x: Vec<f64> = (0..w).map(|x| ray(camera, x as f64, 0.0).x).collect();
    out.pixels
        .par_chunks_mut(w)
        .enumerate()
        .for_each(|(y, row)| {
            match (reuse, scene.background) {
                (Some(Some(d)), Background::Colour(c)) if d.contains_row(y) => {
                    row[d.x0..=d.x1].fill(*c)
                }
                (Some(_), _) => {}
                (None, Background::Colour(c)) => row.fill(*c),
                (None, Background::Image(img)) => {
                    row.copy_from_slice(&img.pixels[y * w..(y + 1) * w])
                }
            }
            let Some(r) = covered.filter(|r| r.contains_row(y)) else {
                return;
            };
            let ids = &frame.tri_id[y * w..(y + 1) * w];
            let ry = ray(camera, 0.0, y as f64).y;
            let mut scratch = Vec::new();
            for x in r.x0..=r.x1 {
                let id = ids[x];
                if id != NO_TRIANGLE {
                    let ray = Vector3::new(ray_x[x], ry, 1.0);
                    let p = Vector2::new(x as f64, y as f64);
                    row[x] = smooth_colour(frame, scene, id as usize, &p, ray, &mut scratch);
                }
            }
        });
    *state = match scene.background {
        Background::Colour(c) => Some(BackgroundState {
            colour: *c,
            dirty: covered,
        }),
        Background::Image(_) => None,
    };
}

/// Records that antialiasing wrote the pixels of `r` (so the next render refills them).
pub(crate) fn mark_dirty(state: &mut Option<BackgroundState>, r: PixelRect) {
    if let Some(s) = state {
        s.dirty = Some(s.dirty.map_or(r, |d| d.union(r)));
    }
}
