//! Solver tests on problems built here: Powell, Rosenbrock, Freudenstein–Roth, bounds,
//! constant blocks, weights, losses, random chains against a dense solve, rank deficiency.
//!
//! Over 700 lines: tests only.

use super::*;

/// r = f(x) for small test functions, with an analytic Jacobian, over one block per scalar or
/// one block for all.
struct Fn2<F: Fn(&[f64], &mut [f64], Option<&mut [f64]>) + Send + Sync> {
    m: usize,
    sizes: Vec<usize>,
    f: F,
}

impl<F: Fn(&[f64], &mut [f64], Option<&mut [f64]>) + Send + Sync> CostFunction for Fn2<F> {
    fn num_residuals(&self) -> usize {
        self.m
    }
    fn parameter_block_sizes(&self) -> &[usize] {
        &self.sizes
    }
    fn evaluate(
        &self,
        p: &[&[f64]],
        r: &mut [f64],
        jac: Option<&mut [Option<&mut [f64]>]>,
    ) -> Result<(), CostError> {
        let x: Vec<f64> = p.iter().flat_map(|b| b.iter().copied()).collect();
        let n = x.len();
        match jac {
            None => (self.f)(&x, r, None),
            Some(jac) => {
                let mut full = vec![0.0; self.m * n];
                (self.f)(&x, r, Some(&mut full));
                let mut col = 0;
                for (bi, &nb) in self.sizes.iter().enumerate() {
                    if let Some(j) = jac[bi].as_deref_mut() {
                        for k in 0..self.m {
                            for c in 0..nb {
                                j[k * nb + c] = full[k * n + col + c];
                            }
                        }
                    }
                    col += nb;
                }
            }
        }
        Ok(())
    }
}

fn tight() -> SolverOptions {
    SolverOptions {
        max_iterations: 500,
        function_tolerance: 1e-16,
        gradient_tolerance: 1e-16,
        parameter_tolerance: 1e-16,
        ..SolverOptions::default()
    }
}

/// One block of two scalars and one residual block of two residuals `f`.
fn two_residuals(
    start: &[f64; 2],
    f: impl Fn(&[f64], &mut [f64], Option<&mut [f64]>) + Send + Sync + 'static,
) -> (Problem, ParameterBlockId) {
    let mut p = Problem::new();
    let x = p.add_parameter_block(start);
    let cost = Fn2 {
        m: 2,
        sizes: vec![2],
        f,
    };
    p.add_residual_block(cost, Loss::Trivial, &[x]).unwrap();
    (p, x)
}

/// Rosenbrock's function as residuals (10 (x₂ − x₁²), 1 − x₁), minimum at (1, 1).
fn rosenbrock_problem(start: &[f64; 2]) -> (Problem, ParameterBlockId) {
    two_residuals(start, rosenbrock())
}

fn rosenbrock() -> impl Fn(&[f64], &mut [f64], Option<&mut [f64]>) + Send + Sync {
    |x: &[f64], r: &mut [f64], j: Option<&mut [f64]>| {
        r[0] = 10.0 * (x[1] - x[0] * x[0]);
        r[1] = 1.0 - x[0];
        if let Some(j) = j {
            j.copy_from_slice(&[-20.0 * x[0], 10.0, -1.0, 0.0]);
        }
    }
}

