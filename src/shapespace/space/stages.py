"""The paper's pipeline as a table of resumable stages (``store.stages``): each stage's
function, and the table (``STAGES``) that ``space.build`` runs for a build and ``space.update``
for landmarks added or removed (the same functions, each reusing what its prior holds:
``space.reuse``).

  stage       reads                        settings                      result
  meshes      (the landmark meshes)        -                             meshes in their file frames
  projection  meshes                       projection, projection_chunk  latents (n, *S), fit (n,)
  distances   projection                   -                             (n, n) shape distances
  embedding   distances                    embedding                     2D positions, facets, edges
  geodesics   embedding, projection        geodesics, geodesic_chunk     edge polylines (E, K+1, *S)
  switch      geodesics, meshes            switch, remap, flow           switch points, remapped edges
  fem         embedding                    fem                           the FEM triangulation
  phi         fem, embedding, projection,  phi, fem                      nodal latents of Phi (V, *S),
              switch                                                     the baseline's, the harmonic's
  cache       phi, fem                     -                             G at every node (V, N, 3),
                                                                         energy densities

(paper sections 4-5, supplement A). Projection and geodesics run in chunks that survive a kill.

Shapes: n landmarks, E edges, K+1 polyline nodes, V FEM nodes, N generator points, S latent shape.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import torch

from shapespace.deform.switching import switch_points
from shapespace.generators.base import Generator
from shapespace.generators.metric import latent_metric
from shapespace.landmarks.distances import shape_distances
from shapespace.landmarks.embedding import embed_landmarks, place_landmarks
from shapespace.landmarks.geodesics import optimize_geodesics
from shapespace.landmarks.projection import project
from shapespace.mapping.dirichlet import cloud_energy, decode_on, submesh
from shapespace.mapping.fem import FEMesh, element_area, harmonic_extension, min_facet_free_nodes, triangulate
from shapespace.mapping.phi import PhiResult, WholeSpace, barycentric_latents, boundary_values, fit_phi
from shapespace.meshes import Mesh
from shapespace.space.reuse import Prior, merge_rows
from shapespace.space.storage.inputs import mesh_arrays
from shapespace.space.storage.summary import (
    CacheSummary,
    EmbeddingSummary,
    FEMSummary,
    GeodesicsSummary,
    PhiLevel,
    PhiSummary,
    PhiUpdate,
    ProjectionSummary,
    SwitchSummary,
)
from shapespace.store.executors import Executor
from shapespace.store.stages import Stage, StageResult, StageRun, StageTable


@dataclass
class BuildInputs:
    """What every stage function may use besides its declared reads and settings."""

    meshes: list[Mesh]
    generator: Generator
    executor: Executor | None = None  # where chunked stages run (``store.executors``); None: here
    #: (n, C) the latent each landmark's projection starts from (a ``select`` output's); None: from scratch
    starts: np.ndarray | None = None
    #: the space these stages replace (landmarks added or removed, ``space.update``): what each
    #: stage may keep of it (``space.reuse``); None: a build, everything computed
    prior: Prior | None = None


# -- the stages ---------------------------------------------------------------------------------
# Each computes what its prior (if any) does not hold, and takes the rest from it.


def _meshes(run: StageRun) -> StageResult:
    return mesh_arrays(run.inputs.meshes), None


def _projection(run: StageRun) -> StageResult:
    meshes, G, prior = run.inputs.meshes, run.inputs.generator, run.inputs.prior
    cfg = run.config("projection")
    progress = run.progress and run.inputs.executor is None  # a closure over ``run`` could not travel to Ray
    starts = run.inputs.starts
    todo = np.arange(len(meshes)) if prior is None else prior.added

    def chunk(s: int, e: int) -> dict[str, np.ndarray]:
        idx = todo[s:e]
        r = project(G, [(meshes[i].vertices, meshes[i].faces) for i in idx], cfg, progress=progress,
                    start=None if starts is None else starts[idx])
        return {"latents": r.latents.numpy(), "chamfer": r.chamfer, "fit": r.fit}

    res = run.chunks(len(todo), run.config("projection_chunk"), chunk, "projection", unit="mesh") if len(todo) else None
    if prior is not None:  # the kept landmarks' latents as they were
        res = merge_rows(prior.origin, prior.arrays("projection"), res, ("latents", "chamfer", "fit"))
    return res, ProjectionSummary(float(res["fit"].mean()), float(res["fit"].max()),
                                  {m.name: float(f) for m, f in zip(meshes, res["fit"])})


def _distances(run: StageRun) -> StageResult:
    G = run.inputs.generator
    latents = torch.from_numpy(run.read("projection")["latents"]).to(G.device)
    return {"distances": shape_distances(G, latents)}, None


def _embedding(run: StageRun) -> StageResult:
    d, cfg, prior = run.read("distances")["distances"], run.config("embedding"), run.inputs.prior
    # an update: the kept landmarks stay where they were, the added ones are placed among them
    emb = embed_landmarks(d, cfg, progress=run.progress) if prior is None else \
        place_landmarks(d, prior.positions(), cfg, progress=run.progress)
    return {"positions": emb.positions, "triangles": emb.triangles, "hull": emb.hull, "knn": emb.knn,
            "edges": emb.edges}, EmbeddingSummary.of(emb.quality)


def _edge_reuse(run: StageRun, edges: np.ndarray) -> np.ndarray:
    """(E,) each edge's index among the prior's, -1 where it is computed (a build: every one)."""
    prior = run.inputs.prior
    return np.full(len(edges), -1, dtype=np.int64) if prior is None else prior.edge_reuse(edges)


def _geodesics(run: StageRun) -> StageResult:
    G = run.inputs.generator
    edges = run.read("embedding")["edges"]
    z = torch.from_numpy(run.read("projection")["latents"]).to(G.device)
    cfg = run.config("geodesics")
    reuse = _edge_reuse(run, edges)
    todo = np.flatnonzero(reuse < 0)
    M = None  # the preconditioner's metric where an edge to solve ends, once (latent_metric keeps them for Phi)
    if len(todo) and cfg.method == "lbfgs" and cfg.metric_damping > 0 and z.dim() == 2:
        ends = torch.from_numpy(np.unique(edges[todo]))
        Me = latent_metric(G, z[ends.to(z.device)])
        M = torch.zeros((len(z),) + tuple(Me.shape[1:]), dtype=Me.dtype, device=Me.device)
        M[ends.to(Me.device)] = Me

    def chunk(s: int, e: int) -> dict[str, np.ndarray]:
        ed = edges[todo[s:e]]
        r = optimize_geodesics(G, z[ed[:, 0]], z[ed[:, 1]], cfg, progress=False,
                               metrics=None if M is None else (M[ed[:, 0]], M[ed[:, 1]]))
        return {"nodes": r.nodes.cpu().numpy(), "energy": r.energy, "linear_energy": r.linear_energy}

    g = run.chunks(len(todo), run.config("geodesic_chunk"), chunk, "geodesics", unit="edge") if len(todo) else None
    if run.inputs.prior is not None:
        g = merge_rows(reuse, run.inputs.prior.arrays("geodesics"), g, ("nodes", "energy", "linear_energy"))
    ratio = g["energy"] / np.maximum(g["linear_energy"], 1e-30)
    return {"edges": edges, **g}, GeodesicsSummary(int(len(edges)), float(ratio.mean()), float(ratio.min()),
                                                   float(ratio.max()))


def _switch(run: StageRun) -> StageResult:
    geo = run.read("geodesics")
    if not run.config("remap"):  # the Voronoi boundaries stay at the middle of every geodesic
        return {"t_star": np.full(len(geo["edges"]), 0.5), "nodes": geo["nodes"]}, SwitchSummary(remap=False)
    cfg = run.config("switch")
    reuse = _edge_reuse(run, geo["edges"])
    todo = np.flatnonzero(reuse < 0)
    sw = switch_points(run.inputs.meshes, geo["edges"][todo], torch.from_numpy(geo["nodes"][todo]),
                       run.inputs.generator, cfg, run.config("flow"), progress=run.progress,
                       executor=run.inputs.executor) if len(todo) else None
    if run.inputs.prior is not None:
        sw = merge_rows(reuse, run.inputs.prior.arrays("switch"), sw, ("t_star", "d_star", "d_half", "nodes"))
    at_end = (sw["t_star"] <= cfg.t_min + 1e-9) | (sw["t_star"] >= cfg.t_max - 1e-9)
    return sw, SwitchSummary(True, float(np.mean(sw["t_star"])), int(at_end.sum()))


def _fem(run: StageRun) -> StageResult:
    e = run.read("embedding")
    cfg, prior = run.config("fem"), run.inputs.prior
    # an update meshes at the space's element area: kept facets mesh bit for bit as before
    area = prior.element_area(cfg) if prior is not None else element_area(e["positions"], e["triangles"], cfg)
    fem = triangulate(e["positions"], e["triangles"], cfg, area=area)
    # the nominal element area is kept: landmarks added later mesh their facets at the same size
    return {**fem.to_arrays(), "element_area": np.float64(area)}, \
        FEMSummary(fem.n_nodes, int(len(fem.elements)), int(fem.boundary.sum()), area,
                   min_facet_free_nodes(fem, len(e["triangles"])))


def _history(r: PhiResult) -> np.ndarray:
    # (step, energy): wall-clock seconds stay in the summary, so the same inputs give the same file
    return np.array([(i, h[1]) for i, h in enumerate(r.history)], dtype=np.float64).reshape(-1, 2)


def _levels(r: PhiResult) -> tuple[PhiLevel, ...]:
    return tuple(PhiLevel.from_dict(lv, "phi") for lv in r.convergence)


def _phi(run: StageRun) -> StageResult:
    G, prior = run.inputs.generator, run.inputs.prior
    fem = FEMesh.from_arrays(run.read("fem"))
    e = run.read("embedding")
    positions, triangles = e["positions"], e["triangles"]
    latents = torch.from_numpy(run.read("projection")["latents"])
    edge_nodes = torch.from_numpy(run.read("switch")["nodes"])
    cfg, fcfg = run.config("phi"), run.config("fem")
    base = barycentric_latents(fem, positions, triangles, latents).float()
    harm = torch.from_numpy(harmonic_extension(fem, boundary_values(fem, latents, edge_nodes).numpy()).astype(np.float32))
    if prior is None or cfg.method == "mlp":  # the MLP is one network over the space: nothing of it is local
        # a remote executor runs each evaluation's batches of facets as its tasks (the same values)
        r = fit_phi(G, fem, positions, triangles, latents, edge_nodes, cfg, fcfg, progress=run.progress,
                    executor=run.inputs.executor)
        z, hist, summ = r.latents.float(), _history(r), PhiSummary(cfg.method, _levels(r), round(r.seconds, 2))
        if prior is not None:
            summ = replace(summ, update=PhiUpdate(int(len(triangles)), 0))
        return {"latents": z.numpy(), "history": hist, "baseline": base.numpy(), "harmonic": harm.numpy()}, summ
    # an update: facets whose corners and nodes stay keep their values; the others are solved alone
    match = prior.node_match(fem)
    kept_of = prior.kept_facets(triangles, fem, match)
    touched = np.flatnonzero(kept_of < 0)
    z = boundary_values(fem, latents, edge_nodes).float().clone()
    summ = PhiSummary(cfg.method, update=PhiUpdate(int(len(touched)), int(len(triangles) - len(touched))))
    hist = np.zeros((0, 2))
    if len(touched):
        area = float(run.read("fem")["element_area"])
        sub = triangulate(positions, triangles[touched], fcfg, area=area)
        eidx = {(int(a), int(b)): k for k, (a, b) in enumerate(fem.edges)}
        sub_edge = torch.from_numpy(np.array([eidx[(int(a), int(b))] for a, b in sub.edges], dtype=np.int64))
        r = fit_phi(G, sub, positions, triangles[touched], latents, edge_nodes[sub_edge], cfg, fcfg,
                    progress=run.progress, executor=run.inputs.executor,
                    whole=WholeSpace(len(triangles), len(fem.elements), area))
        ni = {p.tobytes(): i for i, p in enumerate(np.ascontiguousarray(fem.nodes))}
        sub_nodes = torch.from_numpy(np.array([ni[p.tobytes()] for p in np.ascontiguousarray(sub.nodes)], np.int64))
        z[sub_nodes] = r.latents.float().view(len(sub_nodes), *z.shape[1:])
        hist, summ = _history(r), replace(summ, levels=_levels(r), seconds=round(r.seconds, 2))
    kept_el = kept_of[fem.facet] >= 0
    if kept_el.any():
        kept = np.unique(fem.elements[kept_el])
        old, src, dst = prior.arrays("phi"), torch.from_numpy(match[kept]), torch.from_numpy(kept)
        z[dst] = torch.from_numpy(old["latents"])[src]
        base[dst] = torch.from_numpy(old["baseline"])[src]
        if "harmonic" in old:
            harm[dst] = torch.from_numpy(old["harmonic"])[src]
    return {"latents": z.numpy(), "history": hist, "baseline": base.numpy(), "harmonic": harm.numpy()}, summ


def _cache(run: StageRun) -> StageResult:
    G, prior = run.inputs.generator, run.inputs.prior
    fem = FEMesh.from_arrays(run.read("fem"))
    ph = run.read("phi")
    ex = run.inputs.executor  # remote: the nodes in chunks of 64 as its tasks (the same batches of 16)
    names = ["latents", "baseline"] + (["harmonic"] if "harmonic" in ph else [])
    # per node: whether the prior holds its cloud (the same place and latent); per element:
    # whether it holds its densities (the same nodes, each with the same three latents)
    same = {k: np.zeros(fem.n_nodes, dtype=bool) for k in names}
    match = np.full(fem.n_nodes, -1, dtype=np.int64)
    if prior is not None:
        match = prior.node_match(fem)
        old = prior.arrays("phi")
        hit = np.flatnonzero(match >= 0)
        for k in names:
            if k in old:
                same[k][hit] = np.all(ph[k][hit].reshape(len(hit), -1) == old[k][match[hit]].reshape(len(hit), -1), 1)
    # 16 at a time: a 64-latent decode holds hundreds of MB of activations, and 16 keep the cores busy
    keep = same["latents"]
    if keep.all():
        clouds = prior.arrays("cache")["clouds"][match]
    else:
        new = decode_on(ex, G, torch.from_numpy(ph["latents"][~keep]), 16).float().numpy()
        clouds = np.empty((fem.n_nodes,) + new.shape[1:], dtype=np.float32)
        clouds[~keep] = new
        if keep.any():
            clouds[keep] = prior.arrays("cache")["clouds"][match[keep]]
    all_same = np.logical_and.reduce([same[k] for k in names])[fem.elements].all(1)
    src = prior.element_match(fem, np.flatnonzero(all_same), match) if prior is not None and all_same.any() \
        else np.zeros(0, np.int64)
    kept_el = np.flatnonzero(all_same)[src >= 0]
    src = src[src >= 0]
    rest = np.setdiff1d(np.arange(len(fem.elements)), kept_el)
    sub, used = (fem, np.arange(fem.n_nodes)) if len(kept_el) == 0 else submesh(fem, rest)
    arrays = {"clouds": clouds}
    for name, lat in (("density", None), ("baseline_density", "baseline"), ("harmonic_density", "harmonic")):
        if lat is not None and lat not in ph:
            continue
        d = np.empty(len(fem.elements))
        if len(kept_el):
            d[kept_el] = prior.arrays("cache")[name][src]
        if len(rest):
            c = clouds[used] if lat is None else decode_on(ex, G, torch.from_numpy(ph[lat][used]), 16).float().numpy()
            d[rest] = cloud_energy(sub, c)
        arrays[name] = d
    e_phi = float((arrays["density"] * fem.area).sum())
    e_base = float((arrays["baseline_density"] * fem.area).sum())
    summ = CacheSummary(e_phi, e_base, e_phi / max(e_base, 1e-30))
    if "harmonic_density" in arrays:  # the harmonic extension of the same boundary values, for comparison
        e_h = float((arrays["harmonic_density"] * fem.area).sum())
        summ = replace(summ, harmonic_energy=e_h, harmonic_ratio=e_h / max(e_base, 1e-30))
    return arrays, summ


STAGES = StageTable((
    Stage("meshes", _meshes, inputs=True),
    Stage("projection", _projection, reads=("meshes",), config=("projection", "projection_chunk"), generator=True),
    Stage("distances", _distances, reads=("projection",), generator=True),
    Stage("embedding", _embedding, reads=("distances",), config=("embedding",)),
    Stage("geodesics", _geodesics, reads=("embedding", "projection"), config=("geodesics", "geodesic_chunk"),
          generator=True),
    Stage("switch", _switch, reads=("geodesics", "meshes"), config=("switch", "remap", "flow"), generator=True),
    Stage("fem", _fem, reads=("embedding",), config=("fem",)),
    Stage("phi", _phi, reads=("fem", "embedding", "projection", "switch"), config=("phi", "fem"), generator=True),
    Stage("cache", _cache, reads=("phi", "fem"), generator=True),
))
STAGE_NAMES = STAGES.names


__all__ = ["STAGES", "STAGE_NAMES", "BuildInputs"]
