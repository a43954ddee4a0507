//! The model store: MediaPipe's pretrained networks from the pinned PyPI wheel, converted to ONNX
//! once, at fetch time, and cached under the user's cache directory.
//!
//! Layout under the cache root (`$FACESOLVE_CACHE`, else `~/.cache/facesolve`):
//! - `venv/`: a Python venv with the pinned converter packages (`tflite`, `onnx`, `ai-edge-litert`);
//! - `downloads/`: the pinned wheels, as `pip download` saved them;
//! - `models/<stem>.tflite`, `<stem>.onnx` (forward), `<stem>_jvp.onnx` (linearised, see
//!   `convert/linearize_onnx.py`), `<stem>.reference/` (LiteRT outputs on seeded random inputs);
//! - `models/manifest.json`: the SHA-256 of each converted file, so later loads detect corruption;
//! - `assets/astronaut.png`: the tests' real image (scripts/fetch-assets.sh).
//!
//! Only the ordinary `pip` client talks to a registry (PyPI); nothing comes from anywhere else.
//!
//! Over 700 lines because its unit tests (fake caches with truncated and altered files) live
//! here; the store is about 700 lines.

use std::collections::BTreeMap;
use std::fs;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::Command;

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

/// The wheel that ships both default models (Apache-2.0, see its dist-info LICENSE).
pub const MEDIAPIPE_REQUIREMENT: &str = "mediapipe==0.10.14";
pub const MEDIAPIPE_WHEEL: &str =
    "mediapipe-0.10.14-cp311-cp311-manylinux_2_17_x86_64.manylinux2014_x86_64.whl";
pub const MEDIAPIPE_WHEEL_SHA256: &str =
    "a807328339e7356fda0bb14df12fedbf1d33bdf81649c5f8666b0026b1cc30b4";
/// The scikit-image wheel whose `skimage/data/astronaut.png` (NASA, public domain) the tests use.
pub const ASTRONAUT_SHA256: &str =
    "88431cd9653ccd539741b555fb0a46b61558b301d4110412b5bc28b5e3ea6cb5";

/// Packages of the converter venv, pinned so the converted graphs are reproducible.
pub const VENV_REQUIREMENTS: &[&str] = &[
    "tflite==2.18.0",
    "onnx==1.23.2",
    "ai-edge-litert==2.3.0",
    "numpy==2.4.6",
    "protobuf==7.37.0",
    "flatbuffers==25.12.19",
];

const TFLITE_TO_ONNX_PY: &str = include_str!("convert/tflite_to_onnx.py");
const LINEARIZE_ONNX_PY: &str = include_str!("convert/linearize_onnx.py");
const CHECK_CONVERSION_PY: &str = include_str!("convert/check_conversion.py");

/// SHA-256 of the embedded converter scripts.
pub fn converter_sha256() -> String {
    let mut h = Sha256::new();
    for text in [TFLITE_TO_ONNX_PY, LINEARIZE_ONNX_PY, CHECK_CONVERSION_PY] {
        h.update(text.as_bytes());
    }
    h.finalize().iter().map(|b| format!("{b:02x}")).collect()
}

/// Relative tolerance of the converted graph against LiteRT, checked at fetch time.
pub const CONVERSION_TOLERANCE: f64 = 1e-5;

/// The pretrained networks the store knows.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum ModelId {
    /// BlazeFace short-range face detector: 1x128x128x3 in -1..1 -> regressors 1x896x16, logits 1x896x1.
    BlazeFace,
    /// FaceMesh: 1x192x192x3 in 0..1 -> 1x1x1x1404 (468 x,y,z in crop pixels), 1x1x1x1 presence logit.
    FaceMesh,
}

impl ModelId {
    pub const ALL: [ModelId; 2] = [ModelId::BlazeFace, ModelId::FaceMesh];