#[test]
fn powell_function_reaches_its_singular_minimum() {
    // Powell's singular function: JᵀJ is singular at the solution, so this also exercises the
    // regularised Gauss-Newton step.
    for dogleg_type in [DoglegType::Traditional, DoglegType::Subspace] {
        let mut p = Problem::new();
        let ids: Vec<_> = [3.0, -1.0, 0.0, 1.0]
            .iter()
            .map(|v| p.add_parameter_block(&[*v]))
            .collect();
        let f = |x: &[f64], r: &mut [f64], j: Option<&mut [f64]>| {
            let s5 = 5f64.sqrt();
            let s10 = 10f64.sqrt();
            r[0] = x[0] + 10.0 * x[1];
            r[1] = s5 * (x[2] - x[3]);
            r[2] = (x[1] - 2.0 * x[2]).powi(2);
            r[3] = s10 * (x[0] - x[3]).powi(2);
            if let Some(j) = j {
                let a = 2.0 * (x[1] - 2.0 * x[2]);
                let b = 2.0 * s10 * (x[0] - x[3]);
                j.copy_from_slice(&[
                    1.0,
                    10.0,
                    0.0,
                    0.0,
                    0.0,
                    0.0,
                    s5,
                    -s5,
                    0.0,
                    a,
                    -2.0 * a,
                    0.0,
                    b,
                    0.0,
                    0.0,
                    -b,
                ]);
            }
        };
        p.add_residual_block(
            Fn2 {
                m: 4,
                sizes: vec![1; 4],
                f,
            },
            Loss::Trivial,
            &ids,
        )
        .unwrap();
        let s = p
            .solve(&SolverOptions {
                dogleg_type,
                ..tight()
            })
            .unwrap();
        assert!(s.is_usable(), "{}", s.full_report());
        assert!(s.final_cost < 1e-12, "{dogleg_type:?}: {}", s.full_report());
        for id in ids {
            assert!(p.parameters(id)[0].abs() < 1e-3);
        }
    }
}

#[test]
fn rosenbrock_from_the_classic_start() {
    for dogleg_type in [DoglegType::Traditional, DoglegType::Subspace] {
        for (jacobi_scaling, monotone_scaling) in [(true, false), (false, false), (true, true)] {
            let (mut p, x) = rosenbrock_problem(&[-1.2, 1.0]);
            let s = p
                .solve(&SolverOptions {
                    dogleg_type,
                    jacobi_scaling,
                    monotone_scaling,
                    ..tight()
                })
                .unwrap();
            let v = p.parameters(x);
            assert!(
                (v[0] - 1.0).abs() < 1e-9 && (v[1] - 1.0).abs() < 1e-9,
                "{dogleg_type:?}: {v:?}\n{}",
                s.full_report()
            );
            assert_eq!(s.termination, TerminationType::Convergence);
            // The cost never increases over accepted steps.
            let costs: Vec<f64> = s
                .iterations
                .iter()
                .filter(|i| i.step_accepted)
                .map(|i| i.cost)
                .collect();
            assert!(costs.windows(2).all(|w| w[1] <= w[0]));
        }
    }
}

#[test]
fn nonmonotonic_steps_reach_rosenbrocks_minimum_and_return_the_best_point() {
    for dogleg_type in [DoglegType::Traditional, DoglegType::Subspace] {
        for start in [[-1.2, 1.0], [3.0, -2.0], [-20.0, 30.0]] {
            let (mut p, x) = rosenbrock_problem(&start);
            let s = p
                .solve(&SolverOptions {
                    dogleg_type,
                    max_consecutive_nonmonotonic_steps: 5,
                    ..tight()
                })
                .unwrap();
            let v = p.parameters(x);
            assert!(
                (v[0] - 1.0).abs() < 1e-9 && (v[1] - 1.0).abs() < 1e-9,
                "{dogleg_type:?} from {start:?}: {v:?}\n{}",
                s.full_report()
            );
            assert_eq!(s.termination, TerminationType::Convergence);
            let lowest = s
                .iterations
                .iter()
                .map(|i| i.cost)
                .fold(f64::INFINITY, f64::min);
            assert!(s.final_cost <= lowest, "{} > {lowest}", s.final_cost);
            assert_eq!(s.final_cost, p.cost().unwrap());
        }
    }
}

