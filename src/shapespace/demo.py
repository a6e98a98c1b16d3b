"""The main job on the embedded default (``make demo``).

1. Exports a procedural shape collection per category with a picture of it, and samples of
   each shipped generator.
2. Builds the exploration space of the chairs with the shipped chair generator
   (``SpaceConfig.quick()``; resumes if a previous run was killed).
3. Exports from that space a shape-to-shape deformation and a free-form walk (mesh frames,
   filmstrips, the 2D map with the path) and the map of the space.

Returns the lines the CLI prints.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch


def run_demo(out: str | Path, n: int = 12, seed: int = 0, progress: bool = True, space_category: str = "chair",
             config=None) -> list[str]:
    from shapespace.store.atomic import write_json
    from shapespace.generators import available_defaults, load_generator
    from shapespace.meshes import load_meshes
    from shapespace.render import default_camera, image_grid, render_mesh, render_points, save_png, space_map, \
        template_colors
    from shapespace.shapes import CATEGORIES, export_family, generate_family
    from shapespace.space import Space, SpaceConfig
    from shapespace.space.export import export_deformation, export_walk

    import time

    t0 = time.time()
    out = Path(out)
    lines: list[str] = []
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
        info = {"meshes": len(paths), "faces": [int(len(s.faces)) for s in shapes],
                "parts": [int(s.n_parts) for s in shapes]}
        lines.append(f"{cat}: {len(paths)} meshes in {cdir / 'meshes'} "
                     f"(faces {min(info['faces'])}-{max(info['faces'])}, parts {min(info['parts'])}-{max(info['parts'])}), "
                     f"picture {cdir / 'shapes.png'}")
        if cat in defaults:
            G = load_generator(cat)
            with torch.no_grad():
                samples = G(G.sample_latent(6, seed=seed)).numpy()
            cols = template_colors(G.template.numpy())
            save_png(cdir / "generator_samples.png",
                     image_grid([render_points(p, cols, camera=cam, size=(256, 256)) for p in samples], ncols=6))
            lines.append(f"{cat}: samples of the shipped generator in {cdir / 'generator_samples.png'}")
        summary["categories"][cat] = info

    # the exploration space of one category
    cat = space_category
    cdir = out / cat
    meshes = load_meshes(cdir / "meshes")
    G = load_generator(cat)
    space = Space.build(meshes, G, out / f"{cat}s.space", config or SpaceConfig.quick(), generator_id=cat,
                        progress=progress)
    s = space.manifest["summary"]
    secs = sum(v["seconds"] for v in space.manifest["stages"].values())
    lines.append(f"{cat} space: {space.path} ({len(meshes)} landmarks, {len(space.triangles)} facets, "
                 f"FEM {space.fem.n_nodes} nodes; built in {secs:.0f} s); projection fit "
                 f"{s['projection']['fit_mean']:.4f} of the bbox diagonal; energy of Phi / barycentric baseline "
                 f"{s['cache']['energy_ratio']:.3f}")
    save_png(cdir / "space_map.png", space_map(space, size=640))
    lines.append(f"{cat} space: map {cdir / 'space_map.png'}")
    pos = space.positions
    far = int(np.argmax(((pos - pos[0]) ** 2).sum(axis=1)))
    lines += export_deformation(space, 0, far, cdir / "deformation", every=30)
    # a free-form walk: landmark 0 -> the center of the space -> the landmark farthest from the
    # middle of the first deformation (a different direction)
    mid = pos.mean(axis=0)
    d = ((pos - (pos[0] + pos[far]) / 2) ** 2).sum(axis=1)
    d[[0, far]] = -1
    third = int(np.argmax(d))
    lines += export_walk(space, np.stack([pos[0], mid, pos[third]]), cdir / "walk", every=30)
    summary["space"] = {"path": str(space.path), **space.info()}
    write_json(out / "summary.json", summary)
    lines.append(f"summary: {out / 'summary.json'} (demo finished in {time.time() - t0:.0f} s)")
    return lines
