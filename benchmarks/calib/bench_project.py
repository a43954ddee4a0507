#!/usr/bin/python3
"""Projection of 1e6 points with Jacobians: facesolve-calib (Rust, rayon) beside numpy-vectorised
mrcal.project(..., get_gradients=True), on the same points, in the same run.

    cargo build --release -p facesolve-calib --example bench_project
    /usr/bin/python3 benchmarks/calib/bench_project.py [--runs 5] [--threads 2]

Models: calib/fixtures/opencv8.cameramodel and calib/fixtures/splined3.cameramodel (order 3,
12x9 knots, 220 intrinsics). Both sides work in chunks of 1e5 points (mrcal returns a dense
2 x Nintrinsics gradient per point: 1e6 points of the splined model would be 3.5 GB at once).
Prints a markdown table of medians and ratios.
"""
import argparse
import json
import os
import subprocess
import tempfile
import time

import numpy as np
import mrcal

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
TARGET = os.environ.get("CARGO_TARGET_DIR", os.path.join(ROOT, "target"))
EXE = os.path.join(TARGET, "release", "examples", "bench_project")


def points(n, max_deg, rng):
    th = np.radians(max_deg) * np.sqrt(rng.uniform(0, 1, n))
    ph = rng.uniform(0, 2 * np.pi, n)
    d = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], axis=-1)
    return d * rng.uniform(0.5, 10.0, (n, 1))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--n", type=int, default=1_000_000)
    ap.add_argument("--chunk", type=int, default=100_000)
    a = ap.parse_args()
    rng = np.random.default_rng(7)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for key, max_deg in (("opencv8", 40.0), ("splined3", 65.0)):
            model_path = os.path.join(ROOT, "calib", "fixtures", f"{key}.cameramodel")
            lm, intr = mrcal.cameramodel(model_path).intrinsics()
            p = points(a.n, max_deg, rng)
            pts_path = os.path.join(tmp, "p.f64")
            p.astype("<f8").tofile(pts_path)
            times = []
            for _ in range(a.runs):
                t = time.perf_counter()
                for i in range(0, a.n, a.chunk):
                    q, dq_dp, dq_di = mrcal.project(p[i:i + a.chunk], lm, intr, get_gradients=True)
                times.append(time.perf_counter() - t)
            mrcal_s = float(np.median(times))
            q_ref = mrcal.project(p, lm, intr)
            out = {}
            for threads in sorted({1, a.threads}):
                q_path = os.path.join(tmp, "q.f64")
                res = subprocess.run([EXE, model_path, pts_path, str(threads), str(a.runs),
                                      str(a.chunk), q_path], check=True, capture_output=True, text=True)
                r = json.loads(res.stdout)
                q = np.fromfile(q_path, dtype="<f8").reshape(-1, 2)
                r["max_dq_vs_mrcal_px"] = float(np.abs(q - q_ref).max())
                out[threads] = r
            rows.append((key, lm, intr.size, mrcal_s, out))
    print(f"| model | Nintrinsics | mrcal (1 thread, dense grad) s | Rust threads | Rust sparse grad s | ratio mrcal/Rust | Rust dense grad s | ratio | max abs q diff vs mrcal px |")
    print("|---|---|---|---|---|---|---|---|---|")
    for key, lm, nint, mrcal_s, out in rows:
        for threads, r in out.items():
            print(f"| {key} | {nint} | {mrcal_s:.3f} | {threads} | {r['sparse_median_s']:.3f} | "
                  f"{mrcal_s / r['sparse_median_s']:.1f}x | {r['dense_median_s']:.3f} | "
                  f"{mrcal_s / r['dense_median_s']:.1f}x | {r['max_dq_vs_mrcal_px']:.1e} |")
    print(f"\n{a.n} points, chunks of {a.chunk}, medians of {a.runs} runs.")


if __name__ == "__main__":
    main()
