//! OpenCV `cv::FileStorage` camera files, YAML (`%YAML:1.0`, `!!opencv-matrix`), JSON
//! (`"type_id": "opencv-matrix"`) or XML (`<opencv_storage>`, read with roxmltree), as OpenCV's
//! calibration tools write them: `camera_matrix`,
//! `distortion_coefficients` (4, 5, 8, 12 or 14 numbers, as a 2-D matrix or, as OpenCV 5
//! writes a 1-D array, an `opencv-nd-matrix` with `sizes`), and the image size as
//! `image_width`/`image_height` or `image_size: [w, h]`. They load into the same `CameraModel`
//! as mrcal files, with the OPENCVn lens model of the same coefficient count (mrcal's OPENCV
//! models are defined to match OpenCV's) and identity extrinsics.
//!
//! One file per syntax: [`yaml`] (the subset FileStorage writes) and [`xml`] parse into the
//! literal parser's tree, as JSON does directly; this file reads a camera from that tree.

mod xml;
mod yaml;

pub(super) use xml::parse_xml;
pub(super) use yaml::parse_yaml;
#[cfg(test)]
use {xml::parse_xml_tree, yaml::parse_yaml_tree};

use super::literal::{Node, Value};
use super::{Ctx, numbers};
use crate::{CalibError, CameraModel, LensModel, RigidTransform};

/// FileStorage camera files nest two levels; deeper input (YAML or XML) is rejected rather than
/// risking the stack.
const MAX_DEPTH: usize = 32;

/// Builds a camera from a FileStorage document (the root mapping).
pub(super) fn from_node(ctx: &Ctx, root: &Node) -> Result<CameraModel, CalibError> {
    if !matches!(root.value, Value::Dict(_)) {
        return Err(ctx.at(
            root.line,
            format!(
                "expected a mapping at the top level, got {}",
                root.value.kind()
            ),
        ));
    }
    let km = root.get("camera_matrix").ok_or_else(|| {
        ctx.at(
            root.line,
            "missing key 'camera_matrix': expected a 3x3 !!opencv-matrix",
        )
    })?;
    let (rows, cols, k) = matrix(ctx, km, "camera_matrix")?;
    if (rows, cols) != (3, 3) {
        return Err(ctx.at(
            km.line,
            format!("'camera_matrix': expected a 3x3 matrix, got {rows}x{cols}"),
        ));
    }
    if k[1] != 0.0 {
        return Err(ctx.at(
            km.line,
            format!(
                "'camera_matrix': skew K[0][1] = {} is not representable in mrcal's models \
                 (expected 0)",
                k[1]
            ),
        ));
    }
    if k[3] != 0.0 || k[6] != 0.0 || k[7] != 0.0 || k[8] != 1.0 {
        return Err(ctx.at(
            km.line,
            format!(
                "'camera_matrix': expected rows [fx 0 cx; 0 fy cy; 0 0 1], got {:?}",
                k
            ),
        ));
    }
    let mut intrinsics = vec![k[0], k[4], k[2], k[5]];

    let (lens, dist_line) = match root.get("distortion_coefficients") {
        None => (LensModel::Pinhole, km.line),
        Some(dn) => {
            let (rows, cols, d) = matrix(ctx, dn, "distortion_coefficients")?;
            if rows != 1 && cols != 1 {
                return Err(ctx.at(
                    dn.line,
                    format!(
                        "'distortion_coefficients': expected a 1xN or Nx1 vector, got {rows}x{cols}"
                    ),
                ));
            }
            let mut d = d;
            let lens = match d.len() {
                0 => LensModel::Pinhole,
                4 => LensModel::OpenCv4,
                5 => LensModel::OpenCv5,
                8 => LensModel::OpenCv8,
                12 => LensModel::OpenCv12,
                14 if d[12] == 0.0 && d[13] == 0.0 => {
                    // A tilted-sensor model with zero tilt is exactly the 12-coefficient model.
                    d.truncate(12);
                    LensModel::OpenCv12
                }
                14 => {
                    return Err(ctx.at(
                        dn.line,
                        format!(
                            "'distortion_coefficients': 14 coefficients with a tilted sensor \
                             (tauX = {}, tauY = {}) have no mrcal lens model; expected 4, 5, 8 or \
                             12 coefficients, or 14 with zero tilt",
                            d[12], d[13]
                        ),
                    ));
                }
                n => {
                    return Err(ctx.at(
                        dn.line,
                        format!(
                            "'distortion_coefficients': expected 4, 5, 8, 12 or 14 coefficients, \
                             got {n}"
                        ),
                    ));
                }
            };
            intrinsics.extend(d);
            (lens, dn.line)
        }
    };

    let size = image_size(ctx, root)?;
    CameraModel::new(lens, intrinsics, RigidTransform::identity(), size)
        .map_err(|e| ctx.at(dist_line, e.to_string()))
}

