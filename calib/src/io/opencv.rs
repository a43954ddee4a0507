//! OpenCV `cv::FileStorage` camera files, YAML (`%YAML:1.0`, `!!opencv-matrix`) or JSON
//! (`"type_id": "opencv-matrix"`), as OpenCV's calibration tools write them: `camera_matrix`,
//! `distortion_coefficients` (4, 5, 8, 12 or 14 numbers), and the image size as
//! `image_width`/`image_height` or `image_size: [w, h]`. They load into the same `CameraModel`
//! as mrcal files, with the OPENCVn lens model of the same coefficient count (mrcal's OPENCV
//! models are defined to match OpenCV's) and identity extrinsics.
//!
//! The YAML reader handles the subset FileStorage writes (block mappings, `!!` tags, flow
//! sequences spanning lines, plain and quoted scalars); anything else is an error, never a guess.

use super::literal::{self, Node, Value};
use super::{Ctx, numbers};
use crate::{CalibError, CameraModel, LensModel, RigidTransform};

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

/// An `opencv-matrix` (or a plain list of numbers, taken as one row): rows, cols, data.
fn matrix(ctx: &Ctx, n: &Node, key: &str) -> Result<(usize, usize, Vec<f64>), CalibError> {
    let data_what = format!("'{key}' data");
    match &n.value {
        Value::List(_) | Value::Tuple(_) => {
            let d = numbers(ctx, n, &data_what)?;
            Ok((1, d.len(), d))
        }
        Value::Dict(_) => {
            if let Some(t) = n.get("type_id")
                && t.value != Value::Str("opencv-matrix".into())
            {
                return Err(ctx.at(
                    t.line,
                    format!(
                        "'{key}': expected type_id opencv-matrix, got {}",
                        describe(&t.value)
                    ),
                ));
            }
            let dim = |name: &str| -> Result<usize, CalibError> {
                let d = n.get(name).ok_or_else(|| {
                    ctx.at(
                        n.line,
                        format!("'{key}': missing '{name}' in the opencv-matrix"),
                    )
                })?;
                match d.value {
                    Value::Int(v) if (0..=1_000_000).contains(&v) => Ok(v as usize),
                    _ => Err(ctx.at(
                        d.line,
                        format!(
                            "'{key}' {name}: expected a small non-negative integer, got {}",
                            describe(&d.value)
                        ),
                    )),
                }
            };
            let (rows, cols) = (dim("rows")?, dim("cols")?);
            if let Some(dt) = n.get("dt") {
                let ok = matches!(&dt.value, Value::Str(s) if s == "d" || s == "f");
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
            let data = n.get("data").ok_or_else(|| {
                ctx.at(
                    n.line,
                    format!("'{key}': missing 'data' in the opencv-matrix"),
                )
            })?;
            let d = numbers(ctx, data, &data_what)?;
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

// ---------------------------------------------------------------------------------------------
// The YAML subset.

/// FileStorage camera files nest two levels; deeper input is rejected rather than risking the
/// stack.
const MAX_YAML_DEPTH: usize = 32;

struct Line<'a> {
    no: usize,
    indent: usize,
    text: &'a str,
}

/// Parses FileStorage YAML into the same tree the literal parser builds, then reads the camera.
pub(super) fn parse_yaml(ctx: &Ctx, text: &str) -> Result<CameraModel, CalibError> {
    let root = parse_yaml_tree(ctx, text)?;
    from_node(ctx, &root)
}

pub(super) fn parse_yaml_tree(ctx: &Ctx, text: &str) -> Result<Node, CalibError> {
    let mut lines = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let no = i + 1;
        let raw = raw.trim_end_matches('\r');
        if raw.starts_with('\t') {
            return Err(ctx.at(no, "tab in indentation: YAML indents with spaces only"));
        }
        let stripped = strip_comment(raw);
        let t = stripped.trim_end();
        if t.trim().is_empty() {
            continue;
        }
        if t.starts_with('%') {
            continue;
        }
        if t == "---" || t.starts_with("--- ") || t == "..." {
            continue;
        }
        let indent = t.len() - t.trim_start().len();
        lines.push(Line {
            no,
            indent,
            text: t.trim_start(),
        });
    }
    let mut pos = 0;
    let root = block_mapping(ctx, &lines, &mut pos, 0, 1, 0)?;
    if let Some(l) = lines.get(pos) {
        return Err(ctx.at(
            l.no,
            format!("unexpected indentation: expected a key at column {}", 1),
        ));
    }
    Ok(root)
}

fn strip_comment(line: &str) -> &str {
    let mut quote = None;
    let b = line.as_bytes();
    for (i, &c) in b.iter().enumerate() {
        match quote {
            Some(q) if c == q => quote = None,
            Some(_) => {}
            None => match c {
                b'\'' | b'"' => quote = Some(c),
                b'#' if i == 0 || b[i - 1] == b' ' => return &line[..i],
                _ => {}
            },
        }
    }
    line
}

fn block_mapping(
    ctx: &Ctx,
    lines: &[Line],
    pos: &mut usize,
    indent: usize,
    start_line: usize,
    depth: usize,
) -> Result<Node, CalibError> {
    if depth > MAX_YAML_DEPTH {
        return Err(ctx.at(
            start_line,
            format!("mappings nested deeper than {MAX_YAML_DEPTH} levels"),
        ));
    }
    let mut items: Vec<(String, Node)> = Vec::new();
    while let Some(l) = lines.get(*pos) {
        if l.indent < indent {
            break;
        }
        if l.indent > indent {
            return Err(ctx.at(
                l.no,
                format!(
                    "unexpected indentation: expected a key at column {}",
                    indent + 1
                ),
            ));
        }
        let Some((key, rest)) = split_key(l.text) else {
            return Err(ctx.at(
                l.no,
                format!("expected 'key: value', got '{}'", truncate(l.text)),
            ));
        };
        if items.iter().any(|(k, _)| k == key) {
            return Err(ctx.at(l.no, format!("duplicate key '{key}'")));
        }
        let key_line = l.no;
        *pos += 1;
        let mut rest = rest.trim();
        let mut tag = None;
        if rest.starts_with('!') {
            let (t, r) = rest.split_once(' ').unwrap_or((rest, ""));
            tag = Some(t);
            rest = r.trim();
        }
        let mut node = if rest.is_empty() {
            // A nested block, or nothing.
            match lines.get(*pos) {
                Some(n) if n_is_dash(lines, *pos, indent) => {
                    block_sequence(ctx, lines, pos, n.indent, key_line)?
                }
                Some(n) if n.indent > indent => {
                    let child_indent = n.indent;
                    block_mapping(ctx, lines, pos, child_indent, key_line, depth + 1)?
                }
                _ => Node {
                    line: key_line,
                    value: Value::None,
                },
            }
        } else if rest.starts_with('[') || rest.starts_with('{') {
            flow(ctx, lines, pos, rest, key_line)?
        } else {
            scalar(ctx, rest, key_line)?
        };
        if let Some(t) = tag
            && (t == "!!opencv-matrix" || t == "!<tag:yaml.org,2002:opencv-matrix>")
        {
            let Value::Dict(d) = &mut node.value else {
                return Err(ctx.at(
                    key_line,
                    format!("'{key}': expected rows/cols/dt/data under the !!opencv-matrix tag"),
                ));
            };
            d.insert(
                0,
                (
                    "type_id".to_string(),
                    Node {
                        line: key_line,
                        value: Value::Str("opencv-matrix".into()),
                    },
                ),
            );
        }
        items.push((key.to_string(), node));
    }
    Ok(Node {
        line: start_line,
        value: Value::Dict(items),
    })
}

fn n_is_dash(lines: &[Line], pos: usize, indent: usize) -> bool {
    lines
        .get(pos)
        .is_some_and(|n| n.indent >= indent && (n.text == "-" || n.text.starts_with("- ")))
}

fn block_sequence(
    ctx: &Ctx,
    lines: &[Line],
    pos: &mut usize,
    indent: usize,
    start_line: usize,
) -> Result<Node, CalibError> {
    let mut items = Vec::new();
    while let Some(l) = lines.get(*pos) {
        if l.indent != indent || !(l.text == "-" || l.text.starts_with("- ")) {
            break;
        }
        let item = l.text[1..].trim();
        *pos += 1;
        if item.is_empty() || split_key(item).is_some() {
            return Err(ctx.at(
                l.no,
                "nested structures in a block sequence are not part of a FileStorage camera file",
            ));
        }
        items.push(if item.starts_with('[') {
            flow(ctx, lines, pos, item, l.no)?
        } else {
            scalar(ctx, item, l.no)?
        });
    }
    Ok(Node {
        line: start_line,
        value: Value::List(items),
    })
}

fn split_key(text: &str) -> Option<(&str, &str)> {
    let (k, rest) = if let Some(i) = text.find(": ") {
        (&text[..i], &text[i + 2..])
    } else if let Some(k) = text.strip_suffix(':') {
        (k, "")
    } else {
        return None;
    };
    let k = k.trim().trim_matches('"');
    (!k.is_empty() && !k.contains(['[', ']', '{', '}', ','])).then_some((k, rest))
}

fn truncate(s: &str) -> String {
    s.chars().take(40).collect()
}

/// A flow collection `[ ... ]` possibly running over several lines.
fn flow(
    ctx: &Ctx,
    lines: &[Line],
    pos: &mut usize,
    first: &str,
    line: usize,
) -> Result<Node, CalibError> {
    if first.starts_with('{') {
        return Err(ctx.at(
            line,
            "flow mappings '{ ... }' are not part of a FileStorage camera file; expected a block \
             mapping or a '[ ... ]' list",
        ));
    }
    let mut text = String::from(first);
    let mut depth = bracket_depth(first);
    while depth > 0 {
        let Some(l) = lines.get(*pos) else {
            return Err(ctx.at(
                line,
                "unterminated list: expected ']' before the end of the file",
            ));
        };
        text.push('\n');
        text.push_str(l.text);
        depth += bracket_depth(l.text);
        *pos += 1;
    }
    if depth < 0 {
        return Err(ctx.at(line, "unbalanced ']' in a list"));
    }
    let lower = text.to_ascii_lowercase();
    if lower.contains(".nan") || lower.contains(".inf") {
        return Err(ctx.at(line, "list holds .nan or .inf: expected finite numbers"));
    }
    let mut node = literal::parse(&text).map_err(|e| ctx.at(line + e.line - 1, e.message))?;
    shift_lines(&mut node, line - 1);
    Ok(node)
}

/// Makes line numbers of a tree parsed from a snippet count from the file's start.
fn shift_lines(node: &mut Node, by: usize) {
    node.line += by;
    match &mut node.value {
        Value::Dict(items) => items.iter_mut().for_each(|(_, n)| shift_lines(n, by)),
        Value::List(items) | Value::Tuple(items) => {
            items.iter_mut().for_each(|n| shift_lines(n, by))
        }
        _ => {}
    }
}

fn bracket_depth(s: &str) -> i64 {
    let mut d = 0i64;
    let mut quote = None;
    for c in s.bytes() {
        match quote {
            Some(q) if c == q => quote = None,
            Some(_) => {}
            None => match c {
                b'\'' | b'"' => quote = Some(c),
                b'[' => d += 1,
                b']' => d -= 1,
                _ => {}
            },
        }
    }
    d
}

fn scalar(ctx: &Ctx, s: &str, line: usize) -> Result<Node, CalibError> {
    let value = if s.starts_with('"') || s.starts_with('\'') {
        match literal::parse(s) {
            Ok(Node {
                value: Value::Str(v),
                ..
            }) => Value::Str(v),
            Ok(_) => {
                return Err(ctx.at(
                    line,
                    format!("expected one quoted string, got '{}'", truncate(s)),
                ));
            }
            Err(e) => return Err(ctx.at(line, e.message)),
        }
    } else {
        let lower = s.to_ascii_lowercase();
        let numeric = s
            .bytes()
            .next()
            .is_some_and(|c| c.is_ascii_digit() || c == b'-' || c == b'+' || c == b'.');
        if matches!(lower.as_str(), ".nan" | ".inf" | "-.inf" | "+.inf") {
            return Err(ctx.at(line, format!("{s} is not a finite number")));
        } else if numeric
            && s.bytes()
                .all(|c| c.is_ascii_digit() || b"+-.eE".contains(&c))
        {
            match literal::parse(s) {
                Ok(n) => n.value,
                Err(e) => return Err(ctx.at(line, e.message)),
            }
        } else {
            Value::Str(s.to_string())
        }
    };
    Ok(Node { line, value })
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
    fn deep_nesting_is_an_error_not_a_stack_overflow() {
        let text: String = (0..1000)
            .map(|i| format!("{}k:\n", " ".repeat(i)))
            .collect();
        let e = parse_yaml_tree(&ctx(), &text).unwrap_err();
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
