//! `facesolve solve` end to end on a small synthetic stereo-witness shoot (real networks, the
//! photo-textured actor): accuracy against the ground truth through `facesolve report`, the
//! run's files, kill -9 and resume, disjoint chunks of one run, and bad input. Needs the fetched assets (scripts/fetch-assets.sh).

mod common;

use common::{fails, ok};

use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use serde_json::Value;

const FRAMES: u32 = 5;

/// One shoot for every test here (5 frames, 480x360, no motion blur), made once.
fn shoot() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = std::env::temp_dir().join(format!("facesolve-solve-test-{}", std::process::id()));
        synth(&dir, &[]);
        dir
    })
}

/// The tests' shoot (5 frames, 480x360, seed 5, no motion blur) into `dir`, with `extra`
/// synth options.
fn synth(dir: &Path, extra: &[&str]) {
    let _ = std::fs::remove_dir_all(dir);
    let frames = FRAMES.to_string();
    let mut args = vec![
        "synth",
        "--preset",
        "stereo-witness",
        "--frames",
        &frames,
        "--seed",
        "5",
        "--size",
        "480x360",
        "--shutter-samples",
        "1",
        "--out",
        dir.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    ok(&args);
}

fn manifest() -> String {
    shoot().join("shoot.toml").display().to_string()
}

fn tmp(name: &str) -> PathBuf {
    let d = shoot().join("runs").join(name);
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn json(path: &Path) -> Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap()
}

fn report(solved: &Path, out: &Path) -> Value {
    ok(&[
        "report",
        "--shoot",
        &manifest(),
        "--solved",
        solved.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--no-plots",
    ]);
    json(&out.join("report.json"))
}

fn median(report: &Value, metric: &str) -> f64 {
    let c = report;
    let s = if c["visible"].is_null() {
        &c["all"]
    } else {
        &c["visible"]
    };
    s[metric]["median"]
        .as_f64()
        .unwrap_or_else(|| panic!("no {metric} in {report}"))
}

#[test]
fn stereo_solve_writes_its_run_and_reruns_from_cache() {
    let run = tmp("stereo");
    let started = Instant::now();
    ok(&[
        "solve",
        &manifest(),
        "--out",
        run.to_str().unwrap(),
        "--overlays",
        "4",
        "--photometric",
    ]);
    println!(
        "stereo solve of {FRAMES} frames: {:.1} s",
        started.elapsed().as_secs_f64()
    );
    for f in [
        "solved.json",
        "solved.chan",
        "weights.csv",
        "baseline_pnp.json",
        "run.json",
        "appearance.json",
        "appearance_texture.png",
        "overlays/cam0/0004.png",
        "overlays/cam1/0004.png",
    ] {
        assert!(run.join(f).is_file(), "{f} missing");
    }
    let solve = report(&run.join("solved.json"), &run.join("report"));
    let pnp = report(&run.join("baseline_pnp.json"), &run.join("report-pnp"));
    let (rot, trans) = (
        median(&solve, "rotation_deg"),
        median(&solve, "translation_mm"),
    );
    let pnp_rot = median(&pnp, "rotation_deg");
    println!(
        "solve: {rot:.3} deg, {trans:.2} mm, jaw {:.2} deg; PnP {pnp_rot:.3} deg, {:.2} mm",
        median(&solve, "jaw_rotation_deg"),
        median(&pnp, "translation_mm")
    );
    // Gross-failure bounds for a 5-frame shoot (a lost track is 10+ deg); the bars are
    // measured on longer shoots in docs/accuracy.md, where the solve does not meet them yet.
    assert!(rot < 4.0, "rotation {rot} deg");
    assert!(trans < 6.0, "translation {trans} mm");
    let run_json = json(&run.join("run.json"));
    assert!(run_json["seconds_per_frame_per_camera"].as_f64().unwrap() > 0.0);
    // The speed figure names the kernels it ran on, not only what the CPU has.
    let engine = facesolve::networks::EngineKind::from_env().unwrap();
    assert_eq!(run_json["network_engine"]["engine"], engine.name());
    if engine == facesolve::networks::EngineKind::Native {
        let kernels = facesolve::networks::Kernels::from_env().unwrap();
        assert_eq!(run_json["network_engine"]["kernels"], kernels.name());
    }
    // Frame 2 of this shoot is hidden by the hand: failed, with each camera's reason.
    let hidden = json(&run.join("frames/0002.json"));
    assert!(
        hidden["failure"]
            .as_str()
            .unwrap()
            .contains("no face detected"),
        "{hidden}"
    );
    // The temporal stage infilled it from its neighbours' plate flow: every frame is in
    // solved.json, the hidden one flagged in its record, beside the unrefined and the
    // interpolated tracks.
    assert_eq!(hidden["infilled"], true, "{hidden}");
    assert!(hidden["params"].is_null() && hidden["infilled_params"].is_object());
    let frames_of = |name: &str| -> Vec<i64> {
        json(&run.join(name))["frames"]
            .as_array()
            .unwrap()
            .iter()
            .map(|f| f["frame"].as_i64().unwrap())
            .collect()
    };
    let every: Vec<i64> = (1..=FRAMES as i64).collect();
    for name in ["solved.json", "unrefined.json", "interpolated.json"] {
        assert_eq!(frames_of(name), every, "{name}");
    }
    assert!(
        run_json["temporal"]["infilled"]
            .as_array()
            .unwrap()
            .contains(&Value::from(2)),
        "{}",
        run_json["temporal"]
    );
    let infilled = report(&run.join("solved.json"), &run.join("report-infilled"));
    let hidden_error = infilled["frames"]
        .as_array()
        .unwrap()
        .iter()
        .find(|f| f["frame"] == 2)
        .unwrap()["rotation_deg"]
        .as_f64()
        .unwrap();
    println!("infilled frame 2: {hidden_error:.3} deg");
    assert!(hidden_error < 4.0, "infilled frame 2: {hidden_error} deg");
    let frame = json(&run.join("frames/0004.json"));
    let stages: Vec<&str> = frame["stages"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["name"].as_str().unwrap())
        .collect();
    assert_eq!(
        stages,
        [
            "jaw_open",
            "stereo_4",
            "stereo_2",
            "stereo_1",
            "photometric_8",
            "photometric_4",
            "photometric_2",
            "photometric_1",
            "expression"
        ],
        "frame 4 is warm (no landmark stage on the head: two cameras see it), with a fitted appearance"
    );
    let weights = std::fs::read_to_string(run.join("weights.csv")).unwrap();
    assert!(weights.starts_with("frame,jaw_rx") && weights.contains("smile_L"));
    // A rerun keeps every frame and re-runs no network: the observations are cached.
    let before = std::fs::read(run.join("frames/0003.json")).unwrap();
    let out = ok(&[
        "solve",
        &manifest(),
        "--out",
        run.to_str().unwrap(),
        "--photometric",
    ]);
    assert!(out.contains(&format!("{FRAMES} kept")), "{out}");
    assert_eq!(std::fs::read(run.join("frames/0003.json")).unwrap(), before);
    // The temporal settings change only the assembly: without refinement solved.json is the
    // unrefined track, and without infill the hidden frame is out and no longer flagged.
    ok(&[
        "solve",
        &manifest(),
        "--out",
        run.to_str().unwrap(),
        "--photometric",
        "--merge",
        "--refine",
        "none",
    ]);
    assert_eq!(
        json(&run.join("solved.json"))["frames"],
        json(&run.join("unrefined.json"))["frames"]
    );
    ok(&[
        "solve",
        &manifest(),
        "--out",
        run.to_str().unwrap(),
        "--photometric",
        "--merge",
        "--no-infill",
    ]);
    assert!(!frames_of("solved.json").contains(&2));
    assert!(json(&run.join("frames/0002.json"))["infilled"].is_null());
    assert_eq!(std::fs::read(run.join("frames/0003.json")).unwrap(), before);
    fitted_appearance_offsets_are_within_the_vertex_albedo_floor(&run);
}

/// Held-out landmark offsets of `facesolve offsets --run RUN`, every camera and frame.
fn held_out_offsets(shoot_dir: &Path, run: &Path) -> Vec<Value> {
    ok(&[
        "offsets",
        "--shoot",
        shoot_dir.join("shoot.toml").to_str().unwrap(),
        "--run",
        run.to_str().unwrap(),
        "--reference",
        shoot_dir.join("matchmove.json").to_str().unwrap(),
    ]);
    let report = json(&run.join("offsets/offsets.json"));
    assert!(run.join("offsets/offsets.md").is_file());
    let png = std::fs::read(run.join("offsets/offsets.png")).unwrap();
    assert!(png.starts_with(b"\x89PNG"), "offsets.png is not a PNG");
    report["frames"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|f| f["fitting_frame"] == false)
        .cloned()
        .collect()
}

fn pooled_median(values: &mut [f64]) -> f64 {
    values.sort_by(f64::total_cmp);
    let n = values.len();
    assert!(n > 0, "no held-out view");
    0.5 * (values[(n - 1) / 2] + values[n / 2])
}

/// The appearance bar (docs/accuracy.md, "Appearance offsets"): at the true pose, the
/// fitted appearance's landmark offset comes within 1.25x of what geometry and lighting leave
/// when the plates are coloured like the rig (`synth --vertex-albedo`, the same seed, the
/// procedural albedo), and far below the procedural albedo's on the photo-textured plates.
fn fitted_appearance_offsets_are_within_the_vertex_albedo_floor(run: &Path) {
    let fitted = held_out_offsets(shoot(), run);
    for f in &fitted {
        let (own, procedural) = (
            f["run"]["median_px"].as_f64().unwrap(),
            f["procedural"]["median_px"].as_f64().unwrap(),
        );
        assert!(own < procedural, "fitted against procedural albedo: {f}");
    }
    let floor_shoot = std::env::temp_dir().join(format!(
        "facesolve-solve-test-vertex-albedo-{}",
        std::process::id()
    ));
    synth(&floor_shoot, &["--vertex-albedo"]);
    let floor_run = floor_shoot.join("run");
    ok(&[
        "solve",
        floor_shoot.join("shoot.toml").to_str().unwrap(),
        "--out",
        floor_run.to_str().unwrap(),
        "--prepare",
        "--no-appearance",
    ]);
    let floor = held_out_offsets(&floor_shoot, &floor_run);
    let medians = |v: &[Value]| -> Vec<f64> {
        v.iter()
            .map(|f| f["run"]["median_px"].as_f64().unwrap())
            .collect()
    };
    let (fitted_px, floor_px) = (
        pooled_median(&mut medians(&fitted)),
        pooled_median(&mut medians(&floor)),
    );
    println!(
        "appearance offsets at the true pose: fitted {fitted_px:.2} px over {} views, vertex-albedo floor {floor_px:.2} px over {}",
        fitted.len(),
        floor.len()
    );
    assert!(
        fitted_px <= 1.25 * floor_px,
        "fitted {fitted_px:.2} px against the floor's {floor_px:.2} px"
    );
    let _ = std::fs::remove_dir_all(&floor_shoot);
}

/// The actor's shape (docs/pipeline.md, step 5) on a shoot too short to fit it: this 5-frame
/// shoot has fewer near-neutral frames with a face in both cameras than the fit needs, so the
/// run records why it fitted none and solves exactly as with `--no-shape` (on the same
/// observations and appearance). What the shape does on 24-frame shoots is measured in
/// docs/accuracy.md, "The actor's shape".
#[test]
fn a_shoot_too_short_for_the_shape_records_why_and_solves_as_without() {
    let run = tmp("shape");
    ok(&["solve", &manifest(), "--out", run.to_str().unwrap()]);
    let shape = json(&run.join("shape.json"));
    let reason = shape["skipped"]
        .as_str()
        .unwrap_or_else(|| panic!("{shape}"));
    assert!(reason.contains("needed"), "{reason}");
    assert!(
        shape["coefficients"].as_array().unwrap().is_empty(),
        "{shape}"
    );
    let without = tmp("no-shape");
    std::fs::create_dir_all(&without).unwrap();
    copy_dir(&run.join("observations"), &without.join("observations"));
    for f in [
        "appearance.json",
        "appearance_texture.f32",
        "appearance_texture.png",
    ] {
        std::fs::copy(run.join(f), without.join(f)).unwrap();
    }
    ok(&[
        "solve",
        &manifest(),
        "--out",
        without.to_str().unwrap(),
        "--no-shape",
    ]);
    assert!(!without.join("shape.json").exists());
    for f in 1..=FRAMES {
        let name = format!("frames/{f:04}.json");
        let (a, b) = (json(&run.join(&name)), json(&without.join(&name)));
        assert_eq!(a["params"], b["params"], "{name}");
    }
    // A damaged record is an error naming it, not a silent refit or a panic.
    std::fs::write(run.join("shape.json"), "{ not json").unwrap();
    let e = fails(&["solve", &manifest(), "--out", run.to_str().unwrap()]);
    assert!(e.contains("shape.json") && e.contains("unreadable"), "{e}");
}

/// The mono run used by the resume, chunk and robustness tests: cheap (one camera, procedural
/// appearance).
fn mono_args(run: &Path) -> Vec<String> {
    vec![
        "solve".into(),
        manifest(),
        "--out".into(),
        run.display().to_string(),
        "--cameras".into(),
        "cam0".into(),
        "--no-appearance".into(),
    ]
}

/// The uninterrupted mono run the resume and chunk tests compare with, made once.
fn whole_mono() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let whole = tmp("whole");
        let args = mono_args(&whole);
        ok(&args.iter().map(String::as_str).collect::<Vec<_>>());
        whole
    })
}

