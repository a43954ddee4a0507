//! glTF 2.0 rigs (.gltf or .glb) through the `gltf` crate: the mesh with the most morph targets
//! (its primitives joined), morph targets as blendshapes (named by the mesh's
//! `extras.targetNames`), and a skin whose joint named "jaw" (or containing "jaw") drives the lower
//! face. glTF is in metres, +y up, front +z: the rig frame (docs/conventions.md, section "Rig").
//! The rest pose is what the file's skin gives at its nodes' transforms; the jaw pivot is the jaw
//! joint's rest-pose origin, and the jaw moves about rig-frame axes, not the joint's own axes.
//!
//! Over 700 lines because its unit tests (glTF files assembled in memory, one per way a file can
//! be wrong) live here and use the private helpers; the loader itself is about 550 lines.

use std::path::Path;

use nalgebra::{Matrix4, Vector2, Vector3, Vector4};

use super::{Blendshape, Jaw, Part, Rig, RigData, RigError, Surface};

/// Every node's world transform (`None` for nodes outside the scene), or why the hierarchy is not
/// a forest.
fn world_transforms(doc: &gltf::Document) -> Result<Vec<Option<Matrix4<f64>>>, String> {
    let n = doc.nodes().len();
    let mut out = vec![None; n];
    let roots: Vec<gltf::Node> = match doc.default_scene().or_else(|| doc.scenes().next()) {
        Some(s) => s.nodes().collect(),
        None => {
            // No scene: every node that is no other node's child.
            let mut child = vec![false; n];
            for node in doc.nodes() {
                for c in node.children() {
                    child[c.index()] = true;
                }
            }
            doc.nodes().filter(|node| !child[node.index()]).collect()
        }
    };
    // Depth first with an explicit stack (a deep chain of nodes must not overflow the call
    // stack); a node reached twice is a cycle or a shared child, which glTF forbids (nodes form
    // disjoint trees) and which would otherwise recurse forever or multiply the work.
    let mut stack: Vec<(gltf::Node, Matrix4<f64>)> = roots
        .into_iter()
        .rev()
        .map(|r| (r, Matrix4::identity()))
        .collect();
    while let Some((node, parent)) = stack.pop() {
        let i = node.index();
        if out[i].is_some() {
            return Err(format!(
                "node {i} is reached twice in the scene's node hierarchy (a cycle, or a node \
                 with two parents); glTF nodes must form trees"
            ));
        }
        let local = Matrix4::from_fn(|r, c| node.transform().matrix()[c][r] as f64);
        let m = parent * local;
        out[i] = Some(m);
        for ch in node.children() {
            stack.push((ch, m));
        }
    }
    Ok(out)
}

/// One mesh node's triangles at the rest pose.
struct NodeMesh {
    name: String,
    positions: Vec<Vector3<f64>>,
    triangles: Vec<[u32; 3]>,
    uvs: Option<Vec<Vector2<f64>>>,
    jaw_weights: Vec<f64>,
    targets: Vec<(String, Vec<Vector3<f64>>)>,
    /// The jaw joint's rest-pose origin, when the node's skin has a jaw joint.
    pivot: Option<Vector3<f64>>,
}

fn surface_for(name: &str) -> Surface {
    let n = name.to_lowercase();
    if n.contains("teeth") || n.contains("tooth") {
        Surface::Teeth
    } else if n.contains("mouth") || n.contains("tongue") {
        Surface::MouthInterior
    } else {
        Surface::Other
    }
}