#[test]
fn freudenstein_roth_reaches_a_stationary_point() {
    let f = |x: &[f64], r: &mut [f64], j: Option<&mut [f64]>| {
        r[0] = -13.0 + x[0] + ((5.0 - x[1]) * x[1] - 2.0) * x[1];
        r[1] = -29.0 + x[0] + ((x[1] + 1.0) * x[1] - 14.0) * x[1];
        if let Some(j) = j {
            j.copy_from_slice(&[
                1.0,
                10.0 * x[1] - 3.0 * x[1] * x[1] - 2.0,
                1.0,
                3.0 * x[1] * x[1] + 2.0 * x[1] - 14.0,
            ]);
        }
    };
    // From the standard start a local minimiser lands in the known local minimum
    // (11.41..., −0.8968...) with ½·48.98 cost; from nearer the global one it finds (5, 4).
    for (start, want, want_cost) in [
        ([0.5, -2.0], [11.412779, -0.896805], 24.492126),
        ([6.0, 3.0], [5.0, 4.0], 0.0),
    ] {
        let (mut p, x) = two_residuals(&start, f);
        let s = p.solve(&tight()).unwrap();
        let v = p.parameters(x);
        assert!(
            (v[0] - want[0]).abs() < 1e-5 && (v[1] - want[1]).abs() < 1e-5,
            "{v:?}\n{}",
            s.full_report()
        );
        assert!((s.final_cost - want_cost).abs() < 1e-5);
    }
}

struct Linear {
    a: Vec<f64>,
    t: Vec<f64>,
    sizes: Vec<usize>,
}

impl CostFunction for Linear {
    fn num_residuals(&self) -> usize {
        self.t.len()
    }
    fn parameter_block_sizes(&self) -> &[usize] {
        &self.sizes
    }
    fn evaluate(
        &self,
        p: &[&[f64]],
        r: &mut [f64],
        jac: Option<&mut [Option<&mut [f64]>]>,
    ) -> Result<(), CostError> {
        let n = self.sizes[0];
        for (k, rk) in r.iter_mut().enumerate() {
            *rk = (0..n).map(|c| self.a[k * n + c] * p[0][c]).sum::<f64>() - self.t[k];
        }
        if let Some(jac) = jac
            && let Some(j) = jac[0].as_deref_mut()
        {
            j.copy_from_slice(&self.a);
        }
        Ok(())
    }
}

#[test]
fn bounds_hold_and_satisfy_kkt() {
    // Separable: the solution is the target clamped to [0, 1].
    let mut p = Problem::new();
    let w = p.add_parameter_block(&[0.5, 0.5, 0.5]);
    p.set_uniform_bounds(w, 0.0, 1.0).unwrap();
    let a = vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
    p.add_residual_block(
        Linear {
            a,
            t: vec![-0.5, 0.3, 1.7],
            sizes: vec![3],
        },
        Loss::Trivial,
        &[w],
    )
    .unwrap();
    p.solve(&tight()).unwrap();
    let v = p.parameters(w);
    assert!(
        v[0] == 0.0 && (v[1] - 0.3).abs() < 1e-12 && v[2] == 1.0,
        "{v:?}"
    );

    // Coupled: check the KKT conditions at the answer.
    let mut p = Problem::new();
    let w = p.add_parameter_block(&[0.2, 0.2, 0.2, 0.2]);
    p.set_uniform_bounds(w, 0.0, 1.0).unwrap();
    let a = vec![
        1.0, 0.4, 0.0, 0.2, 0.3, 1.0, 0.5, 0.0, 0.0, 0.2, 1.0, 0.7, 0.6, 0.0, 0.1, 1.0, 0.5, 0.5,
        0.5, 0.5,
    ];
    let t = vec![1.9, -0.8, 0.4, 1.5, 0.2];
    let lin = Linear {
        a: a.clone(),
        t: t.clone(),
        sizes: vec![4],
    };
    p.add_residual_block(lin, Loss::Trivial, &[w]).unwrap();
    let s = p.solve(&tight()).unwrap();
    let v = p.parameters(w).to_vec();
    let r: Vec<f64> = (0..5)
        .map(|k| (0..4).map(|c| a[k * 4 + c] * v[c]).sum::<f64>() - t[k])
        .collect();
    let active = v.iter().filter(|x| **x == 0.0 || **x == 1.0).count();
    assert!(
        active >= 1,
        "targets were chosen so some bound is active: {v:?}"
    );
    for c in 0..4 {
        let g: f64 = (0..5).map(|k| a[k * 4 + c] * r[k]).sum();
        assert!((0.0..=1.0).contains(&v[c]));
        if v[c] == 0.0 {
            assert!(g >= -1e-10, "coordinate {c} at lower bound with g = {g}");
        } else if v[c] == 1.0 {
            assert!(g <= 1e-10, "coordinate {c} at upper bound with g = {g}");
        } else {
            assert!(
                g.abs() < 1e-9,
                "interior coordinate {c} with g = {g}\n{}",
                s.full_report()
            );
        }
    }

    // Rosenbrock with x₁ ≤ 0.5: the minimum on the bound is (0.5, 0.25).
    let (mut p, x) = rosenbrock_problem(&[-1.2, 1.0]);
    p.set_bounds(
        x,
        &[f64::NEG_INFINITY, f64::NEG_INFINITY],
        &[0.5, f64::INFINITY],
    )
    .unwrap();
    let s = p.solve(&tight()).unwrap();
    let v = p.parameters(x);
    assert!(
        (v[0] - 0.5).abs() < 1e-9 && (v[1] - 0.25).abs() < 1e-9,
        "{v:?}\n{}",
        s.full_report()
    );
}

