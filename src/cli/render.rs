//! `facesolve render`: renders a rig through a camera's undistorted pinhole to PNG (sRGB) or
//! EXR (linear), and `--check-gradients` compares the renderer's tangent images with central
//! differences of the antialiased render, per parameter type.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail, ensure};
use clap::Args;
use facesolve::calib::{PinholeCamera, RigidTransform, io::read_camera_file};
use facesolve::cameras::plate::linear_to_srgb;
use facesolve::cameras::undistort::{FovPolicy, undistorted_pinhole};
use facesolve::mesh::TriangleMesh;
use facesolve::render::{
    Albedo, AlbedoParam, AlbedoSelection, Background, MeshTopology, ParameterSet, Render,
    RenderOptions, Renderer, RgbImage, Scene, ShLighting, obj::read_obj,
};
use facesolve::rig::{
    DemoOptions, EulerXyz, ParamId, ParamSelection, Pose, Rig, RigData, RigParams,
};
use nalgebra::Vector3;

#[derive(Args)]
pub struct RenderArgs {
    /// `demo`, a rig directory (or its rig.toml), a .glb/.gltf rig, or a plain .obj mesh (rig
    /// frame: +z front, y up; see --obj-scale).
    #[arg(long, default_value = "demo")]
    rig: String,
    /// Loop subdivision levels (demo rig only).
    #[arg(long, default_value_t = 0)]
    subdivide: u32,
    /// Metres per OBJ unit for a plain .obj mesh (0.01 for centimetres).
    #[arg(long, default_value_t = 1.0)]
    obj_scale: f64,
    /// Any camera file calib reads (mrcal .cameramodel, OpenCV YAML/JSON); the render uses its
    /// undistorted pinhole. Default: 720x540, f = 1000 px, principal point at the centre.
    #[arg(long)]
    camera: Option<PathBuf>,
    /// Head pose in the reference frame: rx,ry,rz (Euler angles in radians, docs/conventions.md,
    /// "Rig") then tx,ty,tz (metres). Default: facing the camera, framed to fill ~60% of the image.
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    pose: Option<Vec<f64>>,
    /// Rig parameters and jaw presets as name=value (e.g. smile_L=0.8,jaw_open=1).
    #[arg(long, value_delimiter = ',')]
    weights: Vec<String>,
    /// Output image: .png (sRGB, 8 bit) or .exr (linear, 32-bit float).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Draw the visible triangle edges over the render.
    #[arg(long)]
    wireframe: bool,
    /// Background colour, linear RGB.
    #[arg(long, value_delimiter = ',', default_values_t = vec![0.2, 0.2, 0.2])]
    background: Vec<f64>,
    /// Compare tangent images with central differences instead of writing an image.
    #[arg(long)]
    check_gradients: bool,
    /// Central-difference step (parameter units).
    #[arg(long, default_value_t = 1e-7)]
    step: f64,
    /// With --check-gradients: also list the N pixels contributing most to the pose, jaw and
    /// blendshape errors, with the triangles the base, plus and minus renders see there.
    #[arg(long, default_value_t = 0)]
    worst_pixels: usize,
}

fn load_rig(args: &RenderArgs) -> anyhow::Result<Rig> {
    let is_obj = Path::new(&args.rig)
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("obj"));
    if args.rig == "demo" {
        return Ok(Rig::demo(&DemoOptions {
            subdivisions: args.subdivide,
            ..Default::default()
        })?);
    }
    ensure!(
        args.subdivide == 0,
        "--subdivide applies to the demo rig only"
    );
    if is_obj {
        let mesh = read_obj(Path::new(&args.rig), args.obj_scale)?;
        return Ok(Rig::new(RigData {
            name: args.rig.clone(),
            neutral: mesh.positions,
            triangles: mesh.triangles,
            uvs: mesh.uvs,
            ..Default::default()
        })?);
    }
    Ok(Rig::load(&args.rig)?)
}

