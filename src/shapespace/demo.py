"""The main job on the embedded default (``make demo``).

Until the full exploration-space pipeline exists this exports a procedural shape collection
per category, renders a picture of each, and -- where shipped generator weights are installed --
samples each default generator and projects a few of the exported shapes into its latent space.
Returns the lines the CLI prints.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch


def run_demo(out: str | Path, n: int = 12, seed: int = 0, progress: bool = True) -> list[str]:
    from shapespace.atomic import write_json, write_npz
    from shapespace.generators import available_defaults, load_generator
    from shapespace.projection import project, quick_config
    from shapespace.render import default_camera, image_grid, render_mesh, render_points, save_png, template_colors
    from shapespace.shapes import CATEGORIES, export_family, generate_family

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
            k = min(3, n)
            res = project(G, [(s.vertices, s.faces) for s in shapes[:k]], quick_config(), progress=progress)
            write_npz(cdir / "projected_latents.npz", latents=res.latents.numpy(), fit=res.fit)
            with torch.no_grad():
                fitted = G(res.latents).numpy()
            save_png(cdir / "projections.png", image_grid(
                [render_mesh(s.vertices, s.faces, camera=cam, size=(256, 256)) for s in shapes[:k]]
                + [render_points(p, cols, camera=cam, size=(256, 256)) for p in fitted], ncols=k))
            info["projection_fit"] = [float(f) for f in res.fit]
            lines.append(f"{cat}: generator samples {cdir / 'generator_samples.png'}; projected {k} shapes, "
                         f"fit {np.mean(res.fit):.4f} of the bbox diagonal ({cdir / 'projections.png'})")
        summary["categories"][cat] = info
    write_json(out / "summary.json", summary)
    lines.append(f"summary: {out / 'summary.json'}")
    return lines
