//! Renderer benchmark (docs/benchmarks.md, "Renderer"): the canonical face mesh at 720x540,
//! f = 1000 px, 0.55 m from the camera, UV-textured and SH-lit. Times the forward render,
//! render plus forward-mode tangents for 6, 20 and 40 parameters, and the vector-Jacobian
//! product, and counts the memory of 40 tangent images. `--export` writes the scene for the
//! DEODR harness in benchmarks/deodr/.
//!
//! cargo run --release --example render_bench -- canonical-face-model.obj --export scene.json

use std::path::PathBuf;
use std::time::Instant;

use clap::Parser;
use facesolve::calib::PinholeCamera;
use facesolve::mesh::{TriangleMesh, VertexTangents};
use facesolve::render::{
    Albedo, Background, MeshTopology, ParameterSet, RenderOptions, Renderer, Scene, ShLighting,
    TangentImages, Texture,
};
use facesolve::rig::obj::read_mesh;
use facesolve::rig::{DemoOptions, Rig};
use nalgebra::{Rotation3, Vector3};

#[derive(Parser)]
struct Args {
    /// The canonical face mesh OBJ (centimetres), textured.
    obj: Option<PathBuf>,
    /// Benchmark the demo rig (mouth interior and teeth, per-vertex albedo) subdivided this many
    /// times instead of an OBJ.
    #[arg(long)]
    demo_subdivide: Option<u32>,
    /// Timed repetitions per figure (the median is reported).
    #[arg(long, default_value_t = 15)]
    runs: usize,
    /// Write the scene (mesh, camera, texture, light) as JSON for the DEODR harness.
    #[arg(long)]
    export: Option<PathBuf>,
    /// Loop one operation (forward, tangents20, vjp) for this many seconds, for profiling.
    #[arg(long)]
    profile: Option<String>,
    /// Write the measured figures as JSON.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Only render once with 40 tangents (reused buffers, as a solver holds them) and print the
    /// process's peak RSS: the memory figure, without the timing harness's extra buffers.
    #[arg(long)]
    memory_only: bool,
    /// Turn the blend across interior edges off (`RenderOptions::smooth_seams`), to measure
    /// its cost.
    #[arg(long)]
    no_smooth_seams: bool,
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// CPU time of the whole process (all threads), in ms.
fn process_cpu_ms() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes one timespec through a valid pointer.
    unsafe { libc::clock_gettime(libc::CLOCK_PROCESS_CPUTIME_ID, &mut ts) };
    ts.tv_sec as f64 * 1e3 + ts.tv_nsec as f64 * 1e-6
}

/// A timed operation: median wall time and mean CPU time (summed over threads) per call, ms.
#[derive(Clone, Copy)]
struct Timing {
    wall: f64,
    cpu: f64,
}

impl std::fmt::Display for Timing {
    fn fmt(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        write!(
            f,
            "{:.2} ms wall (median), {:.2} ms CPU",
            self.wall, self.cpu
        )
    }
}

