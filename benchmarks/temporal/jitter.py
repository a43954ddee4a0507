#!/usr/bin/env python3
"""Issue 17's bars from a `facesolve report` run over one RUN's tracks.

Usage: benchmarks/temporal/jitter.py REPORT_DIR
where REPORT_DIR came from
  facesolve report --shoot SHOOT.toml --solved RUN/solved.json --solved RUN/unrefined.json \
      --baseline RUN/interpolated.json --out REPORT_DIR

Per track: median rotation and translation error over the visible (not occluded) frames, median
rotation error over the occluded frames, and the RMS second difference of the error over every
three consecutive visible frames, |e(f-1) - 2 e(f) + e(f+1)| with e the report's error vectors
(`rotation_axis_deg`, the axis-angle of the rotation error in degrees; `translation_axis_mm`).
"""
import json
import statistics
import sys


def second_difference_rms(frames, key):
    frames = sorted(frames, key=lambda f: f["frame"])
    sq = []
    for a, b, c in zip(frames, frames[1:], frames[2:]):
        if a["frame"] + 1 == b["frame"] and b["frame"] + 1 == c["frame"]:
            sq.append(sum((a[key][i] - 2 * b[key][i] + c[key][i]) ** 2 for i in range(3)))
    return (sum(sq) / len(sq)) ** 0.5 if sq else float("nan")


def median(frames, key):
    return statistics.median(f[key] for f in frames) if frames else float("nan")


def main():
    report = json.load(open(sys.argv[1] + "/report.json"))
    print("| track | visible rotation median (deg) | visible translation median (mm) | "
          "occluded rotation median (deg) | RMS 2nd difference, rotation (deg) | "
          "RMS 2nd difference, translation (mm) |")
    print("|---|---|---|---|---|---|")
    for t in report["tracks"]:
        vis = [f for f in t["frames"] if not f["occluded"]]
        occ = [f for f in t["frames"] if f["occluded"]]
        print(f"| {t['label']} ({t['role']}) | {median(vis, 'rotation_deg'):.3f} | "
              f"{median(vis, 'translation_mm'):.3f} | {median(occ, 'rotation_deg'):.3f} | "
              f"{second_difference_rms(vis, 'rotation_axis_deg'):.4f} | "
              f"{second_difference_rms(vis, 'translation_axis_mm'):.4f} |")


if __name__ == "__main__":
    main()
