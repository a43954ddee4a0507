//! The run directory: what `facesolve solve` writes, every file atomically (a temporary file in
//! the same directory, then a rename), so a run stopped at any point (kill -9 included) leaves
//! only whole files, and a rerun keeps every finished frame byte for byte. Layout:
//! docs/pipeline.md, "The run directory".

use std::collections::BTreeMap;
use std::io::Write as _;
use std::path::{Path, PathBuf};

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use super::PipelineError;
use super::stages::StageRecord;
use crate::report::track::{Track, TrackFrame, chan_text, json_text};
use crate::rig::{EulerXyz, JawPose, Pose, RigParams, Weights};

/// Writes `bytes` to `path` atomically, creating its directory.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), PipelineError> {
    let err = |e: std::io::Error| PipelineError::File {
        path: path.to_path_buf(),
        message: format!("cannot write: {e}"),
    };
    let dir = path.parent().unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).map_err(err)?;
    let mut tmp = tempfile::NamedTempFile::new_in(dir).map_err(err)?;
    tmp.write_all(bytes).map_err(err)?;
    tmp.as_file().sync_all().map_err(err)?;
    tmp.persist(path).map_err(|e| err(e.error))?;
    Ok(())
}

/// Rig parameters as the run's files hold them (docs/shoot.md's `matchmove.json` fields).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ParamsRecord {
    pub rotation_xyz_rad: [f64; 3],
    pub translation_m: [f64; 3],
    pub jaw_rotation_xyz_rad: [f64; 3],
    pub jaw_translation_m: [f64; 3],
    pub weights: Vec<(String, f64)>,
}

impl ParamsRecord {
    pub fn new(p: &RigParams, names: &[String]) -> Self {
        Self {
            rotation_xyz_rad: p.pose.rotation.as_array(),
            translation_m: p.pose.translation.into(),
            jaw_rotation_xyz_rad: p.jaw.rotation.as_array(),
            jaw_translation_m: p.jaw.translation.into(),
            weights: names
                .iter()
                .cloned()
                .zip(p.weights.0.iter().copied())
                .collect(),
        }
    }

    pub fn params(&self) -> RigParams {
        RigParams {
            pose: Pose {
                rotation: EulerXyz::from_array(self.rotation_xyz_rad),
                translation: Vector3::from(self.translation_m),
            },
            jaw: JawPose {
                rotation: EulerXyz::from_array(self.jaw_rotation_xyz_rad),
                translation: Vector3::from(self.jaw_translation_m),
            },
            weights: Weights(self.weights.iter().map(|w| w.1).collect()),
        }
    }
}

/// One frame's outcome: `RUN/frames/NNNN.json`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct FrameRecord {
    pub frame: i64,
    /// Why the frame has no solve (no face in any camera, low presence, ...); `None` if solved.
    pub failure: Option<String>,
    /// Cameras whose landmark blocks entered the solve.
    pub cameras: Vec<String>,
    /// Cameras left out, with the reason.
    pub camera_failures: Vec<(String, String)>,
    /// "cold" (full schedule), "warm" (from the previous frame) or "track" (from
    /// `--start-track`, with the warm schedule).
    pub start: Option<String>,
    pub params: Option<ParamsRecord>,
    /// The PnP baseline's head pose for this frame.
    pub pnp: Option<ParamsRecord>,
    /// Median PnP reprojection distance, plate pixels.
    pub pnp_median_px: Option<f64>,
    pub stages: Vec<StageRecord>,
    /// The temporal stage filled the frame in from its neighbours (it had no solve, see
    /// `failure`, or its solve was `rejected`), with `infilled_params`.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub infilled: bool,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub infilled_params: Option<ParamsRecord>,
    /// Why the temporal stage did not trust the frame's own solve.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rejected: Option<String>,
}

impl FrameRecord {
    /// The frame's own solve (never the temporal stage's infill).
    pub fn solved_params(&self) -> Option<&ParamsRecord> {
        self.params.as_ref()
    }
}

/// The run directory.
pub struct RunDir {
    pub root: PathBuf,
}

impl RunDir {
    pub fn new(root: impl Into<PathBuf>) -> Self {
        Self { root: root.into() }
    }

    pub fn frame_path(&self, frame: i64) -> PathBuf {
        self.root.join("frames").join(format!("{frame:04}.json"))
    }