    /// File stem in the store, the one MediaPipe uses.
    pub fn stem(self) -> &'static str {
        match self {
            ModelId::BlazeFace => "face_detection_short_range",
            ModelId::FaceMesh => "face_landmark",
        }
    }

    /// Short name used on the command line.
    pub fn name(self) -> &'static str {
        match self {
            ModelId::BlazeFace => "blazeface",
            ModelId::FaceMesh => "facemesh",
        }
    }

    /// Path of the .tflite member inside the mediapipe wheel.
    pub fn wheel_member(self) -> &'static str {
        match self {
            ModelId::BlazeFace => {
                "mediapipe/modules/face_detection/face_detection_short_range.tflite"
            }
            ModelId::FaceMesh => "mediapipe/modules/face_landmark/face_landmark.tflite",
        }
    }

    pub fn tflite_sha256(self) -> &'static str {
        match self {
            ModelId::BlazeFace => {
                "bbff11cebd1eb27a1e004cae0b0e63ec8c551cbf34a4451148b4908b8db3eca8"
            }
            ModelId::FaceMesh => "1055cb9d4a9ca8b8c688902a3a5194311138ba256bcc94e336d8373a5f30c814",
        }
    }

    /// The value range the network expects its input pixels in.
    pub fn input_range(self) -> (f32, f32) {
        match self {
            ModelId::BlazeFace => (-1.0, 1.0),
            ModelId::FaceMesh => (0.0, 1.0),
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("no cache directory: set FACESOLVE_CACHE or HOME")]
    NoCacheDir,
    #[error("{what} is missing ({path}); run `{fix}`")]
    Missing {
        what: String,
        path: PathBuf,
        fix: &'static str,
    },
    #[error("{path}: SHA-256 is {found}, expected {expected}; run `{fix}` to fetch it again")]
    Checksum {
        path: PathBuf,
        expected: String,
        found: String,
        fix: &'static str,
    },
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {detail}")]
    Manifest { path: PathBuf, detail: String },
    #[error("{step} failed: {detail}\n{hint}")]
    Tool {
        step: String,
        detail: String,
        hint: String,
    },
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> StoreError + '_ {
    move |source| StoreError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// The cache root: `$FACESOLVE_CACHE`, else the user's cache directory + `facesolve`.
pub fn cache_root() -> Result<PathBuf, StoreError> {
    if let Some(p) = std::env::var_os("FACESOLVE_CACHE").filter(|p| !p.is_empty()) {
        return Ok(PathBuf::from(p));
    }
    dirs::cache_dir()
        .map(|d| d.join("facesolve"))
        .ok_or(StoreError::NoCacheDir)
}

/// scikit-image's astronaut.png from the cache, checksum-verified (fetched by scripts/fetch-assets.sh).
pub fn astronaut_png() -> Result<PathBuf, StoreError> {
    let path = cache_root()?.join("assets").join("astronaut.png");
    if !path.exists() {
        return Err(StoreError::Missing {
            what: "the test image astronaut.png".into(),
            path,
            fix: "scripts/fetch-assets.sh",
        });
    }
    check_sha256(&path, ASTRONAUT_SHA256, "scripts/fetch-assets.sh")?;
    Ok(path)
}

/// SHA-256 of a file, lower-case hex.
pub fn sha256_file(path: &Path) -> Result<String, StoreError> {
    let mut f = fs::File::open(path).map_err(io_err(path))?;
    let mut h = Sha256::new();
    let mut buf = vec![0u8; 1 << 16];
    loop {
        let n = f.read(&mut buf).map_err(io_err(path))?;
        if n == 0 {
            break;
        }
        h.update(&buf[..n]);
    }
    Ok(h.finalize().iter().map(|b| format!("{b:02x}")).collect())
}

fn check_sha256(path: &Path, expected: &str, fix: &'static str) -> Result<(), StoreError> {
    let found = sha256_file(path)?;
    if found != expected {
        return Err(StoreError::Checksum {
            path: path.to_path_buf(),
            expected: expected.into(),
            found,
            fix,
        });
    }
    Ok(())
}

/// What `manifest.json` records about one converted model.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ManifestEntry {
    pub tflite_sha256: String,
    /// SHA-256 of the converter scripts that made the files: a changed converter re-converts.
    #[serde(default)]
    pub converter_sha256: String,
    pub onnx_sha256: String,
    pub jvp_sha256: String,
    /// max |onnx - litert| / max |litert| over the fetch-time check's random inputs.
    pub conversion_max_rel_error: f64,
}

#[derive(Clone, Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    pub models: BTreeMap<String, ManifestEntry>,
}

