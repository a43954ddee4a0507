//! Small rigs for unit tests.

use nalgebra::{Vector2, Vector3};

use super::{Blendshape, Jaw, Rig, RigData};

/// A curved 5x4 grid (metres) with three blendshapes and a graded jaw weight.
pub fn small_rig() -> Rig {
    let (nx, ny) = (5usize, 4usize);
    let mut neutral = Vec::new();
    let mut uvs = Vec::new();
    for j in 0..ny {
        for i in 0..nx {
            let x = -0.04 + 0.02 * i as f64;
            let y = -0.03 + 0.02 * j as f64;
            neutral.push(Vector3::new(x, y, 0.05 - 4.0 * x * x - 2.0 * y * y));
            uvs.push(Vector2::new(
                i as f64 / (nx - 1) as f64,
                j as f64 / (ny - 1) as f64,
            ));
        }
    }
    let mut triangles = Vec::new();
    for j in 0..ny - 1 {
        for i in 0..nx - 1 {
            let a = (j * nx + i) as u32;
            let b = a + 1;
            let c = a + nx as u32;
            let d = c + 1;
            triangles.push([a, b, d]);
            triangles.push([a, d, c]);
        }
    }
    let n = neutral.len();
    let dense = |f: &dyn Fn(usize) -> Vector3<f64>| (0..n).map(f).collect::<Vec<_>>();
    let blendshapes = vec![
        Blendshape::from_dense(
            "s0",
            &dense(&|i| Vector3::new(0.0, 0.003 * (i % nx) as f64, 0.001)),
            0.0,
        ),
        Blendshape::from_dense(
            "s1",
            &dense(&|i| {
                if i < nx {
                    Vector3::new(0.002, -0.001, 0.004)
                } else {
                    Vector3::zeros()
                }
            }),
            0.0,
        ),
        Blendshape::from_dense(
            "s2",
            &dense(&|i| Vector3::new(-0.001 * (i / nx) as f64, 0.0, 0.002)),
            0.0,
        ),
    ];
    let weights = (0..n)
        .map(|i| match i / nx {
            0 => 1.0,
            1 => 0.6,
            2 => 0.1,
            _ => 0.0,
        })
        .collect();
    Rig::new(RigData {
        name: "small".into(),
        neutral,
        triangles,
        uvs: Some(uvs),
        blendshapes,
        jaw: Some(Jaw {
            pivot: Vector3::new(0.0, 0.01, -0.08),
            weights,
        }),
        ..Default::default()
    })
    .expect("valid test rig")
}