fn load_camera(path: Option<&Path>) -> anyhow::Result<PinholeCamera> {
    match path {
        Some(p) => {
            let model = read_camera_file(p)?;
            undistorted_pinhole(&model, FovPolicy::KeepFocal, None)
                .with_context(|| format!("{}: undistorted pinhole", p.display()))
        }
        None => Ok(PinholeCamera {
            fx: 1000.0,
            fy: 1000.0,
            cx: 359.5,
            cy: 269.5,
            width: 720,
            height: 540,
            rt_cam_ref: RigidTransform::identity(),
        }),
    }
}

/// The rig facing the camera, centred on its optical axis, at the distance where the rig's
/// larger extent covers ~60% of the image's smaller side; expressed in the reference frame.
fn framing_pose(rig: &Rig, camera: &PinholeCamera) -> Pose {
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

fn parse_settings(rig: &Rig, base: &RigParams, weights: &[String]) -> anyhow::Result<RigParams> {
    let mut settings = Vec::new();
    for w in weights {
        let (name, value) = w
            .split_once('=')
            .with_context(|| format!("--weights: '{w}' is not name=value"))?;
        let value: f64 = value
            .trim()
            .parse()
            .with_context(|| format!("--weights: '{value}' in '{w}' is not a number"))?;
        settings.push((name.trim().to_string(), value));
    }
    Ok(rig.apply_settings(base, &settings)?)
}

struct Shading {
    albedo: Albedo,
    lighting: ShLighting,
    background: Background,
}

fn shading(rig: &Rig, camera: &PinholeCamera, background: &[f64]) -> anyhow::Result<Shading> {
    ensure!(
        background.len() == 3,
        "--background needs 3 values (linear RGB), got {}",
        background.len()
    );
    let albedo = match rig.vertex_albedo() {
        Some(a) => Albedo::PerVertex(
            a.iter()
                .map(|c| [c.x as f64, c.y as f64, c.z as f64])
                .collect(),
        ),
        None => Albedo::PerVertex(vec![[0.7, 0.6, 0.55]; rig.num_vertices()]),
    };
    // A key light above and beside the camera, expressed in the reference frame.
    let towards_light = camera.rt_cam_ref.matrix().transpose() * Vector3::new(0.3, -0.5, -1.0);
    let lighting = ShLighting::ambient_and_linear([0.45; 3], [0.55; 3], towards_light);
    Ok(Shading {
        albedo,
        lighting,
        background: Background::Colour([background[0], background[1], background[2]]),
    })
}

fn scene<'a>(mesh: &'a TriangleMesh, topology: &'a MeshTopology, s: &'a Shading) -> Scene<'a> {
    Scene {
        mesh,
        topology,
        albedo: &s.albedo,
        lighting: &s.lighting,
        background: &s.background,
    }
}

/// Marks pixels whose 4-neighbours see a different triangle: the visible triangle edges.
fn draw_wireframe(render: &facesolve::render::Render, image: &mut RgbImage) {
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

fn write_image(path: &Path, image: &RgbImage) -> anyhow::Result<()> {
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
            .with_context(|| format!("{}: writing PNG", path.display()))?;
        }
        Some("exr") => {
            let w = image.width as usize;
            exr::prelude::write_rgb_file(path, w, image.height as usize, |x, y| {
                let p = image.pixels[y * w + x];
                (p[0] as f32, p[1] as f32, p[2] as f32)
            })
            .with_context(|| format!("{}: writing EXR", path.display()))?;
        }
        _ => bail!("{}: the output must end in .png or .exr", path.display()),
    }
    Ok(())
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