fn image_size(ctx: &Ctx, root: &Node) -> Result<(u32, u32), CalibError> {
    let positive = |n: &Node, what: &str| match n.value {
        Value::Int(v) if (1..=u32::MAX as i64).contains(&v) => Ok(v as u32),
        _ => Err(ctx.at(
            n.line,
            format!(
                "'{what}': expected a positive integer, got {}",
                describe(&n.value)
            ),
        )),
    };
    match (root.get("image_width"), root.get("image_height")) {
        (Some(w), Some(h)) => {
            return Ok((positive(w, "image_width")?, positive(h, "image_height")?));
        }
        (Some(n), None) | (None, Some(n)) => {
            return Err(ctx.at(
                n.line,
                "expected both 'image_width' and 'image_height', found only one",
            ));
        }
        (None, None) => {}
    }
    if let Some(n) = root.get("image_size") {
        let Some(items) = n.value.as_seq() else {
            return Err(ctx.at(
                n.line,
                format!(
                    "'image_size': expected [width, height], got {}",
                    n.value.kind()
                ),
            ));
        };
        return match items {
            [w, h] => Ok((positive(w, "image_size")?, positive(h, "image_size")?)),
            _ => Err(ctx.at(
                n.line,
                format!(
                    "'image_size': expected [width, height], got {} numbers",
                    items.len()
                ),
            )),
        };
    }
    Err(ctx.at(
        root.line,
        "missing image size: expected 'image_width' and 'image_height', or 'image_size: [w, h]'",
    ))
}

fn describe(v: &Value) -> String {
    match v {
        Value::Str(s) => format!("'{s}'"),
        Value::Int(i) => format!("{i}"),
        Value::Float(f) => format!("{f}"),
        other => other.kind().to_string(),
    }
}

/// The largest matrix a camera file may declare (rows x cols, or the product of an nd-matrix's
/// sizes): far above any camera matrix or distortion vector, far below an allocation that hurts.
const MAX_MATRIX_ITEMS: usize = 1_000_000;

