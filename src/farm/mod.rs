//! `facesolve farm`: a shoot's solve as a job on a render farm or cluster (docs/farm.md).
//!
//! facesolve schedules nothing itself. A [`JobSpec`] (what `farm submit` was asked for,
//! stored as `RUN/farm/farm.json`) and a list of frame ranges give an engine-neutral
//! [`FarmJob`]: a `prepare` task (records the settings, fits the appearance once), one task per
//! chunk running `facesolve solve --frames A-B --out RUN`, and a `merge` task depending on every
//! chunk. Each engine is one small writer ([`Engine`]) turning that job into its own files and
//! the shell commands that submit them: [`slurm`] (sbatch, a job array, `afterok`
//! dependencies), [`opencue`] (a pyoutline script: a chunked layer and a merge layer).
//! Everything a task writes goes to RUN (atomic per-frame files), so a killed task loses only
//! its unfinished frame, and [`RunStatus`] is read from RUN alone.

pub mod opencue;
pub mod slurm;

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::pipeline::PipelineError;
use crate::pipeline::run::{RunDir, write_atomic};

/// What went wrong, naming the file or the option.
#[derive(Debug, thiserror::Error)]
pub enum FarmError {
    #[error("{}: {message}", path.display())]
    File { path: PathBuf, message: String },
    #[error("{0}")]
    Invalid(String),
    #[error(transparent)]
    Pipeline(#[from] PipelineError),
}

fn file_error(path: &Path, e: impl std::fmt::Display) -> FarmError {
    FarmError::File {
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}

/// The farm engines facesolve writes jobs for.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EngineKind {
    Slurm,
    Opencue,
}

impl EngineKind {
    pub fn name(self) -> &'static str {
        match self {
            EngineKind::Slurm => "slurm",
            EngineKind::Opencue => "opencue",
        }
    }

    /// The engine's writer, with the job spec's options for it.
    pub fn writer(self, spec: &JobSpec) -> Box<dyn Engine> {
        match self {
            EngineKind::Slurm => Box::new(slurm::Slurm {
                options: spec.slurm_options.clone(),
            }),
            EngineKind::Opencue => Box::new(opencue::OpenCue {
                python: spec.python.clone(),
                show: spec.show.clone(),
                shot: spec.shot.clone(),
            }),
        }
    }
}

/// What `farm submit` was asked for: enough to build the job again for `farm resubmit`.
/// Stored as `RUN/farm/farm.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct JobSpec {
    /// The job's name on the engine.
    pub name: String,
    /// The facesolve binary as the farm's nodes see it.
    pub program: PathBuf,
    /// The shoot's manifest, absolute (shared storage).
    pub shoot: PathBuf,
    /// The run directory, absolute (shared storage).
    pub run: PathBuf,
    /// The solve options every task gets (cameras and settings: RUN/settings.json's).
    pub solve_args: Vec<String>,
    /// The shoot's inclusive frame range.
    pub shoot_frames: (i64, i64),
    /// Frames per chunk task.
    pub chunk: usize,
    /// The run's keyframe interval (chunk boundaries on keyframes need no warm-up).
    pub keyframe_interval: usize,
    pub engine: EngineKind,
    /// Extra `#SBATCH` lines (e.g. `--partition=cpu`, `--time=2:00:00`).
    #[serde(default)]
    pub slurm_options: Vec<String>,
    /// The Python interpreter with opencue-pyoutline.
    #[serde(default)]
    pub python: String,
    /// OpenCue show and shot.
    #[serde(default)]
    pub show: String,
    #[serde(default)]
    pub shot: String,
}

/// One task: its name and its command line.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Task {
    pub name: String,
    pub argv: Vec<String>,
}

/// One chunk task: its inclusive frame range and command line.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Chunk {
    pub frames: (i64, i64),
    pub argv: Vec<String>,
}

