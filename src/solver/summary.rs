//! What a solve did: per-iteration records and a report in the manner of Ceres's FullReport.

use std::fmt::Write as _;
use std::time::Duration;

use super::options::{DoglegType, LinearSolverType};

/// One trust-region iteration. Iteration 0 is the initial point.
#[derive(Clone, Debug)]
pub struct IterationSummary {
    pub iteration: usize,
    /// Cost after this iteration (the new point if the step was accepted).
    pub cost: f64,
    /// Decrease of the cost this iteration (0 if rejected).
    pub cost_change: f64,
    /// Max-norm of the projected gradient at the current point.
    pub gradient_max_norm: f64,
    pub gradient_norm: f64,
    /// Euclidean norm of the step tried (in parameter units).
    pub step_norm: f64,
    /// Actual over predicted decrease.
    pub relative_decrease: f64,
    /// Trust region radius after the update.
    pub trust_region_radius: f64,
    pub step_accepted: bool,
    pub iteration_time: Duration,
    pub cumulative_time: Duration,
}

#[derive(Clone, Debug, PartialEq, Eq)]
pub enum TerminationType {
    /// A tolerance was met.
    Convergence,
    /// `max_iterations` was reached: usable, possibly not converged (the paper caps on purpose).
    NoConvergence,
    /// The solve could not proceed (e.g. the linear solver failed at the largest regularisation).
    Failure,
}

#[derive(Clone, Debug)]
pub struct Summary {
    pub termination: TerminationType,
    pub message: String,
    pub initial_cost: f64,
    pub final_cost: f64,
    pub iterations: Vec<IterationSummary>,
    pub num_successful_steps: usize,
    pub num_unsuccessful_steps: usize,
    /// Candidate points at which a residual block could not be evaluated (each a rejected
    /// step), and the last such block with its reason.
    pub num_failed_evaluations: usize,
    pub last_evaluation_failure: Option<super::EvaluationFailure>,
    pub num_parameter_blocks: usize,
    pub num_parameters: usize,
    pub num_effective_parameter_blocks: usize,
    pub num_effective_parameters: usize,
    pub num_residual_blocks: usize,
    pub num_residuals: usize,
    pub dogleg_type: DoglegType,
    pub linear_solver_requested: LinearSolverType,
    pub linear_solver_used: LinearSolverType,
    /// Parameter blocks the Schur solver eliminated (0 for the other solvers).
    pub num_eliminated_parameter_blocks: usize,
    pub jacobi_scaling: bool,
    pub num_linear_solves: usize,
    pub total_time: Duration,
    pub preprocessor_time: Duration,
    pub residual_evaluation_time: Duration,
    pub jacobian_evaluation_time: Duration,
    pub normal_equations_time: Duration,
    pub linear_solver_time: Duration,
}

impl Summary {
    /// Accepted and rejected trust-region steps (iteration 0 is not a step).
    pub fn num_iterations(&self) -> usize {
        self.num_successful_steps + self.num_unsuccessful_steps
    }

    pub fn is_usable(&self) -> bool {
        self.termination != TerminationType::Failure
    }

    pub fn brief_report(&self) -> String {
        format!(
            "Dogleg: {:?}, initial cost {:.6e}, final cost {:.6e}, {} iterations ({} accepted), {:.3} s: {}",
            self.termination,
            self.initial_cost,
            self.final_cost,
            self.num_iterations(),
            self.num_successful_steps,
            self.total_time.as_secs_f64(),
            self.message
        )
    }