#[test]
fn infeasible_start_and_bad_sizes_are_errors() {
    let mut p = Problem::new();
    let w = p.add_parameter_block(&[1.5]);
    p.set_uniform_bounds(w, 0.0, 1.0).unwrap();
    p.add_residual_block(
        Linear {
            a: vec![1.0],
            t: vec![0.0],
            sizes: vec![1],
        },
        Loss::Trivial,
        &[w],
    )
    .unwrap();
    let e = p.solve(&SolverOptions::default()).unwrap_err().to_string();
    assert!(e.contains("outside its bounds"), "{e}");
    let e = p
        .add_residual_block(
            Linear {
                a: vec![1.0, 1.0],
                t: vec![0.0],
                sizes: vec![2],
            },
            Loss::Trivial,
            &[w],
        )
        .unwrap_err()
        .to_string();
    assert!(e.contains("has 1 values"), "{e}");
    assert!(p.set_uniform_bounds(w, 1.0, 0.0).is_err());
    assert!(
        p.add_residual_block(
            Linear {
                a: vec![1.0],
                t: vec![0.0],
                sizes: vec![1]
            },
            Loss::Huber(-1.0),
            &[w]
        )
        .is_err()
    );
}

/// r = sqrt(x) − 1, defined for x > 0.5 only: the domain-error case of `CostFunction`.
struct SqrtAboveHalf;

impl CostFunction for SqrtAboveHalf {
    fn num_residuals(&self) -> usize {
        1
    }
    fn parameter_block_sizes(&self) -> &[usize] {
        &[1]
    }
    fn evaluate(
        &self,
        p: &[&[f64]],
        r: &mut [f64],
        jac: Option<&mut [Option<&mut [f64]>]>,
    ) -> Result<(), CostError> {
        let x = p[0][0];
        if x <= 0.5 {
            return Err(CostError::new(format!("x = {x} is at or below 0.5")));
        }
        r[0] = x.sqrt() - 1.0;
        if let Some(j) = jac.and_then(|j| j[0].as_deref_mut()) {
            j[0] = 0.5 / x.sqrt();
        }
        Ok(())
    }
}

