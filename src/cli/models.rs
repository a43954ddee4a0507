//! `facesolve models fetch|list|verify`: the pinned pretrained networks in the user's cache.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, bail};
use clap::Subcommand;
use facesolve::networks::crop::FloatImage;
use facesolve::networks::landmarks::{FACEMESH_SIZE, Layout, crop_tensor};
use facesolve::networks::ndarray::{ArrayD, IxDyn};
use facesolve::networks::store::{ModelStatus, ModelStore, astronaut_png, cache_root};
use facesolve::networks::test_tangents;
use facesolve::networks::{EngineKind, Kernels, ModelId, Network};

#[derive(Subcommand)]
pub enum ModelsCommand {
    /// Download the pinned mediapipe wheel with pip, extract, verify, convert to ONNX and check
    /// against LiteRT (into $FACESOLVE_CACHE, default ~/.cache/facesolve).
    Fetch {
        /// Download and convert again even if the cache verifies.
        #[arg(long)]
        force: bool,
    },
    /// The models, their files and whether they verify.
    List,
    /// Check every model file's SHA-256; fails if any is missing or corrupted.
    Verify,
    /// Time FaceMesh's forward pass and JVPs on the astronaut crop with both engines
    /// (benchmarks/networks/).
    Bench {
        /// Timed calls per figure (after warm-up); the median is reported.
        #[arg(long, default_value_t = 30)]
        reps: usize,
        /// Tangent counts P to time the JVP with.
        #[arg(long, value_delimiter = ',', default_value = "6,12,24")]
        tangents: Vec<usize>,
        /// Write the FaceMesh input used (raw little-endian f32, 1x192x192x3) here, for LiteRT.
        #[arg(long)]
        save_input: Option<PathBuf>,
    },
    /// Per-op times of the native engine on the FaceMesh astronaut crop: the forward pass, or
    /// the JVP with `--tangents P`; ops sorted by time, then totals per op kind.
    Profile {
        /// Timed calls (after warm-up); each op's median is reported.
        #[arg(long, default_value_t = 50)]
        reps: usize,
        /// Profile the JVP with this many tangents instead of the forward pass.
        #[arg(long)]
        tangents: Option<usize>,
    },
}

fn print_status(s: &[ModelStatus]) {
    for m in s {
        let state = m.problem.as_deref().unwrap_or("ok");
        println!("{:<10} {}", m.id.name(), state);
        println!("{:<10} onnx {}", "", m.onnx.display());
        println!("{:<10} jvp  {}", "", m.jvp.display());
        if let Some(e) = &m.entry {
            println!(
                "{:<10} tflite sha256 {}, ONNX vs LiteRT max relative error {:.2e}",
                "", e.tflite_sha256, e.conversion_max_rel_error
            );
        }
    }
}

pub fn run(cmd: ModelsCommand) -> anyhow::Result<()> {
    let store = ModelStore::at(cache_root()?);
    match cmd {
        ModelsCommand::Fetch { force } => {
            let status = store.fetch(force)?;
            print_status(&status);
            if status.iter().any(|s| s.problem.is_some()) {
                bail!("some models do not verify after fetching");
            }
        }
        ModelsCommand::List => {
            print_status(&store.verify());
            // Missing models are what `list` shows; a manifest that is there but unreadable is
            // an error.
            match store.manifest() {
                Ok(_) | Err(facesolve::networks::StoreError::Missing { .. }) => {}
                Err(e) => return Err(e.into()),
            }
        }
        ModelsCommand::Verify => {
            let status = store.verify();
            print_status(&status);
            let problems: Vec<&str> = status.iter().filter_map(|s| s.problem.as_deref()).collect();
            if let Some(first) = problems.first() {
                bail!(
                    "{} model(s) missing or corrupted (first: {first}); run `facesolve models fetch`",
                    problems.len()
                );
            }
        }
        ModelsCommand::Bench {
            reps,
            tangents,
            save_input,
        } => bench(&store, reps, &tangents, save_input)?,
        ModelsCommand::Profile { reps, tangents } => profile(&store, reps, tangents)?,
    }
    Ok(())
}

fn median_ms(reps: usize, mut f: impl FnMut() -> anyhow::Result<()>) -> anyhow::Result<f64> {
    let mut t = Vec::with_capacity(reps);
    for _ in 0..reps {
        let start = Instant::now();
        f()?;
        t.push(start.elapsed().as_secs_f64() * 1e3);
    }
    t.sort_by(f64::total_cmp);
    Ok(t[t.len() / 2])
}

/// The astronaut face crop FaceMesh runs on in tests/networks.rs, as a 1x192x192x3 input.
fn facemesh_input() -> anyhow::Result<ArrayD<f32>> {
    let path = astronaut_png()?;
    let img = image::open(&path)
        .with_context(|| path.display().to_string())?
        .to_rgb8();
    let crop = image::imageops::crop_imm(&img, 155, 58, 142, 142).to_image();
    let side = FACEMESH_SIZE as u32;
    let crop = image::imageops::resize(&crop, side, side, image::imageops::FilterType::Triangle);
    let x = crop_tensor(
        &FloatImage::from_rgb8(&crop),
        Layout::Nhwc,
        (0.0, 1.0),
        true,
    );
    Ok(ArrayD::from_shape_vec(IxDyn(&x.shape), x.data)?)
}