#[test]
fn kill_dash_nine_then_resume_equals_an_uninterrupted_run() {
    let whole = whole_mono();
    let broken = tmp("broken");
    let args = mono_args(&broken);
    let mut child = common::command()
        .args(&args)
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(600);
    while !broken.join("frames/0002.json").is_file() {
        assert!(Instant::now() < deadline, "frame 2 never finished");
        assert!(child.try_wait().unwrap().is_none(), "the solve ended early");
        std::thread::sleep(Duration::from_millis(20));
    }
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    assert!(!broken.join("solved.json").exists());
    let kept = std::fs::read(broken.join("frames/0001.json")).unwrap();
    ok(&args.iter().map(String::as_str).collect::<Vec<_>>());
    assert_eq!(
        std::fs::read(broken.join("frames/0001.json")).unwrap(),
        kept
    );
    for f in [
        "solved.json",
        "solved.chan",
        "weights.csv",
        "baseline_pnp.json",
    ] {
        assert_eq!(
            std::fs::read(broken.join(f)).unwrap(),
            std::fs::read(whole.join(f)).unwrap(),
            "{f} differs after kill -9 and resume"
        );
    }
    // No temporary files left behind where a frame was being written.
    let strays: Vec<_> = std::fs::read_dir(broken.join("frames"))
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| !e.file_name().to_string_lossy().ends_with(".json"))
        .collect();
    assert!(strays.is_empty(), "{strays:?}");
}

