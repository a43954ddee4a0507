//! Meshes built in code, for tests, benchmarks and the CLI's checks. All wind counter-clockwise
//! seen from outside (docs/conventions.md, "Rendering").

use std::f64::consts::PI;

use facesolve_calib::RigidTransform;
use nalgebra::{Vector2, Vector3};

use crate::mesh::TriangleMesh;

/// A closed sphere of latitude rings (poles are single vertices), centred at the origin.
pub fn uv_sphere(radius: f64, rings: usize, segments: usize) -> TriangleMesh {
    bumpy_sphere(radius, rings, segments, 0.0)
}

/// A closed, star-shaped surface `r = radius (1 + amplitude sin(3 theta) cos(4 phi))`: with an
/// amplitude of ~0.2 its bumps occlude each other when seen from most directions.
pub fn bumpy_sphere(radius: f64, rings: usize, segments: usize, amplitude: f64) -> TriangleMesh {
    let rings = rings.max(2);
    let segments = segments.max(3);
    let point = |theta: f64, phi: f64| {
        let r = radius * (1.0 + amplitude * (3.0 * theta).sin() * (4.0 * phi).cos());
        Vector3::new(
            r * theta.sin() * phi.cos(),
            r * theta.sin() * phi.sin(),
            r * theta.cos(),
        )
    };
    let mut positions = vec![point(0.0, 0.0)];
    let mut uvs = vec![Vector2::new(0.5, 1.0)];
    for i in 1..rings {
        let theta = PI * i as f64 / rings as f64;
        for j in 0..segments {
            let phi = 2.0 * PI * j as f64 / segments as f64;
            positions.push(point(theta, phi));
            uvs.push(Vector2::new(
                j as f64 / segments as f64,
                1.0 - i as f64 / rings as f64,
            ));
        }
    }
    positions.push(point(PI, 0.0));
    uvs.push(Vector2::new(0.5, 0.0));
    let bottom = (positions.len() - 1) as u32;
    let ring = |i: usize, j: usize| (1 + (i - 1) * segments + j % segments) as u32;
    let mut triangles = Vec::new();
    for j in 0..segments {
        triangles.push([0, ring(1, j), ring(1, j + 1)]);
    }
    for i in 1..rings - 1 {
        for j in 0..segments {
            let (a, b) = (ring(i, j), ring(i, j + 1));
            let (c, d) = (ring(i + 1, j), ring(i + 1, j + 1));
            triangles.push([a, c, d]);
            triangles.push([a, d, b]);
        }
    }
    for j in 0..segments {
        triangles.push([ring(rings - 1, j), bottom, ring(rings - 1, j + 1)]);
    }
    TriangleMesh {
        positions,
        triangles,
        uvs: Some(uvs),
    }
}

/// A `width` x `height` rectangle in the z = 0 plane facing +z, split into `nx` x `ny` cells,
/// with UVs `u = x / width + 1/2`, `v = y / height + 1/2`.
pub fn quad(width: f64, height: f64, nx: usize, ny: usize) -> TriangleMesh {
    let (nx, ny) = (nx.max(1), ny.max(1));
    let mut positions = Vec::new();
    let mut uvs = Vec::new();
    for j in 0..=ny {
        for i in 0..=nx {
            let u = i as f64 / nx as f64;
            let v = j as f64 / ny as f64;
            positions.push(Vector3::new((u - 0.5) * width, (v - 0.5) * height, 0.0));
            uvs.push(Vector2::new(u, v));
        }
    }
    let idx = |i: usize, j: usize| (j * (nx + 1) + i) as u32;
    let mut triangles = Vec::new();
    for j in 0..ny {
        for i in 0..nx {
            triangles.push([idx(i, j), idx(i + 1, j), idx(i + 1, j + 1)]);
            triangles.push([idx(i, j), idx(i + 1, j + 1), idx(i, j + 1)]);
        }
    }
    TriangleMesh {
        positions,
        triangles,
        uvs: Some(uvs),
    }
}

/// The mesh with every vertex mapped through `t`.
pub fn transformed(mesh: &TriangleMesh, t: &RigidTransform) -> TriangleMesh {
    TriangleMesh {
        positions: mesh.positions.iter().map(|p| t.apply(p)).collect(),
        ..mesh.clone()
    }
}
