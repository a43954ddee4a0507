//! Renderer checks: closed forms (SH-lit sphere, textured quad), crops, and derivatives against
//! central finite differences of the antialiased render and forward against reverse mode.
//!
//! Over 700 lines: tests only.

use std::f64::consts::PI;

use facesolve_calib::{PinholeCamera, RigidTransform};
use nalgebra::{Vector2, Vector3};

use super::*;
use crate::mesh::{TriangleMesh, VertexTangents};
use crate::networks::crop::FaceCrop;

fn camera(w: u32, h: u32, f: f64) -> PinholeCamera {
    PinholeCamera {
        fx: f,
        fy: f,
        cx: (w as f64 - 1.0) / 2.0,
        cy: (h as f64 - 1.0) / 2.0,
        width: w,
        height: h,
        rt_cam_ref: RigidTransform::identity(),
    }
}

struct Setup {
    mesh: TriangleMesh,
    topology: MeshTopology,
    albedo: Albedo,
    lighting: ShLighting,
    background: Background,
}

impl Setup {
    fn new(
        mesh: TriangleMesh,
        albedo: Albedo,
        lighting: ShLighting,
        background: Background,
    ) -> Self {
        let topology = MeshTopology::new(&mesh.triangles);
        Self {
            mesh,
            topology,
            albedo,
            lighting,
            background,
        }
    }

    fn scene(&self) -> Scene<'_> {
        Scene {
            mesh: &self.mesh,
            topology: &self.topology,
            albedo: &self.albedo,
            lighting: &self.lighting,
            background: &self.background,
        }
    }
}

/// A deterministic pseudo-random number in [-1, 1).
fn noise(i: usize, salt: u64) -> f64 {
    let mut x =
        (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ salt.wrapping_mul(0xD1B5_4A32_D192_ED03);
    x ^= x >> 31;
    x = x.wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x ^= x >> 29;
    (x >> 11) as f64 / (1u64 << 52) as f64 - 1.0
}

fn lighting() -> ShLighting {
    let mut l = ShLighting::ambient_and_linear(
        [0.5, 0.45, 0.4],
        [0.6, 0.55, 0.5],
        Vector3::new(0.4, -0.6, -1.0),
    );
    l.coefficients[4] = [0.08, 0.05, 0.02];
    l.coefficients[6] = [-0.1, -0.05, 0.03];
    l.coefficients[8] = [0.04, 0.07, -0.02];
    l
}

fn vertex_colours(mesh: &TriangleMesh) -> Vec<[f64; 3]> {
    mesh.positions
        .iter()
        .map(|p| {
            [
                0.6 + 0.3 * (40.0 * p.x).sin(),
                0.5 + 0.3 * (30.0 * p.y).cos(),
                0.4 + 0.2 * (50.0 * p.z).sin(),
            ]
        })
        .collect()
}

/// A bumpy closed surface, turned so its bumps occlude each other, 0.45 m in front.
fn bumpy_setup(albedo_texture: bool) -> Setup {
    let base = primitives::bumpy_sphere(0.1, 20, 28, 0.25);
    let pose = RigidTransform::from_rt([0.4, 0.7, 0.2, 0.01, -0.005, 0.45]);
    let mesh = primitives::transformed(&base, &pose);
    let albedo = if albedo_texture {
        let (tw, th) = (12u32, 10u32);
        let texels = (0..(tw * th) as usize)
            .map(|i| {
                [
                    0.5 + 0.4 * noise(i, 1),
                    0.5 + 0.4 * noise(i, 2),
                    0.5 + 0.4 * noise(i, 3),
                ]
            })
            .collect();
        Albedo::Texture(Texture::new(tw, th, texels).unwrap())
    } else {
        Albedo::PerVertex(vertex_colours(&mesh))
    };
    Setup::new(
        mesh,
        albedo,
        lighting(),
        Background::Colour([0.1, 0.2, 0.3]),
    )
}

fn relative_l2(a: &[[f64; 3]], b: &[[f64; 3]]) -> f64 {
    let mut num = 0.0;
    let mut den = 0.0;
    for (x, y) in a.iter().zip(b) {
        for c in 0..3 {
            num += (x[c] - y[c]).powi(2);
            den += y[c].powi(2);
        }
    }
    (num / den).sqrt()
}

fn central_difference(
    renderer: &Renderer,
    setup: &Setup,
    h: f64,
    perturb: impl Fn(&mut Setup, f64),
) -> Vec<[f64; 3]> {
    let mut plus = Setup::new(
        setup.mesh.clone(),
        setup.albedo.clone(),
        setup.lighting,
        setup.background.clone(),
    );
    perturb(&mut plus, h);
    let mut minus = Setup::new(
        setup.mesh.clone(),
        setup.albedo.clone(),
        setup.lighting,
        setup.background.clone(),
    );
    perturb(&mut minus, -h);
    let p = renderer.render(&plus.scene()).unwrap().image.pixels;
    let m = renderer.render(&minus.scene()).unwrap().image.pixels;
    p.iter()
        .zip(&m)
        .map(|(a, b)| std::array::from_fn(|c| (a[c] - b[c]) / (2.0 * h)))
        .collect()
}

fn move_vertices(tangent: &[Vector3<f64>]) -> impl Fn(&mut Setup, f64) + '_ {
    move |s: &mut Setup, h: f64| {
        for (p, d) in s.mesh.positions.iter_mut().zip(tangent) {
            *p += d * h;
        }
    }
}

