//! Plain OBJ meshes for the renderer's CLI and benchmarks (rigs load theirs through the rig
//! module). Vertices that carry different UVs on different faces are split, so UVs are
//! per-vertex as `TriangleMesh` wants them.

use std::path::Path;

use nalgebra::{Vector2, Vector3};

use super::RenderError;
use crate::mesh::TriangleMesh;

/// Reads every object of an OBJ file into one triangle mesh, scaling positions by `scale` (an
/// OBJ authored in centimetres takes 0.01).
pub fn read_obj(path: &Path, scale: f64) -> Result<TriangleMesh, RenderError> {
    let opts = tobj::LoadOptions {
        single_index: true,
        triangulate: true,
        ignore_points: true,
        ignore_lines: true,
    };
    let (models, _) = tobj::load_obj(path, &opts)
        .map_err(|e| RenderError::Mesh(format!("{}: {e}", path.display())))?;
    let mut mesh = TriangleMesh::default();
    let mut uvs = Vec::new();
    let mut all_uv = true;
    for m in &models {
        let base = mesh.positions.len() as u32;
        let p = &m.mesh.positions;
        mesh.positions.extend(
            p.chunks_exact(3)
                .map(|v| Vector3::new(v[0] as f64, v[1] as f64, v[2] as f64) * scale),
        );
        let t = &m.mesh.texcoords;
        if t.len() / 2 == p.len() / 3 {
            uvs.extend(
                t.chunks_exact(2)
                    .map(|v| Vector2::new(v[0] as f64, v[1] as f64)),
            );
        } else {
            all_uv = false;
        }
        mesh.triangles.extend(
            m.mesh
                .indices
                .chunks_exact(3)
                .map(|f| [base + f[0], base + f[1], base + f[2]]),
        );
    }
    if mesh.triangles.is_empty() {
        return Err(RenderError::Mesh(format!(
            "{}: no triangles",
            path.display()
        )));
    }
    if all_uv {
        mesh.uvs = Some(uvs);
    }
    Ok(mesh)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_a_quad_and_reports_missing_files() {
        let dir = std::env::temp_dir().join(format!("facesolve-obj-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("quad.obj");
        std::fs::write(
            &path,
            "v 0 0 0\nv 100 0 0\nv 100 100 0\nv 0 100 0\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nf 1/1 2/2 3/3 4/4\n",
        )
        .unwrap();
        let m = read_obj(&path, 0.01).unwrap();
        assert_eq!(m.triangles.len(), 2);
        assert_eq!(m.positions.len(), 4);
        assert!((m.positions[2] - Vector3::new(1.0, 1.0, 0.0)).norm() < 1e-12);
        assert_eq!(m.uvs.as_ref().unwrap()[2], Vector2::new(1.0, 1.0));
        let err = read_obj(&dir.join("missing.obj"), 1.0).unwrap_err();
        assert!(err.to_string().contains("missing.obj"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
