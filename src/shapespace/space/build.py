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
Projection and geodesics run in chunks that survive a kill.

Shapes: n landmarks, E edges, K+1 polyline nodes, V FEM nodes, N generator points, S latent shape.
"""

from __future__ import annotations

import hashlib
import json
import logging
import platform
import sys
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import torch

from shapespace import __version__
from shapespace.deform.switching import switch_points
from shapespace.errors import InputError
from shapespace.generators import available_defaults, load_generator
from shapespace.generators.base import Generator, decode
from shapespace.landmarks.distances import shape_distances
from shapespace.landmarks.embedding import embed_landmarks
from shapespace.landmarks.geodesics import latent_metric, optimize_geodesics
from shapespace.landmarks.projection import project
from shapespace.meshes import Mesh
from shapespace.meshes.asset import asset_arrays
from shapespace.space.config import SpaceConfig, migrate_config
from shapespace.space.dirichlet import cloud_energy
from shapespace.space.fem import FEMesh, element_area, harmonic_extension, triangulate
from shapespace.space.phi import barycentric_latents, boundary_values, fit_phi
from shapespace.space.store import VERSION, SpaceStore, input_hash
from shapespace.store.executors import Executor
from shapespace.store.files import file_sha256
from shapespace.store.stages import Stage, StageResult, StageRun, StageTable, json_hash, run_stages

log = logging.getLogger(__name__)


@dataclass
class BuildInputs:
    """What every stage function may use besides its declared reads and settings."""

    meshes: list[Mesh]
    generator: Generator
    executor: Executor | None = None  # where chunked stages run (``store.executors``); None: here


def generator_hash(generator: Generator) -> str:
    """A hash of the generator's weights and buffers (what its outputs depend on)."""
    h = hashlib.sha256()
    for k, v in sorted(generator.state_dict().items()):
        h.update(k.encode())
        h.update(v.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()[:16]


def space_generator(manifest: dict, source: str | Path, name: str | None = None,
                    device: str | torch.device | None = None) -> Generator:
    """The generator a space was built with, by the id and weights hash in its manifest.

    name: the user's choice (a default name or a checkpoint file), which must have those weights.
    Without it, the manifest's id is loaded if it is a shipped name; when the shipped weights
    under that name have changed since (the defaults retrained), the shipped generator with the
    recorded hash is used instead (the earlier defaults stay installed as ``NAME-v1``). Anything
    else: an InputError naming ``source`` (the space) or the generator and what to pass.
    """
    want, gid = manifest["generator"]["hash"], str(manifest["generator"]["id"])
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


# -- the stages ---------------------------------------------------------------------------------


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


def landmark_record(m: Mesh) -> dict:
    """A landmark's manifest entry (its asset's file names where it has one)."""
    rec = {"name": m.name, "source": m.source, "hash": mesh_hash(m), "n_vertices": m.n_vertices,
           "n_faces": m.n_faces, "normalization": m.normalization.to_dict()}
    if m.asset is not None:
        rec["asset"] = asset_arrays(m.asset, "")[1]
    return rec


def _meshes(run: StageRun) -> StageResult:
    return mesh_arrays(run.inputs.meshes), {}


def _projection(run: StageRun) -> StageResult:
    meshes, G = run.inputs.meshes, run.inputs.generator
    cfg = run.config("projection")
    progress = run.progress and run.inputs.executor is None  # a closure over ``run`` could not travel to Ray

    def chunk(s: int, e: int) -> dict[str, np.ndarray]:
        r = project(G, [(m.vertices, m.faces) for m in meshes[s:e]], cfg, progress=progress)
        return {"latents": r.latents.numpy(), "chamfer": r.chamfer, "fit": r.fit}

    res = run.chunks(len(meshes), run.config("projection_chunk"), chunk, "projection", unit="mesh")
    return res, {"fit_mean": float(res["fit"].mean()), "fit_max": float(res["fit"].max()),
                 "fit": {m.name: float(f) for m, f in zip(meshes, res["fit"])}}


def _distances(run: StageRun) -> StageResult:
    G = run.inputs.generator
    latents = torch.from_numpy(run.read("projection")["latents"]).to(G.device)
    return {"distances": shape_distances(G, latents)}, {}


def _embedding(run: StageRun) -> StageResult:
    emb = embed_landmarks(run.read("distances")["distances"], run.config("embedding"), progress=run.progress)
    return {"positions": emb.positions, "triangles": emb.triangles, "hull": emb.hull, "knn": emb.knn,
            "edges": emb.edges}, emb.quality


def _geodesics(run: StageRun) -> StageResult:
    G = run.inputs.generator
    edges = run.read("embedding")["edges"]
    z = torch.from_numpy(run.read("projection")["latents"]).to(G.device)
    cfg = run.config("geodesics")
    # the preconditioner's metric at every landmark, once (latent_metric keeps them for Phi)
    M = latent_metric(G, z) if cfg.method == "lbfgs" and cfg.metric_damping > 0 and z.dim() == 2 else None

    def chunk(s: int, e: int) -> dict[str, np.ndarray]:
        ed = edges[s:e]
        r = optimize_geodesics(G, z[ed[:, 0]], z[ed[:, 1]], cfg, progress=False,
                               metrics=None if M is None else (M[ed[:, 0]], M[ed[:, 1]]))
        return {"nodes": r.nodes.cpu().numpy(), "energy": r.energy, "linear_energy": r.linear_energy}

    g = run.chunks(len(edges), run.config("geodesic_chunk"), chunk, "geodesics", unit="edge")
    ratio = g["energy"] / np.maximum(g["linear_energy"], 1e-30)
    return {"edges": edges, **g}, {"edges": int(len(edges)), "ratio_mean": float(ratio.mean()),
                                   "ratio_min": float(ratio.min()), "ratio_max": float(ratio.max())}


def _switch(run: StageRun) -> StageResult:
    geo = run.read("geodesics")
    if not run.config("remap"):  # the Voronoi boundaries stay at the middle of every geodesic
        return {"t_star": np.full(len(geo["edges"]), 0.5), "nodes": geo["nodes"]}, {"remap": False}
    cfg = run.config("switch")
    sw = switch_points(run.inputs.meshes, geo["edges"], torch.from_numpy(geo["nodes"]), run.inputs.generator, cfg,
                       run.config("flow"), progress=run.progress)
    at_end = (sw["t_star"] <= cfg.t_min + 1e-9) | (sw["t_star"] >= cfg.t_max - 1e-9)
    return sw, {"remap": True, "t_star_mean": float(np.mean(sw["t_star"])), "at_range_end": int(at_end.sum())}


def _fem(run: StageRun) -> StageResult:
    e = run.read("embedding")
    cfg = run.config("fem")
    area = element_area(e["positions"], e["triangles"], cfg)
    fem = triangulate(e["positions"], e["triangles"], cfg, area=area)
    # the nominal element area is kept: landmarks added later mesh their facets at the same size
    return {**fem.to_arrays(), "element_area": np.float64(area)}, \
        {"nodes": fem.n_nodes, "elements": int(len(fem.elements)), "boundary_nodes": int(fem.boundary.sum()),
         "element_area": area}


def _phi(run: StageRun) -> StageResult:
    G = run.inputs.generator
    fem = FEMesh.from_arrays(run.read("fem"))
    e = run.read("embedding")
    latents = torch.from_numpy(run.read("projection")["latents"])
    edge_nodes = torch.from_numpy(run.read("switch")["nodes"])
    cfg = run.config("phi")
    r = fit_phi(G, fem, e["positions"], e["triangles"], latents, edge_nodes, cfg, run.config("fem"),
                progress=run.progress)
    # (step, energy): wall-clock seconds stay in the summary, so the same inputs give the same file
    hist = np.array([(i, h[1]) for i, h in enumerate(r.history)], dtype=np.float64).reshape(-1, 2)
    base = barycentric_latents(fem, e["positions"], e["triangles"], latents)
    harm = harmonic_extension(fem, boundary_values(fem, latents, edge_nodes).numpy())
    # the summary records where and why each level of the optimisation stopped
    return {"latents": r.latents.float().numpy(), "history": hist, "baseline": base.float().numpy(),
            "harmonic": harm.astype(np.float32)}, \
        {"method": cfg.method, "levels": r.convergence, "seconds": round(r.seconds, 2)}


def _cache(run: StageRun) -> StageResult:
    G = run.inputs.generator
    fem = FEMesh.from_arrays(run.read("fem"))
    ph = run.read("phi")
    with torch.no_grad():
        # 16 at a time: a 64-latent decode holds hundreds of MB of activations, and 16 keep the cores busy
        clouds = decode(G, torch.from_numpy(ph["latents"]), 16).cpu().float().numpy()
        base = decode(G, torch.from_numpy(ph["baseline"]), 16).cpu().float().numpy()
        harm = decode(G, torch.from_numpy(ph["harmonic"]), 16).cpu().float().numpy() if "harmonic" in ph else None
    density, base_density = cloud_energy(fem, clouds), cloud_energy(fem, base)
    e_phi, e_base = float((density * fem.area).sum()), float((base_density * fem.area).sum())
    arrays = {"clouds": clouds, "density": density, "baseline_density": base_density}
    summ = {"energy": e_phi, "baseline_energy": e_base, "energy_ratio": e_phi / max(e_base, 1e-30)}
    if harm is not None:  # the harmonic extension of the same boundary values, for comparison
        arrays["harmonic_density"] = cloud_energy(fem, harm)
        e_h = float((arrays["harmonic_density"] * fem.area).sum())
        summ.update({"harmonic_energy": e_h, "harmonic_ratio": e_h / max(e_base, 1e-30)})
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


def check_meshes(meshes: list[Mesh], at_least: int = 4) -> None:
    """The landmark meshes of a space: at least ``at_least``, unique names, no shape twice
    (InputError naming the mesh)."""
    if len(meshes) < at_least:
        raise InputError("meshes", f"need at least 4 landmark meshes for a 2D space, got {len(meshes)}")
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


def stage_hashes(man: dict) -> dict[str, str]:
    """Each stage's hash from a (current-version) manifest: its stored config, generator hash
    and landmark hashes, through the stage table's declarations."""
    return STAGES.hashes(man["config"], man["generator"]["hash"], input_hash(man["landmarks"]))


def build_space(meshes: list[Mesh], generator: Generator, out: str | Path, config: SpaceConfig | None = None,
                generator_id: str | None = None, progress: bool = True, provenance: dict | None = None,
                until: str | None = None, executor: Executor | None = None) -> dict:
    """Run the stages of ``out`` that are missing or out of date, up to ``until`` (a stage
    name; default: all); returns the manifest. An existing space in an older format is upgraded
    in place (its finished stages are kept). ``executor``: where the chunks of the projection
    and geodesics stages run (``store.executors``, e.g. a ``RayExecutor``; default here); the
    results are the same, only this process writes."""
    cfg = config or SpaceConfig()
    if until is not None and until not in STAGE_NAMES:
        raise InputError("--until", f"unknown stage {until!r} (stages: {', '.join(STAGE_NAMES)})")
    check_meshes(meshes)
    store = SpaceStore(out)
    if store.path.exists() and not store.path.is_dir():
        raise InputError(store.path, "exists and is not a directory")
    store.path.mkdir(parents=True, exist_ok=True)
    with store.lock():  # a second build into the same directory stops with a clear message
        store.finish_update()  # an update killed after its commit began (``space.update``)
        man = store.read_manifest() if store.exists() else None
        if man is not None and man["version"] < store.version:
            man = upgrade_manifest(man)
            for name, rec in man["stages"].items():  # version 1 recorded no file hashes: from now on
                if store.file(name).exists():
                    rec.setdefault("sha256", file_sha256(store.file(name)))
            log.warning("%s: upgraded from manifest version %s to %s (finished stages kept)", store.path,
                        man["upgraded_from"], store.version)
        store.clean()
        return _build_locked(store, man, BuildInputs(meshes, generator, executor), cfg, generator_id, progress,
                             provenance, until)


def _build_locked(store: SpaceStore, man: dict | None, inputs: BuildInputs, cfg: SpaceConfig,
                  generator_id: str | None, progress: bool, provenance: dict | None, until: str | None) -> dict:
    meshes, generator = inputs.meshes, inputs.generator
    man = man or {"format": store.fmt, "version": store.version, "stages": {}}
    before = (man.get("provenance") or {}).get("threads")
    if man.get("stages") and before not in (None, torch.get_num_threads()):
        log.warning("%s: earlier stages ran with %s torch threads, this build with %s: stages that rerun may "
                    "differ in the last digits (pass --threads %s to match)", store.path, before,
                    torch.get_num_threads(), before)
    man.update({
        "version": store.version,
        "generator": {"id": generator_id or getattr(generator, "kind", "generator"), "hash": generator_hash(generator),
                      "n_points": int(generator.n_points), "latent_shape": list(generator.latent_shape)},
        "config": cfg.to_dict(),
        "landmarks": [landmark_record(m) for m in meshes],
        "provenance": {"shapespace": __version__, "python": platform.python_version(), "torch": torch.__version__,
                       "numpy": np.__version__, "platform": platform.platform(), "argv": sys.argv,
                       # results are bitwise reproducible for the same inputs, config and thread count
                       # (torch's reductions are split by thread): recorded so a rerun can match it
                       "threads": torch.get_num_threads(),
                       "updated": datetime.now(timezone.utc).isoformat(timespec="seconds"), **(provenance or {})},
    })
    store.write_manifest(man)
    for p in generator.parameters():  # only latents are optimised from here on
        p.requires_grad_(False)
    return run_stages(STAGES, store, man, stage_hashes(man), cfg, inputs, until, progress)


def _v1_hashes(man: dict) -> dict[str, str]:
    """Stage hashes as version 1 listed them by hand (to recognise its finished stages)."""
    c, g = man["config"], man["generator"]["hash"]
    h = {"meshes": json_hash([m["hash"] for m in man["landmarks"]])}
    h["projection"] = json_hash([h["meshes"], g, c["projection"], c["projection_chunk"]])
    h["distances"] = json_hash([h["projection"]])
    h["embedding"] = json_hash([h["distances"], c["embedding"]])
    h["geodesics"] = json_hash([h["embedding"], h["projection"], c["geodesics"], c["geodesic_chunk"]])
    h["switch"] = json_hash([h["geodesics"], h["meshes"], c["switch"], c["remap"]])
    h["fem"] = json_hash([h["embedding"], c["fem"]])
    h["phi"] = json_hash([h["fem"], h["switch"], c["phi"]])
    h["cache"] = json_hash([h["phi"], g])
    return h


def upgrade_manifest(man: dict) -> dict:
    """A version-1 manifest as version 2: the config under today's names, and every stage that
    was up to date under version 1 recorded with its version-2 hash (files are unchanged).

    The switch points were computed with the switch settings' own flow; when that flow
    differed from the space's flow (possible only through a hand-written config), the switch
    stage and those after it are left to rerun."""
    if man.get("version") != 1:
        return man
    try:
        old = _v1_hashes(man)
        cfg = man["config"]
        new_cfg = SpaceConfig.from_manifest(cfg, "manifest.json").to_dict()
        same_flow = migrate_config({"flow": cfg["switch"].get("flow", cfg["flow"])})["flow"] == \
            migrate_config({"flow": cfg["flow"]})["flow"]
    except (KeyError, TypeError, AttributeError) as e:
        raise InputError("manifest.json", f"damaged version-1 manifest ({type(e).__name__}: {e})") from None
    up = {**man, "version": VERSION, "config": new_cfg, "upgraded_from": 1}
    new = stage_hashes(up)
    stages = {}
    for name in STAGE_NAMES:
        rec = man.get("stages", {}).get(name)
        if not isinstance(rec, dict) or rec.get("hash") != old[name] or (name == "switch" and not same_flow):
            break  # this stage and everything after it reruns
        stages[name] = {**rec, "hash": new[name]}
    up["stages"] = stages
    return up


def mesh_hash(mesh: Mesh) -> str:
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes())
    h.update(json.dumps(mesh.normalization.to_dict(), sort_keys=True).encode())
    return h.hexdigest()[:16]


__all__ = ["STAGES", "STAGE_NAMES", "BuildInputs", "build_space", "check_meshes", "generator_hash", "landmark_record", "mesh_arrays", "mesh_hash", "space_generator", "stage_hashes",
           "upgrade_manifest"]
