"""A living space: landmarks added to or removed from a built space without a rebuild.

The landmarks that stay keep their 2D positions; new ones are placed by the embedding's
triplet objective with the old positions fixed (``landmarks.embedding.place_landmarks``).
The Delaunay triangulation of the new set keeps every old facet the change does not reach
(insertion and deletion are local), and everything that depends only on kept parts is reused
as stored:

  stage       reused                               computed
  projection  the old landmarks' latents           the new meshes' (the space's settings)
  distances   -                                    all (one decode of n latents)
  embedding   old positions                        new positions, the triangulation
  geodesics   every edge whose two ends stay       new edges only
  switch      the same edges' switch points        new edges only
  fem         -                                    all (a facet's mesh depends on its corners
                                                   and the kept element area only: kept facets
                                                   mesh bit for bit as before)
  phi         nodal latents of kept facets         facets whose boundary changed, solved alone
  cache       clouds and densities of kept nodes   the rest
              and elements

(The MLP Phi is one network over the whole space: with it every facet is solved again.)
The work goes in steps checkpointed under ``.update/`` and is committed at once
(``SpaceDir.commit_update``): a kill at any point resumes, and before the commit the space
is the old one. The manifest's ``history`` records each update.

Shapes: n landmarks after the update, m added, E edges, V FEM nodes, N generator points,
S latent shape.
"""

from __future__ import annotations

import copy
import logging
import resource
import time
from dataclasses import replace
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import torch
from scipy.spatial import ConvexHull

from shapespace.deform.switching import switch_points
from shapespace.errors import InputError
from shapespace.generators.base import Generator, decode
from shapespace.generators.metric import latent_metric
from shapespace.landmarks.distances import shape_distances
from shapespace.landmarks.embedding import (
    delaunay,
    knn_graph,
    knn_preservation,
    place_landmarks,
    triangle_edges,
    triangle_quality,
)
from shapespace.landmarks.geodesics import optimize_geodesics
from shapespace.landmarks.projection import project
from shapespace.mapping.dirichlet import cloud_energy, submesh
from shapespace.mapping.fem import FEMesh, element_area, element_count, harmonic_extension, triangulate
from shapespace.mapping.phi import barycentric_latents, boundary_values, coarse_config, fit_phi
from shapespace.meshes import Mesh
from shapespace.space.build import STAGE_NAMES, space_dir
from shapespace.space.space import Space
from shapespace.space.storage.directory import SpaceDir
from shapespace.space.storage.inputs import check_meshes, generator_hash, landmark_record, mesh_arrays, mesh_hash
from shapespace.space.storage.manifest import LandmarkRecord, Manifest, UpdateRecord
from shapespace.store.atomic import write_json, write_npz
from shapespace.store.files import file_sha256, load_npz, read_json, resumable_chunks
from shapespace.store.stages import StageRecord, json_hash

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
        old_meshes = sp.meshes
        have = set(sp.names)
        for m in meshes:
            if m.name in have:
                raise InputError(m.source or m.name, f"its name {m.name!r} is already a landmark of {store.path}")
        check_meshes(old_meshes + list(meshes), at_least=4)
        key = json_hash({"op": "add", "base": store.hashes(sp.manifest), "meshes": [mesh_hash(m) for m in meshes],
                         "names": [m.name for m in meshes]})
        _begin(store, key)
        cfg = sp.config
        # the new meshes' projection, under the space's settings (a checkpoint of its own)
        f = store.update_step("projection")
        t0 = time.time()
        if f.exists():
            pr = load_npz(f)
        else:
            r = project(generator, [(m.vertices, m.faces) for m in meshes], cfg.projection, progress=progress)
            pr = {"latents": r.latents.cpu().numpy(), "chamfer": r.chamfer, "fit": r.fit}
            write_npz(f, **pr)
        old_proj = store.arrays("projection")
        limit = FIT_FACTOR * float(old_proj["fit"].max()) if max_fit is None else float(max_fit)
        for m, fit in zip(meshes, pr["fit"]):
            if not fit <= limit:
                why = (f"{FIT_FACTOR:g} times the space's worst landmark" if max_fit is None else "--max-fit")
                raise InputError(m.source or m.name, f"projects badly into the space's generator (fit {fit:.4g} > "
                                                     f"{limit:.4g}, {why}); pass a larger --max-fit to add it anyway")
        proj = {k: np.concatenate([old_proj[k], pr[k]]) for k in ("latents", "chamfer", "fit")}
        seconds = {"projection": time.time() - t0}
        t0 = time.time()
        n0 = len(old_meshes)
        origin = np.concatenate([np.arange(n0), -np.ones(len(meshes), dtype=np.int64)])
        all_meshes = old_meshes + list(meshes)
        f = store.update_step("embedding")
        if f.exists():
            e = load_npz(f)
            dist = e.pop("distances")
            quality = read_json(store.update_dir / "embedding.json")
        else:
            dist = shape_distances(generator, torch.from_numpy(proj["latents"]).to(generator.device))
            emb = place_landmarks(dist, sp.positions, cfg.embedding, progress=progress)
            e = {"positions": emb.positions, "triangles": emb.triangles, "hull": emb.hull, "knn": emb.knn,
                 "edges": emb.edges}
            quality = emb.quality
            write_json(store.update_dir / "embedding.json", quality)
            write_npz(f, distances=dist, **e)
        seconds["embedding"] = time.time() - t0  # with the distances
        landmarks = sp.manifest.landmarks + [landmark_record(m) for m in meshes]
        record = {"op": "add", "names": tuple(m.name for m in meshes), "sources": tuple(m.source for m in meshes),
                  "fit": tuple(float(v) for v in pr["fit"])}
        return _apply(store, sp, generator, landmarks, all_meshes, origin, proj, dist, e, quality, record, progress,
                      seconds)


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
        _begin(store, key)
        old_proj = store.arrays("projection")
        proj = {k: old_proj[k][keep] for k in ("latents", "chamfer", "fit")}
        dist = store.arrays("distances")["distances"][np.ix_(keep, keep)]
        x = sp.positions[keep]
        tri = delaunay(x)
        knn = knn_graph(dist, min(sp.config.embedding.k, len(keep) - 1))
        e = {"positions": x, "triangles": tri, "hull": ConvexHull(x).vertices.astype(np.int64), "knn": knn,
             "edges": triangle_edges(tri)}
        quality = {**triangle_quality(x, tri), "knn_preserved": knn_preservation(x, knn)}
        landmarks = [sp.manifest.landmarks[i] for i in keep]
        record = {"op": "remove", "names": tuple(sp.names[i] for i in drop)}
        return _apply(store, sp, generator, landmarks, [sp.meshes[i] for i in keep], keep, proj, dist, e, quality,
                      record, progress, {})


