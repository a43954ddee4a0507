//! The trust-region dogleg minimiser: the loop that proposes a step, measures the actual
//! against the model decrease, accepts or rejects it, updates the radius and stops. The model
//! and the step it proposes (scaling, bounds, regularised Gauss-Newton solve, Powell's and the
//! subspace dogleg) are the step strategy, `step.rs`.
//!
//! Bounds: the step-quality ratio uses the model decrease of the projected step, so the radius
//! update stays honest. Non-monotonic steps follow Ceres's rule (`Nonmonotonic`).

mod step;

use std::time::{Duration, Instant};

use super::SolverError;
use super::linear::NormalSolver;
use super::options::{LinearSolverType, SolverOptions};
use super::problem::Problem;
use super::sparse::Layout;
use super::summary::{IterationSummary, Summary, TerminationType};
use step::{Linearizer, Scaling, Timers, linear_failure_message, norm};

pub(crate) fn solve(
    problem: &mut Problem,
    options: &SolverOptions,
) -> Result<Summary, SolverError> {
    options.validate().map_err(SolverError::InvalidOptions)?;
    let start = Instant::now();
    let layout = Layout::new(problem);
    let n = layout.num_free();
    let mut x = layout.gather(problem);

    let mut lower = vec![f64::NEG_INFINITY; n];
    let mut upper = vec![f64::INFINITY; n];
    for v in 0..layout.num_vars() {
        let p = layout.var_param[v];
        let b = &problem.parameters[p];
        for k in 0..b.values.len() {
            let i = layout.var_offset[v] + k;
            lower[i] = b.lower[k];
            upper[i] = b.upper[k];
            if !(b.values[k] >= b.lower[k] && b.values[k] <= b.upper[k]) {
                return Err(SolverError::InvalidProblem(format!(
                    "parameter block {p} coordinate {k}: initial value {} is outside its bounds [{}, {}]",
                    b.values[k], b.lower[k], b.upper[k]
                )));
            }
        }
    }
    let bounded = problem
        .parameters
        .iter()
        .any(|b| !b.constant && b.is_bounded());

    let group: Option<Vec<usize>> = problem.elimination_group.as_ref().map(|g| {
        g.iter()
            .map(|id| layout.var_of_param[id.0])
            .filter(|&v| v != usize::MAX)
            .collect()
    });
    let (normal, used) = if n == 0 {
        (NormalSolver::dense(), LinearSolverType::DenseCholesky)
    } else {
        NormalSolver::new(
            options.linear_solver,
            &layout,
            options.dense_max_parameters,
            group.as_deref(),
        )?
    };
    let mut summary = Summary {
        termination: TerminationType::Convergence,
        message: String::new(),
        initial_cost: 0.0,
        final_cost: 0.0,
        iterations: Vec::new(),
        num_successful_steps: 0,
        num_unsuccessful_steps: 0,
        num_failed_evaluations: 0,
        last_evaluation_failure: None,
        num_parameter_blocks: problem.num_parameter_blocks(),
        num_parameters: problem.num_parameters(),
        num_effective_parameter_blocks: layout.num_vars(),
        num_effective_parameters: n,
        num_residual_blocks: problem.num_residual_blocks(),
        num_residuals: layout.num_residuals(),
        dogleg_type: options.dogleg_type,
        linear_solver_requested: options.linear_solver,
        linear_solver_used: used,
        num_eliminated_parameter_blocks: normal.num_eliminated_blocks(),
        jacobi_scaling: options.jacobi_scaling,
        num_linear_solves: 0,
        total_time: Duration::ZERO,
        preprocessor_time: start.elapsed(),
        residual_evaluation_time: Duration::ZERO,
        jacobian_evaluation_time: Duration::ZERO,
        normal_equations_time: Duration::ZERO,
        linear_solver_time: Duration::ZERO,
    };
    let mut lin = Linearizer {
        layout: &layout,
        options,
        lower,
        upper,
        bounded,
        normal,
        mu: options.min_regularization,
        scaling: Scaling::default(),
        timers: Timers::default(),
    };

    let mut residuals = vec![0.0; layout.num_residuals()];
    let mut jac = vec![0.0; *layout.jac_offset.last().unwrap()];
    let mut hess = vec![0.0; layout.hess_len];

    // Raw residuals at x and at the candidate, for precise cost differences.
    let mut raw = vec![0.0; layout.num_residuals()];
    let mut cand = vec![0.0; layout.num_residuals()];
    // One evaluation gives the raw residuals and the corrected residuals and Jacobian.
    let t = Instant::now();
    let mut cost = layout
        .evaluate_keeping_raw(problem, &x, &mut residuals, Some(&mut jac), Some(&mut raw))
        .map_err(SolverError::EvaluationFailedAtStart)?;
    lin.timers.jacobian += t.elapsed();
    summary.initial_cost = cost;

    let finish =
        |summary: &mut Summary, timers: &Timers, cost: f64, termination, message: String| {
            summary.final_cost = cost;
            summary.termination = termination;
            summary.message = message;
            summary.total_time = start.elapsed();
            summary.residual_evaluation_time = timers.residual;
            summary.jacobian_evaluation_time = timers.jacobian;
            summary.normal_equations_time = timers.normal;
            summary.linear_solver_time = timers.linear;
            summary.num_linear_solves = timers.linear_solves;
        };

    if n == 0 {
        push_iteration(
            &mut summary,
            options,
            record(0, cost, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, true, start, start),
        );
        finish(
            &mut summary,
            &lin.timers,
            cost,
            TerminationType::Convergence,
            "no free parameters".into(),
        );
        return Ok(summary);
    }

    let mut radius = options.initial_trust_region_radius;
    let mut model = match lin.linearize(&x, &residuals, &jac, &mut hess) {
        Some(m) => m,
        None => {
            finish(
                &mut summary,
                &lin.timers,
                cost,
                TerminationType::Failure,
                linear_failure_message(),
            );
            layout.scatter(&x, problem);
            return Ok(summary);
        }
    };
    let (gmax, gnorm) = lin.projected_gradient_norms(&x, &model.gradient);
    summary.iterations.push(record(
        0, cost, 0.0, gmax, gnorm, 0.0, 0.0, radius, true, start, start,
    ));
    if gmax <= options.gradient_tolerance {
        finish(
            &mut summary,
            &lin.timers,
            cost,
            TerminationType::Convergence,
            format!(
                "gradient tolerance reached: max |projected gradient| {gmax:.3e} <= {:.3e}",
                options.gradient_tolerance
            ),
        );
        layout.scatter(&x, problem);
        return Ok(summary);
    }

    let mut nonmonotonic = Nonmonotonic::new(options, cost);

    let mut outcome: Option<(TerminationType, String)> = None;
    for iteration in 1..=options.max_iterations {
        let it_start = Instant::now();
        let step = lin.step(&model, &x, radius);
        let (step_norm, model_decrease) = (step.norm, step.model_decrease);
        let x_norm = norm(&free_values(&layout, &x));
        if step_norm <= options.parameter_tolerance * (x_norm + options.parameter_tolerance) {
            push_iteration(
                &mut summary,
                options,
                record(
                    iteration,
                    cost,
                    0.0,
                    f64::NAN,
                    f64::NAN,
                    step_norm,
                    0.0,
                    radius,
                    false,
                    it_start,
                    start,
                ),
            );
            outcome = Some((
                TerminationType::Convergence,
                format!(
                    "parameter tolerance reached: |step| {step_norm:.3e} <= {:.3e} (|x| + {:.1e})",
                    options.parameter_tolerance, options.parameter_tolerance
                ),
            ));
            break;
        }

        let candidate = layout.plus(&x, &step.delta);
        let t = Instant::now();
        let evaluated = if model_decrease > 0.0 {
            match layout.evaluate(problem, &candidate, &mut cand, None) {
                Ok(c) => Some((c, -layout.cost_change(problem, &raw, &cand))),
                Err(failure) => {
                    // Outside a block's domain: the step is rejected like a bad one, and the
                    // summary keeps why.
                    summary.num_failed_evaluations += 1;
                    summary.last_evaluation_failure = Some(failure);
                    None
                }
            }
        } else {
            None
        };
        let candidate_cost = evaluated.map(|e| e.0);
        let decrease = evaluated.map(|e| e.1);
        lin.timers.residual += t.elapsed();

        let mut accepted = false;
        let mut cost_change = 0.0;
        let mut ratio = 0.0;
        if let Some(decrease) = decrease {
            ratio = nonmonotonic.ratio(decrease / model_decrease, candidate_cost, model_decrease);
            if ratio > options.min_relative_decrease {
                accepted = true;
                cost_change = decrease;
            }
        }
        if accepted {
            let old_cost = cost;
            let previous = std::mem::replace(&mut x, candidate);
            std::mem::swap(&mut raw, &mut cand);
            summary.num_successful_steps += 1;
            let new_cost = candidate_cost.expect("an accepted step was evaluated");
            nonmonotonic.accepted(new_cost, model_decrease, previous);
            // As Ceres does, the function tolerance is checked before linearising at the new
            // point: a converged solve needs no last Jacobian and linear solve.
            if cost_change.abs() <= options.function_tolerance * old_cost {
                cost = candidate_cost.expect("an accepted step was evaluated");
                push_iteration(
                    &mut summary,
                    options,
                    record(
                        iteration,
                        cost,
                        cost_change,
                        f64::NAN,
                        f64::NAN,
                        step_norm,
                        ratio,
                        radius,
                        true,
                        it_start,
                        start,
                    ),
                );
                outcome = Some((
                    TerminationType::Convergence,
                    format!(
                        "function tolerance reached: |cost change| / cost = {:.3e} <= {:.3e}",
                        cost_change.abs() / old_cost,
                        options.function_tolerance
                    ),
                ));
                break;
            }
            let t = Instant::now();
            cost = layout
                .evaluate(problem, &x, &mut residuals, Some(&mut jac))
                .map_err(SolverError::JacobianEvaluationFailed)?;
            lin.timers.jacobian += t.elapsed();
            if ratio < 0.25 {
                radius *= 0.5;
            }
            if ratio > 0.75 {
                radius = radius.max(3.0 * step.tilde_norm);
            }
            radius = radius.min(options.max_trust_region_radius);
            lin.relax_regularization();
            // The model's Hessian buffer is reused for the new linearisation.
            hess = std::mem::take(&mut model.hess);
            model = match lin.linearize(&x, &residuals, &jac, &mut hess) {
                Some(m) => m,
                None => {
                    outcome = Some((TerminationType::Failure, linear_failure_message()));
                    break;
                }
            };
            let (gmax, gnorm) = lin.projected_gradient_norms(&x, &model.gradient);
            push_iteration(
                &mut summary,
                options,
                record(
                    iteration,
                    cost,
                    cost_change,
                    gmax,
                    gnorm,
                    step_norm,
                    ratio,
                    radius,
                    true,
                    it_start,
                    start,
                ),
            );
            if gmax <= options.gradient_tolerance {
                outcome = Some((
                    TerminationType::Convergence,
                    format!(
                        "gradient tolerance reached: max |projected gradient| {gmax:.3e} <= {:.3e}",
                        options.gradient_tolerance
                    ),
                ));
                break;
            }
        } else {
            radius *= 0.5;
            summary.num_unsuccessful_steps += 1;
            let (gmax, gnorm) = lin.projected_gradient_norms(&x, &model.gradient);
            push_iteration(
                &mut summary,
                options,
                record(
                    iteration, cost, 0.0, gmax, gnorm, step_norm, ratio, radius, false, it_start,
                    start,
                ),
            );
            if radius < options.min_trust_region_radius {
                outcome = Some((
                    TerminationType::Convergence,
                    format!(
                        "trust region radius {radius:.3e} below {:.3e}",
                        options.min_trust_region_radius
                    ),
                ));
                break;
            }
        }
    }
    if let Some((best, best_cost)) = nonmonotonic.better_than(cost) {
        x = best;
        cost = best_cost;
    }
    let (termination, message) = outcome.unwrap_or((
        TerminationType::NoConvergence,
        format!(
            "maximum number of iterations reached ({})",
            options.max_iterations
        ),
    ));
    layout.scatter(&x, problem);
    finish(&mut summary, &lin.timers, cost, termination, message);
    Ok(summary)
}

