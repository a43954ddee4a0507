//! FileStorage XML (`<opencv_storage>`, what OpenCV's calibration sample writes for a `.xml`
//! name), parsed by roxmltree into the same tree the YAML and JSON readers build.

use super::yaml::scalar;
use super::{MAX_DEPTH, from_node};
use crate::io::Ctx;
use crate::io::literal::{Node, Value};
use crate::{CalibError, CameraModel};

/// Parses FileStorage XML, then reads the camera.
pub(in crate::io) fn parse_xml(ctx: &Ctx, text: &str) -> Result<CameraModel, CalibError> {
    let root = parse_xml_tree(ctx, text)?;
    from_node(ctx, &root)
}

/// FileStorage XML as a tree: an element with child elements is a mapping (or, when every
/// child is `<_>`, a sequence), an element with text is a scalar, or a sequence when the text
/// holds several whitespace-separated items (FileStorage writes sequences of numbers so);
/// `type_id="opencv-matrix"` and `type_id="opencv-nd-matrix"` become the `type_id` key, as in
/// JSON. A DTD (and so any entity beyond XML's five) is refused.
pub(in crate::io) fn parse_xml_tree(ctx: &Ctx, text: &str) -> Result<Node, CalibError> {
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
    if depth > MAX_DEPTH {
        return Err(ctx.at(
            line,
            format!("elements nested deeper than {MAX_DEPTH} levels"),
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
