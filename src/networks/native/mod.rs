//! The native execution engine: a second [`TensorEngine`] for the small op set of the converted
//! MediaPipe graphs (conv 1x1 / depthwise / small dense, PReLU and ReLU, add, 2x2 max-pool,
//! channel pad, transposes, reshape, concat), several times faster than tract on them
//! (docs/benchmarks.md, "Networks"), with a forward-mode JVP that pushes all P tangents through
//! each op as one batch. It reads the same converted ONNX file as the tract engine.
//! Graphs outside its op set are refused with [`NativeError::Unsupported`]; `Network` then uses
//! tract. The choice: `FACESOLVE_ENGINE=native|tract` (default native), see [`EngineKind`].
//! Its hand-written kernels come in three sets chosen at run time, see [`Kernels`].

#[cfg(target_arch = "x86_64")]
mod avx2;
#[cfg(target_arch = "x86_64")]
mod avx512;
mod exec;
mod kernels;
mod plan;
mod team;
#[cfg(target_arch = "x86_64")]
mod tiling;

use std::path::Path;
use std::sync::{Mutex, OnceLock};

use super::tensor::{EngineError, Tensor, TensorEngine, TensorJvp};

/// Which engine runs a [`super::Network`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum EngineKind {
    /// The native engine where the graph is supported, else tract.
    Native,
    /// tract-onnx and the linearised graph.
    Tract,
}

/// The environment variable choosing the engine.
pub const ENGINE_ENV: &str = "FACESOLVE_ENGINE";

impl EngineKind {
    /// `FACESOLVE_ENGINE` (`native` or `tract`, case-insensitive); unset or empty: native.
    pub fn from_env() -> Result<Self, String> {
        match std::env::var(ENGINE_ENV) {
            Err(_) => Ok(EngineKind::Native),
            Ok(s) => s.parse(),
        }
    }
    pub fn name(self) -> &'static str {
        match self {
            EngineKind::Native => "native",
            EngineKind::Tract => "tract",
        }
    }
}

impl std::str::FromStr for EngineKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s.trim().to_ascii_lowercase().as_str() {
            "" | "native" => Ok(EngineKind::Native),
            "tract" => Ok(EngineKind::Tract),
            other => Err(format!(
                "{ENGINE_ENV}={other:?}: expected \"native\" or \"tract\""
            )),
        }
    }
}

/// Which set of kernels the native engine's convolutions, depthwise convolutions and max-pool
/// tangents run on. All three give the same values up to f32 rounding; the tests check every set
/// the CPU has against the f64 interpreter.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Kernels {
    /// Loops the compiler vectorises and the `gemm` crate: any CPU.
    Portable,
    /// Hand-written AVX2 + FMA register tiles (x86-64 from about 2013 on).
    Avx2,
    /// Hand-written AVX-512F register tiles with lane masks.
    Avx512,
}

/// The environment variable forcing a kernel set: `portable`, `avx2`, `avx512` or `auto`.
pub const KERNELS_ENV: &str = "FACESOLVE_KERNELS";

impl Kernels {
    pub const ALL: [Kernels; 3] = [Kernels::Avx512, Kernels::Avx2, Kernels::Portable];

    pub fn name(self) -> &'static str {
        match self {
            Kernels::Portable => "portable",
            Kernels::Avx2 => "avx2",
            Kernels::Avx512 => "avx512",
        }
    }

    /// Whether this CPU runs the set.
    pub fn is_available(self) -> bool {
        match self {
            Kernels::Portable => true,
            #[cfg(target_arch = "x86_64")]
            Kernels::Avx2 => avx2::available(),
            #[cfg(target_arch = "x86_64")]
            Kernels::Avx512 => avx512::available(),
            #[cfg(not(target_arch = "x86_64"))]
            _ => false,
        }
    }

    /// The sets this CPU runs, fastest first.
    pub fn available() -> Vec<Kernels> {
        Self::ALL.into_iter().filter(|k| k.is_available()).collect()
    }

    /// The fastest set this CPU runs.
    pub fn best() -> Kernels {
        Self::available()[0]
    }

    /// `FACESOLVE_KERNELS`; unset, empty or `auto`: [`Kernels::best`]. A set this CPU lacks is
    /// an error, so a forced path never silently measures or tests another one.
    pub fn from_env() -> Result<Self, String> {
        match std::env::var(KERNELS_ENV) {
            Err(_) => Ok(Self::best()),
            Ok(s) if matches!(s.trim().to_ascii_lowercase().as_str(), "" | "auto") => {
                Ok(Self::best())
            }
            Ok(s) => {
                let k: Kernels = s.parse()?;
                k.check()?;
                Ok(k)
            }
        }
    }

    /// An error naming what the CPU runs when it cannot run `self`.
    pub fn check(self) -> Result<(), String> {
        if self.is_available() {
            return Ok(());
        }
        let have: Vec<&str> = Self::available().iter().map(|k| k.name()).collect();
        Err(format!(
            "{KERNELS_ENV}={}: this CPU cannot run those kernels (it runs: {})",
            self.name(),
            have.join(", ")
        ))
    }
}

