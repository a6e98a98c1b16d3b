"""Quality of the shipped default generators, recomputed from scratch (fixed seeds).

For each of chair, table, airplane:
- generation quality of prior samples against held-out procedural shapes (seeds never used in
  training): MMD-CD (x1e3), COV-CD (%), 1-NNA-CD (%);
- part consistency of the correspondence: reconstructions of held-out shapes, every template
  point labelled with the semantic part it lands on; the share of shapes agreeing per point;
- the latent geometry: mean energy ratio geodesic / straight line between random pairs of
  training-shape latents (below 1: the paper's geodesics have something to do);
- projection readiness (chair only): the Chamfer fit of a short projection to the real chairs
  in ../shared/data/real/chairs, as a fraction of the bounding-box diagonal.
Pictures go to --images (samples coloured by template index); the table is printed.

    python benchmarks/generator_quality.py [--n 64] [--images docs/images] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from shapespace.generators import load_generator
from shapespace.generators.quality import gan_metrics, label_points, part_consistency
from shapespace.geodesics import GeodesicConfig, optimize_geodesics
from shapespace.geometry import sample_surface
from shapespace.projection import project, quick_config
from shapespace.render import default_camera, image_grid, render_points, save_png, template_colors
from shapespace.shapes import generate

HELD_OUT_SEED = 1_000_000
REAL_CHAIRS = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real" / "chairs"


def held_out(category: str, n: int, n_pts: int):
    """(n, n_pts, 3) surface samples, (n, n_pts) part labels, and the shapes themselves."""
    pts, labels, shapes = [], [], []
    for k in range(n):
        s = generate(category, HELD_OUT_SEED + k)
        p, fi = sample_surface(s.vertices, s.faces, n_pts, seed=k, return_faces=True)
        pts.append(p)
        fl = getattr(s, "face_labels", None)
        labels.append(np.asarray(fl)[fi] if fl is not None else np.zeros(n_pts, dtype=np.int64))
        shapes.append(s)
    return torch.tensor(np.stack(pts), dtype=torch.float32), torch.tensor(np.stack(labels)), shapes


def evaluate(category: str, n: int, images: Path | None, pairs: int) -> dict:
    G = load_generator(category)
    t0 = time.time()
    ref, ref_labels, _ = held_out(category, n, 2048)
    with torch.no_grad():
        gen = G(G.sample_latent(n, seed=123))
    # metrics on 1024-point subsets (the pairwise Chamfer matrices dominate the run time)
    sub = torch.randperm(2048, generator=torch.Generator().manual_seed(0))[:1024]
    row = gan_metrics(gen[:, sub], ref[:, sub])
    # correspondence: encode held-out shapes, decode, label each template point by its part
    with torch.no_grad():
        recon = G(G.encoder(ref)[0])
    lab = label_points(recon, ref, ref_labels)
    row["part_consistency"] = part_consistency(lab.numpy())
    # latent geometry between training-shape latents
    train = torch.stack([torch.from_numpy(sample_surface(generate(category, k).vertices, generate(category, k).faces,
                                                         2048, seed=k)).float() for k in range(2 * pairs)])
    with torch.no_grad():
        zt = G.encoder(train)[0]
    geo = optimize_geodesics(G, zt[:pairs], zt[pairs:], GeodesicConfig(max_nodes=16, iterations=200), progress=False)
    row["geodesic_ratio_mean"] = float(geo.ratio.mean())
    row["geodesic_ratio_min"] = float(geo.ratio.min())
    if images is not None:
        cols = template_colors(G.template.numpy())
        cam = default_camera(category)
        save_png(images / f"generator_{category}_samples.png",
                 image_grid([render_points(p, cols, camera=cam, size=(220, 220)) for p in gen[:12].numpy()], ncols=6))
    row["seconds"] = time.time() - t0
    return row


def real_chair_fit(n_max: int = 22) -> dict:
    from shapespace.meshes import load_meshes

    meshes = load_meshes(REAL_CHAIRS, up="y", forward="+x")[:n_max]
    G = load_generator("chair")
    t0 = time.time()
    res = project(G, [(m.vertices, m.faces) for m in meshes], quick_config(), progress=False)
    return {"real_chairs": len(meshes), "fit_mean": float(res.fit.mean()), "fit_max": float(res.fit.max()),
            "seconds": time.time() - t0}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=64)
    ap.add_argument("--pairs", type=int, default=8)
    ap.add_argument("--categories", default="chair,table,airplane")
    ap.add_argument("--images", type=Path)
    ap.add_argument("--json", type=Path)
    a = ap.parse_args()
    torch.manual_seed(0)
    results = {c: evaluate(c, a.n, a.images, a.pairs) for c in a.categories.split(",")}
    if REAL_CHAIRS.is_dir() and "chair" in results:
        results["chair"]["projection"] = real_chair_fit()
    print(f"{'category':9s} {'MMD-CD x1e3':>11s} {'COV-CD %':>9s} {'1-NNA %':>8s} {'parts':>6s} "
          f"{'geo/lin':>8s} {'real fit':>9s}")
    for c, r in results.items():
        fit = r.get("projection", {}).get("fit_mean")
        print(f"{c:9s} {1e3 * r['mmd_cd']:11.3f} {100 * r['cov_cd']:9.1f} {100 * r['1nna_cd']:8.1f} "
              f"{r['part_consistency']:6.3f} {r['geodesic_ratio_mean']:8.3f} "
              f"{'' if fit is None else f'{fit:9.4f}'}")
    if a.json:
        from shapespace.atomic import write_json

        write_json(a.json, results)


if __name__ == "__main__":
    main()
