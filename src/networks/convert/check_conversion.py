#!/usr/bin/env python3
"""Checks a converted ONNX graph against the TFLite reference runtime (PyPI ai-edge-litert).

Runs both on seeded random inputs drawn from the network's input range, prints per output the
relative error max|onnx - litert| / max|litert|, fails above the tolerance, and saves the inputs
and LiteRT outputs (raw little-endian f32 plus reference.json) so the Rust tests can compare the
tract engine against LiteRT without Python (src/networks/engine.rs tests).

Usage: check_conversion.py IN.tflite IN.onnx OUT_DIR --low L --high H [--cases N] [--tol T]
"""
import argparse
import json
import os
import sys

import numpy as np
import onnx
from ai_edge_litert.interpreter import Interpreter
from onnx.reference import ReferenceEvaluator


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("tflite")
    ap.add_argument("onnx")
    ap.add_argument("out_dir")
    ap.add_argument("--low", type=float, required=True)
    ap.add_argument("--high", type=float, required=True)
    ap.add_argument("--cases", type=int, default=3)
    ap.add_argument("--tol", type=float, default=1e-5)
    ap.add_argument("--seed", type=int, default=20261212)
    a = ap.parse_args()

    interp = Interpreter(model_path=a.tflite, num_threads=2)
    interp.allocate_tensors()
    inp = interp.get_input_details()[0]
    outs = interp.get_output_details()
    ref = ReferenceEvaluator(onnx.load(a.onnx))
    rng = np.random.default_rng(a.seed)
    os.makedirs(a.out_dir, exist_ok=True)
    manifest = {"tflite": os.path.basename(a.tflite), "seed": a.seed, "low": a.low, "high": a.high,
                "input_shape": [int(d) for d in inp["shape"]], "cases": []}
    worst = 0.0
    for k in range(a.cases):
        x = rng.uniform(a.low, a.high, size=inp["shape"]).astype(np.float32)
        interp.set_tensor(inp["index"], x)
        interp.invoke()
        case = {"input": f"case{k}_input.f32", "outputs": {}}
        x.tofile(os.path.join(a.out_dir, case["input"]))
        got = dict(zip([o.name for o in ref.proto_.graph.output], ref.run(None, {"image": x})))
        for o in outs:
            want = interp.get_tensor(o["index"]).astype(np.float32)
            name = o["name"]
            if name not in got:
                sys.exit(f"{a.onnx}: no output named {name!r} (has {sorted(got)})")
            have = got[name].reshape(want.shape)
            rel = float(np.max(np.abs(have - want)) / max(np.max(np.abs(want)), 1e-30))
            worst = max(worst, rel)
            print(f"case {k} output {name} {list(want.shape)}: relative error {rel:.3g}")
            fname = f"case{k}_{name}.f32"
            want.tofile(os.path.join(a.out_dir, fname))
            case["outputs"][name] = {"file": fname, "shape": [int(d) for d in want.shape]}
        manifest["cases"].append(case)
    with open(os.path.join(a.out_dir, "reference.json"), "w") as f:
        json.dump(manifest, f, indent=1)
    print(f"max relative error: {worst:.3g}")
    if not worst <= a.tol:
        sys.exit(f"{a.onnx}: converted graph differs from LiteRT by {worst:.3g} > {a.tol:g}")


if __name__ == "__main__":
    main()
