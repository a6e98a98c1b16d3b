"""Flow advection speed and accuracy: ours against scipy's RBFInterpolator, same run.

A 180-step path of the shipped chair generator (straight latent line between the encoder
latents of two procedural chairs, N = 2048 points) deforms a mesh of 20 960 vertices (the
first chair, subdivided twice; or --mesh FILE). Prints steps per second for scipy (timed on
--scipy-steps steps, with its agreement to our exact solve on those steps), our exact flow,
and the fast settings, with each one's final-vertex error against the exact 180-step flow
as a fraction of the bounding-box diagonal (target: 100 steps/s within 0.5%).

--device runs our flows (and the generator) there; scipy stays on the CPU. The last line
states the flow's steps/s on that device beside the paper's figure: "a throughput of 72 steps
per second" for its GPU RBF interpolator, "All experiments were conducted on a single NVIDIA
RTX 3090" (paper.tex: appendix A.7 and section 6; it does not say at how many vertices or
points).
--steps, --scipy-steps, --subdivide and --cloud-points shrink the run (the device check's
dry run).

    python benchmarks/bench_deform.py [--threads 2] [--mesh chair.obj] [--device cuda]
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np
import torch
import trimesh

from shapespace.deform import FlowConfig, advect, path_clouds, scipy_flow
from shapespace.generators import load_generator
from shapespace.geometry import sample_surface
from shapespace.shapes import generate

PAPER_STEPS_PER_S = 72  # paper.tex: "a throughput of 72 steps per second"
PAPER_GPU = "NVIDIA RTX 3090"  # paper.tex: "All experiments were conducted on a single NVIDIA RTX 3090"


def test_mesh(subdivide: int = 2):
    """A held-out procedural chair (1340 vertices) subdivided twice: 20 960 vertices."""
    s = generate("chair", 1_000_003)
    v, f = s.vertices, s.faces
    for _ in range(subdivide):
        v, f = trimesh.remesh.subdivide(v, f)
    return v, f


def timed(dev: torch.device, fn):
    """(result, seconds) of fn(), the device synchronised around it."""
    if dev.type == "cuda":
        torch.cuda.synchronize(dev)
    t0 = time.perf_counter()
    out = fn()
    if dev.type == "cuda":
        torch.cuda.synchronize(dev)
    return out, time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--steps", type=int, default=180)
    ap.add_argument("--scipy-steps", type=int, default=6)
    ap.add_argument("--mesh", help="a mesh file instead of the subdivided procedural chair")
    ap.add_argument("--subdivide", type=int, default=2, help="subdivisions of the procedural chair (2: 20 960 vertices)")
    ap.add_argument("--cloud-points", type=int, default=0, help="use only the first N cloud points (0: all 2048)")
    ap.add_argument("--device", default="cpu", help="where our flows run: cpu, cuda or cuda:N (scipy: the CPU)")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    dev = torch.device(a.device)
    if a.mesh:
        from shapespace.meshes import load_mesh

        m = load_mesh(a.mesh)
        v, f = m.vertices, m.faces
    else:
        v, f = test_mesh(a.subdivide)
    G = load_generator("chair", device=dev)
    shapes = [generate("chair", 1_000_003), generate("chair", 1_000_011)]
    pts = torch.stack([torch.from_numpy(sample_surface(s.vertices, s.faces, 2048, seed=0)).float() for s in shapes])
    with torch.no_grad():
        z = G.encoder(pts.to(dev))[0]
    clouds = path_clouds(G, z, a.steps).double().numpy()  # the straight line z_0 -> z_1 (on the CPU)
    if 0 < a.cloud_points < clouds.shape[1]:  # any subset of corresponding points still corresponds
        clouds = np.ascontiguousarray(clouds[:, :a.cloud_points])
    N = clouds.shape[1]
    where = f"{torch.cuda.get_device_name(dev)} ({dev})" if dev.type == "cuda" else "cpu"
    print(f"# flow advection: {len(v)} vertices, {N} cloud points, {a.steps} steps, "
          f"smoothing 15, torch {torch.__version__}, {a.threads} threads, our flows on {where}")
    exact_cfg = replace(FlowConfig.exact(), device=str(dev))
    if dev.type != "cpu":  # first use of the solver and kernels on the device
        advect(v, clouds[:2], exact_cfg, return_frames=False)
    k = min(a.scipy_steps, a.steps)
    t0 = time.perf_counter()
    ref_k = scipy_flow(v, clouds[:k + 1], smoothing=15.0)
    scipy_rate = k / (time.perf_counter() - t0)
    ours_k = advect(v, clouds[:k + 1], exact_cfg, return_frames=False).numpy()
    diag0 = np.linalg.norm(np.ptp(v, axis=0))
    print(f"scipy RBFInterpolator: {scipy_rate:.2f} steps/s (timed on {k} steps); our exact solve differs "
          f"from it by {np.abs(ours_k - ref_k).max() / diag0:.1e} of the diagonal on those steps")
    exact, dt = timed(dev, lambda: advect(v, clouds, exact_cfg, return_frames=False).numpy())
    exact_rate = a.steps / dt
    diag = np.linalg.norm(np.ptp(exact, axis=0))
    print(f"{'setting':44s} {'steps/s':>8s} {'x scipy':>8s} {'max error':>10s} {'mean error':>10s}")
    print(f"{f'exact (float64, {N} centers)':44s} {exact_rate:8.1f} {exact_rate / scipy_rate:8.1f} "
          f"{0.0:10.2e} {0.0:10.2e}")
    rates = {}
    for centers, group, dtype in [(2048, 1, "float32"), (2048, 6, "float32"), (512, 1, "float32"),
                                  (256, 1, "float32"), (256, 6, "float32"), (128, 6, "float32"),
                                  (256, 12, "float32")]:
        centers = min(centers, N)
        cfg = FlowConfig(smoothing=15.0, centers=0 if centers >= N else centers, group=group, dtype=dtype,
                         device=str(dev))
        advect(v, clouds[:3], cfg, return_frames=False)  # warm-up
        out, dt = timed(dev, lambda: advect(v, clouds, cfg, return_frames=False).numpy())
        rate = rates[(centers, group)] = a.steps / dt
        err = np.linalg.norm(out - exact, axis=1) / diag
        name = f"{centers} centers, group {group}, {dtype}"
        print(f"{name:44s} {rate:8.1f} {rate / scipy_rate:8.1f} {err.max():10.2e} {err.mean():10.2e}")
    # a large mesh: the same chair subdivided once more (speed only; the flow is per vertex)
    vb, fb = trimesh.remesh.subdivide(v, f)
    big = FlowConfig(device=str(dev))
    _, dt = timed(dev, lambda: advect(vb, clouds, big, return_frames=False))
    print(f"default flow on {len(vb)} vertices / {len(fb)} faces: {a.steps / dt:.1f} steps/s")
    d = FlowConfig()
    default_rate = rates.get((min(d.centers, N), d.group), float("nan"))
    print(f"flow steps/s on {where}, {len(v)} vertices, {N} points: default flow ({d.centers} centers, group "
          f"{d.group}) {default_rate:.1f}, exact flow {exact_rate:.1f}; the paper's: {PAPER_STEPS_PER_S} "
          f"(its GPU RBF interpolator, {PAPER_GPU}; vertex and point counts not stated)")


if __name__ == "__main__":
    main()