impl std::str::FromStr for Kernels {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s.trim().to_ascii_lowercase().as_str() {
            "portable" => Ok(Kernels::Portable),
            "avx2" => Ok(Kernels::Avx2),
            "avx512" | "avx-512" => Ok(Kernels::Avx512),
            other => Err(format!(
                "{KERNELS_ENV}={other:?}: expected \"portable\", \"avx2\", \"avx512\" or \"auto\""
            )),
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum NativeError {
    /// `FACESOLVE_KERNELS` names no kernel set, or one this CPU cannot run.
    #[error("{0}")]
    Kernels(String),
    #[error("{path}: cannot read ONNX model: {detail}")]
    Load {
        path: std::path::PathBuf,
        detail: String,
    },
    /// The graph uses something outside the native op set.
    #[error("{model}: not supported by the native engine: {detail}")]
    Unsupported { model: String, detail: String },
}

/// One op's median time in [`NativeNetwork::profile`].
#[derive(Clone, Debug)]
pub struct OpTime {
    /// `conv1x1`, `depthwise`, `conv`, `add`, `maxpool`, `pad`, ...
    pub kind: &'static str,
    /// The kind with its shapes.
    pub op: String,
    pub seconds: f64,
}

/// A loaded plan with its reusable workspaces.
pub struct NativeNetwork {
    name: String,
    plan: plan::Plan,
    /// Free workspaces; a call takes one (or makes one) and gives it back.
    pool: Mutex<Vec<exec::Workspace>>,
    /// The kernel set every call runs (one this CPU has).
    kernels: Kernels,
}

impl std::fmt::Debug for NativeNetwork {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("NativeNetwork")
            .field("name", &self.name)
            .field("input_shape", &self.plan.input_shape)
            .field("ops", &self.plan.ops.len())
            .finish()
    }
}

/// The engine's own thread pool, sized like tract's (`FACESOLVE_THREADS`, else all cores).
fn thread_pool() -> &'static rayon::ThreadPool {
    static POOL: OnceLock<rayon::ThreadPool> = OnceLock::new();
    POOL.get_or_init(|| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(super::engine::thread_count())
            .thread_name(|i| format!("facesolve-native-{i}"))
            .build()
            .expect("building the native engine's thread pool")
    })
}

impl NativeNetwork {
    /// Reads an ONNX file and plans it, on the kernels `FACESOLVE_KERNELS` asks for (default:
    /// the fastest this CPU has).
    pub fn load(path: &Path) -> Result<Self, NativeError> {
        let kernels = Kernels::from_env().map_err(NativeError::Kernels)?;
        let name = super::engine::model_name(path);
        let plan = plan::plan_for_path(path).map_err(|e| match e {
            plan::PlanError::Load(detail) => NativeError::Load {
                path: path.into(),
                detail,
            },
            plan::PlanError::Unsupported(u) => NativeError::Unsupported {
                model: name.clone(),
                detail: u.0,
            },
        })?;
        tracing::debug!(
            "{name}: native plan of {} ops over {} buffers, {} kernels",
            plan.ops.len(),
            plan.slot_len.len(),
            kernels.name()
        );
        Ok(Self {
            name,
            plan,
            pool: Mutex::new(Vec::new()),
            kernels,
        })
    }

    /// The same network on another kernel set; an error if this CPU cannot run it.
    pub fn with_kernels(mut self, kernels: Kernels) -> Result<Self, NativeError> {
        kernels.check().map_err(NativeError::Kernels)?;
        self.kernels = kernels;
        // Workspaces keep kernel-specific gates.
        self.pool.get_mut().expect("workspace pool").clear();
        Ok(self)
    }

    /// The kernel set calls run on.
    pub fn kernels(&self) -> Kernels {
        self.kernels
    }

    /// The plan's ops by kind, e.g. `conv1x1 22, depthwise 20, ...` (for logs and tests).
    pub fn op_summary(&self) -> String {
        let mut counts: Vec<(&str, usize)> = Vec::new();
        for op in &self.plan.ops {
            match counts.iter_mut().find(|(k, _)| *k == op.kind()) {
                Some((_, n)) => *n += 1,
                None => counts.push((op.kind(), 1)),
            }
        }
        counts
            .iter()
            .map(|(k, n)| format!("{k} {n}"))
            .collect::<Vec<_>>()
            .join(", ")
    }

