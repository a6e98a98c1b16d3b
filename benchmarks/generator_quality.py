"""Quality of the shipped default generators, recomputed from scratch (fixed seeds).

For each of chair, table, airplane:
- generation quality of prior samples against held-out procedural shapes (seeds never used in
  training): MMD-CD (x1e3), COV-CD (%), 1-NNA-CD (%);
- part consistency of the correspondence: fits of held-out shapes (encoder, or a short
  projection for generators without one), every template point labelled with the semantic
  part it lands on; the share of shapes agreeing per point, and the same with each shape's
  labels shuffled (what the number is without correspondence);
- the latent geometry: mean energy ratio geodesic / straight line between random pairs of
  training-shape latents (below 1: the paper's geodesics have something to do);
- projection readiness (chair only): the Chamfer fit of a short projection to the real chairs
  in ../shared/data/real/chairs, as a fraction of the bounding-box diagonal.
Pictures go to --images (samples colored by template index); the table is printed.

    python benchmarks/generator_quality.py [--n 64] [--images docs/images] [--json out.json]
    python benchmarks/generator_quality.py --categories chair --checkpoint runs/chair_gan.pt
    python benchmarks/generator_quality.py --suffix=-v1    # the defaults shipped before 2026-12-18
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
from shapespace.geometry import sample_surface
from shapespace.landmarks.geodesics import GeodesicConfig, optimize_geodesics
from shapespace.landmarks.projection import project, quick_config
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


def _latents(G, pts: torch.Tensor, shapes) -> torch.Tensor:
    """Latents of shapes: the generator's encoder where it ships one, else a short projection."""
    if getattr(G, "encoder", None) is not None:
        with torch.no_grad():
            return G.encoder(pts)[0]
    return project(G, [(s.vertices, s.faces) for s in shapes], quick_config(), progress=False).latents


def evaluate(category: str, G, n: int, images: Path | None, pairs: int, per_point: bool, draws: int = 1) -> dict:
    t0 = time.time()
    ref, ref_labels, ref_shapes = held_out(category, n, 2048)
    # metrics on 1024-point subsets (the pairwise Chamfer matrices dominate the run time); with
    # draws > 1, averaged over that many sets of n prior samples (seeds 123, 124, ...), their
    # standard deviation beside (n = 64 samples make MMD-CD and 1-NNA move by several percent)
    sub = torch.randperm(2048, generator=torch.Generator().manual_seed(0))[:1024]
    rows = []
    for d in range(draws):
        with torch.no_grad():
            g = G(G.sample_latent(n, seed=123 + d))
        rows.append(gan_metrics(g[:, sub], ref[:, sub]))
        if d == 0:
            gen = g
    row = dict(rows[0])
    if draws > 1:
        for key in ("mmd_cd", "cov_cd", "1nna_cd"):
            vals = np.array([r[key] for r in rows])
            row[key], row[key + "_std"] = float(vals.mean()), float(vals.std(ddof=1))
        row["draws"] = draws
    # correspondence: fit held-out shapes, label each template point by the part it lands on
    k = n if getattr(G, "encoder", None) is not None else min(n, 16)
    with torch.no_grad():
        recon = G(_latents(G, ref[:k], ref_shapes[:k]))
    lab = label_points(recon, ref[:k], ref_labels[:k]).numpy()
    row["part_consistency"] = part_consistency(lab)
    # what the number is without any correspondence: each shape's labels in random order
    rng = np.random.default_rng(0)
    row["part_consistency_chance"] = part_consistency(np.stack([rng.permutation(r) for r in lab]))
    if images is not None:
        cols = template_colors(G.template.numpy())
        cam = default_camera(category)
        save_png(images / f"generator_{category}_samples.png",
                 image_grid([render_points(p, cols, camera=cam, size=(220, 220)) for p in gen[:12].numpy()], ncols=6))
        save_png(images / f"generator_{category}_fits.png", image_grid(
            [render_points(p, cols, camera=cam, size=(220, 220)) for p in recon[:6].numpy()], ncols=6))
    row["seconds"] = time.time() - t0
    if pairs <= 0:
        return row
    # latent geometry between training-shape latents (seeds 0.. are training shapes)
    train_shapes = [generate(category, k) for k in range(2 * pairs)]
    train = torch.stack([torch.from_numpy(sample_surface(s.vertices, s.faces, 2048, seed=k)).float()
                         for k, s in enumerate(train_shapes)])
    zt = _latents(G, train, train_shapes)
    for p in G.parameters():
        p.requires_grad_(False)
    gcfg = GeodesicConfig(max_nodes=16, iterations=200)
    geo = optimize_geodesics(G, zt[:pairs], zt[pairs:], gcfg, progress=False)
    row["geodesic_ratio_mean"] = float(geo.ratio.mean())
    row["geodesic_ratio_min"] = float(geo.ratio.min())
    if per_point:  # SP-GAN's layout: one latent per template point, the same endpoints
        mode = G.latent_mode
        G.latent_mode = "per_point"
        zp = G.to_latent_mode(zt, "per_point")
        geo = optimize_geodesics(G, zp[:pairs], zp[pairs:], gcfg, progress=False)
        G.latent_mode = mode
        row["geodesic_ratio_per_point_mean"] = float(geo.ratio.mean())
        row["geodesic_ratio_per_point_min"] = float(geo.ratio.min())
    row["seconds"] = time.time() - t0
    return row


