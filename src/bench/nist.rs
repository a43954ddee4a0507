//! The NIST StRD nonlinear regression problems (public-domain `.dat` files): a reader, each
//! model with analytic derivatives, and the log relative error (LRE) used to score a fit.
//!
//! The model is identified by the dataset name and checked against the formula in the file's
//! text, so a renamed or unknown file is an error rather than a silent mis-fit.

use std::f64::consts::PI;
use std::path::{Path, PathBuf};

use crate::solver::{CostError, CostFunction, Loss, ParameterBlockId, Problem};

#[derive(Debug, thiserror::Error)]
pub enum NistError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Format { path: PathBuf, message: String },
}

/// The models of the StRD nonlinear regression suite.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NistModel {
    /// b1 (1 − exp(−b2 x)): Misra1a, BoxBOD.
    Misra1a,
    /// exp(−b1 x) / (b2 + b3 x): Chwirut1, Chwirut2.
    Chwirut,
    DanWood,
    Bennett5,
    Enso,
    Eckerle4,
    /// b1 e^(−b2 x) + two Gaussians: Gauss1–3.
    Gauss,
    /// cubic / cubic: Hahn1, Thurber.
    CubicCubic,
    /// quadratic / quadratic: Kirby2.
    QuadQuad,
    /// three exponentials: Lanczos1–3.
    Lanczos,
    Mgh09,
    Mgh10,
    Mgh17,
    Misra1b,
    Misra1c,
    Misra1d,
    /// log y = b1 − b2 x1 exp(−b3 x2).
    Nelson,
    Rat42,
    Rat43,
    Roszman1,
}

impl NistModel {
    /// The model for a dataset name, and a fragment its formula text must contain.
    fn for_dataset(name: &str) -> Option<(NistModel, usize, &'static str)> {
        use NistModel::*;
        Some(match name {
            "Misra1a" | "BoxBOD" => (Misra1a, 2, "b1*(1-exp[-b2*x])"),
            "Chwirut1" | "Chwirut2" => (Chwirut, 3, "/(b2+b3*x)"),
            "DanWood" => (DanWood, 2, "b1*x**b2"),
            "Bennett5" => (Bennett5, 3, "b1 * (b2+x)**(-1/b3)"),
            "ENSO" => (Enso, 9, "b8*cos( 2*pi*x/b7 )"),
            "Eckerle4" => (Eckerle4, 3, "(b1/b2) * exp[-0.5*((x-b3)/b2)**2]"),
            "Gauss1" | "Gauss2" | "Gauss3" => (Gauss, 8, "b6*exp( -(x-b7)**2 / b8**2 )"),
            "Hahn1" | "Thurber" => (CubicCubic, 7, "b7*x**3)"),
            "Kirby2" => (QuadQuad, 5, "(1 + b4*x + b5*x**2)"),
            "Lanczos1" | "Lanczos2" | "Lanczos3" => (Lanczos, 6, "b5*exp(-b6*x)"),
            "MGH09" => (Mgh09, 4, "b1*(x**2+x*b2) / (x**2+x*b3+b4)"),
            "MGH10" => (Mgh10, 3, "b1 * exp[b2/(x+b3)]"),
            "MGH17" => (Mgh17, 5, "b1 + b2*exp[-x*b4] + b3*exp[-x*b5]"),
            "Misra1b" => (Misra1b, 2, "b1 * (1-(1+b2*x/2)**(-2))"),
            "Misra1c" => (Misra1c, 2, "b1 * (1-(1+2*b2*x)**(-.5))"),
            "Misra1d" => (Misra1d, 2, "b1*b2*x*((1+b2*x)**(-1))"),
            "Nelson" => (Nelson, 3, "log[y] = b1 - b2*x1 * exp[-b3*x2]"),
            "Rat42" => (Rat42, 3, "b1 / (1+exp[b2-b3*x])"),
            "Rat43" => (Rat43, 4, "b1 / ((1+exp[b2-b3*x])**(1/b4))"),
            "Roszman1" => (Roszman1, 4, "arctan[b3/(x-b4)]/pi"),
            _ => return None,
        })
    }