# -- the shared part ----------------------------------------------------------------------------


def _load(store: SpaceDir, generator: Generator) -> Space:
    sp = Space.load(store.path)  # finished and consistent, or an InputError saying what is wrong
    if generator_hash(generator) != sp.manifest.generator.hash:
        raise InputError("--generator", f"is not the generator {store.path} was built with (weights differ)")
    return sp


def _begin(store: SpaceDir, key: str) -> None:
    """Start (or resume) the update ``key``: an unfinished update of another request is dropped."""
    req = store.update_dir / "request.json"
    if req.exists() and (read_json(req) or {}).get("key") != key:
        log.info("%s: dropping an unfinished update of other landmarks", store.path)
        store.discard_update()
    store.update_dir.mkdir(parents=True, exist_ok=True)
    if not req.exists():
        write_json(req, {"key": key})


def _node_index(nodes: np.ndarray) -> dict[bytes, int]:
    return {p.tobytes(): i for i, p in enumerate(np.ascontiguousarray(nodes, dtype=np.float64))}


def _apply(store: SpaceDir, sp: Space, G: Generator, landmarks: list[LandmarkRecord], meshes: list[Mesh],
           origin: np.ndarray, proj: dict, dist: np.ndarray, emb: dict, quality: dict, record: dict, progress: bool,
           seconds: dict[str, float]) -> Manifest:
    """Compute what the new landmark set needs beyond what ``sp`` stored, and commit it.
    record: the fields of its ``UpdateRecord`` the caller knows (op, names; an add's sources, fit);
    origin (n,): each new landmark's index in ``sp`` (-1: added); increasing where >= 0;
    seconds: what the caller spent on stages already (projection, embedding), filled in here."""
    t_start = time.time() - sum(seconds.values())
    cfg = sp.config.identity()  # as a build's stages see it: display settings at their defaults
    old = {s: store.arrays(s) for s in STAGE_NAMES}
    new_of_old = {int(o): i for i, o in enumerate(origin) if o >= 0}
    edges = emb["edges"]
    old_edge = {(new_of_old[int(a)], new_of_old[int(b)]): k for k, (a, b) in enumerate(old["embedding"]["edges"])
                if int(a) in new_of_old and int(b) in new_of_old}
    reuse = np.array([old_edge.get((int(i), int(j)), -1) for i, j in edges], dtype=np.int64)
    fresh = np.flatnonzero(reuse < 0)
    latents = torch.from_numpy(proj["latents"])

    # geodesics of the new edges (chunks survive a kill)
    t0 = time.time()
    gcfg = cfg.geodesics
    z = latents.to(G.device)
    ends = np.unique(edges[fresh]) if len(fresh) else np.zeros(0, np.int64)
    M = None
    if len(fresh) and gcfg.method == "lbfgs" and gcfg.metric_damping > 0 and z.dim() == 2:
        Me = latent_metric(G, z[torch.from_numpy(ends)])  # only where a new edge ends
        M = torch.zeros((len(z),) + tuple(Me.shape[1:]), dtype=Me.dtype, device=Me.device)
        M[torch.from_numpy(ends).to(Me.device)] = Me

    def geo_chunk(s: int, e: int) -> dict[str, np.ndarray]:
        ed = edges[fresh[s:e]]
        r = optimize_geodesics(G, z[ed[:, 0]], z[ed[:, 1]], gcfg, progress=False,
                               metrics=None if M is None else (M[ed[:, 0]], M[ed[:, 1]]))
        return {"nodes": r.nodes.cpu().numpy(), "energy": r.energy, "linear_energy": r.linear_energy}

    geo_old = old["geodesics"]
    geo = _merge(reuse, fresh, geo_old, ("nodes", "energy", "linear_energy"),
                 resumable_chunks(store.update_dir / "geodesics.partial.npz", len(fresh), cfg.geodesic_chunk, geo_chunk,
                                  "geodesics (new edges)", progress, unit="edge") if len(fresh) else None)
    seconds["geodesics"] = time.time() - t0

    # switch points of the new edges
    t0 = time.time()
    sw_old = old["switch"]
    if cfg.remap:
        def sw_chunk(s: int, e: int) -> dict[str, np.ndarray]:
            sel = fresh[s:e]
            return switch_points(meshes, edges[sel], torch.from_numpy(geo["nodes"][sel]), G, cfg.switch, cfg.flow,
                                 progress=False)

        new_sw = resumable_chunks(store.update_dir / "switch.partial.npz", len(fresh), 1, sw_chunk,
                                  "switch points (new edges)", progress, unit="edge") if len(fresh) else None
        sw = _merge(reuse, fresh, sw_old, ("t_star", "d_star", "d_half", "nodes"), new_sw)
        at_end = (sw["t_star"] <= cfg.switch.t_min + 1e-9) | (sw["t_star"] >= cfg.switch.t_max - 1e-9)
        sw_summary = {"remap": True, "t_star_mean": float(np.mean(sw["t_star"])), "at_range_end": int(at_end.sum())}
    else:
        sw = {"t_star": np.full(len(edges), 0.5), "nodes": geo["nodes"]}
        sw_summary = {"remap": False}
    seconds["switch"] = time.time() - t0

    # the FEM at the space's element size: kept facets mesh as before
    t0 = time.time()
    old_fem = FEMesh.from_arrays(old["fem"])
    area = float(old["fem"]["element_area"]) if "element_area" in old["fem"] else \
        element_area(sp.positions, sp.triangles, cfg.fem)
    positions, triangles = emb["positions"], emb["triangles"]
    fem = triangulate(positions, triangles, cfg.fem, area=area)
    seconds["fem"] = time.time() - t0

    # which facets are kept, and where their nodes and elements were
    old_facet = {frozenset(new_of_old.get(int(v), -1 - k) for k, v in enumerate(t)): f
                 for f, t in enumerate(old["embedding"]["triangles"])}
    kept_of = np.array([old_facet.get(frozenset(int(v) for v in t), -1) for t in triangles], dtype=np.int64)
    if cfg.phi.method == "mlp":  # one network over the whole space: nothing of it is local
        kept_of[:] = -1
    oi = _node_index(old_fem.nodes)
    match = np.array([oi.get(p.tobytes(), -1) for p in np.ascontiguousarray(fem.nodes)], dtype=np.int64)
    for f in np.flatnonzero(kept_of >= 0):  # a kept facet whose nodes moved (cannot happen) is solved again
        if (match[np.unique(fem.elements[fem.facet == f])] < 0).any():
            kept_of[f] = -1
    touched = np.flatnonzero(kept_of < 0)
    kept_el = kept_of[fem.facet] >= 0
    kept_nodes = np.unique(fem.elements[kept_el]) if kept_el.any() else np.zeros(0, np.int64)

    # Phi on the touched facets alone, then the kept facets' stored values over them
    t0 = time.time()
    sw_nodes = torch.from_numpy(sw["nodes"])
    bnd = boundary_values(fem, latents, sw_nodes)
    f = store.update_step("phi")
    phi_summary: dict = {"method": cfg.phi.method}
    if len(touched) and f.exists():
        ph = load_npz(f)
        sub_nodes, z_sub, hist = ph["nodes"], torch.from_numpy(ph["latents"]), ph["history"]
        phi_summary.update(read_json(store.update_dir / "phi.json"))
    elif len(touched):
        sub = triangulate(positions, triangles[touched], cfg.fem, area=area)
        eidx = {(int(a), int(b)): k for k, (a, b) in enumerate(edges)}
        sub_edge = np.array([eidx[(int(a), int(b))] for a, b in sub.edges], dtype=np.int64)
        pcfg = cfg.phi
        # the coarse level as the whole space would mesh it (its area over coarse_elements)
        coarse = 0 < pcfg.coarse_elements < len(fem.elements)
        if not coarse:
            pcfg = replace(pcfg, coarse_elements=0)
        r = fit_phi(G, sub, positions, triangles[touched], latents, sw_nodes[torch.from_numpy(sub_edge)], pcfg, cfg.fem,
                    progress=progress,
                    coarse_area=area * element_count(len(triangles), cfg.fem)
                    / element_count(len(triangles), coarse_config(cfg.fem, pcfg)) if coarse else None)
        ni = _node_index(fem.nodes)
        sub_nodes = np.array([ni[p.tobytes()] for p in np.ascontiguousarray(sub.nodes)], dtype=np.int64)
        z_sub = r.latents.float()
        hist = np.array([(i, h[1]) for i, h in enumerate(r.history)], dtype=np.float64).reshape(-1, 2)
        phi_summary.update({"levels": r.convergence, "seconds": round(r.seconds, 2)})
        write_json(store.update_dir / "phi.json", {k: v for k, v in phi_summary.items() if k != "method"})
        write_npz(f, nodes=sub_nodes, latents=z_sub.numpy(), history=hist)
    else:
        sub_nodes, z_sub, hist = np.zeros(0, np.int64), None, np.zeros((0, 2))
    phi_summary["update"] = {"facets_solved": int(len(touched)), "facets_kept": int(len(triangles) - len(touched))}
    S = tuple(latents.shape[1:])
    phi = bnd.float().clone()
    base = barycentric_latents(fem, positions, triangles, latents).float()
    harm = torch.from_numpy(harmonic_extension(fem, bnd.numpy()).astype(np.float32))
    if z_sub is not None:
        phi[torch.from_numpy(sub_nodes)] = z_sub.view(len(sub_nodes), *S)
    old_phi = old["phi"]
    if len(kept_nodes):
        src = torch.from_numpy(match[kept_nodes])
        dst = torch.from_numpy(kept_nodes)
        phi[dst] = torch.from_numpy(old_phi["latents"])[src]
        base[dst] = torch.from_numpy(old_phi["baseline"])[src]
        if "harmonic" in old_phi:
            harm[dst] = torch.from_numpy(old_phi["harmonic"])[src]
    seconds["phi"] = time.time() - t0

    # the cache: stored clouds wherever a node kept its place and its latent
    t0 = time.time()
    oc = old["cache"]
    same = np.zeros(fem.n_nodes, dtype=bool)
    hit = np.flatnonzero(match >= 0)
    same[hit] = np.all(phi[torch.from_numpy(hit)].numpy().reshape(len(hit), -1)
                       == old_phi["latents"][match[hit]].reshape(len(hit), -1), axis=1)
    clouds = np.empty((fem.n_nodes,) + oc["clouds"].shape[1:], dtype=np.float32)
    clouds[same] = oc["clouds"][match[same]]
    rest = np.flatnonzero(~same)
    with torch.no_grad():
        if len(rest):
            clouds[rest] = decode(G, phi[torch.from_numpy(rest)], 16).cpu().float().numpy()
    cache = _densities(fem, old_fem, oc, kept_el, match, clouds, G, base, harm, "harmonic_density" in oc)
    e_phi = float((cache["density"] * fem.area).sum())
    e_base = float((cache["baseline_density"] * fem.area).sum())
    cache_summary = {"energy": e_phi, "baseline_energy": e_base, "energy_ratio": e_phi / max(e_base, 1e-30)}
    if "harmonic_density" in cache:
        e_h = float((cache["harmonic_density"] * fem.area).sum())
        cache_summary.update({"harmonic_energy": e_h, "harmonic_ratio": e_h / max(e_base, 1e-30)})
    seconds["cache"] = time.time() - t0

    ratio = geo["energy"] / np.maximum(geo["linear_energy"], 1e-30)
    arrays = {
        "meshes": mesh_arrays(meshes),
        "projection": proj,
        "distances": {"distances": dist},
        "embedding": {k: emb[k] for k in ("positions", "triangles", "hull", "knn", "edges")},
        "geodesics": {"edges": edges, **geo},
        "switch": sw,
        "fem": {**fem.to_arrays(), "element_area": np.float64(area)},
        "phi": {"latents": phi.numpy(), "history": hist, "baseline": base.numpy(), "harmonic": harm.numpy()},
        "cache": cache,
    }
    summary = copy.deepcopy(sp.manifest.summary)
    summary.update({
        "projection": {"fit_mean": float(proj["fit"].mean()), "fit_max": float(proj["fit"].max()),
                       "fit": {lm.name: float(v) for lm, v in zip(landmarks, proj["fit"])}},
        "embedding": quality,
        "geodesics": {"edges": int(len(edges)), "ratio_mean": float(ratio.mean()), "ratio_min": float(ratio.min()),
                      "ratio_max": float(ratio.max())},
        "switch": sw_summary,
        "fem": {"nodes": fem.n_nodes, "elements": int(len(fem.elements)), "boundary_nodes": int(fem.boundary.sum()),
                "element_area": area},
        "phi": phi_summary,
        "cache": cache_summary,
    })
    now = datetime.now(timezone.utc).isoformat(timespec="seconds")
    rec = UpdateRecord(**record, at=now, seconds=round(time.time() - t_start, 2), landmarks=len(landmarks),
                       edges_new=int(len(fresh)), edges_kept=int(len(edges) - len(fresh)),
                       facets_solved=int(len(touched)), facets_kept=int(len(triangles) - len(touched)))
    man = replace(sp.manifest, landmarks=landmarks, summary=summary, provenance={**sp.manifest.provenance, "updated": now},
                  stages={}, history=[*sp.manifest.history, rec])
    hashes = store.hashes(man)
    peak = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)
    for name in STAGE_NAMES:
        write_npz(store.final_file(name), **arrays[name])
        man.stages[name] = StageRecord(hashes[name], round(seconds.get(name, 0.0), 2), now,
                                       file_sha256(store.final_file(name)), peak, update=True)
    store.commit_update(man)
    log.info("%s: %s %s; %d of %d facets solved, %d new edges", store.path, rec.op, ", ".join(rec.names),
             len(touched), len(triangles), len(fresh))
    return man


