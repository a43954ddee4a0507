#!/usr/bin/env python3
"""Compares two solved.json tracks frame by frame (docs/farm.md, "Chunk invariance").

    compare.py A/solved.json B/solved.json [--deg 0.01] [--mm 0.01]

Per frame: the largest difference of the head's and the jaw's Euler angles (degrees, wrapped),
of the head's and jaw's translation (millimetres) and of any blendshape weight. Exits 1 when a
frame differs by more than the tolerances or the two tracks hold different frames.
"""
import argparse
import json
import math
import sys


def frames(path):
    with open(path) as f:
        doc = json.load(f)
    return {fr["frame"]: fr for fr in doc["frames"]}


def angle_deg(a, b):
    d = (a - b + math.pi) % (2 * math.pi) - math.pi
    return abs(math.degrees(d))


def main():
    p = argparse.ArgumentParser()
    p.add_argument("a")
    p.add_argument("b")
    p.add_argument("--deg", type=float, default=0.01)
    p.add_argument("--mm", type=float, default=0.01)
    args = p.parse_args()
    a, b = frames(args.a), frames(args.b)
    if sorted(a) != sorted(b):
        print("frames differ: %s vs %s" % (sorted(a), sorted(b)))
        return 1
    worst = {"deg": 0.0, "mm": 0.0, "weight": 0.0}
    bad = []
    for f in sorted(a):
        x, y = a[f], b[f]
        deg = max(angle_deg(u, v) for u, v in zip(x["rotation_xyz_rad"], y["rotation_xyz_rad"]))
        mm = max(abs(u - v) * 1e3 for u, v in zip(x["translation_m"], y["translation_m"]))
        if x.get("jaw") and y.get("jaw"):
            deg = max(deg, max(angle_deg(u, v) for u, v in
                               zip(x["jaw"]["rotation_xyz_rad"], y["jaw"]["rotation_xyz_rad"])))
            mm = max(mm, max(abs(u - v) * 1e3 for u, v in
                             zip(x["jaw"]["translation_m"], y["jaw"]["translation_m"])))
        w = max([abs(u[1] - v[1]) for u, v in zip(x.get("weights") or [], y.get("weights") or [])]
                or [0.0])
        worst = {"deg": max(worst["deg"], deg), "mm": max(worst["mm"], mm),
                 "weight": max(worst["weight"], w)}
        if deg > args.deg or mm > args.mm:
            bad.append("frame %d: %.4g deg, %.4g mm" % (f, deg, mm))
    print("%d frames; largest difference %.3g deg, %.3g mm, weight %.3g (tolerance %g deg, %g mm)"
          % (len(a), worst["deg"], worst["mm"], worst["weight"], args.deg, args.mm))
    for line in bad:
        print(line)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