/// Loads every mesh node of the default scene. The node with the most morph targets is the face
/// (it comes first, and if it is skinned its skin must have a jaw joint); the others (teeth,
/// tongue, eyes) follow: their morph targets join the face's shapes by name, and their skin
/// weights on a jaw joint make them follow the jaw (otherwise they follow the head).
pub fn load(path: &Path) -> Result<Rig, RigError> {
    let err = |m: String| RigError::file(path, m);
    let (doc, buffers) = import(path).map_err(err)?;
    let world = world_transforms(&doc).map_err(err)?;
    let mut nodes: Vec<gltf::Node> = doc
        .nodes()
        .filter(|n| n.mesh().is_some() && world[n.index()].is_some())
        .collect();
    if nodes.is_empty() {
        return Err(err("holds no mesh in its scene".into()));
    }
    let targets = |n: &gltf::Node| {
        n.mesh()
            .and_then(|m| m.primitives().next())
            .map(|p| p.morph_targets().len())
            .unwrap_or(0)
    };
    let main = (0..nodes.len())
        .max_by_key(|&k| (targets(&nodes[k]), usize::MAX - k))
        .expect("non-empty");
    let face = nodes.remove(main);
    nodes.insert(0, face);
    let meshes = nodes
        .iter()
        .enumerate()
        .map(|(k, n)| read_node(n, &world, &buffers, k == 0, &err))
        .collect::<Result<Vec<_>, _>>()?;

    let mut names: Vec<String> = meshes[0].targets.iter().map(|t| t.0.clone()).collect();
    for m in &meshes[1..] {
        for (t, _) in &m.targets {
            if !names.contains(t) {
                names.push(t.clone());
            }
        }
    }
    let total: usize = meshes.iter().map(|m| m.positions.len()).sum();
    let mut dense = vec![vec![Vector3::zeros(); total]; names.len()];
    let mut positions = Vec::with_capacity(total);
    let mut triangles = Vec::new();
    let mut uvs = Some(Vec::with_capacity(total));
    let mut jaw_weights = Vec::with_capacity(total);
    let mut parts = Vec::new();
    let pivot = meshes.iter().find_map(|m| m.pivot);
    for (k, m) in meshes.into_iter().enumerate() {
        let base = positions.len();
        for (t, d) in &m.targets {
            let s = names.iter().position(|n| n == t).expect("collected above");
            dense[s][base..base + d.len()].copy_from_slice(d);
        }
        let start = triangles.len();
        triangles.extend(m.triangles.iter().map(|t| t.map(|v| v + base as u32)));
        parts.push(Part {
            surface: if k == 0 {
                Surface::Skin
            } else {
                surface_for(&m.name)
            },
            name: m.name,
            triangles: start..triangles.len(),
        });
        positions.extend(m.positions);
        jaw_weights.extend(m.jaw_weights);
        uvs = match (uvs, m.uvs) {
            (Some(mut a), Some(b)) => {
                a.extend(b);
                Some(a)
            }
            _ => None,
        };
    }
    let blendshapes = names
        .iter()
        .zip(&dense)
        .map(|(n, d)| Blendshape::from_dense(n, d, 0.0))
        .collect();
    let jaw = match pivot {
        Some(pivot) => Some(Jaw {
            pivot,
            weights: jaw_weights,
        }),
        None => {
            tracing::warn!(
                "{}: no skin with a jaw joint, the rig has no jaw",
                path.display()
            );
            None
        }
    };
    let name = parts[0].name.clone();
    Rig::new(RigData {
        name,
        neutral: positions,
        triangles,
        uvs,
        albedo: None,
        blendshapes,
        jaw,
        parts,
        jaw_presets: Vec::new(),
    })
    .map_err(|e| err(e.to_string()))
}