/// One model's state, as `facesolve models list|verify` reports it.
#[derive(Clone, Debug)]
pub struct ModelStatus {
    pub id: ModelId,
    pub onnx: PathBuf,
    pub jvp: PathBuf,
    pub entry: Option<ManifestEntry>,
    /// None when fine, else what is wrong (and what to run).
    pub problem: Option<String>,
}

/// Files of one fetched, verified model.
#[derive(Clone, Debug)]
pub struct ModelFiles {
    pub id: ModelId,
    pub onnx: PathBuf,
    pub jvp: PathBuf,
    pub reference_dir: PathBuf,
}

const FETCH: &str = "facesolve models fetch";

/// The store rooted at a cache directory.
#[derive(Clone, Debug)]
pub struct ModelStore {
    root: PathBuf,
}

impl ModelStore {
    /// The store under [`cache_root`].
    pub fn open_default() -> Result<Self, StoreError> {
        Ok(Self::at(cache_root()?))
    }

    /// The store under an explicit cache root.
    pub fn at(root: impl Into<PathBuf>) -> Self {
        Self { root: root.into() }
    }

    pub fn root(&self) -> &Path {
        &self.root
    }
    pub fn models_dir(&self) -> PathBuf {
        self.root.join("models")
    }
    pub fn venv_dir(&self) -> PathBuf {
        self.root.join("venv")
    }
    fn venv_python(&self) -> PathBuf {
        self.venv_dir().join("bin").join("python")
    }
    fn manifest_path(&self) -> PathBuf {
        self.models_dir().join("manifest.json")
    }
    fn tflite_path(&self, id: ModelId) -> PathBuf {
        self.models_dir().join(format!("{}.tflite", id.stem()))
    }
    fn onnx_path(&self, id: ModelId) -> PathBuf {
        self.models_dir().join(format!("{}.onnx", id.stem()))
    }
    fn jvp_path(&self, id: ModelId) -> PathBuf {
        self.models_dir().join(format!("{}_jvp.onnx", id.stem()))
    }
    fn reference_dir(&self, id: ModelId) -> PathBuf {
        self.models_dir().join(format!("{}.reference", id.stem()))
    }

    pub fn manifest(&self) -> Result<Manifest, StoreError> {
        let path = self.manifest_path();
        if !path.exists() {
            return Err(StoreError::Missing {
                what: "the model manifest".into(),
                path,
                fix: FETCH,
            });
        }
        let text = crate::calib::read_text(&path).map_err(io_err(&path))?;
        let bad = |detail: String| StoreError::Manifest {
            path: path.clone(),
            detail,
        };
        let m: Manifest = serde_json::from_str(&text).map_err(|e| bad(e.to_string()))?;
        for (name, e) in &m.models {
            if !ModelId::ALL.iter().any(|id| id.stem() == name) {
                let known: Vec<&str> = ModelId::ALL.iter().map(|id| id.stem()).collect();
                return Err(bad(format!(
                    "unknown model '{name}' (known: {}); run `{FETCH}`",
                    known.join(", ")
                )));
            }
            let hashes = [
                ("tflite_sha256", &e.tflite_sha256),
                ("onnx_sha256", &e.onnx_sha256),
                ("jvp_sha256", &e.jvp_sha256),
            ];
            for (key, h) in hashes {
                if h.len() != 64 || !h.bytes().all(|b| b.is_ascii_hexdigit()) {
                    return Err(bad(format!(
                        "models.{name}.{key}: expected 64 hexadecimal digits, got '{h}'; run \
                         `{FETCH}`"
                    )));
                }
            }
            if !e.conversion_max_rel_error.is_finite() {
                return Err(bad(format!(
                    "models.{name}.conversion_max_rel_error is not finite; run `{FETCH}`"
                )));
            }
        }
        Ok(m)
    }

