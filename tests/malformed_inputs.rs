//! The malformed-input corpus (tests/malformed/, written by tests/malformed/make_corpus.py;
//! camera files in calib/tests/malformed/) through every CLI command that reads each format: the
//! command exits non-zero (not 101, no "panicked at"), its message names the file and says what
//! is wrong (the line or key where there is one), and nothing is left in its --out location.

mod common;

use std::path::{Path, PathBuf};

/// (file under tests/malformed/, what the error must say besides the file's name)
type Case = (&'static str, &'static str);

const SHOOT: &[Case] = &[
    ("shoot/truncated.toml", "line 8"),
    ("shoot/wrong_type.toml", "line 3"),
    ("shoot/out_of_range.toml", "frame range 1..=-4 is empty"),
    ("shoot/nan.toml", "fps must be positive, got NaN"),
    ("shoot/inf.toml", "fps must be positive, got inf"),
    ("shoot/duplicate_key.toml", "duplicate key"),
    ("shoot/huge_count.toml", "frames"),
    ("shoot/wrong_encoding.toml", "UTF-16"),
    ("shoot/not_utf8.toml", "not UTF-8"),
    ("shoot/unknown_key.toml", "unknown field `plates_srbg`"),
];

/// Manifests that parse but name a bad camera file or plate pattern (`report --shoot` reads only
/// the manifest's [matchmove] and [rig]).
const SHOOT_CAMERAS: &[Case] = &[
    ("shoot/missing_camera_file.toml", "nope.cameramodel"),
    ("shoot/bad_camera_file.toml", "truncated.cameramodel:5"),
    ("shoot/bad_plate_pattern.toml", "no frame-number conversion"),
];

const TRACKS: &[Case] = &[
    ("tracks/truncated.chan", "line 2"),
    (
        "tracks/wrong_type.chan",
        "line 2: column 3: 'abc' is not a number",
    ),
    ("tracks/nan.chan", "line 2: column 3: 'nan' is not a number"),
    ("tracks/inf.chan", "line 2: column 3: 'inf' is not a number"),
    ("tracks/out_of_range.chan", "'1e999' is not a number"),
    (
        "tracks/duplicate_frame.chan",
        "line 3: frame 2 appears twice",
    ),
    ("tracks/huge_frame.chan", "frame '1e300' is not an integer"),
    ("tracks/wrong_encoding.chan", "UTF-16"),
    ("tracks/empty.chan", "no frames"),
    ("tracks/truncated.json", "line 21"),
    ("tracks/wrong_type.json", "line 26"),
    ("tracks/nan.json", "line 16"),
    ("tracks/out_of_range.json", "number out of range"),
    ("tracks/wrong_length.json", "expected an array of length 3"),
    ("tracks/duplicate_key.json", "duplicate field `frame`"),
    ("tracks/duplicate_frame.json", "frame 1 appears twice"),
    ("tracks/huge_frame.json", "line 7"),
    ("tracks/unknown_key.json", "unknown field `ocluded`"),
    ("tracks/unknown_top_key.json", "unknown field `fsp`"),
    ("tracks/wrong_encoding.json", "UTF-16"),
    ("tracks/no_frames.json", "no frames"),
];

const RIG_TOML: &[Case] = &[
    ("rig/truncated.toml", "line 9"),
    ("rig/wrong_type.toml", "line 2"),
    ("rig/out_of_range.toml", "scale must be a positive number"),
    ("rig/nan.toml", "jaw pivot is not finite"),
    ("rig/inf_weight.toml", "weight of vertex 2 is inf"),
    ("rig/duplicate_key.toml", "duplicate key"),
    ("rig/duplicate_shape.toml", "blendshape 's' appears twice"),
    (
        "rig/wrong_count.toml",
        "[jaw] has 3 weights but the neutral has 4 vertices",
    ),
    ("rig/unknown_key.toml", "unknown field `nmae`"),
    ("rig/wrong_encoding.toml", "UTF-16"),
    ("rig/missing_obj.toml", "nope.obj"),
    ("rig/topology_mismatch.toml", "fewer.obj"),
];

