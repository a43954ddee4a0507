//! Head tracks: per-frame rigid head pose in the reference camera's frame, optionally jaw,
//! blendshape weights and occlusion flags. Formats: docs/shoot.md; units, axes and rotation order:
//! docs/conventions.md, "Synthetic shoots" (the `.chan` is metres and degrees, `R = Rz Ry Rx`).
//!
//! The one home of the Nuke `.chan` and `matchmove.json` readers and writers: `facesolve report`
//! reads them here, and `facesolve-synthetic` writes its ground truth through them.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use super::ReportError;
use crate::rig::{EulerXyz, JawPose, Pose};

/// One frame of a track.
#[derive(Clone, Debug, PartialEq)]
pub struct TrackFrame {
    /// Head (rig frame) in the reference frame: `x_ref = R x_rig + t`.
    pub pose: Pose,
    pub jaw: Option<JawPose>,
    /// Blendshape weights by name, in the file's order.
    pub weights: Option<Vec<(String, f64)>>,
    /// A hand hides the lower face (`matchmove.json`); `None` when the format has no such flag.
    pub occluded: Option<bool>,
    /// The frame is part of a fast head turn (`matchmove.json`'s `fast_turn`).
    pub fast_turn: Option<bool>,
    /// The frame is lit by the changed light (`matchmove.json`'s `relit`).
    pub relit: Option<bool>,
}

impl TrackFrame {
    /// A frame with only a head pose, as a `.chan` holds it.
    pub fn pose_only(pose: Pose) -> Self {
        Self {
            pose,
            jaw: None,
            weights: None,
            occluded: None,
            fast_turn: None,
            relit: None,
        }
    }
}

/// A head track, frames in increasing order.
#[derive(Clone, Debug, PartialEq)]
pub struct Track {
    pub source: PathBuf,
    pub frames: BTreeMap<i64, TrackFrame>,
}

/// The order a `.chan`'s Euler angles apply in, first letter first (Nuke's rotation-order
/// knob): `Xyz` is `R = Rz Ry Rx`, facesolve's own (docs/conventions.md, "Synthetic shoots");
/// `Zxy`, Nuke's default for cameras and axes, is `R = Ry Rx Rz`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum RotationOrder {
    #[default]
    Xyz,
    Xzy,
    Yxz,
    Yzx,
    Zxy,
    Zyx,
}

impl RotationOrder {
    /// The rotation of angles `(rx, ry, rz)` (radians) applied in this order.
    pub fn euler(self, rx: f64, ry: f64, rz: f64) -> EulerXyz {
        let axes = match self {
            // Exact: the same three numbers, no round trip through a matrix.
            RotationOrder::Xyz => return EulerXyz::new(rx, ry, rz),
            RotationOrder::Xzy => [0, 2, 1],
            RotationOrder::Yxz => [1, 0, 2],
            RotationOrder::Yzx => [1, 2, 0],
            RotationOrder::Zxy => [2, 0, 1],
            RotationOrder::Zyx => [2, 1, 0],
        };
        let angles = [rx, ry, rz];
        let m = axes.iter().fold(nalgebra::Matrix3::identity(), |m, &k| {
            let axis = nalgebra::Unit::new_unchecked(Vector3::ith(k, 1.0));
            nalgebra::Rotation3::from_axis_angle(&axis, angles[k]).into_inner() * m
        });
        EulerXyz::from_matrix(&m)
    }
}

impl Track {
    /// Reads a `.chan` or a `.json` track, chosen by the file extension.
    pub fn read(path: &Path) -> Result<Self, ReportError> {
        Self::read_with(path, RotationOrder::Xyz)
    }

    /// As `read`, with the rotation order of a `.chan` (a `.json` is always `Xyz`).
    pub fn read_with(path: &Path, chan_order: RotationOrder) -> Result<Self, ReportError> {
        match path.extension().and_then(|e| e.to_str()) {
            Some(e) if e.eq_ignore_ascii_case("chan") => {
                parse_chan_with(&read_text(path)?, path, chan_order)
            }
            Some(e) if e.eq_ignore_ascii_case("json") => read_json(path),
            _ => Err(ReportError::Format {
                path: path.to_path_buf(),
                message: "unknown track format: expected a Nuke .chan or a matchmove .json".into(),
            }),
        }
    }

    /// Whether any frame carries an occlusion flag.
    pub fn has_occlusion(&self) -> bool {
        self.frames.values().any(|f| f.occluded.is_some())
    }
}