    /// The converted files of a model, checked against the manifest's SHA-256 (a few ms).
    pub fn model(&self, id: ModelId) -> Result<ModelFiles, StoreError> {
        let files = ModelFiles {
            id,
            onnx: self.onnx_path(id),
            jvp: self.jvp_path(id),
            reference_dir: self.reference_dir(id),
        };
        // A manifest that is there but broken is the problem to report, missing files or not.
        let manifest = if self.manifest_path().exists() {
            Some(self.manifest()?)
        } else {
            None
        };
        for p in [&files.onnx, &files.jvp] {
            if !p.exists() {
                return Err(StoreError::Missing {
                    what: format!("model {}", id.name()),
                    path: p.clone(),
                    fix: FETCH,
                });
            }
        }
        let manifest = match manifest {
            Some(m) => m,
            None => self.manifest()?,
        };
        let entry = manifest
            .models
            .get(id.stem())
            .ok_or_else(|| StoreError::Manifest {
                path: self.manifest_path(),
                detail: format!("no entry for {}; run `{FETCH}`", id.stem()),
            })?;
        if entry.converter_sha256 != converter_sha256() {
            return Err(StoreError::Manifest {
                path: self.manifest_path(),
                detail: format!(
                    "{} was converted by another converter version; run `{FETCH}`",
                    id.stem()
                ),
            });
        }
        check_sha256(&files.onnx, &entry.onnx_sha256, FETCH)?;
        check_sha256(&files.jvp, &entry.jvp_sha256, FETCH)?;
        Ok(files)
    }

    /// Every model's state without failing on the first problem.
    pub fn verify(&self) -> Vec<ModelStatus> {
        ModelId::ALL
            .iter()
            .map(|&id| {
                let entry = self
                    .manifest()
                    .ok()
                    .and_then(|m| m.models.get(id.stem()).cloned());
                let problem = self
                    .model(id)
                    .and_then(|_| check_sha256(&self.tflite_path(id), id.tflite_sha256(), FETCH))
                    .err()
                    .map(|e| e.to_string());
                ModelStatus {
                    id,
                    onnx: self.onnx_path(id),
                    jvp: self.jvp_path(id),
                    entry,
                    problem,
                }
            })
            .collect()
    }

