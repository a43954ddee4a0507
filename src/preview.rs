//! A rig rendered on its own, as `facesolve render` shows it: any rig spec loaded (plain OBJ
//! meshes too), a pose framing the rig in a camera, and the check of the renderer's tangent
//! images against central differences of the antialiased render, per parameter type. The
//! shading is the energies' [`Appearance::for_rig`], so a preview looks as the solver renders.
//! Not for the solve itself (`energies`, `pipeline`) nor for printing (`cli/render.rs`).

use std::path::{Path, PathBuf};

use nalgebra::Vector3;

use crate::calib::PinholeCamera;
use crate::cameras::plate::linear_to_srgb;
use crate::energies::Appearance;
use crate::mesh::TriangleMesh;
use crate::render::{
    Albedo, AlbedoParam, AlbedoSelection, Background, MeshTopology, ParameterSet, Render,
    RenderError, Renderer, RgbImage, SH_COUNT, Scene,
};
use crate::rig::{
    DemoOptions, EulerXyz, ParamId, ParamSelection, Pose, Rig, RigData, RigError, RigParams,
};

#[derive(Debug, thiserror::Error)]
pub enum PreviewError {
    #[error(transparent)]
    Rig(#[from] RigError),
    #[error(transparent)]
    Render(#[from] RenderError),
    #[error("{0}")]
    Options(String),
    #[error("{path}: {message}")]
    Write { path: PathBuf, message: String },
}

/// How `load_rig` reads a spec.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RigLoadOptions {
    /// Loop subdivision levels (the demo rig only).
    pub subdivisions: u32,
    /// Metres per OBJ unit for a plain .obj mesh (0.01 for centimetres).
    pub obj_scale: f64,
}

impl Default for RigLoadOptions {
    fn default() -> Self {
        Self {
            subdivisions: 0,
            obj_scale: 1.0,
        }
    }
}

/// `demo`, a rig directory (or its rig.toml), a .glb/.gltf rig (`Rig::load`), or a plain .obj
/// mesh (rig frame: +z front, y up), which becomes a rig with no blendshapes.
pub fn load_rig(spec: &str, options: &RigLoadOptions) -> Result<Rig, PreviewError> {
    if spec == "demo" {
        return Ok(Rig::demo(&DemoOptions {
            subdivisions: options.subdivisions,
            ..Default::default()
        })?);
    }
    if options.subdivisions != 0 {
        return Err(PreviewError::Options(
            "--subdivide applies to the demo rig only".into(),
        ));
    }
    let is_obj = Path::new(spec)
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("obj"));
    if is_obj {
        let mesh = crate::rig::obj::read_mesh(Path::new(spec), options.obj_scale)?;
        return Ok(Rig::new(RigData {
            name: spec.to_string(),
            neutral: mesh.positions,
            triangles: mesh.triangles,
            uvs: mesh.uvs,
            ..Default::default()
        })?);
    }
    Ok(Rig::load(spec)?)
}

/// The rig facing the camera, centred on its optical axis, at the distance where the rig's
/// larger extent covers ~60% of the image's smaller side; expressed in the reference frame.
pub fn framing_pose(rig: &Rig, camera: &PinholeCamera) -> Pose {
    let (lo, hi) = rig.bounds();
    let centre = (lo + hi) / 2.0;
    let extent = (hi.x - lo.x).max(hi.y - lo.y);
    let f = camera.fx.min(camera.fy);
    let side = camera.width.min(camera.height) as f64;
    let distance = f * extent / (0.6 * side) + (hi.z - lo.z) / 2.0;
    let facing = Pose::facing_camera(distance);
    let r_f = facing.matrix();
    // Through the principal point: the rig centre on the optical axis.
    let t_f = Vector3::new(0.0, 0.0, distance) - r_f * centre;
    // Camera frame to reference frame: x_ref = R_c^T (x_cam - t_c).
    let rc = camera.rt_cam_ref.matrix().transpose();
    Pose {
        rotation: EulerXyz::from_matrix(&(rc * r_f)),
        translation: rc * (t_f - camera.rt_cam_ref.translation),
    }
}