fn check_gradients(
    rig: &Rig,
    renderer: &Renderer,
    params: &RigParams,
    shade: &Shading,
    h: f64,
    worst_pixels: usize,
) -> anyhow::Result<()> {
    let selection = ParamSelection::all(rig.blendshapes().len());
    let (mesh, tangents) = rig.evaluate_with_tangents(params, &selection)?;
    let topology = MeshTopology::new(&mesh.triangles);
    let base = renderer.render(&scene(&mesh, &topology, shade))?;
    // Albedo entries that show: the corners of the triangle at the principal point.
    let (cx, cy) = (
        renderer.camera.cx.round() as u32,
        renderer.camera.cy.round() as u32,
    );
    let centre_tri = base
        .triangle_at(cx, cy)
        .context("the rig does not cover the image centre; give a --pose that does")?;
    let albedo_sel = AlbedoSelection::Some(
        mesh.triangles[centre_tri as usize]
            .iter()
            .enumerate()
            .map(|(i, &v)| AlbedoParam {
                index: v as usize,
                channel: i,
            })
            .collect(),
    );
    let pset = ParameterSet {
        vertex: Some(&tangents),
        lighting: true,
        albedo: Some(&albedo_sel),
    };
    let images = renderer.tangents(&scene(&mesh, &topology, shade), &base, &pset)?;
    let nrig = selection.len();
    let mut worst_by_type: Vec<(String, usize, f64)> = Vec::new();
    let mut record =
        |kind: &str, err: f64| match worst_by_type.iter_mut().find(|(k, _, _)| k == kind) {
            Some(e) => {
                e.1 += 1;
                e.2 = e.2.max(err);
            }
            None => worst_by_type.push((kind.to_string(), 1, err)),
        };
    let mut worst: Vec<WorstPixel> = Vec::new();
    let pb = facesolve::progress::bar(images.images.len() as u64, "checking");
    for (k, id) in selection.0.iter().enumerate() {
        let kind = match id {
            ParamId::Rotation(_) => "rigid rotation",
            ParamId::Translation(_) => "rigid translation",
            ParamId::JawRotation(_) | ParamId::JawTranslation(_) => "jaw",
            ParamId::Blendshape(_) => "blendshape",
        };
        let render_at = |delta: f64| -> anyhow::Result<Render> {
            let mut p = params.clone();
            p.set(*id, p.get(*id) + delta);
            let m = rig.evaluate(&p)?;
            Ok(renderer.render(&scene(&m, &topology, shade))?)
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
        pb.inc(1);
    }
    for j in 0..facesolve::render::SH_COUNT {
        for c in 0..3 {
            let render_at = |delta: f64| -> anyhow::Result<RgbImage> {
                let mut s = Shading {
                    albedo: shade.albedo.clone(),
                    lighting: shade.lighting,
                    background: shade.background.clone(),
                };
                s.lighting.coefficients[j][c] += delta;
                Ok(renderer.render(&scene(&mesh, &topology, &s))?.into_image())
            };
            let fd = difference(&render_at(h)?, &render_at(-h)?, h);
            record(
                "lighting",
                relative_l2(&images.images[nrig + 3 * j + c].to_dense(), &fd),
            );
            pb.inc(1);
        }
    }
    let AlbedoSelection::Some(sel) = &albedo_sel else {
        unreachable!("built as Some above")
    };
    for (q, a) in sel.iter().enumerate() {
        let render_at = |delta: f64| -> anyhow::Result<RgbImage> {
            let mut albedo = shade.albedo.clone();
            if let Albedo::PerVertex(v) = &mut albedo {
                v[a.index][a.channel] += delta;
            }
            let s = Shading {
                albedo,
                lighting: shade.lighting,
                background: shade.background.clone(),
            };
            Ok(renderer.render(&scene(&mesh, &topology, &s))?.into_image())
        };
        let fd = difference(&render_at(h)?, &render_at(-h)?, h);
        record(
            "albedo",
            relative_l2(&images.images[nrig + 27 + q].to_dense(), &fd),
        );
        pb.inc(1);
    }
    pb.finish_and_clear();
    let mut max: f64 = 0.0;
    for (kind, n, err) in &worst_by_type {
        println!("{kind:<18} {n:>3} parameters  max relative L2 error {err:.3e}");
        max = max.max(*err);
    }
    if worst_pixels > 0 {
        print_worst(&worst, &mesh.triangles, rig);
    }
    println!("max relative error: {max:.3e}");
    Ok(())
}

/// One pixel's share of a parameter's relative L2 error, and what the renders see there.
struct WorstPixel {
    share: f64,
    param: String,
    x: u32,
    y: u32,
    tangent: [f64; 3],
    fd: [f64; 3],
    /// Triangles at the pixel in the base, plus-step and minus-step renders.
    triangles: [Option<u32>; 3],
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

fn print_worst(worst: &[WorstPixel], triangles: &[[u32; 3]], rig: &Rig) {
    // How the plus and minus renders' triangles relate: the same, sharing a corner (an edge
    // band's business), or unrelated (an occlusion change no mesh edge bounds, e.g. a crossing).
    let relation = |a: Option<u32>, b: Option<u32>| match (a, b) {
        (Some(a), Some(b)) if a == b => "same triangle",
        (Some(a), Some(b)) => {
            let (ta, tb) = (triangles[a as usize], triangles[b as usize]);
            if ta.iter().any(|v| tb.contains(v)) {
                "adjacent"
            } else {
                "NOT adjacent"
            }
        }
        (None, None) => "background",
        _ => "silhouette",
    };
    let show = |t: Option<u32>| {
        t.map_or("-".to_string(), |t| {
            let part = rig
                .parts()
                .iter()
                .find(|p| p.triangles.contains(&(t as usize)))
                .map_or("no part", |p| p.name.as_str());
            format!("{t} ({part})")
        })
    };
    println!("worst pixels (share of the parameter's relative L2 error):");
    for w in worst {
        let [b, p, m] = w.triangles;
        println!(
            "  {:<12} ({:>3},{:>3}) share {:.2e}  tangent {:+.3e} fd {:+.3e} (red)  \
             triangles base {} plus {} minus {}: {}",
            w.param,
            w.x,
            w.y,
            w.share,
            w.tangent[0],
            w.fd[0],
            show(b),
            show(p),
            show(m),
            relation(p, m)
        );
    }
}

pub fn run(args: RenderArgs) -> anyhow::Result<()> {
    let rig = load_rig(&args)?;
    let camera = load_camera(args.camera.as_deref())?;
    let mut params = rig.neutral_params();
    params.pose = match &args.pose {
        Some(p) => {
            ensure!(
                p.len() == 6,
                "--pose needs 6 numbers rx,ry,rz,tx,ty,tz, got {}",
                p.len()
            );
            Pose {
                rotation: EulerXyz::new(p[0], p[1], p[2]),
                translation: Vector3::new(p[3], p[4], p[5]),
            }
        }
        None => framing_pose(&rig, &camera),
    };
    let params = parse_settings(&rig, &params, &args.weights)?;
    let shade = shading(&rig, &camera, &args.background)?;
    let renderer = Renderer::new(camera, RenderOptions::default());
    if args.check_gradients {
        return check_gradients(
            &rig,
            &renderer,
            &params,
            &shade,
            args.step,
            args.worst_pixels,
        );
    }
    let out = args
        .out
        .as_deref()
        .context("--out OUT.png|OUT.exr is required (or --check-gradients)")?;
    let mesh = rig.evaluate(&params)?;
    let topology = MeshTopology::new(&mesh.triangles);
    let render = renderer.render(&scene(&mesh, &topology, &shade))?;
    let mut image = render.image().clone();
    if args.wireframe {
        draw_wireframe(&render, &mut image);
    }
    write_image(out, &image)?;
    tracing::info!(
        "{}: {} triangles of '{}' through {}x{} px",
        out.display(),
        mesh.triangles.len(),
        rig.name(),
        camera.width,
        camera.height
    );
    Ok(())
}