#[test]
fn disjoint_chunks_of_one_run_then_merge() {
    let run = tmp("chunks");
    let base = mono_args(&run);
    let spawn = |range: &str| {
        let mut a = base.clone();
        a.extend(["--frames".into(), range.into()]);
        common::command().args(&a).output().unwrap()
    };
    let (a, b) = std::thread::scope(|s| {
        let a = s.spawn(|| spawn("1-2"));
        let b = s.spawn(|| spawn(&format!("3-{FRAMES}")));
        (a.join().unwrap(), b.join().unwrap())
    });
    assert!(a.status.success(), "{}", String::from_utf8_lossy(&a.stderr));
    assert!(b.status.success(), "{}", String::from_utf8_lossy(&b.stderr));
    std::fs::remove_file(run.join("solved.json")).ok();
    let mut m = base.clone();
    m.push("--merge".into());
    ok(&m.iter().map(String::as_str).collect::<Vec<_>>());
    let solved = json(&run.join("solved.json"));
    let records: Vec<Value> = (1..=FRAMES)
        .map(|f| json(&run.join(format!("frames/{f:04}.json"))))
        .collect();
    let solved_records = records.iter().filter(|r| !r["params"].is_null()).count();
    assert!(solved_records >= FRAMES as usize - 1);
    // Every frame: the solved ones and the infilled.
    assert_eq!(solved["frames"].as_array().unwrap().len(), FRAMES as usize);
    let infilled = records.iter().filter(|r| r["infilled"] == true).count();
    assert!(infilled >= FRAMES as usize - solved_records);
    // Frame 3 is no keyframe: its chunk re-solved (or read) frames 1-2 first and started it
    // as the uninterrupted run did, so the chunked run equals that run exactly.
    let whole = whole_mono();
    let f3 = json(&run.join("frames/0003.json"));
    assert_eq!(
        f3["start"],
        json(&whole.join("frames/0003.json"))["start"],
        "a chunk's first frame starts as in a whole run"
    );
    for f in 1..=FRAMES {
        let name = format!("frames/{f:04}.json");
        assert_eq!(
            json(&run.join(&name))["params"],
            json(&whole.join(&name))["params"],
            "{name} depends on the chunking"
        );
    }
    assert_eq!(
        std::fs::read(run.join("solved.json")).unwrap(),
        std::fs::read(whole.join("solved.json")).unwrap()
    );
}

