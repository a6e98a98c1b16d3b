"""Building a space: the paper's pipeline as a table of resumable stages (``store.stages``).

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

(paper sections 4-5, supplement A). ``build_space(..., until="geodesics")`` stops after the
landmark graph; a later build finishes the directory without redoing a finished stage.
Projection and geodesics run in chunks that survive a kill. ``derive_space`` writes a sibling:
the same landmarks under other settings or another generator, reusing the stages that stay valid.
Both hold the directory's lock while they write.

Shapes: n landmarks, E edges, K+1 polyline nodes, V FEM nodes, N generator points, S latent shape.
"""

from __future__ import annotations

import contextlib
import logging
import platform
import shutil
import sys
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, replace
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import torch

from shapespace import __version__
from shapespace.deform.switching import switch_points
from shapespace.errors import InputError
from shapespace.generators.base import Generator
from shapespace.generators.metric import latent_metric
from shapespace.landmarks.distances import shape_distances
from shapespace.landmarks.embedding import embed_landmarks, place_landmarks
from shapespace.landmarks.geodesics import optimize_geodesics
from shapespace.landmarks.projection import project
from shapespace.mapping.dirichlet import cloud_energy, decode_on, submesh
from shapespace.mapping.fem import FEMesh, element_area, harmonic_extension, triangulate
from shapespace.mapping.phi import PhiResult, WholeSpace, barycentric_latents, boundary_values, fit_phi
from shapespace.meshes import Mesh
from shapespace.space.config import SpaceConfig, identity_config
from shapespace.space.reuse import Prior, merge_rows
from shapespace.space.storage.directory import SpaceDir
from shapespace.space.storage.inputs import check_meshes, generator_record, landmark_record, mesh_arrays
from shapespace.space.storage.manifest import FORMAT, VERSION, Manifest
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
from shapespace.store.files import read_manifest
from shapespace.store.stages import MANIFEST, Stage, StageResult, StageRun, StageTable, due_stages, run_stages

log = logging.getLogger(__name__)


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


def min_facet_free_nodes(fem: FEMesh, n_facets: int) -> int:
    """The fewest free (interior) FEM nodes of any Delaunay facet: 0 means Phi cannot bend there."""
    free = np.zeros(fem.n_nodes, dtype=bool)
    free[~fem.boundary] = True
    owner = np.full(fem.n_nodes, -1)
    owner[fem.elements.ravel()] = np.repeat(fem.facet, 3)  # a free node's elements all lie in its facet
    counts = np.bincount(owner[free], minlength=n_facets)
    return int(counts.min()) if n_facets else 0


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


# -- the build ----------------------------------------------------------------------------------


def space_dir(path: str | Path) -> SpaceDir:
    """The ``.space`` directory at ``path``, of the build's stage table."""
    return SpaceDir(path, STAGES)


@contextlib.contextmanager
def _writing(out: str | Path, table: StageTable) -> Iterator[tuple[SpaceDir, Manifest | None]]:
    """The directory ``out`` made and locked (a second writer stops with a clear message), an
    update killed after its commit began finished (``space.update``), a killed writer's
    temporary files removed: the directory and its manifest (None if it has none yet)."""
    store = SpaceDir(out, table)
    if store.path.exists() and not store.path.is_dir():
        raise InputError(store.path, "exists and is not a directory")
    store.path.mkdir(parents=True, exist_ok=True)
    with store.lock():
        store.finish_update()
        man = store.read_manifest() if store.exists() else None
        store.clean()
        yield store, man