fn read_text(path: &Path) -> Result<String, ReportError> {
    crate::calib::read_text(path).map_err(|source| ReportError::Read {
        path: path.to_path_buf(),
        source,
    })
}

/// Parses a Nuke `.chan`: one line per frame, `frame tx ty tz rx ry rz`, metres and degrees.
/// Blank lines and lines starting with `#` are skipped.
pub fn parse_chan(text: &str, path: &Path) -> Result<Track, ReportError> {
    parse_chan_with(text, path, RotationOrder::Xyz)
}

/// As `parse_chan`, with the file's rotation order.
pub fn parse_chan_with(
    text: &str,
    path: &Path,
    order: RotationOrder,
) -> Result<Track, ReportError> {
    let mut frames = BTreeMap::new();
    for (n, line) in text.lines().enumerate() {
        let line_err = |message: String| ReportError::Line {
            path: path.to_path_buf(),
            line: n + 1,
            message,
        };
        let trimmed = line.trim();
        if trimmed.is_empty() || trimmed.starts_with('#') {
            continue;
        }
        let fields: Vec<&str> = trimmed.split_whitespace().collect();
        if fields.len() != 7 {
            return Err(line_err(format!(
                "expected 7 columns `frame tx ty tz rx ry rz`, found {}",
                fields.len()
            )));
        }
        let mut v = [0.0; 7];
        for (k, (slot, field)) in v.iter_mut().zip(&fields).enumerate() {
            *slot = field
                .parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .ok_or_else(|| line_err(format!("column {}: '{field}' is not a number", k + 1)))?;
        }
        if v[0].fract() != 0.0 || v[0].abs() > 1e15 {
            return Err(line_err(format!("frame '{}' is not an integer", fields[0])));
        }
        let frame = v[0] as i64;
        let pose = Pose {
            rotation: order.euler(v[4].to_radians(), v[5].to_radians(), v[6].to_radians()),
            translation: Vector3::new(v[1], v[2], v[3]),
        };
        if frames.insert(frame, TrackFrame::pose_only(pose)).is_some() {
            return Err(line_err(format!("frame {frame} appears twice")));
        }
    }
    if frames.is_empty() {
        return Err(ReportError::Format {
            path: path.to_path_buf(),
            message: "no frames".into(),
        });
    }
    Ok(Track {
        source: path.to_path_buf(),
        frames,
    })
}

pub fn read_chan(path: &Path) -> Result<Track, ReportError> {
    parse_chan(&read_text(path)?, path)
}

/// How a `.chan` writer prints its numbers.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum ChanNumbers {
    /// Shortest round-trip form: reading the file back gives the same numbers bit for bit.
    #[default]
    Shortest,
    /// A fixed number of decimals (the synthetic shoots' ground truth uses 9).
    Decimals(usize),
}

/// The `.chan` text of a track: metres and degrees, shortest round-trip numbers.
pub fn chan_text(track: &Track) -> String {
    chan_text_with(track, ChanNumbers::Shortest)
}

/// The `.chan` text of a track, numbers printed as `numbers` says.
pub fn chan_text_with(track: &Track, numbers: ChanNumbers) -> String {
    let mut s = String::new();
    for (frame, f) in &track.frames {
        let r = f.pose.rotation.as_array().map(f64::to_degrees);
        let t = f.pose.translation;
        let row = [t.x, t.y, t.z, r[0], r[1], r[2]];
        write!(s, "{frame}").expect("writing to a String");
        for v in row {
            match numbers {
                ChanNumbers::Shortest => write!(s, " {v}"),
                ChanNumbers::Decimals(d) => write!(s, " {v:.d$}"),
            }
            .expect("writing to a String");
        }
        s.push('\n');
    }
    s
}

pub fn write_chan(path: &Path, track: &Track) -> Result<(), ReportError> {
    write_chan_with(path, track, ChanNumbers::Shortest)
}

pub fn write_chan_with(
    path: &Path,
    track: &Track,
    numbers: ChanNumbers,
) -> Result<(), ReportError> {
    write_text(path, &chan_text_with(track, numbers))
}

fn write_text(path: &Path, text: &str) -> Result<(), ReportError> {
    std::fs::write(path, text).map_err(|e| ReportError::Write {
        path: path.to_path_buf(),
        message: e.to_string(),
    })
}

