//! OpenCue: a Python script (`job.py`) that builds the job's outline with OpenCue's own
//! library, pyoutline (`opencue-pyoutline` on PyPI): a `prepare` layer, a chunked `solve`
//! layer (its range split by OpenCue into chunks, the task's range substituted for
//! `#FRAME_START#-#FRAME_END#`) and a `merge` layer, each depending on the one before it as a
//! whole (layer on layer). A resubmission of scattered frames gets one layer per chunk
//! instead. `job.py --serialize FILE` writes the job spec pyoutline's cue backend makes;
//! `job.py --launch` submits it to the Cuebot.

use std::path::Path;

use serde::Serialize;

use super::{Engine, FarmError, FarmJob, Submission, shell_quote, split};
use crate::pipeline::run::write_atomic;

/// The pyoutline release `job.py` is written for (and `benchmarks/farm/opencue-venv.sh`
/// installs).
pub const PYOUTLINE_VERSION: &str = "1.37.0";

pub struct OpenCue {
    /// The Python interpreter with pyoutline.
    pub python: String,
    pub show: String,
    pub shot: String,
}

/// One outline layer.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Layer {
    pub name: String,
    /// OpenCue frame range, `A-B`.
    pub range: String,
    /// Frames per task.
    pub chunk: usize,
    pub argv: Vec<String>,
    /// Layers it waits for as a whole.
    pub depends: Vec<String>,
}

/// The outline's layers for `job`.
pub fn layers(job: &FarmJob) -> Vec<Layer> {
    let mut out = Vec::new();
    // The single-task layers run as the first frame of the job's range.
    let anchor = job
        .chunks
        .first()
        .map_or(job.shoot_frames.0, |c| c.frames.0)
        .to_string();
    let mut previous: Vec<String> = Vec::new();
    if let Some(p) = &job.prepare {
        out.push(Layer {
            name: p.name.clone(),
            range: anchor.clone(),
            chunk: 1,
            argv: p.argv.clone(),
            depends: vec![],
        });
        previous = vec![p.name.clone()];
    }
    if let (Some(first), Some(last)) = (job.chunks.first(), job.chunks.last()) {
        let (a, b) = (first.frames.0, last.frames.1);
        let ranges: Vec<(i64, i64)> = job.chunks.iter().map(|c| c.frames).collect();
        if ranges == split(a, b, job.chunk_size) {
            let mut argv = job.solve_argv.clone();
            argv.extend(["--frames".into(), "#FRAME_START#-#FRAME_END#".into()]);
            out.push(Layer {
                name: "solve".into(),
                range: format!("{a}-{b}"),
                chunk: job.chunk_size,
                argv,
                depends: previous.clone(),
            });
            previous = vec!["solve".into()];
        } else {
            let names: Vec<String> = job
                .chunks
                .iter()
                .map(|c| format!("solve_{}_{}", c.frames.0, c.frames.1))
                .collect();
            for (c, name) in job.chunks.iter().zip(&names) {
                out.push(Layer {
                    name: name.clone(),
                    range: format!("{}-{}", c.frames.0, c.frames.1),
                    chunk: (c.frames.1 - c.frames.0 + 1) as usize,
                    argv: c.argv.clone(),
                    depends: previous.clone(),
                });
            }
            previous = names;
        }
    }
    out.push(Layer {
        name: job.merge.name.clone(),
        range: anchor,
        chunk: 1,
        argv: job.merge.argv.clone(),
        depends: previous,
    });
    out
}

const SCRIPT: &str = r#"
import argparse
import json
import shlex
import sys


def build():
    import outline
    import outline.cuerun
    from outline.modules.shell import Shell

    starts = [int(l["range"].split("-")[0]) for l in JOB["layers"]]
    ends = [int(l["range"].split("-")[-1]) for l in JOB["layers"]]
    ol = outline.Outline(
        JOB["name"],
        frame_range="%d-%d" % (min(starts), max(ends)),
        show=JOB["show"],
        shot=JOB["shot"],
    )
    made = {}
    for spec in JOB["layers"]:
        layer = Shell(
            spec["name"],
            command=shlex.join(spec["argv"]),
            range=spec["range"],
            chunk=spec["chunk"],
        )
        for on in spec["depends"]:
            layer.depend_all(made[on])
        ol.add_layer(layer)
        made[spec["name"]] = layer
    return outline.cuerun.OutlineLauncher(ol, nomail=True)


def main():
    parser = argparse.ArgumentParser(description="facesolve farm job " + JOB["name"])
    what = parser.add_mutually_exclusive_group(required=True)
    what.add_argument("--serialize", metavar="FILE", help="write the OpenCue job spec (XML)")
    what.add_argument("--launch", action="store_true", help="submit the job to the Cuebot")
    parser.add_argument("--server", help="Cuebot host (default: the opencue configuration's)")
    args = parser.parse_args()
    launcher = build()
    if args.serialize:
        xml = launcher.serialize(use_pycuerun=False)
        with open(args.serialize, "w") as f:
            f.write(xml)
        print("opencue spec=%s" % args.serialize)
    else:
        if args.server:
            launcher.set_flag("server", args.server)
        jobs = launcher.launch(use_pycuerun=False)
        print("opencue jobs=%s" % ",".join(j.name() for j in jobs))


