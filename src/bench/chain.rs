//! A synthetic frame chain like a sequence solve: per frame one block of parameters with a
//! nonlinear data term, and a nonlinear coupling between consecutive frames (as flow blocks
//! couple f and f+1). The text format written here is what benchmarks/ceres reads.

use std::io::Write;
use std::sync::Arc;

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::solver::{CostError, CostFunction, Loss, ParameterBlockId, Problem};

#[derive(Clone, Debug)]
pub struct ChainSpec {
    pub frames: usize,
    pub block_size: usize,
    pub seed: u64,
    pub coupling_weight: f64,
}

/// The generated data: shared data matrix M, per-frame targets and initial values.
pub struct ChainData {
    pub spec: ChainSpec,
    /// Row-major n × n, shared by all frames.
    pub m: Arc<Vec<f64>>,
    /// Cubic term of the data residual.
    pub beta: f64,
    /// Amplitude of the coupling's sine term.
    pub delta: f64,
    /// frames × n targets.
    pub y: Vec<f64>,
    /// frames × n initial values.
    pub x0: Vec<f64>,
}

impl ChainData {
    pub fn generate(spec: &ChainSpec) -> ChainData {
        let n = spec.block_size;
        let mut rng = ChaCha8Rng::seed_from_u64(spec.seed);
        let mut m = vec![0.0; n * n];
        for r in 0..n {
            for c in 0..n {
                m[r * n + c] = if r == c { 1.0 } else { 0.0 }
                    + 0.3 * (rng.random::<f64>() * 2.0 - 1.0) / (n as f64).sqrt();
            }
        }
        let beta = 0.1;
        let delta = 0.2;
        let mut y = vec![0.0; spec.frames * n];
        for f in 0..spec.frames {
            let truth: Vec<f64> = (0..n).map(|k| (0.05 * f as f64 + k as f64).sin()).collect();
            for k in 0..n {
                let mx: f64 = (0..n).map(|c| m[k * n + c] * truth[c]).sum();
                let noise = 0.01 * (rng.random::<f64>() * 2.0 - 1.0);
                y[f * n + k] = mx + beta * truth[k].powi(3) + noise;
            }
        }
        ChainData {
            spec: spec.clone(),
            m: Arc::new(m),
            beta,
            delta,
            y,
            x0: vec![0.0; spec.frames * n],
        }
    }

    /// The problem, blocks added frame by frame (the order the chain solver needs).
    pub fn build(&self) -> (Problem, Vec<ParameterBlockId>) {
        let n = self.spec.block_size;
        let mut p = Problem::new();
        let ids: Vec<ParameterBlockId> = (0..self.spec.frames)
            .map(|f| p.add_parameter_block(&self.x0[f * n..(f + 1) * n]))
            .collect();
        for f in 0..self.spec.frames {
            let cost = ChainDataCost {
                m: self.m.clone(),
                beta: self.beta,
                y: self.y[f * n..(f + 1) * n].to_vec(),
                sizes: [n],
            };
            p.add_residual_block(cost, Loss::Trivial, &[ids[f]])
                .expect("sizes match");
            if f > 0 {
                let cost = ChainCouplingCost {
                    w: self.spec.coupling_weight,
                    delta: self.delta,
                    sizes: [n, n],
                };
                p.add_residual_block(cost, Loss::Trivial, &[ids[f - 1], ids[f]])
                    .expect("sizes match");
            }
        }
        (p, ids)
    }

    /// `chain frames n beta w delta`, then M, the targets and the initial values.
    pub fn write(&self, out: &mut impl Write) -> std::io::Result<()> {
        let n = self.spec.block_size;
        writeln!(
            out,
            "chain {} {} {:.17e} {:.17e} {:.17e}",
            self.spec.frames, n, self.beta, self.spec.coupling_weight, self.delta
        )?;
        for row in self.m.chunks(n) {
            let s: Vec<String> = row.iter().map(|v| format!("{v:.17e}")).collect();
            writeln!(out, "{}", s.join(" "))?;
        }
        for v in [&self.y, &self.x0] {
            for row in v.chunks(n) {
                let s: Vec<String> = row.iter().map(|v| format!("{v:.17e}")).collect();
                writeln!(out, "{}", s.join(" "))?;
            }
        }
        Ok(())
    }
}

/// r = M x + β x³ − y.
struct ChainDataCost {
    m: Arc<Vec<f64>>,
    beta: f64,
    y: Vec<f64>,
    sizes: [usize; 1],
}

impl CostFunction for ChainDataCost {
    fn num_residuals(&self) -> usize {
        self.y.len()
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
        let n = self.y.len();
        let x = p[0];
        for k in 0..n {
            let row = &self.m[k * n..(k + 1) * n];
            r[k] = row.iter().zip(x).map(|(a, b)| a * b).sum::<f64>() + self.beta * x[k].powi(3)
                - self.y[k];
        }
        if let Some(jac) = jac
            && let Some(j) = jac[0].as_deref_mut()
        {
            j.copy_from_slice(&self.m);
            for k in 0..n {
                j[k * n + k] += 3.0 * self.beta * x[k] * x[k];
            }
        }
        Ok(())
    }
}

/// r = w d + δ sin(d), d = x_{f+1} − x_f.
struct ChainCouplingCost {
    w: f64,
    delta: f64,
    sizes: [usize; 2],
}

impl CostFunction for ChainCouplingCost {
    fn num_residuals(&self) -> usize {
        self.sizes[0]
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
        let mut dr = vec![0.0; n];
        for k in 0..n {
            let d = p[1][k] - p[0][k];
            r[k] = self.w * d + self.delta * d.sin();
            dr[k] = self.w + self.delta * d.cos();
        }
        if let Some(jac) = jac {
            for (bi, sign) in [(0usize, -1.0), (1, 1.0)] {
                if let Some(j) = jac[bi].as_deref_mut() {
                    j.fill(0.0);
                    for k in 0..n {
                        j[k * n + k] = sign * dr[k];
                    }
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::solver::cost::max_jacobian_error;

    #[test]
    fn chain_jacobians_match_finite_differences() {
        let d = ChainData::generate(&ChainSpec {
            frames: 3,
            block_size: 4,
            seed: 9,
            coupling_weight: 1.0,
        });
        let a = [0.3, -0.2, 0.9, 0.1];
        let b = [0.5, 0.4, -0.7, 0.2];
        let data = ChainDataCost {
            m: d.m.clone(),
            beta: d.beta,
            y: d.y[..4].to_vec(),
            sizes: [4],
        };
        assert!(max_jacobian_error(&data, &[&a], 1e-6) < 1e-8);
        let c = ChainCouplingCost {
            w: 1.0,
            delta: d.delta,
            sizes: [4, 4],
        };
        assert!(max_jacobian_error(&c, &[&a, &b], 1e-6) < 1e-8);
    }
}