/// An engine-neutral farm job: `prepare`, then every chunk (independent of each other), then
/// `merge` once every chunk succeeded.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FarmJob {
    pub name: String,
    pub run: PathBuf,
    /// The shoot's inclusive frame range.
    pub shoot_frames: (i64, i64),
    /// The chunk size the job was planned with (the last chunk may be shorter).
    pub chunk_size: usize,
    pub prepare: Option<Task>,
    pub chunks: Vec<Chunk>,
    pub merge: Task,
    /// The solve's command without `--frames` (for engines that substitute the range, like
    /// OpenCue's `#FRAME_START#-#FRAME_END#`).
    pub solve_argv: Vec<String>,
}

impl JobSpec {
    /// `facesolve solve SHOOT --out RUN OPTIONS EXTRA`.
    pub fn solve_argv(&self, extra: &[String]) -> Vec<String> {
        [
            self.program.display().to_string(),
            "solve".into(),
            self.shoot.display().to_string(),
            "--out".into(),
            self.run.display().to_string(),
        ]
        .into_iter()
        .chain(self.solve_args.iter().cloned())
        .chain(extra.iter().cloned())
        .collect()
    }

    /// The job solving `ranges` (none: only the merge), with the prepare task first.
    pub fn job(&self, ranges: &[(i64, i64)], prepare: bool) -> FarmJob {
        FarmJob {
            name: self.name.clone(),
            run: self.run.clone(),
            shoot_frames: self.shoot_frames,
            chunk_size: self.chunk,
            prepare: (prepare && !ranges.is_empty()).then(|| Task {
                name: "prepare".into(),
                argv: self.solve_argv(&["--prepare".into()]),
            }),
            chunks: ranges
                .iter()
                .map(|&(a, b)| Chunk {
                    frames: (a, b),
                    argv: self.solve_argv(&["--frames".into(), format!("{a}-{b}")]),
                })
                .collect(),
            merge: Task {
                name: "merge".into(),
                argv: self.solve_argv(&["--merge".into()]),
            },
            solve_argv: self.solve_argv(&[]),
        }
    }

    /// Why this chunking re-solves frames as warm-up, if it does.
    pub fn warm_up_note(&self) -> Option<String> {
        let n = (self.shoot_frames.1 - self.shoot_frames.0 + 1) as usize;
        if n <= self.chunk {
            return None;
        }
        let k = self.keyframe_interval;
        if k > 0 && self.chunk.is_multiple_of(k) {
            return None;
        }
        Some(if k == 0 {
            format!(
                "keyframe interval 0: every chunk after the first re-solves all the frames \
                 before it as warm-up; give --keyframe-interval a divisor of --chunk {}",
                self.chunk
            )
        } else {
            format!(
                "--chunk {} is not a multiple of the keyframe interval {k}: chunks that begin \
                 between keyframes first re-solve up to {} frames as warm-up",
                self.chunk,
                k - 1
            )
        })
    }

    pub fn read(run: &Path) -> Result<JobSpec, FarmError> {
        let path = spec_path(run);
        let text = std::fs::read_to_string(&path).map_err(|e| FarmError::File {
            path: path.clone(),
            message: format!(
                "cannot read ({e}); was this run submitted with `facesolve farm submit`?"
            ),
        })?;
        serde_json::from_str(&text)
            .map_err(|e| file_error(&path, format!("not a farm job spec ({e})")))
    }

    pub fn write(&self) -> Result<(), FarmError> {
        let text = serde_json::to_string_pretty(self).expect("job specs serialise") + "\n";
        Ok(write_atomic(&spec_path(&self.run), text.as_bytes())?)
    }
}

fn spec_path(run: &Path) -> PathBuf {
    run.join("farm").join("farm.json")
}

/// Splits `first..=last` into chunks of `chunk` frames from `first` on (the last may be
/// shorter).
pub fn split(first: i64, last: i64, chunk: usize) -> Vec<(i64, i64)> {
    let n = chunk.max(1) as i64;
    (first..=last)
        .step_by(n as usize)
        .map(|a| (a, (a + n - 1).min(last)))
        .collect()
}