if __name__ == "__main__":
    sys.exit(main())
"#;

impl Engine for OpenCue {
    fn name(&self) -> &'static str {
        "opencue"
    }

    fn write(&self, job: &FarmJob, dir: &Path) -> Result<Submission, FarmError> {
        for (what, v) in [("show", &self.show), ("shot", &self.shot)] {
            if v.is_empty() || !v.chars().all(|c| c.is_ascii_alphanumeric() || c == '_') {
                return Err(FarmError::Invalid(format!(
                    "OpenCue {what} '{v}' must be letters, digits and underscores"
                )));
            }
        }
        let doc = serde_json::json!({
            "name": job.name,
            "show": self.show,
            "shot": self.shot,
            "layers": layers(job),
        });
        let json = serde_json::to_string(&doc).expect("layers serialise");
        // A JSON string literal is a Python string literal too.
        let literal = serde_json::to_string(&json).expect("a string serialises");
        let text = format!(
            "#!/usr/bin/env python3\n# facesolve farm job {name} for OpenCue (written by `facesolve \
             farm`).\n# Builds the outline with pyoutline: pip install \
             opencue-pyoutline=={PYOUTLINE_VERSION} packaging\n#   job.py --serialize FILE   \
             the job spec, as pyoutline's cue backend writes it\n#   job.py --launch [--server \
             HOST]   submit it to the Cuebot\nJOB = __import__(\"json\").loads({literal})\n{SCRIPT}",
            name = job.name
        );
        let path = dir.join("job.py");
        write_atomic(&path, text.as_bytes())?;
        let command = format!(
            "{} {} --launch",
            shell_quote(&self.python),
            shell_quote(&path.display().to_string())
        );
        Ok(Submission {
            files: vec![path],
            commands: vec![command],
        })
    }
}

#[cfg(test)]
mod tests {
    use super::super::tests::spec;
    use super::super::{EngineKind, split};
    use super::*;

    #[test]
    fn a_fresh_job_is_one_chunked_layer_between_prepare_and_merge() {
        let s = spec(EngineKind::Opencue);
        let job = s.job(&split(1001, 1012, 5), true);
        let l = layers(&job);
        let names: Vec<&str> = l.iter().map(|l| l.name.as_str()).collect();
        assert_eq!(names, ["prepare", "solve", "merge"]);
        assert_eq!((l[1].range.as_str(), l[1].chunk), ("1001-1012", 5));
        assert_eq!(l[1].depends, ["prepare"]);
        assert_eq!(l[2].depends, ["solve"]);
        assert_eq!(
            l[1].argv[l[1].argv.len() - 2..],
            ["--frames", "#FRAME_START#-#FRAME_END#"].map(String::from)
        );
        assert_eq!((l[0].range.as_str(), l[2].range.as_str()), ("1001", "1001"));
    }

    #[test]
    fn scattered_chunks_get_a_layer_each_and_the_merge_waits_for_all() {
        let s = spec(EngineKind::Opencue);
        let job = s.job(&[(1003, 1004), (1011, 1012)], false);
        let l = layers(&job);
        let names: Vec<&str> = l.iter().map(|l| l.name.as_str()).collect();
        assert_eq!(names, ["solve_1003_1004", "solve_1011_1012", "merge"]);
        assert_eq!((l[1].range.as_str(), l[1].chunk), ("1011-1012", 2));
        assert!(l[0].depends.is_empty());
        assert_eq!(l[2].depends, ["solve_1003_1004", "solve_1011_1012"]);
        assert!(
            l[1].argv
                .ends_with(&["--frames".into(), "1011-1012".into()])
        );
        // Only a merge: one task at the shoot's first frame.
        let l = layers(&s.job(&[], true));
        assert_eq!(l.len(), 1);
        assert_eq!((l[0].name.as_str(), l[0].range.as_str()), ("merge", "1001"));
        assert!(l[0].depends.is_empty());
    }

    #[test]
    fn the_script_embeds_the_layers_and_bad_names_are_refused() {
        let mut s = spec(EngineKind::Opencue);
        let job = s.job(&split(1001, 1012, 5), true);
        let dir = tempfile::tempdir().unwrap();
        let sub = s.engine.writer(&s).write(&job, dir.path()).unwrap();
        let text = std::fs::read_to_string(dir.path().join("job.py")).unwrap();
        let line = text.lines().find(|l| l.starts_with("JOB = ")).unwrap();
        let literal = line
            .trim_start_matches("JOB = __import__(\"json\").loads(")
            .trim_end_matches(')');
        let json: String = serde_json::from_str(literal).unwrap();
        let doc: serde_json::Value = serde_json::from_str(&json).unwrap();
        assert_eq!(doc["layers"].as_array().unwrap().len(), 3);
        assert_eq!(doc["layers"][1]["argv"][2], "/shows/a b/shoot.toml");
        assert!(
            sub.commands[0].ends_with("job.py --launch"),
            "{:?}",
            sub.commands
        );
        s.show = "a show".into();
        let e = s
            .engine
            .writer(&s)
            .write(&job, dir.path())
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("a show"), "{e}");
    }
}
