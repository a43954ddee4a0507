#!/usr/bin/env python3
"""Chumpy's dogleg (the paper's solver) on the NIST StRD nonlinear regression problems.

Prints one JSON object: per problem and start, accepted steps, function evaluations, the
correct significant digits (LRE) of the parameters and the residual sum of squares.
Run through benchmarks/chumpy/run.sh, which prepares the pinned virtual environment.
"""
import json
import math
import os
import re
import signal
import sys
import time

import chumpy as ch
import numpy as np

PI = math.pi


def models():
    e = ch.exp
    return {
        "Misra1a": lambda b, x: b[0] * (1 - e(-b[1] * x)),
        "BoxBOD": lambda b, x: b[0] * (1 - e(-b[1] * x)),
        "Chwirut1": lambda b, x: e(-b[0] * x) / (b[1] + b[2] * x),
        "Chwirut2": lambda b, x: e(-b[0] * x) / (b[1] + b[2] * x),
        "DanWood": lambda b, x: b[0] * x ** b[1],
        "Bennett5": lambda b, x: b[0] * (b[1] + x) ** (-1.0 * b[2] ** -1),
        "ENSO": lambda b, x: b[0] + b[1] * np.cos(2 * PI * x / 12) + b[2] * np.sin(2 * PI * x / 12)
        + b[4] * ch.cos(2 * PI * x * b[3] ** -1) + b[5] * ch.sin(2 * PI * x * b[3] ** -1)
        + b[7] * ch.cos(2 * PI * x * b[6] ** -1) + b[8] * ch.sin(2 * PI * x * b[6] ** -1),
        "Eckerle4": lambda b, x: (b[0] / b[1]) * e(-0.5 * ((x - b[2]) / b[1]) ** 2),
        "Gauss1": lambda b, x: b[0] * e(-b[1] * x) + b[2] * e(-((x - b[3]) ** 2) / b[4] ** 2)
        + b[5] * e(-((x - b[6]) ** 2) / b[7] ** 2),
        "Hahn1": lambda b, x: (b[0] + b[1] * x + b[2] * x**2 + b[3] * x**3) / (1 + b[4] * x + b[5] * x**2 + b[6] * x**3),
        "Kirby2": lambda b, x: (b[0] + b[1] * x + b[2] * x**2) / (1 + b[3] * x + b[4] * x**2),
        "Lanczos1": lambda b, x: b[0] * e(-b[1] * x) + b[2] * e(-b[3] * x) + b[4] * e(-b[5] * x),
        "MGH09": lambda b, x: b[0] * (x**2 + x * b[1]) / (x**2 + x * b[2] + b[3]),
        "MGH10": lambda b, x: b[0] * e(b[1] / (x + b[2])),
        "MGH17": lambda b, x: b[0] + b[1] * e(-x * b[3]) + b[2] * e(-x * b[4]),
        "Misra1b": lambda b, x: b[0] * (1 - (1 + b[1] * x / 2) ** (-2)),
        "Misra1c": lambda b, x: b[0] * (1 - (1 + 2 * b[1] * x) ** (-0.5)),
        "Misra1d": lambda b, x: b[0] * b[1] * x * ((1 + b[1] * x) ** (-1)),
        "Rat42": lambda b, x: b[0] / (1 + e(b[1] - b[2] * x)),
        "Rat43": lambda b, x: b[0] / ((1 + e(b[1] - b[2] * x)) ** (b[3] ** -1)),
        "Roszman1": lambda b, x: b[0] - b[1] * x - ch.arctan(b[2] / (x - b[3])) / PI,
    }


