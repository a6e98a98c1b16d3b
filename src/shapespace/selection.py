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

import json
import shutil
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from shapespace.atomic import atomic_open, write_json, write_npz
from shapespace.errors import InputError
from shapespace.geometry import pairwise_correspondence_distance
from shapespace.projection import ProjectionConfig, project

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
    ident = {"format": CACHE_FORMAT, "version": 1, "generator": generator_id, "projection": asdict(cfg),
             "meshes": [m.source or m.name for m in meshes]}
    man_path = cache / "collection.json"
    if man_path.exists():
        old = json.loads(man_path.read_text())
        if old.get("format") != CACHE_FORMAT:
            raise InputError(man_path, "not a shapespace collection cache")
        for key in ("generator", "projection", "meshes"):
            if json.dumps(old.get(key), sort_keys=True) != json.dumps(ident[key], sort_keys=True):
                raise InputError(man_path, f"the cache was made with a different {key}; use another --out")
    else:
        write_json(man_path, ident)
    for p in generator.parameters():
        p.requires_grad_(False)
    part = cache / "projection.partial.npz"
    final = cache / "projection.npz"
    if not final.exists():
        done: dict[str, np.ndarray] = {}
        if part.exists():
            with np.load(part, allow_pickle=False) as d:
                done = {k: d[k] for k in d.files}
        start = int(done["fit"].shape[0]) if done else 0
        for s in tqdm(range(start, len(meshes), chunk), desc=f"projecting collection ({len(meshes)})",
                      disable=not progress):
            ms = meshes[s:s + chunk]
            # seed per chunk: a resumed run projects each chunk exactly as an uninterrupted one
            res = project(generator, [(m.vertices, m.faces) for m in ms],
                          ProjectionConfig(**{**asdict(cfg), "seed": cfg.seed + s}), progress=False)
            new = {"latents": res.latents.numpy(), "fit": res.fit}
            done = new if not done else {k: np.concatenate([done[k], new[k]]) for k in new}
            write_npz(part, **done)
        with torch.no_grad():
            z = torch.from_numpy(done["latents"]).to(generator.device)
            pts = torch.cat([generator(z[i:i + 64]).cpu() for i in range(0, len(z), 64)])
        dist = pairwise_correspondence_distance(pts.double(), reduction="mean").numpy()
        write_npz(final, distances=dist, **done)
        part.unlink(missing_ok=True)
    with np.load(final, allow_pickle=False) as d:
        out = {k: d[k] for k in d.files}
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