/// The rig's appearance with a key light above and beside `camera` (`Appearance::for_rig`)
/// in front of `background` (linear RGB).
pub fn appearance(rig: &Rig, camera: &PinholeCamera, background: [f64; 3]) -> Appearance {
    let towards_light = camera.rt_cam_ref.matrix().transpose() * Vector3::new(0.3, -0.5, -1.0);
    Appearance {
        background,
        ..Appearance::for_rig(rig, towards_light)
    }
}

/// Renders `mesh` as `appearance` shades it.
pub fn render(
    renderer: &Renderer,
    mesh: &TriangleMesh,
    topology: &MeshTopology,
    appearance: &Appearance,
) -> Result<Render, RenderError> {
    let background = Background::Colour(appearance.background);
    renderer.render(&Scene {
        mesh,
        topology,
        albedo: &appearance.albedo,
        lighting: &appearance.lighting,
        background: &background,
    })
}

/// Marks pixels whose 4-neighbours see a different triangle: the visible triangle edges.
pub fn draw_wireframe(render: &Render, image: &mut RgbImage) {
    let (w, h) = (image.width, image.height);
    let mut marks = Vec::new();
    for y in 0..h {
        for x in 0..w {
            let t = render.triangle_at(x, y);
            let right = (x + 1 < w).then(|| render.triangle_at(x + 1, y));
            let down = (y + 1 < h).then(|| render.triangle_at(x, y + 1));
            if t.is_some() && [right, down].into_iter().flatten().any(|n| n != t) {
                marks.push((y * w + x) as usize);
            }
        }
    }
    for i in marks {
        image.pixels[i] = [0.9, 0.9, 0.3];
    }
}

/// Writes `.png` (sRGB, 8 bit, clamped to [0, 1]) or `.exr` (linear, 32-bit float), by the
/// path's extension.
pub fn write_image(path: &Path, image: &RgbImage) -> Result<(), PreviewError> {
    let failed = |what: &str, e: &dyn std::fmt::Display| PreviewError::Write {
        path: path.to_path_buf(),
        message: format!("writing {what}: {e}"),
    };
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    match ext.as_deref() {
        Some("png") => {
            let bytes: Vec<u8> = image
                .pixels
                .iter()
                .flat_map(|p| {
                    p.map(|v| (linear_to_srgb(v.clamp(0.0, 1.0) as f32) * 255.0).round() as u8)
                })
                .collect();
            image::save_buffer(
                path,
                &bytes,
                image.width,
                image.height,
                image::ExtendedColorType::Rgb8,
            )
            .map_err(|e| failed("PNG", &e))
        }
        Some("exr") => {
            let w = image.width as usize;
            exr::prelude::write_rgb_file(path, w, image.height as usize, |x, y| {
                let p = image.pixels[y * w + x];
                (p[0] as f32, p[1] as f32, p[2] as f32)
            })
            .map_err(|e| failed("EXR", &e))
        }
        _ => Err(PreviewError::Write {
            path: path.to_path_buf(),
            message: "the output must end in .png or .exr".into(),
        }),
    }
}

/// The agreement of one parameter type's tangent images with central differences.
#[derive(Clone, Debug, PartialEq)]
pub struct KindError {
    /// "rigid rotation", "rigid translation", "jaw", "blendshape", "lighting" or "albedo".
    pub kind: String,
    pub parameters: usize,
    /// The largest relative L2 error `|tangent - fd| / |fd|` over its parameters.
    pub max_relative: f64,
}

/// One pixel's share of a parameter's relative L2 error, and what the renders see there.
#[derive(Clone, Debug, PartialEq)]
pub struct WorstPixel {
    pub share: f64,
    pub param: String,
    pub x: u32,
    pub y: u32,
    pub tangent: [f64; 3],
    pub fd: [f64; 3],
    /// Triangles at the pixel in the base, plus-step and minus-step renders.
    pub triangles: [Option<u32>; 3],
}

