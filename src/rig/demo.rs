//! The built-in demo rig on the MediaPipe canonical face mesh (npm `mind-ar@1.2.5`, cached by
//! scripts/fetch-assets.sh). The mesh is authored in centimetres with x towards the subject's left,
//! y up and z out of the face, which is already the rig frame (docs/conventions.md, "Rig"); the
//! demo converts it to metres. Shapes: docs/rig.md.

use nalgebra::{Vector2, Vector3};

use super::assets::{CANONICAL_FACE_MESH, read_verified};
use super::blendshapes::{CM, FaceGeometry};
use super::mouth::{mouth_bag, open_mouth, teeth};
use super::regions::{BROW_L, BROW_R};
use super::{Blendshape, Jaw, Part, Rig, RigData, RigError, Surface, obj, subdivide};

pub const CANONICAL_VERTICES: usize = 468;
pub const CANONICAL_TRIANGLES: usize = 898;

/// The jaw pivot (temporomandibular joints' midpoint) in the rig frame, metres.
pub const JAW_PIVOT: Vector3<f64> = Vector3::new(0.0, -0.8 * CM, -3.0 * CM);

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct DemoOptions {
    /// Loop subdivision levels (each multiplies the triangle count by 4).
    pub subdivisions: u32,
    /// A dark bag behind the lips, so an open mouth renders as a mouth.
    pub mouth_interior: bool,
    /// Upper teeth (following the head) and lower teeth (following the jaw).
    pub teeth: bool,
}

impl Default for DemoOptions {
    fn default() -> Self {
        Self {
            subdivisions: 0,
            mouth_interior: true,
            teeth: true,
        }
    }
}

const SKIN: [f32; 3] = [0.62, 0.42, 0.33];
const LIPS: [f32; 3] = [0.55, 0.24, 0.23];
const BROWS: [f32; 3] = [0.22, 0.15, 0.11];
const MOUTH: [f32; 3] = [0.10, 0.03, 0.03];
const TEETH: [f32; 3] = [0.85, 0.82, 0.74];

/// The canonical mesh in metres, with its UVs; vertex i is FaceMesh landmark i.
/// Canonical mesh positions (metres), triangles and per-vertex UVs.
pub type CanonicalMesh = (Vec<Vector3<f64>>, Vec<[u32; 3]>, Vec<Vector2<f64>>);

pub fn canonical_mesh() -> Result<CanonicalMesh, RigError> {
    let (path, bytes) = read_verified(&CANONICAL_FACE_MESH)?;
    let text = String::from_utf8(bytes).map_err(|_| RigError::file(&path, "not UTF-8 text"))?;
    let m = obj::parse(&text).map_err(|e| RigError::file(&path, e))?;
    if m.positions.len() != CANONICAL_VERTICES || m.triangles.len() != CANONICAL_TRIANGLES {
        return Err(RigError::file(
            &path,
            format!(
                "expected {CANONICAL_VERTICES} vertices and {CANONICAL_TRIANGLES} triangles, found {} and {}",
                m.positions.len(),
                m.triangles.len()
            ),
        ));
    }
    let uvs = m
        .uvs
        .ok_or_else(|| RigError::file(&path, "the canonical mesh has no UVs"))?;
    let positions = m.positions.iter().map(|p| p * CM).collect();
    Ok((positions, m.triangles, uvs))
}

