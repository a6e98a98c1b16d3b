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

import json
import shutil
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import torch

from shapespace.errors import InputError
from shapespace.landmarks.collection import IngestConfig, check_forward, collection_name, read_mesh
from shapespace.landmarks.distances import shape_distances
from shapespace.landmarks.projection import ProjectionConfig, project
from shapespace.meshes.mesh import Mesh, axes_of
from shapespace.meshes.orient import oriented_bytes
from shapespace.store.atomic import atomic_open, write_bytes, write_json, write_npz
from shapespace.store.files import load_npz, open_manifest, read_text_file, resumable_chunks

CACHE_FORMAT = "shapespace-collection"
CACHE_VERSION = 2


def _project_chunk(generator, items: list, ingest: IngestConfig, cfg: ProjectionConfig, seed: int,
                   latent_shape: tuple[int, ...]) -> dict[str, np.ndarray]:
    """Load ``items`` (paths, (path, forward) pairs, or Mesh objects), project the usable ones
    together -> latents (k, *S) and fit (k,) (NaN where skipped), reason (k,) ("" where used)."""
    meshes, reasons = [], []
    for it in items:
        try:
            if isinstance(it, Mesh):
                meshes.append(it)
            else:
                path, forward = it if isinstance(it, tuple) else (it, None)
                meshes.append(read_mesh(path, ingest, forward=forward))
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
    cannot be used are skipped, with the reason in ``cache/skipped.json``), ``(path, forward)``
    pairs (``collection.find_mesh_inputs``: a file with its own forward axis, which overrides
    ``ingest.forward``) or ``Mesh`` objects. The cache records every file's axes (``ingest``, and
    ``forwards`` where a file's own differs), so other orientations never reuse its latents.
    ``executor``: where the chunks run (``store.executors``; default this process).
    Returns {"names", "sources" (U), "latents" (U, *latent_shape), "fit" (U,), "distances"
    (U, U), "index" (U,) positions in ``items``, "up" and "forward" (U,) the axes each mesh was
    read with, "skipped" [{"source", "reason"}]} over the U usable
    meshes. Finished chunks are kept across kills; a cache made for other meshes or
    settings is an error.
    """
    cfg = config or ProjectionConfig()
    ingest = ingest or IngestConfig()
    cache = Path(cache)
    cache.mkdir(parents=True, exist_ok=True)
    items = [(str(it[0]), check_forward(it[1], it[0])) if isinstance(it, tuple) else it for it in items]
    sources = [str(it.source or it.name) if isinstance(it, Mesh) else str(it[0] if isinstance(it, tuple) else it)
               for it in items]
    forwards = [it[1] if isinstance(it, tuple) else ingest.forward for it in items]
    ident = {"generator": generator_id, "projection": asdict(cfg), "ingest": asdict(ingest), "chunk": int(chunk),
             "meshes": sources,
             # null unless a file has its own axis: a cache written before per-file axes still matches
             "forwards": forwards if any(f != ingest.forward for f in forwards) else None}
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
    # the axes each mesh was read with (a Mesh given: those of its normalization), for write_selection
    axes = [(axes_of(it.normalization.rotation) or ("y", "-z")) if isinstance(it, Mesh) else (ingest.up, forwards[i])
            for i, it in enumerate(items)]
    out["up"], out["forward"] = [axes[i][0] for i in idx], [axes[i][1] for i in idx]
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
    """Copy the chosen meshes to ``out/meshes/`` (in selection order), write their collection
    latents (n, *S) to ``out/selection.npz`` and ``out/selection.json``; returns the meshes
    folder, ready for ``shapespace build`` (which starts its projection from those latents:
    ``selection_starts``). A mesh read with other axes than the working frame's
    (``collection["up"]`` / ``["forward"]``) is written turned into them (``meshes.orient``), so
    the folder is built with no --up/--forward; its entry in ``selection.json`` keeps the axes
    it came with."""
    out = Path(out)
    mdir = out / "meshes"
    mdir.mkdir(parents=True, exist_ok=True)
    entries = []
    for rank, i in enumerate(chosen):
        src = Path(collection["sources"][i])
        dst = mdir / f"{rank:04d}_{collection['names'][i]}{src.suffix.lower()}"  # ShapeNet: the model id
        up = collection["up"][i] if "up" in collection else "y"
        forward = collection["forward"][i] if "forward" in collection else "-z"
        if (up, forward) == ("y", "-z"):
            with open(src, "rb") as fi, atomic_open(dst, "wb") as fo:
                shutil.copyfileobj(fi, fo)
        else:  # turned to the working frame's axes: the folder is built with no --up/--forward
            write_bytes(dst, oriented_bytes(src, up, forward))
        entries.append({"rank": rank, "index": int(i), "name": collection["names"][i], "source": str(src),
                        "file": dst.name, "fit": float(collection["fit"][i]), "up": up, "forward": forward})
    write_npz(out / "selection.npz", latents=np.asarray(collection["latents"])[chosen].astype(np.float32))
    write_json(out / "selection.json", {"settings": settings, "selected": entries, "time": time.time()})
    return mdir


def selection_starts(sources: list[str], generator_hash: str) -> np.ndarray | None:
    """(n, *S) the collection latent of each mesh file in ``sources`` when every one is a mesh
    of a ``select`` output (``DIR/meshes/<file>`` beside ``DIR/selection.json`` and
    ``DIR/selection.npz``) projected with the generator of weights hash ``generator_hash``;
    None otherwise (then the build projects from scratch)."""
    rows, loaded = [], {}
    for src in sources:
        f = Path(src).resolve()  # a folder of links to a selection's meshes (bench_build) counts
        top = f.parent.parent
        if f.parent.name != "meshes":
            return None
        if top not in loaded:
            try:
                sel = json.loads(read_text_file(top / "selection.json"))
                lat = load_npz(top / "selection.npz")["latents"]
            except (OSError, ValueError, KeyError, InputError):
                return None
            if not isinstance(sel, dict) or sel.get("settings", {}).get("generator_hash") != generator_hash:
                return None
            files = {e.get("file"): e.get("rank") for e in sel.get("selected", []) if isinstance(e, dict)}
            loaded[top] = (files, lat)
        files, lat = loaded[top]
        rank = files.get(f.name)
        if not isinstance(rank, int) or not 0 <= rank < len(lat) or not np.isfinite(lat[rank]).all():
            return None
        rows.append(lat[rank])
    return np.stack(rows) if rows else None
