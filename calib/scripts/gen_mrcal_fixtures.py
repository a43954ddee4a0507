#!/usr/bin/python3
"""Writes calib/fixtures/: one .cameramodel per lens model (written by mrcal) and a JSON of
reference projections/unprojections computed by mrcal 2.2 on the *re-read* model (mrcal's
writer keeps 10 significant digits, so references must come from what the file holds).

Run with Debian's interpreter: /usr/bin/python3 calib/scripts/gen_mrcal_fixtures.py
Deterministic (seeded). Tests in calib/tests/ read the output; mrcal is not needed at test time.
"""
import json
import os
import sys

import numpy as np
import mrcal

HERE = os.path.dirname(os.path.abspath(__file__))
OUT = os.path.join(HERE, "..", "fixtures")
rng = np.random.default_rng(20261212)

W, H = 1280, 960
F = 700.0
C = [639.3, 481.7]


def splined_name(order, nx, ny, fov):
    return f"LENSMODEL_SPLINED_STEREOGRAPHIC_order={order}_Nx={nx}_Ny={ny}_fov_x_deg={fov}"


MODELS = {
    "pinhole": ("LENSMODEL_PINHOLE", [F, F * 1.01] + C, 40.0),
    "opencv4": ("LENSMODEL_OPENCV4", [F, F * 1.01] + C + [-0.21, 0.08, 0.0012, -0.0007], 40.0),
    "opencv5": ("LENSMODEL_OPENCV5", [F, F * 1.01] + C + [-0.23, 0.11, 0.0011, -0.0008, -0.03], 40.0),
    "opencv8": ("LENSMODEL_OPENCV8",
                [F, F * 1.01] + C + [0.41, -0.12, 0.0013, -0.0009, 0.02, 0.71, -0.05, 0.07], 42.0),
    "opencv12": ("LENSMODEL_OPENCV12",
                 [F, F * 1.01] + C + [0.41, -0.12, 0.0013, -0.0009, 0.02, 0.71, -0.05, 0.07,
                                      0.0021, -0.0011, -0.0017, 0.0009], 42.0),
    "stereographic": ("LENSMODEL_STEREOGRAPHIC", [450.0, 452.0] + C, 65.0),
}
# Splined: non-trivial random control points (in units of u; ~0.01 is ~5 px at f = 450).
for order, nx, ny, fov in ((3, 12, 9, 130), (2, 11, 8, 120)):
    name = splined_name(order, nx, ny, fov)
    cp = rng.normal(scale=0.01, size=(ny, nx, 2))
    # A smooth component too, so the surface bends like a real lens residual.
    gx, gy = np.meshgrid(np.linspace(-1, 1, nx), np.linspace(-1, 1, ny))
    cp[..., 0] += 0.02 * gx * (gx * gx + gy * gy)
    cp[..., 1] += 0.02 * gy * (gx * gx + gy * gy)
    MODELS[f"splined{order}"] = (name, [450.0, 452.0] + C + list(cp.ravel()), fov / 2.0 + 5.0)


def random_points(n, max_angle_deg):
    """Directions up to (and near) max_angle off axis, random ranges."""
    th = np.radians(max_angle_deg) * np.sqrt(rng.uniform(0, 1, n))
    # A third of them in the outer 10% of the angle: near the edge of the field of view.
    k = n // 3
    th[:k] = np.radians(max_angle_deg) * rng.uniform(0.9, 1.0, k)
    ph = rng.uniform(0, 2 * np.pi, n)
    d = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], axis=-1)
    return d * rng.uniform(0.3, 20.0, (n, 1))


def write_opencv(key, intr, p):
    """The same camera as cv::FileStorage YAML and JSON files (written by OpenCV itself), and
    cv::projectPoints of the same points: mrcal's OPENCVn models are defined to match OpenCV."""
    import cv2
    K = np.array([[intr[0], 0, intr[2]], [0, intr[1], intr[3]], [0, 0, 1]], float)
    dist = np.array(intr[4:], float).reshape(1, -1)
    for ext, size_as in (("yml", "width_height"), ("json", "image_size")):
        fs = cv2.FileStorage(os.path.join(OUT, f"{key}_opencv.{ext}"), cv2.FILE_STORAGE_WRITE)
        if size_as == "width_height":
            fs.write("image_width", W)
            fs.write("image_height", H)
        else:
            fs.startWriteStruct("image_size", cv2.FileNode_SEQ)
            fs.write("", W)
            fs.write("", H)
            fs.endWriteStruct()
        fs.write("camera_matrix", K)
        fs.write("distortion_coefficients", dist)
        fs.write("avg_reprojection_error", 0.25)
        fs.release()
    # cv::projectPoints wants points in front of the camera.
    front = p[p[:, 2] > 0]
    q, _ = cv2.projectPoints(front.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, dist)
    return {"opencv_points": front.tolist(), "opencv_q": q.reshape(-1, 2).tolist()}


