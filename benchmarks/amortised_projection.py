"""Amortised projection on the 22 real chairs: fit and time of the encoder alone, the encoder
plus k refinement steps, and the full projection (issue 15's goal: within 1.15x of the full
fit at >= 20x less time per mesh).

Every path projects all chairs in one batch, as ``select`` and ``build`` do (timed), and its
latents are then measured the same way, untimed: Chamfer / bbox diagonal of the full 2048-point
decoding against the same fresh 8192-point samples of each chair (the amortised path measures
its own fit on fewer points, to save time). Results are
kept in --out after each path, so a killed run continues; delete it to time from scratch. Run it
alone: on 2 cores, another heavy job doubles the times.

    python benchmarks/amortised_projection.py [--steps 0,5,10,20,40,80,160] [--out runs/amortised_projection.json]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from shapespace.generators import load_generator
from shapespace.geometry import sample_surface
from shapespace.landmarks.collection import find_meshes
from shapespace.landmarks.projection import ProjectionConfig, chamfer_fit, project
from shapespace.meshes import load_meshes
from shapespace.store.atomic import write_json

REAL_CHAIRS = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real" / "chairs"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", default="0,5,10,20,40,80,160", help="refinement steps after the encoder")
    ap.add_argument("--chairs", default=str(REAL_CHAIRS))
    ap.add_argument("--forward", default="+x", help="the way the chairs face (the real chairs: +x)")
    ap.add_argument("--out", default="runs/amortised_projection.json")
    ap.add_argument("--threads", type=int, default=torch.get_num_threads())
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    done = json.loads(out.read_text()) if out.exists() else {}
    meshes = [(m.vertices, m.faces) for m in load_meshes(find_meshes(args.chairs), forward=args.forward)]
    G = load_generator("chair")
    for p in G.parameters():
        p.requires_grad_(False)
    paths = {f"encoder + {k} steps" if k else "encoder only": ProjectionConfig.amortised(k)
             for k in (int(s) for s in args.steps.split(","))}
    paths["full projection (default)"] = ProjectionConfig()
    target = torch.stack([torch.from_numpy(sample_surface(v, f, 8192, seed=777 + i)).float()
                          for i, (v, f) in enumerate(meshes)]).to(G.device)
    print(f"{len(meshes)} real chairs, {torch.get_num_threads()} torch threads", flush=True)
    for name, cfg in paths.items():
        if name in done:
            continue
        t0 = time.perf_counter()
        res = project(G, meshes, cfg, progress=True)
        sec = time.perf_counter() - t0
        with torch.no_grad():
            fit = chamfer_fit(G(res.latents.to(G.device)), target).cpu().numpy()
        done[name] = {"seconds_per_mesh": sec / len(meshes), "fit_mean": float(fit.mean()),
                      "fit_max": float(fit.max()), "fit": fit.tolist(), "iterations": cfg.iterations,
                      "restarts": cfg.restarts, "latents": res.latents.numpy().round(6).tolist()}
        write_json(out, done)
        print(f"  {name}: {sec / len(meshes):.3f} s/mesh, fit {fit.mean():.5f}", flush=True)
    full = done["full projection (default)"]
    print("\n| path | s / mesh | fit mean | fit max | fit / full | speed-up vs full |")
    print("|---|---|---|---|---|---|")
    best = None
    for name, r in done.items():
        ratio, speed = r["fit_mean"] / full["fit_mean"], full["seconds_per_mesh"] / r["seconds_per_mesh"]
        print(f"| {name} | {r['seconds_per_mesh']:.3f} | {r['fit_mean']:.5f} | {r['fit_max']:.5f} | {ratio:.3f} | "
              f"{speed:.1f}x |")
        if ratio <= 1.15 and speed >= 20 and (best is None or speed > best[2]):
            best = (name, ratio, speed)
    per = {n: np.asarray(r["fit"]) / np.asarray(full["fit"]) for n, r in done.items()}
    print("\nworst chair, fit / full fit: " + ", ".join(f"{n} {v.max():.2f}" for n, v in per.items()))
    print("goal (fit within 1.15x of full at >= 20x less time): " +
          (f"met by '{best[0]}' ({best[1]:.3f}x the fit, {best[2]:.0f}x faster)" if best else "not met"))


if __name__ == "__main__":
    main()
