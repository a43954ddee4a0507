//! A shoot's cameras: each camera's calibration, which camera defines the reference frame, and
//! the plate sequence each camera recorded. The shoot manifest that fills this in comes later;
//! this is the in-memory form and the plate-pattern expansion.

use std::collections::BTreeMap;
use std::ops::RangeInclusive;
use std::path::{Path, PathBuf};

use facesolve_calib::CameraModel;

#[derive(Debug, thiserror::Error)]
pub enum CameraSetError {
    #[error("plate pattern '{pattern}': {message}")]
    Pattern { pattern: String, message: String },
    #[error("camera '{camera}': {count} plate(s) missing from {pattern}, first {first}")]
    MissingFrames {
        camera: String,
        pattern: String,
        count: usize,
        first: PathBuf,
    },
    #[error("no camera named '{0}' in the camera set")]
    UnknownCamera(String),
    #[error("camera '{0}' is already in the camera set")]
    DuplicateCamera(String),
    #[error("camera '{camera}': frame {frame} is outside its plates' range {first}-{last}")]
    FrameOutOfRange {
        camera: String,
        frame: i64,
        first: i64,
        last: i64,
    },
    #[error("camera '{0}' has no plate sequence")]
    NoPlates(String),
    #[error(transparent)]
    Plate(#[from] crate::plate::PlateError),
    #[error("frame range {first}..={last} is empty")]
    EmptyRange { first: i64, last: i64 },
}

/// A printf-style plate path such as `plates/cam0/plate.%04d.exr`: exactly one `%d`, `%Nd` or
/// `%0Nd` conversion for the frame number; `%%` is a literal percent sign. A `#` run
/// (`plate.####.exr`, as in Nuke) means the same as `%0Nd` with N the run length.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct PlatePattern {
    pattern: String,
    prefix: String,
    suffix: String,
    width: usize,
    zero_pad: bool,
}

impl PlatePattern {
    pub fn parse(pattern: &str) -> Result<Self, CameraSetError> {
        let bad = |message: &str| CameraSetError::Pattern {
            pattern: pattern.to_string(),
            message: message.to_string(),
        };
        let chars: Vec<char> = pattern.chars().collect();
        let mut prefix = String::new();
        let mut suffix = String::new();
        let mut found: Option<(usize, bool)> = None;
        let mut i = 0;
        while i < chars.len() {
            let out = if found.is_some() {
                &mut suffix
            } else {
                &mut prefix
            };
            match chars[i] {
                '%' if chars.get(i + 1) == Some(&'%') => {
                    out.push('%');
                    i += 2;
                }
                '%' => {
                    if found.is_some() {
                        return Err(bad("more than one frame-number conversion"));
                    }
                    let mut j = i + 1;
                    let zero = chars.get(j) == Some(&'0');
                    if zero {
                        j += 1;
                    }
                    let start = j;
                    while j < chars.len() && chars[j].is_ascii_digit() {
                        j += 1;
                    }
                    let digits: String = chars[start..j].iter().collect();
                    if chars.get(j) != Some(&'d') {
                        return Err(bad("expected %d, %4d or %04d"));
                    }
                    let width = if digits.is_empty() {
                        0
                    } else {
                        digits.parse().map_err(|_| bad("bad field width"))?
                    };
                    if width > 32 {
                        return Err(bad("field width above 32"));
                    }
                    found = Some((width, zero));
                    i = j + 1;
                }
                '#' => {
                    if found.is_some() {
                        return Err(bad("more than one frame-number conversion"));
                    }
                    let mut j = i;
                    while j < chars.len() && chars[j] == '#' {
                        j += 1;
                    }
                    found = Some((j - i, true));
                    i = j;
                }
                c => {
                    out.push(c);
                    i += 1;
                }
            }
        }
        let (width, zero_pad) =
            found.ok_or_else(|| bad("no frame-number conversion (%04d or ####)"))?;
        Ok(Self {
            pattern: pattern.to_string(),
            prefix,
            suffix,
            width,
            zero_pad,
        })
    }

    pub fn as_str(&self) -> &str {
        &self.pattern
    }

