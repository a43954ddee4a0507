//! The dogleg's step strategy: the quadratic model at a point and the step it proposes.
//!
//! Each linearisation takes the residuals at x (Jacobian J, gradient g = Jᵀr, Gauss-Newton
//! matrix H = JᵀJ, all after the loss correction), optionally Jacobi-scales the columns
//! (S = diag(1/(1 + |J_j|))), and works in the scaled space x = S x̂. As in Ceres, the trust
//! region is the ellipsoid |D x̂| ≤ Δ with D = diag(√clamp(diag Ĥ)), so in the variables
//! x̃ = D x̂ it is a ball. The Gauss-Newton step solves (Ĥ + μD²) x̂ = −ĝ with a small μ
//! (1e-8, raised tenfold while the factorisation fails, up to 1) so rank-deficient Jacobians
//! still give a step; μ relaxes again after accepted steps. The step inside the ball is Powell's
//! dogleg or the two-dimensional subspace minimiser.
//!
//! Bounds: coordinates sitting on a bound whose gradient points outward are held for the
//! iteration (their rows and columns of Ĥ are replaced by the identity's), the dogleg step is
//! computed for the rest, then projected onto the box.

use std::time::{Duration, Instant};

use crate::solver::linear::NormalSolver;
use crate::solver::options::{DoglegType, SolverOptions};
use crate::solver::sparse::Layout;

/// The first non-zero regularisation tried when the factorisation fails at a smaller one.
const FIRST_MU: f64 = 1e-8;
const MAX_MU: f64 = 1.0;
const MU_INCREASE: f64 = 10.0;

/// Everything about the quadratic model at the current point.
pub(super) struct Model {
    /// Unscaled gradient of the cost.
    pub(super) gradient: Vec<f64>,
    /// Ĥ = S H S with held coordinates replaced by identity rows and columns.
    pub(super) hess: Vec<f64>,
    /// ĝ = S g (zero at held coordinates).
    pub(super) gs: Vec<f64>,
    pub(super) scale: Vec<f64>,
    pub(super) diag: Vec<f64>,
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

pub(super) fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

pub(super) fn norm(a: &[f64]) -> f64 {
    dot(a, a).sqrt()
}

/// Scalings that persist across linearisations.
#[derive(Default)]
pub(super) struct Scaling {
    jacobi: Option<Vec<f64>>,
    max_diag: Option<Vec<f64>>,
}

#[derive(Default)]
pub(super) struct Timers {
    pub(super) residual: Duration,
    pub(super) jacobian: Duration,
    pub(super) normal: Duration,
    pub(super) linear: Duration,
    pub(super) linear_solves: usize,
}

pub(super) fn linear_failure_message() -> String {
    format!("the normal equations could not be factorised even with regularisation μ = {MAX_MU}")
}

/// What every linearisation reads or carries across iterations besides the point itself: the
/// layout and bounds, the linear solver (with its cached symbolic factorisation), the
/// regularisation μ, the persistent scalings and the timers.
pub(super) struct Linearizer<'a> {
    pub(super) layout: &'a Layout,
    pub(super) options: &'a SolverOptions,
    pub(super) lower: Vec<f64>,
    pub(super) upper: Vec<f64>,
    /// Whether any free scalar has a finite bound (steps are then projected onto the box).
    pub(super) bounded: bool,
    pub(super) normal: NormalSolver,
    pub(super) mu: f64,
    pub(super) scaling: Scaling,
    pub(super) timers: Timers,
}

/// A trust-region step in parameter units, projected onto the bounds.
pub(super) struct Step {
    pub(super) delta: Vec<f64>,
    pub(super) norm: f64,
    /// The norm of the unprojected step in the spherical variables (for the radius update).
    pub(super) tilde_norm: f64,
    /// The model decrease of the step actually taken.
    pub(super) model_decrease: f64,
}

impl Linearizer<'_> {
    /// The dogleg step of `model` within `radius` at `x` (the step strategy the options name),
    /// back in parameter units and projected onto the box.
    pub(super) fn step(&self, model: &Model, x: &[f64], radius: f64) -> Step {
        let layout = self.layout;
        let n = layout.num_free();
        let (step_tilde, tilde_norm) = match self.options.dogleg_type {
            DoglegType::Traditional => traditional_step(model, radius),
            DoglegType::Subspace => subspace_step(model, radius),
        };
        // Back to parameter units, then onto the box.
        let mut delta = vec![0.0; n];
        for i in 0..n {
            delta[i] = model.scale[i] * step_tilde[i] / model.diag[i];
        }
        if self.bounded {
            for v in 0..layout.num_vars() {
                for k in 0..layout.var_size(v) {
                    let i = layout.var_offset[v] + k;
                    let xi = x[layout.value_index(v, k)];
                    delta[i] = (xi + delta[i]).clamp(self.lower[i], self.upper[i]) - xi;
                }
            }
        }
        let norm = norm(&delta);
        // The model decrease of the step actually taken, in the scaled variables.
        let ds: Vec<f64> = delta.iter().zip(&model.scale).map(|(d, s)| d / s).collect();
        let model_decrease = -(dot(&model.gs, &ds) + 0.5 * layout.hess_form(&model.hess, &ds, &ds));
        Step {
            delta,
            norm,
            tilde_norm,
            model_decrease,
        }
    }

    /// After an accepted step μ relaxes towards its minimum.
    pub(super) fn relax_regularization(&mut self) {
        self.mu = (2.0 * self.mu / MU_INCREASE).max(self.options.min_regularization);
    }

    /// max and 2-norm of x − Π(x − g) over the free scalars.
    pub(super) fn projected_gradient_norms(&self, x: &[f64], g: &[f64]) -> (f64, f64) {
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
    pub(super) fn linearize(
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
