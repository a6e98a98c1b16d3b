"""The report's pictures: energy maps with a color bar, shape-to-shape and walk filmstrips,
the teaser (the map with landmark thumbnails) and generated clouds at landmarks.

The map and everything placed on it go through ``shapespace.render``'s ``MapTransform`` and
its Voronoi cells through ``landmark_palette`` (inside ``space_map``), the colors the explorer
uses too.

Images are (H, W, 3) uint8 arrays.
"""

from __future__ import annotations

import numpy as np
from PIL import Image, ImageDraw

from shapespace.evaluation.experiments import NodalMaps, Walk, energy_totals
from shapespace.evaluation.shape_to_shape import PairExample
from shapespace.generators.base import Generator
from shapespace.mapping.dirichlet import cloud_energy
from shapespace.render import (
    Camera,
    MapTransform,
    colormap,
    filmstrip,
    image_grid,
    render_mesh,
    render_points,
    space_map,
    template_colors,
)
from shapespace.space import Space

__all__ = ["energy_maps", "point_cloud_grid", "shape_to_shape_filmstrips", "teaser", "walk_filmstrips"]


def energy_maps(space: Space, size: int = 480, maps: NodalMaps | None = None) -> tuple[np.ndarray, dict]:
    """Side-by-side log-energy density maps (Phi | harmonic extension, given ``maps`` |
    barycentric baseline) on one color scale with a color bar, and the totals
    (``experiments.energy_totals``)."""
    dens = space.energy_density()
    panels = [("Phi (ours)", dens["phi"])]
    if maps is not None:
        panels.append(("harmonic extension", cloud_energy(space.fem, maps.clouds["harmonic"].numpy())))
    panels.append(("barycentric latents", dens["baseline"]))
    logs = [(t, np.log(np.maximum(d, 1e-30))) for t, d in panels]
    lo, hi = float(min(v.min() for _, v in logs)), float(max(v.max() for _, v in logs))
    imgs = [space_map(space, size=size, heat=v, vmin=lo, vmax=hi, labels=False, title=t) for t, v in logs]
    grid = image_grid(imgs, ncols=len(imgs))
    bar = np.ones((36, grid.shape[1], 3))
    bar[6:20, 16:-16] = colormap(np.linspace(lo, hi, grid.shape[1] - 32))[None]
    pil = Image.fromarray((bar * 255).astype(np.uint8))
    d = ImageDraw.Draw(pil)
    d.text((16, 22), f"log energy density {lo:.2f}", fill=(0, 0, 0))
    d.text((grid.shape[1] - 60, 22), f"{hi:.2f}", fill=(0, 0, 0))
    return np.concatenate([grid, np.asarray(pil)]), energy_totals(space, maps)


def shape_to_shape_filmstrips(space: Space, examples: list[PairExample], steps: int, camera: Camera,
                              tile: int = 180) -> np.ndarray:
    """One captioned row per pair: our deformation at five times, the target, the straight
    latent path's, the meshed generator cloud's and (when trained) ShapeFlow's result at t = 1."""
    size = (tile, tile)
    rows = []
    for ex in examples:
        mi, mj = space.meshes[ex.i], space.meshes[ex.j]
        pick = np.linspace(0, steps, 5).round().astype(int)
        tiles = [render_mesh(ex.ours.frames[t].numpy(), mi.faces, camera=camera, size=size) for t in pick]
        tiles += [render_mesh(mj.vertices, mj.faces, camera=camera, size=size),
                  render_mesh(ex.linear_frames[-1].numpy(), mi.faces, camera=camera, size=size),
                  render_mesh(ex.meshed[0], ex.meshed[1], camera=camera, size=size)]
        labels = [f"t={t / steps:.2f}" for t in pick] + [f"target {space.names[ex.j]}", "z-linear t=1",
                                                         "G meshed t=1"]
        if ex.shapeflow is not None:
            tiles.append(render_mesh(ex.shapeflow, mi.faces, camera=camera, size=size))
            labels.append("ShapeFlow t=1")
        rows.append(filmstrip(tiles, labels))
    return image_grid(rows, ncols=1)


def walk_filmstrips(space: Space, walks: list[Walk], steps: int, camera: Camera, tile: int = 200) -> np.ndarray:
    """One captioned row per walk: the shown mesh at five times and the landmark nearest its end."""
    size = (tile, tile)
    strips = []
    for w in walks:
        seg_of = {t: s for s in w.segments for t in range(s.start, s.stop)}
        tiles, labels = [], []
        for u in (0, 0.25, 0.5, 0.75, 1.0):
            t = int(round(u * steps))
            s = seg_of[t]
            tiles.append(render_mesh(s.frames[t - s.start].numpy(), space.meshes[s.landmark].faces, camera=camera,
                                     size=size))
            labels.append(f"t={u:.2f} {space.names[s.landmark]}")
        end = space.meshes[w.nearest_end]
        tiles.append(render_mesh(end.vertices, end.faces, camera=camera, size=size))
        labels.append(f"nearest: {space.names[w.nearest_end]}")
        strips.append(filmstrip(tiles, labels))
    return image_grid(strips, ncols=1)


def teaser(space: Space, camera: Camera, size: int = 960, thumb: int = 110) -> np.ndarray:
    """The exploration map with a thumbnail of every landmark on it (the paper's teaser)."""
    margin = thumb // 2 + 20
    base = Image.fromarray(space_map(space, size=size, margin=margin, labels=False))
    at = MapTransform.fit(space.positions, size, margin).to_pixels(space.positions)  # (n, 2)
    for (x, y), m in zip(at, space.meshes):
        img = Image.fromarray(render_mesh(m.vertices, m.faces, camera=camera, size=(thumb, thumb), supersample=1))
        # only the shape's pixels: the map stays visible around it
        mask = Image.fromarray(((np.asarray(img) < 248).any(axis=2) * 255).astype(np.uint8))
        base.paste(img, (int(np.clip(x - thumb / 2, 0, size - thumb)), int(np.clip(y - thumb / 2, 0, size - thumb))),
                   mask)
    return np.asarray(base)


def point_cloud_grid(space: Space, generator: Generator, camera: Camera, n: int = 6, tile: int = 200) -> np.ndarray:
    """The generated clouds at (up to ``n``) landmarks, colored by template index when the
    generator has a template (so corresponding points share a color), captioned by name."""
    cols = template_colors(generator.template.cpu().numpy()) if hasattr(generator, "template") else None
    lm = space.fem.landmark >= 0
    pts = space.clouds[np.flatnonzero(lm)[: min(n, int(lm.sum()))]].numpy()
    return image_grid([render_points(p, cols, camera=camera, size=(tile, tile)) for p in pts], ncols=len(pts),
                      labels=space.names[: len(pts)])
