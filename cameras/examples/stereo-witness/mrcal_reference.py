#!/usr/bin/python3
"""Writes mrcal-reference.json: what mrcal 2.2 itself says about the example rig, for the tests.

- projection_diff of cam0 against a drifted recalibration (the same drift `facesolve demo` applies:
  fx, fy * 1.001, cx + 0.6 px, k1 + 0.004), at infinity and at 1 m, with mrcal's defaults
  without uncertainties (60-column grid, focus radius min(W,H)/6 about the centre);
- the stereo baseline and relative rotation of cam0 and cam1.
Run with Debian's /usr/bin/python3 (python3-mrcal).
"""
import json
import os

import mrcal
import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
cam0 = mrcal.cameramodel(os.path.join(HERE, "cam0.cameramodel"))
cam1 = mrcal.cameramodel(os.path.join(HERE, "cam1.cameramodel"))

lens, intr = cam0.intrinsics()
drift = intr.copy()
drift[0] *= 1.001
drift[1] *= 1.001
drift[2] += 0.6
drift[4] += 0.004
recal = mrcal.cameramodel(cam0)
recal.intrinsics((lens, drift))

out = {"diff": {}}
for name, distance in (("infinity", None), ("1m", 1.0)):
    difflen, _, _, Rt10 = mrcal.projection_diff(
        (cam0, recal), gridn_width=60, distance=distance, use_uncertainties=False
    )
    d = np.asarray(difflen).ravel()
    out["diff"][name] = {
        "rms_px": float(np.sqrt(np.mean(d * d))),
        "max_px": float(np.max(d)),
        "rotation_deg": float(np.degrees(np.linalg.norm(mrcal.r_from_R(Rt10[:3, :])))),
    }

Rt10 = mrcal.compose_Rt(cam1.extrinsics_Rt_fromref(), cam0.extrinsics_Rt_toref())
out["stereo"] = {
    "baseline_m": float(np.linalg.norm(Rt10[3, :])),
    "rotation_deg": float(np.degrees(np.linalg.norm(mrcal.r_from_R(Rt10[:3, :])))),
}
out["drift"] = {"focal_scale": 1.001, "cx_px": 0.6, "k1": 0.004}
path = os.path.join(HERE, "mrcal-reference.json")
with open(path, "w") as f:
    json.dump(out, f, indent=2)
    f.write("\n")
print("wrote", path)
