//! What a solve run leaves next to its track (docs/report.md, "Run directory"): per-frame
//! records `RUN/frames/NNNN.json` (a `failure` field on frames the solver gave up on, an
//! `infilled` flag on frames the temporal stage filled in) and overlay pictures
//! `RUN/overlays/CAM/NNNN.png` (the render over the plate, with landmark lines). Both are
//! optional: a track without a run directory is reported without them.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use super::ReportError;

/// The frame records of a run.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FrameRecords {
    pub dir: PathBuf,
    /// Number of record files read.
    pub count: usize,
    /// The record files, in name order.
    pub files: Vec<PathBuf>,
    /// Failed frames and what the record says about the failure.
    pub failed: BTreeMap<i64, String>,
    pub infilled: Vec<i64>,
}

/// The frame number a file name like `0012.png` or `frame.0012.json` carries: the last run of
/// digits in its stem.
pub fn frame_of(path: &Path) -> Option<i64> {
    let stem = path.file_stem()?.to_str()?;
    let end = stem.rfind(|c: char| c.is_ascii_digit())? + 1;
    let start = stem[..end]
        .rfind(|c: char| !c.is_ascii_digit())
        .map_or(0, |i| i + 1);
    let negative = stem[..start].ends_with('-') && start == 1;
    let n: i64 = stem[start..end].parse().ok()?;
    Some(if negative { -n } else { n })
}

fn sorted_entries(dir: &Path) -> Result<Vec<PathBuf>, ReportError> {
    let read = std::fs::read_dir(dir).map_err(|source| ReportError::Read {
        path: dir.to_path_buf(),
        source,
    })?;
    let mut out = Vec::new();
    for e in read {
        let e = e.map_err(|source| ReportError::Read {
            path: dir.to_path_buf(),
            source,
        })?;
        out.push(e.path());
    }
    out.sort();
    Ok(out)
}

/// Reads `run/frames/*.json` if the directory exists. A record that is not JSON, or whose
/// frame number cannot be told, is an error naming the file.
pub fn read_frame_records(run: &Path) -> Result<Option<FrameRecords>, ReportError> {
    let dir = run.join("frames");
    if !dir.is_dir() {
        return Ok(None);
    }
    let mut rec = FrameRecords {
        dir: dir.clone(),
        ..Default::default()
    };
    for path in sorted_entries(&dir)? {
        if path.extension().and_then(|e| e.to_str()) != Some("json") {
            continue;
        }
        let text = std::fs::read_to_string(&path).map_err(|source| ReportError::Read {
            path: path.clone(),
            source,
        })?;
        let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| ReportError::Line {
            path: path.clone(),
            line: e.line(),
            message: format!("column {}: {e}", e.column()),
        })?;
        let frame = match v.get("frame") {
            Some(f) => f.as_i64().ok_or_else(|| ReportError::Format {
                path: path.clone(),
                message: format!("\"frame\" is {f}, not an integer"),
            })?,
            None => frame_of(&path).ok_or_else(|| ReportError::Format {
                path: path.clone(),
                message: "no \"frame\" key and no frame number in the file name".into(),
            })?,
        };
        rec.count += 1;
        rec.files.push(path.clone());
        match v.get("failure") {
            None | Some(serde_json::Value::Null) | Some(serde_json::Value::Bool(false)) => {}
            Some(serde_json::Value::String(s)) => {
                rec.failed.insert(frame, s.clone());
            }
            Some(other) => {
                rec.failed.insert(frame, other.to_string());
            }
        }
        if v.get("infilled").and_then(|b| b.as_bool()) == Some(true) {
            rec.infilled.push(frame);
        }
    }
    Ok(Some(rec))
}

/// One camera's overlay pictures, by frame.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraOverlays {
    pub camera: String,
    pub frames: Vec<(i64, PathBuf)>,
}

/// The overlay PNGs under `run/overlays/CAM/`, cameras and frames in order; empty when there is
/// no overlays directory. Files without a frame number in their name are skipped.
pub fn find_overlays(run: &Path) -> Result<Vec<CameraOverlays>, ReportError> {
    let dir = run.join("overlays");
    if !dir.is_dir() {
        return Ok(Vec::new());
    }
    let mut out = Vec::new();
    for cam_dir in sorted_entries(&dir)? {
        if !cam_dir.is_dir() {
            continue;
        }
        let mut frames: Vec<(i64, PathBuf)> = sorted_entries(&cam_dir)?
            .into_iter()
            .filter(|p| {
                p.extension()
                    .and_then(|e| e.to_str())
                    .is_some_and(|e| e.eq_ignore_ascii_case("png"))
            })
            .filter_map(|p| Some((frame_of(&p)?, p)))
            .collect();
        frames.sort();
        if !frames.is_empty() {
            out.push(CameraOverlays {
                camera: cam_dir
                    .file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_default(),
                frames,
            });
        }
    }
    Ok(out)
}