def load(path):
    lines = open(path).read().splitlines()
    text = "\n".join(lines)
    name = re.search(r"Dataset Name:\s+(\S+)", text).group(1)

    def rng(what):
        m = re.search(what + r"\s+\(lines\s+(\d+)\s+to\s+(\d+)\)", text, re.I)
        return int(m.group(1)), int(m.group(2))

    s0, _ = rng("Starting Values")
    d0, d1 = rng("Data")
    starts = [[], []]
    cert = []
    digits = []
    for line in lines[s0 - 1:]:
        if "=" not in line or not line.strip().startswith("b"):
            break
        t = line.split("=")[1].split()
        starts[0].append(float(t[0]))
        starts[1].append(float(t[1]))
        cert.append(float(t[2]))
        digits.append(len(re.sub(r"[^0-9]", "", t[2].split("E")[0]).lstrip("0")))
    rss_tok = re.search(r"Residual Sum of Squares:\s+(\S+)", text).group(1)
    data = np.array([[float(v) for v in l.split()] for l in lines[d0 - 1:d1]])
    return name, starts, cert, digits, float(rss_tok), data


def lre(v, c, d):
    if not math.isfinite(v):
        return 0.0
    err = abs(v - c) / abs(c) if c != 0 else abs(v)
    if err == 0:
        return float(d)
    return max(0.0, min(float(d), -math.log10(err)))


class Timeout(Exception):
    pass


def on_alarm(signum, frame):
    raise Timeout()


def main():
    signal.signal(signal.SIGALRM, on_alarm)
    limit = int(os.environ.get("CHUMPY_TIME_LIMIT", "120"))
    nist_dir = sys.argv[1]
    maxiter = int(sys.argv[2]) if len(sys.argv) > 2 else 2000
    ms = models()
    for alias, base in [("Gauss2", "Gauss1"), ("Gauss3", "Gauss1"), ("Lanczos2", "Lanczos1"),
                        ("Lanczos3", "Lanczos1"), ("Thurber", "Hahn1")]:
        ms[alias] = ms[base]
    results = []
    for fn in sorted(os.listdir(nist_dir)):
        if not fn.endswith(".dat"):
            continue
        name, starts, cert, digits, rss_cert, data = load(os.path.join(nist_dir, fn))
        y = data[:, 0]
        if name == "Nelson":
            x1, x2 = data[:, 1], data[:, 2]
            model = lambda b: b[0] - b[1] * x1 * ch.exp(-b[2] * x2)
            target = np.log(y)
        else:
            x = data[:, 1]
            model = (lambda f: (lambda b: f(b, x)))(ms[name])
            target = y
        for si in (0, 1):
            b = ch.array(np.array(starts[si], dtype=float))
            resid = model(b) - target
            steps = [0]
            t = time.time()
            err = None
            signal.alarm(limit)
            try:
                ch.minimize(resid, x0=[b], method="dogleg",
                            callback=lambda _: steps.__setitem__(0, steps[0] + 1),
                            options={"maxiter": maxiter, "disp": False, "e_1": 1e-15, "e_2": 1e-15, "e_3": 0.0})
            except Timeout:
                # chumpy's inner loop never ends once the parameters turn non-finite
                err = f"no result within {limit} s"
            except Exception as e:  # chumpy raises on singular systems
                err = repr(e)
            signal.alarm(0)
            secs = time.time() - t
            bv = np.array(b.r, dtype=float)
            rss = float(np.sum((model(ch.array(bv)).r - target) ** 2))
            results.append({
                "problem": name, "start": si + 1,
                # the callback also fires once before the first step
                "accepted_steps": max(0, steps[0] - 1),
                "lre_parameters": min(lre(v, c, d) for v, c, d in zip(bv, cert, digits)),
                "lre_rss": lre(rss, rss_cert, 11), "rss": rss, "seconds": secs, "error": err,
            })
            print(f"{name:<10} start {si + 1}: {results[-1]['accepted_steps']:5d} steps, "
                  f"{results[-1]['lre_parameters']:.1f} digits", file=sys.stderr)
    print(json.dumps({"solver": "chumpy-fixed 0.71 minimize(method='dogleg')", "maxiter": maxiter,
                      "results": results}, indent=1))


if __name__ == "__main__":
    main()