    /// Per op of the plan, in order: its description and the median seconds it took over
    /// `reps` calls of the forward pass (`tangents` None) or of the JVP with those tangents.
    pub fn profile(
        &self,
        x: &Tensor,
        tangents: Option<&Tensor>,
        reps: usize,
    ) -> Result<Vec<OpTime>, EngineError> {
        self.check_input(x)?;
        if let Some(t) = tangents {
            // Validates the tangents' shape and warms the workspace up.
            self.jvp(x, t)?;
        } else {
            self.forward(x)?;
        }
        let n = self.plan.ops.len();
        let mut times = vec![Vec::with_capacity(reps); n];
        for _ in 0..reps.max(1) {
            let record = |i: usize, s: f64| times[i].push(s);
            match tangents {
                None => {
                    self.with_workspace(|ws| exec::forward_timed(&self.plan, ws, &x.data, record));
                }
                Some(t) => {
                    let p = t.shape[0];
                    self.with_workspace(|ws| {
                        exec::jvp_timed(&self.plan, ws, &x.data, &t.data, p, record)
                    });
                }
            }
        }
        Ok(self
            .plan
            .ops
            .iter()
            .zip(times)
            .map(|(op, mut t)| {
                t.sort_by(f64::total_cmp);
                OpTime {
                    kind: op.kind(),
                    op: op.describe(),
                    seconds: t[t.len() / 2],
                }
            })
            .collect())
    }

    pub fn output_names(&self) -> Vec<String> {
        self.plan.outputs.iter().map(|o| o.name.clone()).collect()
    }

    fn with_workspace<R>(&self, f: impl FnOnce(&mut exec::Workspace) -> R + Send) -> R
    where
        R: Send,
    {
        let mut ws = self
            .pool
            .lock()
            .expect("workspace pool")
            .pop()
            .unwrap_or_else(|| exec::Workspace::new(self.plan.slot_len.len(), self.kernels));
        let pool = thread_pool();
        // Wake every worker at once: idle (virtual) cores take tens of microseconds to come
        // back, and the first op would otherwise wait for the second worker after the first.
        pool.spawn_broadcast(|_| {});
        let r = pool.install(|| f(&mut ws));
        self.pool.lock().expect("workspace pool").push(ws);
        r
    }

    fn err(&self, detail: String) -> EngineError {
        EngineError {
            model: self.name.clone(),
            detail,
        }
    }

    fn check_input(&self, x: &Tensor) -> Result<(), EngineError> {
        if x.shape != self.plan.input_shape || x.data.len() != x.shape.iter().product::<usize>() {
            return Err(self.err(format!(
                "input has shape {:?}, expected {:?}",
                x.shape, self.plan.input_shape
            )));
        }
        Ok(())
    }
}

impl TensorEngine for NativeNetwork {
    fn name(&self) -> &str {
        &self.name
    }
    fn input_shape(&self) -> Vec<usize> {
        self.plan.input_shape.clone()
    }
    fn output_shapes(&self) -> Vec<Vec<usize>> {
        self.plan.outputs.iter().map(|o| o.shape.clone()).collect()
    }
    fn forward(&self, x: &Tensor) -> Result<Vec<Tensor>, EngineError> {
        self.check_input(x)?;
        let outs = if self.kernels == Kernels::Portable {
            self.with_workspace(|ws| exec::forward(&self.plan, ws, &x.data))
        } else {
            // The hand-written kernels' forward runs on the spinning team led by this thread:
            // handing it to rayon's pool would only add a wake-up, and the woken idle worker
            // would spin against the team's helper for the other core.
            let mut ws = self
                .pool
                .lock()
                .expect("workspace pool")
                .pop()
                .unwrap_or_else(|| exec::Workspace::new(self.plan.slot_len.len(), self.kernels));
            let outs = exec::forward(&self.plan, &mut ws, &x.data);
            self.pool.lock().expect("workspace pool").push(ws);
            outs
        };
        Ok(outs
            .into_iter()
            .zip(&self.plan.outputs)
            .map(|(data, o)| Tensor {
                shape: o.shape.clone(),
                data,
            })
            .collect())
    }
    fn jvp(&self, x: &Tensor, tangents: &Tensor) -> Result<TensorJvp, EngineError> {
        self.check_input(x)?;
        let p = tangents.shape.first().copied().unwrap_or(0);
        let mut want = self.plan.input_shape.clone();
        want[0] = p;
        if p == 0 || tangents.shape != want || tangents.data.len() != want.iter().product::<usize>()
        {
            return Err(self.err(format!(
                "tangents have shape {:?}, expected {want:?} with P >= 1",
                tangents.shape
            )));
        }
        let (outs, tans) =
            self.with_workspace(|ws| exec::jvp(&self.plan, ws, &x.data, &tangents.data, p));
        let outputs = outs
            .into_iter()
            .zip(&self.plan.outputs)
            .map(|(data, o)| Tensor {
                shape: o.shape.clone(),
                data,
            })
            .collect();
        let tangents = tans
            .into_iter()
            .zip(&self.plan.outputs)
            .map(|(data, o)| {
                let mut shape = o.shape.clone();
                shape[0] = p;
                Tensor { shape, data }
            })
            .collect();
        Ok(TensorJvp { outputs, tangents })
    }
}

#[cfg(test)]
mod tests;
