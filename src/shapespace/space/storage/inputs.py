"""The build's inputs and what a manifest records of them: the generator (its weights' hash,
its record, finding it again for a built space) and the landmark meshes (the checks a set of
them must pass, a mesh's hash, the meshes stage's arrays, a landmark's record).

Shapes: V vertices, F faces of a mesh.
"""

from __future__ import annotations

import hashlib
import json
import logging
from pathlib import Path

import numpy as np
import torch

from shapespace.errors import InputError
from shapespace.generators import available_defaults, load_generator
from shapespace.generators.base import Generator
from shapespace.meshes import Mesh
from shapespace.meshes.asset import asset_arrays
from shapespace.space.storage.manifest import GeneratorRecord, LandmarkRecord

log = logging.getLogger(__name__)


def generator_hash(generator: Generator) -> str:
    """A hash of the generator's weights and buffers (what its outputs depend on)."""
    h = hashlib.sha256()
    for k, v in sorted(generator.state_dict().items()):
        h.update(k.encode())
        h.update(v.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()[:16]


def generator_record(generator: Generator, generator_id: str) -> GeneratorRecord:
    """What a manifest records of ``generator``, under the id ``generator_id``."""
    return GeneratorRecord(generator_id, generator_hash(generator), int(generator.n_points),
                           tuple(int(s) for s in generator.latent_shape))


def space_generator(recorded: GeneratorRecord, source: str | Path, name: str | None = None,
                    device: str | torch.device | None = None) -> Generator:
    """The generator a space was built with (``recorded``: its manifest's), by id and weights hash.

    name: the user's choice (a default name or a checkpoint file), which must have those weights.
    Without it, the manifest's id is loaded if it is a shipped name; when the shipped weights
    under that name have changed since (the defaults retrained), the shipped generator with the
    recorded hash is used instead (the earlier defaults stay installed as ``NAME-v1``). Anything
    else: an InputError naming ``source`` (the space) or the generator and what to pass.
    """
    want, gid = recorded.hash, recorded.id
    if name is not None:
        G = load_generator(name, device=device)
        if generator_hash(G) != want:
            raise InputError(name, f"is not the generator {source} was built with (weights differ)")
        return G
    shipped = available_defaults()
    if gid not in shipped:
        raise InputError(source, f"built with generator {gid!r}: pass it with --generator FILE")
    for cand in [gid] + [n for n in shipped if n != gid and n.startswith(gid + "-")]:
        G = load_generator(cand, device=device)
        if generator_hash(G) == want:
            if cand != gid:
                log.info("%s was built with the earlier %s weights: using %s", source, gid, cand)
            return G
    raise InputError(source, f"built with weights of {gid!r} that this installation no longer ships: "
                             "pass them with --generator FILE")


def parse_point(text: str) -> np.ndarray | None:
    """The 2D point (2,) that ``text`` writes as "x,y" (numbers, maybe not finite), or None if
    it is not one: how the command line tells a point from a landmark name."""
    parts = text.strip().split(",")
    if len(parts) != 2 or not text.isascii():
        return None
    try:
        return np.array([float(parts[0]), float(parts[1])])
    except ValueError:
        return None


def check_meshes(meshes: list[Mesh], at_least: int = 4) -> None:
    """The landmark meshes of a space: at least ``at_least``, unique names that print on one line
    and do not read as an index, no shape twice (InputError naming the mesh)."""
    if len(meshes) < at_least:
        raise InputError("meshes", f"need at least 4 landmark meshes for a 2D space, got {len(meshes)}")
    for m in meshes:  # names label the map and the reports, and `--from NAME` reads them back
        if not m.name.strip() or any(ord(c) < 32 or ord(c) == 127 for c in m.name):
            raise InputError(m.source or repr(m.name), f"landmark name {m.name!r} is empty or has control "
                                                       "characters (line breaks, tabs): rename the file")
        if m.name.isascii() and m.name.isdigit():
            raise InputError(m.source or m.name, f"landmark name {m.name!r} would read as a landmark index: "
                                                 "rename the file")
        if parse_point(m.name) is not None:
            raise InputError(m.source or m.name, f"landmark name {m.name!r} would read as a point x,y: "
                                                 "rename the file")
    names = [m.name for m in meshes]
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise InputError("meshes", f"landmark names must be unique (repeated: {', '.join(dup)})")
    # the same shape twice gives coincident landmarks and sliver facets: refuse, naming them
    # (compared in the working frame, so a copy moved or scaled in its file counts as the same)
    seen: dict[str, str] = {}
    for m in meshes:
        key = hashlib.sha256(np.round(m.vertices, 9).tobytes() + np.asarray(m.faces, np.int64).tobytes()).hexdigest()
        if key in seen:
            raise InputError(m.source or m.name, f"is the same mesh as {seen[key]}: give each landmark once")
        seen[key] = m.source or m.name


def mesh_hash(mesh: Mesh) -> str:
    """A hash of a landmark's working-frame mesh and its normalization (what the stages read)."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes())
    h.update(json.dumps(mesh.normalization.to_dict(), sort_keys=True).encode())
    return h.hexdigest()[:16]


def mesh_arrays(meshes: list[Mesh]) -> dict[str, np.ndarray]:
    """The meshes stage's arrays: each landmark's file-frame vertices and faces, and its asset
    (the file's bytes and references, its vertex map: ``meshes.asset.asset_arrays``)."""
    arrays = {}
    for i, m in enumerate(meshes):
        arrays[f"vertices_{i}"] = m.original_vertices()
        arrays[f"faces_{i}"] = m.faces
        if m.asset is not None:
            arrays.update(asset_arrays(m.asset, f"asset_{i}")[0])
    return arrays


def latent_hash(latent: np.ndarray) -> str:
    """A hash of a latent (its float32 values): what a landmark's projection started from."""
    return hashlib.sha256(np.ascontiguousarray(latent, dtype=np.float32).tobytes()).hexdigest()[:16]


def landmark_record(m: Mesh, start: np.ndarray | None = None) -> LandmarkRecord:
    """A landmark's manifest entry (its asset's file names where it has one; ``start``: the
    latent its projection starts from, if any)."""
    return LandmarkRecord(m.name, m.source, mesh_hash(m), m.n_vertices, m.n_faces, m.normalization,
                          None if m.asset is None else asset_arrays(m.asset, "")[1],
                          None if start is None else latent_hash(start))


__all__ = ["check_meshes", "generator_hash", "generator_record", "landmark_record", "latent_hash", "mesh_arrays",
           "mesh_hash",
           "space_generator"]
