//! `facesolve farm` end to end without a farm engine: `submit --dry-run` for Slurm and
//! OpenCue on a small synthetic shoot, a chunk task run as Slurm would run it (the generated
//! array script, with its task id), `farm status` and `farm resubmit --dry-run` on what it left.
//! The OpenCue outline is serialised by pyoutline's own backend when a Python with
//! opencue-pyoutline is found ($FACESOLVE_PYOUTLINE_PYTHON, or the venv
//! benchmarks/farm/opencue-venv.sh makes). Needs the fetched models and assets.

mod common;

use common::{fails, ok};

use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;

fn shoot(dir: &Path) -> String {
    let out = dir.join("shoot");
    ok(&[
        "synth",
        "--preset",
        "mono",
        "--frames",
        "6",
        "--seed",
        "3",
        "--size",
        "320x240",
        "--shutter-samples",
        "1",
        "--out",
        out.to_str().unwrap(),
    ]);
    out.join("shoot.toml").display().to_string()
}

fn status(run: &Path) -> Value {
    serde_json::from_str(&ok(&["farm", "status", run.to_str().unwrap(), "--json"])).unwrap()
}

fn frames(v: &Value) -> Vec<i64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|f| f.as_i64().unwrap())
        .collect()
}

#[test]
fn slurm_dry_run_then_one_chunk_task_status_and_resubmit() {
    let tmp = common::tempdir();
    let manifest = shoot(tmp.path());
    let run = tmp.path().join("run");
    let r = run.to_str().unwrap();
    let base = [
        "farm",
        "submit",
        &manifest,
        "--out",
        r,
        "--engine",
        "slurm",
        "--chunk",
        "2",
        "--keyframe-interval",
        "2",
        "--no-appearance",
        "--refine",
        "average",
        "--dry-run",
    ];
    let out = ok(&base);
    assert!(out.contains("3 chunk task(s) (1-2, 3-4, 5-6)"), "{out}");
    // The temporal options reach the merge (and every chunk: the last one may assemble).
    let merge = std::fs::read_to_string(run.join("farm/001-slurm/merge.sbatch")).unwrap();
    assert!(merge.contains("--refine average"), "{merge}");
    assert!(out.contains("sbatch --parsable"), "{out}");
    assert!(out.contains("--dependency=afterok:"), "{out}");
    let sub = run.join("farm/001-slurm");
    for f in [
        "prepare.sbatch",
        "chunks.sbatch",
        "merge.sbatch",
        "submit.sh",
        "job.json",
    ] {
        assert!(sub.join(f).is_file(), "no {f}: {out}");
    }
    assert!(
        run.join("settings.json").is_file(),
        "submit records the settings"
    );
    // Nothing ran.
    let s = status(&run);
    assert_eq!(frames(&s["missing"]), (1..=6).collect::<Vec<_>>());
    assert_eq!(s["merged"], false);
    // Other settings into the same run are refused at submit time, naming settings.json.
    let mut other = base.to_vec();
    other.extend(["--huber-px", "2"]);
    let e = fails(&other);
    assert!(e.contains("settings.json"), "{e}");

    // Chunk task 1 (frames 3-4), as Slurm would run it.
    let script = sub.join("chunks.sbatch");
    let task = Command::new("sh")
        .arg(&script)
        .env("SLURM_ARRAY_TASK_ID", "1")
        .output()
        .unwrap();
    assert!(
        task.status.success(),
        "{}",
        String::from_utf8_lossy(&task.stderr)
    );
    let s = status(&run);
    let done = frames(&s["done"]);
    let failed: Vec<i64> = s["failed"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f[0].as_i64().unwrap())
        .collect();
    let mut finished = [done.clone(), failed.clone()].concat();
    finished.sort();
    assert_eq!(finished, vec![3, 4], "{s}");
    for f in s["failed"].as_array().unwrap() {
        assert!(
            !f[1].as_str().unwrap().is_empty(),
            "a failure has its reason: {s}"
        );
    }
    assert_eq!(frames(&s["missing"]), vec![1, 2, 5, 6]);
    let text = ok(&["farm", "status", r]);
    assert!(text.contains("missing: 1-2,5-6"), "{text}");

    // Resubmit only what is missing.
    let out = ok(&["farm", "resubmit", r, "--dry-run"]);
    assert!(out.contains("2 chunk task(s) (1-2, 5-6)"), "{out}");
    let chunks = std::fs::read_to_string(run.join("farm/002-slurm/chunks.sbatch")).unwrap();
    assert!(chunks.contains("#SBATCH --array=0-1"), "{chunks}");
    assert!(!chunks.contains("frames=3-4"), "{chunks}");
}

