//! A strict Wavefront OBJ reader that keeps the file's vertex order.
//!
//! Why not `tobj`: it renumbers vertices by first use in the face list, and a rig needs vertex i
//! of the file to stay vertex i (FaceMesh landmark i on the canonical mesh; the same vertex across
//! blendshape files).

use std::collections::HashMap;
use std::path::Path;

use nalgebra::{Vector2, Vector3};

use super::RigError;

/// Positions in file units, triangles (polygons fanned), and per-vertex UVs when every face
/// corner has one and each vertex has a single UV.
#[derive(Clone, Debug)]
pub struct ObjMesh {
    pub positions: Vec<Vector3<f64>>,
    pub triangles: Vec<[u32; 3]>,
    pub uvs: Option<Vec<Vector2<f64>>>,
}

pub fn read(path: &Path) -> Result<ObjMesh, RigError> {
    let text = std::fs::read_to_string(path).map_err(|error| RigError::Io {
        path: path.to_path_buf(),
        error,
    })?;
    parse(&text).map_err(|m| RigError::file(path, m))
}

pub fn parse(text: &str) -> Result<ObjMesh, String> {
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
    let uvs = per_vertex_uvs(positions.len(), &texcoords, &corner_uv)?;
    Ok(ObjMesh {
        positions,
        triangles,
        uvs,
    })
}

fn per_vertex_uvs(
    n: usize,
    texcoords: &[Vector2<f64>],
    corners: &[(u32, Option<usize>)],
) -> Result<Option<Vec<Vector2<f64>>>, String> {
    if texcoords.is_empty() || corners.iter().any(|c| c.1.is_none()) {
        return Ok(None);
    }
    let mut uv: HashMap<u32, usize> = HashMap::new();
    for &(v, t) in corners {
        let t = t.expect("checked above");
        if let Some(&old) = uv.get(&v) {
            if texcoords[old] != texcoords[t] {
                return Err(format!(
                    "vertex {} has two different UVs ({} and {}); a rig needs one UV per vertex \
                     (split the UV seam into separate vertices)",
                    v + 1,
                    old + 1,
                    t + 1
                ));
            }
        } else {
            uv.insert(v, t);
        }
    }
    Ok(Some(
        (0..n as u32)
            .map(|v| uv.get(&v).map(|&t| texcoords[t]).unwrap_or_default())
            .collect(),
    ))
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
