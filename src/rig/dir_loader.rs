//! A rig directory: a neutral OBJ, one OBJ per blendshape with the same topology (full target
//! shapes; the delta is target minus neutral), jaw weights and pivot, and optional rigid parts,
//! described by rig.toml. Format: docs/rig.md, section "Directory rigs".

use std::path::{Path, PathBuf};

use nalgebra::{Vector2, Vector3};
use serde::Deserialize;

use super::{Blendshape, Jaw, Part, Rig, RigData, RigError, Surface, obj};

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RigToml {
    name: Option<String>,
    /// Metres per file unit (0.01 for centimetres).
    #[serde(default = "one")]
    scale: f64,
    neutral: PathBuf,
    jaw: Option<JawToml>,
    #[serde(default, rename = "blendshape")]
    blendshapes: Vec<ShapeToml>,
    #[serde(default, rename = "part")]
    parts: Vec<PartToml>,
}

fn one() -> f64 {
    1.0
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct JawToml {
    /// In file units.
    pivot: [f64; 3],
    weights: WeightsToml,
}

#[derive(Deserialize)]
#[serde(untagged)]
enum WeightsToml {
    Inline(Vec<f64>),
    /// A text file of one weight per neutral vertex, whitespace separated.
    File(PathBuf),
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ShapeToml {
    name: String,
    obj: PathBuf,
}

#[derive(Deserialize, Clone, Copy, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
enum Follows {
    Head,
    Jaw,
}

#[derive(Deserialize, Clone, Copy)]
#[serde(rename_all = "snake_case")]
enum SurfaceToml {
    Skin,
    MouthInterior,
    Teeth,
    Other,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct PartToml {
    name: String,
    obj: PathBuf,
    follows: Follows,
    #[serde(default = "other")]
    surface: SurfaceToml,
}

fn other() -> SurfaceToml {
    SurfaceToml::Other
}

/// Loads `path`: a directory holding rig.toml, or the rig.toml file itself.
pub fn load(path: &Path) -> Result<Rig, RigError> {
    let toml_path = if path.is_dir() {
        path.join("rig.toml")
    } else {
        path.to_path_buf()
    };
    let dir = toml_path.parent().unwrap_or(Path::new(".")).to_path_buf();
    let text = std::fs::read_to_string(&toml_path).map_err(|error| RigError::Io {
        path: toml_path.clone(),
        error,
    })?;
    let spec: RigToml =
        toml::from_str(&text).map_err(|e| RigError::file(&toml_path, e.to_string()))?;
    if !(spec.scale.is_finite() && spec.scale > 0.0) {
        return Err(RigError::file(
            &toml_path,
            format!(
                "scale must be a positive number of metres per unit, got {}",
                spec.scale
            ),
        ));
    }
    let scale = spec.scale;
    let neutral_path = dir.join(&spec.neutral);
    let neutral = obj::read(&neutral_path)?;
    let n = neutral.positions.len();
    let positions: Vec<Vector3<f64>> = neutral.positions.iter().map(|p| p * scale).collect();

    // Parts are rigid: blendshapes (sparse over the neutral's vertices) never move them.
    let mut blendshapes = Vec::with_capacity(spec.blendshapes.len());
    for s in &spec.blendshapes {
        let p = dir.join(&s.obj);
        let target = obj::read(&p)?;
        if target.positions.len() != n {
            return Err(RigError::file(
                &p,
                format!(
                    "blendshape '{}' has {} vertices but the neutral {} has {n}",
                    s.name,
                    target.positions.len(),
                    neutral_path.display()
                ),
            ));
        }
        if target.triangles.len() != neutral.triangles.len() {
            return Err(RigError::file(
                &p,
                format!(
                    "blendshape '{}' has {} triangles but the neutral has {}",
                    s.name,
                    target.triangles.len(),
                    neutral.triangles.len()
                ),
            ));
        }
        if let Some(t) =
            (0..target.triangles.len()).find(|&t| target.triangles[t] != neutral.triangles[t])
        {
            return Err(RigError::file(
                &p,
                format!(
                    "blendshape '{}': triangle {t} is {:?} but {:?} in the neutral (1-based \
                     vertices differ: the topology must be the same)",
                    s.name,
                    target.triangles[t].map(|v| v + 1),
                    neutral.triangles[t].map(|v| v + 1)
                ),
            ));
        }
        let deltas: Vec<Vector3<f64>> = target
            .positions
            .iter()
            .zip(&neutral.positions)
            .map(|(t, b)| (t - b) * scale)
            .collect();
        blendshapes.push(Blendshape::from_dense(&s.name, &deltas, 0.0));
    }

    let (pivot, mut weights) = match &spec.jaw {
        None => (Vector3::zeros(), vec![0.0; n]),
        Some(j) => {
            let w = match &j.weights {
                WeightsToml::Inline(w) => w.clone(),
                WeightsToml::File(f) => read_weights(&dir.join(f))?,
            };
            if w.len() != n {
                return Err(RigError::file(
                    &toml_path,
                    format!(
                        "[jaw] has {} weights but the neutral has {n} vertices",
                        w.len()
                    ),
                ));
            }
            if let Some(i) = w.iter().position(|x| !(0.0..=1.0).contains(x)) {
                return Err(RigError::file(
                    &toml_path,
                    format!("[jaw] weight of vertex {i} is {}, outside [0, 1]", w[i]),
                ));
            }
            (Vector3::from(j.pivot) * scale, w)
        }
    };

    let mut all_positions = positions;
    let mut triangles = neutral.triangles.clone();
    let mut uvs: Option<Vec<Vector2<f64>>> = neutral.uvs.clone();
    let mut parts = vec![Part {
        name: "face".into(),
        surface: Surface::Skin,
        triangles: 0..triangles.len(),
    }];
    for part in &spec.parts {
        let p = dir.join(&part.obj);
        let m = obj::read(&p)?;
        let base = all_positions.len() as u32;
        let start = triangles.len();
        all_positions.extend(m.positions.iter().map(|q| q * scale));
        weights.extend(std::iter::repeat_n(
            if part.follows == Follows::Jaw {
                1.0
            } else {
                0.0
            },
            m.positions.len(),
        ));
        triangles.extend(m.triangles.iter().map(|t| t.map(|v| v + base)));
        uvs = match (uvs, m.uvs) {
            (Some(mut a), Some(b)) => {
                a.extend(b);
                Some(a)
            }
            (Some(_), None) => {
                tracing::warn!("{}: no UVs; the rig is loaded without UVs", p.display());
                None
            }
            _ => None,
        };
        parts.push(Part {
            name: part.name.clone(),
            surface: match part.surface {
                SurfaceToml::Skin => Surface::Skin,
                SurfaceToml::MouthInterior => Surface::MouthInterior,
                SurfaceToml::Teeth => Surface::Teeth,
                SurfaceToml::Other => Surface::Other,
            },
            triangles: start..triangles.len(),
        });
    }
    let name = spec.name.clone().unwrap_or_else(|| {
        dir.file_name()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "rig".into())
    });
    Rig::new(RigData {
        name,
        neutral: all_positions,
        triangles,
        uvs,
        albedo: None,
        blendshapes,
        jaw: Some(Jaw { pivot, weights }),
        parts,
        jaw_presets: Vec::new(),
    })
    .map_err(|e| RigError::file(&toml_path, e.to_string()))
}

fn read_weights(path: &Path) -> Result<Vec<f64>, RigError> {
    let text = std::fs::read_to_string(path).map_err(|error| RigError::Io {
        path: path.to_path_buf(),
        error,
    })?;
    text.split_whitespace()
        .enumerate()
        .map(|(i, s)| {
            s.parse::<f64>().map_err(|_| {
                RigError::file(path, format!("weight {} is '{s}', not a number", i + 1))
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rig::RigParams;

    const NEUTRAL: &str = "v 0 0 0\nv 2 0 0\nv 2 2 0\nv 0 2 0\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\n\
                           f 1/1 2/2 3/3\nf 1/1 3/3 4/4\n";
    const SMILE: &str = "v 0 0 0\nv 2 0 0\nv 2 3 0\nv 0 2 1\nf 1 2 3\nf 1 3 4\n";

    fn write(dir: &Path, name: &str, text: &str) {
        std::fs::write(dir.join(name), text).unwrap();
    }

    #[test]
    fn loads_a_centimetre_rig_with_jaw_and_parts() {
        let d = tempfile::tempdir().unwrap();
        write(d.path(), "neutral.obj", NEUTRAL);
        write(d.path(), "smile.obj", SMILE);
        write(d.path(), "jaw.txt", "1 1 0 0.5\n");
        write(
            d.path(),
            "teeth.obj",
            "v 0 0 -1\nv 1 0 -1\nv 0 1 -1\nvt 0 0\nvt 1 0\nvt 0 1\nf 1/1 2/2 3/3\n",
        );
        write(
            d.path(),
            "rig.toml",
            r#"
name = "tiny"
scale = 0.01
neutral = "neutral.obj"
[jaw]
pivot = [0.0, 5.0, -10.0]
weights = "jaw.txt"
[[blendshape]]
name = "smile"
obj = "smile.obj"
[[part]]
name = "lower_teeth"
obj = "teeth.obj"
follows = "jaw"
surface = "teeth"
"#,
        );
        let rig = Rig::load(d.path().to_str().unwrap()).unwrap();
        assert_eq!(rig.name(), "tiny");
        assert_eq!(rig.num_vertices(), 7);
        assert_eq!(rig.triangles().len(), 3);
        assert_eq!(rig.neutral()[2], Vector3::new(0.02, 0.02, 0.0));
        assert_eq!(rig.jaw().pivot, Vector3::new(0.0, 0.05, -0.1));
        assert_eq!(rig.jaw().weights, vec![1.0, 1.0, 0.0, 0.5, 1.0, 1.0, 1.0]);
        let b = &rig.blendshapes()[0];
        assert_eq!(b.indices, vec![2, 3]);
        assert!((b.deltas[0] - Vector3::new(0.0, 0.01, 0.0)).norm() < 1e-15);
        assert_eq!(rig.parts()[1].surface, Surface::Teeth);
        assert_eq!(rig.uvs().unwrap().len(), 7);
        let mut p = RigParams::neutral(1);
        p.jaw.translation.y = -0.01;
        let x = rig.evaluate(&p).unwrap().positions;
        assert!((x[4].y - (-0.01)).abs() < 1e-15, "teeth follow the jaw");
        // The toml file itself also loads.
        assert!(Rig::load(d.path().join("rig.toml").to_str().unwrap()).is_ok());
    }

    fn error_for(toml: &str, files: &[(&str, &str)]) -> String {
        let d = tempfile::tempdir().unwrap();
        write(d.path(), "neutral.obj", NEUTRAL);
        for (n, t) in files {
            write(d.path(), n, t);
        }
        write(d.path(), "rig.toml", toml);
        match Rig::load(d.path().to_str().unwrap()) {
            Ok(_) => panic!("loaded a bad rig: {toml}"),
            Err(e) => e.to_string(),
        }
    }

    #[test]
    fn validation_errors_are_clear() {
        let e = error_for(
            "neutral = \"neutral.obj\"\n[[blendshape]]\nname = \"a\"\nobj = \"a.obj\"\n",
            &[("a.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")],
        );
        assert!(
            e.contains("a.obj") && e.contains("3 vertices but the neutral"),
            "{e}"
        );
        let e = error_for(
            "neutral = \"neutral.obj\"\n[[blendshape]]\nname = \"a\"\nobj = \"a.obj\"\n",
            &[(
                "a.obj",
                "v 0 0 0\nv 2 0 0\nv 2 2 0\nv 0 2 0\nf 1 2 4\nf 1 3 4\n",
            )],
        );
        assert!(e.contains("triangle 0") && e.contains("topology"), "{e}");
        let e = error_for(
            "neutral = \"neutral.obj\"\n[jaw]\npivot = [0, 0, 0]\nweights = [1, 0]\n",
            &[],
        );
        assert!(
            e.contains("2 weights but the neutral has 4 vertices"),
            "{e}"
        );
        let e = error_for(
            "neutral = \"neutral.obj\"\n[jaw]\npivot = [0, 0, 0]\nweights = [1, 0, 2, 0]\n",
            &[],
        );
        assert!(e.contains("vertex 2 is 2, outside [0, 1]"), "{e}");
        let e = error_for("neutral = \"neutral.obj\"\nscale = -1\n", &[]);
        assert!(e.contains("scale must be a positive"), "{e}");
        let e = error_for("neutral = \"missing.obj\"\n", &[]);
        assert!(
            e.contains("missing.obj") && e.contains("cannot read"),
            "{e}"
        );
        let e = error_for("neutral = \"neutral.obj\"\nunits = \"cm\"\n", &[]);
        assert!(e.contains("rig.toml") && e.contains("units"), "{e}");
        let e = error_for(
            "neutral = \"neutral.obj\"\n[[blendshape]]\nname = \"a\"\nobj = \"n.obj\"\n[[blendshape]]\nname = \"a\"\nobj = \"n.obj\"\n",
            &[("n.obj", NEUTRAL)],
        );
        assert!(e.contains("'a' appears twice"), "{e}");
    }
}