    /// Number of predictor columns in the data.
    pub fn num_predictors(self) -> usize {
        if self == NistModel::Nelson { 2 } else { 1 }
    }

    /// The model value at predictors `x` and its gradient with respect to `b` (written into
    /// `grad` when given).
    pub fn eval(self, b: &[f64], x: &[f64], grad: Option<&mut [f64]>) -> f64 {
        use NistModel::*;
        let mut g = [0.0f64; 9];
        let x0 = x[0];
        let f = match self {
            Misra1a => {
                let e = (-b[1] * x0).exp();
                g[0] = 1.0 - e;
                g[1] = b[0] * x0 * e;
                b[0] * (1.0 - e)
            }
            Chwirut => {
                let e = (-b[0] * x0).exp();
                let q = b[1] + b[2] * x0;
                g[0] = -x0 * e / q;
                g[1] = -e / (q * q);
                g[2] = -x0 * e / (q * q);
                e / q
            }
            DanWood => {
                let p = x0.powf(b[1]);
                g[0] = p;
                g[1] = b[0] * p * x0.ln();
                b[0] * p
            }
            Bennett5 => {
                let u = b[1] + x0;
                let p = u.powf(-1.0 / b[2]);
                g[0] = p;
                g[1] = -b[0] / b[2] * p / u;
                g[2] = b[0] * p * u.ln() / (b[2] * b[2]);
                b[0] * p
            }
            Enso => {
                let w = 2.0 * PI * x0;
                let a1 = w / 12.0;
                let a4 = w / b[3];
                let a7 = w / b[6];
                g[0] = 1.0;
                g[1] = a1.cos();
                g[2] = a1.sin();
                g[4] = a4.cos();
                g[5] = a4.sin();
                g[3] = (-b[4] * a4.sin() + b[5] * a4.cos()) * (-a4 / b[3]);
                g[7] = a7.cos();
                g[8] = a7.sin();
                g[6] = (-b[7] * a7.sin() + b[8] * a7.cos()) * (-a7 / b[6]);
                b[0] + b[1] * g[1]
                    + b[2] * g[2]
                    + b[4] * g[4]
                    + b[5] * g[5]
                    + b[7] * g[7]
                    + b[8] * g[8]
            }
            Eckerle4 => {
                let t = (x0 - b[2]) / b[1];
                let e = (-0.5 * t * t).exp();
                let f = b[0] / b[1] * e;
                g[0] = e / b[1];
                g[1] = -f / b[1] + f * t * t / b[1];
                g[2] = f * t / b[1];
                f
            }
            Gauss => {
                let e = (-b[1] * x0).exp();
                let gauss = |c: f64, w: f64| {
                    let d = x0 - c;
                    let v = (-d * d / (w * w)).exp();
                    (v, v * 2.0 * d / (w * w), v * 2.0 * d * d / (w * w * w))
                };
                let (v1, dc1, dw1) = gauss(b[3], b[4]);
                let (v2, dc2, dw2) = gauss(b[6], b[7]);
                g[0] = e;
                g[1] = -b[0] * x0 * e;
                g[2] = v1;
                g[3] = b[2] * dc1;
                g[4] = b[2] * dw1;
                g[5] = v2;
                g[6] = b[5] * dc2;
                g[7] = b[5] * dw2;
                b[0] * e + b[2] * v1 + b[5] * v2
            }
            CubicCubic => {
                let (x2, x3) = (x0 * x0, x0 * x0 * x0);
                let num = b[0] + b[1] * x0 + b[2] * x2 + b[3] * x3;
                let den = 1.0 + b[4] * x0 + b[5] * x2 + b[6] * x3;
                let f = num / den;
                g[0] = 1.0 / den;
                g[1] = x0 / den;
                g[2] = x2 / den;
                g[3] = x3 / den;
                g[4] = -f * x0 / den;
                g[5] = -f * x2 / den;
                g[6] = -f * x3 / den;
                f
            }
            QuadQuad => {
                let x2 = x0 * x0;
                let num = b[0] + b[1] * x0 + b[2] * x2;
                let den = 1.0 + b[3] * x0 + b[4] * x2;
                let f = num / den;
                g[0] = 1.0 / den;
                g[1] = x0 / den;
                g[2] = x2 / den;
                g[3] = -f * x0 / den;
                g[4] = -f * x2 / den;
                f
            }
            Lanczos => {
                let mut f = 0.0;
                for k in 0..3 {
                    let e = (-b[2 * k + 1] * x0).exp();
                    g[2 * k] = e;
                    g[2 * k + 1] = -b[2 * k] * x0 * e;
                    f += b[2 * k] * e;
                }
                f
            }
            Mgh09 => {
                let num = x0 * x0 + x0 * b[1];
                let den = x0 * x0 + x0 * b[2] + b[3];
                g[0] = num / den;
                g[1] = b[0] * x0 / den;
                g[2] = -b[0] * num * x0 / (den * den);
                g[3] = -b[0] * num / (den * den);
                b[0] * num / den
            }
            Mgh10 => {
                let u = x0 + b[2];
                let e = (b[1] / u).exp();
                g[0] = e;
                g[1] = b[0] * e / u;
                g[2] = -b[0] * e * b[1] / (u * u);
                b[0] * e
            }
            Mgh17 => {
                let e4 = (-x0 * b[3]).exp();
                let e5 = (-x0 * b[4]).exp();
                g[0] = 1.0;
                g[1] = e4;
                g[2] = e5;
                g[3] = -b[1] * x0 * e4;
                g[4] = -b[2] * x0 * e5;
                b[0] + b[1] * e4 + b[2] * e5
            }
            Misra1b => {
                let u = 1.0 + b[1] * x0 / 2.0;
                g[0] = 1.0 - u.powi(-2);
                g[1] = b[0] * x0 * u.powi(-3);
                b[0] * g[0]
            }
            Misra1c => {
                let u = 1.0 + 2.0 * b[1] * x0;
                g[0] = 1.0 - u.powf(-0.5);
                g[1] = b[0] * x0 * u.powf(-1.5);
                b[0] * g[0]
            }
            Misra1d => {
                let u = 1.0 + b[1] * x0;
                g[0] = b[1] * x0 / u;
                g[1] = b[0] * x0 / (u * u);
                b[0] * g[0]
            }
            Nelson => {
                let x1 = x[1];
                let e = (-b[2] * x1).exp();
                g[0] = 1.0;
                g[1] = -x0 * e;
                g[2] = b[1] * x0 * x1 * e;
                b[0] - b[1] * x0 * e
            }
            Rat42 => {
                let e = (b[1] - b[2] * x0).exp();
                let u = 1.0 + e;
                g[0] = 1.0 / u;
                g[1] = -b[0] * e / (u * u);
                g[2] = b[0] * x0 * e / (u * u);
                b[0] / u
            }
            Rat43 => {
                let e = (b[1] - b[2] * x0).exp();
                let u = 1.0 + e;
                let p = u.powf(-1.0 / b[3]);
                let dpu = -b[0] / b[3] * p / u;
                g[0] = p;
                g[1] = dpu * e;
                g[2] = -dpu * x0 * e;
                g[3] = b[0] * p * u.ln() / (b[3] * b[3]);
                b[0] * p
            }
            Roszman1 => {
                let w = x0 - b[3];
                let q = b[2] / w;
                g[0] = 1.0;
                g[1] = -x0;
                g[2] = -1.0 / (PI * w * (1.0 + q * q));
                g[3] = -(b[2] / (w * w)) / (PI * (1.0 + q * q));
                b[0] - b[1] * x0 - q.atan() / PI
            }
        };
        if let Some(out) = grad {
            out.copy_from_slice(&g[..out.len()]);
        }
        f
    }
}