def write_opencv_tilted():
    """14 coefficients with a tilted sensor: no mrcal model; the reader must say so."""
    import cv2
    K = np.array([[700.0, 0, 640], [0, 700, 480], [0, 0, 1]])
    dist = np.array([[0.1, -0.05, 0.001, 0.001, 0.01, 0, 0, 0, 0, 0, 0, 0, 0.02, -0.01]])
    fs = cv2.FileStorage(os.path.join(OUT, "tilted14_opencv.yml"), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", W)
    fs.write("image_height", H)
    fs.write("camera_matrix", K)
    fs.write("distortion_coefficients", dist)
    fs.release()


def write_with_optional_keys():
    """A model with every optional key as mrcal writes them: valid_intrinsics_region,
    icam_intrinsics and optimization_inputs. A real optimization_inputs needs a whole
    calibration solve; to keep the fixture small this serialises a small inputs dict with mrcal's
    own serialiser (base-85 npz in a bytes literal, exactly the writer's format) and sets it on the
    model before mrcal writes it. The Rust side keeps the bytes opaque, so their content only
    has to be what mrcal writes and reads."""
    from mrcal.cameramodel import _serialize_optimization_inputs, _deserialize_optimization_inputs
    intr = np.array([700.0, 707.0, 639.3, 481.7, -0.21, 0.08, 0.0012, -0.0007])
    region = np.array([[0, 0], [1279, 0], [1279, 959], [640.5, 980.25], [0, 959], [0, 0]], float)
    m = mrcal.cameramodel(intrinsics=("LENSMODEL_OPENCV4", intr), imagersize=np.array([W, H]),
                          extrinsics_rt_fromref=np.array([0.2, 0.1, -0.3, 1.0, 2.0, 3.0]),
                          valid_intrinsics_region=region)
    inputs = dict(intrinsics=intr.reshape(1, -1), lensmodel="LENSMODEL_OPENCV4",
                  imagersizes=np.array([[W, H]], dtype=np.int32), do_optimize_intrinsics_core=True)
    m._optimization_inputs_string = _serialize_optimization_inputs(inputs)
    m._icam_intrinsics = 1
    path = os.path.join(OUT, "optional_keys.cameramodel")
    m.write(path)
    back = mrcal.cameramodel(path)
    assert back.icam_intrinsics() == 1
    assert np.array_equal(_deserialize_optimization_inputs(back._optimization_inputs_string)["intrinsics"],
                          intr.reshape(1, -1))


def main():
    write_opencv_tilted()
    write_with_optional_keys()
    os.makedirs(OUT, exist_ok=True)
    summary = {}
    for key, (lensmodel, intrinsics, max_angle) in MODELS.items():
        path = os.path.join(OUT, f"{key}.cameramodel")
        rt = [0.01, -0.02, 0.03, 0.1, -0.2, 0.3]
        m = mrcal.cameramodel(intrinsics=(lensmodel, np.array(intrinsics, dtype=float)),
                              imagersize=np.array([W, H]),
                              extrinsics_rt_fromref=np.array(rt))
        m.write(path)
        m = mrcal.cameramodel(path)  # re-read: references from what the file holds
        lm, intr = m.intrinsics()
        p = random_points(80, max_angle)
        q, dq_dp, dq_di = mrcal.project(p, lm, intr, get_gradients=True)
        # Pixels to unproject: the projections plus random pixels over the imager incl. corners.
        pix = np.concatenate([q, rng.uniform([0, 0], [W - 1, H - 1], (100, 2)),
                              np.array([[0, 0], [W - 1, 0], [0, H - 1], [W - 1, H - 1]], float)])
        v = mrcal.unproject(pix, lm, intr, normalize=True)
        # mrcal returns zeros (or NaN) where its solver fails, e.g. past the fold of a strong
        # OpenCV distortion at the imager's corners; keep only verified unprojections.
        with np.errstate(invalid="ignore"):
            back = mrcal.project(v, lm, intr)
            ok = (np.all(np.isfinite(v), axis=-1) & (np.linalg.norm(v, axis=-1) > 0.5)
                  & (np.linalg.norm(back - pix, axis=-1) < 1e-6))
            # Past the fold a pixel has several pre-images and mrcal's solver may land on a far
            # one (e.g. 81 deg off axis for a 42 deg lens); keep pixels inside the lens's field.
            ok &= np.arccos(np.clip(v[..., 2] / np.linalg.norm(v, axis=-1), -1, 1)) \
                <= np.radians(max_angle) * 1.1
        rec = {
            "lensmodel": lm,
            "intrinsics": intr.tolist(),
            "cameramodel": f"{key}.cameramodel",
            "points": p.tolist(),
            "q": q.tolist(),
            "dq_dp": dq_dp.tolist(),
            "pixels": pix[ok].tolist(),
            "unprojected": v[ok].tolist(),
        }
        if not lm.startswith("LENSMODEL_SPLINED"):
            rec["dq_dintrinsics"] = dq_di.tolist()
        if lm.startswith("LENSMODEL_OPENCV"):
            rec.update(write_opencv(key, intr, p))
        with open(os.path.join(OUT, f"{key}.json"), "w") as f:
            json.dump(rec, f, indent=None)
            f.write("\n")
        summary[key] = int(ok.sum())
    print("fixtures written (unprojection pixels kept per model):", summary, file=sys.stderr)


if __name__ == "__main__":
    main()