/// Non-monotonic steps (Ceres's rule): the reference cost and the model decrease accumulated
/// since it, the best cost and point so far, and the candidate for the next reference. With
/// `max_consecutive_nonmonotonic_steps` = 0 it changes nothing.
struct Nonmonotonic {
    max_consecutive: usize,
    reference_cost: f64,
    reference_model_decrease: f64,
    candidate_reference_cost: f64,
    candidate_model_decrease: f64,
    minimum_cost: f64,
    consecutive: usize,
    best_x: Option<Vec<f64>>,
}

impl Nonmonotonic {
    fn new(options: &SolverOptions, cost: f64) -> Self {
        Self {
            max_consecutive: options.max_consecutive_nonmonotonic_steps,
            reference_cost: cost,
            reference_model_decrease: 0.0,
            candidate_reference_cost: cost,
            candidate_model_decrease: 0.0,
            minimum_cost: cost,
            consecutive: 0,
            best_x: None,
        }
    }

    fn enabled(&self) -> bool {
        self.max_consecutive > 0
    }

    /// The step-quality ratio, raised to the decrease against the reference when allowed.
    fn ratio(&self, ratio: f64, candidate_cost: Option<f64>, model_decrease: f64) -> f64 {
        match candidate_cost {
            Some(c) if self.enabled() => {
                let historical =
                    (self.reference_cost - c) / (self.reference_model_decrease + model_decrease);
                ratio.max(historical)
            }
            _ => ratio,
        }
    }

