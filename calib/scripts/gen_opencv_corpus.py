#!/usr/bin/env python3
"""Writes calib/fixtures/opencv_files/: camera files written by OpenCV's own cv2.FileStorage as
YAML, JSON and XML, with 1-D, 1xN and Nx1 distortion arrays, and next to each one
`<file>.projected.json`: points and what cv2.projectPoints makes of them with the camera
*re-read from that file* by cv2.FileStorage (so a float32 `dt: f` file is checked against what
OpenCV itself reads back). calib/tests/opencv_files.rs reads them; OpenCV is not needed at test
time.

Run it once per OpenCV you want in the corpus; each run writes only its own version's files:
    /usr/bin/python3 calib/scripts/gen_opencv_corpus.py        # Debian 12's python3-opencv (4.6.0)
    python -m venv /tmp/cv4 && /tmp/cv4/bin/pip install "opencv-python-headless<5" "numpy<2.3"
    /tmp/cv4/bin/python calib/scripts/gen_opencv_corpus.py       # OpenCV 4.x (4.14.0 was used)
    python -m venv /tmp/cv5 && /tmp/cv5/bin/pip install opencv-python-headless
    /tmp/cv5/bin/python calib/scripts/gen_opencv_corpus.py       # OpenCV 5.x (5.1.0 was used)
OpenCV 5 writes a 1-D numpy array as `!!opencv-nd-matrix` with `sizes: [ n ]` (and YAML as
`%YAML 1.2`); OpenCV 4 writes the same array as an n x 1 `!!opencv-matrix`.
Deterministic (seeded by the case name).
"""
import json
import os
import zlib

import cv2
import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
OUT = os.path.join(HERE, "..", "fixtures", "opencv_files")
W, H = 1280, 960
K = np.array([[712.25, 0.0, 641.5], [0.0, 714.75, 478.125], [0.0, 0.0, 1.0]])

DIST = {
    "opencv4": [-0.21, 0.08, 0.0012, -0.0007],
    "opencv5": [-0.23, 0.11, 0.0011, -0.0008, -0.03],
    "opencv8": [0.41, -0.12, 0.0013, -0.0009, 0.02, 0.71, -0.05, 0.07],
    "opencv12": [0.41, -0.12, 0.0013, -0.0009, 0.02, 0.71, -0.05, 0.07,
                 0.0021, -0.0011, -0.0017, 0.0009],
    # 14 with zero tilt: exactly the 12-coefficient model.
    "opencv14": [0.38, -0.1, 0.0011, -0.0006, 0.015, 0.68, -0.04, 0.06,
                 0.0018, -0.0009, -0.0014, 0.0007, 0.0, 0.0],
}

# (model, shape of the distortion array, dtype); every case is written in all three formats.
CASES = [
    ("opencv4", "1d", np.float64),
    ("opencv5", "row", np.float64),
    ("opencv8", "col", np.float64),
    ("opencv12", "1d", np.float64),
    ("opencv14", "1d", np.float64),
    ("opencv5", "row", np.float32),
]


def points(rng, n=24):
    """Points in front of the camera whose projections stay in (and a little beyond) the image."""
    u = rng.uniform(-0.1 * W, 1.1 * W, n)
    v = rng.uniform(-0.1 * H, 1.1 * H, n)
    z = rng.uniform(0.3, 20.0, n)
    x = (u - K[0, 2]) / K[0, 0] * z * 0.8
    y = (v - K[1, 2]) / K[1, 1] * z * 0.8
    return np.stack([x, y, z], axis=-1)


def write_case(version, model, shape, dtype, ext):
    name = f"opencv{version}_{model}_{shape}" + ("_f32" if dtype == np.float32 else "")
    path = os.path.join(OUT, f"{name}.{ext}")
    d = np.array(DIST[model], dtype=dtype)
    d = {"1d": d, "row": d.reshape(1, -1), "col": d.reshape(-1, 1)}[shape]
    fs = cv2.FileStorage(path, cv2.FILE_STORAGE_WRITE)
    # What OpenCV's calibration sample writes around the camera (samples/cpp/calibration.cpp).
    fs.write("calibration_time", "Tue Dec 22 04:20:33 2026")
    if ext == "json":
        fs.startWriteStruct("image_size", cv2.FileNode_SEQ)
        fs.write("", W)
        fs.write("", H)
        fs.endWriteStruct()
    else:
        fs.write("image_width", W)
        fs.write("image_height", H)
    fs.write("nr_of_frames", 3)
    fs.write("flags", 0)
    fs.write("camera_matrix", K.astype(dtype))
    fs.write("distortion_coefficients", d)
    fs.write("avg_reprojection_error", 0.25)
    fs.write("per_view_reprojection_errors", np.array([[0.2], [0.3], [0.25]], np.float32))
    fs.write("extrinsic_parameters", np.arange(18, dtype=np.float64).reshape(3, 6) * 0.01)
    fs.release()

    # The reference: what OpenCV reads back from this very file.
    fs = cv2.FileStorage(path, cv2.FILE_STORAGE_READ)
    k_back = fs.getNode("camera_matrix").mat().astype(np.float64)
    d_back = fs.getNode("distortion_coefficients").mat().astype(np.float64).reshape(1, -1)
    fs.release()
    assert d_back.size == len(DIST[model]), (path, d_back.shape)
    rng = np.random.default_rng(zlib.crc32(name.encode()))
    p = points(rng)
    q, _ = cv2.projectPoints(p.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), k_back, d_back)
    rows = lambda a: ",\n  ".join(json.dumps(r) for r in a.tolist())
    with open(path + ".projected.json", "w") as f:
        f.write(f'{{"writer": "cv2.FileStorage (OpenCV {cv2.__version__})",\n'
                f'"reference": "cv2.projectPoints with the camera re-read from the file",\n'
                f'"points": [\n  {rows(p)}],\n'
                f'"projected": [\n  {rows(q.reshape(-1, 2))}]}}\n')
    return path


def main():
    os.makedirs(OUT, exist_ok=True)
    version = cv2.__version__
    for model, shape, dtype in CASES:
        for ext in ("yml", "json", "xml"):
            print(write_case(version, model, shape, dtype, ext))


if __name__ == "__main__":
    main()