/// The chunks that solve `missing` frames: their runs of consecutive frames, cut on the job's
/// chunk grid (from the shoot's first frame), so no resubmitted chunk is longer than a
/// submitted one and chunk boundaries stay where they were (on keyframes, when they were).
pub fn missing_chunks(shoot_first: i64, chunk: usize, missing: &[i64]) -> Vec<(i64, i64)> {
    let n = chunk.max(1) as i64;
    let mut out: Vec<(i64, i64)> = Vec::new();
    for &f in missing {
        match out.last_mut() {
            Some(c) if c.1 + 1 == f && (c.0 - shoot_first) / n == (f - shoot_first) / n => c.1 = f,
            _ => out.push((f, f)),
        }
    }
    out
}

/// What a run's frame files say.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct RunStatus {
    pub shoot_frames: (i64, i64),
    /// Solved frames.
    pub done: Vec<i64>,
    /// Frames with a record but no solve, with the record's reason (no face in any camera...).
    pub failed: Vec<(i64, String)>,
    /// Frame files that cannot be read, with the problem (delete them to solve again).
    pub broken: Vec<(i64, String)>,
    /// Frames without a record: not run yet, or their task was killed before finishing them.
    pub missing: Vec<i64>,
    /// solved.json exists and is newer than every frame record.
    pub merged: bool,
    /// The submissions made into the run (`RUN/farm/NNN-engine`), oldest first.
    pub submissions: Vec<String>,
}

/// Frame ranges of a frame list, as `1-4,7,9-12`.
pub fn ranges_text(frames: &[i64]) -> String {
    missing_chunks(0, usize::MAX / 2, frames)
        .iter()
        .map(|&(a, b)| {
            if a == b {
                a.to_string()
            } else {
                format!("{a}-{b}")
            }
        })
        .collect::<Vec<_>>()
        .join(",")
}

/// Reads the run's frame records over the shoot's frames.
pub fn status(run: &Path, shoot_frames: (i64, i64)) -> Result<RunStatus, FarmError> {
    let dir = RunDir::new(run);
    let mut s = RunStatus {
        shoot_frames,
        ..Default::default()
    };
    let mtime = |p: &Path| std::fs::metadata(p).and_then(|m| m.modified()).ok();
    let mut newest = None;
    for f in shoot_frames.0..=shoot_frames.1 {
        match dir.read_frame(f) {
            Ok(Some(rec)) => {
                newest = newest.max(mtime(&dir.frame_path(f)));
                match (&rec.params, rec.failure) {
                    (Some(_), _) => s.done.push(f),
                    (None, reason) => s
                        .failed
                        .push((f, reason.unwrap_or_else(|| "no reason recorded".into()))),
                }
            }
            Ok(None) => s.missing.push(f),
            Err(e) => s.broken.push((f, e.to_string())),
        }
    }
    s.merged = match mtime(&run.join("solved.json")) {
        Some(t) => s.missing.is_empty() && s.broken.is_empty() && newest.is_none_or(|n| t >= n),
        None => false,
    };
    if let Ok(entries) = std::fs::read_dir(run.join("farm")) {
        let mut subs: Vec<String> = entries
            .filter_map(|e| e.ok())
            .filter(|e| e.path().is_dir())
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .collect();
        subs.sort();
        s.submissions = subs;
    }
    Ok(s)
}

/// An engine's files for one job and the shell commands that submit them.
pub struct Submission {
    pub files: Vec<PathBuf>,
    /// Shell commands run in order (by `sh -eu`); they print the engine's job ids.
    pub commands: Vec<String>,
}

/// One farm engine: writes a job's files into `dir` and says how to submit them.
pub trait Engine {
    fn name(&self) -> &'static str;
    fn write(&self, job: &FarmJob, dir: &Path) -> Result<Submission, FarmError>;
}

/// Quotes `s` for a POSIX shell (single quotes unless it is plainly safe).
pub fn shell_quote(s: &str) -> String {
    let safe = !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || "-_./=:,+@%".contains(c));
    if safe {
        s.to_string()
    } else {
        format!("'{}'", s.replace('\'', "'\\''"))
    }
}

/// A command line for a POSIX shell.
pub fn shell_line(argv: &[String]) -> String {
    argv.iter()
        .map(|a| shell_quote(a))
        .collect::<Vec<_>>()
        .join(" ")
}