    /// Problem size, settings, the iteration table, costs and timings.
    pub fn full_report(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(s, "facesolve solver report");
        let _ = writeln!(s, "-----------------------");
        let _ = writeln!(s, "{:<28}{:>14}{:>14}", "", "Original", "Reduced");
        let _ = writeln!(
            s,
            "{:<28}{:>14}{:>14}",
            "Parameter blocks", self.num_parameter_blocks, self.num_effective_parameter_blocks
        );
        let _ = writeln!(
            s,
            "{:<28}{:>14}{:>14}",
            "Parameters", self.num_parameters, self.num_effective_parameters
        );
        let _ = writeln!(
            s,
            "{:<28}{:>14}{:>14}",
            "Residual blocks", self.num_residual_blocks, self.num_residual_blocks
        );
        let _ = writeln!(
            s,
            "{:<28}{:>14}{:>14}",
            "Residuals", self.num_residuals, self.num_residuals
        );
        let _ = writeln!(s);
        let _ = writeln!(s, "{:<28}{:>28}", "Minimizer", "TRUST_REGION / DOGLEG");
        let _ = writeln!(
            s,
            "{:<28}{:>28}",
            "Dogleg type",
            format!("{:?}", self.dogleg_type)
        );
        let _ = writeln!(
            s,
            "{:<28}{:>28}",
            "Linear solver",
            format!(
                "{:?} -> {:?}",
                self.linear_solver_requested, self.linear_solver_used
            )
        );
        if self.num_eliminated_parameter_blocks > 0 {
            let _ = writeln!(
                s,
                "{:<28}{:>28}",
                "Schur eliminated blocks", self.num_eliminated_parameter_blocks
            );
        }
        let _ = writeln!(s, "{:<28}{:>28}", "Jacobi scaling", self.jacobi_scaling);
        let _ = writeln!(s);
        let _ = writeln!(
            s,
            "{:>5} {:>14} {:>11} {:>11} {:>11} {:>11} {:>10} {:>4} {:>9} {:>9}",
            "iter",
            "cost",
            "cost_change",
            "|gradient|",
            "|step|",
            "tr_ratio",
            "tr_radius",
            "ok",
            "iter_time",
            "total"
        );
        for it in &self.iterations {
            let _ = writeln!(
                s,
                "{:>5} {:>14.6e} {:>11.2e} {:>11.2e} {:>11.2e} {:>11.2e} {:>10.2e} {:>4} {:>9.2e} {:>9.2e}",
                it.iteration,
                it.cost,
                it.cost_change,
                it.gradient_max_norm,
                it.step_norm,
                it.relative_decrease,
                it.trust_region_radius,
                if it.step_accepted { "yes" } else { "no" },
                it.iteration_time.as_secs_f64(),
                it.cumulative_time.as_secs_f64()
            );
        }
        let _ = writeln!(s);
        let _ = writeln!(s, "{:<28}{:>20.10e}", "Initial cost", self.initial_cost);
        let _ = writeln!(s, "{:<28}{:>20.10e}", "Final cost", self.final_cost);
        let _ = writeln!(
            s,
            "{:<28}{:>20.10e}",
            "Change",
            self.initial_cost - self.final_cost
        );
        let _ = writeln!(s);
        let _ = writeln!(
            s,
            "{:<28}{:>20}",
            "Successful steps", self.num_successful_steps
        );
        let _ = writeln!(
            s,
            "{:<28}{:>20}",
            "Unsuccessful steps", self.num_unsuccessful_steps
        );
        if let Some(failure) = &self.last_evaluation_failure {
            let _ = writeln!(
                s,
                "{:<28}{:>20}",
                "Failed evaluations", self.num_failed_evaluations
            );
            let _ = writeln!(s, "{:<28}{failure}", "Last failure");
        }
        let _ = writeln!(s, "{:<28}{:>20}", "Linear solves", self.num_linear_solves);
        let _ = writeln!(s);
        let t = |d: Duration| format!("{:.6}", d.as_secs_f64());
        let _ = writeln!(
            s,
            "{:<28}{:>20}",
            "Preprocessor (s)",
            t(self.preprocessor_time)
        );
        let _ = writeln!(
            s,
            "{:<28}{:>20}",
            "  Residual only eval (s)",
            t(self.residual_evaluation_time)
        );
        let _ = writeln!(
            s,
            "{:<28}{:>20}",
            "  Jacobian & residual (s)",
            t(self.jacobian_evaluation_time)
        );
        let _ = writeln!(
            s,
            "{:<28}{:>20}",
            "  Normal equations (s)",
            t(self.normal_equations_time)
        );
        let _ = writeln!(
            s,
            "{:<28}{:>20}",
            "  Linear solver (s)",
            t(self.linear_solver_time)
        );
        let _ = writeln!(s, "{:<28}{:>20}", "Total (s)", t(self.total_time));
        let _ = writeln!(s);
        let _ = writeln!(s, "Termination: {:?} ({})", self.termination, self.message);
        s
    }
}