/// The document and its buffers (images are not needed). Buffers must be in the file, in data:
/// URIs, or in files beside it or below it: a rig cannot make the loader read elsewhere.
fn import(path: &Path) -> Result<(gltf::Document, Vec<gltf::buffer::Data>), String> {
    let bytes = std::fs::read(path).map_err(|e| format!("cannot read: {e}"))?;
    let bytes = if bytes.starts_with(b"glTF") {
        bytes
    } else {
        // JSON glTF: the same encoding check as every text reader.
        crate::calib::decode_text(bytes)
            .map_err(|m| {
                format!(
                    "not a readable glTF 2.0 file: neither binary glTF (which starts with \
                     'glTF') nor JSON text ({m})"
                )
            })?
            .into_bytes()
    };
    let unreadable = |e: gltf::Error| format!("not a readable glTF 2.0 file: {e}");
    let gltf::Gltf { document, blob } =
        gltf::Gltf::from_slice_without_validation(&bytes).map_err(unreadable)?;
    // gltf-json 1.4's validation reads a primitive's POSITION accessor before it checks the
    // index (an out-of-range one panics), so that index is checked here first.
    let json = document.into_json();
    for (m, mesh) in json.meshes.iter().enumerate() {
        for (p, prim) in mesh.primitives.iter().enumerate() {
            let position = gltf::json::validation::Checked::Valid(gltf::Semantic::Positions);
            if let Some(i) = prim.attributes.get(&position)
                && i.value() >= json.accessors.len()
            {
                return Err(format!(
                    "mesh {m} primitive {p}: POSITION names accessor {} but the file has {} \
                     accessors",
                    i.value(),
                    json.accessors.len()
                ));
            }
        }
    }
    let document = gltf::Document::from_json(json).map_err(unreadable)?;
    for b in document.buffers() {
        if let gltf::buffer::Source::Uri(uri) = b.source()
            && !uri.starts_with("data:")
        {
            let p = Path::new(uri);
            let escapes = p.is_absolute()
                || uri.contains(':')
                || p.components()
                    .any(|c| !matches!(c, std::path::Component::Normal(_)));
            if escapes {
                return Err(format!(
                    "buffer {} names '{uri}', outside the rig's directory; buffers must be \
                     embedded, data: URIs or relative paths below the .gltf",
                    b.index()
                ));
            }
            let file = path.parent().unwrap_or(Path::new(".")).join(p);
            if let Err(e) = std::fs::metadata(&file) {
                return Err(format!("buffer {}: {}: {e}", b.index(), file.display()));
            }
        }
    }
    let base = path.parent().unwrap_or(Path::new("."));
    let buffers = gltf::import_buffers(&document, Some(base), blob).map_err(|e| match e {
        gltf::Error::Io(io) => format!("a buffer file beside it cannot be read: {io}"),
        e => unreadable(e),
    })?;
    Ok((document, buffers))
}

/// Checks an accessor before the gltf crate's reader iterates it: the type the rig needs, and
/// every item inside its buffer view and buffer (the reader would panic on a type mismatch and
/// silently stop short on a view too small for the declared count).
fn check_accessor(
    acc: &gltf::Accessor,
    buffers: &[gltf::buffer::Data],
    what: &str,
    dims: gltf::accessor::Dimensions,
    types: &[gltf::accessor::DataType],
) -> Result<(), String> {
    let i = acc.index();
    if acc.dimensions() != dims || !types.contains(&acc.data_type()) {
        return Err(format!(
            "accessor {i} ({what}) holds {:?} {:?}; expected {dims:?} of {types:?}",
            acc.dimensions(),
            acc.data_type()
        ));
    }
    if acc.sparse().is_some() {
        return Err(format!(
            "accessor {i} ({what}) is sparse; sparse accessors are not supported"
        ));
    }
    let Some(view) = acc.view() else {
        return Err(format!("accessor {i} ({what}) has no buffer view"));
    };
    let (elem, count) = (acc.size(), acc.count());
    let stride = view.stride().unwrap_or(elem);
    if stride < elem {
        return Err(format!(
            "accessor {i} ({what}): byte stride {stride} is less than its {elem}-byte items"
        ));
    }
    let needed = match count {
        0 => Some(0),
        n => (n - 1)
            .checked_mul(stride)
            .and_then(|b| b.checked_add(elem))
            .and_then(|b| b.checked_add(acc.offset())),
    };
    let buffer_len = buffers.get(view.buffer().index()).map_or(0, |b| b.len());
    let view_end = view.offset().checked_add(view.length());
    if needed.is_none_or(|n| n > view.length()) || view_end.is_none_or(|e| e > buffer_len) {
        return Err(format!(
            "accessor {i} ({what}) declares {count} {dims:?} items at offset {} but its buffer \
             view {} holds {} bytes (of a {buffer_len}-byte buffer)",
            acc.offset(),
            view.index(),
            view.length()
        ));
    }
    Ok(())
}