    /// A finished frame, `None` when absent. An unreadable file is an error naming it.
    pub fn read_frame(&self, frame: i64) -> Result<Option<FrameRecord>, PipelineError> {
        let path = self.frame_path(frame);
        let text = match std::fs::read_to_string(&path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => {
                return Err(PipelineError::File {
                    path,
                    message: format!("cannot read: {e}"),
                });
            }
        };
        let rec: FrameRecord = serde_json::from_str(&text).map_err(|e| PipelineError::File {
            path: path.clone(),
            message: format!("not a frame record ({e}); delete it to solve the frame again"),
        })?;
        if rec.frame != frame {
            return Err(PipelineError::File {
                path,
                message: format!("holds frame {}, not {frame}", rec.frame),
            });
        }
        Ok(Some(rec))
    }

    pub fn write_frame(&self, rec: &FrameRecord) -> Result<(), PipelineError> {
        let text = serde_json::to_string_pretty(rec).expect("frame records serialise") + "\n";
        write_atomic(&self.frame_path(rec.frame), text.as_bytes())
    }

    /// Records the run's settings on first use; a later run into the same directory must use
    /// the same ones (its frames would otherwise mix two solves).
    pub fn check_settings(&self, settings: &serde_json::Value) -> Result<(), PipelineError> {
        self.check_settings_with(settings, |v| v.clone())
    }

    /// [`Self::check_settings`], comparing the recorded settings as `normalise` reads them: a
    /// setting added in a later version reads back at its default from an older run's file, so
    /// that run can still be resumed and merged.
    pub fn check_settings_with(
        &self,
        settings: &serde_json::Value,
        normalise: impl Fn(&serde_json::Value) -> serde_json::Value,
    ) -> Result<(), PipelineError> {
        let path = self.root.join("settings.json");
        let text = serde_json::to_string_pretty(settings).expect("settings serialise") + "\n";
        match std::fs::read_to_string(&path) {
            Ok(old) => {
                let old: serde_json::Value =
                    serde_json::from_str(&old).map_err(|e| PipelineError::File {
                        path: path.clone(),
                        message: format!("unreadable ({e})"),
                    })?;
                if normalise(&old) != *settings {
                    return Err(PipelineError::File {
                        path,
                        message: "this run directory was made with other settings (shoot, rig, \
                                  cameras or solve options); use another --out"
                            .into(),
                    });
                }
                Ok(())
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                write_atomic(&path, text.as_bytes())
            }
            Err(e) => Err(PipelineError::File {
                path,
                message: e.to_string(),
            }),
        }
    }
}

/// A track of the frames that have `pick`'s parameters.
pub fn track_of(
    records: &BTreeMap<i64, FrameRecord>,
    source: &Path,
    pick: impl Fn(&FrameRecord) -> Option<&ParamsRecord>,
    with_expression: bool,
) -> Track {
    let picked: BTreeMap<i64, ParamsRecord> = records
        .iter()
        .filter_map(|(f, r)| pick(r).map(|p| (*f, p.clone())))
        .collect();
    track_of_params(&picked, source, with_expression)
}

/// A track of per-frame parameters.
pub fn track_of_params(
    params: &BTreeMap<i64, ParamsRecord>,
    source: &Path,
    with_expression: bool,
) -> Track {
    let frames = params
        .iter()
        .map(|(f, p)| {
            let rig = p.params();
            (
                *f,
                TrackFrame {
                    pose: rig.pose,
                    jaw: with_expression.then_some(rig.jaw),
                    weights: with_expression.then(|| p.weights.clone()),
                    occluded: None,
                    fast_turn: None,
                    relit: None,
                },
            )
        })
        .collect();
    Track {
        source: source.to_path_buf(),
        frames,
    }
}

/// `weights.csv`: one row per frame, the jaw and every blendshape curve.
pub fn weights_csv(params: &BTreeMap<i64, ParamsRecord>) -> String {
    let mut out = String::new();
    let Some(first) = params.values().next() else {
        return "frame\n".into();
    };
    out.push_str("frame,jaw_rx,jaw_ry,jaw_rz,jaw_tx,jaw_ty,jaw_tz");
    for (name, _) in &first.weights {
        out.push(',');
        out.push_str(name);
    }
    out.push('\n');
    for (f, p) in params {
        out.push_str(&f.to_string());
        for v in p.jaw_rotation_xyz_rad.iter().chain(&p.jaw_translation_m) {
            out.push_str(&format!(",{v}"));
        }
        for (_, w) in &p.weights {
            out.push_str(&format!(",{w}"));
        }
        out.push('\n');
    }
    out
}

/// Writes one track of per-frame parameters as `RUN/NAME` (`matchmove.json`'s format).
pub fn write_track_file(
    run: &RunDir,
    name: &str,
    params: &BTreeMap<i64, ParamsRecord>,
) -> Result<(), PipelineError> {
    let path = run.root.join(name);
    write_atomic(
        &path,
        json_text(&track_of_params(params, &path, true)).as_bytes(),
    )
}