/// The next submission directory of a run: `RUN/farm/NNN-engine`.
pub fn next_submission_dir(run: &Path, engine: EngineKind) -> Result<PathBuf, FarmError> {
    let farm = run.join("farm");
    std::fs::create_dir_all(&farm).map_err(|e| file_error(&farm, e))?;
    let mut n = 1;
    if let Ok(entries) = std::fs::read_dir(&farm) {
        for e in entries.filter_map(|e| e.ok()) {
            let name = e.file_name().to_string_lossy().into_owned();
            if let Some(k) = name.split('-').next().and_then(|k| k.parse::<u32>().ok()) {
                n = n.max(k + 1);
            }
        }
    }
    Ok(farm.join(format!("{n:03}-{}", engine.name())))
}

/// What [`submit`] did.
pub struct Submitted {
    pub dir: PathBuf,
    pub files: Vec<PathBuf>,
    pub script: PathBuf,
    pub commands: Vec<String>,
    /// The submit script's output (the engine's job ids); `None` on a dry run.
    pub output: Option<String>,
}

/// Writes `job` for `engine` into a new submission directory of the run with its
/// `submit.sh`, and runs that unless `dry_run`.
pub fn submit(spec: &JobSpec, job: &FarmJob, dry_run: bool) -> Result<Submitted, FarmError> {
    let dir = next_submission_dir(&spec.run, spec.engine)?;
    std::fs::create_dir_all(&dir).map_err(|e| file_error(&dir, e))?;
    let writer = spec.engine.writer(spec);
    let sub = writer.write(job, &dir)?;
    let job_path = dir.join("job.json");
    write_atomic(
        &job_path,
        (serde_json::to_string_pretty(job).expect("jobs serialise") + "\n").as_bytes(),
    )?;
    let script = dir.join("submit.sh");
    let mut text = format!(
        "#!/bin/sh\n# Submits {} to {} (written by `facesolve farm`).\nset -eu\n",
        job.name,
        writer.name()
    );
    for c in &sub.commands {
        text.push_str(c);
        text.push('\n');
    }
    write_atomic(&script, text.as_bytes())?;
    let output = if dry_run {
        None
    } else {
        let out = std::process::Command::new("sh")
            .arg(&script)
            .output()
            .map_err(|e| file_error(&script, format!("cannot run sh: {e}")))?;
        let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
        if !out.status.success() {
            return Err(file_error(
                &script,
                format!(
                    "submitting to {} failed ({}): {}{}",
                    writer.name(),
                    out.status,
                    stdout,
                    String::from_utf8_lossy(&out.stderr).trim()
                ),
            ));
        }
        write_atomic(&dir.join("submitted.txt"), stdout.as_bytes())?;
        Some(stdout)
    };
    let mut files = sub.files;
    files.push(job_path);
    Ok(Submitted {
        dir,
        files,
        script,
        commands: sub.commands,
        output,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(crate) fn spec(engine: EngineKind) -> JobSpec {
        JobSpec {
            name: "facesolve-shoot".into(),
            program: "/opt/facesolve/bin/facesolve".into(),
            shoot: "/shows/a b/shoot.toml".into(),
            run: "/shows/a b/run".into(),
            solve_args: vec!["--cameras".into(), "cam0,cam1".into()],
            shoot_frames: (1001, 1012),
            chunk: 5,
            keyframe_interval: 5,
            engine,
            slurm_options: vec!["--partition=cpu".into()],
            python: "python3".into(),
            show: "show".into(),
            shot: "shot".into(),
        }
    }

    #[test]
    fn split_covers_every_frame_once_in_chunk_sized_pieces() {
        assert_eq!(split(1, 12, 6), vec![(1, 6), (7, 12)]);
        assert_eq!(
            split(1001, 1012, 5),
            vec![(1001, 1005), (1006, 1010), (1011, 1012)]
        );
        assert_eq!(split(3, 3, 4), vec![(3, 3)]);
        assert_eq!(split(1, 12, 100), vec![(1, 12)]);
        for chunk in 1..15 {
            let frames: Vec<i64> = split(-3, 20, chunk)
                .iter()
                .flat_map(|&(a, b)| a..=b)
                .collect();
            assert_eq!(frames, (-3..=20).collect::<Vec<_>>(), "chunk {chunk}");
        }
    }

    #[test]
    fn missing_frames_are_regrouped_on_the_chunk_grid() {
        // Chunks of 4 from frame 1: 1-4, 5-8, 9-12. Frames 3-6 missing straddle two of them.
        assert_eq!(
            missing_chunks(1, 4, &[3, 4, 5, 6, 11]),
            vec![(3, 4), (5, 6), (11, 11)]
        );
        assert_eq!(missing_chunks(1, 4, &[9, 10, 11, 12]), vec![(9, 12)]);
        assert_eq!(missing_chunks(1, 4, &[]), vec![]);
        assert_eq!(ranges_text(&[1, 2, 3, 5, 7, 8]), "1-3,5,7-8");
    }

    #[test]
    fn the_job_has_a_prepare_every_chunk_and_a_merge_with_the_same_options() {
        let s = spec(EngineKind::Slurm);
        let job = s.job(&split(1001, 1012, 5), true);
        assert_eq!(job.chunks.len(), 3);
        let prepare = job.prepare.as_ref().unwrap();
        assert_eq!(&prepare.argv[..5], &s.solve_argv(&[])[..5]);
        assert!(prepare.argv.ends_with(&["--prepare".to_string()]));
        assert_eq!(
            job.chunks[2].argv[5..],
            ["--cameras", "cam0,cam1", "--frames", "1011-1012"].map(String::from)
        );
        assert!(job.merge.argv.ends_with(&["--merge".to_string()]));
        for argv in job.chunks.iter().map(|c| &c.argv).chain([&job.merge.argv]) {
            assert!(argv.windows(2).any(|w| w == ["--cameras", "cam0,cam1"]));
        }
        // Only the merge when nothing is missing.
        let merge_only = s.job(&[], true);
        assert!(merge_only.prepare.is_none() && merge_only.chunks.is_empty());
    }

    #[test]
    fn chunks_off_the_keyframe_grid_are_flagged() {
        let mut s = spec(EngineKind::Slurm);
        assert!(s.warm_up_note().is_none());
        s.chunk = 4;
        assert!(s.warm_up_note().unwrap().contains("up to 4 frames"));
        s.keyframe_interval = 0;
        assert!(s.warm_up_note().is_some());
        s.chunk = 12;
        assert!(s.warm_up_note().is_none(), "one chunk holds the shoot");
    }

    #[test]
    fn shell_quoting_survives_sh() {
        let argv: Vec<String> = ["printf", "%s|", "a b", "it's", "", "$HOME", "#FRAME#"]
            .map(String::from)
            .to_vec();
        let line = shell_line(&argv);
        let out = std::process::Command::new("sh")
            .arg("-c")
            .arg(&line)
            .output()
            .unwrap();
        assert_eq!(
            String::from_utf8_lossy(&out.stdout),
            "a b|it's||$HOME|#FRAME#|"
        );
    }

    #[test]
    fn status_sorts_frames_into_done_failed_broken_missing() {
        use crate::pipeline::run::{FrameRecord, ParamsRecord};
        let dir = tempfile::tempdir().unwrap();
        let run = RunDir::new(dir.path());
        let rec = |frame: i64, solved: bool| FrameRecord {
            frame,
            failure: (!solved).then(|| "cam0: no face found".to_string()),
            cameras: vec![],
            camera_failures: vec![],
            start: None,
            params: solved.then(|| ParamsRecord::new(&crate::rig::RigParams::neutral(0), &[])),
            ..Default::default()
        };
        run.write_frame(&rec(1, true)).unwrap();
        run.write_frame(&rec(2, false)).unwrap();
        run.write_frame(&rec(4, true)).unwrap();
        std::fs::write(run.frame_path(5), "{").unwrap();
        let s = status(dir.path(), (1, 6)).unwrap();
        assert_eq!(s.done, vec![1, 4]);
        assert_eq!(s.failed, vec![(2, "cam0: no face found".to_string())]);
        assert_eq!(s.missing, vec![3, 6]);
        assert_eq!(s.broken.len(), 1);
        assert!(s.broken[0].1.contains("0005.json"), "{:?}", s.broken);
        assert!(!s.merged);
    }
}