/// Every accessor a primitive's reads will touch, checked first.
fn check_primitive(
    prim: &gltf::Primitive,
    buffers: &[gltf::buffer::Data],
    skinned: bool,
) -> Result<(), String> {
    use gltf::Semantic;
    use gltf::accessor::{DataType as T, Dimensions as D};
    let pi = prim.index();
    let pos = prim
        .get(&Semantic::Positions)
        .ok_or_else(|| format!("mesh primitive {pi} has no POSITION"))?;
    check_accessor(&pos, buffers, "POSITION", D::Vec3, &[T::F32])?;
    if let Some(a) = prim.indices() {
        check_accessor(&a, buffers, "indices", D::Scalar, &[T::U8, T::U16, T::U32])?;
    }
    if let Some(a) = prim.get(&Semantic::TexCoords(0)) {
        check_accessor(&a, buffers, "TEXCOORD_0", D::Vec2, &[T::F32, T::U8, T::U16])?;
    }
    if skinned {
        if let Some(a) = prim.get(&Semantic::Joints(0)) {
            check_accessor(&a, buffers, "JOINTS_0", D::Vec4, &[T::U8, T::U16])?;
        }
        if let Some(a) = prim.get(&Semantic::Weights(0)) {
            check_accessor(&a, buffers, "WEIGHTS_0", D::Vec4, &[T::F32, T::U8, T::U16])?;
        }
    }
    for t in prim.morph_targets() {
        if let Some(a) = t.positions() {
            check_accessor(&a, buffers, "morph target POSITION", D::Vec3, &[T::F32])?;
        }
    }
    Ok(())
}