def build_space(meshes: list[Mesh], generator: Generator, out: str | Path, config: SpaceConfig | None = None,
                generator_id: str | None = None, progress: bool = True, provenance: dict | None = None,
                until: str | None = None, executor: Executor | None = None, other_inputs: bool = True,
                starts: np.ndarray | None = None) -> Manifest:
    """Run the stages of ``out`` that are missing or out of date, up to ``until`` (a stage
    name; default: all); returns the manifest. An existing space in an older format is upgraded
    in place (its finished stages are kept). ``executor``: where the work of the projection,
    geodesics, switch, Phi and cache stages runs (``store.executors``, e.g. a ``RayExecutor``; default here); the
    results are the same, only this process writes. On a finished space, the stages new settings
    rerun are logged (a warning) before they run; ``other_inputs=False`` (the command line's)
    refuses to rebuild a finished space from other landmark meshes or another generator.
    ``starts``: (n, C) a start latent per mesh (``landmarks.selection.selection_starts``): each
    projection refines its start (``ProjectionConfig.seeded``) instead of starting afresh."""
    cfg = config or SpaceConfig()
    if starts is not None and len(starts) != len(meshes):
        raise ValueError(f"build_space: {len(starts)} start latents for {len(meshes)} meshes")
    if until is not None and until not in STAGE_NAMES:
        raise InputError("--until", f"unknown stage {until!r} (stages: {', '.join(STAGE_NAMES)})")
    check_meshes(meshes)
    check_space_out(out)
    with _writing(out, STAGES) as (store, man):
        if man is not None and man.upgraded:
            log.warning("%s: upgraded from manifest version %s to %s (finished stages kept)", store.path,
                        man.upgraded_from, VERSION)
        return _build_locked(store, man, BuildInputs(meshes, generator, executor, starts), cfg, generator_id, progress,
                             provenance, until, other_inputs)


def check_space_out(out: str | Path) -> None:
    """A new space's folder does not lie inside another ``.space`` (whose updates replace and
    delete its files): InputError naming it."""
    for q in Path(out).resolve().parents:
        f = q / MANIFEST
        if not f.is_file():
            continue
        try:
            found = read_manifest(f, FORMAT, VERSION, "space") is not None
        except InputError:  # another directory's manifest (another format), or a damaged one
            found = False
        if found:
            raise InputError(out, f"lies inside the space {q}: give the new space a folder of its own")


def _settings_changed(old: dict, new: dict, prefix: str = "") -> list[str]:
    """The settings (dotted paths) that differ between two stored configs, as the stage hashes
    see them (``identity_config``)."""
    if prefix == "":
        old, new = identity_config(old), identity_config(new)
    out = []
    for k in sorted(set(old) | set(new)):
        a, b = old.get(k), new.get(k)
        if isinstance(a, dict) and isinstance(b, dict):
            out += _settings_changed(a, b, f"{prefix}{k}.")
        elif a != b:
            out.append(prefix + k)
    return out


def _before_rebuild(store: SpaceDir, old: Manifest, new: Manifest, hashes: Mapping[str, str], until: str | None,
                    other_inputs: bool) -> None:
    """On a finished space: refuse other inputs unless ``other_inputs``, and say which stages
    the new settings rerun before they run (until they have, the space does not load)."""
    if not set(STAGE_NAMES) <= set(old.stages):
        return
    other = [what for what, same in (("landmark meshes", old.input_hash == new.input_hash),
                                     ("generator", old.generator.hash == new.generator.hash)) if not same]
    if other and not other_inputs:
        raise InputError(store.path, f"is a finished space of other {' and '.join(other)}: build into another "
                                     "--out (landmarks are added or removed by `shapespace add` / `remove`)")
    rerun = due_stages(STAGES, [n for n in STAGE_NAMES if old.stages[n].hash != hashes[n]], until)
    if rerun:
        why = other or _settings_changed(old.config, new.config) or ["the stage definitions"]
        log.warning("%s: %s changed: rerunning %s (the space loads again once they are done)", store.path,
                    ", ".join(why[:6]) + (", ..." if len(why) > 6 else ""), ", ".join(rerun))


