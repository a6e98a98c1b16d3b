"""Choosing landmarks from a large collection (paper supplement A.8).

The paper populates its spaces with a semi-random retrieval routine: start from a few
hand-picked shapes, then repeatedly pick a shape already chosen, retrieve the K collection
shapes most similar to it (dense-correspondence distance between the projections), and sample
one of them through a similarity-weighted softmax with temperature gamma. Low temperatures
follow the nearest shapes closely; high ones wander further (uniform over the K as gamma grows).

``project_collection`` projects a collection once, in resumable chunks, into a cache
directory: it streams the files (one chunk of meshes in memory), skips what cannot be used
(``skipped.json`` says why) and can run its chunks on Ray (``executor``). Collections are
projected with the amortised path (``ProjectionConfig.amortised``: encoder + a few steps) when
the generator has an encoder; ``select_landmarks`` runs the routine on the distance matrix.

Shapes: M collection meshes (U of them usable), D (U, U) distances, n selected.
"""

from __future__ import annotations

import shutil
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import torch

from shapespace.errors import InputError
from shapespace.landmarks.collection import IngestConfig, collection_name, read_mesh
from shapespace.landmarks.distances import shape_distances
from shapespace.landmarks.projection import ProjectionConfig, project
from shapespace.meshes.mesh import Mesh
from shapespace.store.atomic import atomic_open, write_json, write_npz
from shapespace.store.files import load_npz, open_manifest, resumable_chunks

CACHE_FORMAT = "shapespace-collection"
CACHE_VERSION = 2


def _project_chunk(generator, items: list, ingest: IngestConfig, cfg: ProjectionConfig, seed: int,
                   latent_shape: tuple[int, ...]) -> dict[str, np.ndarray]:
    """Load ``items`` (paths, or Mesh objects), project the usable ones together -> latents
    (k, *S) and fit (k,) (NaN where skipped), reason (k,) ("" where used)."""
    meshes, reasons = [], []
    for it in items:
        try:
            meshes.append(it if isinstance(it, Mesh) else read_mesh(it, ingest))
            reasons.append("")
        except InputError as e:
            meshes.append(None)
            reasons.append(e.problem)
    ok = [i for i, m in enumerate(meshes) if m is not None]
    latents = np.full((len(items), *latent_shape), np.nan, dtype=np.float32)
    fit = np.full(len(items), np.nan)
    if ok:
        # seed per chunk: a resumed run projects each chunk exactly as an uninterrupted one
        res = project(generator, [(meshes[i].vertices, meshes[i].faces) for i in ok], replace(cfg, seed=seed),
                      progress=False)
        latents[ok] = res.latents.numpy()
        fit[ok] = res.fit
    return {"latents": latents, "fit": fit, "reason": np.array(reasons, dtype=str).astype("<U200")}


def project_collection(items, generator, cache: str | Path, config: ProjectionConfig | None = None,
                       chunk: int = 32, generator_id: str = "generator", progress: bool = True,
                       ingest: IngestConfig | None = None, executor=None) -> dict:
    """Project every mesh of a collection into ``cache``, ``chunk`` at a time.

    ``items``: mesh file paths (read a chunk at a time with ``collection.read_mesh``; those that
    cannot be used are skipped, with the reason in ``cache/skipped.json``) or ``Mesh`` objects.
    ``executor``: where the chunks run (``store.executors``; default this process).
    Returns {"names", "sources" (U), "latents" (U, *latent_shape), "fit" (U,), "distances"
    (U, U), "index" (U,) positions in ``items``, "skipped" [{"source", "reason"}]} over the U
    usable meshes. Finished chunks are kept across kills; a cache made for other meshes or
    settings is an error.
    """
    cfg = config or ProjectionConfig()
    ingest = ingest or IngestConfig()
    cache = Path(cache)
    cache.mkdir(parents=True, exist_ok=True)
    sources = [str(it.source or it.name) if isinstance(it, Mesh) else str(it) for it in items]
    ident = {"generator": generator_id, "projection": asdict(cfg), "ingest": asdict(ingest), "chunk": int(chunk),
             "meshes": sources}
    man_path = cache / "collection.json"
    if open_manifest(man_path, CACHE_FORMAT, CACHE_VERSION, ident, "collection cache") is None:
        write_json(man_path, {"format": CACHE_FORMAT, "version": CACHE_VERSION, **ident})
    for p in generator.parameters():
        p.requires_grad_(False)
    part = cache / "projection.partial.npz"
    final = cache / "projection.npz"
    if not final.exists():
        shape = tuple(generator.latent_shape)
        if cfg.latent_mode == "per_point":
            shape = (generator.n_points, *shape[-1:])

        def chunk_of(s: int, e: int) -> dict[str, np.ndarray]:
            return _project_chunk(generator, items[s:e], ingest, cfg, cfg.seed + s, shape)

        done = resumable_chunks(part, len(items), chunk, chunk_of, f"projecting collection ({len(items)})", progress,
                                executor=executor, unit="mesh")
        ok = np.flatnonzero(done["reason"] == "")
        if len(ok) == 0:
            raise InputError(cache.parent if cache.name == "cache" else cache, "no usable mesh in the collection")
        dist = shape_distances(generator, torch.from_numpy(done["latents"][ok]).to(generator.device))
        write_json(cache / "skipped.json", [{"source": sources[i], "reason": str(done["reason"][i])}
                                            for i in np.flatnonzero(done["reason"] != "")])
        write_npz(final, distances=dist, index=ok, latents=done["latents"][ok], fit=done["fit"][ok],
                  reason=done["reason"])
        part.unlink(missing_ok=True)
    out = load_npz(final)
    idx = out["index"]
    out["sources"] = [sources[i] for i in idx]
    out["names"] = [items[i].name if isinstance(items[i], Mesh) else collection_name(sources[i]) for i in idx]
    reasons = out.pop("reason")
    out["skipped"] = [{"source": sources[i], "reason": str(reasons[i])} for i in np.flatnonzero(reasons != "")]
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
        dst = mdir / f"{rank:04d}_{collection['names'][i]}{src.suffix.lower()}"  # ShapeNet: the model id
        with open(src, "rb") as fi, atomic_open(dst, "wb") as fo:
            shutil.copyfileobj(fi, fo)
        entries.append({"rank": rank, "index": int(i), "name": collection["names"][i], "source": str(src),
                        "file": dst.name, "fit": float(collection["fit"][i])})
    write_json(out / "selection.json", {"settings": settings, "selected": entries, "time": time.time()})
    return mdir
