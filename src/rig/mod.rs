//! The face rig (paper Eq. 1): blendshapes, a linear-blend-skinned 6-DOF jaw and a rigid head pose,
//! evaluated to a [`TriangleMesh`](crate::mesh::TriangleMesh) in metres with analytic derivatives.
//! Conventions (frames, Euler order, parameter layout): docs/conventions.md, section "Rig".
//! The demo rig's shapes: docs/rig.md.

pub mod assets;
pub mod blendshapes;
pub mod demo;
pub mod dir_loader;
mod evaluate;
pub mod gltf_loader;
pub mod intersect;
mod mouth;
pub mod obj;
pub mod params;
pub mod pictures;
pub mod regions;
pub mod rotation;
pub mod subdivide;

use std::ops::Range;
use std::path::{Path, PathBuf};

use nalgebra::{Vector2, Vector3};

pub use demo::DemoOptions;
pub use params::{JawPose, ParamId, ParamSelection, Pose, RigParams, Weights};
pub use rotation::EulerXyz;

#[derive(Debug, thiserror::Error)]
pub enum RigError {
    #[error("{path}: {message}")]
    File { path: PathBuf, message: String },
    #[error("{path}: cannot read: {error}")]
    Io {
        path: PathBuf,
        error: std::io::Error,
    },
    #[error("invalid rig '{rig}': {message}")]
    Invalid { rig: String, message: String },
    #[error("unknown rig parameter '{name}'; known: {known}")]
    UnknownParameter { name: String, known: String },
    #[error("expected {expected} rig parameters, found {found}")]
    ParameterCount { expected: usize, found: usize },
    #[error("rig has {expected} blendshapes but {found} weights were given")]
    WeightCount { expected: usize, found: usize },
    #[error(transparent)]
    Asset(#[from] assets::AssetError),
}

impl RigError {
    pub(crate) fn file(path: &Path, message: impl Into<String>) -> Self {
        RigError::File {
            path: path.to_path_buf(),
            message: message.into(),
        }
    }
}

/// A blendshape stored sparsely: `deltas[j]` is the offset of vertex `indices[j]` at weight 1.
#[derive(Clone, Debug, PartialEq)]
pub struct Blendshape {
    pub name: String,
    pub indices: Vec<u32>,
    pub deltas: Vec<Vector3<f64>>,
}

impl Blendshape {
    /// Keeps only the vertices that move by more than `epsilon` metres.
    pub fn from_dense(name: &str, deltas: &[Vector3<f64>], epsilon: f64) -> Self {
        let (indices, deltas) = deltas
            .iter()
            .enumerate()
            .filter(|(_, d)| d.norm() > epsilon)
            .map(|(i, d)| (i as u32, *d))
            .unzip();
        Self {
            name: name.to_string(),
            indices,
            deltas,
        }
    }

    pub fn max_displacement(&self) -> f64 {
        self.deltas.iter().map(|d| d.norm()).fold(0.0, f64::max)
    }
}

/// The jaw joint: pivot in the rig frame (metres) and one skinning weight in [0, 1] per vertex.
#[derive(Clone, Debug, PartialEq)]
pub struct Jaw {
    pub pivot: Vector3<f64>,
    pub weights: Vec<f64>,
}

/// What a group of triangles is, so a renderer can shade it (e.g. a photo texture on skin only).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Surface {
    Skin,
    MouthInterior,
    Teeth,
    Other,
}

/// A contiguous run of the rig's triangles.
#[derive(Clone, Debug, PartialEq)]
pub struct Part {
    pub name: String,
    pub surface: Surface,
    pub triangles: Range<usize>,
}

/// A named jaw motion at value 1 (e.g. "jaw_open"), scaled by the value a user gives it.
#[derive(Clone, Debug, PartialEq)]
pub struct JawPreset {
    pub name: String,
    pub jaw: JawPose,
}