/// An `opencv-matrix`, an `opencv-nd-matrix` of at most two non-unit dimensions (OpenCV 5 writes
/// a 1-D array as one, `sizes: [ n ]`), or a plain list of numbers (taken as one row): rows,
/// cols, data. A 1-D nd-matrix of n numbers is n x 1, as OpenCV 4 writes the same array.
fn matrix(ctx: &Ctx, n: &Node, key: &str) -> Result<(usize, usize, Vec<f64>), CalibError> {
    let data_what = format!("'{key}' data");
    match &n.value {
        Value::List(_) | Value::Tuple(_) => {
            let d = numbers(ctx, n, &data_what)?;
            Ok((1, d.len(), d))
        }
        Value::Dict(_) => {
            let nd = match n.get("type_id").map(|t| (t, &t.value)) {
                None => false,
                Some((_, Value::Str(s))) if s == "opencv-matrix" => false,
                Some((_, Value::Str(s))) if s == "opencv-nd-matrix" => true,
                Some((t, other)) => {
                    return Err(ctx.at(
                        t.line,
                        format!(
                            "'{key}': expected type_id opencv-matrix or opencv-nd-matrix, got {}",
                            describe(other)
                        ),
                    ));
                }
            };
            let size = |d: &Node, name: &str| -> Result<usize, CalibError> {
                match d.value {
                    Value::Int(v) if (0..=MAX_MATRIX_ITEMS as i64).contains(&v) => Ok(v as usize),
                    _ => Err(ctx.at(
                        d.line,
                        format!(
                            "'{key}' {name}: expected an integer from 0 to {MAX_MATRIX_ITEMS}, got {}",
                            describe(&d.value)
                        ),
                    )),
                }
            };
            let field = |name: &str, what: &str| {
                n.get(name).ok_or_else(|| {
                    ctx.at(n.line, format!("'{key}': missing '{name}' in the {what}"))
                })
            };
            let (rows, cols) = if nd {
                for name in ["rows", "cols"] {
                    if let Some(d) = n.get(name) {
                        return Err(ctx.at(
                            d.line,
                            format!(
                                "'{key}': an opencv-nd-matrix gives its shape as 'sizes', not \
                                 '{name}'"
                            ),
                        ));
                    }
                }
                let s = field("sizes", "opencv-nd-matrix")?;
                let sizes = match s.value.as_seq() {
                    Some(items) => items
                        .iter()
                        .map(|d| size(d, "sizes"))
                        .collect::<Result<Vec<_>, _>>()?,
                    // FileStorage XML writes a one-element sequence as a bare number.
                    None => vec![size(s, "sizes")?],
                };
                let total = sizes
                    .iter()
                    .try_fold(1usize, |acc, &d| acc.checked_mul(d))
                    .filter(|&t| t <= MAX_MATRIX_ITEMS)
                    .ok_or_else(|| {
                        ctx.at(
                            s.line,
                            format!(
                                "'{key}' sizes {sizes:?}: more than {MAX_MATRIX_ITEMS} numbers"
                            ),
                        )
                    })?;
                let non_unit: Vec<usize> = sizes.iter().copied().filter(|&d| d != 1).collect();
                match (sizes.as_slice(), non_unit.len()) {
                    ([], _) => {
                        return Err(ctx.at(s.line, format!("'{key}' sizes: expected 1 or more")));
                    }
                    ([n], _) => (*n, 1),
                    ([r, c], _) => (*r, *c),
                    (_, 0 | 1) => (total, 1),
                    _ => {
                        return Err(ctx.at(
                            s.line,
                            format!(
                                "'{key}' sizes {sizes:?}: expected a vector or a 2-D matrix, got \
                                 {} dimensions",
                                sizes.len()
                            ),
                        ));
                    }
                }
            } else {
                let what = "opencv-matrix";
                (
                    size(field("rows", what)?, "rows")?,
                    size(field("cols", what)?, "cols")?,
                )
            };
            if rows.checked_mul(cols).is_none_or(|t| t > MAX_MATRIX_ITEMS) {
                return Err(ctx.at(
                    n.line,
                    format!("'{key}': {rows} x {cols} is more than {MAX_MATRIX_ITEMS} numbers"),
                ));
            }
            let mut single = false;
            if let Some(dt) = n.get("dt") {
                single = matches!(&dt.value, Value::Str(s) if s == "f");
                let ok = single || matches!(&dt.value, Value::Str(s) if s == "d");
                if !ok {
                    return Err(ctx.at(
                        dt.line,
                        format!(
                            "'{key}' dt: expected \"d\" or \"f\" (double or float), got {}",
                            describe(&dt.value)
                        ),
                    ));
                }
            }
            let what = if nd {
                "opencv-nd-matrix"
            } else {
                "opencv-matrix"
            };
            let data = field("data", what)?;
            let mut d = numbers(ctx, data, &data_what)?;
            if single {
                // `dt: f` holds floats printed to 9 digits: OpenCV reads them back as the floats
                // they were, and so does this reader.
                d.iter_mut().for_each(|v| *v = *v as f32 as f64);
            }
            if d.len() != rows * cols {
                return Err(ctx.at(
                    data.line,
                    format!(
                        "'{key}': rows x cols = {rows} x {cols} = {} but data holds {} numbers",
                        rows * cols,
                        d.len()
                    ),
                ));
            }
            Ok((rows, cols, d))
        }
        other => Err(ctx.at(
            n.line,
            format!("'{key}': expected an !!opencv-matrix, got {}", other.kind()),
        )),
    }
}

#[cfg(test)]
mod tests {
    use std::path::PathBuf;

    use super::*;

    fn ctx() -> Ctx {
        Ctx {
            path: PathBuf::from("t.yml"),
        }
    }