    /// A step to `new_cost` was accepted; `previous` is the point it left.
    fn accepted(&mut self, new_cost: f64, model_decrease: f64, previous: Vec<f64>) {
        if !self.enabled() {
            return;
        }
        self.reference_model_decrease += model_decrease;
        self.candidate_model_decrease += model_decrease;
        if new_cost < self.minimum_cost {
            self.minimum_cost = new_cost;
            self.best_x = None;
            self.consecutive = 0;
            self.candidate_reference_cost = new_cost;
            self.candidate_model_decrease = 0.0;
        } else {
            if self.best_x.is_none() {
                // Entering a non-monotonic stretch: the point left is the best so far.
                self.best_x = Some(previous);
            }
            self.consecutive += 1;
            if new_cost > self.candidate_reference_cost {
                self.candidate_reference_cost = new_cost;
                self.candidate_model_decrease = 0.0;
            }
        }
        if self.consecutive == self.max_consecutive {
            self.reference_cost = self.candidate_reference_cost;
            self.reference_model_decrease = self.candidate_model_decrease;
        }
    }

    /// The best point of a non-monotonic stretch and its cost, if lower than `cost`.
    fn better_than(self, cost: f64) -> Option<(Vec<f64>, f64)> {
        let best = self.best_x?;
        (self.minimum_cost < cost).then_some((best, self.minimum_cost))
    }
}