/// The default jaw presets, in the rig frame of docs/conventions.md, section "Rig".
pub fn default_jaw_presets() -> Vec<JawPreset> {
    let rot = |x, y| JawPose {
        rotation: EulerXyz::new(x, y, 0.0),
        translation: Vector3::zeros(),
    };
    vec![
        JawPreset {
            name: "jaw_open".into(),
            jaw: rot(0.35, 0.0),
        },
        JawPreset {
            name: "jaw_left".into(),
            jaw: JawPose {
                rotation: EulerXyz::new(0.0, 0.07, 0.0),
                translation: Vector3::new(0.002, 0.0, 0.0),
            },
        },
        JawPreset {
            name: "jaw_right".into(),
            jaw: JawPose {
                rotation: EulerXyz::new(0.0, -0.07, 0.0),
                translation: Vector3::new(-0.002, 0.0, 0.0),
            },
        },
        JawPreset {
            name: "jaw_forward".into(),
            jaw: JawPose {
                rotation: EulerXyz::ZERO,
                translation: Vector3::new(0.0, 0.0, 0.006),
            },
        },
    ]
}

/// Everything a rig holds; [`Rig::new`] validates it.
#[derive(Clone, Debug, Default)]
pub struct RigData {
    pub name: String,
    /// Neutral positions in metres, rig frame, including extra parts (mouth interior, teeth).
    pub neutral: Vec<Vector3<f64>>,
    pub triangles: Vec<[u32; 3]>,
    pub uvs: Option<Vec<Vector2<f64>>>,
    /// Linear RGB albedo in [0, 1] per vertex.
    pub albedo: Option<Vec<Vector3<f32>>>,
    pub blendshapes: Vec<Blendshape>,
    /// Pivot and weights; `None` means a rig without a jaw (all weights 0, pivot at the origin).
    pub jaw: Option<Jaw>,
    /// Triangle groups; empty means one skin part covering every triangle.
    pub parts: Vec<Part>,
    /// Empty means [`default_jaw_presets`].
    pub jaw_presets: Vec<JawPreset>,
}

/// A validated face rig. See docs/conventions.md, section "Rig".
#[derive(Clone, Debug)]
pub struct Rig {
    name: String,
    neutral: Vec<Vector3<f64>>,
    triangles: Vec<[u32; 3]>,
    uvs: Option<Vec<Vector2<f64>>>,
    albedo: Option<Vec<Vector3<f32>>>,
    blendshapes: Vec<Blendshape>,
    blendshape_names: Vec<String>,
    jaw: Jaw,
    parts: Vec<Part>,
    jaw_presets: Vec<JawPreset>,
}

