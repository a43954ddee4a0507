//! Per-pixel shading: perspective-correct barycentrics from ray-space edge functions, albedo
//! (per-vertex or bilinear texture), SH Lambertian shading; and the local Jacobians the
//! derivative passes contract with parameter tangents or adjoints.

use facesolve_calib::PinholeCamera;
use nalgebra::Vector3;
use rayon::prelude::*;

use super::geometry::{Frame, ray};
use super::raster::NO_TRIANGLE;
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

pub(crate) fn local(
    frame: &Frame,
    camera: &PinholeCamera,
    scene: &Scene,
    tri: usize,
    x: usize,
    y: usize,
    derivs: bool,
) -> Local {
    let t = scene.mesh.triangles[tri];
    let verts = t.map(|i| i as usize);
    let r = ray(camera, x as f64, y as f64);
    let c = &frame.tri_c[tri];
    let m = [r.dot(&c[0]), r.dot(&c[1]), r.dot(&c[2])];
    let inv_s = 1.0 / (m[0] + m[1] + m[2]);
    let b = m.map(|v| v * inv_s);
    let nsum: Vector3<f64> = (0..3).map(|i| frame.normals[verts[i]] * b[i]).sum();
    let nlen = nsum.norm();
    let n = nsum / nlen;
    let transfer = sh_transfer(&n);
    let mut out = Local {
        tri,
        verts,
        r,
        b,
        inv_s,
        transfer,
        ..Default::default()
    };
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
        let (shade, grad) = scene.lighting.shade_with_gradient(&n);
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
        let mut shade = [0.0; 3];
        for (tj, lj) in transfer.iter().zip(&scene.lighting.coefficients) {
            for ch in 0..3 {
                shade[ch] += tj * lj[ch];
            }
        }
        out.shade = shade;
    }
    for ch in 0..3 {
        out.colour[ch] = out.albedo[ch] * out.shade[ch];
    }
    out
}

/// The image before antialiasing: surface colour at covered pixel centres, background elsewhere.
pub(crate) fn shade_image(frame: &Frame, camera: &PinholeCamera, scene: &Scene) -> RgbImage {
    let w = frame.width as usize;
    let mut pixels = match scene.background {
        Background::Colour(c) => vec![*c; w * frame.height as usize],
        Background::Image(img) => img.pixels.clone(),
    };
    pixels.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        let ids = &frame.tri_id[y * w..(y + 1) * w];
        for (x, (px, &id)) in row.iter_mut().zip(ids).enumerate() {
            if id != NO_TRIANGLE {
                *px = local(frame, camera, scene, id as usize, x, y, false).colour;
            }
        }
    });
    RgbImage {
        width: frame.width,
        height: frame.height,
        pixels,
    }
}
