"""Spaces built from the same landmarks as a given space, next to it (the evaluation's controls).

- ``remap_sibling``: the same space with the other ``remap`` setting (table 3 compares a space
  with and without boundary remapping): the stages up to the geodesics are copied, and only
  the switch points, Phi and the cache are computed (``<name>.noremap.space`` or
  ``<name>.remap.space``);
- ``warp_sibling``: the space of the same landmarks under a reparametrised generator G o f
  (``generators.warp``): the meshes are copied, the projection is f^-1 of the stored latents
  (G o f (f^-1(z)) = G(z): the same fits), and every later stage is computed under G o f
  (``<name>.warp.space``).

A sibling is a normal ``.space``, derived by ``Space.derive`` (``space.build.derive_space``:
under the sibling's lock, as a build): its manifest records its config, generator and the space
it came from, and deriving it again resumes it (finished, up-to-date stages are kept). The
warp's projection replaces the build's function only, so the stage hashes are the build's own
and ``Space.load`` checks them as usual.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import torch

from shapespace.generators.base import Generator
from shapespace.generators.warp import WarpedGenerator
from shapespace.space import Space
from shapespace.store.stages import StageResult, StageRun

__all__ = ["remap_sibling", "sibling_path", "warp_sibling"]


def sibling_path(space: Space, tag: str) -> Path:
    """``<dir>/<name>.<tag>.space`` next to ``space``."""
    p = Path(space.path)
    stem = p.name[: -len(".space")] if p.name.endswith(".space") else p.name
    return p.parent / f"{stem}.{tag}.space"


def remap_sibling(space: Space, generator: Generator, progress: bool = True) -> Space:
    """``space`` built again with the other ``remap`` setting (see the module docstring)."""
    cfg = replace(space.config, remap=not space.config.remap)
    tag = "remap" if cfg.remap else "noremap"
    keep = ("meshes", "projection", "distances", "embedding", "geodesics", "fem")
    return space.derive(generator, sibling_path(space, tag), cfg, keep, progress=progress)


def warp_sibling(space: Space, warped: WarpedGenerator, progress: bool = True) -> Space:
    """``space``'s landmarks under G o f (see the module docstring); ``warped`` wraps the
    generator ``space`` was built with."""
    base = space.arrays("projection")

    def projection(run: StageRun) -> StageResult:
        z = torch.from_numpy(base["latents"]).to(warped.device)
        w = warped.from_base(z).cpu().numpy()
        summ = replace(space.manifest.summary.projection,
                       source=f"f^-1 of the latents of {space.path} (the same fits)")
        return {**base, "latents": w}, summ

    return space.derive(warped, sibling_path(space, "warp"), space.config, ("meshes",), runs={"projection": projection},
                        generator_id=f"{space.manifest.generator.id} o warp", progress=progress)
