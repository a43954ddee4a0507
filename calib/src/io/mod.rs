//! Reading and writing camera files: mrcal `.cameramodel` (a Python-literal dict) and OpenCV
//! `cv::FileStorage` camera files (YAML, JSON or XML). Every error names the file, the line and what
//! was expected (`CalibError::Parse`); nothing here panics on bad input.

pub mod cameramodel;
pub mod literal;
pub mod opencv;

use std::path::{Path, PathBuf};

use crate::{CalibError, CameraModel};
use literal::{Node, Value};

/// Where errors point: the file being read.
pub(crate) struct Ctx {
    pub path: PathBuf,
}

impl Ctx {
    pub fn at(&self, line: usize, message: impl Into<String>) -> CalibError {
        CalibError::Parse {
            path: self.path.clone(),
            line,
            message: message.into(),
        }
    }
}

/// A list node of numbers (ints read as floats). `what` names the list in errors, e.g.
/// `'intrinsics'`; both readers word their errors through this one function.
pub(crate) fn numbers(ctx: &Ctx, n: &Node, what: &str) -> Result<Vec<f64>, CalibError> {
    list(ctx, n, what, ("numbers", "a number"), |v| v.as_f64())
}

/// A list node of integers (a float is an error).
pub(crate) fn integers(ctx: &Ctx, n: &Node, what: &str) -> Result<Vec<i64>, CalibError> {
    list(ctx, n, what, ("integers", "an integer"), |v| match v {
        Value::Int(i) => Some(*i),
        _ => None,
    })
}

/// `kind`: the plural and the singular of an item, for the error messages.
fn list<T>(
    ctx: &Ctx,
    n: &Node,
    what: &str,
    (items_of, an_item): (&str, &str),
    item: impl Fn(&Value) -> Option<T>,
) -> Result<Vec<T>, CalibError> {
    let items = n.value.as_seq().ok_or_else(|| {
        ctx.at(
            n.line,
            format!(
                "{what}: expected a list of {items_of}, got {}",
                n.value.kind()
            ),
        )
    })?;
    (items.iter().enumerate())
        .map(|(i, it)| {
            item(&it.value).ok_or_else(|| {
                ctx.at(
                    it.line,
                    format!(
                        "{what} item {i}: expected {an_item}, got {}",
                        it.value.kind()
                    ),
                )
            })
        })
        .collect()
}

/// The formats `read_camera_file` recognises.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CameraFileFormat {
    MrcalCameramodel,
    OpenCvYaml,
    OpenCvJson,
    OpenCvXml,
}

