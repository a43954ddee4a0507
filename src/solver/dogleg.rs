//! The trust-region dogleg minimiser.
//!
//! Each iteration linearises the residuals at x (Jacobian J, gradient g = Jᵀr, Gauss-Newton
//! matrix H = JᵀJ, all after the loss correction), optionally Jacobi-scales the columns
//! (S = diag(1/(1 + |J_j|))), and works in the scaled space x = S x̂. As in Ceres, the trust
//! region is the ellipsoid |D x̂| ≤ Δ with D = diag(√clamp(diag Ĥ)), so in the variables
//! x̃ = D x̂ it is a ball. The Gauss-Newton step solves (Ĥ + μD²) x̂ = −ĝ with a small μ
//! (1e-8, raised tenfold while the factorisation fails, up to 1) so rank-deficient Jacobians
//! still give a step; μ relaxes again after accepted steps.
//!
//! Bounds: coordinates sitting on a bound whose gradient points outward are held for the
//! iteration (their rows and columns of Ĥ are replaced by the identity's), the dogleg step is
//! computed for the rest, then projected onto the box. The step-quality ratio uses the model
//! decrease of the projected step, so the radius update stays honest.

use std::time::{Duration, Instant};

use super::SolverError;
use super::linear::NormalSolver;
use super::options::{DoglegType, LinearSolverType, SolverOptions};
use super::problem::Problem;
use super::sparse::Layout;
use super::summary::{IterationSummary, Summary, TerminationType};

/// The first non-zero regularisation tried when the factorisation fails at a smaller one.
const FIRST_MU: f64 = 1e-8;
const MAX_MU: f64 = 1.0;
const MU_INCREASE: f64 = 10.0;

/// Everything about the quadratic model at the current point.
struct Model {
    /// Unscaled gradient of the cost.
    gradient: Vec<f64>,
    /// Ĥ = S H S with held coordinates replaced by identity rows and columns.
    hess: Vec<f64>,
    /// ĝ = S g (zero at held coordinates).
    gs: Vec<f64>,
    scale: Vec<f64>,
    diag: Vec<f64>,
    /// g̃ = D⁻¹ ĝ and the Gauss-Newton step x̃ = D x̂ in the spherical space.
    g_tilde: Vec<f64>,
    gn_tilde: Vec<f64>,
    /// Cauchy step length along −g̃.
    alpha: f64,
    subspace: Option<Subspace>,
}