/// A `matchmove.json` (docs/shoot.md): the track, and the shoot's frame rate, reference camera
/// and rig where the file names them.
#[derive(Clone, Debug, PartialEq)]
pub struct Matchmove {
    pub fps: Option<f64>,
    pub reference_camera: Option<String>,
    /// The rig the parameters drive (a `Rig::load` spec).
    pub rig: Option<String>,
    pub track: Track,
}

impl Matchmove {
    pub fn read(path: &Path) -> Result<Self, ReportError> {
        parse_matchmove(&read_text(path)?, path)
    }

    /// The file's text: pretty-printed, numbers in shortest round-trip form, no trailing newline
    /// (the synthetic shoots' bytes are pinned by their determinism test).
    pub fn json_text(&self) -> String {
        let file = JsonFile {
            fps: self.fps,
            reference_camera: self.reference_camera.clone(),
            rig: self.rig.clone(),
            frames: (self.track.frames.iter())
                .map(|(frame, f)| JsonFrame {
                    frame: *frame,
                    rotation_xyz_rad: f.pose.rotation.as_array(),
                    translation_m: f.pose.translation.into(),
                    jaw: f.jaw.map(|j| JsonJaw {
                        rotation_xyz_rad: j.rotation.as_array(),
                        translation_m: j.translation.into(),
                    }),
                    weights: f.weights.clone(),
                    occluded: f.occluded,
                    fast_turn: f.fast_turn,
                    relit: f.relit,
                })
                .collect(),
        };
        serde_json::to_string_pretty(&file).expect("a track serialises")
    }

    pub fn write(&self, path: &Path) -> Result<(), ReportError> {
        write_text(path, &self.json_text())
    }
}

// docs/shoot.md's `matchmove.json`; any other key is an error (a typo such as `ocluded` must
// not silently drop a field). Field order is the file's key order.
#[derive(Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
struct JsonFile {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    fps: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    reference_camera: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    rig: Option<String>,
    frames: Vec<JsonFrame>,
}

#[derive(Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
struct JsonFrame {
    frame: i64,
    rotation_xyz_rad: [f64; 3],
    translation_m: [f64; 3],
    #[serde(default, skip_serializing_if = "Option::is_none")]
    jaw: Option<JsonJaw>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    weights: Option<Vec<(String, f64)>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    occluded: Option<bool>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    fast_turn: Option<bool>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    relit: Option<bool>,
}

#[derive(Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
struct JsonJaw {
    rotation_xyz_rad: [f64; 3],
    translation_m: [f64; 3],
}

/// Parses a `matchmove.json` (docs/shoot.md): radians and metres.
pub fn parse_json(text: &str, path: &Path) -> Result<Track, ReportError> {
    Ok(parse_matchmove(text, path)?.track)
}

/// As `parse_json`, keeping the file's frame rate, reference camera and rig.
pub fn parse_matchmove(text: &str, path: &Path) -> Result<Matchmove, ReportError> {
    let file: JsonFile = serde_json::from_str(text).map_err(|e| ReportError::Line {
        path: path.to_path_buf(),
        line: e.line(),
        message: format!("column {}: {e}", e.column()),
    })?;
    let bad = |message: String| ReportError::Format {
        path: path.to_path_buf(),
        message,
    };
    let mut frames = BTreeMap::new();
    for (i, f) in file.frames.into_iter().enumerate() {
        let finite = f
            .rotation_xyz_rad
            .iter()
            .chain(&f.translation_m)
            .all(|x| x.is_finite());
        if !finite {
            return Err(bad(format!(
                "frames[{i}] (frame {}): non-finite pose",
                f.frame
            )));
        }
        let entry = TrackFrame {
            pose: Pose {
                rotation: EulerXyz::from_array(f.rotation_xyz_rad),
                translation: Vector3::from(f.translation_m),
            },
            jaw: f.jaw.map(|j| JawPose {
                rotation: EulerXyz::from_array(j.rotation_xyz_rad),
                translation: Vector3::from(j.translation_m),
            }),
            weights: f.weights,
            occluded: f.occluded,
            fast_turn: f.fast_turn,
            relit: f.relit,
        };
        if frames.insert(f.frame, entry).is_some() {
            return Err(bad(format!("frames[{i}]: frame {} appears twice", f.frame)));
        }
    }
    if frames.is_empty() {
        return Err(bad("no frames".into()));
    }
    Ok(Matchmove {
        fps: file.fps,
        reference_camera: file.reference_camera,
        rig: file.rig,
        track: Track {
            source: path.to_path_buf(),
            frames,
        },
    })
}