/// What `check_gradients` measured.
#[derive(Clone, Debug, PartialEq)]
pub struct GradientCheck {
    /// In the order the kinds were first met.
    pub by_kind: Vec<KindError>,
    /// The pixels contributing most to the rig parameters' errors, largest share first.
    pub worst: Vec<WorstPixel>,
    /// The evaluated mesh's triangles (to relate the worst pixels' triangles).
    pub triangles: Vec<[u32; 3]>,
}

impl GradientCheck {
    pub fn max_relative(&self) -> f64 {
        self.by_kind
            .iter()
            .map(|k| k.max_relative)
            .fold(0.0, f64::max)
    }
}

fn relative_l2(tangent: &[[f64; 3]], fd: &[[f64; 3]]) -> f64 {
    let (mut num, mut den) = (0.0, 0.0);
    for (a, b) in tangent.iter().flatten().zip(fd.iter().flatten()) {
        num += (a - b).powi(2);
        den += b.powi(2);
    }
    if den == 0.0 {
        // Neither moves the image: agreement iff the tangent is zero too.
        num.sqrt()
    } else {
        (num / den).sqrt()
    }
}

fn difference(plus: &RgbImage, minus: &RgbImage, h: f64) -> Vec<[f64; 3]> {
    plus.pixels
        .iter()
        .zip(&minus.pixels)
        .map(|(a, b)| std::array::from_fn(|c| (a[c] - b[c]) / (2.0 * h)))
        .collect()
}