impl Rig {
    pub fn new(data: RigData) -> Result<Self, RigError> {
        let n = data.neutral.len();
        let bad = |message: String| RigError::Invalid {
            rig: data.name.clone(),
            message,
        };
        if n == 0 {
            return Err(bad("no vertices".into()));
        }
        if data.triangles.is_empty() {
            return Err(bad("no triangles".into()));
        }
        if let Some(i) = data
            .neutral
            .iter()
            .position(|p| !p.iter().all(|c| c.is_finite()))
        {
            return Err(bad(format!("vertex {i} is not finite")));
        }
        for (t, tri) in data.triangles.iter().enumerate() {
            if let Some(&v) = tri.iter().find(|&&v| v as usize >= n) {
                return Err(bad(format!(
                    "triangle {t} uses vertex {v} but there are only {n} vertices"
                )));
            }
            if tri[0] == tri[1] || tri[1] == tri[2] || tri[0] == tri[2] {
                return Err(bad(format!("triangle {t} repeats a vertex: {tri:?}")));
            }
        }
        if let Some(uvs) = &data.uvs
            && uvs.len() != n
        {
            return Err(bad(format!("{} UVs for {n} vertices", uvs.len())));
        }
        if let Some(albedo) = &data.albedo
            && albedo.len() != n
        {
            return Err(bad(format!(
                "{} albedo colours for {n} vertices",
                albedo.len()
            )));
        }
        let jaw = data.jaw.clone().unwrap_or(Jaw {
            pivot: Vector3::zeros(),
            weights: vec![0.0; n],
        });
        if jaw.weights.len() != n {
            return Err(bad(format!(
                "{} jaw weights for {n} vertices",
                jaw.weights.len()
            )));
        }
        if let Some(i) = jaw.weights.iter().position(|w| !(0.0..=1.0).contains(w)) {
            return Err(bad(format!(
                "jaw weight of vertex {i} is {}, outside [0, 1]",
                jaw.weights[i]
            )));
        }
        if !jaw.pivot.iter().all(|c| c.is_finite()) {
            return Err(bad("jaw pivot is not finite".into()));
        }
        let mut names = Vec::with_capacity(data.blendshapes.len());
        for b in &data.blendshapes {
            if b.name.is_empty() {
                return Err(bad("a blendshape has an empty name".into()));
            }
            if names.contains(&b.name) {
                return Err(bad(format!("blendshape '{}' appears twice", b.name)));
            }
            if ParamId::parse(&b.name, &[]).is_ok() {
                return Err(bad(format!(
                    "blendshape '{}' has the name of a pose or jaw parameter",
                    b.name
                )));
            }
            if b.indices.len() != b.deltas.len() {
                return Err(bad(format!(
                    "blendshape '{}': {} indices for {} deltas",
                    b.name,
                    b.indices.len(),
                    b.deltas.len()
                )));
            }
            let mut seen = vec![false; n];
            for &i in &b.indices {
                let i = i as usize;
                if i >= n {
                    return Err(bad(format!(
                        "blendshape '{}' moves vertex {i} but there are only {n} vertices",
                        b.name
                    )));
                }
                if std::mem::replace(&mut seen[i], true) {
                    return Err(bad(format!(
                        "blendshape '{}' lists vertex {i} twice",
                        b.name
                    )));
                }
            }
            if b.deltas.iter().any(|d| !d.iter().all(|c| c.is_finite())) {
                return Err(bad(format!(
                    "blendshape '{}' has a non-finite delta",
                    b.name
                )));
            }
            names.push(b.name.clone());
        }
        let parts = if data.parts.is_empty() {
            vec![Part {
                name: "face".into(),
                surface: Surface::Skin,
                triangles: 0..data.triangles.len(),
            }]
        } else {
            let mut next = 0;
            for p in &data.parts {
                if p.triangles.start != next {
                    return Err(bad(format!(
                        "part '{}' starts at triangle {} but the previous part ends at {next}",
                        p.name, p.triangles.start
                    )));
                }
                next = p.triangles.end;
            }
            if next != data.triangles.len() {
                return Err(bad(format!(
                    "parts cover {next} of {} triangles",
                    data.triangles.len()
                )));
            }
            data.parts
        };
        let mut presets = if data.jaw_presets.is_empty() {
            default_jaw_presets()
        } else {
            data.jaw_presets
        };
        presets.retain(|p| !names.contains(&p.name));
        Ok(Self {
            name: data.name,
            neutral: data.neutral,
            triangles: data.triangles,
            uvs: data.uvs,
            albedo: data.albedo,
            blendshapes: data.blendshapes,
            blendshape_names: names,
            jaw,
            parts,
            jaw_presets: presets,
        })
    }

    /// The same rig with other texture coordinates (one per vertex, [0, 1]^2, v up), e.g. a
    /// solve's texture layout that gives the mouth interior and the teeth their own texels.
    pub fn with_uvs(mut self, uvs: Vec<Vector2<f64>>) -> Result<Self, RigError> {
        if uvs.len() != self.neutral.len() || uvs.iter().any(|u| !u.iter().all(|v| v.is_finite())) {
            return Err(RigError::Invalid {
                rig: self.name.clone(),
                message: format!(
                    "{} texture coordinates for {} vertices (or not finite)",
                    uvs.len(),
                    self.neutral.len()
                ),
            });
        }
        self.uvs = Some(uvs);
        Ok(self)
    }

    /// Loads `demo`, a rig directory (with rig.toml), a rig.toml, or a .glb/.gltf file.
    pub fn load(spec: &str) -> Result<Self, RigError> {
        if spec == "demo" {
            return Self::demo(&DemoOptions::default());
        }
        let path = Path::new(spec);
        if !path.exists() {
            return Err(RigError::file(
                path,
                "not found; a rig is 'demo', a directory holding rig.toml, a rig.toml file, or a \
                 .glb/.gltf file",
            ));
        }
        match path.extension().and_then(|e| e.to_str()) {
            Some(e) if e.eq_ignore_ascii_case("glb") || e.eq_ignore_ascii_case("gltf") => {
                gltf_loader::load(path)
            }
            _ => dir_loader::load(path),
        }
    }