const OBJ: &[Case] = &[
    ("rig/obj_truncated.obj", "line 6"),
    ("rig/obj_wrong_type.obj", "line 2: 'zero' is not a number"),
    ("rig/obj_nan.obj", "line 2"),
    ("rig/obj_inf.obj", "line 2"),
    (
        "rig/obj_index_out_of_range.obj",
        "line 6: vertex index 99 out of range",
    ),
    ("rig/obj_huge_index.obj", "line 6"),
    ("rig/obj_zero_index.obj", "line 6"),
    ("rig/obj_no_faces.obj", "no faces"),
    ("rig/obj_wrong_encoding.obj", "UTF-16"),
    ("rig/obj_not_utf8.obj", "line 4"),
];

const GLTF: &[Case] = &[
    ("gltf/truncated.glb", "not a readable glTF"),
    ("gltf/wrong_magic.glb", "not a readable glTF"),
    ("gltf/huge_length.glb", "not a readable glTF"),
    ("gltf/huge_count.glb", "accessor 0"),
    (
        "gltf/index_out_of_range.glb",
        "index 60000 is past its 3 vertices",
    ),
    ("gltf/nan_position.glb", "not finite"),
    ("gltf/inf_position.glb", "not finite"),
    ("gltf/wrong_type.glb", "accessor 0"),
    ("gltf/duplicate_target.glb", "blendshape 's' appears twice"),
    ("gltf/external_uri.gltf", "outside"),
    ("gltf/missing_buffer.gltf", "missing.bin"),
    ("gltf/wrong_encoding.gltf", "UTF-16"),
    ("gltf/not_gltf.glb", "not a readable glTF"),
    (
        "gltf/position_accessor_missing.gltf",
        "POSITION names accessor 0 but the file has 0 accessors",
    ),
    ("gltf/node_cycle.glb", "node 0 is reached twice"),
];

const PLATES: &[Case] = &[
    ("plates/truncated.png", "unexpected end of file"),
    ("plates/wrong_type.png", "not supported"),
    ("plates/text.png", "cannot decode"),
    ("plates/huge_dimensions.png", "60000x60000"),
    ("plates/zero_size.png", "dimensions"),
    ("plates/wrong_size_data.png", "not have enough data"),
    ("plates/bad_crc.png", "CRC error"),
    ("plates/truncated.tif", "cannot decode"),
    ("plates/huge_dimensions.tif", "1000000x12"),
    ("plates/wrong_bits.tif", "cannot decode"),
    ("plates/truncated.exr", "OpenEXR"),
    ("plates/huge_data_window.exr", "100000x100000"),
    ("plates/nan.exr", "not finite"),
    ("plates/inf.exr", "not finite"),
    ("plates/wrong_magic.exr", "OpenEXR"),
    ("plates/no_channels.exr", "channel"),
];

const FLOW: &[Case] = &[
    ("flow/truncated.exr", "flow EXR"),
    ("flow/wrong_channels.exr", "channels u and v"),
    ("flow/huge_data_window.exr", "100000x100000"),
    ("flow/nan.exr", "not finite"),
    ("flow/not_exr.exr", "flow EXR"),
];

const MODELS: &[Case] = &[
    ("models/truncated.json", "line"),
    ("models/wrong_type.json", "invalid type"),
    ("models/nan.json", "line"),
    ("models/out_of_range.json", "number out of range"),
    ("models/duplicate_key.json", "duplicate field `jvp_sha256`"),
    ("models/unknown_key.json", "unknown field `onx_sha256`"),
    ("models/unknown_model.json", "face_landmrak"),
    ("models/bad_sha.json", "64 hexadecimal digits"),
    ("models/wrong_encoding.json", "UTF-16"),
    ("models/empty.json", "EOF"),
];

