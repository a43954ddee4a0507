//! mrcal `.cameramodel` files: a Python-literal dict with keys `lensmodel` (legacy
//! `lens_model`, `distortion_model`), `intrinsics`, `extrinsics` (rt_cam_ref, docs/conventions.md
//! "Extrinsics"), `imagersize`, and optionally `valid_intrinsics_region`, `icam_intrinsics` and
//! `optimization_inputs` (opaque bytes, kept for a round trip).

use std::fmt::Write as _;
use std::path::Path;

use super::literal::{Node, Value};
use super::{Ctx, integers, numbers};
use crate::{CalibError, CameraModel, LensModel, RigidTransform};

/// Builds a camera from a parsed `.cameramodel` dict.
pub(super) fn from_node(ctx: &Ctx, root: &Node) -> Result<CameraModel, CalibError> {
    let Value::Dict(items) = &root.value else {
        return Err(ctx.at(
            root.line,
            format!("expected a dict, got {}", root.value.kind()),
        ));
    };
    let mut lens_key = None;
    for k in ["lensmodel", "lens_model", "distortion_model"] {
        if let Some((_, v)) = items.iter().find(|(key, _)| key == k) {
            if lens_key.is_some() {
                return Err(ctx.at(
                    v.line,
                    format!("'{k}' given besides another lens-model key"),
                ));
            }
            lens_key = Some((k, v));
        }
    }
    let Some((lens_key, lens_node)) = lens_key else {
        return Err(ctx.at(
            root.line,
            "missing key 'lensmodel': expected the lens model's name, e.g. 'LENSMODEL_OPENCV8'",
        ));
    };
    let Value::Str(name) = &lens_node.value else {
        return Err(ctx.at(
            lens_node.line,
            format!(
                "'{lens_key}': expected a string, got {}",
                lens_node.value.kind()
            ),
        ));
    };
    // Old mrcal spelled the models DISTORTION_*, DISTORTION_NONE being the pinhole.
    let name = match name.as_str() {
        "DISTORTION_NONE" => "LENSMODEL_PINHOLE".to_string(),
        n => match n.strip_prefix("DISTORTION_") {
            Some(rest) => format!("LENSMODEL_{rest}"),
            None => n.to_string(),
        },
    };
    let lens = LensModel::parse(&name).map_err(|_| {
        ctx.at(
            lens_node.line,
            format!(
                "unknown lens model '{name}': expected LENSMODEL_PINHOLE, OPENCV4, OPENCV5, OPENCV8, \
                 OPENCV12, STEREOGRAPHIC or SPLINED_STEREOGRAPHIC_order=2|3_Nx=.._Ny=.._fov_x_deg=.."
            ),
        )
    })?;

    let required = |key: &str, what: &str| {
        root.get(key)
            .ok_or_else(|| ctx.at(root.line, format!("missing key '{key}': expected {what}")))
    };
    let intr_node = required("intrinsics", "a list of numbers")?;
    let intrinsics = numbers(ctx, intr_node, "'intrinsics'")?;
    if intrinsics.len() != lens.num_intrinsics() {
        return Err(ctx.at(
            intr_node.line,
            format!(
                "'intrinsics': lens model {} takes {} intrinsics (fx fy cx cy and {} more), got {}",
                lens.name(),
                lens.num_intrinsics(),
                lens.num_intrinsics() - 4,
                intrinsics.len()
            ),
        ));
    }
    let ext_node = required("extrinsics", "6 numbers rt_cam_ref")?;
    let ext = numbers(ctx, ext_node, "'extrinsics'")?;
    let rt: [f64; 6] = ext.as_slice().try_into().map_err(|_| {
        ctx.at(
            ext_node.line,
            format!(
                "'extrinsics': expected 6 numbers (r then t), got {}",
                ext.len()
            ),
        )
    })?;
    let size_node = required("imagersize", "[width, height]")?;
    let size = integers(ctx, size_node, "'imagersize'")?;
    let imager_size = match size.as_slice() {
        [w, h] if (1..=u32::MAX as i64).contains(w) && (1..=u32::MAX as i64).contains(h) => {
            (*w as u32, *h as u32)
        }
        _ => {
            return Err(ctx.at(
                size_node.line,
                format!(
                    "'imagersize': expected two positive integers [width, height], got {size:?}"
                ),
            ));
        }
    };
    let mut cam = CameraModel::new(lens, intrinsics, RigidTransform::from_rt(rt), imager_size)
        .map_err(|e| ctx.at(intr_node.line, e.to_string()))?;

    if let Some(n) = root.get("valid_intrinsics_region") {
        cam.valid_intrinsics_region = match &n.value {
            Value::None => None,
            _ => {
                let rows = n.value.as_seq().ok_or_else(|| {
                    ctx.at(
                        n.line,
                        format!(
                            "'valid_intrinsics_region': expected a list of [x, y] points, got {}",
                            n.value.kind()
                        ),
                    )
                })?;
                let mut pts = Vec::with_capacity(rows.len());
                for r in rows {
                    let xy = numbers(ctx, r, "'valid_intrinsics_region'")?;
                    match xy.as_slice() {
                        [x, y] => pts.push([*x, *y]),
                        _ => {
                            return Err(ctx.at(
                                r.line,
                                format!(
                                    "'valid_intrinsics_region': expected [x, y], got {} numbers",
                                    xy.len()
                                ),
                            ));
                        }
                    }
                }
                Some(pts)
            }
        };
    }
    // `icam_intrinsics_optimization_inputs` is the older spelling mrcal still reads.
    if let Some(n) = root
        .get("icam_intrinsics")
        .or_else(|| root.get("icam_intrinsics_optimization_inputs"))
    {
        cam.icam_intrinsics = match n.value {
            Value::Int(i) => Some(i),
            Value::None => None,
            _ => {
                return Err(ctx.at(
                    n.line,
                    format!(
                        "'icam_intrinsics': expected an integer, got {}",
                        n.value.kind()
                    ),
                ));
            }
        };
    }
    if let Some(n) = root.get("optimization_inputs") {
        cam.optimization_inputs = match &n.value {
            Value::Bytes(b) => Some(b.clone()),
            Value::None => None,
            _ => {
                return Err(ctx.at(
                    n.line,
                    format!(
                        "'optimization_inputs': expected a bytes literal b'...', got {}",
                        n.value.kind()
                    ),
                ));
            }
        };
    }
    Ok(cam)
}