/// Compares the renderer's tangent images with central differences of step `h`: every rig
/// parameter, every lighting coefficient, and the albedo of the three corners of the triangle at
/// the principal point. `worst_pixels` > 0 also collects that many worst pixels of the rig
/// parameters. `progress` is called once per parameter checked.
pub fn check_gradients(
    rig: &Rig,
    renderer: &Renderer,
    params: &RigParams,
    shade: &Appearance,
    h: f64,
    worst_pixels: usize,
    progress: &dyn Fn(),
) -> Result<GradientCheck, PreviewError> {
    let selection = ParamSelection::all(rig.blendshapes().len());
    let (mesh, tangents) = rig.evaluate_with_tangents(params, &selection)?;
    let topology = MeshTopology::new(&mesh.triangles);
    let base = render(renderer, &mesh, &topology, shade)?;
    // Albedo entries that show: the corners of the triangle at the principal point.
    let (cx, cy) = (
        renderer.camera.cx.round() as u32,
        renderer.camera.cy.round() as u32,
    );
    let centre_tri = base.triangle_at(cx, cy).ok_or_else(|| {
        PreviewError::Options(
            "the rig does not cover the image centre; give a --pose that does".into(),
        )
    })?;
    let albedo_params: Vec<AlbedoParam> = mesh.triangles[centre_tri as usize]
        .iter()
        .enumerate()
        .map(|(i, &v)| AlbedoParam {
            index: v as usize,
            channel: i,
        })
        .collect();
    let albedo_sel = AlbedoSelection::Some(albedo_params.clone());
    let pset = ParameterSet {
        vertex: Some(&tangents),
        lighting: true,
        albedo: Some(&albedo_sel),
    };
    let background = Background::Colour(shade.background);
    let scene = Scene {
        mesh: &mesh,
        topology: &topology,
        albedo: &shade.albedo,
        lighting: &shade.lighting,
        background: &background,
    };
    let images = renderer.tangents(&scene, &base, &pset)?;
    let nrig = selection.len();
    let mut by_kind: Vec<KindError> = Vec::new();
    let mut record = |kind: &str, err: f64| match by_kind.iter_mut().find(|k| k.kind == kind) {
        Some(e) => {
            e.parameters += 1;
            e.max_relative = e.max_relative.max(err);
        }
        None => by_kind.push(KindError {
            kind: kind.to_string(),
            parameters: 1,
            max_relative: err,
        }),
    };
    let mut worst: Vec<WorstPixel> = Vec::new();
    for (k, id) in selection.0.iter().enumerate() {
        let kind = match id {
            ParamId::Rotation(_) => "rigid rotation",
            ParamId::Translation(_) => "rigid translation",
            ParamId::JawRotation(_) | ParamId::JawTranslation(_) => "jaw",
            ParamId::Blendshape(_) => "blendshape",
        };
        let render_at = |delta: f64| -> Result<Render, PreviewError> {
            let mut p = params.clone();
            p.set(*id, p.get(*id) + delta);
            let m = rig.evaluate(&p)?;
            Ok(render(renderer, &m, &topology, shade)?)
        };
        let (plus, minus) = (render_at(h)?, render_at(-h)?);
        let fd = difference(plus.image(), minus.image(), h);
        let tangent = images.images[k].to_dense();
        record(kind, relative_l2(&tangent, &fd));
        if worst_pixels > 0 {
            let name = id.name(rig.blendshape_names());
            let renders = [&base, &plus, &minus];
            worst.extend(worst_of(&tangent, &fd, worst_pixels, &name, &renders));
            worst.sort_by(|a, b| b.share.total_cmp(&a.share));
            worst.truncate(worst_pixels);
        }
        progress();
    }
    for j in 0..SH_COUNT {
        for c in 0..3 {
            let render_at = |delta: f64| -> Result<RgbImage, PreviewError> {
                let mut s = shade.clone();
                s.lighting.coefficients[j][c] += delta;
                Ok(render(renderer, &mesh, &topology, &s)?.into_image())
            };
            let fd = difference(&render_at(h)?, &render_at(-h)?, h);
            record(
                "lighting",
                relative_l2(&images.images[nrig + 3 * j + c].to_dense(), &fd),
            );
            progress();
        }
    }
    for (q, a) in albedo_params.iter().enumerate() {
        let render_at = |delta: f64| -> Result<RgbImage, PreviewError> {
            let mut s = shade.clone();
            if let Albedo::PerVertex(v) = &mut s.albedo {
                v[a.index][a.channel] += delta;
            }
            Ok(render(renderer, &mesh, &topology, &s)?.into_image())
        };
        let fd = difference(&render_at(h)?, &render_at(-h)?, h);
        record(
            "albedo",
            relative_l2(&images.images[nrig + 3 * SH_COUNT + q].to_dense(), &fd),
        );
        progress();
    }
    Ok(GradientCheck {
        by_kind,
        worst,
        triangles: mesh.triangles,
    })
}

/// How many parameters `check_gradients` checks (for a progress bar).
pub fn gradient_check_len(rig: &Rig) -> usize {
    ParamSelection::all(rig.blendshapes().len()).len() + 3 * SH_COUNT + 3
}

/// The `n` pixels with the largest `|tangent - fd| / |fd|_2` of one parameter.
fn worst_of(
    tangent: &[[f64; 3]],
    fd: &[[f64; 3]],
    n: usize,
    param: &str,
    renders: &[&Render; 3],
) -> Vec<WorstPixel> {
    let norm = fd.iter().flatten().map(|v| v * v).sum::<f64>().sqrt();
    let width = renders[0].image().width as usize;
    let mut errs: Vec<(f64, usize)> = tangent
        .iter()
        .zip(fd)
        .enumerate()
        .map(|(i, (t, f))| {
            let e: f64 = (0..3).map(|c| (t[c] - f[c]).powi(2)).sum();
            (e.sqrt() / norm.max(f64::MIN_POSITIVE), i)
        })
        .collect();
    errs.sort_by(|a, b| b.0.total_cmp(&a.0));
    errs.truncate(n);
    errs.into_iter()
        .map(|(share, i)| {
            let (x, y) = ((i % width) as u32, (i / width) as u32);
            WorstPixel {
                share,
                param: param.to_string(),
                x,
                y,
                tangent: tangent[i],
                fd: fd[i],
                triangles: renders.map(|r| r.triangle_at(x, y)),
            }
        })
        .collect()
}