    /// The path of one frame's plate.
    pub fn path(&self, frame: i64) -> PathBuf {
        let n = if self.zero_pad {
            if frame < 0 {
                format!("-{:0w$}", -frame, w = self.width.saturating_sub(1))
            } else {
                format!("{:0w$}", frame, w = self.width)
            }
        } else {
            format!("{:w$}", frame, w = self.width)
        };
        PathBuf::from(format!("{}{}{}", self.prefix, n, self.suffix))
    }
}

/// One camera's frames on disk.
#[derive(Clone, Debug, PartialEq)]
pub struct PlateSequence {
    pub pattern: PlatePattern,
    /// Inclusive frame range, as VFX frame ranges are given (e.g. 1001-1100).
    pub first: i64,
    pub last: i64,
}

impl PlateSequence {
    pub fn new(pattern: PlatePattern, first: i64, last: i64) -> Result<Self, CameraSetError> {
        if last < first {
            return Err(CameraSetError::EmptyRange { first, last });
        }
        Ok(Self {
            pattern,
            first,
            last,
        })
    }

    pub fn frames(&self) -> RangeInclusive<i64> {
        self.first..=self.last
    }

    /// Every frame's path, relative to `root` unless the pattern is absolute.
    pub fn paths(&self, root: &Path) -> Vec<(i64, PathBuf)> {
        self.frames()
            .map(|f| (f, root.join(self.pattern.path(f))))
            .collect()
    }
}

/// One camera of a shoot.
#[derive(Clone, Debug, PartialEq)]
pub struct ShootCamera {
    pub name: String,
    pub model: CameraModel,
    pub plates: Option<PlateSequence>,
}

/// A shoot's cameras by name. Extrinsics of every camera are `rt_cam_ref` relative to the
/// shoot's reference frame (docs/conventions.md, "Frames"), normally the reference camera's.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraSet {
    cameras: BTreeMap<String, ShootCamera>,
    reference: String,
    /// Directory plate patterns are relative to.
    pub root: PathBuf,
}

impl CameraSet {
    /// A set with one camera, the reference.
    pub fn new(reference: ShootCamera, root: PathBuf) -> Self {
        let name = reference.name.clone();
        let mut cameras = BTreeMap::new();
        cameras.insert(name.clone(), reference);
        Self {
            cameras,
            reference: name,
            root,
        }
    }

    pub fn add(&mut self, camera: ShootCamera) -> Result<(), CameraSetError> {
        if self.cameras.contains_key(&camera.name) {
            return Err(CameraSetError::DuplicateCamera(camera.name));
        }
        self.cameras.insert(camera.name.clone(), camera);
        Ok(())
    }

    pub fn get(&self, name: &str) -> Result<&ShootCamera, CameraSetError> {
        self.cameras
            .get(name)
            .ok_or_else(|| CameraSetError::UnknownCamera(name.to_string()))
    }

    pub fn reference(&self) -> &ShootCamera {
        &self.cameras[&self.reference]
    }

    pub fn set_reference(&mut self, name: &str) -> Result<(), CameraSetError> {
        self.get(name)?;
        self.reference = name.to_string();
        Ok(())
    }

    /// Cameras in name order.
    pub fn iter(&self) -> impl Iterator<Item = &ShootCamera> {
        self.cameras.values()
    }

    pub fn len(&self) -> usize {
        self.cameras.len()
    }

    pub fn is_empty(&self) -> bool {
        self.cameras.is_empty()
    }

    /// One frame's plate of one camera, in its own sample type.
    pub fn read_plate(&self, name: &str, frame: i64) -> Result<crate::Plate, CameraSetError> {
        let cam = self.get(name)?;
        let seq = cam
            .plates
            .as_ref()
            .ok_or_else(|| CameraSetError::NoPlates(name.to_string()))?;
        if !seq.frames().contains(&frame) {
            return Err(CameraSetError::FrameOutOfRange {
                camera: name.to_string(),
                frame,
                first: seq.first,
                last: seq.last,
            });
        }
        Ok(crate::Plate::read(
            &self.root.join(seq.pattern.path(frame)),
        )?)
    }