/// Writes `solved.json`, `solved.chan` and `weights.csv` from `solved` (the temporal stage's
/// result) and `baseline_pnp.json` from the frame records. Deterministic: the same inputs
/// give the same bytes.
pub fn write_tracks(
    run: &RunDir,
    records: &BTreeMap<i64, FrameRecord>,
    solved: &BTreeMap<i64, ParamsRecord>,
) -> Result<(), PipelineError> {
    let track = track_of_params(solved, &run.root.join("solved.json"), true);
    if track.frames.is_empty() {
        return Err(PipelineError::Invalid(format!(
            "no frame of {} was solved; see its frames/*.json for the reasons",
            run.root.display()
        )));
    }
    write_atomic(&run.root.join("solved.json"), json_text(&track).as_bytes())?;
    write_atomic(&run.root.join("solved.chan"), chan_text(&track).as_bytes())?;
    write_atomic(
        &run.root.join("weights.csv"),
        weights_csv(solved).as_bytes(),
    )?;
    let pnp = track_of(
        records,
        &run.root.join("baseline_pnp.json"),
        |r| r.pnp.as_ref(),
        false,
    );
    if !pnp.frames.is_empty() {
        write_atomic(
            &run.root.join("baseline_pnp.json"),
            json_text(&pnp).as_bytes(),
        )?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_records_round_trip_and_broken_ones_name_their_file() {
        let dir = tempfile::tempdir().unwrap();
        let run = RunDir::new(dir.path());
        assert!(run.read_frame(7).unwrap().is_none());
        let names = vec!["smile_L".to_string()];
        let mut p = RigParams::neutral(1);
        p.pose.translation = Vector3::new(0.01, -0.02, 0.9);
        p.weights.0[0] = 0.25;
        let rec = FrameRecord {
            frame: 7,
            failure: None,
            cameras: vec!["cam0".into()],
            camera_failures: vec![],
            start: Some("cold".into()),
            params: Some(ParamsRecord::new(&p, &names)),
            pnp: None,
            pnp_median_px: None,
            stages: vec![],
            infilled: false,
            infilled_params: None,
            rejected: None,
        };
        run.write_frame(&rec).unwrap();
        let back = run.read_frame(7).unwrap().unwrap();
        assert_eq!(back, rec);
        assert_eq!(back.params.unwrap().params(), p);
        std::fs::write(run.frame_path(8), "{").unwrap();
        let e = run.read_frame(8).unwrap_err().to_string();
        assert!(e.contains("0008.json"), "{e}");
        let mut records = BTreeMap::new();
        records.insert(7, rec.clone());
        let solved: BTreeMap<i64, ParamsRecord> =
            [(7, rec.params.clone().unwrap())].into_iter().collect();
        write_tracks(&run, &records, &solved).unwrap();
        let csv = std::fs::read_to_string(dir.path().join("weights.csv")).unwrap();
        assert_eq!(csv.lines().nth(1).unwrap(), "7,0,0,0,0,0,0,0.25");
        let track = crate::report::track::read_json(&dir.path().join("solved.json")).unwrap();
        assert_eq!(track.frames[&7].pose, p.pose);
    }

    #[test]
    fn settings_must_match() {
        let dir = tempfile::tempdir().unwrap();
        let run = RunDir::new(dir.path());
        let a = serde_json::json!({"huber": 3.0});
        run.check_settings(&a).unwrap();
        run.check_settings(&a).unwrap();
        let e = run
            .check_settings(&serde_json::json!({"huber": 2.0}))
            .unwrap_err()
            .to_string();
        assert!(e.contains("settings.json"), "{e}");
        // A setting added later: the older file lacks it, and reads back at its default.
        let with_default = |v: &serde_json::Value| {
            let mut v = v.clone();
            v.as_object_mut()
                .unwrap()
                .entry("scale")
                .or_insert(serde_json::json!(0.3));
            v
        };
        run.check_settings_with(
            &serde_json::json!({"huber": 3.0, "scale": 0.3}),
            with_default,
        )
        .unwrap();
        assert!(
            run.check_settings_with(
                &serde_json::json!({"huber": 3.0, "scale": 1.0}),
                with_default
            )
            .is_err()
        );
        assert_eq!(
            std::fs::read_to_string(dir.path().join("settings.json")).unwrap(),
            serde_json::to_string_pretty(&a).unwrap() + "\n",
            "the recorded file is left as it was"
        );
    }
}