/// Orthonormal basis of span{g̃, x̃_GN} and the model restricted to it.
struct Subspace {
    u: [Vec<f64>; 2],
    b: [[f64; 2]; 2],
    g: [f64; 2],
    one_dimensional: bool,
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn norm(a: &[f64]) -> f64 {
    dot(a, a).sqrt()
}

/// Scalings that persist across linearisations.
#[derive(Default)]
struct Scaling {
    jacobi: Option<Vec<f64>>,
    max_diag: Option<Vec<f64>>,
}

struct Timers {
    residual: Duration,
    jacobian: Duration,
    normal: Duration,
    linear: Duration,
    linear_solves: usize,
}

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
        (NormalSolver::Dense, LinearSolverType::DenseCholesky)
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
        normal,
        mu: options.min_regularization,
        scaling: Scaling::default(),
        timers: Timers {
            residual: Duration::ZERO,
            jacobian: Duration::ZERO,
            normal: Duration::ZERO,
            linear: Duration::ZERO,
            linear_solves: 0,
        },
    };

    let mut residuals = vec![0.0; layout.num_residuals()];
    let mut jac = vec![0.0; *layout.jac_offset.last().unwrap()];
    let mut hess = vec![0.0; layout.hess_len];

    // Raw residuals at x and at the candidate, for precise cost differences.
    let mut raw = vec![0.0; layout.num_residuals()];
    let mut cand = vec![0.0; layout.num_residuals()];
    // One evaluation gives the raw residuals and the corrected residuals and Jacobian.
    let t = Instant::now();
    let Some(mut cost) =
        layout.evaluate_keeping_raw(problem, &x, &mut residuals, Some(&mut jac), Some(&mut raw))
    else {
        return Err(SolverError::EvaluationFailedAtStart);
    };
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

    // Non-monotonic steps (Ceres's rule): the reference cost and the model decrease accumulated
    // since it, the best cost and point so far, and the candidate for the next reference.
    let nonmonotonic = options.max_consecutive_nonmonotonic_steps > 0;
    let mut reference_cost = cost;
    let mut reference_model_decrease = 0.0;
    let mut candidate_reference_cost = cost;
    let mut candidate_model_decrease = 0.0;
    let mut minimum_cost = cost;
    let mut consecutive_nonmonotonic = 0usize;
    let mut best_x: Option<Vec<f64>> = None;

    let mut outcome: Option<(TerminationType, String)> = None;
    for iteration in 1..=options.max_iterations {
        let it_start = Instant::now();
        let (step_tilde, step_tilde_norm) = match options.dogleg_type {
            DoglegType::Traditional => traditional_step(&model, radius),
            DoglegType::Subspace => subspace_step(&model, radius),
        };
        // Back to parameter units, then onto the box.
        let mut delta = vec![0.0; n];
        for i in 0..n {
            delta[i] = model.scale[i] * step_tilde[i] / model.diag[i];
        }
        if bounded {
            for v in 0..layout.num_vars() {
                for k in 0..layout.var_size(v) {
                    let i = layout.var_offset[v] + k;
                    let xi = x[layout.value_index(v, k)];
                    delta[i] = (xi + delta[i]).clamp(lin.lower[i], lin.upper[i]) - xi;
                }
            }
        }
        let step_norm = norm(&delta);
        // The model decrease of the step actually taken, in the scaled variables.
        let ds: Vec<f64> = delta.iter().zip(&model.scale).map(|(d, s)| d / s).collect();
        let model_decrease = -(dot(&model.gs, &ds) + 0.5 * layout.hess_form(&model.hess, &ds, &ds));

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

        let candidate = layout.plus(&x, &delta);
        let t = Instant::now();
        let evaluated = if model_decrease > 0.0 {
            layout
                .evaluate(problem, &candidate, &mut cand, None)
                .map(|c| (c, -layout.cost_change(problem, &raw, &cand)))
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
            ratio = decrease / model_decrease;
            if nonmonotonic && let Some(c) = candidate_cost {
                let historical = (reference_cost - c) / (reference_model_decrease + model_decrease);
                ratio = ratio.max(historical);
            }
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
            if nonmonotonic {
                let new_cost = candidate_cost.expect("an accepted step was evaluated");
                reference_model_decrease += model_decrease;
                candidate_model_decrease += model_decrease;
                if new_cost < minimum_cost {
                    minimum_cost = new_cost;
                    best_x = None;
                    consecutive_nonmonotonic = 0;
                    candidate_reference_cost = new_cost;
                    candidate_model_decrease = 0.0;
                } else {
                    if best_x.is_none() {
                        // Entering a non-monotonic stretch: the point left is the best so far.
                        best_x = Some(previous);
                    }
                    consecutive_nonmonotonic += 1;
                    if new_cost > candidate_reference_cost {
                        candidate_reference_cost = new_cost;
                        candidate_model_decrease = 0.0;
                    }
                }
                if consecutive_nonmonotonic == options.max_consecutive_nonmonotonic_steps {
                    reference_cost = candidate_reference_cost;
                    reference_model_decrease = candidate_model_decrease;
                }
            }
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
            match layout.evaluate(problem, &x, &mut residuals, Some(&mut jac)) {
                Some(c) => cost = c,
                None => return Err(SolverError::JacobianEvaluationFailed),
            }
            lin.timers.jacobian += t.elapsed();
            if ratio < 0.25 {
                radius *= 0.5;
            }
            if ratio > 0.75 {
                radius = radius.max(3.0 * step_tilde_norm);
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
    if let Some(best) = best_x
        && minimum_cost < cost
    {
        x = best;
        cost = minimum_cost;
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

fn linear_failure_message() -> String {
    format!("the normal equations could not be factorised even with regularisation μ = {MAX_MU}")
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

/// What every linearisation reads or carries across iterations besides the point itself: the
/// layout and bounds, the linear solver (with its cached symbolic factorisation), the
/// regularisation μ, the persistent scalings and the timers.
struct Linearizer<'a> {
    layout: &'a Layout,
    options: &'a SolverOptions,
    lower: Vec<f64>,
    upper: Vec<f64>,
    normal: NormalSolver,
    mu: f64,
    scaling: Scaling,
    timers: Timers,
}

impl Linearizer<'_> {
    /// After an accepted step μ relaxes towards its minimum.
    fn relax_regularization(&mut self) {
        self.mu = (2.0 * self.mu / MU_INCREASE).max(self.options.min_regularization);
    }

    /// max and 2-norm of x − Π(x − g) over the free scalars.
    fn projected_gradient_norms(&self, x: &[f64], g: &[f64]) -> (f64, f64) {
        let layout = self.layout;
        let mut max: f64 = 0.0;
        let mut sq = 0.0;
        for v in 0..layout.num_vars() {
            for k in 0..layout.var_size(v) {
                let i = layout.var_offset[v] + k;
                let xi = x[layout.value_index(v, k)];
                let p = xi - (xi - g[i]).clamp(self.lower[i], self.upper[i]);
                max = max.max(p.abs());
                sq += p * p;
            }
        }
        (max, sq.sqrt())
    }

    /// The quadratic model at `x` from the (loss-corrected) residuals and Jacobian; `hess` is
    /// the buffer the normal matrix is assembled into (it moves into the model). `None` when
    /// the normal equations cannot be factorised even at the largest regularisation.
    fn linearize(
        &mut self,
        x: &[f64],
        residuals: &[f64],
        jac: &[f64],
        hess: &mut Vec<f64>,
    ) -> Option<Model> {
        let (layout, options) = (self.layout, self.options);
        let (lower, upper) = (&self.lower, &self.upper);
        let (normal, mu, scaling, timers) = (
            &mut self.normal,
            &mut self.mu,
            &mut self.scaling,
            &mut self.timers,
        );
        let n = layout.num_free();
        let t = Instant::now();
        let gradient = layout.gradient(residuals, jac);
        layout.assemble_hessian(jac, hess);
        // As in Ceres, the Jacobi scaling comes from the column norms at the starting point and
        // stays fixed, so the scaled problem does not change under the minimiser's feet.
        let scale: Vec<f64> = match scaling.jacobi.as_ref() {
            Some(s) => s.clone(),
            None => {
                let s: Vec<f64> = if options.jacobi_scaling {
                    let raw_diag = layout.hessian_diagonal(hess);
                    raw_diag
                        .iter()
                        .map(|d| 1.0 / (1.0 + d.max(0.0).sqrt()))
                        .collect()
                } else {
                    vec![1.0; n]
                };
                scaling.jacobi = Some(s.clone());
                s
            }
        };
        if options.jacobi_scaling {
            layout.scale_hessian(hess, &scale);
        }
        let mut gs: Vec<f64> = gradient.iter().zip(&scale).map(|(g, s)| g * s).collect();
        // Hold coordinates on a bound that the gradient pushes outward.
        let mut held = vec![false; n];
        let mut any_held = false;
        for v in 0..layout.num_vars() {
            for k in 0..layout.var_size(v) {
                let i = layout.var_offset[v] + k;
                let xi = x[layout.value_index(v, k)];
                if (xi <= lower[i] && gradient[i] > 0.0) || (xi >= upper[i] && gradient[i] < 0.0) {
                    held[i] = true;
                    any_held = true;
                    gs[i] = 0.0;
                }
            }
        }
        if any_held {
            layout.fix_scalars(hess, &held);
        }
        let hdiag = layout.hessian_diagonal(hess);
        let mut diag: Vec<f64> = hdiag
            .iter()
            .map(|d| {
                d.clamp(options.min_lm_diagonal, options.max_lm_diagonal)
                    .sqrt()
            })
            .collect();
        if options.monotone_scaling {
            // Moré's rule (MINPACK): a direction whose sensitivity fades keeps the scale it had,
            // so the trust region does not balloon along it.
            match scaling.max_diag.as_mut() {
                Some(m) => {
                    for (d, m) in diag.iter_mut().zip(m.iter_mut()) {
                        *m = m.max(*d);
                        *d = *m;
                    }
                }
                None => scaling.max_diag = Some(diag.clone()),
            }
        }
        let g_tilde: Vec<f64> = gs.iter().zip(&diag).map(|(g, d)| g / d).collect();
        let v: Vec<f64> = g_tilde.iter().zip(&diag).map(|(g, d)| g / d).collect();
        let curvature = layout.hess_form(hess, &v, &v);
        let gg = dot(&g_tilde, &g_tilde);
        let alpha = if curvature > 0.0 { gg / curvature } else { 0.0 };
        timers.normal += t.elapsed();

        let t = Instant::now();
        let rhs: Vec<f64> = gs.iter().map(|g| -g).collect();
        let mut step = None;
        while *mu < MAX_MU {
            let reg: Vec<f64> = diag.iter().map(|d| *mu * d * d).collect();
            timers.linear_solves += 1;
            if let Some(s) = normal.solve(layout, hess, &reg, &rhs) {
                step = Some(s);
                break;
            }
            *mu = (*mu * MU_INCREASE).max(FIRST_MU);
            tracing::debug!(
                mu = *mu,
                "normal equations not positive definite, raising regularisation"
            );
        }
        timers.linear += t.elapsed();
        let step = step?;
        let gn_tilde: Vec<f64> = step.iter().zip(&diag).map(|(s, d)| s * d).collect();
        let mut model = Model {
            gradient,
            hess: std::mem::take(hess),
            gs,
            scale,
            diag,
            g_tilde,
            gn_tilde,
            alpha,
            subspace: None,
        };
        if options.dogleg_type == DoglegType::Subspace {
            model.subspace = Some(subspace_model(layout, &model));
        }
        Some(model)
    }
}

/// Powell's dogleg in the spherical variables; returns the step and its norm.
fn traditional_step(m: &Model, radius: f64) -> (Vec<f64>, f64) {
    let gn_norm = norm(&m.gn_tilde);
    if gn_norm <= radius {
        return (m.gn_tilde.clone(), gn_norm);
    }
    let g_norm = norm(&m.g_tilde);
    if g_norm == 0.0 {
        let s: Vec<f64> = m.gn_tilde.iter().map(|v| v * radius / gn_norm).collect();
        return (s, radius);
    }
    if m.alpha * g_norm >= radius {
        let s: Vec<f64> = m.g_tilde.iter().map(|g| -radius / g_norm * g).collect();
        return (s, radius);
    }
    // On the segment from the Cauchy point a = −αg̃ to the GN point b: |a + β(b − a)| = Δ.
    let a: Vec<f64> = m.g_tilde.iter().map(|g| -m.alpha * g).collect();
    let ba: Vec<f64> = m.gn_tilde.iter().zip(&a).map(|(b, a)| b - a).collect();
    let aa = dot(&a, &a);
    let bb = dot(&ba, &ba);
    let c = dot(&a, &ba);
    let r2 = radius * radius;
    let disc = (c * c + bb * (r2 - aa)).max(0.0).sqrt();
    // Two algebraically equal forms; pick the one without cancellation.
    let beta = if c <= 0.0 {
        (disc - c) / bb
    } else {
        (r2 - aa) / (disc + c)
    };
    let s: Vec<f64> = a.iter().zip(&ba).map(|(a, d)| a + beta * d).collect();
    let sn = norm(&s);
    (s, sn)
}

fn subspace_model(layout: &Layout, m: &Model) -> Subspace {
    let g_norm = norm(&m.g_tilde);
    let u1: Vec<f64> = if g_norm > 0.0 {
        m.g_tilde.iter().map(|g| g / g_norm).collect()
    } else {
        let gn = norm(&m.gn_tilde).max(f64::MIN_POSITIVE);
        m.gn_tilde.iter().map(|g| g / gn).collect()
    };
    let proj = dot(&m.gn_tilde, &u1);
    let w: Vec<f64> = m
        .gn_tilde
        .iter()
        .zip(&u1)
        .map(|(g, u)| g - proj * u)
        .collect();
    let wn = norm(&w);
    let one_dimensional = wn <= 1e-12 * norm(&m.gn_tilde).max(f64::MIN_POSITIVE);
    let u2: Vec<f64> = if one_dimensional {
        vec![0.0; u1.len()]
    } else {
        w.iter().map(|v| v / wn).collect()
    };
    // B = Uᵀ D⁻¹ Ĥ D⁻¹ U.
    let unscale = |u: &[f64]| -> Vec<f64> { u.iter().zip(&m.diag).map(|(u, d)| u / d).collect() };
    let v1 = unscale(&u1);
    let b11 = layout.hess_form(&m.hess, &v1, &v1);
    let (b12, b22) = if one_dimensional {
        (0.0, 0.0)
    } else {
        let v2 = unscale(&u2);
        (
            layout.hess_form(&m.hess, &v1, &v2),
            layout.hess_form(&m.hess, &v2, &v2),
        )
    };
    Subspace {
        g: [dot(&u1, &m.g_tilde), dot(&u2, &m.g_tilde)],
        b: [[b11, b12], [b12, b22]],
        u: [u1, u2],
        one_dimensional,
    }
}

/// The minimiser of the model over the disc of `radius` in span{g̃, x̃_GN}: the GN point if
/// inside, else the boundary point found from the secular equation |(B + λI)⁻¹ g| = Δ.
fn subspace_step(m: &Model, radius: f64) -> (Vec<f64>, f64) {
    let gn_norm = norm(&m.gn_tilde);
    if gn_norm <= radius {
        return (m.gn_tilde.clone(), gn_norm);
    }
    let sub = m
        .subspace
        .as_ref()
        .expect("subspace model built for the subspace dogleg");
    let g_norm = norm(&m.g_tilde);
    if sub.one_dimensional || g_norm == 0.0 {
        return traditional_step(m, radius);
    }
    // Eigen-decomposition of the symmetric 2 × 2 B.
    let [[a, b], [_, d]] = sub.b;
    let tr = a + d;
    let det_term = (((a - d) * 0.5).powi(2) + b * b).sqrt();
    let l1 = tr * 0.5 - det_term;
    let l2 = tr * 0.5 + det_term;
    let q1 = if b.abs() > 1e-300 {
        let v = [l1 - d, b];
        let n = (v[0] * v[0] + v[1] * v[1]).sqrt();
        [v[0] / n, v[1] / n]
    } else if a <= d {
        [1.0, 0.0]
    } else {
        [0.0, 1.0]
    };
    let q2 = [-q1[1], q1[0]];
    let c1 = q1[0] * sub.g[0] + q1[1] * sub.g[1];
    let c2 = q2[0] * sub.g[0] + q2[1] * sub.g[1];
    let phi = |y: f64| (c1 / (l1 + y)).powi(2) + (c2 / (l2 + y)).powi(2);
    let mut lo = (-l1).max(0.0);
    let mut hi = lo + g_norm / radius + 1.0;
    while phi(hi) > radius * radius {
        hi *= 2.0;
    }
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if phi(mid) > radius * radius {
            lo = mid;
        } else {
            hi = mid;
        }
        if hi - lo <= 1e-15 * hi {
            break;
        }
    }
    let y = hi;
    let z1 = -c1 / (l1 + y);
    let z2 = -c2 / (l2 + y);
    let z = [z1 * q1[0] + z2 * q2[0], z1 * q1[1] + z2 * q2[1]];
    if !(z[0].is_finite() && z[1].is_finite()) {
        return traditional_step(m, radius);
    }
    let s: Vec<f64> = sub.u[0]
        .iter()
        .zip(&sub.u[1])
        .map(|(u1, u2)| z[0] * u1 + z[1] * u2)
        .collect();
    let sn = norm(&s);
    (s, sn)
}
