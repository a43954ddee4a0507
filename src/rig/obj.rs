//! The Wavefront OBJ reader: rigs (neutral, blendshapes, parts), the demo rig's canonical mesh,
//! and plain meshes for `facesolve render` and the renderer benchmark. It keeps the file's
//! vertex order.
//!
//! Why not `tobj`: it renumbers vertices by first use in the face list, and a rig needs vertex i
//! of the file to stay vertex i (FaceMesh landmark i on the canonical mesh; the same vertex across
//! blendshape files).

use std::collections::HashMap;
use std::path::Path;

use nalgebra::{Vector2, Vector3};

use super::RigError;
use crate::mesh::TriangleMesh;

/// What to do with a vertex whose face corners give it different UVs (a UV seam).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum UvSeams {
    /// An error: a rig needs one UV per vertex, the same vertex across blendshape files.
    Reject,
    /// Split it: each further UV gets a copy of the vertex, appended after the file's vertices
    /// (which keep their indices). For meshes that are only rendered.
    Split,
}

/// Positions in file units, triangles (polygons fanned), and per-vertex UVs when every face
/// corner has one and each vertex has a single UV.
#[derive(Clone, Debug)]
pub struct ObjMesh {
    pub positions: Vec<Vector3<f64>>,
    pub triangles: Vec<[u32; 3]>,
    pub uvs: Option<Vec<Vector2<f64>>>,
}

/// Reads a rig's OBJ (UV seams rejected).
pub fn read(path: &Path) -> Result<ObjMesh, RigError> {
    read_with(path, UvSeams::Reject)
}

pub fn read_with(path: &Path, seams: UvSeams) -> Result<ObjMesh, RigError> {
    let text = crate::calib::read_text(path).map_err(|error| RigError::Io {
        path: path.to_path_buf(),
        error,
    })?;
    parse_with(&text, seams).map_err(|m| RigError::file(path, m))
}

/// A plain mesh to render: every object of the file in one mesh, UV seams split, positions
/// scaled by `scale` (an OBJ authored in centimetres takes 0.01).
pub fn read_mesh(path: &Path, scale: f64) -> Result<TriangleMesh, RigError> {
    let m = read_with(path, UvSeams::Split)?;
    Ok(TriangleMesh {
        positions: m.positions.iter().map(|p| p * scale).collect(),
        triangles: m.triangles,
        uvs: m.uvs,
    })
}

pub fn parse(text: &str) -> Result<ObjMesh, String> {
    parse_with(text, UvSeams::Reject)
}

pub fn parse_with(text: &str, seams: UvSeams) -> Result<ObjMesh, String> {
    let mut positions = Vec::new();
    let mut texcoords: Vec<Vector2<f64>> = Vec::new();
    let mut triangles = Vec::new();
    let mut corner_uv: Vec<(u32, Option<usize>)> = Vec::new();
    for (lineno, line) in text.lines().enumerate() {
        let at = |m: String| format!("line {}: {m}", lineno + 1);
        let line = line.split('#').next().unwrap_or("").trim();
        let mut it = line.split_whitespace();
        let Some(tag) = it.next() else { continue };
        let nums = |it: std::str::SplitWhitespace, n: usize| -> Result<Vec<f64>, String> {
            let v: Vec<f64> = it
                .take(n)
                .map(|s| {
                    s.parse::<f64>()
                        .map_err(|_| at(format!("'{s}' is not a number")))
                })
                .collect::<Result<_, _>>()?;
            if v.len() < n || v.iter().any(|x| !x.is_finite()) {
                return Err(at(format!("'{tag}' needs {n} finite numbers")));
            }
            Ok(v)
        };
        match tag {
            "v" => {
                let v = nums(it, 3)?;
                positions.push(Vector3::new(v[0], v[1], v[2]));
            }
            "vt" => {
                let v = nums(it, 2)?;
                texcoords.push(Vector2::new(v[0], v[1]));
            }
            "f" => {
                let mut corners = Vec::new();
                for c in it {
                    let mut parts = c.split('/');
                    let resolve = |s: &str, len: usize, what: &str| -> Result<usize, String> {
                        let i: i64 = s.parse().map_err(|_| {
                            at(format!("bad {what} index '{s}' in face corner '{c}'"))
                        })?;
                        let r = if i < 0 { len as i64 + i } else { i - 1 };
                        if r < 0 || r as usize >= len {
                            return Err(at(format!(
                                "{what} index {i} out of range ({len} defined so far)"
                            )));
                        }
                        Ok(r as usize)
                    };
                    let v = resolve(parts.next().unwrap_or(""), positions.len(), "vertex")?;
                    let t = match parts.next() {
                        Some(s) if !s.is_empty() => Some(resolve(s, texcoords.len(), "texcoord")?),
                        _ => None,
                    };
                    corners.push((v as u32, t));
                }
                if corners.len() < 3 {
                    return Err(at(format!(
                        "a face needs 3 corners, found {}",
                        corners.len()
                    )));
                }
                for k in 1..corners.len() - 1 {
                    triangles.push([corners[0].0, corners[k].0, corners[k + 1].0]);
                    corner_uv.extend([corners[0], corners[k], corners[k + 1]]);
                }
            }
            // Normals, groups, materials and smoothing carry nothing a rig uses.
            _ => {}
        }
    }
    if positions.is_empty() {
        return Err("no vertices ('v' lines)".into());
    }
    if triangles.is_empty() {
        return Err("no faces ('f' lines)".into());
    }
    let uvs = per_vertex_uvs(
        &mut positions,
        &mut triangles,
        &texcoords,
        &corner_uv,
        seams,
    )?;
    Ok(ObjMesh {
        positions,
        triangles,
        uvs,
    })
}

