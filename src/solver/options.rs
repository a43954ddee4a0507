//! Solver settings. Defaults follow Ceres's `Solver::Options` for a trust-region dogleg solve.

/// Which dogleg step the trust region takes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum DoglegType {
    /// Powell's dogleg: the path from the origin to the Cauchy point, then to the Gauss-Newton
    /// point, cut by the trust region.
    #[default]
    Traditional,
    /// The minimiser of the quadratic model over the trust region restricted to the plane spanned
    /// by the gradient and the Gauss-Newton step (Byrd, Schnabel, Shultz).
    Subspace,
}

/// How the (regularised) normal equations are solved.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum LinearSolverType {
    /// Dense Cholesky up to `dense_max_parameters` parameters, else the block-tridiagonal solver
    /// when the Hessian is a chain (and no elimination group is set), else the Schur complement
    /// when the elimination group (the problem's, or the automatic independent set) holds at
    /// least half the free parameters, else sparse Cholesky.
    #[default]
    Auto,
    /// Dense Cholesky (faer) of the full normal matrix.
    DenseCholesky,
    /// Sparse Cholesky (faer, AMD ordering) with the symbolic factorisation computed once.
    SparseCholesky,
    /// Block-tridiagonal elimination along the parameter-block order: linear in the number of
    /// blocks. Requires every residual block to touch at most two consecutive variable blocks.
    BlockTridiagonal,
    /// Schur complement (Ceres's SPARSE_SCHUR idea): eliminates the problem's elimination group
    /// ([`Problem::set_elimination_group`](super::Problem::set_elimination_group)) or, if none
    /// is set, a maximal independent set of blocks chosen by increasing degree (the points of a
    /// bundle adjustment); the reduced system is factored by dense Cholesky when small, else by
    /// sparse Cholesky with the symbolic factorisation computed once.
    Schur,
}

#[derive(Clone, Debug)]
pub struct SolverOptions {
    pub dogleg_type: DoglegType,
    pub linear_solver: LinearSolverType,
    /// Problems with at most this many free parameters use the dense path under `Auto`.
    pub dense_max_parameters: usize,
    pub max_iterations: usize,
    /// Stop when an accepted step changes the cost by less than this fraction: |Δf| ≤ tol · f.
    pub function_tolerance: f64,
    /// Stop when the projected gradient's max-norm, max |x − Π(x − g)|, is at most this.
    pub gradient_tolerance: f64,
    /// Stop when an accepted step is small: |Δx| ≤ tol · (|x| + tol).
    pub parameter_tolerance: f64,
    pub initial_trust_region_radius: f64,
    pub max_trust_region_radius: f64,
    /// Stop (converged) when the radius shrinks below this.
    pub min_trust_region_radius: f64,
    /// A step is accepted when actual/predicted decrease exceeds this.
    pub min_relative_decrease: f64,
    /// Scale the Jacobian's columns by 1/(1 + |J_j|) before solving, as Ceres does.
    pub jacobi_scaling: bool,
    /// Clamp of the squared column norms forming the dogleg's scaling diagonal D.
    pub min_lm_diagonal: f64,
    pub max_lm_diagonal: f64,
    /// Smallest μ of the regularised Gauss-Newton step (Ĥ + μD²) x̂ = −ĝ. Ceres uses 1e-8
    /// always; 0 takes the pure Gauss-Newton step whenever Ĥ factorises and regularises only
    /// when it does not (rank-deficient Jacobians), which avoids the bias μ puts on
    /// ill-conditioned directions.
    pub min_regularization: f64,
    /// Never let the trust region's scaling diagonal D shrink (Moré's rule, as MINPACK does);
    /// Ceres recomputes it every iteration (false).
    pub monotone_scaling: bool,
    /// Non-monotonic steps as in Ceres (`use_nonmonotonic_steps` with
    /// `max_consecutive_nonmonotonic_steps`): a step may raise the cost if the decrease
    /// measured from a reference cost of up to this many accepted steps back is good enough,
    /// which lets the solver cross small bumps along narrow valleys. 0 (default) is monotonic.
    /// The solve returns the best point visited.
    pub max_consecutive_nonmonotonic_steps: usize,
    /// Log every iteration at info level (otherwise at debug level).
    pub log_iterations: bool,
}

impl Default for SolverOptions {
    fn default() -> Self {
        SolverOptions {
            dogleg_type: DoglegType::Traditional,
            linear_solver: LinearSolverType::Auto,
            dense_max_parameters: 200,
            max_iterations: 50,
            function_tolerance: 1e-6,
            gradient_tolerance: 1e-10,
            parameter_tolerance: 1e-8,
            initial_trust_region_radius: 1e4,
            max_trust_region_radius: 1e16,
            min_trust_region_radius: 1e-32,
            min_relative_decrease: 1e-3,
            jacobi_scaling: true,
            min_lm_diagonal: 1e-6,
            max_lm_diagonal: 1e32,
            monotone_scaling: false,
            min_regularization: 1e-8,
            max_consecutive_nonmonotonic_steps: 0,
            log_iterations: false,
        }
    }
}

impl SolverOptions {
    pub(crate) fn validate(&self) -> Result<(), String> {
        let positive = [
            (
                "initial_trust_region_radius",
                self.initial_trust_region_radius,
            ),
            ("max_trust_region_radius", self.max_trust_region_radius),
            ("min_lm_diagonal", self.min_lm_diagonal),
            ("max_lm_diagonal", self.max_lm_diagonal),
        ];
        for (name, v) in positive {
            if v.is_nan() || v <= 0.0 {
                return Err(format!("{name} must be positive, got {v}"));
            }
        }
        let non_negative = [
            ("function_tolerance", self.function_tolerance),
            ("gradient_tolerance", self.gradient_tolerance),
            ("parameter_tolerance", self.parameter_tolerance),
            ("min_trust_region_radius", self.min_trust_region_radius),
            ("min_relative_decrease", self.min_relative_decrease),
            ("min_regularization", self.min_regularization),
        ];
        for (name, v) in non_negative {
            if v.is_nan() || v < 0.0 {
                return Err(format!("{name} must be non-negative, got {v}"));
            }
        }
        if self.min_regularization >= 1.0 {
            return Err("min_regularization must be below 1 (the largest μ tried)".into());
        }
        if self.min_lm_diagonal > self.max_lm_diagonal {
            return Err("min_lm_diagonal exceeds max_lm_diagonal".into());
        }
        if self.initial_trust_region_radius > self.max_trust_region_radius {
            return Err("initial_trust_region_radius exceeds max_trust_region_radius".into());
        }
        Ok(())
    }
}