/// Prints the native engine's per-op medians, slowest first, and the totals per op kind.
fn profile(store: &ModelStore, reps: usize, tangents: Option<usize>) -> anyhow::Result<()> {
    use facesolve::networks::tensor::{Tensor, TensorEngine};
    let x = facemesh_input()?;
    let files = store.model(ModelId::FaceMesh)?;
    let net = facesolve::networks::NativeNetwork::load(&files.onnx)?;
    let kernels = net.kernels().name();
    let x = Tensor {
        shape: x.shape().to_vec(),
        data: x.iter().copied().collect(),
    };
    let t = tangents.map(|p| {
        let t = test_tangents(&x.shape, p);
        Tensor {
            shape: t.shape().to_vec(),
            data: t.iter().copied().collect(),
        }
    });
    for _ in 0..5 {
        match &t {
            None => drop(net.forward(&x)?),
            Some(t) => drop(net.jvp(&x, t)?),
        }
    }
    let ops = net.profile(&x, t.as_ref(), reps)?;
    let mut calls = Vec::with_capacity(reps);
    for _ in 0..reps.max(1) {
        let start = Instant::now();
        match &t {
            None => drop(net.forward(&x)?),
            Some(t) => drop(net.jvp(&x, t)?),
        }
        calls.push(start.elapsed().as_secs_f64() * 1e3);
    }
    calls.sort_by(f64::total_cmp);
    let (whole, fastest) = (calls[calls.len() / 2], calls[0]);
    let total: f64 = ops.iter().map(|o| o.seconds).sum();
    let what = tangents.map_or("forward".to_string(), |p| format!("JVP P={p}"));
    println!(
        "FaceMesh native {what}, {kernels} kernels: whole call median {whole:.3} ms (fastest {fastest:.3}), sum of per-op medians {:.3} ms over {} ops ({} threads)",
        total * 1e3,
        ops.len(),
        facesolve::networks::engine::thread_count()
    );
    let mut by_kind: Vec<(&str, f64, usize)> = Vec::new();
    for o in &ops {
        match by_kind.iter_mut().find(|(k, _, _)| *k == o.kind) {
            Some(e) => {
                e.1 += o.seconds;
                e.2 += 1;
            }
            None => by_kind.push((o.kind, o.seconds, 1)),
        }
    }
    by_kind.sort_by(|a, b| b.1.total_cmp(&a.1));
    for (k, s, n) in &by_kind {
        println!(
            "  {k:<18} {n:>3} ops {:>8.3} ms {:>5.1}%",
            s * 1e3,
            100.0 * s / total
        );
    }
    println!("per op, in plan order:");
    for (i, o) in ops.iter().enumerate() {
        println!("  {i:>3} {:>8.1} us  {}", o.seconds * 1e6, o.op);
    }
    Ok(())
}

/// Prints one JSON object: medians in ms of FaceMesh forward and JVP per P, on the astronaut
/// face crop (the same crop as tests/networks.rs), for each engine (tract, native).
fn bench(
    store: &ModelStore,
    reps: usize,
    ps: &[usize],
    save_input: Option<PathBuf>,
) -> anyhow::Result<()> {
    let reps = reps.max(1);
    let x = facemesh_input()?;
    if let Some(out) = save_input {
        let bytes: Vec<u8> = x.iter().flat_map(|v| v.to_le_bytes()).collect();
        std::fs::write(&out, bytes).with_context(|| out.display().to_string())?;
    }
    let files = store.model(ModelId::FaceMesh)?;
    let mut engines = Vec::new();
    // Every kernel set the CPU runs, fastest first, unless FACESOLVE_KERNELS picks one.
    let sets = match std::env::var(facesolve::networks::native::KERNELS_ENV) {
        Ok(s) if !matches!(s.trim().to_ascii_lowercase().as_str(), "" | "auto") => {
            vec![Kernels::from_env().map_err(anyhow::Error::msg)?]
        }
        _ => Kernels::available(),
    };
    let runs = sets
        .into_iter()
        .map(|k| (EngineKind::Native, Some(k)))
        .chain(std::iter::once((EngineKind::Tract, None)));
    for (kind, kernels) in runs {
        let mut net = Network::from_files_with(&files.onnx, &files.jvp, kind)?;
        if net.engine() != kind {
            bail!("FaceMesh does not run on the {} engine", kind.name());
        }
        if let (Some(k), Some(native)) = (kernels, net.native.take()) {
            net.native = Some(native.with_kernels(k)?);
        }
        if kind == EngineKind::Tract {
            net.linear.prepare(ps)?;
        }
        for _ in 0..5 {
            net.forward(x.view())?;
        }
        let forward = median_ms(reps, || Ok(net.forward(x.view()).map(|_| ())?))?;
        let mut jvp = Vec::new();
        for &p in ps {
            let t = test_tangents(x.shape(), p);
            net.jvp(x.view(), t.view())?;
            let ms = median_ms(reps.div_ceil(2), || {
                Ok(net.jvp(x.view(), t.view()).map(|_| ())?)
            })?;
            jvp.push(serde_json::json!({"p": p, "ms": ms, "per_tangent_over_forward": (ms - forward) / p as f64 / forward}));
        }
        let name = match kernels {
            None => "tract-onnx 0.23.10".to_string(),
            Some(k) => format!("native {}", k.name()),
        };
        engines.push(serde_json::json!({"engine": name, "forward_ms": forward, "jvp": jvp}));
    }
    let threads = facesolve::networks::engine::thread_count();
    println!(
        "{}",
        serde_json::json!({"threads": threads, "reps": reps, "engines": engines})
    );
    Ok(())
}