fn read_node(
    node: &gltf::Node,
    world: &[Option<Matrix4<f64>>],
    buffers: &[gltf::buffer::Data],
    is_face: bool,
    err: &dyn Fn(String) -> RigError,
) -> Result<NodeMesh, RigError> {
    let mesh = node.mesh().expect("filtered on meshes");
    let node_world = world[node.index()].unwrap_or_else(Matrix4::identity);
    let skin = node.skin();
    let jaw_joint = match &skin {
        None => None,
        Some(s) => {
            let names: Vec<String> = s
                .joints()
                .map(|j| j.name().unwrap_or("").to_string())
                .collect();
            let exact = names.iter().position(|n| n.eq_ignore_ascii_case("jaw"));
            let k = exact.or_else(|| names.iter().position(|n| n.to_lowercase().contains("jaw")));
            if k.is_none() && is_face {
                return Err(err(format!(
                    "the skin has no joint named 'jaw' (joints: {})",
                    names.join(", ")
                )));
            }
            k
        }
    };
    // Per-joint skinning matrices at rest: world(joint) * inverse bind matrix.
    let joint_mats: Vec<Matrix4<f64>> = match &skin {
        None => Vec::new(),
        Some(s) => {
            if let Some(a) = s.inverse_bind_matrices() {
                use gltf::accessor::{DataType as T, Dimensions as D};
                check_accessor(&a, buffers, "inverseBindMatrices", D::Mat4, &[T::F32])
                    .map_err(err)?;
            }
            let reader = s.reader(|b| Some(&buffers[b.index()]));
            let ibms: Vec<Matrix4<f64>> = match reader.read_inverse_bind_matrices() {
                Some(it) => it
                    .map(|m| Matrix4::from_fn(|r, c| m[c][r] as f64))
                    .collect(),
                None => vec![Matrix4::identity(); s.joints().len()],
            };
            if ibms.len() != s.joints().len() {
                return Err(err(format!(
                    "the skin has {} joints but {} inverse bind matrices",
                    s.joints().len(),
                    ibms.len()
                )));
            }
            s.joints()
                .zip(&ibms)
                .map(|(j, ibm)| world[j.index()].unwrap_or_else(Matrix4::identity) * ibm)
                .collect()
        }
    };

    let mut positions = Vec::new();
    let mut triangles = Vec::new();
    let mut uvs: Option<Vec<Vector2<f64>>> = Some(Vec::new());
    let mut jaw_weights = Vec::new();
    let num_targets = mesh
        .primitives()
        .next()
        .map(|p| p.morph_targets().len())
        .unwrap_or(0);
    let mut deltas: Vec<Vec<Vector3<f64>>> = vec![Vec::new(); num_targets];
    for (pi, prim) in mesh.primitives().enumerate() {
        if prim.mode() != gltf::mesh::Mode::Triangles {
            return Err(err(format!(
                "mesh primitive {pi} is {:?}; only triangle lists are supported",
                prim.mode()
            )));
        }
        if prim.morph_targets().len() != num_targets {
            return Err(err(format!(
                "mesh primitive {pi} has {} morph targets, primitive 0 has {num_targets}",
                prim.morph_targets().len()
            )));
        }
        check_primitive(&prim, buffers, skin.is_some()).map_err(err)?;
        let reader = prim.reader(|b| Some(&buffers[b.index()]));
        let p: Vec<Vector3<f64>> = reader
            .read_positions()
            .ok_or_else(|| err(format!("mesh primitive {pi} has no POSITION")))?
            .map(|v| Vector3::new(v[0] as f64, v[1] as f64, v[2] as f64))
            .collect();
        let base = positions.len() as u32;
        let count = p.len();
        let idx: Vec<u32> = match reader.read_indices() {
            Some(i) => i.into_u32().collect(),
            None => (0..count as u32).collect(),
        };
        if !idx.len().is_multiple_of(3) {
            return Err(err(format!(
                "mesh primitive {pi} has {} indices, not a multiple of 3",
                idx.len()
            )));
        }
        if let Some(&bad) = idx.iter().find(|&&i| i as usize >= count) {
            return Err(err(format!(
                "mesh primitive {pi} index {bad} is past its {count} vertices"
            )));
        }
        triangles.extend(
            idx.chunks(3)
                .map(|t| [t[0] + base, t[1] + base, t[2] + base]),
        );
        // Rest-pose matrix per vertex.
        let mats: Vec<Matrix4<f64>> = match (&skin, reader.read_joints(0), reader.read_weights(0)) {
            (Some(_), Some(j), Some(w)) => {
                let j: Vec<[u16; 4]> = j.into_u16().collect();
                let w: Vec<[f32; 4]> = w.into_f32().collect();
                if j.len() != count || w.len() != count {
                    return Err(err(format!(
                        "mesh primitive {pi}: JOINTS_0/WEIGHTS_0 have {}/{} entries for {count} vertices",
                        j.len(),
                        w.len()
                    )));
                }
                let mut mats = Vec::with_capacity(count);
                for (v, (jv, wv)) in j.iter().zip(&w).enumerate() {
                    let sum: f64 = wv.iter().map(|&x| x as f64).sum();
                    if sum.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
                        return Err(err(format!(
                            "mesh primitive {pi} vertex {v} has skin weights summing to {sum}"
                        )));
                    }
                    let mut m = Matrix4::zeros();
                    let mut jaw = 0.0;
                    for (&ji, &wi) in jv.iter().zip(wv) {
                        let ji = ji as usize;
                        let wi = wi as f64 / sum;
                        if wi == 0.0 {
                            continue;
                        }
                        let jm = joint_mats.get(ji).ok_or_else(|| {
                            err(format!(
                                "mesh primitive {pi} vertex {v} uses joint {ji} of {}",
                                joint_mats.len()
                            ))
                        })?;
                        m += jm * wi;
                        if Some(ji) == jaw_joint {
                            jaw += wi;
                        }
                    }
                    jaw_weights.push(jaw.clamp(0.0, 1.0));
                    mats.push(m);
                }
                mats
            }
            (Some(_), _, _) => {
                return Err(err(format!(
                    "mesh primitive {pi} is skinned but has no JOINTS_0/WEIGHTS_0"
                )));
            }
            (None, _, _) => {
                jaw_weights.extend(std::iter::repeat_n(0.0, count));
                vec![node_world; count]
            }
        };
        positions.extend(p.iter().zip(&mats).map(|(v, m)| {
            let h = m * Vector4::new(v.x, v.y, v.z, 1.0);
            Vector3::new(h.x, h.y, h.z) / h.w
        }));
        uvs = match (uvs, reader.read_tex_coords(0)) {
            (Some(mut u), Some(t)) => {
                u.extend(
                    t.into_f32()
                        .map(|t| Vector2::new(t[0] as f64, 1.0 - t[1] as f64)),
                );
                Some(u)
            }
            _ => None,
        };
        for (k, (dp, _, _)) in reader.read_morph_targets().enumerate() {
            let d: Vec<Vector3<f64>> = match dp {
                Some(it) => it
                    .map(|v| Vector3::new(v[0] as f64, v[1] as f64, v[2] as f64))
                    .collect(),
                None => vec![Vector3::zeros(); count],
            };
            if d.len() != count {
                return Err(err(format!(
                    "mesh primitive {pi} morph target {k} has {} positions for {count} vertices",
                    d.len()
                )));
            }
            deltas[k].extend(
                d.iter()
                    .zip(&mats)
                    .map(|(d, m)| m.fixed_view::<3, 3>(0, 0) * d),
            );
        }
    }
    let names = target_names(&mesh, num_targets).map_err(err)?;
    let pivot = match (jaw_joint, &skin) {
        (Some(k), Some(s)) => {
            let joint = s.joints().nth(k).expect("index from the joint list");
            let m = world[joint.index()].unwrap_or_else(Matrix4::identity);
            Some(Vector3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]))
        }
        _ => None,
    };
    Ok(NodeMesh {
        name: mesh
            .name()
            .or(node.name())
            .map(str::to_string)
            .unwrap_or_else(|| format!("mesh_{}", mesh.index())),
        positions,
        triangles,
        uvs,
        jaw_weights,
        targets: names.into_iter().zip(deltas).collect(),
        pivot,
    })
}