pub fn read_json(path: &Path) -> Result<Track, ReportError> {
    parse_json(&read_text(path)?, path)
}

/// A track as `matchmove.json`'s `frames` (docs/shoot.md), the fields it has; numbers in
/// shortest round-trip form, so `parse_json` gives back the same poses bit for bit.
pub fn json_text(track: &Track) -> String {
    let file = Matchmove {
        fps: None,
        reference_camera: None,
        rig: None,
        track: track.clone(),
    };
    file.json_text() + "\n"
}

pub fn write_json(path: &Path, track: &Track) -> Result<(), ReportError> {
    write_text(path, &json_text(track))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p() -> PathBuf {
        PathBuf::from("shot/head.chan")
    }

    #[test]
    fn chan_round_trips() {
        let text =
            "# comment\n1 0.01 -0.02 0.9 181.5 -12.25 3\n\n2 0.0125 -0.02 0.91 182 -11 2.5\n";
        let t = parse_chan(text, &p()).unwrap();
        assert_eq!(t.frames.len(), 2);
        let f1 = &t.frames[&1].pose;
        assert_eq!(f1.translation, Vector3::new(0.01, -0.02, 0.9));
        assert!((f1.rotation.x - 181.5f64.to_radians()).abs() < 1e-15);
        assert!((f1.rotation.y + 12.25f64.to_radians()).abs() < 1e-15);
        let back = parse_chan(&chan_text(&t), &p()).unwrap();
        for (a, b) in t.frames.values().zip(back.frames.values()) {
            assert_eq!(a.pose.translation, b.pose.translation);
            for (x, y) in a
                .pose
                .rotation
                .as_array()
                .iter()
                .zip(b.pose.rotation.as_array())
            {
                assert!((x - y).abs() < 1e-14, "{x} {y}");
            }
        }
    }

    #[test]
    fn rotation_orders_compose_first_letter_first() {
        let (x, y, z) = (0.3, -0.2, 0.5);
        let rx = EulerXyz::new(x, 0.0, 0.0).matrix();
        let ry = EulerXyz::new(0.0, y, 0.0).matrix();
        let rz = EulerXyz::new(0.0, 0.0, z).matrix();
        let cases = [
            (RotationOrder::Xyz, rz * ry * rx),
            (RotationOrder::Xzy, ry * rz * rx),
            (RotationOrder::Yxz, rz * rx * ry),
            (RotationOrder::Yzx, rx * rz * ry),
            (RotationOrder::Zxy, ry * rx * rz),
            (RotationOrder::Zyx, rx * ry * rz),
        ];
        for (order, expected) in cases {
            let got = order.euler(x, y, z).matrix();
            assert!((got - expected).norm() < 1e-14, "{order:?}");
        }
        let text = format!(
            "1 0 0 1 {} {} {}\n",
            x.to_degrees(),
            y.to_degrees(),
            z.to_degrees()
        );
        let t = parse_chan_with(&text, &p(), RotationOrder::Zxy).unwrap();
        assert!((t.frames[&1].pose.matrix() - ry * rx * rz).norm() < 1e-12);
    }

    #[test]
    fn malformed_chan_names_file_and_line() {
        let e = parse_chan("1 0 0 0 0 0 0\n2 0 0 0 0 0\n", &p())
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("shot/head.chan: line 2") && e.contains("found 6"),
            "{e}"
        );
        let e = parse_chan("1 0 0 x 0 0 0\n", &p()).unwrap_err().to_string();
        assert!(e.contains("line 1") && e.contains("column 4: 'x'"), "{e}");
        let e = parse_chan("1.5 0 0 0 0 0 0\n", &p())
            .unwrap_err()
            .to_string();
        assert!(e.contains("not an integer"), "{e}");
        let e = parse_chan("1 0 0 0 0 0 0\n1 0 0 0 0 0 0\n", &p())
            .unwrap_err()
            .to_string();
        assert!(e.contains("line 2") && e.contains("twice"), "{e}");
        let e = parse_chan("1 0 0 nan 0 0 0\n", &p())
            .unwrap_err()
            .to_string();
        assert!(e.contains("not a number"), "{e}");
        let e = parse_chan("\n# only comments\n", &p())
            .unwrap_err()
            .to_string();
        assert!(e.contains("no frames"), "{e}");
    }

    #[test]
    fn json_reads_pose_jaw_weights_and_occlusion() {
        let text = r#"{ "fps": 24.0, "reference_camera": "cam0", "rig": "demo",
          "frames": [ { "frame": 7, "rotation_xyz_rad": [3.0, 0.1, -0.2],
            "translation_m": [0.01, 0.02, 0.9],
            "jaw": { "rotation_xyz_rad": [0.2, 0, 0], "translation_m": [0, 0, 0.001] },
            "weights": [["smile_L", 0.5]], "occluded": true, "fast_turn": false, "relit": false },
            { "frame": 8, "rotation_xyz_rad": [3.0, 0.1, -0.2], "translation_m": [0, 0, 1] } ] }"#;
        let t = parse_json(text, Path::new("m.json")).unwrap();
        let f = &t.frames[&7];
        assert_eq!(f.pose.rotation, EulerXyz::new(3.0, 0.1, -0.2));
        assert_eq!(f.jaw.unwrap().rotation.x, 0.2);
        assert_eq!(f.weights.as_ref().unwrap()[0], ("smile_L".to_string(), 0.5));
        assert_eq!(f.occluded, Some(true));
        assert_eq!(t.frames[&8].occluded, None);
        assert_eq!(f.fast_turn, Some(false));
        assert!(t.has_occlusion());
        let back = parse_json(&json_text(&t), Path::new("back.json")).unwrap();
        assert_eq!(back.frames, t.frames);
    }

    #[test]
    fn fixed_decimal_chan_and_full_matchmove_round_trip() {
        let pose = |f: f64| Pose {
            rotation: EulerXyz::new(3.0, 0.1 * f / 30.0, -0.05),
            translation: Vector3::new(0.01, -0.02, 0.9),
        };
        let track = Track {
            source: p(),
            frames: (1..=30)
                .map(|f| (f, TrackFrame::pose_only(pose(f as f64))))
                .collect(),
        };
        let text = chan_text_with(&track, ChanNumbers::Decimals(9));
        assert!(text.starts_with("1 0.010000000 -0.020000000 0.900000000 171.887338539 "));
        let back = parse_chan(&text, &p()).unwrap();
        for (a, b) in track.frames.values().zip(back.frames.values()) {
            assert!((a.pose.translation - b.pose.translation).norm() < 1e-8);
            assert!((a.pose.matrix() - b.pose.matrix()).norm() < 1e-8);
        }
        let mut full = track.clone();
        for f in full.frames.values_mut() {
            f.jaw = Some(JawPose::default());
            f.weights = Some(vec![("smile_L".into(), 0.25)]);
            (f.occluded, f.fast_turn, f.relit) = (Some(true), Some(false), Some(true));
        }
        let m = Matchmove {
            fps: Some(24.0),
            reference_camera: Some("cam0".into()),
            rig: Some("demo".into()),
            track: full,
        };
        let text = m.json_text();
        let keys = ["\"fps\"", "\"reference_camera\"", "\"rig\"", "\"frames\""];
        let at: Vec<usize> = keys.iter().map(|k| text.find(k).unwrap()).collect();
        assert!(at.windows(2).all(|w| w[0] < w[1]), "{text}");
        let back = parse_matchmove(&text, p().as_path()).unwrap();
        assert_eq!(back.fps, m.fps);
        assert_eq!(back.rig, m.rig);
        assert_eq!(back.reference_camera, m.reference_camera);
        // Bit for bit: shortest round-trip numbers, read with serde_json's float_roundtrip.
        assert_eq!(back.track.frames, m.track.frames);
    }

    #[test]
    fn malformed_json_names_file_and_line() {
        let text = "{ \"frames\": [\n { \"frame\": 1, \"rotation_xyz_rad\": [0, 0],\n \"translation_m\": [0, 0, 0] } ] }";
        let e = parse_json(text, Path::new("m.json"))
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("m.json: line 2"), "{e}");
        let e = parse_json("{\"frames\": []}", Path::new("m.json"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("no frames"), "{e}");
        let e = Track::read(Path::new("x.txt")).unwrap_err().to_string();
        assert!(
            e.contains("x.txt") && e.contains("unknown track format"),
            "{e}"
        );
        let e = Track::read(Path::new("/nonexistent/a.chan"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("/nonexistent/a.chan: cannot read"), "{e}");
    }
}