fn corpus() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/malformed")
}

/// Every file in the corpus's directories (support/ and cameras/ hold the valid files the cases
/// point at) has a case, so a new file cannot go untested.
#[test]
fn every_corpus_file_has_a_case() {
    let mut listed: Vec<&str> = [
        SHOOT,
        SHOOT_CAMERAS,
        TRACKS,
        RIG_TOML,
        OBJ,
        GLTF,
        PLATES,
        FLOW,
        MODELS,
    ]
    .iter()
    .flat_map(|t| t.iter().map(|c| c.0))
    .collect();
    listed.extend([
        "tracks/good.chan",
        "tracks/good.json",
        "rig/good.toml",
        "gltf/good.glb",
    ]);
    listed.sort();
    let mut on_disk = Vec::new();
    for d in ["shoot", "tracks", "rig", "gltf", "plates", "flow", "models"] {
        for e in std::fs::read_dir(corpus().join(d)).unwrap() {
            let p = e.unwrap().path();
            if p.is_file() {
                on_disk.push(format!("{d}/{}", p.file_name().unwrap().to_string_lossy()));
            }
        }
    }
    on_disk.sort();
    assert_eq!(listed, on_disk);
}

struct Run {
    what: String,
    code: Option<i32>,
    stderr: String,
    stdout: String,
    leftover: Vec<PathBuf>,
}

/// Runs `facesolve ARGS` with `{out}` replaced by a fresh output location and reports what the
/// command left there.
fn run(args: &[&str], envs: &[(&str, &Path)]) -> Run {
    let tmp = common::tempdir();
    let out = tmp.path().join("out");
    let args: Vec<String> = args
        .iter()
        .map(|a| a.replace("{out}", &out.to_string_lossy()))
        .collect();
    let mut cmd = common::command();
    cmd.args(&args);
    for (k, v) in envs {
        cmd.env(k, v);
    }
    let o = cmd.output().expect("facesolve runs");
    let leftover = if out.is_dir() {
        walk(&out)
    } else if out.exists() {
        vec![out.clone()]
    } else {
        Vec::new()
    };
    Run {
        what: format!("facesolve {}", args.join(" ")),
        code: o.status.code(),
        stderr: String::from_utf8_lossy(&o.stderr).into_owned(),
        stdout: String::from_utf8_lossy(&o.stdout).into_owned(),
        leftover,
    }
}

fn walk(dir: &Path) -> Vec<PathBuf> {
    let mut v = Vec::new();
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            v.extend(walk(&p));
        } else {
            v.push(p);
        }
    }
    v
}

/// The clean-failure property, collected as messages so that one run lists every failure.
fn check(r: &Run, file: &Path, expect: &str, failures: &mut Vec<String>) {
    let name = file.file_name().unwrap().to_string_lossy();
    let mut bad = |m: String| failures.push(format!("{}: {m}\n  stderr: {}", r.what, r.stderr));
    match r.code {
        Some(0) => bad("exited 0".into()),
        Some(101) => bad("exited 101 (a panic)".into()),
        None => bad("killed by a signal".into()),
        Some(_) => {}
    }
    if r.stderr.contains("panicked at") {
        bad("panicked".into());
    }
    if !r.stderr.contains(name.as_ref()) {
        bad(format!("the message does not name {name}"));
    }
    if !r.stderr.contains(expect) {
        bad(format!("the message does not say '{expect}'"));
    }
    if !r.leftover.is_empty() {
        bad(format!("left output behind: {:?}", r.leftover));
    }
}

