"""The landmark stage on the 22 real chairs with the shipped chair generator.

Prints the time of each step (projection, distances, embedding, geodesics), every chair's
Chamfer fit, the embedding's triangle quality and the geodesic / straight-line energy ratios.
The output is a partial .space (``build_space(..., until="geodesics")``), resumable: a killed run continues where it stopped (delete --out to
time it from scratch). Pictures (--images): every chair beside its projected point cloud, and
the 2D embedding with its Delaunay triangulation and Voronoi cells.

    python benchmarks/landmarks_real_chairs.py [--out runs/landmarks_chairs.space] [--images docs/images]

A later ``shapespace build`` of the same chairs into the same directory finishes the space.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch
from PIL import Image, ImageDraw
from scipy.spatial import cKDTree

from shapespace.generators import load_generator
from shapespace.meshes import load_meshes
from shapespace.render import default_camera, image_grid, render_mesh, render_points, save_png, template_colors
from shapespace.space import SpaceConfig, build_space, space_dir
from shapespace.store.atomic import write_json

REAL_CHAIRS = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real" / "chairs"


def draw_embedding(positions: np.ndarray, triangles: np.ndarray, names: list[str], size: int = 720) -> np.ndarray:
    """An RGB picture of the 2D embedding: Voronoi cells (clipped), Delaunay edges, landmarks."""
    lo, hi = positions.min(0), positions.max(0)
    pad = 0.08 * (hi - lo).max()
    lo, hi = lo - pad, hi + pad
    scale = (size - 1) / (hi - lo).max()
    to_px = lambda p: ((p - lo) * scale).astype(float)  # noqa: E731
    # Voronoi cells as the nearest-landmark label of every pixel, in soft colors
    ys, xs = np.mgrid[0:size, 0:size]
    world = np.stack([xs.ravel(), (size - 1 - ys).ravel()], 1) / scale + lo
    label = cKDTree(positions).query(world)[1].reshape(size, size)
    rng = np.random.default_rng(0)
    palette = (200 + 55 * rng.random((len(positions), 3))).astype(np.uint8)
    img = Image.fromarray(palette[label])
    d = ImageDraw.Draw(img)
    px = to_px(positions)
    px[:, 1] = size - 1 - px[:, 1]
    for t in triangles:
        for a, b in ((t[0], t[1]), (t[1], t[2]), (t[2], t[0])):
            d.line([tuple(px[a]), tuple(px[b])], fill=(60, 60, 70), width=2)
    for (x, y), name in zip(px, names):
        d.ellipse([x - 5, y - 5, x + 5, y + 5], fill=(200, 40, 40))
        d.text((x + 7, y - 6), name, fill=(20, 20, 20))
    return np.asarray(img)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", type=Path, default=Path("runs/landmarks_chairs.space"))
    ap.add_argument("--images", type=Path)
    ap.add_argument("--json", type=Path)
    a = ap.parse_args()
    meshes = load_meshes(REAL_CHAIRS, forward="+x")
    G = load_generator("chair")
    t0 = time.time()
    man = build_space(meshes, G, a.out, SpaceConfig(), generator_id="chair", until="geodesics")
    wall = time.time() - t0
    store = space_dir(a.out)
    fit, latents = store.arrays("projection")["fit"], torch.from_numpy(store.arrays("projection")["latents"])
    emb, geo = store.arrays("embedding"), store.arrays("geodesics")
    steps = {k: round(v, 1) for k, v in man.seconds().items() if k != "meshes"}
    print(f"# landmark stage: {len(meshes)} real chairs, shipped chair generator, "
          f"torch {torch.__version__}, {torch.get_num_threads()} threads")
    print(f"step seconds (as first computed): {steps}; total {sum(steps.values()):.0f} s "
          f"(this run: {wall:.0f} s, resumed steps are not recomputed)")
    print(f"projection: {steps['projection'] / len(meshes):.1f} s per mesh; fit mean {fit.mean():.4f}, "
          f"max {fit.max():.4f} of the bbox diagonal")
    for name, f in zip([m.name for m in meshes], fit):
        print(f"  {name:28s} fit {f:.4f}")
    q = man.summary.embedding
    b = q.before_regularization
    print(f"embedding: {q.triangles} triangles, min angle {q.min_angle_deg:.1f} deg "
          f"(before regularisation {b.min_angle_deg:.1f}), mean min angle "
          f"{q.mean_min_angle_deg:.1f} (before {b.mean_min_angle_deg:.1f}), "
          f"area cv {q.area_cv:.2f} (before {b.area_cv:.2f}), "
          f"kNN kept {q.knn_preserved:.2f}, snapped to hull {len(q.snapped_to_hull)}")
    r = geo["energy"] / np.maximum(geo["linear_energy"], 1e-30)
    print(f"geodesics: {len(geo['edges'])} edges, energy ratio geodesic/linear mean {r.mean():.3f}, "
          f"min {r.min():.3f}, max {r.max():.3f}")
    if a.images:
        cam = default_camera("chair")
        cols = template_colors(G.template.numpy())
        with torch.no_grad():
            pts = G(latents).numpy()
        tiles, labels = [], []
        for m, p, f in zip(meshes, pts, fit):
            tiles += [render_mesh(m.vertices, m.faces, camera=cam, size=(200, 200)),
                      render_points(p, cols, camera=cam, size=(200, 200))]
            labels += [m.name[:22], f"fit {f:.4f}"]
        save_png(a.images / "landmarks_chairs_projections.png", image_grid(tiles, ncols=8, labels=labels))
        save_png(a.images / "landmarks_chairs_embedding.png",
                 draw_embedding(emb["positions"], emb["triangles"], [m.name.replace("Chair", "") for m in meshes]))
    if a.json:
        write_json(a.json, {"steps_seconds": steps, "fit": fit.tolist(), "embedding_quality": q,
                            "geodesic_ratio": r.tolist()})


if __name__ == "__main__":
    main()
