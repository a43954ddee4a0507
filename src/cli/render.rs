//! `facesolve render`: renders a rig through a camera's undistorted pinhole to PNG (sRGB) or
//! EXR (linear), and `--check-gradients` compares the renderer's tangent images with central
//! differences of the antialiased render, per parameter type. The work is `facesolve::preview`;
//! this file parses the arguments and prints.

use std::path::{Path, PathBuf};

use anyhow::{Context, ensure};
use clap::Args;
use facesolve::calib::{PinholeCamera, io::read_camera_file};
use facesolve::cameras::undistort::{FovPolicy, undistorted_pinhole};
use facesolve::preview::{self, GradientCheck, RigLoadOptions};
use facesolve::render::{MeshTopology, RenderOptions, Renderer};
use facesolve::rig::{EulerXyz, Pose, Rig, RigParams};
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

fn load_camera(path: Option<&Path>) -> anyhow::Result<PinholeCamera> {
    match path {
        Some(p) => {
            let model = read_camera_file(p)?;
            undistorted_pinhole(&model, FovPolicy::KeepFocal, None)
                .with_context(|| format!("{}: undistorted pinhole", p.display()))
        }
        None => Ok(PinholeCamera::preview()),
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

fn print_check(check: &GradientCheck, rig: &Rig, worst_pixels: usize) {
    for k in &check.by_kind {
        println!(
            "{:<18} {:>3} parameters  max relative L2 error {:.3e}",
            k.kind, k.parameters, k.max_relative
        );
    }
    if worst_pixels > 0 {
        print_worst(check, rig);
    }
    println!("max relative error: {:.3e}", check.max_relative());
}

fn print_worst(check: &GradientCheck, rig: &Rig) {
    let triangles = &check.triangles;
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
    for w in &check.worst {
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
    let load = RigLoadOptions {
        subdivisions: args.subdivide,
        obj_scale: args.obj_scale,
    };
    let rig = preview::load_rig(&args.rig, &load)?;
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
        None => preview::framing_pose(&rig, &camera),
    };
    let params = parse_settings(&rig, &params, &args.weights)?;
    let background: [f64; 3] = args.background.as_slice().try_into().map_err(|_| {
        anyhow::anyhow!(
            "--background needs 3 values (linear RGB), got {}",
            args.background.len()
        )
    })?;
    let shade = preview::appearance(&rig, &camera, background);
    let renderer = Renderer::new(camera, RenderOptions::default());
    if args.check_gradients {
        let pb = facesolve::progress::bar(preview::gradient_check_len(&rig) as u64, "checking");
        let check = preview::check_gradients(
            &rig,
            &renderer,
            &params,
            &shade,
            args.step,
            args.worst_pixels,
            &|| pb.inc(1),
        )?;
        pb.finish_and_clear();
        print_check(&check, &rig, args.worst_pixels);
        return Ok(());
    }
    let out = args
        .out
        .as_deref()
        .context("--out OUT.png|OUT.exr is required (or --check-gradients)")?;
    let mesh = rig.evaluate(&params)?;
    let topology = MeshTopology::new(&mesh.triangles);
    let render = preview::render(&renderer, &mesh, &topology, &shade)?;
    let mut image = render.image().clone();
    if args.wireframe {
        preview::draw_wireframe(&render, &mut image);
    }
    preview::write_image(out, &image)?;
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