/// `corners[3 i + j]` is corner j of triangle i. With `UvSeams::Split`, a corner whose vertex
/// already has another UV is moved onto a copy of the vertex carrying that UV.
fn per_vertex_uvs(
    positions: &mut Vec<Vector3<f64>>,
    triangles: &mut [[u32; 3]],
    texcoords: &[Vector2<f64>],
    corners: &[(u32, Option<usize>)],
    seams: UvSeams,
) -> Result<Option<Vec<Vector2<f64>>>, String> {
    if texcoords.is_empty() || corners.iter().any(|c| c.1.is_none()) {
        return Ok(None);
    }
    // Per file vertex: the texcoords it carries and the vertex each is on (itself first).
    let mut uv: HashMap<u32, Vec<(usize, u32)>> = HashMap::new();
    let mut uvs = vec![Vector2::default(); positions.len()];
    for (k, &(v, t)) in corners.iter().enumerate() {
        let t = t.expect("checked above");
        let on = uv.entry(v).or_default();
        let index = match on.iter().find(|(old, _)| texcoords[*old] == texcoords[t]) {
            Some(&(_, index)) => index,
            None if on.is_empty() => {
                uvs[v as usize] = texcoords[t];
                v
            }
            None if seams == UvSeams::Split => {
                positions.push(positions[v as usize]);
                uvs.push(texcoords[t]);
                positions.len() as u32 - 1
            }
            None => {
                return Err(format!(
                    "vertex {} has two different UVs ({} and {}); a rig needs one UV per vertex \
                     (split the UV seam into separate vertices)",
                    v + 1,
                    on[0].0 + 1,
                    t + 1
                ));
            }
        };
        on.push((t, index));
        triangles[k / 3][k % 3] = index;
    }
    Ok(Some(uvs))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keeps_vertex_order_and_maps_uvs() {
        let m = parse(
            "# quad\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0.5 0.5\nvt 0 0\nvt 1 0\nvt 1 1\n\
             f 4/1 1/2 2/3 3/4\n",
        )
        .unwrap();
        assert_eq!(m.triangles, vec![[3, 0, 1], [3, 1, 2]]);
        let uvs = m.uvs.unwrap();
        assert_eq!(uvs[3], Vector2::new(0.5, 0.5));
        assert_eq!(uvs[0], Vector2::new(0.0, 0.0));
    }

    #[test]
    fn split_seams_copy_the_vertex_and_scale_reads_a_quad() {
        let text = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nvt 0.5 0.5\n\
                    f 1/1 2/2 3/3\nf 2/4 4/2 3/3\n";
        let m = parse_with(text, UvSeams::Split).unwrap();
        // Vertex 2 (index 1) carries two UVs: the second face gets a copy, index 4.
        assert_eq!(m.triangles, vec![[0, 1, 2], [4, 3, 2]]);
        assert_eq!(m.positions.len(), 5);
        assert_eq!(m.positions[4], m.positions[1]);
        let uvs = m.uvs.unwrap();
        assert_eq!(
            (uvs[1], uvs[4]),
            (Vector2::new(1.0, 0.0), Vector2::new(0.5, 0.5))
        );
        assert!(parse(text).is_err());

        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("quad.obj");
        std::fs::write(
            &path,
            "v 0 0 0\nv 100 0 0\nv 100 100 0\nv 0 100 0\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nf 1/1 2/2 3/3 4/4\n",
        )
        .unwrap();
        let m = read_mesh(&path, 0.01).unwrap();
        assert_eq!(m.triangles.len(), 2);
        assert_eq!(m.positions.len(), 4);
        assert!((m.positions[2] - Vector3::new(1.0, 1.0, 0.0)).norm() < 1e-12);
        assert_eq!(m.uvs.as_ref().unwrap()[2], Vector2::new(1.0, 1.0));
        let err = read_mesh(&dir.path().join("missing.obj"), 1.0).unwrap_err();
        assert!(err.to_string().contains("missing.obj"), "{err}");
    }

    #[test]
    fn errors_name_the_line() {
        let e = parse("v 0 0 0\nv 1 0 0\nf 1 2 3\n").unwrap_err();
        assert!(e.contains("line 3") && e.contains("vertex index 3"), "{e}");
        let e = parse("v 0 0\n").unwrap_err();
        assert!(e.contains("line 1"), "{e}");
        let e = parse(
            "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nvt 0 0\nvt 1 1\nf 1/1 2/1 3/1\nf 2/2 4/1 3/1\n",
        )
        .unwrap_err();
        assert!(e.contains("vertex 2 has two different UVs"), "{e}");
    }
}