    /// Downloads the pinned wheel with pip, extracts and verifies the models, converts them to
    /// ONNX, linearises them and checks the conversion against LiteRT. Skips what is already
    /// present and verified unless `force`.
    pub fn fetch(&self, force: bool) -> Result<Vec<ModelStatus>, StoreError> {
        if !force && self.verify().iter().all(|s| s.problem.is_none()) {
            tracing::info!(
                "models already fetched and verified in {}",
                self.models_dir().display()
            );
            return Ok(self.verify());
        }
        let steps = 3 + 4 * ModelId::ALL.len() as u64;
        let bar = crate::progress::bar(steps, "models");
        let models = self.models_dir();
        fs::create_dir_all(&models).map_err(io_err(&models))?;

        bar.set_message("venv");
        self.ensure_venv()?;
        bar.inc(1);

        bar.set_message("download");
        let wheel = self.ensure_wheel(force)?;
        bar.inc(1);

        bar.set_message("extract");
        let scripts = self.root.join("convert");
        fs::create_dir_all(&scripts).map_err(io_err(&scripts))?;
        for (name, text) in [
            ("tflite_to_onnx.py", TFLITE_TO_ONNX_PY),
            ("linearize_onnx.py", LINEARIZE_ONNX_PY),
            ("check_conversion.py", CHECK_CONVERSION_PY),
        ] {
            let p = scripts.join(name);
            fs::write(&p, text).map_err(io_err(&p))?;
        }
        let mut extract = Command::new(self.venv_python());
        extract.arg("-c").arg(
            "import sys, zipfile\nz = zipfile.ZipFile(sys.argv[1])\nfor m, out in zip(sys.argv[2::2], sys.argv[3::2]):\n    open(out, 'wb').write(z.read(m))",
        );
        extract.arg(&wheel);
        for id in ModelId::ALL {
            extract.arg(id.wheel_member()).arg(self.tflite_path(id));
        }
        run_tool("extracting the models from the wheel", &mut extract, "")?;
        for id in ModelId::ALL {
            check_sha256(
                &self.tflite_path(id),
                id.tflite_sha256(),
                "facesolve models fetch --force",
            )?;
        }
        bar.inc(1);

        let mut manifest = Manifest::default();
        for id in ModelId::ALL {
            let (tfl, onnx, jvp, refdir) = (
                self.tflite_path(id),
                self.onnx_path(id),
                self.jvp_path(id),
                self.reference_dir(id),
            );
            bar.set_message(format!("convert {}", id.name()));
            run_tool(
                &format!("converting {} to ONNX", tfl.display()),
                Command::new(self.venv_python())
                    .arg(scripts.join("tflite_to_onnx.py"))
                    .arg(&tfl)
                    .arg(&onnx),
                "",
            )?;
            bar.inc(1);
            bar.set_message(format!("linearise {}", id.name()));
            run_tool(
                &format!("linearising {}", onnx.display()),
                // Also rewrites the forward file with the faster PRelu form (see the script).
                Command::new(self.venv_python())
                    .arg(scripts.join("linearize_onnx.py"))
                    .arg(&onnx)
                    .arg(&jvp)
                    .arg(&onnx),
                "",
            )?;
            bar.inc(1);
            bar.set_message(format!("check {}", id.name()));
            let (lo, hi) = id.input_range();
            let out = run_tool(
                &format!("checking {} against LiteRT", onnx.display()),
                Command::new(self.venv_python())
                    .arg(scripts.join("check_conversion.py"))
                    .arg(&tfl)
                    .arg(&onnx)
                    .arg(&refdir)
                    .arg(format!("--low={lo}"))
                    .arg(format!("--high={hi}"))
                    .arg(format!("--tol={CONVERSION_TOLERANCE}")),
                "",
            )?;
            let err = out
                .lines()
                .find_map(|l| l.strip_prefix("max relative error: "))
                .and_then(|v| v.trim().parse::<f64>().ok())
                .ok_or_else(|| StoreError::Tool {
                    step: "reading the conversion check".into(),
                    detail: format!("no 'max relative error' line in:\n{out}"),
                    hint: String::new(),
                })?;
            tracing::info!("{}: ONNX vs LiteRT max relative error {err:.3e}", id.name());
            bar.inc(1);
            manifest.models.insert(
                id.stem().to_string(),
                ManifestEntry {
                    tflite_sha256: id.tflite_sha256().to_string(),
                    converter_sha256: converter_sha256(),
                    onnx_sha256: sha256_file(&onnx)?,
                    jvp_sha256: sha256_file(&jvp)?,
                    conversion_max_rel_error: err,
                },
            );
            bar.inc(1);
        }
        let path = self.manifest_path();
        let text = serde_json::to_string_pretty(&manifest).expect("manifest serialises");
        fs::write(&path, text).map_err(io_err(&path))?;
        bar.finish_and_clear();
        Ok(self.verify())
    }

    /// Linearises any ONNX model (same op set as `linearize_onnx.py` supports) into the cache,
    /// keyed by its SHA-256, and returns the path of the `_jvp.onnx`. Needs the fetched venv.
    pub fn linearize(&self, onnx: &Path) -> Result<PathBuf, StoreError> {
        let sha = sha256_file(onnx)?;
        let dir = self.root.join("linearized");
        fs::create_dir_all(&dir).map_err(io_err(&dir))?;
        let out = dir.join(format!("{}_jvp.onnx", &sha[..16]));
        // Each linearised file has its SHA-256 beside it; a file that does not match (truncated,
        // corrupted, or from before the sidecar existed) is made again, never loaded.
        let sidecar = out.with_extension("onnx.sha256");
        if out.exists() {
            let recorded = fs::read_to_string(&sidecar).unwrap_or_default();
            let found = sha256_file(&out)?;
            if recorded.trim() == found {
                return Ok(out);
            }
            if !self.venv_python().exists() {
                return Err(StoreError::Checksum {
                    path: out,
                    expected: if recorded.trim().is_empty() {
                        "a recorded SHA-256 (none beside it)".into()
                    } else {
                        recorded.trim().to_string()
                    },
                    found,
                    fix: FETCH,
                });
            }
            tracing::warn!(
                "{}: SHA-256 {found} does not match the recorded {}; linearising again",
                out.display(),
                recorded.trim()
            );
        }
        if !self.venv_python().exists() {
            return Err(StoreError::Missing {
                what: "the converter venv".into(),
                path: self.venv_dir(),
                fix: FETCH,
            });
        }
        // Tests and solver threads may linearise the same file at once: every writer uses its
        // own temporary names and renames into place (atomic on one file system), so readers see
        // either no file or a whole one.
        let unique = unique_suffix();
        let script = dir.join(format!("linearize_onnx.{unique}.py"));
        fs::write(&script, LINEARIZE_ONNX_PY).map_err(io_err(&script))?;
        let tmp = dir.join(format!("{}_jvp.{unique}.partial.onnx", &sha[..16]));
        let ran = run_tool(
            &format!("linearising {}", onnx.display()),
            Command::new(self.venv_python())
                .arg(&script)
                .arg(onnx)
                .arg(&tmp),
            "",
        );
        let _ = fs::remove_file(&script);
        if let Err(e) = ran {
            let _ = fs::remove_file(&tmp);
            return Err(e);
        }
        let made = sha256_file(&tmp)?;
        let tmp_sidecar = dir.join(format!("{}_jvp.{unique}.partial.sha256", &sha[..16]));
        fs::write(&tmp_sidecar, format!("{made}\n")).map_err(io_err(&tmp_sidecar))?;
        fs::rename(&tmp, &out).map_err(io_err(&out))?;
        fs::rename(&tmp_sidecar, &sidecar).map_err(io_err(&sidecar))?;
        Ok(out)
    }