    #[test]
    fn yaml_subset_variants() {
        // Comments, image_size as a flow list, float matrices, a 1-column vector, a block
        // sequence and unknown keys.
        let text = "%YAML:1.0\n---\n# calibration\nimage_size: [ 640, 480 ]\nflags: 0 # none\n\
                    names:\n  - \"a\"\n  - b\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   \
                    dt: f\n   data: [ 500., 0., 320., 0., 501., 240., 0., 0., 1. ]\n\
                    distortion_coefficients: !!opencv-matrix\n   rows: 14\n   cols: 1\n   dt: d\n   \
                    data: [ 0.1, -0.2, 0.001, 0.002, 0.03, 0, 0, 0, 0.001, 0, 0, 0, 0., 0. ]\n";
        let cam = parse_yaml(&ctx(), text).unwrap();
        assert_eq!(
            cam.lens,
            LensModel::OpenCv12,
            "zero-tilt 14 maps to OPENCV12"
        );
        assert_eq!(cam.imager_size, (640, 480));
        assert_eq!(&cam.intrinsics[..5], &[500.0, 501.0, 320.0, 240.0, 0.1]);
        let tree = parse_yaml_tree(&ctx(), text).unwrap();
        let names = tree.get("names").unwrap().value.as_seq().unwrap();
        assert_eq!(names[1].value, Value::Str("b".into()));
    }

    #[test]
    fn xml_tree_shapes() {
        // `<_>` items are a sequence, several numbers in one element are a sequence, a quoted
        // string with spaces is one string, a one-number nd-matrix still has a list as data,
        // and comments and entities are read as XML reads them.
        let text = "<?xml version=\"1.0\"?>\n<opencv_storage>\n<!-- made by hand -->\n\
                    <views>\n  <_>1</_>\n  <_>\"a b\"</_></views>\n\
                    <image_size>\n  640 480</image_size>\n<note>x&amp;y</note>\n\
                    <one type_id=\"opencv-nd-matrix\"><sizes>1</sizes><dt>d</dt><data>2.5</data></one>\n\
                    <m><a>1</a></m>\n</opencv_storage>\n";
        let tree = parse_xml_tree(&ctx(), text).unwrap();
        let views = tree.get("views").unwrap().value.as_seq().unwrap();
        assert_eq!(views[0].value, Value::Int(1));
        assert_eq!(views[1].value, Value::Str("a b".into()));
        let size = tree.get("image_size").unwrap();
        assert_eq!(size.line, 7);
        assert_eq!(size.value.as_seq().unwrap()[1].line, 8);
        assert_eq!(tree.get("note").unwrap().value, Value::Str("x&y".into()));
        let one = tree.get("one").unwrap();
        assert_eq!(matrix(&ctx(), one, "one").unwrap(), (1, 1, vec![2.5]));
        assert_eq!(
            tree.get("m").unwrap().get("a").unwrap().value,
            Value::Int(1)
        );
        let e = parse_xml_tree(&ctx(), "<opencv_storage><m>1<a>2</a></m></opencv_storage>")
            .unwrap_err();
        assert!(
            e.to_string().contains("holds both text and elements"),
            "{e}"
        );
    }

    #[test]
    fn deep_nesting_is_an_error_not_a_stack_overflow() {
        let text: String = (0..1000)
            .map(|i| format!("{}k:\n", " ".repeat(i)))
            .collect();
        let e = parse_yaml_tree(&ctx(), &text).unwrap_err();
        assert!(e.to_string().contains("nested deeper than 32"), "{e}");
        let xml = format!(
            "<opencv_storage>{}{}</opencv_storage>",
            "<a>".repeat(1000),
            "</a>".repeat(1000)
        );
        let e = parse_xml_tree(&ctx(), &xml).unwrap_err();
        assert!(e.to_string().contains("nested deeper than 32"), "{e}");
    }

    #[test]
    fn no_distortion_is_pinhole_and_width_needs_height() {
        let base = "camera_matrix: !!opencv-matrix\n  rows: 3\n  cols: 3\n  dt: d\n  \
                    data: [ 500., 0., 320., 0., 501., 240., 0., 0., 1. ]\n";
        let cam = parse_yaml(
            &ctx(),
            &format!("{base}image_width: 64\nimage_height: 48\n"),
        )
        .unwrap();
        assert_eq!(cam.lens, LensModel::Pinhole);
        let e = parse_yaml(&ctx(), &format!("{base}image_width: 64\n")).unwrap_err();
        assert!(e.to_string().contains("t.yml:6: expected both"), "{e}");
        let e = parse_yaml(
            &ctx(),
            &format!("{base}image_width: -64\nimage_height: 48\n"),
        )
        .unwrap_err();
        assert!(
            e.to_string()
                .contains("expected a positive integer, got -64"),
            "{e}"
        );
    }
}