#[test]
fn a_block_outside_its_domain_rejects_the_step_and_says_why() {
    // From x = 4 the Gauss-Newton step lands on x = 0, outside the block's domain: the step is
    // rejected, the radius shrinks, the solve still reaches x = 1, and the summary says why.
    let mut p = Problem::new();
    let x = p.add_parameter_block(&[4.0]);
    p.add_residual_block(SqrtAboveHalf, Loss::Trivial, &[x])
        .unwrap();
    let summary = p
        .solve(&SolverOptions {
            initial_trust_region_radius: 1e6,
            jacobi_scaling: false,
            ..tight()
        })
        .unwrap();
    assert!(
        (p.parameters(x)[0] - 1.0).abs() < 1e-8,
        "{}",
        summary.full_report()
    );
    assert!(summary.num_failed_evaluations >= 1);
    let failure = summary
        .last_evaluation_failure
        .as_ref()
        .expect("a failure kept");
    assert_eq!(failure.block, 0);
    assert!(failure.reason.contains("below 0.5"), "{failure}");
    assert!(summary.full_report().contains("below 0.5"));

    // At the start there is no step to reject: the error carries the block and the reason.
    let mut p = Problem::new();
    let x = p.add_parameter_block(&[0.25]);
    p.add_residual_block(SqrtAboveHalf, Loss::Trivial, &[x])
        .unwrap();
    let e = p.solve(&tight()).unwrap_err().to_string();
    assert!(
        e.contains("residual block 0") && e.contains("below 0.5"),
        "{e}"
    );
    let e = p.cost().unwrap_err().to_string();
    assert!(e.contains("below 0.5"), "{e}");
}

/// r = x_a − x_b − d between two scalar blocks.
struct Diff(f64);

impl CostFunction for Diff {
    fn num_residuals(&self) -> usize {
        1
    }
    fn parameter_block_sizes(&self) -> &[usize] {
        &[1, 1]
    }
    fn evaluate(
        &self,
        p: &[&[f64]],
        r: &mut [f64],
        jac: Option<&mut [Option<&mut [f64]>]>,
    ) -> Result<(), CostError> {
        r[0] = p[0][0] - p[1][0] - self.0;
        if let Some(jac) = jac {
            if let Some(j) = jac[0].as_deref_mut() {
                j[0] = 1.0;
            }
            if let Some(j) = jac[1].as_deref_mut() {
                j[0] = -1.0;
            }
        }
        Ok(())
    }
}

#[test]
fn constant_blocks_stay_put_and_weights_scale_costs() {
    let mut p = Problem::new();
    let a = p.add_parameter_block(&[2.0]);
    let b = p.add_parameter_block(&[0.0]);
    p.add_residual_block(Diff(0.5), Loss::Trivial, &[a, b])
        .unwrap();
    p.set_parameter_block_constant(a).unwrap();
    let s = p.solve(&tight()).unwrap();
    assert_eq!(p.parameters(a), &[2.0]);
    assert!((p.parameters(b)[0] - 1.5).abs() < 1e-12);
    assert_eq!(s.num_effective_parameters, 1);

    // x pulled to 0 with weight 1 and to 1 with weight 3: minimum at 0.75.
    let mut p = Problem::new();
    let x = p.add_parameter_block(&[0.0]);
    let zero = p.add_parameter_block(&[0.0]);
    p.set_parameter_block_constant(zero).unwrap();
    p.add_residual_block(Diff(0.0), Loss::Trivial, &[x, zero])
        .unwrap();
    let r = p
        .add_residual_block(Diff(1.0), Loss::Trivial, &[x, zero])
        .unwrap();
    p.set_residual_weight(r, 3.0).unwrap();
    p.solve(&tight()).unwrap();
    assert!((p.parameters(x)[0] - 0.75).abs() < 1e-12);
    assert!(p.set_residual_weight(r, -1.0).is_err());
}

/// Line y = m x + c.
struct LinePoint(f64, f64);

impl CostFunction for LinePoint {
    fn num_residuals(&self) -> usize {
        1
    }
    fn parameter_block_sizes(&self) -> &[usize] {
        &[2]
    }
    fn evaluate(
        &self,
        p: &[&[f64]],
        r: &mut [f64],
        jac: Option<&mut [Option<&mut [f64]>]>,
    ) -> Result<(), CostError> {
        r[0] = p[0][0] * self.0 + p[0][1] - self.1;
        if let Some(jac) = jac
            && let Some(j) = jac[0].as_deref_mut()
        {
            j[0] = self.0;
            j[1] = 1.0;
        }
        Ok(())
    }
}