/// One StRD problem as read from its file.
#[derive(Clone, Debug)]
pub struct NistProblem {
    pub name: String,
    pub model: NistModel,
    /// "Lower", "Average" or "Higher" level of difficulty.
    pub difficulty: String,
    /// Per observation: response y and the predictors.
    pub observations: Vec<(f64, Vec<f64>)>,
    pub starts: [Vec<f64>; 2],
    pub certified: Vec<f64>,
    /// Significant digits of each certified value as printed.
    pub certified_digits: Vec<u32>,
    pub certified_rss: f64,
    pub certified_rss_digits: u32,
}

fn significant_digits(token: &str) -> u32 {
    let mantissa = token.split(['E', 'e']).next().unwrap_or("");
    let digits: String = mantissa.chars().filter(|c| c.is_ascii_digit()).collect();
    digits.trim_start_matches('0').len().max(1) as u32
}

impl NistProblem {
    pub fn load(path: &Path) -> Result<NistProblem, NistError> {
        let text = std::fs::read_to_string(path).map_err(|source| NistError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::parse(&text, path)
    }

    pub fn parse(text: &str, path: &Path) -> Result<NistProblem, NistError> {
        let err = |message: String| NistError::Format {
            path: path.to_path_buf(),
            message,
        };
        let lines: Vec<&str> = text.lines().collect();
        let field = |key: &str| {
            lines
                .iter()
                .find_map(|l| l.trim_start().strip_prefix(key).map(str::trim))
        };
        let name = field("Dataset Name:")
            .and_then(|s| s.split_whitespace().next())
            .ok_or_else(|| err("no 'Dataset Name:' line".into()))?
            .to_string();
        let (model, nparams, signature) = NistModel::for_dataset(&name)
            .ok_or_else(|| err(format!("unknown StRD dataset '{name}'")))?;
        let squashed: String = text.chars().filter(|c| !c.is_whitespace()).collect();
        if !squashed.contains(&signature.replace(' ', "")) {
            return Err(err(format!(
                "model text does not match {name}'s formula ({signature})"
            )));
        }
        let range = |what: &str| -> Result<(usize, usize), NistError> {
            let l = lines
                .iter()
                .find(|l| l.contains(what) && l.contains("(lines"))
                .ok_or_else(|| err(format!("no '{what} (lines a to b)' entry")))?;
            let inner = l.split("(lines").nth(1).unwrap_or("");
            let nums: Vec<usize> = inner
                .split(|c: char| !c.is_ascii_digit())
                .filter(|s| !s.is_empty())
                .filter_map(|s| s.parse().ok())
                .collect();
            match nums.as_slice() {
                [a, b, ..] if a <= b && *b <= lines.len() => Ok((*a, *b)),
                _ => Err(err(format!("bad line range for {what}: {l}"))),
            }
        };
        let (s0, _) = range("Starting Values")?;
        let (d0, d1) = range("Data")?;
        let mut starts = [Vec::new(), Vec::new()];
        let mut certified = Vec::new();
        let mut certified_digits = Vec::new();
        for k in 0..nparams {
            let l = lines[s0 - 1 + k];
            let rest = l.split('=').nth(1).ok_or_else(|| {
                err(format!(
                    "line {}: expected 'bN = start1 start2 certified sd'",
                    s0 + k
                ))
            })?;
            let toks: Vec<&str> = rest.split_whitespace().collect();
            let nums: Vec<f64> = toks.iter().filter_map(|t| t.parse().ok()).collect();
            if nums.len() < 4 || nums.len() != toks.len() {
                return Err(err(format!(
                    "line {}: expected four numbers after '='",
                    s0 + k
                )));
            }
            starts[0].push(nums[0]);
            starts[1].push(nums[1]);
            certified.push(nums[2]);
            certified_digits.push(significant_digits(toks[2]));
        }
        let rss_tok = field("Residual Sum of Squares:")
            .and_then(|s| s.split_whitespace().next())
            .ok_or_else(|| err("no 'Residual Sum of Squares:' line".into()))?;
        let certified_rss: f64 = rss_tok
            .parse()
            .map_err(|_| err(format!("bad residual sum of squares '{rss_tok}'")))?;
        let np = model.num_predictors();
        let mut observations = Vec::new();
        for (i, l) in lines[d0 - 1..d1].iter().enumerate() {
            let nums: Result<Vec<f64>, _> = l.split_whitespace().map(str::parse::<f64>).collect();
            let nums =
                nums.map_err(|_| err(format!("line {}: data row is not numeric", d0 + i)))?;
            if nums.len() != 1 + np {
                return Err(err(format!(
                    "line {}: expected {} columns, got {}",
                    d0 + i,
                    1 + np,
                    nums.len()
                )));
            }
            observations.push((nums[0], nums[1..].to_vec()));
        }
        let difficulty = ["Lower", "Average", "Higher"]
            .iter()
            .find(|d| text.contains(&format!("{d} Level of Difficulty")))
            .map(|d| d.to_string())
            .unwrap_or_default();
        Ok(NistProblem {
            name,
            model,
            difficulty,
            observations,
            starts,
            certified,
            certified_digits,
            certified_rss,
            certified_rss_digits: significant_digits(rss_tok),
        })
    }

    pub fn num_parameters(&self) -> usize {
        self.certified.len()
    }

    /// A problem with one parameter block at `start` and one residual block per observation.
    pub fn build(&self, start: &[f64]) -> (Problem, ParameterBlockId) {
        let mut problem = Problem::new();
        let b = problem.add_parameter_block(start);
        let sizes = [self.num_parameters()];
        for (y, x) in &self.observations {
            let target = if self.model == NistModel::Nelson {
                y.ln()
            } else {
                *y
            };
            problem
                .add_residual_block(
                    NistResidual {
                        model: self.model,
                        x: x.clone(),
                        y: target,
                        sizes,
                    },
                    Loss::Trivial,
                    &[b],
                )
                .expect("block sizes match by construction");
        }
        (problem, b)
    }

    /// Σ (y − f)² at `b`.
    pub fn rss(&self, b: &[f64]) -> f64 {
        self.observations
            .iter()
            .map(|(y, x)| {
                let target = if self.model == NistModel::Nelson {
                    y.ln()
                } else {
                    *y
                };
                let r = self.model.eval(b, x, None) - target;
                r * r
            })
            .sum()
    }
}

struct NistResidual {
    model: NistModel,
    x: Vec<f64>,
    y: f64,
    sizes: [usize; 1],
}

impl CostFunction for NistResidual {
    fn num_residuals(&self) -> usize {
        1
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
        let grad = jac.and_then(|j| j[0].as_deref_mut());
        r[0] = self.model.eval(p[0], &self.x, grad) - self.y;
        if r[0].is_finite() {
            Ok(())
        } else {
            Err(CostError::new(format!(
                "the model is not finite at x = {:?}",
                self.x
            )))
        }
    }
}

/// Log relative error −log10(|x − c| / |c|) (−log10 |x| when c = 0), capped at the
/// certified value's significant digits and floored at 0, as McCullough scores StRD results.
pub fn lre(value: f64, certified: f64, digits: u32) -> f64 {
    if !value.is_finite() {
        return 0.0;
    }
    let err = if certified == 0.0 {
        value.abs()
    } else {
        (value - certified).abs() / certified.abs()
    };
    if err == 0.0 {
        return digits as f64;
    }
    (-err.log10()).clamp(0.0, digits as f64)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::solver::cost::max_jacobian_error;

    const MISRA1A: &str = "NIST/ITL StRD
Dataset Name:  Misra1a           (Misra1a.dat)

File Format:   ASCII
               Starting Values   (lines 13 to 14)
               Certified Values  (lines 13 to 19)
               Data              (lines 21 to 24)
Model:         y = b1*(1-exp[-b2*x])  +  e

Lower Level of Difficulty
          Starting values                  Certified Values
        Start 1     Start 2           Parameter     Standard Deviation
  b1 =   500         250           2.3894212918E+02  2.7070075241E+00
  b2 =   1.0E-04     5.0E-04       5.5015643181E-04  7.2668688436E-06

Residual Sum of Squares:                    1.2455138894E-01
Residual Standard Deviation:                1.0187876330E-01
Degrees of Freedom:                               12
Number of Observations:                           14
Data:   y               x
      10.07E0      77.6E0
      14.73E0     114.9E0
      17.94E0     141.1E0
      23.93E0     190.8E0
";

    #[test]
    fn parses_a_file_and_rejects_a_wrong_formula() {
        let p = NistProblem::parse(MISRA1A, Path::new("Misra1a.dat")).unwrap();
        assert_eq!(p.name, "Misra1a");
        assert_eq!(p.starts[0], vec![500.0, 1e-4]);
        assert_eq!(p.certified[1], 5.5015643181e-4);
        assert_eq!(p.certified_digits, vec![11, 11]);
        assert_eq!(p.observations.len(), 4);
        assert_eq!(p.difficulty, "Lower");
        let bad = MISRA1A.replace("b1*(1-exp[-b2*x])", "b1*(1-exp[-b2*x*x])");
        let e = NistProblem::parse(&bad, Path::new("x.dat"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("x.dat") && e.contains("formula"), "{e}");
    }

    #[test]
    fn lre_counts_digits() {
        assert!((lre(1.2345e3, 1.2346e3, 11) - 4.09).abs() < 0.01);
        assert_eq!(lre(2.0, 2.0, 11), 11.0);
        assert_eq!(lre(5.0, 1.0, 11), 0.0);
    }

    #[test]
    fn every_model_derivative_matches_finite_differences() {
        use NistModel::*;
        let cases: &[(NistModel, &[f64], &[f64])] = &[
            (Misra1a, &[240.0, 5e-4], &[100.0]),
            (Chwirut, &[0.19, 0.006, 0.01], &[2.0]),
            (DanWood, &[0.77, 4.0], &[1.5]),
            (Bennett5, &[-2500.0, 46.0, 0.9], &[11.0]),
            (
                Enso,
                &[10.5, 3.0, 0.5, 44.0, -1.6, 0.5, 26.9, -0.02, 0.25],
                &[7.0],
            ),
            (Eckerle4, &[1.55, 4.09, 451.5], &[450.0]),
            (
                Gauss,
                &[98.0, 0.01, 100.0, 65.0, 20.0, 70.0, 178.0, 16.0],
                &[70.0],
            ),
            (
                CubicCubic,
                &[1.0, -0.1, 0.005, -1e-6, -0.005, 1e-4, -1e-7],
                &[3.0],
            ),
            (QuadQuad, &[1.67, -0.14, 0.0026, -0.0017, 2e-5], &[30.0]),
            (Lanczos, &[0.09, 0.95, 0.86, 2.9, 1.55, 5.0], &[0.3]),
            (Mgh09, &[0.19, 0.19, 0.12, 0.14], &[0.5]),
            (Mgh10, &[0.0056, 6181.0, 345.0], &[80.0]),
            (Mgh17, &[0.37, 1.9, -1.46, 0.013, 0.022], &[50.0]),
            (Misra1b, &[337.0, 4e-4], &[200.0]),
            (Misra1c, &[636.0, 2e-4], &[200.0]),
            (Misra1d, &[437.0, 3e-4], &[200.0]),
            (Nelson, &[2.59, 5.6e-9, -0.057], &[8.0, 180.0]),
            (Rat42, &[72.0, 2.6, 0.067], &[20.0]),
            (Rat43, &[699.0, 5.3, 0.76, 1.28], &[5.0]),
            (Roszman1, &[0.2, -6e-6, 1200.0, -181.0], &[-3000.0]),
        ];
        for &(model, b, x) in cases {
            let cost = NistResidual {
                model,
                x: x.to_vec(),
                y: 0.0,
                sizes: [b.len()],
            };
            let mut g = vec![0.0; b.len()];
            let f = model.eval(b, x, Some(&mut g));
            let scale = f
                .abs()
                .max(g.iter().fold(0.0f64, |m, v| m.max(v.abs())))
                .max(1e-12);
            let err = max_jacobian_error(&cost, &[b], 1e-7);
            assert!(
                err < 1e-5 * scale,
                "{model:?}: Jacobian error {err} (scale {scale})"
            );
        }
    }
}
