//! Robust loss functions ρ(s) of the squared residual norm s = |r|², and the Triggs correction
//! that folds ρ's curvature into the residuals and Jacobians the Gauss-Newton model sees.
//!
//! A block's cost is `½ · weight · ρ(|r|²)`. The losses are Ceres's: each has a scale `a`
//! beyond which residuals are down-weighted, and ρ(s) ≈ s for small s.

/// A loss function applied to one residual block's squared norm.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub enum Loss {
    /// ρ(s) = s: plain least squares.
    #[default]
    Trivial,
    /// ρ(s) = s for s ≤ a², 2a√s − a² beyond: quadratic inside, linear outside.
    Huber(f64),
    /// ρ(s) = a² log(1 + s/a²).
    Cauchy(f64),
    /// ρ(s) = 2a² (√(1 + s/a²) − 1): a smooth Huber.
    SoftL1(f64),
}

impl Loss {
    /// `[ρ(s), ρ'(s), ρ''(s)]`.
    pub fn evaluate(&self, s: f64) -> [f64; 3] {
        match *self {
            Loss::Trivial => [s, 1.0, 0.0],
            Loss::Huber(a) => {
                let b = a * a;
                if s <= b {
                    [s, 1.0, 0.0]
                } else {
                    let r = s.sqrt();
                    let d1 = a / r;
                    [2.0 * a * r - b, d1, -d1 / (2.0 * s)]
                }
            }
            Loss::Cauchy(a) => {
                let b = a * a;
                let c = 1.0 / b;
                let sum = 1.0 + s * c;
                let inv = 1.0 / sum;
                [b * sum.ln(), inv, -c * inv * inv]
            }
            Loss::SoftL1(a) => {
                let b = a * a;
                let c = 1.0 / b;
                let sum = 1.0 + s * c;
                let t = sum.sqrt();
                let d1 = 1.0 / t;
                [2.0 * b * (t - 1.0), d1, -c * d1 / (2.0 * sum)]
            }
        }
    }

    pub fn is_trivial(&self) -> bool {
        matches!(self, Loss::Trivial)
    }

    /// The scale must be positive and finite for the robust losses.
    pub(crate) fn validate(&self) -> Result<(), String> {
        match *self {
            Loss::Trivial => Ok(()),
            Loss::Huber(a) | Loss::Cauchy(a) | Loss::SoftL1(a) => {
                if a.is_finite() && a > 0.0 {
                    Ok(())
                } else {
                    Err(format!("loss scale must be positive and finite, got {a}"))
                }
            }
        }
    }
}

/// The Triggs correction (Triggs et al., "Bundle Adjustment — A Modern Synthesis", section 4.3)
/// as Ceres applies it: residuals r and Jacobians J are replaced by r̃ and J̃ such that the
/// Gauss-Newton Hessian J̃ᵀJ̃ matches ρ'JᵀJ + 2ρ''JᵀrrᵀJ where that is positive, and the
/// gradient J̃ᵀr̃ equals ρ'Jᵀr. Where ρ'' ≤ 0 (the robust, concave part of every loss here) the
/// curvature term is dropped, which keeps the model Hessian positive semi-definite.
#[derive(Clone, Copy, Debug)]
pub struct Corrector {
    sqrt_rho1: f64,
    residual_scaling: f64,
    alpha_sq_norm: f64,
}

impl Corrector {
    /// `rho` is `[ρ, ρ', ρ'']` at `sq_norm` = |r|², already multiplied by any block weight.
    pub fn new(sq_norm: f64, rho: [f64; 3]) -> Corrector {
        // ρ' > 0 for every loss here; guard the square root against a zero weight.
        let sqrt_rho1 = rho[1].max(0.0).sqrt();
        if sq_norm == 0.0 || rho[2] <= 0.0 || rho[1] <= 0.0 {
            return Corrector {
                sqrt_rho1,
                residual_scaling: sqrt_rho1,
                alpha_sq_norm: 0.0,
            };
        }
        // α is the smaller root of ½α² − α − (ρ''/ρ')·s = 0; with ρ', ρ'' > 0 the
        // discriminant exceeds one.
        let d = 1.0 + 2.0 * sq_norm * rho[2] / rho[1];
        let alpha = 1.0 - d.sqrt();
        Corrector {
            sqrt_rho1,
            residual_scaling: sqrt_rho1 / (1.0 - alpha),
            alpha_sq_norm: alpha / sq_norm,
        }
    }

    pub fn correct_residuals(&self, residuals: &mut [f64]) {
        for r in residuals {
            *r *= self.residual_scaling;
        }
    }

