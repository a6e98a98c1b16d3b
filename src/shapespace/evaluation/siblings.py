"""Spaces built from the same landmarks as a given space, next to it (the evaluation's controls).

- ``remap_sibling``: the same space with the other ``remap`` setting (table 3 compares a space
  with and without boundary remapping): the stages up to the geodesics are copied, and only
  the switch points, Phi and the cache are computed (``<name>.noremap.space`` or
  ``<name>.remap.space``);
- ``warp_sibling``: the space of the same landmarks under a reparametrised generator G o f
  (``generators.warp``): the meshes are copied, the projection is f^-1 of the stored latents
  (G o f (f^-1(z)) = G(z): the same fits), and every later stage is computed under G o f
  (``<name>.warp.space``).

A sibling is a normal ``.space``: its manifest records its config and generator, and building
it again resumes it (finished, up-to-date stages are kept). The stage runner is the space
build's (``space.build.STAGES``; the warp's projection row differs in its function only, so
the stage hashes are the build's own and ``Space.load`` checks them as usual).
"""

from __future__ import annotations

import copy
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from shapespace.generators.base import Generator
from shapespace.generators.warp import WarpedGenerator
from shapespace.space import Space, SpaceConfig
from shapespace.space.build import STAGES, BuildInputs, generator_hash, stage_hashes
from shapespace.space.store import SpaceStore
from shapespace.store.stages import StageRun, StageTable, run_stages

__all__ = ["derive_space", "remap_sibling", "sibling_path", "warp_sibling"]


def sibling_path(space: Space, tag: str) -> Path:
    """``<dir>/<name>.<tag>.space`` next to ``space``."""
    p = Path(space.path)
    stem = p.name[: -len(".space")] if p.name.endswith(".space") else p.name
    return p.parent / f"{stem}.{tag}.space"


def derive_space(space: Space, generator: Generator, out: str | Path, config: SpaceConfig, keep: tuple[str, ...],
                 table: StageTable = STAGES, generator_id: str | None = None, progress: bool = True) -> Space:
    """The space of ``space``'s landmarks under ``generator`` and ``config`` in ``out``: the
    stages in ``keep`` are copied from ``space`` (they must be up to date under the new settings:
    checked through their hashes), the others run (``table``'s functions) where missing or stale."""
    src = space.store
    store = SpaceStore(out)
    man = copy.deepcopy(space.manifest)
    man["config"] = config.to_dict()
    man["generator"] = {**man["generator"], "hash": generator_hash(generator),
                        "id": generator_id or man["generator"]["id"]}
    man["derived_from"] = {"space": str(space.path), "kept": list(keep)}
    want = stage_hashes(man)
    have = space.manifest["stages"]
    for name in keep:
        if have[name]["hash"] != want[name]:
            raise ValueError(f"stage {name} of {space.path} is not valid under the new settings")
    old = store.read_manifest() if store.exists() else None
    if old is not None and [m["hash"] for m in old.get("landmarks", [])] == [m["hash"] for m in man["landmarks"]]:
        man["stages"] = dict(old.get("stages", {}))
        man["summary"] = dict(old.get("summary", {}))
    else:
        man["stages"], man["summary"] = {}, {}
    store.path.mkdir(parents=True, exist_ok=True)
    store.clean()
    for name in keep:
        rec = man["stages"].get(name)
        if rec is None or rec.get("hash") != want[name] or not store.file(name).exists():
            shutil.copyfile(src.file(name), store.file(name))
            man["stages"][name] = dict(have[name])
            if name in space.manifest.get("summary", {}):
                man["summary"][name] = space.manifest["summary"][name]
    store.write_manifest(man)
    for p in generator.parameters():
        p.requires_grad_(False)
    run_stages(table, store, man, want, config, BuildInputs(space.meshes, generator), progress=progress)
    return Space.load(out)


def remap_sibling(space: Space, generator: Generator, progress: bool = True) -> Space:
    """``space`` built again with the other ``remap`` setting (see the module docstring)."""
    cfg = replace(space.config, remap=not space.config.remap)
    tag = "remap" if cfg.remap else "noremap"
    keep = ("meshes", "projection", "distances", "embedding", "geodesics", "fem")
    return derive_space(space, generator, sibling_path(space, tag), cfg, keep, progress=progress)


def warp_sibling(space: Space, warped: WarpedGenerator, progress: bool = True) -> Space:
    """``space``'s landmarks under G o f (see the module docstring); ``warped`` wraps the
    generator ``space`` was built with."""
    base = space.store.arrays("projection")

    def projection(run: StageRun) -> tuple[dict[str, np.ndarray], dict]:
        z = torch.from_numpy(base["latents"]).to(warped.device)
        w = warped.from_base(z).cpu().numpy()
        arrays = {**base, "latents": w}
        summ = dict(space.manifest.get("summary", {}).get("projection", {}))
        summ["from"] = f"f^-1 of the latents of {space.path} (the same fits)"
        return arrays, summ

    table = StageTable(tuple(replace(s, run=projection) if s.name == "projection" else s for s in STAGES.stages))
    gid = f"{space.manifest['generator']['id']} o warp"
    return derive_space(space, warped, sibling_path(space, "warp"), space.config, ("meshes",), table, gid,
                        progress=progress)
