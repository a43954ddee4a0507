//! Measurements behind `facesolve bench solver`: NIST StRD accuracy, chain scaling, and the
//! Ceres peer run on files this module writes.

use std::path::Path;
use std::process::Command;
use std::time::Instant;

use serde::Serialize;

use super::nist::{NistError, NistProblem, lre};
use crate::solver::SolverError;

#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    #[error("{path}: {message}")]
    Io {
        path: std::path::PathBuf,
        message: String,
    },
    #[error(transparent)]
    Nist(#[from] NistError),
    #[error(transparent)]
    Solver(#[from] SolverError),
    #[error("{harness}: {message}")]
    Peer {
        harness: std::path::PathBuf,
        message: String,
    },
}
use crate::solver::{DoglegType, LinearSolverType, SolverOptions, Summary};

/// The settings used for every NIST problem (the same for all 27, no per-problem tuning):
/// tolerances at the limit of double precision, a generous iteration cap, Jacobi scaling on,
/// a moderate initial radius, Moré's monotone scaling and the pure Gauss-Newton step while
/// JᵀJ factorises. `ceres_default_nist_options` is the same with Ceres's trust-region
/// defaults, for comparison.
pub fn nist_options() -> SolverOptions {
    SolverOptions {
        initial_trust_region_radius: 100.0,
        monotone_scaling: true,
        min_regularization: 0.0,
        ..ceres_default_nist_options()
    }
}

/// Tight tolerances, otherwise Ceres's defaults (radius 1e4, μ ≥ 1e-8, per-iteration D).
pub fn ceres_default_nist_options() -> SolverOptions {
    SolverOptions {
        max_iterations: 3000,
        function_tolerance: 1e-15,
        gradient_tolerance: 1e-20,
        parameter_tolerance: 1e-15,
        ..SolverOptions::default()
    }
}

/// The settings used on both sides of the Ceres comparison.
pub fn peer_options() -> SolverOptions {
    SolverOptions {
        max_iterations: 100,
        function_tolerance: 1e-10,
        gradient_tolerance: 1e-10,
        parameter_tolerance: 1e-10,
        ..SolverOptions::default()
    }
}

#[derive(Clone, Debug, Serialize)]
pub struct NistResult {
    pub problem: String,
    pub settings: String,
    pub difficulty: String,
    pub start: usize,
    pub dogleg: String,
    /// Correct significant digits: the minimum LRE over the parameters.
    pub lre_parameters: f64,
    pub lre_each: Vec<f64>,
    pub parameters: Vec<f64>,
    pub certified: Vec<f64>,
    /// Σ r² at the file's certified parameters: a check of the file itself.
    pub rss_at_certified: f64,
    pub lre_rss: f64,
    pub iterations: usize,
    pub successful_steps: usize,
    pub termination: String,
    pub final_rss: f64,
    pub certified_rss: f64,
    pub seconds: f64,
}

pub fn run_nist(
    problem: &NistProblem,
    start: usize,
    options: &SolverOptions,
    settings: &str,
) -> NistResult {
    let (mut p, b) = problem.build(&problem.starts[start - 1]);
    let t = Instant::now();
    let outcome = p.solve(options);
    let seconds = t.elapsed().as_secs_f64();
    let params = p.parameters(b).to_vec();
    let lre_each: Vec<f64> = params
        .iter()
        .zip(&problem.certified)
        .zip(&problem.certified_digits)
        .map(|((v, c), d)| lre(*v, *c, *d))
        .collect();
    let rss = problem.rss(&params);
    let (iterations, successful_steps, termination) = match &outcome {
        Ok(s) => (
            s.num_iterations(),
            s.num_successful_steps,
            format!("{:?}: {}", s.termination, s.message),
        ),
        Err(e) => (0, 0, format!("error: {e}")),
    };
    NistResult {
        problem: problem.name.clone(),
        settings: settings.to_string(),
        parameters: params.clone(),
        certified: problem.certified.clone(),
        rss_at_certified: problem.rss(&problem.certified),
        difficulty: problem.difficulty.clone(),
        start,
        dogleg: format!("{:?}", options.dogleg_type),
        lre_parameters: lre_each.iter().copied().fold(f64::INFINITY, f64::min),
        lre_each,
        lre_rss: lre(rss, problem.certified_rss, problem.certified_rss_digits),
        iterations,
        successful_steps,
        termination,
        final_rss: rss,
        certified_rss: problem.certified_rss,
        seconds,
    }
}

/// Every `.dat` file in `dir`, sorted by name.
pub fn load_nist_dir(dir: &Path) -> Result<Vec<NistProblem>, BenchError> {
    let mut paths: Vec<_> = std::fs::read_dir(dir)
        .map_err(|e| BenchError::Io {
            path: dir.to_path_buf(),
            message: e.to_string(),
        })?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "dat"))
        .collect();
    paths.sort();
    if paths.is_empty() {
        return Err(BenchError::Io {
            path: dir.to_path_buf(),
            message: "no NIST .dat files".into(),
        });
    }
    paths.iter().map(|p| Ok(NistProblem::load(p)?)).collect()
}

#[derive(Clone, Debug, Serialize)]
pub struct RunStats {
    /// The linear solver that ran (ours: the one `Auto` resolved to; Ceres: as requested).
    pub linear_solver: String,
    pub seconds_median: f64,
    pub seconds_all: Vec<f64>,
    pub iterations: usize,
    pub initial_cost: f64,
    pub final_cost: f64,
    pub termination: String,
}