def _build_locked(store: SpaceDir, man: Manifest | None, inputs: BuildInputs, cfg: SpaceConfig,
                  generator_id: str | None, progress: bool, provenance: dict | None, until: str | None,
                  other_inputs: bool = True) -> Manifest:
    meshes, generator = inputs.meshes, inputs.generator
    before = man.provenance.get("threads") if man is not None else None
    if man is not None and man.stages and before not in (None, torch.get_num_threads()):
        log.warning("%s: earlier stages ran with %s torch threads, this build with %s: stages that rerun may "
                    "differ in the last digits (pass --threads %s to match)", store.path, before,
                    torch.get_num_threads(), before)
    now = {
        "version": VERSION,
        "generator": generator_record(generator, generator_id or getattr(generator, "kind", "generator")),
        "config": cfg.to_dict(),
        "landmarks": [landmark_record(m, None if inputs.starts is None else inputs.starts[i])
                      for i, m in enumerate(meshes)],
        "provenance": {"shapespace": __version__, "python": platform.python_version(), "torch": torch.__version__,
                       "numpy": np.__version__, "platform": platform.platform(), "argv": sys.argv,
                       # results are bitwise reproducible for the same inputs, config and thread count
                       # (torch's reductions are split by thread): recorded so a rerun can match it
                       "threads": torch.get_num_threads(),
                       "updated": datetime.now(timezone.utc).isoformat(timespec="seconds"), **(provenance or {})},
    }
    new = replace(man, **now) if man is not None else Manifest(format=FORMAT, **now)
    hashes = store.hashes(new)
    if man is not None:
        _before_rebuild(store, man, new, hashes, until, other_inputs)
    man = new
    store.write_manifest(man)
    for p in generator.parameters():  # only latents are optimised from here on
        p.requires_grad_(False)
    # the stages see the display settings at their defaults, as their hashes do
    return run_stages(STAGES, store, man, hashes, cfg.identity(), inputs, until, progress)


def derive_space(source: SpaceDir, man: Manifest, meshes: list[Mesh], generator: Generator, out: str | Path,
                 config: SpaceConfig, keep: tuple[str, ...],
                 runs: Mapping[str, Callable[[StageRun], StageResult]] | None = None,
                 generator_id: str | None = None, progress: bool = True) -> Manifest:
    """A sibling of the space in ``source`` (``man`` its manifest, ``meshes`` its landmark
    meshes): the same landmarks under ``generator`` and ``config``, written into ``out`` under
    its lock as a build writes. The stages in ``keep`` are copied from ``source`` (they must be
    up to date under the new settings: checked through their hashes); the others run where
    missing or stale, ``runs`` replacing the functions of some (their rows, hence their hashes,
    stay the build's, so ``Space.load`` checks the sibling as any space). A sibling already in
    ``out`` with the same landmarks is resumed. Returns its manifest; ``generator_id``: its
    generator's (default ``man``'s)."""
    unknown = sorted(set(runs or {}) - set(STAGE_NAMES))
    if unknown:
        raise ValueError(f"derive_space: no stages {unknown}")
    table = StageTable(tuple(replace(s, run=(runs or {}).get(s.name, s.run)) for s in STAGES.stages))
    new = man.derive(config, generator_record(generator, generator_id or man.generator.id), str(source.path), keep)
    want = new.stage_hashes(table)
    invalid = [k for k in keep if man.stages[k].hash != want[k]]
    if invalid:
        raise ValueError(f"derive_space: stages {invalid} of {source.path} are not valid under the new settings")
    with _writing(out, table) as (store, old):
        copy = list(keep)
        if old is not None and old.input_hash == new.input_hash:  # the same landmarks: resume it
            copy = list(store.problems(keep, old, want))
            stages, summary = dict(old.stages), old.summary
            for name in copy:
                stages[name] = new.stages[name]
                summary = summary.with_stage(name, getattr(new.summary, name, None))
            new.stages, new.summary = stages, summary
        for name in copy:
            shutil.copyfile(source.file(name), store.file(name))
        store.write_manifest(new)
        for p in generator.parameters():
            p.requires_grad_(False)
        return run_stages(table, store, new, want, config.identity(), BuildInputs(meshes, generator), progress=progress)


__all__ = ["STAGES", "STAGE_NAMES", "BuildInputs", "build_space", "check_space_out", "derive_space", "space_dir"]
