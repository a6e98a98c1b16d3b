"""Geodesic optimisers on real-chair edges: the paper's Adam against batched L-BFGS.

Projects the real chairs with the encoder and a few steps (the amortised path: seconds), embeds
them, and optimises the geodesics of the first ``--edges`` Delaunay edges with each optimiser
(same end latents, same node counts 8 -> 16). Prints per optimiser: seconds, the geodesic /
straight energy ratio (mean, min, max; exact energies on every template point) and the latents
decoded (interior nodes for L-BFGS, plus the metric's C + 1 decodes per landmark; every node of
every step for Adam). Timings alone on the machine.

    python benchmarks/bench_geodesics.py [--edges 8] [--threads 2]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

import shapespace.landmarks.geodesics as geodesics
from shapespace.generators import load_generator
from shapespace.landmarks.distances import shape_distances
from shapespace.landmarks.embedding import embed_landmarks
from shapespace.landmarks.geodesics import GeodesicConfig, optimize_geodesics
from shapespace.landmarks.projection import ProjectionConfig, project
from shapespace.meshes import load_meshes
from shapespace.runtime import keep_freed_memory

REAL_CHAIRS = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real" / "chairs"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--edges", type=int, default=8)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    keep_freed_memory()
    torch.set_num_threads(args.threads)
    G = load_generator("chair")
    for p in G.parameters():
        p.requires_grad_(False)
    meshes = load_meshes(REAL_CHAIRS, forward="+x")
    z = project(G, [(m.vertices, m.faces) for m in meshes], ProjectionConfig.amortised(steps=30),
                progress=False).latents
    e = embed_landmarks(shape_distances(G, z), progress=False).edges[: args.edges]
    rows = []
    counted = geodesics.minimize_groups

    def counting(*a, **k):  # the L-BFGS path's decodes, level by level
        r = counted(*a, **k)
        rows.append(r.rows_evaluated)
        return r

    geodesics.minimize_groups = counting
    print(f"{len(e)} Delaunay edges of the {len(meshes)} real chairs, {args.threads} threads")
    print("| optimiser | seconds | geodesic/straight mean | min | max | latents decoded |")
    print("|---|---|---|---|---|---|")
    for name, cfg in (("adam, 200 steps, 256-point subsets", GeodesicConfig(method="adam", iterations=200)),
                      ("lbfgs (default)", GeodesicConfig())):
        rows.clear()
        t = time.perf_counter()
        r = optimize_geodesics(G, z[e[:, 0]], z[e[:, 1]], cfg, progress=False)
        dt = time.perf_counter() - t
        if cfg.method == "adam":
            n = len(e) * sum(min(cfg.init_nodes * 2 ** (it // cfg.subdivide_every), cfg.max_nodes)
                             for it in range(cfg.iterations))
        else:
            n = sum(rows) + (G.latent_dim + 1) * len(np.unique(e))
        print(f"| {name} | {dt:.1f} | {r.ratio.mean():.4f} | {r.ratio.min():.4f} | {r.ratio.max():.4f} | {n} |")


if __name__ == "__main__":
    main()