    /// One camera's plate paths, checking every frame exists on disk.
    pub fn plate_paths(&self, name: &str) -> Result<Vec<(i64, PathBuf)>, CameraSetError> {
        let cam = self.get(name)?;
        let Some(seq) = &cam.plates else {
            return Ok(Vec::new());
        };
        let paths = seq.paths(&self.root);
        let missing: Vec<&PathBuf> = paths
            .iter()
            .filter(|(_, p)| !p.is_file())
            .map(|(_, p)| p)
            .collect();
        if let Some(first) = missing.first() {
            return Err(CameraSetError::MissingFrames {
                camera: name.to_string(),
                pattern: seq.pattern.as_str().to_string(),
                count: missing.len(),
                first: (*first).clone(),
            });
        }
        Ok(paths)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use facesolve_calib::{LensModel, RigidTransform};

    #[test]
    fn patterns_expand() {
        let p = PlatePattern::parse("plates/cam0/plate.%04d.exr").unwrap();
        assert_eq!(p.path(7), PathBuf::from("plates/cam0/plate.0007.exr"));
        assert_eq!(p.path(1001), PathBuf::from("plates/cam0/plate.1001.exr"));
        assert_eq!(p.path(-3), PathBuf::from("plates/cam0/plate.-003.exr"));
        let p = PlatePattern::parse("a_####.png").unwrap();
        assert_eq!(p.path(12), PathBuf::from("a_0012.png"));
        let p = PlatePattern::parse("100%%/f%d.tif").unwrap();
        assert_eq!(p.path(12), PathBuf::from("100%/f12.tif"));
        for bad in ["plate.exr", "p.%04d.%04d.exr", "p.%s.exr", "p.%04x.exr"] {
            let e = PlatePattern::parse(bad).unwrap_err().to_string();
            assert!(e.contains(bad), "{e}");
        }
    }

    #[test]
    fn missing_frames_are_reported() {
        let dir = std::env::temp_dir().join(format!("facesolve-camset-{}", std::process::id()));
        std::fs::create_dir_all(dir.join("cam0")).unwrap();
        for f in [1001, 1002, 1004] {
            std::fs::write(dir.join(format!("cam0/p.{f:04}.exr")), b"").unwrap();
        }
        let model = CameraModel::new(
            LensModel::Pinhole,
            vec![1000.0, 1000.0, 359.5, 269.5],
            RigidTransform::identity(),
            (720, 540),
        )
        .unwrap();
        let seq = |last| {
            Some(
                PlateSequence::new(PlatePattern::parse("cam0/p.%04d.exr").unwrap(), 1001, last)
                    .unwrap(),
            )
        };
        let mut set = CameraSet::new(
            ShootCamera {
                name: "cam0".into(),
                model: model.clone(),
                plates: seq(1002),
            },
            dir.clone(),
        );
        assert_eq!(set.plate_paths("cam0").unwrap().len(), 2);
        set.add(ShootCamera {
            name: "cam1".into(),
            model: model.clone(),
            plates: None,
        })
        .unwrap();
        assert!(
            set.add(ShootCamera {
                name: "cam1".into(),
                model,
                plates: None
            })
            .is_err()
        );
        assert_eq!(set.reference().name, "cam0");
        assert!(set.set_reference("nope").is_err());
        set.set_reference("cam1").unwrap();
        assert_eq!(set.reference().name, "cam1");

        let mut cam0 = set.get("cam0").unwrap().clone();
        cam0.plates = seq(1005);
        let mut set2 = CameraSet::new(cam0, dir.clone());
        set2.root = dir.clone();
        let e = set2.plate_paths("cam0").unwrap_err().to_string();
        assert!(
            e.contains("2 plate(s) missing") && e.contains("p.1003.exr"),
            "{e}"
        );
        assert!(PlateSequence::new(PlatePattern::parse("x%d").unwrap(), 5, 4).is_err());
        // The empty files are not images: the error names the plate.
        let e = set2.read_plate("cam0", 1001).unwrap_err().to_string();
        assert!(e.contains("p.1001.exr"), "{e}");
        let e = set2.read_plate("cam0", 999).unwrap_err().to_string();
        assert!(e.contains("outside") && e.contains("1001-1005"), "{e}");
        assert!(set2.read_plate("cam9", 1001).is_err());
    }
}
