"""DEODR 0.2.3 on the scene the Rust renderer benchmark exports (docs/benchmarks.md, "Renderer").

Times DEODR's textured forward render and its full backward pass (vector-Jacobian product down to
vertex positions): Scene3D.render_backward raises KeyError for textured meshes, so the backward
chain is run step by step through scene_2d.shade_b, as its own render_backward does for colours.
"""

import argparse
import json
import time

import numpy as np
import deodr
from deodr.differentiable_renderer import Camera, Scene3D
from deodr.triangulated_mesh import ColoredTriMesh


def median_ms(samples):
    return float(np.median(samples) * 1e3)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("scene", help="JSON written by render_bench --export")
    ap.add_argument("--runs", type=int, default=15)
    ap.add_argument("--json", help="write the figures here")
    args = ap.parse_args()
    s = json.load(open(args.scene))

    vertices = np.array(s["vertices"], dtype=np.float64)
    faces = np.array(s["triangles"], dtype=np.uint32)
    tw, th = s["texture_width"], s["texture_height"]
    texture = np.array(s["texels"], dtype=np.float64).reshape(th, tw, 3)
    uv01 = np.array(s["uvs"], dtype=np.float64)
    # DEODR samples textures in texel units with texel centres at integers; row 0 is v = 1.
    uv = np.column_stack((uv01[:, 0] * tw - 0.5, (1.0 - uv01[:, 1]) * th - 0.5))
    extrinsic = np.column_stack((np.array(s["rotation"]), np.array(s["translation"])))
    intrinsic = np.array([[s["fx"], 0, s["cx"]], [0, s["fy"], s["cy"]], [0, 0, 1]], dtype=np.float64)
    camera = Camera(extrinsic=extrinsic, intrinsic=intrinsic, width=s["width"], height=s["height"])
    background = np.array(s["background"], dtype=np.float64)

    def make_scene(clockwise):
        mesh = ColoredTriMesh(faces, vertices, clockwise=clockwise, faces_uv=faces, uv=uv, texture=texture)
        scene = Scene3D(sigma=1.0)
        scene.set_mesh(mesh)
        scene.set_background_color(background)
        # DEODR's luminosity is max(0, -n . l) + ambient: l points from the light into the scene.
        scene.set_light(-np.array(s["light_direction"]) * s["directional"], s["ambient"])
        return scene, mesh

    # Pick the winding under which DEODR sees the front of the face.
    best = None
    for clockwise in (False, True):
        scene, mesh = make_scene(clockwise)
        image = scene.render(camera)
        covered = int(np.sum(np.any(np.abs(image - background) > 1e-9, axis=2)))
        if best is None or covered > best[0]:
            best = (covered, clockwise)
    covered, clockwise = best
    scene, mesh = make_scene(clockwise)

    rng = np.random.default_rng(0)
    image_b = rng.standard_normal((s["height"], s["width"], 3))

    def backward():
        scene._render_2d_backward(image_b)
        scene.compute_vertices_luminosity_backward(scene.scene_2d.shade_b)
        mesh._vertices_b = camera.project_points_backward(
            scene.scene_2d.ij_b, store_backward=scene.store_backward_current
        )
        mesh.compute_vertex_normals_backward(scene.vertex_normals_b)
        return mesh._vertices_b

    for _ in range(3):
        scene.render(camera)
        backward()
    fwd, bwd = [], []
    cpu_fwd = cpu_bwd = 0.0
    for _ in range(args.runs):
        c0 = time.process_time()
        t0 = time.perf_counter()
        scene.render(camera)
        t1 = time.perf_counter()
        c1 = time.process_time()
        g = backward()
        t2 = time.perf_counter()
        c2 = time.process_time()
        fwd.append(t1 - t0)
        bwd.append(t2 - t1)
        cpu_fwd += c1 - c0
        cpu_bwd += c2 - c1
    assert np.all(np.isfinite(g)) and np.any(g != 0), "DEODR produced no vertex gradient"
    out = {
        "deodr_version": deodr.__version__ if hasattr(deodr, "__version__") else "0.2.3",
        "covered_pixels": covered,
        "clockwise": clockwise,
        "forward_ms": median_ms(fwd),
        "backward_ms": median_ms(bwd),
        "forward_cpu_ms": cpu_fwd / args.runs * 1e3,
        "backward_cpu_ms": cpu_bwd / args.runs * 1e3,
        "runs": args.runs,
    }
    print(json.dumps(out))
    if args.json:
        json.dump(out, open(args.json, "w"), indent=1)


if __name__ == "__main__":
    main()
