"""Flow advection speed and accuracy: ours against scipy's RBFInterpolator, same run.

A 180-step path of the shipped chair generator (straight latent line between the encoder
latents of two procedural chairs, N = 2048 points) deforms a mesh of 20 960 vertices (the
first chair, subdivided twice; or --mesh FILE). Prints steps per second for scipy (timed on
--scipy-steps steps, with its agreement to our exact solve on those steps), our exact flow,
and the fast settings, with each one's final-vertex error against the exact 180-step flow
as a fraction of the bounding-box diagonal (target: 100 steps/s within 0.5%).

    python benchmarks/bench_deform.py [--threads 2] [--mesh chair.obj]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
import trimesh

from shapespace.deform import FlowConfig, advect, path_clouds, scipy_flow
from shapespace.generators import load_generator
from shapespace.geometry import sample_surface
from shapespace.shapes import generate


def test_mesh():
    """A held-out procedural chair (1340 vertices) subdivided twice: 20 960 vertices."""
    s = generate("chair", 1_000_003)
    v, f = s.vertices, s.faces
    for _ in range(2):
        v, f = trimesh.remesh.subdivide(v, f)
    return v, f


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--steps", type=int, default=180)
    ap.add_argument("--scipy-steps", type=int, default=6)
    ap.add_argument("--mesh", help="a mesh file instead of the subdivided procedural chair")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    if a.mesh:
        from shapespace.meshes import load_mesh

        m = load_mesh(a.mesh)
        v, f = m.vertices, m.faces
    else:
        v, f = test_mesh()
    G = load_generator("chair")
    shapes = [generate("chair", 1_000_003), generate("chair", 1_000_011)]
    pts = torch.stack([torch.from_numpy(sample_surface(s.vertices, s.faces, 2048, seed=0)).float() for s in shapes])
    with torch.no_grad():
        z = G.encoder(pts)[0]
    clouds = path_clouds(G, z, a.steps).double().numpy()  # the straight line z_0 -> z_1
    print(f"# flow advection: {len(v)} vertices, {clouds.shape[1]} cloud points, {a.steps} steps, "
          f"smoothing 15, torch {torch.__version__}, {a.threads} threads")
    k = a.scipy_steps
    t0 = time.perf_counter()
    ref_k = scipy_flow(v, clouds[:k + 1], smoothing=15.0)
    scipy_rate = k / (time.perf_counter() - t0)
    ours_k = advect(v, clouds[:k + 1], FlowConfig.exact(), return_frames=False).numpy()
    diag0 = np.linalg.norm(np.ptp(v, axis=0))
    print(f"scipy RBFInterpolator: {scipy_rate:.2f} steps/s (timed on {k} steps); our exact solve differs "
          f"from it by {np.abs(ours_k - ref_k).max() / diag0:.1e} of the diagonal on those steps")
    t0 = time.perf_counter()
    exact = advect(v, clouds, FlowConfig.exact(), return_frames=False).numpy()
    exact_rate = a.steps / (time.perf_counter() - t0)
    diag = np.linalg.norm(np.ptp(exact, axis=0))
    print(f"{'setting':44s} {'steps/s':>8s} {'x scipy':>8s} {'max error':>10s} {'mean error':>10s}")
    print(f"{'exact (float64, 2048 centers)':44s} {exact_rate:8.1f} {exact_rate / scipy_rate:8.1f} "
          f"{0.0:10.2e} {0.0:10.2e}")
    for centers, group, dtype in [(2048, 1, "float32"), (2048, 6, "float32"), (512, 1, "float32"),
                                  (256, 1, "float32"), (256, 6, "float32"), (128, 6, "float32"),
                                  (256, 12, "float32")]:
        cfg = FlowConfig(smoothing=15.0, centers=0 if centers >= clouds.shape[1] else centers, group=group, dtype=dtype)
        advect(v, clouds[:3], cfg, return_frames=False)  # warm-up
        t0 = time.perf_counter()
        out = advect(v, clouds, cfg, return_frames=False).numpy()
        rate = a.steps / (time.perf_counter() - t0)
        err = np.linalg.norm(out - exact, axis=1) / diag
        name = f"{centers} centers, group {group}, {dtype}"
        print(f"{name:44s} {rate:8.1f} {rate / scipy_rate:8.1f} {err.max():10.2e} {err.mean():10.2e}")
    # a large mesh: the same chair subdivided once more (speed only; the flow is per vertex)
    vb, fb = trimesh.remesh.subdivide(v, f)
    t0 = time.perf_counter()
    advect(vb, clouds, FlowConfig(), return_frames=False)
    print(f"default flow on {len(vb)} vertices / {len(fb)} faces: {a.steps / (time.perf_counter() - t0):.1f} steps/s")


if __name__ == "__main__":
    main()