    fn ensure_venv(&self) -> Result<(), StoreError> {
        let marker = self.venv_dir().join("facesolve-requirements.txt");
        let wanted = VENV_REQUIREMENTS.join("\n");
        if self.venv_python().exists() && fs::read_to_string(&marker).is_ok_and(|s| s == wanted) {
            return Ok(());
        }
        let python = std::env::var("FACESOLVE_PYTHON").unwrap_or_else(|_| "python3".into());
        if !self.venv_python().exists() {
            run_tool(
                "creating the converter venv",
                Command::new(&python)
                    .arg("-m")
                    .arg("venv")
                    .arg(self.venv_dir()),
                "A Python 3 with the venv module is needed (set FACESOLVE_PYTHON to choose one).",
            )?;
        }
        run_tool(
            "installing the converter packages with pip",
            Command::new(self.venv_python())
                .args([
                    "-m",
                    "pip",
                    "install",
                    "--quiet",
                    "--disable-pip-version-check",
                ])
                .args(VENV_REQUIREMENTS),
            "Is PyPI reachable? Run `facesolve models fetch` again once it is.",
        )?;
        fs::write(&marker, wanted).map_err(io_err(&marker))?;
        Ok(())
    }

    fn ensure_wheel(&self, force: bool) -> Result<PathBuf, StoreError> {
        let dir = self.root.join("downloads");
        fs::create_dir_all(&dir).map_err(io_err(&dir))?;
        let wheel = dir.join(MEDIAPIPE_WHEEL);
        if !force && wheel.exists() && sha256_file(&wheel)? == MEDIAPIPE_WHEEL_SHA256 {
            return Ok(wheel);
        }
        let _ = fs::remove_file(&wheel);
        run_tool(
            &format!("downloading {MEDIAPIPE_REQUIREMENT} with pip"),
            Command::new(self.venv_python())
                .args(["-m", "pip", "download", "--no-deps", "--only-binary=:all:"])
                .args([
                    "--python-version",
                    "3.11",
                    "--platform",
                    "manylinux_2_17_x86_64",
                ])
                .args([
                    "--disable-pip-version-check",
                    "--quiet",
                    MEDIAPIPE_REQUIREMENT,
                    "-d",
                ])
                .arg(&dir),
            "Offline? Run `facesolve models fetch` again once PyPI is reachable.",
        )?;
        if !wheel.exists() {
            return Err(StoreError::Missing {
                what: format!("the wheel pip downloaded for {MEDIAPIPE_REQUIREMENT}"),
                path: wheel,
                fix: FETCH,
            });
        }
        check_sha256(
            &wheel,
            MEDIAPIPE_WHEEL_SHA256,
            "facesolve models fetch --force",
        )?;
        Ok(wheel)
    }
}

/// A file-name suffix no other writer uses at the same time: process id and a per-process count.
fn unique_suffix() -> String {
    static COUNT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let n = COUNT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    format!("{}-{n}", std::process::id())
}