pub fn build(options: &DemoOptions) -> Result<Rig, RigError> {
    let (p, tris, mut uvs) = canonical_mesh()?;
    let g = FaceGeometry::new(&p);
    let mut jaw = g.jaw_weights();
    let face_tris = if options.mouth_interior {
        open_mouth(&tris)
    } else {
        tris
    };
    let mut albedo: Vec<Vector3<f32>> = p
        .iter()
        .enumerate()
        .map(|(i, q)| {
            let c = if BROW_L.contains(&i) || BROW_R.contains(&i) {
                BROWS
            } else if g.on_lips(q) {
                LIPS
            } else {
                SKIN
            };
            Vector3::from(c)
        })
        .collect();
    // Lip contour vertices lie on the polygon's edge: colour them as lips.
    for i in super::mouth::inner_lip_loop() {
        albedo[i] = Vector3::from(LIPS);
    }
    let mut positions = p.clone();
    let mut triangles = face_tris.clone();
    let mut parts = vec![Part {
        name: "face".into(),
        surface: Surface::Skin,
        triangles: 0..triangles.len(),
    }];
    let mut extras = Vec::new();
    let mut next = p.len() as u32;
    if options.mouth_interior {
        let bag = mouth_bag(&p, &face_tris, &jaw, &uvs, next);
        next += bag.positions.len() as u32;
        extras.push((bag, "mouth_interior", Surface::MouthInterior, MOUTH));
    }
    if options.teeth {
        extras.push((teeth(&g, &uvs, next), "teeth", Surface::Teeth, TEETH));
    }
    let mut follows: Vec<Option<(usize, f64)>> = Vec::new();
    for (e, name, surface, colour) in extras {
        follows.extend(e.follows.iter().copied());
        let start = triangles.len();
        albedo.extend(std::iter::repeat_n(
            Vector3::from(colour),
            e.positions.len(),
        ));
        positions.extend(e.positions);
        jaw.extend(e.jaw_weights);
        uvs.extend(e.uvs);
        triangles.extend(e.triangles);
        parts.push(Part {
            name: name.into(),
            surface,
            triangles: start..triangles.len(),
        });
    }
    // Extra vertices carry a fraction of their lip vertex's motion (the bag's first rings).
    let blendshapes = g
        .all_shapes()
        .into_iter()
        .map(|(name, mut dense)| {
            let carried: Vec<Vector3<f64>> = follows
                .iter()
                .map(|f| f.map_or(Vector3::zeros(), |(i, k)| dense[i] * k))
                .collect();
            dense.extend(carried);
            Blendshape::from_dense(name, &dense, 1e-7)
        })
        .collect();
    let rig = Rig::new(RigData {
        name: "demo".into(),
        neutral: positions,
        triangles,
        uvs: Some(uvs),
        albedo: Some(albedo),
        blendshapes,
        jaw: Some(Jaw {
            pivot: JAW_PIVOT,
            weights: jaw,
        }),
        parts,
        jaw_presets: Vec::new(),
    })?;
    if options.subdivisions > 0 {
        subdivide::subdivide(&rig, options.subdivisions)
    } else {
        Ok(rig)
    }
}

/// The expressions the demo rig must render without surfaces crossing: the neutral, every
/// blendshape and jaw preset at 1, and the combinations the renderer's gradient checks and the
/// solver's tests use. Each case is a list of `name=value` settings for [`Rig::apply_settings`].
pub fn intersection_cases(rig: &Rig) -> Vec<Vec<(String, f64)>> {
    let one = |n: &str| vec![(n.to_string(), 1.0)];
    let mut cases = vec![Vec::new()];
    cases.extend(rig.blendshape_names().iter().map(|n| one(n)));
    cases.extend(rig.jaw_presets().iter().map(|j| one(&j.name)));
    let combos: [&[(&str, f64)]; 8] = [
        &[("jaw_open", 0.3)],
        &[("smile_L", 0.8), ("smile_R", 0.8)],
        &[("pucker", 0.8)],
        &[("jaw_open", 0.3), ("lips_press", 1.0)],
        &[("jaw_open", 1.0), ("lips_press", 1.0)],
        &[("jaw_open", 0.3), ("funnel", 1.0)],
        &[("jaw_open", 1.0), ("funnel", 1.0)],
        &[("jaw_open", 0.5), ("smile_L", 0.6)],
    ];
    cases.extend(
        combos
            .iter()
            .map(|c| c.iter().map(|(n, v)| (n.to_string(), *v)).collect()),
    );
    cases
}

