"""A projection refined from a ``select`` output's collection latent against one from scratch.

The build of a ``select`` output starts each landmark's projection from the latent the
collection's (amortised) projection gave it, one restart, for a share of the iterations
(``ProjectionConfig.seeded``, ``SEEDED_SHARE``). This prints, on the first ``--n`` meshes of a
selection, the seconds and the fit (mean, max; Chamfer / bounding-box diagonal, the build's
measure) of the refinement at several shares and of the default projection from scratch.

    python benchmarks/bench_seeded_projection.py runs/paper_scale/chairs100.select --n 8

Take the timings alone on the machine.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

import shapespace.landmarks.projection as projection
from shapespace.generators import load_generator
from shapespace.meshes import load_mesh


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("selection", type=Path, help="a select output (meshes/, selection.npz)")
    ap.add_argument("--n", type=int, default=8)
    ap.add_argument("--generator", default="chair")
    ap.add_argument("--shares", default="0.1667,0.3333,0.5")
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    files = sorted((args.selection / "meshes").iterdir())[: args.n]
    start = np.load(args.selection / "selection.npz")["latents"][: args.n]
    G = load_generator(args.generator)
    for p in G.parameters():
        p.requires_grad_(False)
    meshes = [(m.vertices, m.faces) for m in (load_mesh(f) for f in files)]
    cfg = projection.ProjectionConfig()
    rows = []
    for share in (float(s) for s in args.shares.split(",")):
        projection.SEEDED_SHARE = share
        t = time.perf_counter()
        r = projection.project(G, meshes, cfg, progress=False, start=start)
        rows.append((f"from the collection latent, {cfg.seeded().iterations} iterations", time.perf_counter() - t, r.fit))
    t = time.perf_counter()
    r = projection.project(G, meshes, cfg, progress=False)
    rows.append((f"from scratch, {cfg.iterations} iterations x {cfg.restarts} restarts", time.perf_counter() - t, r.fit))
    full_t, full_fit = rows[-1][1], rows[-1][2].mean()
    print(f"{args.n} meshes of {args.selection}, generator {args.generator}, {args.threads} threads")
    print("| projection | seconds | fit mean | fit max | time / scratch | fit / scratch |")
    print("|---|---|---|---|---|---|")
    for name, sec, fit in rows:
        print(f"| {name} | {sec:.1f} | {fit.mean():.5f} | {fit.max():.5f} | {sec / full_t:.3f} | {fit.mean() / full_fit:.3f} |")


if __name__ == "__main__":
    main()