#[test]
fn robust_losses_reject_an_outlier_and_reach_a_stationary_point() {
    for loss in [
        Loss::Trivial,
        Loss::Huber(0.1),
        Loss::Cauchy(0.1),
        Loss::SoftL1(0.1),
    ] {
        let mut p = Problem::new();
        let l = p.add_parameter_block(&[0.0, 0.0]);
        for i in 0..20 {
            let x = i as f64 * 0.5;
            let noise = 0.01 * ((i * 7 % 5) as f64 - 2.0);
            let y = if i == 13 { 40.0 } else { 2.0 * x + 1.0 + noise };
            p.add_residual_block(LinePoint(x, y), loss, &[l]).unwrap();
        }
        let s = p.solve(&tight()).unwrap();
        let v = p.parameters(l).to_vec();
        // The robust cost's gradient, by central differences of Problem::cost, vanishes.
        for c in 0..2 {
            let h = 1e-6;
            let mut q = v.clone();
            q[c] += h;
            p.set_parameters(l, &q).unwrap();
            let fp = p.cost().unwrap();
            q[c] -= 2.0 * h;
            p.set_parameters(l, &q).unwrap();
            let fm = p.cost().unwrap();
            assert!(
                ((fp - fm) / (2.0 * h)).abs() < 1e-6,
                "{loss:?}: gradient {}\n{}",
                (fp - fm) / (2.0 * h),
                s.full_report()
            );
        }
        let slope_error = (v[0] - 2.0).abs();
        if loss.is_trivial() {
            assert!(slope_error > 0.1, "least squares is pulled by the outlier");
        } else {
            assert!(slope_error < 0.02, "{loss:?}: slope {}", v[0]);
        }
    }
}

#[test]
fn rank_deficient_problems_converge() {
    // One equation, two unknowns: JᵀJ has rank one everywhere.
    let mut p = Problem::new();
    let a = p.add_parameter_block(&[3.0]);
    let b = p.add_parameter_block(&[-1.0]);
    p.add_residual_block(Diff(1.0), Loss::Trivial, &[a, b])
        .unwrap();
    for solver in [
        LinearSolverType::DenseCholesky,
        LinearSolverType::SparseCholesky,
        LinearSolverType::BlockTridiagonal,
    ] {
        let s = p
            .solve(&SolverOptions {
                linear_solver: solver,
                ..tight()
            })
            .unwrap();
        assert!(
            s.is_usable() && s.final_cost < 1e-20,
            "{solver:?}: {}",
            s.full_report()
        );
        assert!((p.parameters(a)[0] - p.parameters(b)[0] - 1.0).abs() < 1e-10);
        p.set_parameters(a, &[3.0]).unwrap();
        p.set_parameters(b, &[-1.0]).unwrap();
    }
}

#[test]
fn iteration_cap_and_report() {
    let (mut p, _) = rosenbrock_problem(&[-1.2, 1.0]);
    let s = p
        .solve(&SolverOptions {
            max_iterations: 2,
            ..tight()
        })
        .unwrap();
    assert_eq!(s.termination, TerminationType::NoConvergence);
    assert_eq!(s.num_iterations(), 2);
    assert_eq!(s.iterations.len(), 3);
    let report = s.full_report();
    assert!(
        report.contains("Final cost") && report.contains("tr_radius"),
        "{report}"
    );
}

/// A random chain: per frame a block of `n` with a nonlinear data term, and a nonlinear
/// coupling between consecutive frames.
fn random_chain(
    frames: usize,
    n: usize,
    seed: u64,
    coupling_weight: f64,
) -> (Problem, Vec<ParameterBlockId>) {
    let spec = crate::bench::chain::ChainSpec {
        frames,
        block_size: n,
        seed,
        coupling_weight,
    };
    let chain = crate::bench::chain::ChainData::generate(&spec);
    chain.build()
}