def _merge(reuse: np.ndarray, fresh: np.ndarray, old: dict, keys: tuple[str, ...], new: dict | None) -> dict:
    """Per-edge arrays (E, ...) from the old edges' (``reuse`` >= 0) and the new ones' (``fresh``)."""
    out = {}
    for k in keys:
        a = np.empty((len(reuse),) + old[k].shape[1:], dtype=old[k].dtype)
        kept = reuse >= 0
        a[kept] = old[k][reuse[kept]]
        if new is not None:
            a[fresh] = new[k]
        out[k] = a
    return out


def _densities(fem: FEMesh, old_fem: FEMesh, oc: dict, kept_el: np.ndarray, match: np.ndarray, clouds: np.ndarray,
               G: Generator, base: torch.Tensor, harm: torch.Tensor, with_harmonic: bool) -> dict:
    """The cache's per-element energy densities: kept elements' as stored, the others' from
    their nodes' clouds (the baseline's and the harmonic extension's decoded at those nodes)."""
    el_key = {tuple(sorted(t)): k for k, t in enumerate(old_fem.elements.tolist())}
    kept = np.flatnonzero(kept_el)
    src = np.array([el_key.get(tuple(sorted(match[fem.elements[e]].tolist())), -1) for e in kept], dtype=np.int64)
    kept, src = kept[src >= 0], src[src >= 0]
    rest = np.setdiff1d(np.arange(len(fem.elements)), kept)
    sub, used = submesh(fem, rest)
    out = {"clouds": clouds}
    names = [("density", None), ("baseline_density", base)] + ([("harmonic_density", harm)] if with_harmonic else [])
    for name, lat in names:
        d = np.empty(len(fem.elements))
        d[kept] = oc[name][src]
        if len(rest):
            if lat is None:
                c = clouds[used]
            else:
                with torch.no_grad():
                    c = decode(G, lat[torch.from_numpy(used)], 16).cpu().float().numpy()
            d[rest] = cloud_energy(sub, c)
        out[name] = d
    return out


__all__ = ["FIT_FACTOR", "add_landmarks", "remove_landmarks"]
