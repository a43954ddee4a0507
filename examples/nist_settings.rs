//! Scores one uniform solver setting on every NIST StRD problem and both starts; how the
//! settings in `bench::solver::nist_options` were compared (docs/benchmarks.md).
//!
//! `cargo run --release --example nist_settings -- NIST_DIR [jacobi 0|1] [subspace 0|1]
//!  [initial_radius] [monotone 0|1] [min_regularization]`
//! prints the number of problem/start pairs below 6 correct digits, the accepted steps
//! summed over all, and the failures with their digits.
use facesolve::bench::solver as sb;
use facesolve::solver::*;
fn main() {
    let args: Vec<String> = std::env::args().collect();
    let probs = sb::load_nist_dir(std::path::Path::new(&args[1])).unwrap();
    let f = |i: usize, d: f64| args.get(i).map(|s| s.parse::<f64>().unwrap()).unwrap_or(d);
    let o = SolverOptions {
        max_iterations: 3000,
        function_tolerance: 1e-15,
        gradient_tolerance: 1e-20,
        parameter_tolerance: 1e-15,
        jacobi_scaling: f(2, 1.0) == 1.0,
        dogleg_type: if f(3, 0.0) == 1.0 {
            DoglegType::Subspace
        } else {
            DoglegType::Traditional
        },
        initial_trust_region_radius: f(4, 1e4),
        monotone_scaling: f(5, 0.0) == 1.0,
        min_regularization: f(6, 1e-8),
        ..Default::default()
    };
    let mut fails = Vec::new();
    let mut steps = 0;
    for p in &probs {
        for s in [1, 2] {
            let r = sb::run_nist(p, s, &o, "probe");
            steps += r.successful_steps;
            if r.lre_parameters < 6.0 {
                fails.push(format!("{}{}:{:.1}", r.problem, s, r.lre_parameters));
            }
        }
    }
    println!("fails {} steps {} {:?}", fails.len(), steps, fails);
}