pub fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let n = s.len();
    if n == 0 {
        f64::NAN
    } else if n % 2 == 1 {
        s[n / 2]
    } else {
        0.5 * (s[n / 2 - 1] + s[n / 2])
    }
}

/// Solves a freshly built problem `runs` times; the time is the solver's own (problem
/// construction excluded, as on the Ceres side).
pub fn time_solves(
    runs: usize,
    build: impl Fn() -> crate::solver::Problem,
    options: &SolverOptions,
) -> Result<RunStats, BenchError> {
    let mut seconds = Vec::new();
    let mut last: Option<Summary> = None;
    for _ in 0..runs.max(1) {
        let mut p = build();
        let s = p.solve(options)?;
        tracing::debug!("solver summary:\n{}", s.full_report());
        seconds.push(s.total_time.as_secs_f64());
        last = Some(s);
    }
    let s = last.expect("at least one run");
    Ok(RunStats {
        linear_solver: solver_name(s.linear_solver_used).to_string(),
        seconds_median: median(&seconds),
        seconds_all: seconds,
        iterations: s.num_iterations(),
        initial_cost: s.initial_cost,
        final_cost: s.final_cost,
        termination: format!("{:?}: {}", s.termination, s.message),
    })
}

/// What the Ceres harness prints (one JSON object).
#[derive(Clone, Debug, serde::Deserialize, Serialize)]
pub struct CeresRun {
    pub iterations: usize,
    pub initial_cost: f64,
    pub final_cost: f64,
    pub seconds: f64,
    pub termination: String,
}

/// Runs the harness `runs` times on `problem_file` with the peer settings and Ceres's
/// `linear_solver` (`sparse_normal_cholesky`, `sparse_schur`, `dense_schur`).
pub fn run_ceres(
    harness: &Path,
    problem_file: &Path,
    runs: usize,
    threads: usize,
    linear_solver: &str,
) -> Result<RunStats, BenchError> {
    let o = peer_options();
    let mut seconds = Vec::new();
    let mut last = None;
    for _ in 0..runs.max(1) {
        let out = Command::new(harness)
            .arg(problem_file)
            .args(["--max-iterations", &o.max_iterations.to_string()])
            .args(["--function-tolerance", &o.function_tolerance.to_string()])
            .args(["--gradient-tolerance", &o.gradient_tolerance.to_string()])
            .args(["--parameter-tolerance", &o.parameter_tolerance.to_string()])
            .args(["--threads", &threads.to_string()])
            .args(["--linear-solver", linear_solver])
            .output()
            .map_err(|e| BenchError::Peer {
                harness: harness.to_path_buf(),
                message: e.to_string(),
            })?;
        if !out.status.success() {
            return Err(BenchError::Peer {
                harness: harness.to_path_buf(),
                message: format!(
                    "failed on {}: {}",
                    problem_file.display(),
                    String::from_utf8_lossy(&out.stderr)
                ),
            });
        }
        let text = String::from_utf8_lossy(&out.stdout);
        let line = text
            .lines()
            .rev()
            .find(|l| l.trim_start().starts_with('{'))
            .unwrap_or("");
        let run: CeresRun = serde_json::from_str(line).map_err(|e| BenchError::Peer {
            harness: harness.to_path_buf(),
            message: format!("unreadable output ({e}): {text}"),
        })?;
        seconds.push(run.seconds);
        last = Some(run);
    }
    let r = last.expect("at least one run");
    Ok(RunStats {
        linear_solver: linear_solver.to_string(),
        seconds_median: median(&seconds),
        seconds_all: seconds,
        iterations: r.iterations,
        initial_cost: r.initial_cost,
        final_cost: r.final_cost,
        termination: r.termination,
    })
}

/// Least-squares line y = a + b x; returns (a, b).
pub fn linear_fit(x: &[f64], y: &[f64]) -> (f64, f64) {
    let n = x.len() as f64;
    let mx = x.iter().sum::<f64>() / n;
    let my = y.iter().sum::<f64>() / n;
    let sxy: f64 = x.iter().zip(y).map(|(a, b)| (a - mx) * (b - my)).sum();
    let sxx: f64 = x.iter().map(|a| (a - mx) * (a - mx)).sum();
    let b = if sxx > 0.0 { sxy / sxx } else { 0.0 };
    (my - b * mx, b)
}

pub fn dogleg_name(t: DoglegType) -> &'static str {
    match t {
        DoglegType::Traditional => "traditional",
        DoglegType::Subspace => "subspace",
    }
}

pub fn solver_name(t: LinearSolverType) -> &'static str {
    match t {
        LinearSolverType::Auto => "auto",
        LinearSolverType::DenseCholesky => "dense_cholesky",
        LinearSolverType::SparseCholesky => "sparse_cholesky",
        LinearSolverType::BlockTridiagonal => "block_tridiagonal",
        LinearSolverType::Schur => "schur",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fit_and_median() {
        let (a, b) = linear_fit(&[1.0, 2.0, 3.0], &[3.0, 5.0, 7.0]);
        assert!((a - 1.0).abs() < 1e-12 && (b - 2.0).abs() < 1e-12);
        assert_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&[4.0, 1.0, 2.0, 3.0]), 2.5);
    }
}