    /// `jacobian` is row-major `residuals.len() × cols`; `residuals` are the uncorrected ones.
    pub fn correct_jacobian(&self, residuals: &[f64], jacobian: &mut [f64], cols: usize) {
        if self.alpha_sq_norm == 0.0 {
            for v in jacobian.iter_mut() {
                *v *= self.sqrt_rho1;
            }
            return;
        }
        // J̃ = √ρ' (J − (α/s) r (rᵀJ))
        let mut rt_j = vec![0.0; cols];
        for (row, &r) in jacobian.chunks_exact(cols).zip(residuals) {
            for (acc, &j) in rt_j.iter_mut().zip(row) {
                *acc += r * j;
            }
        }
        for (row, &r) in jacobian.chunks_exact_mut(cols).zip(residuals) {
            for (j, &rj) in row.iter_mut().zip(&rt_j) {
                *j = self.sqrt_rho1 * (*j - self.alpha_sq_norm * r * rj);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const LOSSES: [Loss; 4] = [
        Loss::Trivial,
        Loss::Huber(0.7),
        Loss::Cauchy(1.3),
        Loss::SoftL1(0.5),
    ];

    #[test]
    fn derivatives_match_finite_differences() {
        for loss in LOSSES {
            for &s in &[0.01f64, 0.2, 0.45, 1.0, 3.7, 25.0] {
                let h = 1e-6 * s.max(1.0);
                let [r, d1, d2] = loss.evaluate(s);
                let [rp, d1p, _] = loss.evaluate(s + h);
                let [rm, d1m, _] = loss.evaluate(s - h);
                let fd1 = (rp - rm) / (2.0 * h);
                let fd2 = (d1p - d1m) / (2.0 * h);
                assert!(
                    (fd1 - d1).abs() < 1e-7 * d1.abs().max(1.0),
                    "{loss:?} s={s}: ρ' {d1} vs {fd1}"
                );
                assert!(
                    (fd2 - d2).abs() < 1e-6 * d2.abs().max(1e-3),
                    "{loss:?} s={s}: ρ'' {d2} vs {fd2}"
                );
                assert!(r <= s + 1e-12, "{loss:?}: robust losses never exceed s");
            }
        }
    }

    #[test]
    fn small_residuals_are_unchanged() {
        for loss in LOSSES {
            let [r, d1, _] = loss.evaluate(1e-10);
            assert!(
                (r - 1e-10).abs() < 1e-15 && (d1 - 1.0).abs() < 1e-9,
                "{loss:?}"
            );
        }
    }

    /// A loss that is convex beyond linear, so the Triggs branch with ρ'' > 0 is exercised.
    fn convex_rho(s: f64) -> [f64; 3] {
        [s + 0.25 * s * s, 1.0 + 0.5 * s, 0.5]
    }

    #[test]
    fn triggs_correction_matches_the_robust_model() {
        let r = [0.3, -1.1, 0.7];
        let j = [1.0, 0.5, -0.2, 2.0, 0.3, 0.9]; // 3 × 2
        let s: f64 = r.iter().map(|v| v * v).sum();
        for rho in [
            convex_rho(s),
            Loss::Cauchy(0.8).evaluate(s),
            Loss::SoftL1(2.0).evaluate(s),
        ] {
            let c = Corrector::new(s, rho);
            let mut rc = r;
            c.correct_residuals(&mut rc);
            let mut jc = j;
            c.correct_jacobian(&r, &mut jc, 2);
            // Gradient: J̃ᵀr̃ = ρ' Jᵀ r.
            for col in 0..2 {
                let g: f64 = (0..3).map(|k| jc[2 * k + col] * rc[k]).sum();
                let want: f64 = rho[1] * (0..3).map(|k| j[2 * k + col] * r[k]).sum::<f64>();
                assert!((g - want).abs() < 1e-12, "gradient {g} vs {want}");
            }
            // Hessian: J̃ᵀJ̃ = JᵀJ ρ' + 2ρ'' JᵀrrᵀJ when ρ'' > 0, else ρ' JᵀJ.
            let jtr: Vec<f64> = (0..2)
                .map(|c| (0..3).map(|k| j[2 * k + c] * r[k]).sum())
                .collect();
            for a in 0..2 {
                for b in 0..2 {
                    let h: f64 = (0..3).map(|k| jc[2 * k + a] * jc[2 * k + b]).sum();
                    let jtj: f64 = (0..3).map(|k| j[2 * k + a] * j[2 * k + b]).sum();
                    let want = rho[1] * jtj
                        + if rho[2] > 0.0 {
                            2.0 * rho[2] * jtr[a] * jtr[b]
                        } else {
                            0.0
                        };
                    assert!((h - want).abs() < 1e-10, "H[{a}{b}] {h} vs {want}");
                }
            }
        }
    }
}
