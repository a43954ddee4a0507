//! The linear strategies against each other on random bundle-adjustment-shaped systems.

use super::schur::{ReducedSolver, SchurState};
use super::sparse::SparseState;
use super::*;
use crate::solver::{CostError, CostFunction, Loss, Problem};
use rand::{RngExt, SeedableRng};

/// r = Σ_b A_b x_b − t with random A_b.
struct RandomLinear {
    m: usize,
    sizes: Vec<usize>,
    a: Vec<Vec<f64>>,
    t: Vec<f64>,
}

impl CostFunction for RandomLinear {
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
        r.iter_mut().zip(&self.t).for_each(|(r, t)| *r = -t);
        for (b, (x, a)) in p.iter().zip(&self.a).enumerate() {
            let n = self.sizes[b];
            for k in 0..self.m {
                r[k] += (0..n).map(|c| a[k * n + c] * x[c]).sum::<f64>();
            }
        }
        if let Some(jac) = jac {
            for (j, a) in jac.iter_mut().zip(&self.a) {
                if let Some(j) = j.as_deref_mut() {
                    j.copy_from_slice(a);
                }
            }
        }
        Ok(())
    }
}

/// A random bundle-adjustment-shaped problem: `cams` blocks (sizes 6 and 4), `points`
/// blocks (sizes 3 and 2), each point seen by 2–3 cameras in a ring, some camera-camera
/// residuals, a three-block residual, one constant camera, and a few points added before
/// the cameras (so their camera blocks are stored transposed).
fn random_ba(seed: u64, cams: usize, points: usize) -> (Problem, Vec<usize>) {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut u = move || rng.random::<f64>() * 2.0 - 1.0;
    let mut p = Problem::new();
    let early: Vec<_> = (0..3)
        .map(|_| p.add_parameter_block(&[u(), u(), u()]))
        .collect();
    let cam_ids: Vec<_> = (0..cams)
        .map(|i| {
            let n = if i % 3 == 0 { 4 } else { 6 };
            p.add_parameter_block(&(0..n).map(|_| u()).collect::<Vec<_>>())
        })
        .collect();
    let mut pts = early.clone();
    for i in 0..points {
        let n = if i % 4 == 0 { 2 } else { 3 };
        pts.push(p.add_parameter_block(&(0..n).map(|_| u()).collect::<Vec<_>>()));
    }
    let mut add = |p: &mut Problem, ids: &[crate::solver::ParameterBlockId], m: usize| {
        let sizes: Vec<usize> = ids.iter().map(|id| p.parameters(*id).len()).collect();
        let a = sizes
            .iter()
            .map(|n| (0..m * n).map(|_| u()).collect())
            .collect();
        let t = (0..m).map(|_| u()).collect();
        p.add_residual_block(RandomLinear { m, sizes, a, t }, Loss::Trivial, ids)
            .unwrap();
    };
    for (i, &pt) in pts.iter().enumerate() {
        let seen = 2 + i % 2;
        for k in 0..seen {
            add(&mut p, &[cam_ids[(i + k) % cams], pt], 2);
        }
    }
    add(&mut p, &[cam_ids[0], cam_ids[1], pts[5]], 3);
    add(&mut p, &[cam_ids[2], cam_ids[cams - 1]], 4);
    p.set_parameter_block_constant(cam_ids[cams / 2]).unwrap();
    let eliminated = pts.iter().map(|id| id.index()).collect();
    (p, eliminated)
}

fn solve_with(
    solver: NormalSolver,
    layout: &Layout,
    hess: &[f64],
    d: &[f64],
    b: &[f64],
) -> Vec<f64> {
    let mut solver = solver;
    solver.solve(layout, hess, d, b).expect("positive definite")
}

#[test]
fn schur_solves_match_sparse_and_dense_cholesky() {
    for (seed, cams, points, reduced_dense_max) in
        [(1, 5, 30, 1000), (2, 12, 90, 1000), (3, 40, 120, 0)]
    {
        let (p, params) = random_ba(seed, cams, points);
        let layout = Layout::new(&p);
        let x = layout.gather(&p);
        let mut r = vec![0.0; layout.num_residuals()];
        let mut jac = vec![0.0; *layout.jac_offset.last().unwrap()];
        layout.evaluate(&p, &x, &mut r, Some(&mut jac)).unwrap();
        let mut hess = vec![0.0; layout.hess_len];
        layout.assemble_hessian(&jac, &mut hess);
        let n = layout.num_free();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed + 100);
        let d: Vec<f64> = (0..n).map(|_| 1e-3 * rng.random::<f64>()).collect();
        let b: Vec<f64> = (0..n).map(|_| rng.random::<f64>() - 0.5).collect();
        let dense = solve_with(NormalSolver::dense(), &layout, &hess, &d, &b);
        let sparse = solve_with(
            NormalSolver::with(SparseState::for_layout(&layout).unwrap()),
            &layout,
            &hess,
            &d,
            &b,
        );
        let group: Vec<usize> = params
            .iter()
            .map(|&q| layout.var_of_param[q])
            .filter(|&v| v != usize::MAX)
            .collect();
        let auto = automatic_elimination_group(&layout);
        assert_eq!(auto, group, "the automatic group is the points");
        let state = SchurState::new(&layout, &group, reduced_dense_max).unwrap();
        let backend_sparse = matches!(state.backend, ReducedSolver::Sparse(_));
        assert_eq!(backend_sparse, reduced_dense_max == 0, "seed {seed}");
        let schur = solve_with(NormalSolver::with(state), &layout, &hess, &d, &b);
        let scale = dense.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        for (name, x) in [("sparse", &sparse), ("schur", &schur)] {
            let worst = x
                .iter()
                .zip(&dense)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            assert!(
                worst <= 1e-10 * scale,
                "seed {seed}: {name} differs from dense by {worst} (scale {scale})"
            );
        }
        let worst = schur
            .iter()
            .zip(&sparse)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(
            worst <= 1e-10 * scale,
            "seed {seed}: schur vs sparse {worst}"
        );
    }
}

#[test]
fn elimination_group_must_be_independent() {
    let (p, _) = random_ba(4, 5, 20);
    let layout = Layout::new(&p);
    // Blocks 3 and 4 are two cameras sharing the three-block residual.
    let err = SchurState::new(&layout, &[3, 4], 1000)
        .err()
        .expect("rejected");
    assert!(err.to_string().contains("independent"), "{err}");
    // Every block eliminated would leave an empty reduced system only if independent:
    // a single camera is fine.
    assert!(SchurState::new(&layout, &[3], 1000).is_ok());
}