#[test]
fn bad_input_is_an_error_naming_the_problem() {
    let tmp = common::tempdir();
    let e = fails(&["farm", "status", tmp.path().to_str().unwrap()]);
    assert!(e.contains("farm.json"), "{e}");
    let missing = tmp.path().join("nope.toml");
    let e = fails(&[
        "farm",
        "submit",
        missing.to_str().unwrap(),
        "--out",
        tmp.path().join("r").to_str().unwrap(),
        "--engine",
        "slurm",
        "--chunk",
        "4",
        "--dry-run",
    ]);
    assert!(e.contains("nope.toml"), "{e}");
    std::fs::create_dir_all(tmp.path().join("bad/farm")).unwrap();
    std::fs::write(tmp.path().join("bad/farm/farm.json"), "{").unwrap();
    let e = fails(&["farm", "resubmit", tmp.path().join("bad").to_str().unwrap()]);
    assert!(e.contains("farm.json"), "{e}");
}

fn pyoutline_python() -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("FACESOLVE_PYOUTLINE_PYTHON") {
        return Some(PathBuf::from(p));
    }
    let p = dirs_home()?.join(".cache/facesolve-pyoutline-venv/bin/python");
    p.is_file().then_some(p)
}

fn dirs_home() -> Option<PathBuf> {
    std::env::var_os("HOME").map(PathBuf::from)
}

/// The layers, ranges, chunks, commands and dependencies of an OpenCue job spec, read with
/// Python's own XML parser.
const READ_SPEC: &str = r#"
import json, sys, xml.etree.ElementTree as et
root = et.parse(sys.argv[1]).getroot()
layers = [{"name": l.get("name"), "cmd": l.findtext("cmd"), "range": l.findtext("range"),
           "chunk": int(l.findtext("chunk"))} for l in root.iter("layer")]
depends = [{"type": d.get("type"), "layer": d.findtext("deplayer"), "on": d.findtext("onlayer")}
           for d in root.iter("depend")]
print(json.dumps({"job": root.find("job").get("name"), "layers": layers, "depends": depends}))
"#;

#[test]
fn opencue_outline_serialised_by_pyoutline() {
    let Some(python) = pyoutline_python() else {
        eprintln!(
            "skipped: no Python with opencue-pyoutline (run benchmarks/farm/opencue-venv.sh or \
             set FACESOLVE_PYOUTLINE_PYTHON)"
        );
        return;
    };
    let tmp = common::tempdir();
    let manifest = shoot(tmp.path());
    let run = tmp.path().join("run");
    let r = run.to_str().unwrap();
    let out = ok(&[
        "farm",
        "submit",
        &manifest,
        "--out",
        r,
        "--engine",
        "opencue",
        "--chunk",
        "4",
        "--no-appearance",
        "--dry-run",
        "--python",
        python.to_str().unwrap(),
        "--show",
        "tests",
    ]);
    assert!(out.contains("job.py --launch"), "{out}");
    let script = run.join("farm/001-opencue/job.py");
    let xml = tmp.path().join("spec.xml");
    let serialise = Command::new(&python)
        .arg(&script)
        .arg("--serialize")
        .arg(&xml)
        .env("HOME", tmp.path()) // pyoutline writes its session directory under ~/.opencue
        .output()
        .unwrap();
    assert!(
        serialise.status.success(),
        "{}",
        String::from_utf8_lossy(&serialise.stderr)
    );
    let read = Command::new(&python)
        .arg("-c")
        .arg(READ_SPEC)
        .arg(&xml)
        .output()
        .unwrap();
    assert!(
        read.status.success(),
        "{}",
        String::from_utf8_lossy(&read.stderr)
    );
    let spec: Value = serde_json::from_slice(&read.stdout).unwrap();
    let layers = spec["layers"].as_array().unwrap();
    let names: Vec<&str> = layers.iter().map(|l| l["name"].as_str().unwrap()).collect();
    assert_eq!(names, ["prepare", "solve", "merge"], "{spec}");
    assert_eq!(layers[1]["range"], "1-6");
    assert_eq!(layers[1]["chunk"], 4);
    let solve = layers[1]["cmd"].as_str().unwrap();
    assert!(solve.contains(" solve "), "{solve}");
    assert!(solve.contains(&format!("--out {r}")), "{solve}");
    assert!(
        solve.contains("--frames '#FRAME_START#-#FRAME_END#'"),
        "{solve}"
    );
    assert!(layers[0]["cmd"].as_str().unwrap().ends_with("--prepare"));
    assert!(layers[2]["cmd"].as_str().unwrap().ends_with("--merge"));
    let depends: Vec<(&str, &str, &str)> = spec["depends"]
        .as_array()
        .unwrap()
        .iter()
        .map(|d| {
            (
                d["type"].as_str().unwrap(),
                d["layer"].as_str().unwrap(),
                d["on"].as_str().unwrap(),
            )
        })
        .collect();
    assert_eq!(
        depends,
        [
            ("LAYER_ON_LAYER", "solve", "prepare"),
            ("LAYER_ON_LAYER", "merge", "solve")
        ]
    );
}
