"""A living space: landmarks added to or removed from a built space without a rebuild.

An update chooses what is kept (the landmarks that stay, in their order, then the added ones)
and runs the build's stage table (``space.build.STAGES``) over the new landmark set, through
the same runner a build uses, with the space before as each stage's prior (``space.reuse``):
every stage computes only what the change reaches and takes the rest as stored. The landmarks
that stay keep their 2D positions; added ones are placed by the embedding's triplet objective
with the old positions fixed (``landmarks.embedding.place_landmarks``); the Delaunay
triangulation keeps every old facet the change does not reach, and with it their FEM nodes,
Phi's values and cached clouds, bit for bit.

The stages run in ``.update/final/`` (a stage directory of its own: finished stages and chunks
survive a kill, and a rerun of the same request resumes them); an add checks the new meshes'
projection fits once that stage is done, before anything else runs. The result is committed at
once (``SpaceDir.commit_update``): before the commit the space is the old one. The manifest's
``history`` records each update.

Shapes: n landmarks after the update, m added.
"""

from __future__ import annotations

import logging
from dataclasses import replace
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from shapespace.errors import InputError
from shapespace.generators.base import Generator
from shapespace.meshes import Mesh
from shapespace.space.build import space_dir
from shapespace.space.reuse import Prior
from shapespace.space.space import Space
from shapespace.space.stages import STAGES, BuildInputs
from shapespace.space.storage.directory import SpaceDir
from shapespace.space.storage.inputs import check_meshes, generator_hash, landmark_record, mesh_hash
from shapespace.space.storage.manifest import LandmarkRecord, Manifest, UpdateRecord
from shapespace.space.storage.summary import SpaceSummary
from shapespace.store.atomic import write_json
from shapespace.store.files import read_json
from shapespace.store.stages import json_hash, run_stages

log = logging.getLogger(__name__)

#: a new mesh is refused when its projection fits worse than this many times the space's worst landmark
FIT_FACTOR = 2.0


def add_landmarks(path: str | Path, meshes: list[Mesh], generator: Generator, progress: bool = True,
                  max_fit: float | None = None) -> Manifest:
    """Add ``meshes`` (working frame, as ``load_meshes`` gives them) to the built space at
    ``path`` as landmarks; returns the new manifest. ``generator``: the one the space was built
    with (``space_generator``). A mesh already in the space (or given twice), a name the space
    has, or a mesh whose projection fit is above ``max_fit`` (default: ``FIT_FACTOR`` times the
    space's worst landmark fit) is refused with an InputError naming it."""
    if not meshes:
        raise InputError("meshes", "give at least one mesh to add")
    store = space_dir(path)
    with store.lock():
        store.finish_update()
        sp = _load(store, generator)
        have = set(sp.names)
        for m in meshes:
            if m.name in have:
                raise InputError(m.source or m.name, f"its name {m.name!r} is already a landmark of {store.path}")
        check_meshes(sp.meshes + list(meshes), at_least=4)
        key = json_hash({"op": "add", "base": store.hashes(sp.manifest), "meshes": [mesh_hash(m) for m in meshes],
                         "names": [m.name for m in meshes]})
        limit = FIT_FACTOR * float(sp.manifest.summary.projection.fit_max) if max_fit is None else float(max_fit)

        def check_fits(fits: np.ndarray) -> None:
            for m, fit in zip(meshes, fits):
                if not fit <= limit:
                    why = f"{FIT_FACTOR:g} times the space's worst landmark" if max_fit is None else "--max-fit"
                    raise InputError(m.source or m.name, f"projects badly into the space's generator (fit "
                                                         f"{fit:.4g} > {limit:.4g}, {why}); pass a larger --max-fit "
                                                         "to add it anyway")

        origin = np.concatenate([np.arange(len(sp.names)), -np.ones(len(meshes), dtype=np.int64)])
        return _update(store, sp, generator, key, origin, sp.meshes + list(meshes),
                       sp.manifest.landmarks + [landmark_record(m) for m in meshes], progress, check_fits,
                       op="add", names=tuple(m.name for m in meshes), sources=tuple(m.source for m in meshes))