/// `{:?}` prints the shortest text that reads back to the same f64 (and valid Python).
fn push_numbers(out: &mut String, v: &[f64]) {
    out.push_str("[ ");
    for x in v {
        let _ = write!(out, "{x:?},");
        out.push(' ');
    }
    out.push(']');
}

/// Bytes as a Python bytes literal that reads back to exactly the same bytes.
fn push_bytes(out: &mut String, b: &[u8]) {
    out.push_str("b'");
    for &c in b {
        match c {
            b'\\' => out.push_str("\\\\"),
            b'\'' => out.push_str("\\'"),
            0x20..=0x7e => out.push(c as char),
            _ => {
                let _ = write!(out, "\\x{c:02x}");
            }
        }
    }
    out.push('\'');
}

/// The text `write_cameramodel` writes: mrcal's layout, full f64 precision.
pub fn to_string(cam: &CameraModel) -> String {
    let mut s = String::new();
    s.push_str("# generated by facesolve-calib\n{\n");
    let _ = writeln!(s, "    'lensmodel':  '{}',\n", cam.lens.name());
    s.push_str("    # intrinsics are fx,fy,cx,cy,distortion0,distortion1,....\n    'intrinsics': ");
    push_numbers(&mut s, &cam.intrinsics);
    s.push_str(",\n\n    # extrinsics are rt_fromref\n    'extrinsics': ");
    push_numbers(&mut s, &cam.rt_cam_ref.to_rt_exact());
    let _ = write!(
        s,
        ",\n\n    'imagersize': [ {}, {}, ],\n",
        cam.imager_size.0, cam.imager_size.1
    );
    if let Some(region) = &cam.valid_intrinsics_region {
        s.push_str("\n    'valid_intrinsics_region': [\n");
        for p in region {
            s.push_str("        ");
            push_numbers(&mut s, p);
            s.push_str(",\n");
        }
        s.push_str("    ],\n");
    }
    if let Some(i) = cam.icam_intrinsics {
        let _ = write!(s, "\n    'icam_intrinsics': {i},\n");
    }
    if let Some(b) = &cam.optimization_inputs {
        s.push_str("\n    'optimization_inputs': ");
        push_bytes(&mut s, b);
        s.push_str(",\n");
    }
    s.push_str("}\n");
    s
}

pub(super) fn write(path: &Path, cam: &CameraModel) -> Result<(), CalibError> {
    if let Some(bad) = cam.intrinsics.iter().find(|v| !v.is_finite()) {
        return Err(CalibError::Invalid(format!(
            "{}: refusing to write intrinsic {bad}: not finite",
            path.display()
        )));
    }
    if cam.intrinsics.len() != cam.lens.num_intrinsics() {
        return Err(CalibError::IntrinsicsCount {
            model: cam.lens.name(),
            expected: cam.lens.num_intrinsics(),
            got: cam.intrinsics.len(),
        });
    }
    std::fs::write(path, to_string(cam)).map_err(|source| CalibError::Io {
        path: path.to_path_buf(),
        source,
    })
}
