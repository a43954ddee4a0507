//! Projection throughput with Jacobians, for benchmarks/calib/bench_project.py, which runs it
//! beside numpy-vectorised `mrcal.project(..., get_gradients=True)` on the same points.
//!
//! `bench_project MODEL POINTS_F64LE THREADS RUNS CHUNK OUT_Q_F64LE`
//! POINTS is raw little-endian f64 (x y z per point). Points are processed in chunks of CHUNK
//! (as the Python side does, so the dense gradient buffers stay in memory). Prints one JSON line:
//! medians in seconds for the sparse gradient (what a solver consumes) and for the dense
//! `2 x num_intrinsics` gradient mrcal returns. Writes the projected pixels to OUT for checking.

use std::path::Path;
use std::time::Instant;

use facesolve_calib::{SparseProjection, read_camera_file};
use nalgebra::Vector3;
use rayon::prelude::*;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    if args.len() != 7 {
        return Err("usage: bench_project MODEL POINTS THREADS RUNS CHUNK OUT_Q".into());
    }
    let cam = read_camera_file(Path::new(&args[1]))?;
    let raw = std::fs::read(&args[2])?;
    let threads: usize = args[3].parse()?;
    let runs: usize = args[4].parse()?;
    let chunk: usize = args[5].parse()?;
    let pts: Vec<Vector3<f64>> = raw
        .chunks_exact(24)
        .map(|c| {
            let f = |i: usize| f64::from_le_bytes(c[8 * i..8 * i + 8].try_into().expect("8 bytes"));
            Vector3::new(f(0), f(1), f(2))
        })
        .collect();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()?;
    let lens = cam.lens;
    let intr = cam.intrinsics.as_slice();
    let nint = lens.num_intrinsics();
    const TASK: usize = 2048;

    let mut sparse_out: Vec<SparseProjection> = Vec::with_capacity(chunk);
    let mut sparse_times = Vec::new();
    let mut q_all = vec![0.0f64; 2 * pts.len()];
    for _ in 0..runs {
        let t = Instant::now();
        for (c, qc) in pts.chunks(chunk).zip(q_all.chunks_mut(2 * chunk)) {
            sparse_out.resize(c.len(), lens.project_sparse(intr, &c[0]));
            pool.install(|| {
                c.par_chunks(TASK)
                    .zip(sparse_out.par_chunks_mut(TASK))
                    .for_each_init(Vec::new, |buf, (pc, oc)| {
                        lens.project_sparse_batch(intr, pc, buf);
                        oc.copy_from_slice(buf);
                    })
            });
            for (o, s) in qc.chunks_exact_mut(2).zip(&sparse_out) {
                o[0] = s.q.x;
                o[1] = s.q.y;
            }
        }
        sparse_times.push(t.elapsed().as_secs_f64());
    }

    // Dense: q (2), dq_dp (2x3) and dq_dintrinsics (2 x nint) per point, as mrcal returns them.
    let mut q = vec![0.0f64; 2 * chunk];
    let mut dq_dp = vec![0.0f64; 6 * chunk];
    let mut dq_di = vec![0.0f64; 2 * nint * chunk];
    let mut dense_times = Vec::new();
    let mut checksum = 0.0;
    for _ in 0..runs {
        let t = Instant::now();
        for c in pts.chunks(chunk) {
            let n = c.len();
            pool.install(|| {
                c.par_chunks(TASK)
                    .zip(q[..2 * n].par_chunks_mut(2 * TASK))
                    .zip(dq_dp[..6 * n].par_chunks_mut(6 * TASK))
                    .zip(dq_di[..2 * nint * n].par_chunks_mut(2 * nint * TASK))
                    .for_each_init(Vec::new, |buf, (((pc, qc), jc), ic)| {
                        lens.project_sparse_batch(intr, pc, buf);
                        for (i, s) in buf.iter().enumerate() {
                            qc[2 * i] = s.q.x;
                            qc[2 * i + 1] = s.q.y;
                            for k in 0..2 {
                                for j in 0..3 {
                                    jc[6 * i + 3 * k + j] = s.dq_dp[(k, j)];
                                }
                            }
                            let row = &mut ic[2 * nint * i..2 * nint * (i + 1)];
                            row.fill(0.0);
                            for k in 0..2 {
                                row[k * nint..k * nint + s.n_head]
                                    .copy_from_slice(&s.dq_dhead[k][..s.n_head]);
                            }
                            if let Some(sp) = &s.spline {
                                sp.for_each(|k, col, v| row[k * nint + col] += v);
                            }
                        }
                    })
            });
            checksum += dq_di[..2 * nint * n].iter().sum::<f64>();
        }
        dense_times.push(t.elapsed().as_secs_f64());
    }
    let bytes: Vec<u8> = q_all.iter().flat_map(|v| v.to_le_bytes()).collect();
    std::fs::write(&args[6], bytes)?;
    println!(
        "{{\"points\": {}, \"threads\": {threads}, \"runs\": {runs}, \"sparse_median_s\": {}, \"dense_median_s\": {}, \"dense_checksum\": {checksum}}}",
        pts.len(),
        median(sparse_times),
        median(dense_times)
    );
    Ok(())
}
