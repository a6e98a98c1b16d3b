"""Choosing landmarks from a large collection (paper supplement A.8).

The paper populates its spaces with a semi-random retrieval routine: start from a few
hand-picked shapes, then repeatedly pick a shape already chosen, retrieve the K collection
shapes most similar to it (dense-correspondence distance between the projections), and sample
one of them through a similarity-weighted softmax with temperature gamma. Low temperatures
follow the nearest shapes closely; high ones wander further (uniform over the K as gamma grows).

``project_collection`` projects a collection once, in resumable chunks, into a cache
directory; ``select_landmarks`` runs the routine on the resulting distance matrix.

Shapes: M collection meshes, D (M, M) distances, n selected.
"""

from __future__ import annotations

import shutil
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from shapespace.landmarks.distances import shape_distances
from shapespace.landmarks.projection import ProjectionConfig, project
from shapespace.store.atomic import atomic_open, write_json, write_npz
from shapespace.store.files import load_npz, open_manifest, resumable_chunks

CACHE_FORMAT = "shapespace-collection"


def project_collection(meshes, generator, cache: str | Path, config: ProjectionConfig | None = None,
                       chunk: int = 32, generator_id: str = "generator", progress: bool = True) -> dict:
    """Project every mesh of a collection (``Mesh`` list) into ``cache``, ``chunk`` at a time.

    Returns {"names", "sources", "latents" (M, *latent_shape), "fit" (M,), "distances" (M, M)}.
    Finished chunks are kept across kills; a cache made for other meshes or settings is an error.
    """
    cfg = config or ProjectionConfig()
    cache = Path(cache)
    cache.mkdir(parents=True, exist_ok=True)
    ident = {"generator": generator_id, "projection": asdict(cfg), "meshes": [m.source or m.name for m in meshes]}
    man_path = cache / "collection.json"
    if open_manifest(man_path, CACHE_FORMAT, 1, ident, "collection cache") is None:
        write_json(man_path, {"format": CACHE_FORMAT, "version": 1, **ident})
    for p in generator.parameters():
        p.requires_grad_(False)
    part = cache / "projection.partial.npz"
    final = cache / "projection.npz"
    if not final.exists():
        def chunk_of(s: int, e: int) -> dict[str, np.ndarray]:
            # seed per chunk: a resumed run projects each chunk exactly as an uninterrupted one
            res = project(generator, [(m.vertices, m.faces) for m in meshes[s:e]],
                          ProjectionConfig(**{**asdict(cfg), "seed": cfg.seed + s}), progress=False)
            return {"latents": res.latents.numpy(), "fit": res.fit}

        done = resumable_chunks(part, len(meshes), chunk, chunk_of,
                                f"projecting collection ({len(meshes)})", progress)
        dist = shape_distances(generator, torch.from_numpy(done["latents"]))
        write_npz(final, distances=dist, **done)
        part.unlink(missing_ok=True)
    out = load_npz(final)
    out["names"] = [m.name for m in meshes]
    out["sources"] = [m.source for m in meshes]
    return out


def select_landmarks(distances: np.ndarray, start: list[int], n: int, k: int = 200,
                     temperature: float = 1.0, seed: int = 0) -> list[int]:
    """The paper's retrieval routine on (M, M) distances -> n indices (``start`` first).

    Each step picks a uniformly random already-selected shape, takes the ``k`` nearest
    not-yet-selected shapes to it, and samples one with probability proportional to
    exp(-d / (temperature * s)), s the median of those k distances (so gamma is unit-free).
    """
    d = np.asarray(distances, dtype=np.float64)
    M = d.shape[0]
    if d.shape != (M, M):
        raise ValueError(f"distances must be square, got {d.shape}")
    if not start:
        raise ValueError("need at least one start shape")
    if len(set(start)) != len(start) or min(start) < 0 or max(start) >= M:
        raise ValueError("start indices must be distinct and within the collection")
    if n > M:
        raise ValueError(f"cannot select {n} shapes from a collection of {M}")
    if temperature <= 0 or k < 1:
        raise ValueError("need temperature > 0 and k >= 1")
    rng = np.random.default_rng(seed)
    chosen = list(start)
    taken = np.zeros(M, dtype=bool)
    taken[chosen] = True
    while len(chosen) < n:
        anchor = chosen[rng.integers(len(chosen))]
        cand = np.flatnonzero(~taken)
        near = cand[np.argsort(d[anchor, cand], kind="stable")[:k]]
        dn = d[anchor, near]
        scale = max(float(np.median(dn)), 1e-12)
        logits = -dn / (temperature * scale)
        p = np.exp(logits - logits.max())
        pick = int(rng.choice(near, p=p / p.sum()))
        chosen.append(pick)
        taken[pick] = True
    return chosen


def write_selection(out: str | Path, collection: dict, chosen: list[int], settings: dict) -> Path:
    """Copy the chosen meshes to ``out/meshes/`` (in selection order) and write
    ``out/selection.json``; returns the meshes folder, ready for ``shapespace landmarks``."""
    out = Path(out)
    mdir = out / "meshes"
    mdir.mkdir(parents=True, exist_ok=True)
    entries = []
    for rank, i in enumerate(chosen):
        src = Path(collection["sources"][i])
        dst = mdir / f"{rank:04d}_{src.name}"
        with open(src, "rb") as fi, atomic_open(dst, "wb") as fo:
            shutil.copyfileobj(fi, fo)
        entries.append({"rank": rank, "index": int(i), "name": collection["names"][i], "source": str(src),
                        "file": dst.name, "fit": float(collection["fit"][i])})
    write_json(out / "selection.json", {"settings": settings, "selected": entries, "time": time.time()})
    return mdir