/// Runs each case through each command (`{file}` and `{out}` substituted) on two threads.
fn run_all(cases: &[Case], commands: &[&[&str]]) {
    let jobs: Vec<(PathBuf, &str, Vec<String>)> = cases
        .iter()
        .flat_map(|&(rel, expect)| {
            let file = corpus().join(rel);
            commands.iter().map(move |cmd| {
                let args = cmd
                    .iter()
                    .map(|a| a.replace("{file}", &file.to_string_lossy()))
                    .map(|a| a.replace("{corpus}", &corpus().to_string_lossy()))
                    .collect();
                (corpus().join(rel), expect, args)
            })
        })
        .collect();
    let failures = std::sync::Mutex::new(Vec::new());
    let next = std::sync::atomic::AtomicUsize::new(0);
    std::thread::scope(|s| {
        for _ in 0..2 {
            s.spawn(|| {
                loop {
                    let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    let Some((file, expect, args)) = jobs.get(i) else {
                        break;
                    };
                    let args: Vec<&str> = args.iter().map(String::as_str).collect();
                    let r = run(&args, &[]);
                    let mut f = Vec::new();
                    check(&r, file, expect, &mut f);
                    failures.lock().unwrap().extend(f);
                }
            });
        }
    });
    let failures = failures.into_inner().unwrap();
    assert!(
        failures.is_empty(),
        "{} of {} runs failed:\n{}",
        failures.len(),
        jobs.len(),
        failures.join("\n")
    );
}

#[test]
fn shoot_manifests() {
    run_all(
        SHOOT,
        &[
            &["solve", "{file}", "--out", "{out}"],
            &["calib", "check", "{file}", "--out", "{out}"],
            &["calib", "report", "{file}", "--out", "{out}"],
            &["report", "--shoot", "{file}", "--out", "{out}"],
        ],
    );
    run_all(
        SHOOT_CAMERAS,
        &[
            &["solve", "{file}", "--out", "{out}"],
            &["calib", "check", "{file}", "--out", "{out}"],
            &["calib", "report", "{file}", "--out", "{out}"],
        ],
    );
}

#[test]
fn tracks() {
    run_all(
        TRACKS,
        &[
            &[
                "report",
                "--reference",
                "{file}",
                "--solved",
                "{corpus}/tracks/good.chan",
                "--out",
                "{out}",
            ],
            &[
                "report",
                "--reference",
                "{corpus}/tracks/good.json",
                "--solved",
                "{file}",
                "--out",
                "{out}",
            ],
        ],
    );
}

#[test]
fn rigs() {
    let commands: &[&[&str]] = &[
        &["rig", "info", "--rig", "{file}"],
        &["rig", "export", "--rig", "{file}", "--out", "{out}"],
        &["render", "--rig", "{file}", "--out", "{out}/render.png"],
    ];
    run_all(RIG_TOML, commands);
    run_all(GLTF, commands);
    run_all(
        OBJ,
        &[&["render", "--rig", "{file}", "--out", "{out}/render.png"]],
    );
}

#[test]
fn plates() {
    run_all(
        PLATES,
        &[
            &[
                "calib",
                "undistort",
                "{corpus}/plates/support/camera.cameramodel",
                "{corpus}/plates/support/good.png",
                "{file}",
                "--out-dir",
                "{out}",
            ],
            &[
                "flow",
                "{file}",
                "{corpus}/plates/support/good.png",
                "--out",
                "{out}/flow.exr",
            ],
        ],
    );
}

#[test]
fn camera_files() {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("calib/tests/malformed");
    let mut cases: Vec<(String, &str)> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        // calib/tests/malformed.rs checks each message; here: the CLI's clean failure.
        .map(|p| (p.to_string_lossy().into_owned(), ":"))
        .collect();
    cases.sort();
    let cases: Vec<Case> = cases
        .into_iter()
        .map(|(p, e)| (&*Box::leak(p.into_boxed_str()), e))
        .collect();
    run_all(
        &cases,
        &[
            &["calib", "show", "{file}"],
            &["render", "--camera", "{file}", "--out", "{out}/render.png"],
        ],
    );
}

