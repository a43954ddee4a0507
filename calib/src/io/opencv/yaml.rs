//! The YAML subset `cv::FileStorage` writes (block mappings, `!!` tags, flow sequences spanning
//! lines, plain and quoted scalars), parsed into the literal parser's tree; anything else is an
//! error, never a guess. What the tree means as a camera is [`super::from_node`]'s business.

use super::{MAX_DEPTH, from_node};
use crate::io::Ctx;
use crate::io::literal::{self, Node, Value};
use crate::{CalibError, CameraModel};

struct Line<'a> {
    no: usize,
    indent: usize,
    text: &'a str,
}

/// Parses FileStorage YAML into the same tree the literal parser builds, then reads the camera.
pub(in crate::io) fn parse_yaml(ctx: &Ctx, text: &str) -> Result<CameraModel, CalibError> {
    let root = parse_yaml_tree(ctx, text)?;
    from_node(ctx, &root)
}

pub(in crate::io) fn parse_yaml_tree(ctx: &Ctx, text: &str) -> Result<Node, CalibError> {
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
    if depth > MAX_DEPTH {
        return Err(ctx.at(
            start_line,
            format!("mappings nested deeper than {MAX_DEPTH} levels"),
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

/// One scalar as FileStorage writes it (plain or quoted; the XML reader uses it per item).
pub(super) fn scalar(ctx: &Ctx, s: &str, line: usize) -> Result<Node, CalibError> {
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
