"""The main job on the embedded default (``make demo``).

1. Exports a procedural shape collection per category with a picture of it, and samples of
   each shipped generator.
2. Builds the exploration space of the chairs with the shipped chair generator
   (``SpaceConfig.quick()``; resumes if a previous run was killed).
3. Exports from that space a shape-to-shape deformation and a free-form walk (mesh frames,
   filmstrips, the 2D map with the path) and the map of the space.

Returns what it wrote (the CLI prints it; ``summary.json`` keeps it).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch

from shapespace.generators import available_defaults, load_generator
from shapespace.meshes import load_meshes
from shapespace.render import (
    default_camera,
    image_grid,
    render_mesh,
    render_points,
    save_png,
    space_map,
    template_colors,
)
from shapespace.shapes import CATEGORIES, export_family, generate_family
from shapespace.space.config import SpaceConfig
from shapespace.space.export import export_deformation, export_walk
from shapespace.space.space import Space
from shapespace.store.atomic import write_json


def run_demo(out: str | Path, n: int = 12, seed: int = 0, progress: bool = True, space_category: str = "chair",
             config: SpaceConfig | None = None) -> dict:
    """Run the demo into ``out``; returns {"categories": {cat: {...}}, "space": {...},
    "deformation": Export, "walk": Export, ...} (the JSON parts are in ``summary.json``)."""
    t0 = time.time()
    out = Path(out)
    summary: dict = {"categories": {}}
    defaults = set(available_defaults())
    for cat in CATEGORIES:
        cdir = out / cat
        paths = export_family(cat, n, seed, cdir / "meshes")
        shapes = generate_family(cat, n, seed)
        cam = default_camera(cat)
        grid = image_grid([render_mesh(s.vertices, s.faces, camera=cam, size=(256, 256)) for s in shapes],
                          ncols=min(6, n), labels=[s.name for s in shapes])
        save_png(cdir / "shapes.png", grid)
        info = {"meshes": len(paths), "folder": str(cdir / "meshes"), "picture": str(cdir / "shapes.png"),
                "faces": [int(len(s.faces)) for s in shapes], "parts": [int(s.n_parts) for s in shapes]}
        if cat in defaults:
            G = load_generator(cat)
            with torch.no_grad():
                samples = G(G.sample_latent(6, seed=seed)).numpy()
            cols = template_colors(G.template.numpy())
            save_png(cdir / "generator_samples.png",
                     image_grid([render_points(p, cols, camera=cam, size=(256, 256)) for p in samples], ncols=6))
            info["samples"] = str(cdir / "generator_samples.png")
        summary["categories"][cat] = info

    # the exploration space of one category
    cat = space_category
    cdir = out / cat
    meshes = load_meshes(cdir / "meshes")
    G = load_generator(cat)
    space = Space.build(meshes, G, out / f"{cat}s.space", config or SpaceConfig.quick(), generator_id=cat,
                        progress=progress)
    save_png(cdir / "space_map.png", space_map(space, size=640))
    done = space.manifest.summary
    summary["space"] = {"category": cat, "map": str(cdir / "space_map.png"),
                        "build_seconds": sum(t or 0.0 for t in space.manifest.seconds().values()),
                        "projection_fit": done.projection.fit_mean, "energy_ratio": done.cache.energy_ratio,
                        **space.info().to_dict()}
    pos = space.positions
    far = int(np.argmax(((pos - pos[0]) ** 2).sum(axis=1)))
    deformation = export_deformation(space, 0, far, cdir / "deformation", every=30)
    # a free-form walk: landmark 0 -> the center of the space -> the landmark farthest from the
    # middle of the first deformation (a different direction)
    mid = pos.mean(axis=0)
    d = ((pos - (pos[0] + pos[far]) / 2) ** 2).sum(axis=1)
    d[[0, far]] = -1
    third = int(np.argmax(d))
    waypoints = np.stack([pos[0], mid, pos[third]])
    walk = export_walk(space, waypoints, cdir / "walk", every=30)
    summary["deformation"] = {"source": space.names[0], "target": space.names[far],
                              "files": {k: str(v) for k, v in deformation.files.items()},
                              "frames": len(deformation.frames)}
    summary["walk"] = {"waypoints": waypoints.tolist(), "landmarks": walk.landmarks,
                       "files": {k: str(v) for k, v in walk.files.items()}, "frames": len(walk.frames)}
    summary["seconds"] = round(time.time() - t0, 1)
    write_json(out / "summary.json", summary)
    return {**summary, "deformation": deformation, "deformation_target": space.names[far], "walk": walk,
            "walk_points": len(waypoints), "summary_file": str(out / "summary.json")}
