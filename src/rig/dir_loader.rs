//! A rig directory: a neutral OBJ, one OBJ per blendshape with the same topology (full target
//! shapes; the delta is target minus neutral), jaw weights and pivot, and optional rigid parts,
//! described by rig.toml. Format: docs/rig.md, section "Directory rigs".

use std::path::{Path, PathBuf};

use nalgebra::{Vector2, Vector3};
use serde::{Deserialize, Serialize};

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
    /// Splits the neutral's triangles into surfaces; default: one skin part named "face".
    #[serde(default, rename = "surface")]
    surfaces: Vec<SurfaceRangeToml>,
}

#[derive(Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
struct SurfaceRangeToml {
    name: String,
    surface: SurfaceToml,
    /// First and one-past-last triangle of the neutral OBJ (0-based).
    triangles: [usize; 2],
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

#[derive(Deserialize, Serialize, Clone, Copy)]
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

impl From<SurfaceToml> for Surface {
    fn from(s: SurfaceToml) -> Self {
        match s {
            SurfaceToml::Skin => Surface::Skin,
            SurfaceToml::MouthInterior => Surface::MouthInterior,
            SurfaceToml::Teeth => Surface::Teeth,
            SurfaceToml::Other => Surface::Other,
        }
    }
}

impl From<Surface> for SurfaceToml {
    fn from(s: Surface) -> Self {
        match s {
            Surface::Skin => SurfaceToml::Skin,
            Surface::MouthInterior => SurfaceToml::MouthInterior,
            Surface::Teeth => SurfaceToml::Teeth,
            Surface::Other => SurfaceToml::Other,
        }
    }
}

fn other() -> SurfaceToml {
    SurfaceToml::Other
}

/// Loads `path`: a directory holding rig.toml, or the rig.toml file itself. An error in a file
/// the rig.toml names (an OBJ, a weights file) names the rig.toml too.
pub fn load(path: &Path) -> Result<Rig, RigError> {
    let toml_path = if path.is_dir() {
        path.join("rig.toml")
    } else {
        path.to_path_buf()
    };
    load_toml(&toml_path).map_err(|e| {
        let shown = e.to_string();
        if shown.starts_with(&*toml_path.to_string_lossy()) {
            e
        } else {
            RigError::file(&toml_path, shown)
        }
    })
}

fn load_toml(toml_path: &Path) -> Result<Rig, RigError> {
    let toml_path = toml_path.to_path_buf();
    let dir = toml_path.parent().unwrap_or(Path::new(".")).to_path_buf();
    let text = crate::calib::read_text(&toml_path).map_err(|error| RigError::Io {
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
    let mut parts = if spec.surfaces.is_empty() {
        vec![Part {
            name: "face".into(),
            surface: Surface::Skin,
            triangles: 0..triangles.len(),
        }]
    } else {
        let mut next = 0;
        let mut parts = Vec::new();
        for r in &spec.surfaces {
            let [a, b] = r.triangles;
            if a != next || b < a || b > triangles.len() {
                return Err(RigError::file(
                    &toml_path,
                    format!(
                        "[[surface]] '{}' covers triangles {a}..{b}; surfaces must follow each \
                         other from 0 and end at the neutral's {} triangles",
                        r.name,
                        triangles.len()
                    ),
                ));
            }
            next = b;
            parts.push(Part {
                name: r.name.clone(),
                surface: r.surface.into(),
                triangles: a..b,
            });
        }
        if next != triangles.len() {
            return Err(RigError::file(
                &toml_path,
                format!(
                    "[[surface]] entries cover {next} of the neutral's {} triangles",
                    triangles.len()
                ),
            ));
        }
        parts
    };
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
            surface: part.surface.into(),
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

fn write_obj(
    path: &Path,
    positions: &[Vector3<f64>],
    triangles: &[[u32; 3]],
    uvs: Option<&[Vector2<f64>]>,
) -> Result<(), RigError> {
    use std::fmt::Write as _;
    let mut s = String::with_capacity(64 * (positions.len() + triangles.len()));
    s.push_str("# written by facesolve (metres, rig frame: docs/conventions.md, section Rig)\n");
    // `{}` prints the shortest text that reads back to the same f64.
    for p in positions {
        let _ = writeln!(s, "v {} {} {}", p.x, p.y, p.z);
    }
    if let Some(uvs) = uvs {
        for t in uvs {
            let _ = writeln!(s, "vt {} {}", t.x, t.y);
        }
    }
    for t in triangles {
        let [a, b, c] = t.map(|v| v + 1);
        if uvs.is_some() {
            let _ = writeln!(s, "f {a}/{a} {b}/{b} {c}/{c}");
        } else {
            let _ = writeln!(s, "f {a} {b} {c}");
        }
    }
    std::fs::write(path, s).map_err(|error| RigError::Io {
        path: path.to_path_buf(),
        error,
    })
}

/// Writes `rig` as a directory rig (rig.toml, neutral.obj, one OBJ per blendshape,
/// jaw_weights.txt) that [`load`] reads back. Every vertex, extra parts included, goes into the
/// neutral; the parts become `[[surface]]` ranges.
pub fn save(rig: &Rig, dir: &Path) -> Result<(), RigError> {
    std::fs::create_dir_all(dir).map_err(|error| RigError::Io {
        path: dir.to_path_buf(),
        error,
    })?;
    write_obj(
        &dir.join("neutral.obj"),
        rig.neutral(),
        rig.triangles(),
        rig.uvs(),
    )?;
    let mut toml = format!(
        "# A facesolve directory rig (docs/rig.md, section \"Directory rigs\").\nname = {:?}\nscale = 1.0\nneutral = \"neutral.obj\"\n\n[jaw]\npivot = [{}, {}, {}]\nweights = \"jaw_weights.txt\"\n",
        rig.name(),
        rig.jaw().pivot.x,
        rig.jaw().pivot.y,
        rig.jaw().pivot.z
    );
    let weights: String = rig.jaw().weights.iter().map(|w| format!("{w}\n")).collect();
    let wpath = dir.join("jaw_weights.txt");
    std::fs::write(&wpath, weights).map_err(|error| RigError::Io { path: wpath, error })?;
    for (k, b) in rig.blendshapes().iter().enumerate() {
        let mut target = rig.neutral().to_vec();
        for (&i, d) in b.indices.iter().zip(&b.deltas) {
            target[i as usize] += d;
        }
        let safe: String = b
            .name
            .chars()
            .map(|c| {
                if c.is_ascii_alphanumeric() || c == '_' || c == '-' {
                    c
                } else {
                    '_'
                }
            })
            .collect();
        let file = format!("shape_{k:02}_{safe}.obj");
        write_obj(&dir.join(&file), &target, rig.triangles(), None)?;
        toml.push_str(&format!(
            "\n[[blendshape]]\nname = {:?}\nobj = {:?}\n",
            b.name, file
        ));
    }
    for p in rig.parts() {
        let r = SurfaceRangeToml {
            name: p.name.clone(),
            surface: p.surface.into(),
            triangles: [p.triangles.start, p.triangles.end],
        };
        let mut t = toml::Table::new();
        t.insert(
            "surface".into(),
            toml::Value::Array(vec![toml::Value::try_from(r).expect("plain data")]),
        );
        toml.push('\n');
        toml.push_str(&toml::to_string(&t).expect("plain data"));
    }
    let tpath = dir.join("rig.toml");
    std::fs::write(&tpath, toml).map_err(|error| RigError::Io { path: tpath, error })
}

fn read_weights(path: &Path) -> Result<Vec<f64>, RigError> {
    let text = crate::calib::read_text(path).map_err(|error| RigError::Io {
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

    #[test]
    fn the_demo_rig_round_trips_through_a_directory() {
        let rig = Rig::demo(&Default::default()).unwrap_or_else(|e| panic!("{e}"));
        let d = tempfile::tempdir().unwrap();
        save(&rig, d.path()).unwrap();
        let back = load(d.path()).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(back.name(), rig.name());
        assert_eq!(back.neutral(), rig.neutral());
        assert_eq!(back.triangles(), rig.triangles());
        assert_eq!(back.uvs(), rig.uvs());
        assert_eq!(back.jaw(), rig.jaw());
        assert_eq!(back.parts(), rig.parts());
        assert_eq!(back.blendshape_names(), rig.blendshape_names());
        let mut p = rig
            .apply_settings(&rig.neutral_params(), &[("jaw_open", 0.4)])
            .unwrap();
        for (k, w) in p.weights.0.iter_mut().enumerate() {
            *w = 0.1 + 0.05 * k as f64;
        }
        let (a, b) = (rig.evaluate(&p).unwrap(), back.evaluate(&p).unwrap());
        for (x, y) in a.positions.iter().zip(&b.positions) {
            assert!((x - y).norm() < 1e-15);
        }
    }

    #[test]
    fn surfaces_must_tile_the_neutral() {
        let e = error_for(
            "neutral = \"neutral.obj\"\n[[surface]]\nname = \"a\"\nsurface = \"skin\"\ntriangles = [0, 1]\n",
            &[],
        );
        assert!(e.contains("cover 1 of the neutral's 2 triangles"), "{e}");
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