fn time_ms<T>(runs: usize, mut f: impl FnMut() -> T) -> Timing {
    for _ in 0..2 {
        std::hint::black_box(f());
    }
    let cpu0 = process_cpu_ms();
    let wall = (0..runs)
        .map(|_| {
            let t = Instant::now();
            std::hint::black_box(f());
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    Timing {
        wall: median(wall),
        cpu: (process_cpu_ms() - cpu0) / runs as f64,
    }
}

fn peak_rss_mb() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

/// Rigid motions about the mesh centre, then localised smooth bumps standing in for
/// blendshapes (each moves the vertices within ~2 cm of a seed vertex).
fn parameters(mesh: &TriangleMesh, n: usize) -> VertexTangents {
    let c = mesh.positions.iter().sum::<Vector3<f64>>() / mesh.positions.len() as f64;
    let mut t = VertexTangents::default();
    for (name, axis) in [
        ("rx", Vector3::x()),
        ("ry", Vector3::y()),
        ("rz", Vector3::z()),
    ] {
        t.names.push(name.into());
        t.tangents.push(
            mesh.positions
                .iter()
                .map(|p| axis.cross(&(p - c)))
                .collect(),
        );
    }
    for (name, axis) in [
        ("tx", Vector3::x()),
        ("ty", Vector3::y()),
        ("tz", Vector3::z()),
    ] {
        t.names.push(name.into());
        t.tangents.push(vec![axis; mesh.positions.len()]);
    }
    let nv = mesh.positions.len();
    let mut k = 0;
    while t.len() < n {
        let seed = mesh.positions[(k * 97 + 13) % nv];
        let dir = Vector3::new((k as f64).sin(), (k as f64 * 1.3).cos(), 0.5).normalize();
        t.names.push(format!("bump{k}"));
        t.tangents.push(
            mesh.positions
                .iter()
                .map(|p| {
                    let d2 = (p - seed).norm_squared();
                    if d2 < 0.02f64.powi(2) {
                        dir * (-d2 / (2.0 * 0.008f64.powi(2))).exp()
                    } else {
                        Vector3::zeros()
                    }
                })
                .collect(),
        );
        k += 1;
    }
    t.names.truncate(n);
    t.tangents.truncate(n);
    t
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let (raw, vertex_albedo) = match (&args.obj, args.demo_subdivide) {
        (Some(obj), None) => (read_mesh(obj, 0.01)?, None),
        (None, Some(n)) => {
            let rig = Rig::demo(&DemoOptions {
                subdivisions: n,
                ..Default::default()
            })?;
            let mesh = rig.evaluate(&rig.neutral_params())?;
            let albedo: Option<Vec<[f64; 3]>> = rig.vertex_albedo().map(|a| {
                a.iter()
                    .map(|c| [c.x as f64, c.y as f64, c.z as f64])
                    .collect()
            });
            (mesh, albedo)
        }
        _ => anyhow::bail!("give either an OBJ path or --demo-subdivide N"),
    };
    // The canonical model has y up and looks along +z; the camera frame has y down and looks
    // along +z, so turn it half a turn about x and put its centre 0.55 m ahead.
    let turn = Rotation3::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
    let centre = raw.positions.iter().sum::<Vector3<f64>>() / raw.positions.len() as f64;
    let mut mesh = TriangleMesh {
        positions: raw
            .positions
            .iter()
            .map(|p| turn * (p - centre) + Vector3::new(0.0, 0.0, 0.55))
            .collect(),
        ..raw
    };
    // Wind counter-clockwise seen from outside (the face's front faces the camera, -z).
    let facing: f64 = mesh
        .triangles
        .iter()
        .map(|t| {
            let [a, b, c] = t.map(|i| mesh.positions[i as usize]);
            -(b - a).cross(&(c - a)).z
        })
        .sum();
    if facing < 0.0 {
        for t in &mut mesh.triangles {
            t.swap(1, 2);
        }
        eprintln!("note: flipped the OBJ's winding to counter-clockwise");
    }
    let camera = PinholeCamera::preview();
    let (tw, th) = (256u32, 256u32);
    let texels = (0..th)
        .flat_map(|y| {
            (0..tw).map(move |x| {
                let (u, v) = (x as f64 / tw as f64, y as f64 / th as f64);
                [
                    0.75 + 0.15 * (12.0 * u).sin(),
                    0.55 + 0.1 * (9.0 * v).cos(),
                    0.45 + 0.1 * (15.0 * (u + v)).sin(),
                ]
            })
        })
        .collect();
    let albedo = match vertex_albedo {
        Some(colours) => Albedo::PerVertex(colours),
        None => Albedo::Texture(Texture::new(tw, th, texels)?),
    };
    let light_dir = Vector3::new(0.3, -0.4, -1.0).normalize();
    let lighting = ShLighting::ambient_and_linear([0.4; 3], [0.6; 3], light_dir);
    let background = Background::Colour([0.2, 0.2, 0.2]);
    let topology = MeshTopology::new(&mesh.triangles);
    let scene = Scene {
        mesh: &mesh,
        topology: &topology,
        albedo: &albedo,
        lighting: &lighting,
        background: &background,
    };
    let options = RenderOptions {
        smooth_seams: !args.no_smooth_seams,
        ..Default::default()
    };
    let renderer = Renderer::new(camera, options);
    let render = renderer.render(&scene)?;
    let covered = (0..camera.height)
        .flat_map(|y| (0..camera.width).map(move |x| (x, y)))
        .filter(|&(x, y)| render.triangle_at(x, y).is_some())
        .count();
    println!(
        "scene: {} vertices, {} triangles, {covered} covered pixels ({:.1}% of 720x540), {} threads",
        mesh.positions.len(),
        mesh.triangles.len(),
        100.0 * covered as f64 / (720.0 * 540.0),
        rayon::current_num_threads()
    );

    if args.memory_only {
        let vt = parameters(&mesh, 40);
        let params = ParameterSet {
            vertex: Some(&vt),
            ..Default::default()
        };
        let mut reused = render;
        let mut out = TangentImages::default();
        for _ in 0..3 {
            renderer.render_into(&scene, &mut reused)?;
            renderer.tangents_into(&scene, &reused, &params, &mut out)?;
        }
        let rss = peak_rss_mb().ok_or_else(|| anyhow::anyhow!("no VmHWM in /proc/self/status"))?;
        println!(
            "memory, render + 40 tangents: {:.1} MB of tangent images; peak RSS {rss:.1} MB",
            out.bytes() as f64 / 1e6
        );
        return Ok(());
    }
    if let Some(what) = &args.profile {
        let vt = parameters(&mesh, 20);
        let params = ParameterSet {
            vertex: Some(&vt),
            ..Default::default()
        };
        let adjoint = render.image().pixels.clone();
        let start = Instant::now();
        let mut reused = renderer.render(&scene)?;
        let mut out = TangentImages::default();
        let mut calls = 0u64;
        while start.elapsed().as_secs_f64() < 10.0 {
            calls += 1;
            match what.as_str() {
                "forward" => renderer.render_into(&scene, &mut reused)?,
                "tangents20" => renderer.tangents_into(&scene, &render, &params, &mut out)?,
                "vjp" => drop(renderer.vjp(&scene, &render, &params, &adjoint)?),
                other => anyhow::bail!("--profile {other}: expected forward, tangents20 or vjp"),
            }
        }
        let ms = start.elapsed().as_secs_f64() * 1e3 / calls as f64;
        println!("{what}: {calls} calls, {ms:.2} ms per call");
        return Ok(());
    }
    let runs = args.runs;
    // A solver renders repeatedly: reuse one render's buffers, as `render_into` allows.
    let mut reused = renderer.render(&scene)?;
    let forward = time_ms(runs, || renderer.render_into(&scene, &mut reused).unwrap());
    let forward_fresh = time_ms(runs, || renderer.render(&scene).unwrap());
    println!("forward render: {forward} (with fresh buffers {forward_fresh})");
    let mut results = serde_json::json!({
        "vertices": mesh.positions.len(),
        "triangles": mesh.triangles.len(),
        "covered_pixels": covered,
        "threads": rayon::current_num_threads(),
        "runs": runs,
        "forward_ms": forward.wall,
        "forward_cpu_ms": forward.cpu,
        "forward_fresh_ms": forward_fresh.wall,
    });
    for n in [6usize, 20, 40] {
        let vt = parameters(&mesh, n);
        let params = ParameterSet {
            vertex: Some(&vt),
            ..Default::default()
        };
        let mut out = TangentImages::default();
        let both = time_ms(runs, || {
            renderer.render_into(&scene, &mut reused).unwrap();
            renderer
                .tangents_into(&scene, &reused, &params, &mut out)
                .unwrap()
        });
        let tangents = renderer.tangents(&scene, &render, &params)?;
        let nnz: usize = tangents.images.iter().map(|i| i.nnz()).sum();
        println!(
            "render + {n} tangents: {both}; {:.1} MB of tangent images ({nnz} stored pixels)",
            tangents.bytes() as f64 / 1e6
        );
        results[format!("render_tangents_{n}_ms")] = both.wall.into();
        results[format!("render_tangents_{n}_cpu_ms")] = both.cpu.into();
        results[format!("tangent_bytes_{n}")] = tangents.bytes().into();
    }
    let vt = parameters(&mesh, 6);
    let params = ParameterSet {
        vertex: Some(&vt),
        ..Default::default()
    };
    let adjoint: Vec<[f64; 3]> = render
        .image()
        .pixels
        .iter()
        .enumerate()
        .map(|(i, p)| [p[0] - 0.5, (i % 7) as f64 * 0.1, p[2]])
        .collect();
    let vjp = time_ms(runs, || {
        renderer.vjp(&scene, &render, &params, &adjoint).unwrap()
    });
    let render_vjp = time_ms(runs, || {
        renderer.render_into(&scene, &mut reused).unwrap();
        renderer.vjp(&scene, &reused, &params, &adjoint).unwrap()
    });
    println!("vector-Jacobian product: {vjp}; render + VJP {render_vjp}");
    results["vjp_ms"] = vjp.wall.into();
    results["vjp_cpu_ms"] = vjp.cpu.into();
    results["render_vjp_ms"] = render_vjp.wall.into();
    results["render_vjp_cpu_ms"] = render_vjp.cpu.into();
    let frame_bytes = render.image().pixels.len() * (24 + 4 + 8);
    let rss = peak_rss_mb();
    println!(
        "memory: frame buffers {:.1} MB; peak RSS of this process {}",
        frame_bytes as f64 / 1e6,
        rss.map_or("unknown".into(), |r| format!("{r:.1} MB"))
    );
    results["frame_bytes"] = frame_bytes.into();
    if let Some(r) = rss {
        results["peak_rss_mb"] = r.into();
    }

    if let Some(path) = &args.export {
        let Albedo::Texture(tex) = &albedo else {
            anyhow::bail!("--export needs the textured OBJ scene");
        };
        let scene_json = serde_json::json!({
            "width": camera.width, "height": camera.height,
            "fx": camera.fx, "fy": camera.fy, "cx": camera.cx, "cy": camera.cy,
            "rotation": camera.rt_cam_ref.matrix().row_iter().map(|r| r.iter().copied().collect::<Vec<_>>()).collect::<Vec<_>>(),
            "translation": camera.rt_cam_ref.translation.iter().copied().collect::<Vec<_>>(),
            "vertices": mesh.positions.iter().map(|p| [p.x, p.y, p.z]).collect::<Vec<_>>(),
            "triangles": mesh.triangles,
            "uvs": mesh.uvs.as_ref().map(|u| u.iter().map(|t| [t.x, t.y]).collect::<Vec<_>>()),
            "texture_width": tex.width, "texture_height": tex.height,
            "texels": tex.texels,
            "light_direction": [light_dir.x, light_dir.y, light_dir.z],
            "ambient": 0.4, "directional": 0.6,
            "background": [0.2, 0.2, 0.2],
        });
        std::fs::write(path, serde_json::to_string(&scene_json)?)?;
        println!("exported the scene to {}", path.display());
    }
    if let Some(path) = &args.json {
        std::fs::write(path, serde_json::to_string_pretty(&results)?)?;
    }
    Ok(())
}