/// No command reads a flow EXR; the library's reader gets the same checks.
#[test]
fn flow_exrs() {
    use facesolve::networks::flow::FlowField;
    let good = corpus().join("flow/support/good.exr");
    let f = FlowField::read_exr(&good).unwrap();
    assert_eq!((f.width, f.height), (16, 12));
    // Half-float channels are read too.
    let half = FlowField::read_exr(&corpus().join("flow/support/half.exr")).unwrap();
    assert_eq!(half.at(3, 4), [0.25, 0.25]);
    for &(rel, expect) in FLOW {
        let path = corpus().join(rel);
        let e = FlowField::read_exr(&path)
            .err()
            .unwrap_or_else(|| panic!("{rel} was accepted"))
            .to_string();
        assert!(e.contains(&*path.to_string_lossy()), "{rel}: {e}");
        assert!(e.contains(expect), "{rel}: '{e}' does not say '{expect}'");
    }
}

#[test]
fn model_manifests() {
    let mut failures = Vec::new();
    for &(rel, expect) in MODELS {
        let cache = common::tempdir();
        std::fs::create_dir_all(cache.path().join("models")).unwrap();
        let manifest = cache.path().join("models/manifest.json");
        std::fs::copy(corpus().join(rel), &manifest).unwrap();
        let r = run(&["models", "verify"], &[("FACESOLVE_CACHE", cache.path())]);
        check(&r, &manifest, expect, &mut failures);
        let r = run(&["models", "list"], &[("FACESOLVE_CACHE", cache.path())]);
        check(&r, &manifest, expect, &mut failures);
        assert!(!r.stdout.contains("panicked"), "{}", r.stdout);
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

/// Copies the default cache's `rel` files into a temporary cache, the first one truncated.
fn cache_with_truncated(rel: &[&str]) -> tempfile::TempDir {
    let src = facesolve::networks::store::cache_root().unwrap();
    let cache = common::tempdir();
    for (i, r) in rel.iter().enumerate() {
        let bytes = std::fs::read(src.join(r)).unwrap_or_else(|e| {
            panic!(
                "{}: {e}; run scripts/fetch-assets.sh",
                src.join(r).display()
            )
        });
        let to = cache.path().join(r);
        std::fs::create_dir_all(to.parent().unwrap()).unwrap();
        let keep = if i == 0 { bytes.len() / 2 } else { bytes.len() };
        std::fs::write(&to, &bytes[..keep]).unwrap();
    }
    cache
}

/// A truncated model or mesh in the cache is caught by its SHA-256 and reported by name, with
/// what to run; the command that needs it fails instead of loading it.
#[test]
fn truncated_cached_assets_are_reported_not_loaded() {
    let models = [
        "models/face_landmark.onnx",
        "models/manifest.json",
        "models/face_landmark_jvp.onnx",
        "models/face_landmark.tflite",
        "models/face_detection_short_range.onnx",
        "models/face_detection_short_range_jvp.onnx",
        "models/face_detection_short_range.tflite",
    ];
    let cache = cache_with_truncated(&models);
    let r = run(&["models", "verify"], &[("FACESOLVE_CACHE", cache.path())]);
    let mut failures = Vec::new();
    let file = cache.path().join(models[0]);
    check(&r, &file, "SHA-256", &mut failures);
    assert!(r.stderr.contains("facesolve models fetch"), "{}", r.stderr);
    let photo = corpus().join("plates/support/good.png");
    let r = run(
        &[
            "landmarks",
            &photo.to_string_lossy(),
            "--out",
            "{out}/l.json",
        ],
        &[("FACESOLVE_CACHE", cache.path())],
    );
    check(&r, &file, "SHA-256", &mut failures);

    let mesh = cache_with_truncated(&["assets/canonical-face-model.obj"]);
    let file = mesh.path().join("assets/canonical-face-model.obj");
    for args in [
        &["rig", "info"][..],
        &["render", "--out", "{out}/render.png"][..],
    ] {
        let r = run(args, &[("FACESOLVE_CACHE", mesh.path())]);
        check(&r, &file, "SHA-256", &mut failures);
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