/// Reads a camera file of any supported format, deciding by content: `%YAML` (or a YAML
/// `key:` line) is OpenCV FileStorage YAML; `<` is FileStorage XML; a `{` dict with
/// `camera_matrix` is FileStorage JSON; any other dict is an mrcal `.cameramodel`.
pub fn read_camera_file(path: &Path) -> Result<CameraModel, CalibError> {
    let bytes = std::fs::read(path).map_err(|source| CalibError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let text = decode_text(bytes).map_err(|message| {
        let line = message
            .split_once("at line ")
            .and_then(|(_, r)| r.split(',').next()?.parse().ok())
            .unwrap_or(1);
        CalibError::Parse {
            path: path.to_path_buf(),
            line,
            message: format!(
                "file is {message}; expected an mrcal .cameramodel or an OpenCV FileStorage \
                 YAML/JSON/XML camera file"
            ),
        }
    })?;
    let text = text.as_str();
    parse_camera_str(text, path).map(|(cam, _)| cam)
}

/// Reads a text file that must be UTF-8 (an optional byte-order mark is dropped). A file that is
/// not is an `InvalidData` error that says what it is instead (UTF-16, or where the first
/// invalid byte is), for every facesolve reader of text files.
pub fn read_text(path: &Path) -> std::io::Result<String> {
    let bytes = std::fs::read(path)?;
    decode_text(bytes).map_err(|m| std::io::Error::new(std::io::ErrorKind::InvalidData, m))
}

/// The UTF-8 text of `bytes`, or what is wrong with it (see [`read_text`]).
pub fn decode_text(bytes: Vec<u8>) -> Result<String, String> {
    if bytes.starts_with(&[0xff, 0xfe]) || bytes.starts_with(&[0xfe, 0xff]) {
        return Err(
            "not UTF-8 text: it starts with a UTF-16 byte-order mark; save it as UTF-8".into(),
        );
    }
    match String::from_utf8(bytes) {
        Ok(s) => Ok(match s.strip_prefix('\u{feff}') {
            Some(rest) => rest.to_string(),
            None => s,
        }),
        Err(e) => {
            let b = e.as_bytes();
            let at = e.utf8_error().valid_up_to();
            let line = 1 + b[..at].iter().filter(|&&c| c == b'\n').count();
            let column = 1 + at
                - b[..at]
                    .iter()
                    .rposition(|&c| c == b'\n')
                    .map_or(0, |i| i + 1);
            Err(format!(
                "not UTF-8 text: byte 0x{:02x} at line {line}, column {column}; save it as UTF-8",
                b[at]
            ))
        }
    }
}

/// Parses camera-file text of any supported format (see [`read_camera_file`]); `path` only names
/// the source in errors.
pub fn parse_camera_str(
    text: &str,
    path: &Path,
) -> Result<(CameraModel, CameraFileFormat), CalibError> {
    let text = strip_bom(text);
    let ctx = Ctx {
        path: path.to_path_buf(),
    };
    let first = first_significant(text);
    if first.starts_with('%') || (!first.starts_with('{') && looks_like_yaml(first)) {
        return opencv::parse_yaml(&ctx, text).map(|c| (c, CameraFileFormat::OpenCvYaml));
    }
    if first.starts_with('<') {
        return opencv::parse_xml(&ctx, text).map(|c| (c, CameraFileFormat::OpenCvXml));
    }
    let root = literal::parse(text).map_err(|e| ctx.at(e.line, e.message))?;
    if root.get("camera_matrix").is_some() {
        opencv::from_node(&ctx, &root).map(|c| (c, CameraFileFormat::OpenCvJson))
    } else {
        cameramodel::from_node(&ctx, &root).map(|c| (c, CameraFileFormat::MrcalCameramodel))
    }
}

/// Parses the text of an mrcal `.cameramodel`; `path` only names the source in errors.
pub fn parse_cameramodel_str(text: &str, path: &Path) -> Result<CameraModel, CalibError> {
    let text = strip_bom(text);
    let ctx = Ctx {
        path: path.to_path_buf(),
    };
    let root = literal::parse(text).map_err(|e| ctx.at(e.line, e.message))?;
    cameramodel::from_node(&ctx, &root)
}

/// Parses the text of an OpenCV FileStorage camera file, YAML, JSON or XML.
pub fn parse_opencv_str(text: &str, path: &Path) -> Result<CameraModel, CalibError> {
    let text = strip_bom(text);
    let ctx = Ctx {
        path: path.to_path_buf(),
    };
    let first = first_significant(text);
    if first.starts_with('<') {
        opencv::parse_xml(&ctx, text)
    } else if first.starts_with('{') {
        let root = literal::parse(text).map_err(|e| ctx.at(e.line, e.message))?;
        opencv::from_node(&ctx, &root)
    } else {
        opencv::parse_yaml(&ctx, text)
    }
}

/// Writes an mrcal `.cameramodel` that mrcal reads, with every number at full f64 precision so
/// that reading it back gives the same intrinsics bit for bit.
pub fn write_cameramodel(path: &Path, cam: &CameraModel) -> Result<(), CalibError> {
    cameramodel::write(path, cam)
}

/// Editors on Windows may start a file with a byte-order mark.
fn strip_bom(text: &str) -> &str {
    text.strip_prefix('\u{feff}').unwrap_or(text)
}

/// The text from the first line that is neither blank nor a `#` comment.
fn first_significant(text: &str) -> &str {
    let mut rest = text;
    loop {
        let t = rest.trim_start();
        if let Some(after) = t.strip_prefix('#') {
            rest = after.split_once('\n').map_or("", |(_, r)| r);
        } else {
            return t;
        }
    }
}

fn looks_like_yaml(first: &str) -> bool {
    let line = first.lines().next().unwrap_or("");
    line.starts_with("---")
        || line.split_once(':').is_some_and(|(k, _)| {
            !k.is_empty() && k.chars().all(|c| c.is_alphanumeric() || c == '_')
        })
}
