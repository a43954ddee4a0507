#!/usr/bin/python3
"""Plots rss.sh's sampler logs (RSS_LOG): RSS against frames finished, one line per log.

Usage: benchmarks/memory/plot.py OUT.png LABEL=LOG [LABEL=LOG ...]
Each LOG line is `unix_time rss_kb frames_finished` (written every 2 s by rss.sh).
"""

import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def read(path):
    rows = []
    with open(path) as f:
        for line in f:
            parts = line.split()
            # Anything else in the file (a program's own log lines) is skipped.
            if len(parts) == 3 and all(p.isdigit() for p in parts) and int(parts[1]) > 0:
                rows.append((int(parts[0]), int(parts[1]), int(parts[2])))
    return rows


def main():
    out, specs = sys.argv[1], sys.argv[2:]
    fig, ax = plt.subplots(figsize=(7, 4), dpi=100)
    for spec in specs:
        label, path = spec.split("=", 1)
        rows = read(path)
        if not rows:
            continue
        ax.plot(
            [r[2] for r in rows],
            [r[1] / 1024 for r in rows],
            marker=".",
            markersize=3,
            linewidth=1,
            label=label,
        )
    ax.set_xscale("symlog", linthresh=10)
    ax.set_xlabel("frames finished")
    ax.set_ylabel("RSS (MB), sampled every 2 s")
    ax.set_ylim(bottom=0)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out)


if __name__ == "__main__":
    main()