/// Rigid rotations and translations (which move the silhouette and the self-occlusions) and a
/// smooth deformation.
fn vertex_tangents(mesh: &TriangleMesh) -> VertexTangents {
    let c = mesh.positions.iter().sum::<Vector3<f64>>() / mesh.positions.len() as f64;
    let mut names = Vec::new();
    let mut tangents = Vec::new();
    for (name, axis) in [
        ("rx", Vector3::x()),
        ("ry", Vector3::y()),
        ("rz", Vector3::z()),
    ] {
        names.push(name.to_string());
        tangents.push(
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
        names.push(name.to_string());
        tangents.push(vec![axis * 0.1; mesh.positions.len()]);
    }
    names.push("bulge".into());
    tangents.push(
        mesh.positions
            .iter()
            .map(|p| {
                let d = p - c;
                d * (0.3 * (25.0 * d.y).sin()) + Vector3::new(0.0, 0.02 * (20.0 * d.x).cos(), 0.0)
            })
            .collect(),
    );
    VertexTangents { names, tangents }
}

/// Blends whose target pixel shows a surface (self-occlusion), not the background.
fn occlusion_blends(render: &Render) -> usize {
    let ids = &render.frame.tri_id;
    render
        .frame
        .aa
        .iter()
        .filter(|it| ids[it.target as usize] != raster::NO_TRIANGLE)
        .count()
}

#[test]
fn vertex_tangents_match_central_differences() {
    let setup = bumpy_setup(false);
    let renderer = Renderer::new(camera(160, 120, 220.0), RenderOptions::default());
    let render = renderer.render(&setup.scene()).unwrap();
    let occlusion = occlusion_blends(&render);
    assert!(
        occlusion > 10,
        "the test scene must have self-occlusion blends, has {occlusion} of {}",
        render.frame.aa.len()
    );
    let vt = vertex_tangents(&setup.mesh);
    let params = ParameterSet {
        vertex: Some(&vt),
        ..Default::default()
    };
    let tan = renderer.tangents(&setup.scene(), &render, &params).unwrap();
    for (k, name) in vt.names.iter().enumerate() {
        let fd = central_difference(&renderer, &setup, 1e-8, move_vertices(&vt.tangents[k]));
        let err = relative_l2(&tan.images[k].to_dense(), &fd);
        eprintln!("{name}: relative L2 error {err:.2e}");
        assert!(err < 1e-3, "{name}: relative L2 error {err}");
    }
}

/// Two flat-coloured bumpy spheres, one partly behind the other, under uniform light: each
/// surface renders as a constant, so the image varies only through the edge bands and the
/// check isolates the antialiasing. Steps up to 1e-5 m move edges by ~1e-2 px, so the central
/// differences straddle many pixel-centre crossings and band hand-offs between edges; with a
/// discontinuous or kinked band they would not agree.
#[test]
fn edge_bands_are_differentiable_at_coarse_steps() {
    let a = primitives::transformed(
        &primitives::bumpy_sphere(0.1, 20, 28, 0.25),
        &RigidTransform::from_rt([0.4, 0.7, 0.2, 0.03, -0.005, 0.5]),
    );
    let b = primitives::transformed(
        &primitives::bumpy_sphere(0.08, 16, 24, 0.2),
        &RigidTransform::from_rt([0.1, -0.3, 0.5, -0.06, 0.01, 0.6]),
    );
    let na = a.positions.len();
    let mut positions = a.positions.clone();
    positions.extend(&b.positions);
    let mut triangles = a.triangles.clone();
    triangles.extend(b.triangles.iter().map(|t| t.map(|v| v + na as u32)));
    let mesh = TriangleMesh {
        positions,
        triangles,
        uvs: None,
    };
    let colours = (0..mesh.positions.len())
        .map(|i| {
            if i < na {
                [0.8, 0.5, 0.3]
            } else {
                [0.2, 0.6, 0.9]
            }
        })
        .collect();
    let setup = Setup::new(
        mesh,
        Albedo::PerVertex(colours),
        ShLighting::uniform([1.0; 3]),
        Background::Colour([0.1, 0.2, 0.3]),
    );
    let renderer = Renderer::new(camera(160, 120, 220.0), RenderOptions::default());
    let render = renderer.render(&setup.scene()).unwrap();
    let occlusion = occlusion_blends(&render);
    assert!(occlusion > 10, "needs occlusion blends, has {occlusion}");
    let vt = vertex_tangents(&setup.mesh);
    let params = ParameterSet {
        vertex: Some(&vt),
        ..Default::default()
    };
    let tan = renderer.tangents(&setup.scene(), &render, &params).unwrap();
    for h in [1e-7, 1e-6, 1e-5] {
        for (k, name) in vt.names.iter().enumerate() {
            let fd = central_difference(&renderer, &setup, h, move_vertices(&vt.tangents[k]));
            let err = relative_l2(&tan.images[k].to_dense(), &fd);
            eprintln!("step {h:e} {name}: relative L2 error {err:.2e}");
            assert!(err < 1e-3, "step {h:e} {name}: relative L2 error {err}");
        }
    }
}

/// A coarse, shaded sphere with noisy vertex colours (colour and shading slopes jump across
/// every interior edge) and no self-occlusion: with the blend across interior edges the image
/// is C1 there, so central differences at steps that straddle many pixel-centre crossings of
/// interior edges still agree; without it the same check sees the kinks (which is what makes
/// it a check).
#[test]
fn shading_is_smooth_across_interior_edges() {
    let mesh = primitives::transformed(
        &primitives::uv_sphere(0.1, 10, 14),
        &RigidTransform::from_rt([0.4, 0.7, 0.2, 0.01, -0.005, 0.45]),
    );
    let colours = vertex_colours(&mesh);
    let setup = Setup::new(
        mesh,
        Albedo::PerVertex(colours),
        lighting(),
        Background::Colour([0.1, 0.2, 0.3]),
    );
    let vt = vertex_tangents(&setup.mesh);
    let params = ParameterSet {
        vertex: Some(&vt),
        ..Default::default()
    };
    // Only the surface's inside: the edge bands have their own test.
    let worst = |smooth_seams: bool, h: f64| {
        let options = RenderOptions {
            smooth_seams,
            ..Default::default()
        };
        let renderer = Renderer::new(camera(160, 120, 220.0), options);
        let render = renderer.render(&setup.scene()).unwrap();
        let mut inside: Vec<bool> = render
            .frame
            .tri_id
            .iter()
            .map(|&t| t != raster::NO_TRIANGLE)
            .collect();
        for it in &render.frame.aa {
            inside[it.target as usize] = false;
        }
        let keep = |img: &[[f64; 3]]| -> Vec<[f64; 3]> {
            img.iter()
                .zip(&inside)
                .map(|(v, &k)| if k { *v } else { [0.0; 3] })
                .collect()
        };
        let tan = renderer.tangents(&setup.scene(), &render, &params).unwrap();
        (0..vt.names.len())
            .map(|k| {
                let fd = central_difference(&renderer, &setup, h, move_vertices(&vt.tangents[k]));
                relative_l2(&keep(&tan.images[k].to_dense()), &keep(&fd))
            })
            .fold(0.0, f64::max)
    };
    for h in [2e-5, 5e-5] {
        let (smooth, kinked) = (worst(true, h), worst(false, h));
        eprintln!("step {h:e}: worst relative L2 error {smooth:.2e} smoothed, {kinked:.2e} not");
        assert!(smooth < 1e-3, "step {h:e}: {smooth}");
        assert!(
            kinked > 3.0 * smooth,
            "step {h:e}: the scene must have kinks to remove"
        );
    }
}

/// The edge band straddles silhouettes: a pixel centre on a straight edge over a flat
/// background is half covered, and a flat-coloured triangle's rendered area (the sum of its
/// coverage) matches its true area, so silhouettes are not dilated.
#[test]
fn edge_band_coverage_is_unbiased() {
    let cam = camera(160, 120, 100.0);
    let z = 1.0;
    // One edge runs vertically through the pixel centres of column 80; the others are generic.
    let px = [[80.0, 10.0], [150.37, 63.21], [80.0, 110.0]];
    let positions: Vec<Vector3<f64>> = px
        .iter()
        .map(|p| {
            Vector3::new(
                (p[0] - cam.cx) / cam.fx * z,
                (p[1] - cam.cy) / cam.fy * z,
                z,
            )
        })
        .collect();
    let mesh = TriangleMesh {
        positions,
        triangles: vec![[0, 1, 2]],
        uvs: None,
    };
    let (fg, bg) = (0.8, 0.2);
    let setup = Setup::new(
        mesh,
        Albedo::PerVertex(vec![[fg; 3]; 3]),
        ShLighting::uniform([1.0; 3]),
        Background::Colour([bg; 3]),
    );
    let options = RenderOptions {
        cull_back_faces: false,
        ..Default::default()
    };
    let renderer = Renderer::new(cam, options);
    let render = renderer.render(&setup.scene()).unwrap();
    let cover = |x: u32, y: u32| (render.image.get(x, y)[0] - bg) / (fg - bg);
    for y in 20..=100 {
        let c = cover(80, y);
        assert!(
            (c - 0.5).abs() < 1e-9,
            "pixel (80, {y}) on the edge: coverage {c}"
        );
    }
    let mut area = 0.0;
    for y in 0..120 {
        for x in 0..160 {
            area += cover(x, y);
        }
    }
    let (a, b, c) = (px[0], px[1], px[2]);
    let want = 0.5 * ((b[0] - a[0]) * (c[1] - a[1]) - (c[0] - a[0]) * (b[1] - a[1])).abs();
    let len = |p: [f64; 2], q: [f64; 2]| ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt();
    let perimeter = len(a, b) + len(b, c) + len(c, a);
    let per_length = (area - want) / perimeter;
    eprintln!("area {area:.4} px^2, true {want:.4}, bias {per_length:.2e} px^2 per px of edge");
    assert!(
        per_length.abs() < 1e-2,
        "area {area} vs {want}: {per_length} px^2 per px of edge"
    );
}

#[test]
fn vertex_tangents_of_textured_surface_match_central_differences() {
    let setup = bumpy_setup(true);
    let renderer = Renderer::new(camera(160, 120, 220.0), RenderOptions::default());
    let render = renderer.render(&setup.scene()).unwrap();
    let vt = vertex_tangents(&setup.mesh);
    let params = ParameterSet {
        vertex: Some(&vt),
        ..Default::default()
    };
    let tan = renderer.tangents(&setup.scene(), &render, &params).unwrap();
    for k in [1, 3, 6] {
        let fd = central_difference(&renderer, &setup, 1e-8, move_vertices(&vt.tangents[k]));
        let err = relative_l2(&tan.images[k].to_dense(), &fd);
        eprintln!("{} (textured): relative L2 error {err:.2e}", vt.names[k]);
        assert!(err < 1e-3, "{}: relative L2 error {err}", vt.names[k]);
    }
}

#[test]
fn lighting_and_albedo_tangents_match_central_differences() {
    for textured in [false, true] {
        let setup = bumpy_setup(textured);
        let renderer = Renderer::new(camera(160, 120, 220.0), RenderOptions::default());
        let render = renderer.render(&setup.scene()).unwrap();
        // Albedo entries that are visible: those of the triangle at the image centre.
        let centre = render.triangle_at(80, 60).expect("surface at the centre");
        let entries: Vec<usize> = if textured {
            let mut l = shading::Local::default();
            shading::local_ray_into(
                &render.frame,
                &renderer.camera,
                &setup.scene(),
                centre as usize,
                geometry::ray(&renderer.camera, 80.0, 60.0),
                false,
                &mut l,
            );
            l.footprint.texel.iter().map(|&t| t as usize).collect()
        } else {
            setup.mesh.triangles[centre as usize]
                .iter()
                .map(|&v| v as usize)
                .collect()
        };
        let sel = AlbedoSelection::Some(
            entries
                .iter()
                .enumerate()
                .map(|(i, &index)| AlbedoParam {
                    index,
                    channel: i % 3,
                })
                .collect(),
        );
        let params = ParameterSet {
            vertex: None,
            lighting: true,
            albedo: Some(&sel),
        };
        let tan = renderer.tangents(&setup.scene(), &render, &params).unwrap();
        for (j, c) in [(0, 0), (2, 1), (3, 2), (6, 0), (8, 1)] {
            let fd = central_difference(&renderer, &setup, 1e-6, |s, h| {
                s.lighting.coefficients[j][c] += h
            });
            let err = relative_l2(&tan.images[3 * j + c].to_dense(), &fd);
            eprintln!("sh{j}.{c} (textured {textured}): relative L2 error {err:.2e}");
            assert!(err < 1e-3, "sh{j}.{c}: relative L2 error {err}");
        }
        let AlbedoSelection::Some(sel) = &sel else {
            unreachable!()
        };
        for (q, a) in sel.iter().enumerate() {
            let fd = central_difference(&renderer, &setup, 1e-6, |s, h| match &mut s.albedo {
                Albedo::PerVertex(v) => v[a.index][a.channel] += h,
                Albedo::Texture(t) => t.texels[a.index][a.channel] += h,
            });
            let img = &tan.images[27 + q];
            assert!(img.nnz() > 0, "albedo {a:?} touches no pixel");
            let err = relative_l2(&img.to_dense(), &fd);
            eprintln!("albedo {a:?} (textured {textured}): relative L2 error {err:.2e}");
            assert!(
                err < 1e-3,
                "albedo {a:?} (textured {textured}): error {err}"
            );
        }
    }
}

/// <v, J t> = <J^T v, t> over every parameter type at once.
#[test]
fn reverse_mode_is_the_transpose_of_forward_mode() {
    for textured in [false, true] {
        let setup = bumpy_setup(textured);
        let renderer = Renderer::new(camera(160, 120, 220.0), RenderOptions::default());
        let scene = setup.scene();
        let render = renderer.render(&scene).unwrap();
        let vt = vertex_tangents(&setup.mesh);
        let sel = AlbedoSelection::Some(
            (0..40)
                .map(|i| AlbedoParam {
                    index: (i * 37) % setup.albedo.len(),
                    channel: i % 3,
                })
                .collect(),
        );
        let params = ParameterSet {
            vertex: Some(&vt),
            lighting: true,
            albedo: Some(&sel),
        };
        let tan = renderer.tangents(&scene, &render, &params).unwrap();
        let v: Vec<[f64; 3]> = (0..render.image.pixels.len())
            .map(|i| [noise(i, 11), noise(i, 12), noise(i, 13)])
            .collect();
        let grad = renderer.vjp(&scene, &render, &params, &v).unwrap();
        assert_eq!(grad.names, tan.names);
        let t: Vec<f64> = (0..tan.images.len()).map(|k| noise(k, 21)).collect();
        let lhs: f64 = tan
            .images
            .iter()
            .zip(&t)
            .map(|(img, tk)| tk * img.dot(&v))
            .sum();
        let rhs: f64 = grad.values.iter().zip(&t).map(|(g, tk)| g * tk).sum();
        let rel = (lhs - rhs).abs() / lhs.abs().max(rhs.abs());
        eprintln!("textured {textured}: <v,Jt> {lhs} <J^T v,t> {rhs} relative {rel:.2e}");
        assert!(
            rel < 1e-6,
            "textured {textured}: <v,Jt> {lhs} vs <J^T v,t> {rhs}: {rel}"
        );
        // Per parameter, against the scale of the summed terms: tangents are stored as f32.
        let mut worst: f64 = 0.0;
        for (k, img) in tan.images.iter().enumerate() {
            let a = img.dot(&v);
            let b = grad.values[k];
            let scale: f64 = img
                .iter()
                .map(|(i, x)| (0..3).map(|c| (x[c] as f64 * v[i][c]).abs()).sum::<f64>())
                .sum();
            let e = (a - b).abs() / scale.max(f64::MIN_POSITIVE);
            worst = worst.max(e);
            assert!(
                e < 1e-6,
                "{}: {a} vs {b} (term scale {scale})",
                tan.names[k]
            );
        }
        eprintln!("textured {textured}: worst per-parameter error / term scale {worst:.2e}");
    }
}

/// Unit albedo under an environment of bands 0..2 renders E(n)/pi exactly up to tessellation.
#[test]
fn sh_shading_of_a_sphere_matches_analytic_irradiance() {
    let radius = 0.1;
    let centre = Vector3::new(0.0, 0.0, 0.5);
    let sphere = primitives::uv_sphere(radius, 96, 192);
    let mesh = primitives::transformed(
        &sphere,
        &RigidTransform::from_rt([0.0, 0.0, 0.0, centre.x, centre.y, centre.z]),
    );
    let d = Vector3::new(0.3, -0.5, -0.8).normalize();
    let e = Vector3::new(-0.6, 0.2, -0.4).normalize();
    let (a, b, c) = (0.7, 0.4, 0.25);
    // Project the radiance a + b (d.w) + c P2(e.w) onto the basis by quadrature.
    let n = 100_000;
    let golden = PI * (3.0 - 5f64.sqrt());
    let mut coefficients = [[0.0; 3]; SH_COUNT];
    for i in 0..n {
        let z = 1.0 - (2.0 * i as f64 + 1.0) / n as f64;
        let r = (1.0 - z * z).sqrt();
        let w = Vector3::new(
            r * (golden * i as f64).cos(),
            r * (golden * i as f64).sin(),
            z,
        );
        let radiance = a + b * d.dot(&w) + c * 0.5 * (3.0 * e.dot(&w).powi(2) - 1.0);
        for (j, y) in sh_basis(&w).iter().enumerate() {
            coefficients[j][0] += radiance * y * 4.0 * PI / n as f64;
        }
    }
    for cj in &mut coefficients {
        *cj = [cj[0]; 3];
    }
    let nv = mesh.positions.len();
    let setup = Setup::new(
        mesh,
        Albedo::PerVertex(vec![[1.0; 3]; nv]),
        ShLighting { coefficients },
        Background::Colour([0.0; 3]),
    );
    let cam = camera(120, 120, 250.0);
    let renderer = Renderer::new(cam, RenderOptions::default());
    let render = renderer.render(&setup.scene()).unwrap();
    let mut worst: f64 = 0.0;
    let mut count = 0;
    for y in 0..120 {
        for x in 0..120 {
            let ray = Vector3::new(
                (x as f64 - cam.cx) / cam.fx,
                (y as f64 - cam.cy) / cam.fy,
                1.0,
            )
            .normalize();
            // Ray-sphere intersection, nearest root; skip rays within ~2 px of the rim.
            let bq = ray.dot(&centre);
            let disc = bq * bq - (centre.norm_squared() - radius * radius);
            if disc < (0.2 * radius).powi(2) {
                continue;
            }
            let hit = ray * (bq - disc.sqrt());
            let normal = (hit - centre) / radius;
            let want = (PI * a
                + 2.0 * PI / 3.0 * b * d.dot(&normal)
                + PI / 4.0 * c * 0.5 * (3.0 * e.dot(&normal).powi(2) - 1.0))
                / PI;
            let got = render.image.get(x, y)[0];
            worst = worst.max((got - want).abs() / want.abs());
            count += 1;
        }
    }
    assert!(count > 5000, "{count} pixels checked");
    assert!(worst < 2e-3, "worst relative shading error {worst}");
}

/// Perspective-correct UV interpolation and bilinear sampling on a tilted quad, against a
/// direct ray-plane intersection and sampling.
#[test]
fn textured_quad_matches_direct_sampling() {
    let (tw, th) = (16u32, 12u32);
    let texels: Vec<[f64; 3]> = (0..(tw * th) as usize)
        .map(|i| {
            [
                0.5 + 0.5 * noise(i, 5),
                0.5 + 0.5 * noise(i, 6),
                0.5 + 0.5 * noise(i, 7),
            ]
        })
        .collect();
    let texture = Texture::new(tw, th, texels.clone()).unwrap();
    // Quad faces +z; turn it to face the camera, tilted by 50 degrees.
    let pose = RigidTransform::from_rt([0.3, PI - 0.9, 0.1, 0.01, -0.02, 0.6]);
    let (qw, qh) = (0.3, 0.25);
    let mesh = primitives::transformed(&primitives::quad(qw, qh, 3, 2), &pose);
    let setup = Setup::new(
        mesh,
        Albedo::Texture(texture),
        ShLighting::uniform([1.0; 3]),
        Background::Colour([0.0; 3]),
    );
    let cam = camera(160, 120, 200.0);
    let renderer = Renderer::new(cam, RenderOptions::default());
    let render = renderer.render(&setup.scene()).unwrap();
    let inv = pose.inverse();
    let mut count = 0;
    for y in 0..120u32 {
        for x in 0..160u32 {
            let ray = Vector3::new(
                (x as f64 - cam.cx) / cam.fx,
                (y as f64 - cam.cy) / cam.fy,
                1.0,
            );
            // Intersect with the plane z = 0 of the quad's frame.
            let o = inv.apply(&Vector3::zeros());
            let dir = inv.rotation * ray;
            let s = -o.z / dir.z;
            let p = o + dir * s;
            let uv = Vector2::new(p.x / qw + 0.5, p.y / qh + 0.5);
            // Stay a pixel away from the quad's border, where antialiasing blends.
            let margin = 0.03;
            if uv.x < margin || uv.x > 1.0 - margin || uv.y < margin || uv.y > 1.0 - margin {
                continue;
            }
            let sx = uv.x * tw as f64 - 0.5;
            let sy = (1.0 - uv.y) * th as f64 - 0.5;
            let (x0, y0) = (sx.floor(), sy.floor());
            let (fx, fy) = (sx - x0, sy - y0);
            let at = |i: f64, j: f64| {
                let i = i.clamp(0.0, tw as f64 - 1.0) as usize;
                let j = j.clamp(0.0, th as f64 - 1.0) as usize;
                texels[j * tw as usize + i]
            };
            let got = render.image.get(x, y);
            for c in 0..3 {
                let want = (1.0 - fx) * (1.0 - fy) * at(x0, y0)[c]
                    + fx * (1.0 - fy) * at(x0 + 1.0, y0)[c]
                    + (1.0 - fx) * fy * at(x0, y0 + 1.0)[c]
                    + fx * fy * at(x0 + 1.0, y0 + 1.0)[c];
                assert!(
                    (got[c] - want).abs() < 1e-9,
                    "pixel ({x}, {y}): {} vs {want}",
                    got[c]
                );
            }
            count += 1;
        }
    }
    assert!(count > 2000, "{count} pixels checked");
}

#[test]
fn crop_render_equals_the_cropped_full_render() {
    let setup = bumpy_setup(false);
    let cam = camera(160, 120, 220.0);
    let full = Renderer::new(cam, RenderOptions::default())
        .render(&setup.scene())
        .unwrap();
    let n = 64u32;
    // Pixel-aligned window, and the same window turned by 90 degrees.
    let (ox, oy) = (50.0, 30.0);
    let centre = Vector2::new(ox + (n as f64 - 1.0) / 2.0, oy + (n as f64 - 1.0) / 2.0);
    for (rotation, map) in [
        (
            0.0,
            Box::new(|i: u32, j: u32| (ox as u32 + i, oy as u32 + j))
                as Box<dyn Fn(u32, u32) -> (u32, u32)>,
        ),
        (
            PI / 2.0,
            Box::new(|i: u32, j: u32| (ox as u32 + (n - 1 - j), oy as u32 + i)),
        ),
    ] {
        let crop = FaceCrop {
            centre: [centre.x, centre.y],
            size: n as f64,
            roll: rotation,
        };
        let cc = crop_camera(&cam, &crop, n).unwrap();
        let img = Renderer::new(cc, RenderOptions::default())
            .render(&setup.scene())
            .unwrap()
            .image;
        let mut worst: f64 = 0.0;
        // The border row and column lack their blend partners outside the window.
        for j in 1..n - 1 {
            for i in 1..n - 1 {
                let (x, y) = map(i, j);
                let a = img.get(i, j);
                let b = full.image.get(x, y);
                for c in 0..3 {
                    worst = worst.max((a[c] - b[c]).abs());
                }
            }
        }
        assert!(
            worst < 1e-9,
            "rotation {rotation}: worst difference {worst}"
        );
    }
}

#[test]
fn bad_inputs_are_errors() {
    let setup = bumpy_setup(false);
    let renderer = Renderer::new(camera(32, 24, 50.0), RenderOptions::default());
    let mut s = setup.scene();
    let short = Albedo::PerVertex(vec![[1.0; 3]; 3]);
    s.albedo = &short;
    assert!(matches!(renderer.render(&s), Err(RenderError::Albedo(_))));
    let bg = Background::Image(RgbImage::filled(10, 10, [0.0; 3]));
    let mut s = setup.scene();
    s.background = &bg;
    assert!(matches!(
        renderer.render(&s),
        Err(RenderError::BackgroundSize { .. })
    ));
    let render = renderer.render(&setup.scene()).unwrap();
    let vt = VertexTangents {
        names: vec!["x".into()],
        tangents: vec![vec![Vector3::zeros(); 2]],
    };
    let params = ParameterSet {
        vertex: Some(&vt),
        ..Default::default()
    };
    assert!(renderer.tangents(&setup.scene(), &render, &params).is_err());
    assert!(matches!(
        renderer.vjp(
            &setup.scene(),
            &render,
            &ParameterSet::default(),
            &[[0.0; 3]; 5]
        ),
        Err(RenderError::AdjointSize { .. })
    ));
}

/// Reusing buffers (`render_into`, `tangents_into`) gives what fresh calls give.
#[test]
fn reused_buffers_give_fresh_results() {
    let a = bumpy_setup(false);
    let b = bumpy_setup(true);
    let renderer = Renderer::new(camera(160, 120, 220.0), RenderOptions::default());
    let vt = vertex_tangents(&a.mesh);
    let few = VertexTangents {
        names: vt.names[..3].to_vec(),
        tangents: vt.tangents[..3].to_vec(),
    };
    let mut render = renderer.render(&b.scene()).unwrap();
    let mut out = TangentImages::default();
    let all = ParameterSet {
        vertex: Some(&vt),
        lighting: true,
        albedo: None,
    };
    renderer
        .tangents_into(&b.scene(), &render, &all, &mut out)
        .unwrap();
    renderer.render_into(&a.scene(), &mut render).unwrap();
    let fresh = renderer.render(&a.scene()).unwrap();
    assert_eq!(render.image, fresh.image);
    let params = ParameterSet {
        vertex: Some(&few),
        ..Default::default()
    };
    renderer
        .tangents_into(&a.scene(), &render, &params, &mut out)
        .unwrap();
    let want = renderer.tangents(&a.scene(), &fresh, &params).unwrap();
    assert_eq!(out.names, want.names);
    assert_eq!(out.images, want.images);
}

/// Rendering a moving object into one `Render` (which refills only the previously drawn
/// rectangle) gives exactly what fresh renders give, also when the background, the camera size
/// or the object's position change between calls.
#[test]
fn reused_buffers_follow_moving_objects_and_background_changes() {
    let base = bumpy_setup(false);
    let renderer = Renderer::new(camera(160, 120, 220.0), RenderOptions::default());
    let mut reused = Render::empty();
    let shifted = |s: &Setup, dx: f64, dy: f64| {
        let pose = RigidTransform::from_rt([0.0, 0.0, 0.0, dx, dy, 0.0]);
        let mesh = primitives::transformed(&s.mesh, &pose);
        Setup::new(
            mesh,
            Albedo::PerVertex(vertex_colours(&s.mesh)),
            lighting(),
            Background::Colour([0.1, 0.2, 0.3]),
        )
    };
    let mut setups: Vec<Setup> = [(0.0, 0.0), (0.06, 0.02), (-0.05, -0.04), (0.3, 0.0)]
        .iter()
        .map(|&(dx, dy)| shifted(&base, dx, dy))
        .collect();
    let mut other_colour = shifted(&base, 0.01, 0.0);
    other_colour.background = Background::Colour([0.7, 0.1, 0.0]);
    setups.push(other_colour);
    let mut image_bg = shifted(&base, -0.02, 0.01);
    image_bg.background = Background::Image(RgbImage::filled(160, 120, [0.3, 0.3, 0.9]));
    setups.push(image_bg);
    setups.push(shifted(&base, 0.0, 0.03));
    let mut drew_nothing_seen = false;
    for s in &setups {
        renderer.render_into(&s.scene(), &mut reused).unwrap();
        let fresh = renderer.render(&s.scene()).unwrap();
        assert_eq!(reused.image, fresh.image);
        assert_eq!(reused.frame.tri_id, fresh.frame.tri_id);
        assert_eq!(reused.frame.depth, fresh.frame.depth);
        drew_nothing_seen |= fresh.frame.covered.is_none();
    }
    // The shift by 0.3 m takes the object out of view: the empty frame is covered too.
    assert!(drew_nothing_seen);
    let small = Renderer::new(camera(90, 70, 120.0), RenderOptions::default());
    small.render_into(&setups[0].scene(), &mut reused).unwrap();
    assert_eq!(
        reused.image,
        small.render(&setups[0].scene()).unwrap().image
    );
}
