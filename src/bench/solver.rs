//! Measurements behind `facesolve bench solver`: NIST StRD accuracy, chain scaling, and the
//! Ceres peer run on files this module writes.

use std::path::Path;
use std::process::Command;
use std::time::Instant;

use serde::Serialize;

use crate::solver::nist::{NistProblem, lre};
use crate::solver::{DoglegType, LinearSolverType, SolverOptions, Summary};

/// The settings used for every NIST problem (no per-problem tuning): tolerances at the limit
/// of double precision and a generous iteration cap, Jacobi scaling on.
pub fn nist_options() -> SolverOptions {
    SolverOptions {
        max_iterations: 2000,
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
    pub difficulty: String,
    pub start: usize,
    pub dogleg: String,
    /// Correct significant digits: the minimum LRE over the parameters.
    pub lre_parameters: f64,
    pub lre_each: Vec<f64>,
    pub lre_rss: f64,
    pub iterations: usize,
    pub successful_steps: usize,
    pub termination: String,
    pub final_rss: f64,
    pub certified_rss: f64,
    pub seconds: f64,
}

pub fn run_nist(problem: &NistProblem, start: usize, options: &SolverOptions) -> NistResult {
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
pub fn load_nist_dir(dir: &Path) -> anyhow::Result<Vec<NistProblem>> {
    let mut paths: Vec<_> = std::fs::read_dir(dir)
        .map_err(|e| anyhow::anyhow!("{}: {e}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "dat"))
        .collect();
    paths.sort();
    if paths.is_empty() {
        anyhow::bail!("{}: no NIST .dat files", dir.display());
    }
    paths.iter().map(|p| Ok(NistProblem::load(p)?)).collect()
}

#[derive(Clone, Debug, Serialize)]
pub struct RunStats {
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
) -> anyhow::Result<RunStats> {
    let mut seconds = Vec::new();
    let mut last: Option<Summary> = None;
    for _ in 0..runs.max(1) {
        let mut p = build();
        let s = p.solve(options)?;
        seconds.push(s.total_time.as_secs_f64());
        last = Some(s);
    }
    let s = last.expect("at least one run");
    Ok(RunStats {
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

/// Runs the harness `runs` times on `problem_file` with the peer settings.
pub fn run_ceres(
    harness: &Path,
    problem_file: &Path,
    runs: usize,
    threads: usize,
) -> anyhow::Result<RunStats> {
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
            .output()
            .map_err(|e| anyhow::anyhow!("{}: {e}", harness.display()))?;
        if !out.status.success() {
            anyhow::bail!(
                "{} failed on {}: {}",
                harness.display(),
                problem_file.display(),
                String::from_utf8_lossy(&out.stderr)
            );
        }
        let text = String::from_utf8_lossy(&out.stdout);
        let line = text
            .lines()
            .rev()
            .find(|l| l.trim_start().starts_with('{'))
            .unwrap_or("");
        let run: CeresRun = serde_json::from_str(line).map_err(|e| {
            anyhow::anyhow!("{}: unreadable output ({e}): {text}", harness.display())
        })?;
        seconds.push(run.seconds);
        last = Some(run);
    }
    let r = last.expect("at least one run");
    Ok(RunStats {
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