def remove_landmarks(path: str | Path, names: list[str], generator: Generator, progress: bool = True) -> Manifest:
    """Remove the landmarks ``names`` (names, file names or indices) from the built space at
    ``path``; the others keep their positions. Returns the new manifest."""
    store = space_dir(path)
    with store.lock():
        store.finish_update()
        sp = _load(store, generator)
        drop = sorted({sp.landmark(k) for k in names})
        if not drop:
            raise InputError("names", "give at least one landmark to remove")
        keep = np.array([i for i in range(len(sp.names)) if i not in drop], dtype=np.int64)
        if len(keep) < 4:
            raise InputError(store.path, f"removing {len(drop)} of {len(sp.names)} landmarks would leave "
                                         f"{len(keep)}; a 2D space needs at least 4")
        key = json_hash({"op": "remove", "base": store.hashes(sp.manifest), "drop": [sp.names[i] for i in drop]})
        return _update(store, sp, generator, key, keep, [sp.meshes[i] for i in keep],
                       [sp.manifest.landmarks[i] for i in keep], progress, None,
                       op="remove", names=tuple(sp.names[i] for i in drop))


def _load(store: SpaceDir, generator: Generator) -> Space:
    sp = Space.load(store.path)  # finished and consistent, or an InputError saying what is wrong
    if generator_hash(generator) != sp.manifest.generator.hash:
        raise InputError("--generator", f"is not the generator {store.path} was built with (weights differ)")
    return sp


def _begin(store: SpaceDir, key: str) -> SpaceDir:
    """Start (or resume) the update ``key`` (an unfinished update of another request is
    dropped); returns the stage directory it runs in."""
    req = store.update_dir / "request.json"
    if req.exists() and (read_json(req) or {}).get("key") != key:
        log.info("%s: dropping an unfinished update of other landmarks", store.path)
        store.discard_update()
    staging = store.staging()
    staging.path.mkdir(parents=True, exist_ok=True)
    if not req.exists():
        write_json(req, {"key": key})
    staging.clean()
    return staging


def _update(store: SpaceDir, sp: Space, G: Generator, key: str, origin: np.ndarray, meshes: list[Mesh],
            landmarks: list[LandmarkRecord], progress: bool, check_fits, **record) -> Manifest:
    """Run the stage table over the new landmark set (``origin`` (n,): each one's index in
    ``sp``, -1: added) with ``sp`` as the prior, check the added meshes' fits once projected
    (``check_fits``), and commit. ``record``: the fields of the ``UpdateRecord`` known before."""
    staging = _begin(store, key)
    now = datetime.now(timezone.utc).isoformat(timespec="seconds")
    man = replace(sp.manifest, landmarks=landmarks, stages={}, summary=SpaceSummary(),
                  provenance={**sp.manifest.provenance, "updated": now})
    if staging.exists():  # resumed: the stages finished before the kill are kept (their hashes say so)
        done = staging.read_manifest()
        man.stages, man.summary = done.stages, done.summary
    prior = Prior(store, origin)
    inputs = BuildInputs(meshes, G, prior=prior)
    hashes = staging.hashes(man)
    cfg = sp.config.identity()  # as a build's stages see it: display settings at their defaults
    for p in G.parameters():
        p.requires_grad_(False)
    if check_fits is not None:
        man = run_stages(STAGES, staging, man, hashes, cfg, inputs, until="projection", progress=progress, update=True)
        check_fits(staging.load("projection")["fit"][prior.added])
    man = run_stages(STAGES, staging, man, hashes, cfg, inputs, progress=progress, update=True)
    edges = staging.load("embedding")["edges"]
    fresh = int((prior.edge_reuse(edges) < 0).sum())
    phi = man.summary.phi.update
    fit = tuple(float(v) for v in staging.load("projection")["fit"][prior.added]) if record["op"] == "add" else None
    rec = UpdateRecord(**record, fit=fit, at=now, seconds=round(sum(r.seconds or 0.0 for r in man.stages.values()), 2),
                       landmarks=len(landmarks), edges_new=fresh, edges_kept=int(len(edges) - fresh),
                       facets_solved=phi.facets_solved, facets_kept=phi.facets_kept)
    man = replace(man, history=[*sp.manifest.history, rec])
    store.commit_update(man)
    log.info("%s: %s %s; %d of %d facets solved, %d new edges", store.path, rec.op, ", ".join(rec.names),
             rec.facets_solved, rec.facets_solved + rec.facets_kept, fresh)
    return man


__all__ = ["FIT_FACTOR", "add_landmarks", "remove_landmarks"]