#[test]
fn bad_input_names_the_file_and_keeps_finished_frames() {
    let e = fails(&[
        "solve",
        &manifest(),
        "--out",
        tmp("bad-cam").to_str().unwrap(),
        "--cameras",
        "cam7",
    ]);
    assert!(e.contains("shoot.toml") && e.contains("cam7"), "{e}");
    // A shoot with a missing plate: frames before it are solved and kept.
    let copy = tmp("missing-plate-shoot");
    copy_dir(shoot(), &copy);
    let missing = copy.join("plates/cam0/plate.0003.exr");
    std::fs::remove_file(&missing).unwrap();
    let run = tmp("missing-plate");
    let man = copy.join("shoot.toml");
    let args = [
        "solve",
        man.to_str().unwrap(),
        "--out",
        run.to_str().unwrap(),
        "--cameras",
        "cam0",
        "--no-appearance",
    ];
    let e = fails(&args);
    assert!(e.contains("plate.0003.exr"), "{e}");
    assert!(run.join("frames/0001.json").is_file() && run.join("frames/0002.json").is_file());
    // An unreadable cache entry is named, not silently recomputed (frame 1 unfinished again).
    std::fs::remove_file(run.join("frames/0001.json")).unwrap();
    std::fs::write(run.join("observations/cam0/0001.json"), "{ broken").unwrap();
    let e = fails(&args);
    assert!(e.contains("observations/cam0/0001.json"), "{e}");
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let name = e.file_name();
        if name == "runs" {
            continue;
        }
        let p = e.path();
        if p.is_dir() {
            copy_dir(&p, &to.join(&name));
        } else {
            std::fs::copy(&p, to.join(&name)).unwrap();
        }
    }
}

