//! OpenCV `cv::FileStorage` camera files, YAML (`%YAML:1.0`, `!!opencv-matrix`), JSON
//! (`"type_id": "opencv-matrix"`) or XML (`<opencv_storage>`, read with roxmltree), as OpenCV's
//! calibration tools write them: `camera_matrix`,
//! `distortion_coefficients` (4, 5, 8, 12 or 14 numbers, as a 2-D matrix or, as OpenCV 5
//! writes a 1-D array, an `opencv-nd-matrix` with `sizes`), and the image size as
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
        let type_id = tag.and_then(|t| {
            let t = t.strip_prefix("!!").or_else(|| {
                t.strip_prefix("!<tag:yaml.org,2002:")
                    .and_then(|t| t.strip_suffix('>'))
            })?;
            ["opencv-matrix", "opencv-nd-matrix"]
                .into_iter()
                .find(|&id| id == t)
        });
        if let Some(type_id) = type_id {
            let Value::Dict(d) = &mut node.value else {
                return Err(ctx.at(
                    key_line,
                    format!("'{key}': expected a mapping (rows/cols or sizes, dt, data) under the !!{type_id} tag"),
                ));
            };
            d.insert(
                0,
                (
                    "type_id".to_string(),
                    Node {
                        line: key_line,
                        value: Value::Str(type_id.into()),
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

// ---------------------------------------------------------------------------------------------
// FileStorage XML (`<opencv_storage>`), parsed by roxmltree into the same tree.

/// Parses FileStorage XML, then reads the camera.
pub(super) fn parse_xml(ctx: &Ctx, text: &str) -> Result<CameraModel, CalibError> {
    let root = parse_xml_tree(ctx, text)?;
    from_node(ctx, &root)
}

/// FileStorage XML as a tree: an element with child elements is a mapping (or, when every
/// child is `<_>`, a sequence), an element with text is a scalar, or a sequence when the text
/// holds several whitespace-separated items (FileStorage writes sequences of numbers so);
/// `type_id="opencv-matrix"` and `type_id="opencv-nd-matrix"` become the `type_id` key, as in
/// JSON. A DTD (and so any entity beyond XML's five) is refused.
pub(super) fn parse_xml_tree(ctx: &Ctx, text: &str) -> Result<Node, CalibError> {
    let doc = roxmltree::Document::parse(text).map_err(|e| match e {
        // roxmltree places this one at the start; the problem is at the end.
        roxmltree::Error::UnclosedRootNode => ctx.at(
            text.lines().count().max(1),
            "not well-formed FileStorage XML: the file ends before </opencv_storage> \
             (truncated?)",
        ),
        roxmltree::Error::DtdDetected => ctx.at(
            text.find("<!DOCTYPE")
                .map_or(1, |i| 1 + text[..i].matches('\n').count()),
            "not well-formed FileStorage XML: a DTD (<!DOCTYPE ...>) is not part of a \
             FileStorage file, and its entities are not expanded",
        ),
        e => ctx.at(
            e.pos().row as usize,
            format!("not well-formed FileStorage XML: {e}"),
        ),
    })?;
    let root = doc.root_element();
    if root.tag_name().name() != "opencv_storage" {
        return Err(ctx.at(
            xml_line(&doc, root),
            format!(
                "expected <opencv_storage> as the root element, got <{}>",
                root.tag_name().name()
            ),
        ));
    }
    let mut node = xml_node(ctx, &doc, root, 0)?;
    if !matches!(node.value, Value::Dict(_)) {
        // An empty storage.
        node.value = Value::Dict(Vec::new());
    }
    Ok(node)
}

fn xml_line(doc: &roxmltree::Document, n: roxmltree::Node) -> usize {
    doc.text_pos_at(n.range().start).row as usize
}

fn xml_node(
    ctx: &Ctx,
    doc: &roxmltree::Document,
    el: roxmltree::Node,
    depth: usize,
) -> Result<Node, CalibError> {
    let line = xml_line(doc, el);
    if depth > MAX_YAML_DEPTH {
        return Err(ctx.at(
            line,
            format!("elements nested deeper than {MAX_YAML_DEPTH} levels"),
        ));
    }
    let name = el.tag_name().name();
    let children: Vec<roxmltree::Node> = el.children().filter(|c| c.is_element()).collect();
    let text: String = el
        .children()
        .filter(|c| c.is_text())
        .filter_map(|c| c.text())
        .collect();
    let type_id = el.attribute("type_id");
    if let Some(t) = type_id
        && t != "opencv-matrix"
        && t != "opencv-nd-matrix"
    {
        return Err(ctx.at(
            line,
            format!("<{name}>: expected type_id opencv-matrix or opencv-nd-matrix, got '{t}'"),
        ));
    }
    if !children.is_empty() {
        if !text.trim().is_empty() {
            return Err(ctx.at(
                line,
                format!("<{name}> holds both text and elements: expected one or the other"),
            ));
        }
        let items_named_ = children
            .iter()
            .filter(|c| c.tag_name().name() == "_")
            .count();
        if items_named_ == children.len() && type_id.is_none() {
            let items = children
                .iter()
                .map(|&c| xml_node(ctx, doc, c, depth + 1))
                .collect::<Result<_, _>>()?;
            return Ok(Node {
                line,
                value: Value::List(items),
            });
        }
        if items_named_ > 0 {
            return Err(ctx.at(
                line,
                format!("<{name}> mixes <_> sequence items with named elements"),
            ));
        }
        let mut items: Vec<(String, Node)> = Vec::with_capacity(children.len() + 1);
        if let Some(t) = type_id {
            items.push((
                "type_id".into(),
                Node {
                    line,
                    value: Value::Str(t.into()),
                },
            ));
        }
        for &c in &children {
            let key = c.tag_name().name();
            if items.iter().any(|(k, _)| k == key) {
                return Err(ctx.at(xml_line(doc, c), format!("duplicate key '{key}'")));
            }
            let mut child = xml_node(ctx, doc, c, depth + 1)?;
            // A matrix's data and sizes are sequences even when they hold one number.
            if type_id.is_some()
                && matches!(key, "data" | "sizes")
                && child.value.as_seq().is_none()
            {
                let one = std::mem::replace(&mut child.value, Value::None);
                child.value = Value::List(vec![Node {
                    line: child.line,
                    value: one,
                }]);
            }
            items.push((key.to_string(), child));
        }
        return Ok(Node {
            line,
            value: Value::Dict(items),
        });
    }
    if let Some(t) = type_id {
        return Err(ctx.at(
            line,
            format!("<{name}>: expected rows, cols (or sizes), dt and data elements in the {t}"),
        ));
    }
    // Scalars and sequences of scalars: whitespace-separated items, strings in double quotes.
    // Items' lines count from where the text starts (it may begin on the next line).
    let text_line = el
        .children()
        .find(|c| c.is_text())
        .map_or(line, |c| xml_line(doc, c));
    let mut items = Vec::new();
    let mut rest = text.as_str();
    let mut offset = 0usize;
    loop {
        let trimmed = rest.trim_start();
        offset += rest.len() - trimmed.len();
        rest = trimmed;
        if rest.is_empty() {
            break;
        }
        let len = if let Some(quoted) = rest.strip_prefix('"') {
            match quoted.find('"') {
                Some(i) => i + 2,
                None => {
                    return Err(ctx.at(line, format!("<{name}>: unterminated quoted string")));
                }
            }
        } else {
            rest.find(char::is_whitespace).unwrap_or(rest.len())
        };
        let item_line = text_line + text[..offset].bytes().filter(|&b| b == b'\n').count();
        items.push(scalar(ctx, &rest[..len], item_line)?);
        rest = &rest[len..];
        offset += len;
    }
    Ok(match items.len() {
        1 => items.pop().expect("one item"),
        _ => Node {
            line,
            value: Value::List(items),
        },
    })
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
