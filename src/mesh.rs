//! Geometry handed from the rig to the renderer: a triangle mesh in metres and the derivative
//! of its vertex positions with respect to a set of named parameters.

use nalgebra::{Vector2, Vector3};

/// A triangle mesh in metres, in the reference frame (docs/conventions.md, "Frames").
/// Triangles wind counter-clockwise when seen from outside.
#[derive(Clone, Debug, Default)]
pub struct TriangleMesh {
    pub positions: Vec<Vector3<f64>>,
    pub triangles: Vec<[u32; 3]>,
    /// Per-vertex texture coordinates in [0, 1]^2, v up as in OBJ.
    pub uvs: Option<Vec<Vector2<f64>>>,
}

/// `tangents[k][i]` = d positions[i] / d parameter k.
#[derive(Clone, Debug, Default)]
pub struct VertexTangents {
    pub names: Vec<String>,
    pub tangents: Vec<Vec<Vector3<f64>>>,
}

impl VertexTangents {
    pub fn len(&self) -> usize {
        self.names.len()
    }

    pub fn is_empty(&self) -> bool {
        self.names.is_empty()
    }
}