/// `--start-track`: every frame the track has starts from it (recorded as such), and from the
/// truth the solve stays nearer the truth than the plain mono run, which starts from PnP and
/// loses depth with one camera.
#[test]
fn start_track_refines_from_the_given_poses() {
    let run = tmp("start-track");
    let truth = shoot().join("matchmove.json");
    let mut args = mono_args(&run);
    args.extend(["--start-track".into(), truth.display().to_string()]);
    ok(&args.iter().map(String::as_str).collect::<Vec<_>>());
    for f in [1, 3, 4, 5] {
        let rec = json(&run.join(format!("frames/{f:04}.json")));
        assert_eq!(rec["start"], "track", "frame {f}: {rec}");
    }
    let settings = json(&run.join("settings.json"));
    assert!(
        settings["settings"]["start_track"]
            .as_str()
            .unwrap()
            .ends_with("matchmove.json"),
        "{settings}"
    );
    let from_truth = report(&run.join("unrefined.json"), &run.join("report"));
    let plain = report(
        &whole_mono().join("unrefined.json"),
        &run.join("report-plain"),
    );
    let (t, p) = (
        median(&from_truth, "translation_mm"),
        median(&plain, "translation_mm"),
    );
    println!(
        "mono from the truth: {:.3} deg, {t:.2} mm; from PnP: {:.3} deg, {p:.2} mm",
        median(&from_truth, "rotation_deg"),
        median(&plain, "rotation_deg")
    );
    assert!(t < p, "from the truth {t} mm, from PnP {p} mm");
}