fn free_values(layout: &Layout, x: &[f64]) -> Vec<f64> {
    let mut out = Vec::with_capacity(layout.num_free());
    for v in 0..layout.num_vars() {
        for k in 0..layout.var_size(v) {
            out.push(x[layout.value_index(v, k)]);
        }
    }
    out
}

#[allow(clippy::too_many_arguments)]
fn record(
    iteration: usize,
    cost: f64,
    cost_change: f64,
    gradient_max_norm: f64,
    gradient_norm: f64,
    step_norm: f64,
    relative_decrease: f64,
    trust_region_radius: f64,
    step_accepted: bool,
    it_start: Instant,
    start: Instant,
) -> IterationSummary {
    IterationSummary {
        iteration,
        cost,
        cost_change,
        gradient_max_norm,
        gradient_norm,
        step_norm,
        relative_decrease,
        trust_region_radius,
        step_accepted,
        iteration_time: it_start.elapsed(),
        cumulative_time: start.elapsed(),
    }
}

/// Logs an iteration at the verbosity the options ask for and records it in the summary.
fn push_iteration(summary: &mut Summary, options: &SolverOptions, it: IterationSummary) {
    log_iteration(options, &it);
    summary.iterations.push(it);
}

fn log_iteration(options: &SolverOptions, it: &IterationSummary) {
    macro_rules! emit {
        ($lvl:ident) => {
            tracing::$lvl!(
                iteration = it.iteration,
                cost = it.cost,
                cost_change = it.cost_change,
                gradient = it.gradient_max_norm,
                step = it.step_norm,
                ratio = it.relative_decrease,
                radius = it.trust_region_radius,
                accepted = it.step_accepted,
                seconds = it.iteration_time.as_secs_f64(),
                "dogleg iteration"
            )
        };
    }
    if options.log_iterations {
        emit!(info);
    } else {
        emit!(debug);
    }
}