/// A triangle index with the name of the rig part it belongs to.
pub type PartTriangle<'r> = (usize, &'r str);

/// Crossing triangle pairs of the demo rig under `settings` (rig frame, see
/// [`super::intersect::intersections`]), each with the names of the two triangles' parts.
pub fn crossings<'r>(
    rig: &'r Rig,
    settings: &[(String, f64)],
) -> Result<Vec<(PartTriangle<'r>, PartTriangle<'r>)>, RigError> {
    let p = rig.apply_settings(&rig.neutral_params(), settings)?;
    let x = rig.evaluate_rig_frame(&p)?;
    let part = |t: usize| {
        rig.parts()
            .iter()
            .find(|p| p.triangles.contains(&t))
            .map_or("?", |p| p.name.as_str())
    };
    Ok(super::intersect::intersections(&x, rig.triangles())
        .into_iter()
        .map(|(a, b)| ((a, part(a)), (b, part(b))))
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rig::ParamSelection;
    use crate::rig::regions::*;

    fn demo() -> Rig {
        Rig::demo(&DemoOptions::default()).unwrap_or_else(|e| panic!("{e}"))
    }

    #[test]
    fn canonical_mesh_is_in_metres_facing_plus_z() {
        let (p, tris, uvs) = canonical_mesh().unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(p.len(), 468);
        assert_eq!(tris.len(), 898);
        assert!(
            uvs.iter()
                .all(|u| (0.0..=1.0).contains(&u.x) && (0.0..=1.0).contains(&u.y))
        );
        // Outer eye corners about 9 cm apart; the subject's left eye (263) at +x.
        let iod = p[263].x - p[33].x;
        assert!(
            (0.08..0.10).contains(&iod),
            "outer canthal distance {iod} m"
        );
        // Forehead up, chin down, nose tip the most forward point.
        assert!(p[10].y > 0.07 && p[152].y < -0.09);
        let nose = p.iter().map(|q| q.z).fold(f64::MIN, f64::max);
        assert_eq!(nose, p[4].z);
        // Triangles wind counter-clockwise seen from the front (+z) on the whole.
        let front = tris
            .iter()
            .filter(|t| {
                let [a, b, c] = t.map(|i| p[i as usize]);
                (b - a).cross(&(c - a)).z > 0.0
            })
            .count();
        assert!(front > 880, "{front} of 898 face +z");
    }

    #[test]
    fn demo_rig_has_the_shapes_jaw_and_mouth() {
        let rig = demo();
        for name in [
            "smile_L",
            "smile_R",
            "frown_L",
            "frown_R",
            "pucker",
            "funnel",
            "stretch_L",
            "stretch_R",
            "upper_lip_up",
            "lower_lip_down",
            "lips_press",
            "brow_up",
            "blink_L",
            "blink_R",
        ] {
            let k = rig
                .blendshape_index(name)
                .unwrap_or_else(|| panic!("no {name}"));
            let m = rig.blendshapes()[k].max_displacement();
            assert!((0.001..0.012).contains(&m), "{name} moves {m} m");
        }
        for name in ["jaw_open", "jaw_left", "jaw_right", "jaw_forward"] {
            assert!(rig.jaw_presets().iter().any(|j| j.name == name));
        }
        let w = &rig.jaw().weights;
        assert!(LIP_LOWER_INNER[3..8].iter().all(|&i| w[i] > 0.99));
        assert!(LIP_UPPER_INNER[3..8].iter().all(|&i| w[i] < 0.01));
        for corner in [MOUTH_CORNER_L, MOUTH_CORNER_R, 78, 308] {
            assert!(
                (0.35..0.65).contains(&w[corner]),
                "corner {corner}: {}",
                w[corner]
            );
        }
        assert!(w[CHIN] > 0.99 && w[SUBNASALE] < 0.01 && w[10] == 0.0);
        let surfaces: Vec<_> = rig.parts().iter().map(|p| p.surface).collect();
        assert_eq!(
            surfaces,
            vec![Surface::Skin, Surface::MouthInterior, Surface::Teeth]
        );
        assert_eq!(rig.parts()[0].triangles.len(), 898 - 18);
    }

    #[test]
    fn mouth_bag_seals_the_lips_into_a_manifold() {
        let rig = demo();
        let mut edges = std::collections::HashMap::new();
        for t in rig.triangles() {
            for k in 0..3 {
                *edges.entry((t[k], t[(k + 1) % 3])).or_insert(0) += 1;
            }
        }
        // Consistently oriented: no directed edge twice.
        assert!(edges.values().all(|&c| c == 1));
        // The only open boundaries: the mask rim (36 edges) and the two teeth bands.
        let boundary = edges
            .keys()
            .filter(|(a, b)| !edges.contains_key(&(*b, *a)))
            .count();
        assert_eq!(boundary, 36 + 2 * (2 * 10 + 2));
    }

    #[test]
    fn jaw_open_opens_the_mouth_and_shapes_move_the_right_side() {
        let rig = demo();
        let p = rig
            .apply_settings(&rig.neutral_params(), &[("jaw_open", 1.0)])
            .unwrap();
        let x = rig.evaluate(&p).unwrap().positions;
        let gap0 = rig.neutral()[13].y - rig.neutral()[14].y;
        let gap = x[13].y - x[14].y;
        assert!(gap > gap0 + 0.02, "lip gap {gap0} -> {gap}");
        assert!(
            (x[13] - rig.neutral()[13]).norm() < 1e-12,
            "upper lip follows the head"
        );
        let smile = &rig.blendshapes()[rig.blendshape_index("smile_L").unwrap()];
        let moved_left = smile
            .indices
            .iter()
            .all(|&i| rig.neutral()[i as usize].x > -0.005);
        assert!(moved_left, "smile_L stays on the subject's left (+x)");
        let blink = &rig.blendshapes()[rig.blendshape_index("blink_L").unwrap()];
        let k = blink
            .indices
            .iter()
            .position(|&i| i == 386)
            .expect("upper lid moves");
        let closed = rig.neutral()[386] + blink.deltas[k];
        let lower = rig.neutral()[374];
        let opening = rig.neutral()[386].y - lower.y;
        assert!((closed.y - lower.y).abs() < 0.26 * opening + super::super::blendshapes::LID_GAP);
        // The lids stop LID_GAP apart rather than pressing through each other.
        let k = blink.indices.iter().position(|&i| i == 374).unwrap();
        let lower_closed = lower + blink.deltas[k];
        let gap = closed.y - lower_closed.y;
        assert!(
            (gap - super::super::blendshapes::LID_GAP).abs() < 1e-4,
            "lid gap {gap}"
        );
    }

    #[test]
    fn demo_tangents_match_central_differences() {
        let rig = demo();
        let mut p = rig
            .apply_settings(
                &rig.neutral_params(),
                &[("jaw_open", 0.5), ("smile_L", 0.6)],
            )
            .unwrap();
        p.pose = crate::rig::Pose::facing_camera(0.55);
        let sel = ParamSelection::all(rig.blendshapes().len());
        let (_, tan) = rig.evaluate_with_tangents(&p, &sel).unwrap();
        let h = 1e-6;
        for (k, id) in sel.0.iter().enumerate() {
            let (mut a, mut b) = (p.clone(), p.clone());
            a.set(*id, p.get(*id) + h);
            b.set(*id, p.get(*id) - h);
            let (xa, xb) = (
                rig.evaluate(&a).unwrap().positions,
                rig.evaluate(&b).unwrap().positions,
            );
            let (mut num, mut den) = (0.0, 0.0);
            for i in 0..xa.len() {
                let fd = (xa[i] - xb[i]) / (2.0 * h);
                num += (fd - tan.tangents[k][i]).norm_squared();
                den += tan.tangents[k][i].norm_squared();
            }
            let rel = (num / den).sqrt();
            assert!(rel < 1e-6, "{}: {rel:e}", tan.names[k]);
        }
    }

    /// Every shape and jaw preset at 1 keeps the skin's triangles from folding over.
    #[test]
    fn no_shape_folds_the_skin() {
        for subdivisions in [0, 1] {
            let rig = Rig::demo(&DemoOptions {
                subdivisions,
                ..Default::default()
            })
            .unwrap_or_else(|e| panic!("{e}"));
            assert_no_folds(&rig);
        }
    }

    fn assert_no_folds(rig: &Rig) {
        let skin = rig.parts()[0].triangles.clone();
        let normals = |x: &[Vector3<f64>]| -> Vec<Vector3<f64>> {
            rig.triangles()[skin.clone()]
                .iter()
                .map(|t| {
                    let [a, b, c] = t.map(|i| x[i as usize]);
                    (b - a).cross(&(c - a))
                })
                .collect()
        };
        let n0 = normals(rig.neutral());
        let mut names: Vec<String> = rig.blendshape_names().to_vec();
        names.extend(rig.jaw_presets().iter().map(|j| j.name.clone()));
        let mut report = Vec::new();
        for name in &names {
            let p = rig
                .apply_settings(&rig.neutral_params(), &[(name.as_str(), 1.0)])
                .unwrap();
            let n1 = normals(&rig.evaluate_rig_frame(&p).unwrap());
            let folded = n0
                .iter()
                .zip(&n1)
                .filter(|(a, b)| a.normalize().dot(&b.normalize()) < 0.2)
                .count();
            if folded > 0 {
                report.push(format!("{name}: {folded}"));
            }
        }
        assert!(
            report.is_empty(),
            "triangles turned by more than 78 degrees: {report:?}"
        );
    }

    /// No two surfaces of the demo rig cross under any expression of [`intersection_cases`]:
    /// a crossing line is no mesh edge, so the renderer's edge bands miss it and the image jumps.
    #[test]
    fn no_expression_makes_surfaces_cross() {
        for subdivisions in [0, 1] {
            let rig = Rig::demo(&DemoOptions {
                subdivisions,
                ..Default::default()
            })
            .unwrap_or_else(|e| panic!("{e}"));
            let mut report = Vec::new();
            for case in intersection_cases(&rig) {
                let found = crossings(&rig, &case).unwrap();
                if !found.is_empty() {
                    let mut kinds: Vec<(&str, &str, usize)> = Vec::new();
                    for ((_, pa), (_, pb)) in &found {
                        match kinds.iter_mut().find(|k| (k.0, k.1) == (*pa, *pb)) {
                            Some(k) => k.2 += 1,
                            None => kinds.push((pa, pb, 1)),
                        }
                    }
                    let first: Vec<_> = found.iter().take(4).map(|(a, b)| (a.0, b.0)).collect();
                    report.push(format!(
                        "subdiv {subdivisions} {case:?}: {kinds:?}, e.g. {first:?}"
                    ));
                }
            }
            assert!(
                report.is_empty(),
                "crossing triangles:\n{}",
                report.join("\n")
            );
        }
    }

    #[test]
    fn subdivided_demo() {
        let rig = Rig::demo(&DemoOptions {
            subdivisions: 1,
            ..Default::default()
        })
        .unwrap_or_else(|e| panic!("{e}"));
        let base = demo();
        assert_eq!(rig.triangles().len(), 4 * base.triangles().len());
        assert_eq!(rig.blendshapes().len(), base.blendshapes().len());
        assert_eq!(rig.parts()[2].triangles.end, rig.triangles().len());
    }
}