#[test]
fn random_chains_match_a_dense_solve() {
    for (seed, frames, n) in [(1, 12, 3), (2, 25, 5), (3, 8, 20)] {
        let mut solutions = Vec::new();
        for solver in [
            LinearSolverType::DenseCholesky,
            LinearSolverType::SparseCholesky,
            LinearSolverType::BlockTridiagonal,
        ] {
            let (mut p, ids) = random_chain(frames, n, seed, 1.0);
            let s = p
                .solve(&SolverOptions {
                    linear_solver: solver,
                    ..tight()
                })
                .unwrap();
            assert_eq!(s.linear_solver_used, solver);
            assert!(s.is_usable(), "{}", s.full_report());
            let x: Vec<f64> = ids
                .iter()
                .flat_map(|id| p.parameters(*id).to_vec())
                .collect();
            solutions.push((solver, x, s.final_cost));
        }
        let (_, dense, dense_cost) = &solutions[0];
        for (solver, x, cost) in &solutions[1..] {
            let worst = x
                .iter()
                .zip(dense)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            assert!(
                worst < 1e-9,
                "seed {seed}: {solver:?} differs from dense by {worst}"
            );
            assert!((cost - dense_cost).abs() <= 1e-12 * dense_cost.max(1.0));
        }
    }
}