/// `mesh.extras.targetNames` (the common exporter convention), else "target_k".
fn target_names(mesh: &gltf::Mesh, n: usize) -> Result<Vec<String>, String> {
    let from_extras = mesh.extras().as_ref().and_then(|raw| {
        serde_json::from_str::<serde_json::Value>(raw.get())
            .ok()?
            .get("targetNames")?
            .as_array()
            .map(|a| {
                a.iter()
                    .map(|v| v.as_str().unwrap_or("").to_string())
                    .collect::<Vec<_>>()
            })
    });
    match from_extras {
        Some(names) if names.len() != n => Err(format!(
            "extras.targetNames has {} names for {n} morph targets",
            names.len()
        )),
        Some(names) => Ok(names),
        None => Ok((0..n).map(|k| format!("target_{k}")).collect()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use base64::Engine;

    /// A quad whose lower two vertices follow the "jaw" joint, with one morph target.
    fn tiny_gltf(target_names: &str, jaw_name: &str) -> String {
        tiny(target_names, jaw_name, false, false).0
    }

    /// The glTF JSON and its binary buffer; `external_buffer` leaves the buffer without a URI (a GLB chunk) instead of a data URI, `teeth` adds a
    /// second skinned mesh with its own morph target.
    fn tiny(
        target_names: &str,
        jaw_name: &str,
        external_buffer: bool,
        teeth: bool,
    ) -> (String, Vec<u8>) {
        let mut bin = Vec::new();
        let f32s =
            |v: &[f32], bin: &mut Vec<u8>| v.iter().for_each(|x| bin.extend(x.to_le_bytes()));
        // 0: positions (4 x vec3) = 48 bytes
        f32s(
            &[0.0, 0.0, 0.0, 0.1, 0.0, 0.0, 0.1, 0.1, 0.0, 0.0, 0.1, 0.0],
            &mut bin,
        );
        // 48: morph target deltas = 48 bytes
        f32s(
            &[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.01, 0.0, 0.0, 0.02, 0.0],
            &mut bin,
        );
        // 96: texcoords (4 x vec2) = 32 bytes
        f32s(&[0.0, 1.0, 1.0, 1.0, 1.0, 0.0, 0.0, 0.0], &mut bin);
        // 128: joints (4 x u16 x 4) = 32 bytes
        for j in [[1u16, 0, 0, 0], [1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 0, 0]] {
            j.iter().for_each(|x| bin.extend(x.to_le_bytes()));
        }
        // 160: weights (4 x vec4) = 64 bytes
        f32s(
            &[
                1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.75, 0.25, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0,
            ],
            &mut bin,
        );
        // 224: inverse bind matrices (2 x mat4) = 128 bytes; joints at (0,0,0) and (0,-0.02,-0.05).
        let ident = [
            1.0f32, 0., 0., 0., 0., 1., 0., 0., 0., 0., 1., 0., 0., 0., 0., 1.,
        ];
        let mut jaw_ibm = ident;
        jaw_ibm[13] = 0.02;
        jaw_ibm[14] = 0.05;
        f32s(&ident, &mut bin);
        f32s(&jaw_ibm, &mut bin);
        // 352: indices (6 x u16) = 12 bytes
        for i in [0u16, 1, 2, 0, 2, 3] {
            bin.extend(i.to_le_bytes());
        }
        let uri = if external_buffer {
            String::new()
        } else {
            format!(
                r#", "uri": "data:application/octet-stream;base64,{}""#,
                base64::engine::general_purpose::STANDARD.encode(&bin)
            )
        };
        let (teeth_node, teeth_mesh, scene) = if teeth {
            (
                r#", {"name": "teeth_node", "mesh": 1, "skin": 0}"#,
                r#", {"name": "lower_teeth", "extras": {"targetNames": ["teethShape"]},
                  "primitives": [{"attributes": {"POSITION": 0, "TEXCOORD_0": 2, "JOINTS_0": 3,
                  "WEIGHTS_0": 4}, "indices": 6, "targets": [{"POSITION": 1}]}]}"#,
                "[0, 1, 3]",
            )
        } else {
            ("", "", "[0, 1]")
        };
        let json = format!(
            r#"{{
  "asset": {{"version": "2.0"}},
  "scene": 0,
  "scenes": [{{"nodes": {scene}}}],
  "nodes": [
    {{"name": "root", "children": [2]}},
    {{"name": "face", "mesh": 0, "skin": 0}},
    {{"name": "{jaw_name}", "translation": [0.0, -0.02, -0.05]}}{teeth_node}
  ],
  "meshes": [{{
    "name": "tinyface",
    "extras": {{"targetNames": {target_names}}},
    "primitives": [{{
      "attributes": {{"POSITION": 0, "TEXCOORD_0": 2, "JOINTS_0": 3, "WEIGHTS_0": 4}},
      "indices": 6,
      "targets": [{{"POSITION": 1}}]
    }}]
  }}{teeth_mesh}],
  "skins": [{{"joints": [0, 2], "inverseBindMatrices": 5}}],
  "buffers": [{{"byteLength": {len}{uri}}}],
  "bufferViews": [
    {{"buffer": 0, "byteOffset": 0, "byteLength": 48}},
    {{"buffer": 0, "byteOffset": 48, "byteLength": 48}},
    {{"buffer": 0, "byteOffset": 96, "byteLength": 32}},
    {{"buffer": 0, "byteOffset": 128, "byteLength": 32}},
    {{"buffer": 0, "byteOffset": 160, "byteLength": 64}},
    {{"buffer": 0, "byteOffset": 224, "byteLength": 128}},
    {{"buffer": 0, "byteOffset": 352, "byteLength": 12}}
  ],
  "accessors": [
    {{"bufferView": 0, "componentType": 5126, "count": 4, "type": "VEC3", "min": [0,0,0], "max": [0.1,0.1,0]}},
    {{"bufferView": 1, "componentType": 5126, "count": 4, "type": "VEC3", "min": [0,0,0], "max": [0,0.02,0]}},
    {{"bufferView": 2, "componentType": 5126, "count": 4, "type": "VEC2"}},
    {{"bufferView": 3, "componentType": 5123, "count": 4, "type": "VEC4"}},
    {{"bufferView": 4, "componentType": 5126, "count": 4, "type": "VEC4"}},
    {{"bufferView": 5, "componentType": 5126, "count": 2, "type": "MAT4"}},
    {{"bufferView": 6, "componentType": 5123, "count": 6, "type": "SCALAR"}}
  ]
}}"#,
            len = bin.len()
        );
        (json, bin)
    }

    /// A binary glTF: 12-byte header, then a JSON chunk and a BIN chunk, each padded to 4 bytes.
    fn glb(json: &str, bin: &[u8]) -> Vec<u8> {
        let mut j = json.as_bytes().to_vec();
        while !j.len().is_multiple_of(4) {
            j.push(b' ');
        }
        let mut b = bin.to_vec();
        while !b.len().is_multiple_of(4) {
            b.push(0);
        }
        let total = 12 + 8 + j.len() + 8 + b.len();
        let mut out = Vec::with_capacity(total);
        out.extend(b"glTF");
        out.extend(2u32.to_le_bytes());
        out.extend((total as u32).to_le_bytes());
        out.extend((j.len() as u32).to_le_bytes());
        out.extend(b"JSON");
        out.extend(j);
        out.extend((b.len() as u32).to_le_bytes());
        out.extend(b"BIN\0");
        out.extend(b);
        out
    }

    #[test]
    fn loads_a_glb_with_a_second_mesh_following_the_jaw() {
        let (json, bin) = tiny(r#"["mouthSmile"]"#, "jaw_joint", true, true);
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("tiny.glb");
        std::fs::write(&p, glb(&json, &bin)).unwrap();
        let rig = Rig::load(p.to_str().unwrap()).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(rig.num_vertices(), 8);
        assert_eq!(rig.triangles().len(), 4);
        assert_eq!(rig.triangles()[2], [4, 5, 6]);
        assert_eq!(rig.blendshape_names(), &["mouthSmile", "teethShape"]);
        assert_eq!(rig.blendshapes()[0].indices, vec![2, 3]);
        assert_eq!(rig.blendshapes()[1].indices, vec![6, 7]);
        assert_eq!(&rig.jaw().weights[4..], &[1.0, 1.0, 0.25, 0.0]);
        let surfaces: Vec<_> = rig
            .parts()
            .iter()
            .map(|p| (p.name.as_str(), p.surface))
            .collect();
        assert_eq!(
            surfaces,
            vec![("tinyface", Surface::Skin), ("lower_teeth", Surface::Teeth)]
        );
    }

    fn write(text: &str) -> (tempfile::TempDir, std::path::PathBuf) {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("tiny.gltf");
        std::fs::write(&p, text).unwrap();
        (d, p)
    }

    #[test]
    fn loads_morph_targets_skin_and_jaw() {
        let (_d, p) = write(&tiny_gltf(r#"["mouthSmile"]"#, "Jaw"));
        let rig = Rig::load(p.to_str().unwrap()).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(rig.name(), "tinyface");
        assert_eq!(rig.num_vertices(), 4);
        assert_eq!(rig.triangles(), &[[0, 1, 2], [0, 2, 3]]);
        assert_eq!(rig.blendshape_names(), &["mouthSmile".to_string()]);
        let b = &rig.blendshapes()[0];
        assert_eq!(b.indices, vec![2, 3]);
        assert!((b.deltas[1] - Vector3::new(0.0, 0.02, 0.0)).norm() < 1e-7);
        let w = &rig.jaw().weights;
        assert_eq!(w, &vec![1.0, 1.0, 0.25, 0.0]);
        assert!((rig.jaw().pivot - Vector3::new(0.0, -0.02, -0.05)).norm() < 1e-7);
        // Rest pose = bind pose: positions unchanged; UV v flipped to OBJ's v-up.
        assert!((rig.neutral()[2] - Vector3::new(0.1, 0.1, 0.0)).norm() < 1e-7);
        assert!((rig.uvs().unwrap()[0] - Vector2::new(0.0, 0.0)).norm() < 1e-7);
    }

    #[test]
    fn bad_files_are_explained() {
        let (_d, p) = write(&tiny_gltf(r#"["a", "b"]"#, "Jaw"));
        let e = Rig::load(p.to_str().unwrap()).unwrap_err().to_string();
        assert!(
            e.contains("tiny.gltf") && e.contains("targetNames has 2 names for 1"),
            "{e}"
        );
        let (_d, p) = write(&tiny_gltf(r#"["a"]"#, "neck"));
        let e = Rig::load(p.to_str().unwrap()).unwrap_err().to_string();
        assert!(
            e.contains("no joint named 'jaw'") && e.contains("neck"),
            "{e}"
        );
        let (_d, p) = write("{ not json");
        let e = Rig::load(p.to_str().unwrap()).unwrap_err().to_string();
        assert!(e.contains("not a readable glTF"), "{e}");
    }
}