/// Runs a helper program, returning its stdout; a failure carries the tail of its stderr.
fn run_tool(step: &str, cmd: &mut Command, hint: &str) -> Result<String, StoreError> {
    tracing::debug!("{step}: {cmd:?}");
    let out = cmd.output().map_err(|e| StoreError::Tool {
        step: step.into(),
        detail: format!("could not start {:?}: {e}", cmd.get_program()),
        hint: hint.into(),
    })?;
    if !out.status.success() {
        let err = String::from_utf8_lossy(&out.stderr);
        let tail: Vec<&str> = err.lines().rev().take(12).collect();
        let tail: Vec<&str> = tail.into_iter().rev().collect();
        return Err(StoreError::Tool {
            step: step.into(),
            detail: tail.join("\n"),
            hint: hint.into(),
        });
    }
    Ok(String::from_utf8_lossy(&out.stdout).into_owned())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn missing_models_name_the_fix() {
        let dir =
            std::env::temp_dir().join(format!("facesolve-store-empty-{}", std::process::id()));
        let store = ModelStore::at(&dir);
        let err = store.model(ModelId::FaceMesh).unwrap_err().to_string();
        assert!(err.contains("facesolve models fetch"), "{err}");
        assert!(err.contains("face_landmark.onnx"), "{err}");
        assert!(store.verify().iter().all(|s| s.problem.is_some()));
    }

    #[test]
    fn truncated_linearised_model_is_never_returned() {
        let dir = tempfile::tempdir().unwrap();
        let store = ModelStore::at(dir.path());
        let onnx = dir.path().join("model.onnx");
        fs::write(&onnx, b"an onnx model").unwrap();
        let sha = sha256_file(&onnx).unwrap();
        let out = dir
            .path()
            .join(format!("linearized/{}_jvp.onnx", &sha[..16]));
        fs::create_dir_all(out.parent().unwrap()).unwrap();
        let body = b"a linearised model, whole".to_vec();
        fs::write(&out, &body).unwrap();
        let sidecar = out.with_extension("onnx.sha256");
        fs::write(&sidecar, sha256_file(&out).unwrap()).unwrap();
        assert_eq!(store.linearize(&onnx).unwrap(), out);
        // Truncated: with no converter to make it again, an error naming the file.
        fs::write(&out, &body[..10]).unwrap();
        let err = store.linearize(&onnx).unwrap_err();
        assert!(matches!(err, StoreError::Checksum { .. }), "{err}");
        let shown = err.to_string();
        assert!(shown.contains(&*out.to_string_lossy()), "{shown}");
        assert!(shown.contains("facesolve models fetch"), "{shown}");
        // No SHA-256 recorded beside it: not trusted either.
        fs::write(&out, &body).unwrap();
        fs::remove_file(&sidecar).unwrap();
        assert!(store.linearize(&onnx).is_err());
    }

    #[test]
    fn corrupted_model_is_a_checksum_error() {
        let dir = std::env::temp_dir().join(format!("facesolve-store-bad-{}", std::process::id()));
        let store = ModelStore::at(&dir);
        fs::create_dir_all(store.models_dir()).unwrap();
        fs::write(store.onnx_path(ModelId::FaceMesh), b"not a model").unwrap();
        fs::write(store.jvp_path(ModelId::FaceMesh), b"not a model").unwrap();
        let mut m = Manifest::default();
        m.models.insert(
            "face_landmark".into(),
            ManifestEntry {
                tflite_sha256: ModelId::FaceMesh.tflite_sha256().into(),
                converter_sha256: converter_sha256(),
                onnx_sha256: "00".repeat(32),
                jvp_sha256: "00".repeat(32),
                conversion_max_rel_error: 0.0,
            },
        );
        fs::write(store.manifest_path(), serde_json::to_string(&m).unwrap()).unwrap();
        let err = store.model(ModelId::FaceMesh).unwrap_err();
        assert!(matches!(err, StoreError::Checksum { .. }), "{err}");
        assert!(err.to_string().contains("facesolve models fetch"));
        fs::remove_dir_all(&dir).unwrap();
    }
}