#[test]
fn one_linear_step_matches_dense_normal_equations() {
    // A linear chain is solved by one Gauss-Newton step: compare with faer's dense solve of
    // the normal equations built independently here.
    let frames = 40;
    let n = 3;
    let mut p = Problem::new();
    let ids: Vec<_> = (0..frames)
        .map(|_| p.add_parameter_block(&vec![0.0; n]))
        .collect();
    let mut rows: Vec<(Vec<(usize, f64)>, f64)> = Vec::new();
    use rand::{RngExt, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(12345);
    let mut rand = move || rng.random::<f64>() * 2.0 - 1.0;
    for (f, &id) in ids.iter().enumerate() {
        let a: Vec<f64> = (0..n * n).map(|_| rand()).collect();
        let t: Vec<f64> = (0..n).map(|_| rand()).collect();
        for k in 0..n {
            rows.push(((0..n).map(|c| (f * n + c, a[k * n + c])).collect(), t[k]));
        }
        p.add_residual_block(
            Linear {
                a,
                t,
                sizes: vec![n],
            },
            Loss::Trivial,
            &[id],
        )
        .unwrap();
    }
    struct Couple(usize);
    impl CostFunction for Couple {
        fn num_residuals(&self) -> usize {
            self.0
        }
        fn parameter_block_sizes(&self) -> &[usize] {
            static S: [usize; 2] = [3, 3];
            &S
        }
        fn evaluate(
            &self,
            p: &[&[f64]],
            r: &mut [f64],
            jac: Option<&mut [Option<&mut [f64]>]>,
        ) -> Result<(), CostError> {
            for k in 0..3 {
                r[k] = p[1][k] - p[0][k] - 0.1;
            }
            if let Some(jac) = jac {
                for (bi, sign) in [(0, -1.0), (1, 1.0)] {
                    if let Some(j) = jac[bi].as_deref_mut() {
                        j.fill(0.0);
                        for k in 0..3 {
                            j[k * 3 + k] = sign;
                        }
                    }
                }
            }
            Ok(())
        }
    }
    for f in 1..frames {
        p.add_residual_block(Couple(n), Loss::Trivial, &[ids[f - 1], ids[f]])
            .unwrap();
        for k in 0..n {
            rows.push((vec![((f - 1) * n + k, -1.0), (f * n + k, 1.0)], 0.1));
        }
    }
    let dim = frames * n;
    let mut h = faer::Mat::<f64>::zeros(dim, dim);
    let mut g = faer::Mat::<f64>::zeros(dim, 1);
    for (row, t) in &rows {
        for &(i, a) in row {
            g[(i, 0)] += a * t;
            for &(j, b) in row {
                h[(i, j)] += a * b;
            }
        }
    }
    let llt = h.llt(faer::Side::Lower).unwrap();
    use faer::linalg::solvers::Solve;
    let want = llt.solve(&g);
    for solver in [
        LinearSolverType::SparseCholesky,
        LinearSolverType::BlockTridiagonal,
        LinearSolverType::DenseCholesky,
    ] {
        for id in &ids {
            p.set_parameters(*id, &vec![0.0; n]).unwrap();
        }
        p.solve(&SolverOptions {
            linear_solver: solver,
            jacobi_scaling: false,
            ..tight()
        })
        .unwrap();
        for (f, id) in ids.iter().enumerate() {
            for k in 0..n {
                let d = (p.parameters(*id)[k] - want[(f * n + k, 0)]).abs();
                assert!(d < 1e-9, "{solver:?}: frame {f} coordinate {k} off by {d}");
            }
        }
    }
}

#[test]
fn schur_solves_bundle_adjustment_like_sparse_cholesky() {
    let data = crate::bench::ba::BaData::generate(&crate::bench::ba::BaSpec {
        cameras: 6,
        points: 80,
        observations_per_point: 3,
        seed: 5,
    });
    let solve = |solver: LinearSolverType, group: Option<bool>| {
        let (mut p, cams, pts) = data.build();
        match group {
            Some(true) => p.set_elimination_group(&pts).unwrap(),
            Some(false) => p.set_elimination_group(&cams).unwrap(),
            None => {}
        }
        let s = p
            .solve(&SolverOptions {
                linear_solver: solver,
                ..tight()
            })
            .unwrap();
        assert!(s.is_usable(), "{}", s.full_report());
        let x: Vec<f64> = cams
            .iter()
            .chain(&pts)
            .flat_map(|id| p.parameters(*id).to_vec())
            .collect();
        (s, x)
    };
    let (sparse, x_sparse) = solve(LinearSolverType::SparseCholesky, None);
    let (auto, x_auto) = solve(LinearSolverType::Auto, None);
    assert_eq!(auto.linear_solver_used, LinearSolverType::Schur);
    assert_eq!(auto.num_eliminated_parameter_blocks, 80);
    assert!(auto.full_report().contains("Schur eliminated blocks"));
    let (points_first, x_points) = solve(LinearSolverType::Schur, Some(true));
    // Eliminating the cameras instead (also an independent set) must agree as well.
    let (cams_first, x_cams) = solve(LinearSolverType::Schur, Some(false));
    assert_eq!(cams_first.num_eliminated_parameter_blocks, 5);
    let scale = x_sparse.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    for (name, s, x) in [
        ("auto", &auto, &x_auto),
        ("points", &points_first, &x_points),
        ("cameras", &cams_first, &x_cams),
    ] {
        let worst = x
            .iter()
            .zip(&x_sparse)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(worst <= 1e-8 * scale, "{name}: {worst}");
        assert!(
            (s.final_cost - sparse.final_cost).abs() <= 1e-10 * sparse.final_cost,
            "{name}: {} vs {}",
            s.final_cost,
            sparse.final_cost
        );
    }
    // A group with a (free) camera and a point it sees is not independent.
    let (mut p, cams, pts) = data.build();
    let &(c, i, _, _) = data
        .observations
        .iter()
        .find(|o| o.0 != 0)
        .expect("an observation by a free camera");
    p.set_elimination_group(&[cams[c], pts[i]]).unwrap();
    let err = p
        .solve(&SolverOptions {
            linear_solver: LinearSolverType::Schur,
            ..tight()
        })
        .expect_err("a dependent group is an error");
    assert!(err.to_string().contains("independent"), "{err}");
}