/// A PNG thumbnail `width` pixels wide (never enlarged): `(png bytes, width, height)`.
pub fn thumbnail(path: &Path, width: u32) -> Result<(Vec<u8>, u32, u32), ReportError> {
    let img = image::open(path).map_err(|e| ReportError::Format {
        path: path.to_path_buf(),
        message: format!("cannot read the overlay picture: {e}"),
    })?;
    let img = if img.width() > width {
        let h = ((img.height() as f64) * width as f64 / img.width() as f64)
            .round()
            .max(1.0) as u32;
        img.resize_exact(width, h, image::imageops::FilterType::Triangle)
    } else {
        img
    };
    let rgb = img.to_rgb8();
    let png = super::plot::png_bytes(&rgb).map_err(|message| ReportError::Write {
        path: path.to_path_buf(),
        message,
    })?;
    Ok((png, rgb.width(), rgb.height()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_numbers_from_file_names() {
        assert_eq!(frame_of(Path::new("a/0012.png")), Some(12));
        assert_eq!(frame_of(Path::new("frame.0007.json")), Some(7));
        assert_eq!(frame_of(Path::new("cam0_v2_0031.png")), Some(31));
        assert_eq!(frame_of(Path::new("-3.json")), Some(-3));
        assert_eq!(frame_of(Path::new("notes.json")), None);
    }

    #[test]
    fn records_failures_infill_and_absence() {
        let run = tempfile::tempdir().unwrap();
        assert_eq!(read_frame_records(run.path()).unwrap(), None);
        assert!(find_overlays(run.path()).unwrap().is_empty());
        let frames = run.path().join("frames");
        std::fs::create_dir(&frames).unwrap();
        std::fs::write(frames.join("0001.json"), r#"{"failure": null}"#).unwrap();
        std::fs::write(
            frames.join("0002.json"),
            r#"{"failure": "no face detected"}"#,
        )
        .unwrap();
        std::fs::write(
            frames.join("0003.json"),
            r#"{"frame": 30, "failure": {"stage": "rigid"}, "infilled": true}"#,
        )
        .unwrap();
        std::fs::write(frames.join("README.txt"), "not a record").unwrap();
        let r = read_frame_records(run.path()).unwrap().unwrap();
        assert_eq!(r.count, 3);
        assert_eq!(
            r.failed.get(&2).map(String::as_str),
            Some("no face detected")
        );
        assert_eq!(
            r.failed.get(&30).map(String::as_str),
            Some(r#"{"stage":"rigid"}"#)
        );
        assert_eq!(r.infilled, vec![30]);
        std::fs::write(frames.join("0004.json"), "{\"failure\": ").unwrap();
        let e = read_frame_records(run.path()).unwrap_err().to_string();
        assert!(e.contains("0004.json") && e.contains("line 1"), "{e}");
    }

    #[test]
    fn overlays_by_camera_and_frame_with_thumbnails() {
        let run = tempfile::tempdir().unwrap();
        for (cam, f) in [("cam1", 2), ("cam0", 10), ("cam0", 9)] {
            let d = run.path().join("overlays").join(cam);
            std::fs::create_dir_all(&d).unwrap();
            image::RgbImage::from_pixel(400, 300, image::Rgb([200, 10, 10]))
                .save(d.join(format!("{f:04}.png")))
                .unwrap();
        }
        let o = find_overlays(run.path()).unwrap();
        assert_eq!(o.len(), 2);
        assert_eq!(o[0].camera, "cam0");
        assert_eq!(
            o[0].frames.iter().map(|f| f.0).collect::<Vec<_>>(),
            vec![9, 10]
        );
        let (png, w, h) = thumbnail(&o[0].frames[0].1, 200).unwrap();
        assert_eq!((w, h), (200, 150));
        let back = image::load_from_memory(&png).unwrap();
        assert_eq!(back.width(), 200);
        let bad = run.path().join("overlays/cam0/0011.png");
        std::fs::write(&bad, b"not a png").unwrap();
        let e = thumbnail(&bad, 200).unwrap_err().to_string();
        assert!(e.contains("0011.png"), "{e}");
    }
}