def real_chair_fit(G, n_max: int = 22) -> dict:
    from shapespace.meshes import load_meshes

    meshes = load_meshes(REAL_CHAIRS, up="y", forward="+x")[:n_max]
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
    ap.add_argument("--checkpoint", help="evaluate this file instead of the shipped default "
                                         "(one category, given by --categories)")
    ap.add_argument("--draws", type=int, default=1, help="sets of prior samples the generation metrics "
                                                         "average over")
    ap.add_argument("--suffix", default="", help="evaluate the shipped CATEGORY+SUFFIX (e.g. -v1: the "
                                                 "earlier defaults)")
    ap.add_argument("--per-point", action="store_true", help="also geodesics in the per-point layout")
    ap.add_argument("--no-real", action="store_true", help="skip the real-chair projection")
    a = ap.parse_args()
    torch.manual_seed(0)
    cats = a.categories.split(",")
    if a.checkpoint and len(cats) != 1:
        ap.error("--checkpoint needs exactly one category")
    results = {}
    for c in cats:
        G = load_generator(a.checkpoint or c + a.suffix)
        results[c] = evaluate(c, G, a.n, a.images, a.pairs, a.per_point, a.draws)
        if REAL_CHAIRS.is_dir() and c == "chair" and not a.no_real:
            results[c]["projection"] = real_chair_fit(G)
        print(c, json.dumps(results[c]), flush=True)  # each category as soon as it is done
    print(f"{'category':9s} {'MMD-CD x1e3':>11s} {'COV-CD %':>9s} {'1-NNA %':>8s} {'parts':>6s} "
          f"{'(chance)':>8s} {'geo/lin':>8s} {'per-pt':>7s} {'real fit':>9s}")
    for c, r in results.items():
        if "draws" in r:
            print(f"{c:9s} over {r['draws']} draws: MMD-CD std {1e3 * r['mmd_cd_std']:.3f}, COV-CD std "
                  f"{100 * r['cov_cd_std']:.1f}, 1-NNA std {100 * r['1nna_cd_std']:.1f}")
        fit = r.get("projection", {}).get("fit_mean")
        pp = r.get("geodesic_ratio_per_point_mean")
        geo = r.get("geodesic_ratio_mean", float("nan"))
        print(f"{c:9s} {1e3 * r['mmd_cd']:11.3f} {100 * r['cov_cd']:9.1f} {100 * r['1nna_cd']:8.1f} "
              f"{r['part_consistency']:6.3f} {r['part_consistency_chance']:8.3f} {geo:8.3f} "
              f"{'' if pp is None else f'{pp:7.3f}'} {'' if fit is None else f'{fit:9.4f}'}")
    if a.json:
        from shapespace.store.atomic import write_json

        write_json(a.json, results)


if __name__ == "__main__":
    main()