    /// The built-in demo rig on the MediaPipe canonical face mesh (docs/rig.md).
    pub fn demo(options: &DemoOptions) -> Result<Self, RigError> {
        demo::build(options)
    }

    pub fn name(&self) -> &str {
        &self.name
    }
    pub fn num_vertices(&self) -> usize {
        self.neutral.len()
    }
    pub fn neutral(&self) -> &[Vector3<f64>] {
        &self.neutral
    }
    pub fn triangles(&self) -> &[[u32; 3]] {
        &self.triangles
    }
    pub fn uvs(&self) -> Option<&[Vector2<f64>]> {
        self.uvs.as_deref()
    }
    /// Linear RGB albedo in [0, 1] per vertex, when the rig has one (the demo rig does).
    pub fn vertex_albedo(&self) -> Option<&[Vector3<f32>]> {
        self.albedo.as_deref()
    }
    pub fn blendshapes(&self) -> &[Blendshape] {
        &self.blendshapes
    }
    pub fn blendshape_names(&self) -> &[String] {
        &self.blendshape_names
    }
    pub fn blendshape_index(&self, name: &str) -> Option<usize> {
        self.blendshape_names.iter().position(|n| n == name)
    }
    pub fn jaw(&self) -> &Jaw {
        &self.jaw
    }
    pub fn parts(&self) -> &[Part] {
        &self.parts
    }
    pub fn jaw_presets(&self) -> &[JawPreset] {
        &self.jaw_presets
    }
    /// Number of entries in the flat parameter vector.
    pub fn num_params(&self) -> usize {
        params::NUM_POSE_JAW + self.blendshapes.len()
    }
    /// Names of the flat parameter vector's entries, in order.
    pub fn param_names(&self) -> Vec<String> {
        (0..self.num_params())
            .map(|i| ParamId::from_index(i).name(&self.blendshape_names))
            .collect()
    }
    pub fn neutral_params(&self) -> RigParams {
        RigParams::neutral(self.blendshapes.len())
    }
    pub fn param(&self, name: &str) -> Result<ParamId, RigError> {
        ParamId::parse(name, &self.blendshape_names)
    }
    pub fn selection<S: AsRef<str>>(&self, names: &[S]) -> Result<ParamSelection, RigError> {
        ParamSelection::from_names(names, &self.blendshape_names)
    }

    /// Applies `name=value` settings on top of `base`: a parameter name ("rot_x", "jaw_tz",
    /// "smile_L") sets it; a jaw preset name ("jaw_open") adds `value` times the preset's motion.
    pub fn apply_settings<S: AsRef<str>>(
        &self,
        base: &RigParams,
        settings: &[(S, f64)],
    ) -> Result<RigParams, RigError> {
        let mut p = base.clone();
        p.weights.0.resize(self.blendshapes.len(), 0.0);
        for (name, value) in settings {
            let name = name.as_ref();
            if let Some(preset) = self.jaw_presets.iter().find(|j| j.name == name) {
                let mut r = p.jaw.rotation.as_array();
                for (a, d) in r.iter_mut().zip(preset.jaw.rotation.as_array()) {
                    *a += value * d;
                }
                p.jaw.rotation = EulerXyz::from_array(r);
                p.jaw.translation += preset.jaw.translation * *value;
                continue;
            }
            match self.param(name) {
                Ok(id) => p.set(id, *value),
                Err(RigError::UnknownParameter { name, known }) => {
                    let presets: Vec<_> =
                        self.jaw_presets.iter().map(|j| j.name.as_str()).collect();
                    return Err(RigError::UnknownParameter {
                        name,
                        known: format!("{known}, {}", presets.join(", ")),
                    });
                }
                Err(e) => return Err(e),
            }
        }
        Ok(p)
    }

    /// Axis-aligned bounds of the neutral mesh in the rig frame: (min, max).
    pub fn bounds(&self) -> (Vector3<f64>, Vector3<f64>) {
        let mut lo = Vector3::repeat(f64::INFINITY);
        let mut hi = Vector3::repeat(f64::NEG_INFINITY);
        for p in &self.neutral {
            lo = lo.inf(p);
            hi = hi.sup(p);
        }
        (lo, hi)
    }
}

#[cfg(test)]
pub(crate) mod test_rigs;
