"""The exploration space: every stage of the pipeline into one resumable ``.space`` directory.

``Space.build(meshes, generator, out)`` runs (paper sections 4-5, supplement A):

  meshes      the landmark meshes, kept with their original transform (``meshes.npz``)
  projection  latents of the landmarks (coarse-to-fine Chamfer fit), in chunks of meshes
  distances   dense-correspondence distances between the generated landmark shapes
  embedding   2D positions, Delaunay facets, hull (kNN triplet + Delaunay regularisation)
  geodesics   a latent geodesic polyline for every Delaunay edge, in chunks of edges
  switch      switch points and the remapped polylines (or the geodesics when remap is off)
  fem         the finite-element triangulation of the space
  phi         the nodal latents of the energy-minimising map Phi
  cache       G at every FEM node: the point clouds inference interpolates

Every stage records in ``manifest.json`` a hash of its settings and of the stages it reads;
a stage whose hash changed reruns, and so do the stages after it, while finished stages with
unchanged inputs are reused. Chunked stages keep their finished chunks across a kill. Arrays
are ``.npz`` without pickle, written atomically.

Inference needs no generator: the cloud at a point x of the space is the barycentric
interpolation of the cached node clouds of the FEM element containing x (supplement A.6), and
the mesh shown is that of the nearest landmark (its Voronoi cell; with remapped edges the cell
boundaries are the switch points).

Shapes: n landmarks, V FEM nodes, N generator points, S latent shape, P query points.
"""

from __future__ import annotations

import hashlib
import json
import logging
import platform
import sys
import time
from dataclasses import asdict, dataclass, field, fields, is_dataclass
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import torch

from shapespace import __version__
from shapespace.atomic import write_json, write_npz
from shapespace.deform import Deformation, FlowConfig, WalkSegment, advect, walk_clouds
from shapespace.embedding import EmbeddingConfig, embed_landmarks
from shapespace.errors import InputError
from shapespace.fem import FEMConfig, FEMesh, triangulate
from shapespace.generators.base import decode
from shapespace.geodesics import GeodesicConfig, optimize_geodesics
from shapespace.landmarks import shape_distances
from shapespace.meshes import Mesh, Normalization
from shapespace.phi import PhiConfig, barycentric_latents, cloud_energy, fit_phi
from shapespace.projection import ProjectionConfig, project, quick_config
from shapespace.stage import load_npz, resumable_chunks
from shapespace.switching import SwitchConfig, switch_points

log = logging.getLogger(__name__)

FORMAT = "shapespace-space"
VERSION = 1
STAGES = ("meshes", "projection", "distances", "embedding", "geodesics", "switch", "fem", "phi", "cache")


@dataclass
class SpaceConfig:
    """Every parameter of a space, with the CPU defaults (``paper()``: the paper's counts)."""

    projection: ProjectionConfig = field(default_factory=ProjectionConfig)
    projection_chunk: int = 8  # meshes projected (and checkpointed) together
    embedding: EmbeddingConfig = field(default_factory=EmbeddingConfig)
    geodesics: GeodesicConfig = field(default_factory=GeodesicConfig)
    geodesic_chunk: int = 16  # edges optimised (and checkpointed) together
    switch: SwitchConfig = field(default_factory=SwitchConfig)
    remap: bool = True  # remap every edge so its switch point is at t = 0.5
    fem: FEMConfig = field(default_factory=FEMConfig)
    phi: PhiConfig = field(default_factory=PhiConfig)
    flow: FlowConfig = field(default_factory=FlowConfig)  # deformations shown from the space

    @classmethod
    def paper(cls) -> "SpaceConfig":
        return cls(projection=ProjectionConfig.paper(), geodesics=GeodesicConfig.paper(),
                   fem=FEMConfig(elements=15000), phi=PhiConfig(method="mlp"))

    @classmethod
    def quick(cls) -> "SpaceConfig":
        """Minutes for a dozen landmarks: the demo's settings (short fits, coarse FEM)."""
        return cls(projection=quick_config(iterations=120, double_every=40, restarts=2),
                   geodesics=GeodesicConfig(init_nodes=8, max_nodes=16, subdivide_every=50, iterations=100,
                                            template_points=256),
                   switch=SwitchConfig(steps=60, samples=1024),
                   fem=FEMConfig(elements=800),
                   phi=PhiConfig(coarse_elements=300, coarse_iterations=80, iterations=20))

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "SpaceConfig":
        return _dataclass_from_dict(cls, d)


def _dataclass_from_dict(cls, d: dict):
    kw = {}
    for f in fields(cls):
        if f.name not in d:
            continue
        default = f.default_factory() if callable(f.default_factory) else None  # type: ignore[misc]
        kw[f.name] = _dataclass_from_dict(type(default), d[f.name]) if is_dataclass(default) else d[f.name]
    return cls(**kw)


def _hash(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]


def generator_hash(generator) -> str:
    """A hash of the generator's weights and buffers (what its outputs depend on)."""
    h = hashlib.sha256()
    for k, v in sorted(generator.state_dict().items()):
        h.update(k.encode())
        h.update(v.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()[:16]


def mesh_hash(mesh: Mesh) -> str:
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes())
    h.update(json.dumps(mesh.normalization.to_dict(), sort_keys=True).encode())
    return h.hexdigest()[:16]


def _parse_point(text: str) -> np.ndarray:
    try:
        x, y = (float(v) for v in text.strip().split(","))
    except ValueError:
        raise InputError(text, "expected a 2D point as x,y") from None
    return np.array([x, y])


@dataclass
class Space:
    """A built exploration space (see the module docstring).

    names (n,); meshes (n,) ``Mesh`` in the working frame; positions (n, 2); triangles (T, 3);
    edges (E, 2); latents (n, *S); edge_nodes (E, K+1, *S) the (remapped) edge polylines;
    fem; phi (V, *S) nodal latents; clouds (V, N, 3) G at the nodes; manifest; path.
    """

    names: list[str]
    meshes: list[Mesh]
    positions: np.ndarray
    triangles: np.ndarray
    edges: np.ndarray
    latents: torch.Tensor
    edge_nodes: torch.Tensor
    fem: FEMesh
    phi: torch.Tensor
    clouds: torch.Tensor
    manifest: dict
    path: Path | None = None

    # -- building and loading -------------------------------------------------------------------

    @classmethod
    def build(cls, meshes: list[Mesh], generator, out: str | Path, config: SpaceConfig | None = None,
              generator_id: str | None = None, progress: bool = True, provenance: dict | None = None) -> "Space":
        """Build (or resume, or update) the space of ``meshes`` under ``generator`` in ``out``."""
        build_space(meshes, generator, out, config, generator_id, progress, provenance)
        return cls.load(out)

    @classmethod
    def load(cls, path: str | Path) -> "Space":
        path = Path(path)
        man = read_manifest(path)
        missing = [s for s in STAGES if s not in man.get("stages", {})]
        if missing:
            raise InputError(path, f"unfinished space ({', '.join(missing)} missing); rerun build to resume")
        try:
            want = stage_hashes(man)
        except (KeyError, TypeError, ValueError) as e:
            raise InputError(path / "manifest.json", f"damaged manifest ({type(e).__name__}: {e})") from None
        stale = [s for s in STAGES if man["stages"][s].get("hash") != want[s]]
        if stale:
            raise InputError(path, f"stages out of date with the manifest's settings ({', '.join(stale)}); "
                                   "rerun build to update")
        ms = load_npz(path / "meshes.npz")
        meshes = []
        for i, info in enumerate(man["landmarks"]):
            norm = Normalization.from_dict(info["normalization"])
            meshes.append(Mesh(norm.apply(ms[f"vertices_{i}"]), ms[f"faces_{i}"], info["name"], info["source"], norm))
        proj, emb = load_npz(path / "projection.npz"), load_npz(path / "embedding.npz")
        sw, fem = load_npz(path / "switch.npz"), FEMesh.from_arrays(load_npz(path / "fem.npz"))
        phi, cache = load_npz(path / "phi.npz"), load_npz(path / "cache.npz")
        return cls([m["name"] for m in man["landmarks"]], meshes, emb["positions"], emb["triangles"], emb["edges"],
                   torch.from_numpy(proj["latents"]), torch.from_numpy(sw["nodes"]), fem,
                   torch.from_numpy(phi["latents"]), torch.from_numpy(cache["clouds"]), man, path)

    # -- queries --------------------------------------------------------------------------------

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self.positions.min(axis=0), self.positions.max(axis=0)

    def landmark(self, key: str | int) -> int:
        """Index of a landmark given by name, file name or index."""
        if isinstance(key, (int, np.integer)) or str(key).isdigit():
            i = int(key)
            if 0 <= i < len(self.names):
                return i
        for i, (n, m) in enumerate(zip(self.names, self.meshes)):
            if str(key) in (n, Path(m.source).name, m.source):
                return i
        raise InputError(str(key), f"no such landmark (have {', '.join(self.names)})")

    def point(self, key: str) -> np.ndarray:
        """A 2D point from 'x,y' or a landmark name -> (2,)."""
        if "," in key:
            p = _parse_point(key)
            if not np.isfinite(p).all():
                raise InputError(key, "point coordinates must be finite")
            self.fem.locate(p[None])  # outside the space: InputError
            return p
        return self.positions[self.landmark(key)].copy()

    def clouds_at(self, x, clamp: bool = False) -> torch.Tensor:
        """(P, 2) points -> (P, N, 3) generated clouds (barycentric in the FEM element)."""
        return self.fem.interpolate(self.clouds, np.atleast_2d(x), clamp)

    def latents_at(self, x, clamp: bool = False) -> torch.Tensor:
        """(P, 2) points -> (P, *S) latents Phi(x)."""
        return self.fem.interpolate(self.phi, np.atleast_2d(x), clamp)

    def nearest_landmark(self, x) -> np.ndarray:
        """(P, 2) -> (P,) the landmark whose Voronoi cell contains each point."""
        x = np.atleast_2d(x)
        return ((x[:, None, :] - self.positions[None]) ** 2).sum(-1).argmin(axis=1)

    def energy(self) -> float:
        """The Dirichlet energy of G(Phi) over the space (from the cached node clouds)."""
        return float((cloud_energy(self.fem, self.clouds.numpy()) * self.fem.area).sum())

    # -- deformations ---------------------------------------------------------------------------

    def deform(self, source: str | int, target, steps: int = 180, flow: FlowConfig | None = None) -> Deformation:
        """Shape to shape: the source landmark's mesh along the straight 2D path to ``target``
        (a landmark or a point (2,)), without switching meshes. Frames (steps+1, V, 3)."""
        s = self.landmark(source)
        if isinstance(target, (str, int, np.integer)):
            b = self.positions[self.landmark(target)]
        else:
            b = np.asarray(target, dtype=np.float64).reshape(2)
            self.fem.locate(b[None])  # inside the space, or InputError
        x = resample_path(np.stack([self.positions[s], b]), steps)
        clouds = self.clouds_at(x)
        frames = advect(self.meshes[s].vertices, clouds, flow or self.flow_config())
        return Deformation(frames.float(), self.meshes[s].faces, clouds, torch.from_numpy(x), self.meshes[s])

    def walk(self, points, steps: int = 180, flow: FlowConfig | None = None) -> list[WalkSegment]:
        """A free-form walk along the 2D polyline ``points`` (P, 2), resampled to ``steps`` + 1
        points by arc length; the mesh shown switches at Voronoi boundaries, each landmark's
        mesh being brought to the walk by a straight lead-in from its landmark."""
        x = resample_path(np.asarray(points, dtype=np.float64), steps)
        clouds = self.clouds_at(x)  # InputError if any point is outside the space
        nearest = self.nearest_landmark(x)
        step = max(np.linalg.norm(np.diff(x, axis=0), axis=1).mean(), 1e-6)

        def lead(k: int, s: int) -> torch.Tensor:
            n = max(1, int(np.ceil(np.linalg.norm(x[s] - self.positions[k]) / step)))
            return self.clouds_at(resample_path(np.stack([self.positions[k], x[s]]), n), clamp=True)

        return walk_clouds(self.meshes, clouds, nearest, lead, flow or self.flow_config())

    def flow_config(self) -> FlowConfig:
        return SpaceConfig.from_dict(self.manifest["config"]).flow

    def info(self) -> dict:
        m = self.manifest
        return {"path": str(self.path), "landmarks": len(self.names), "names": self.names,
                "generator": m["generator"], "triangles": int(len(self.triangles)), "edges": int(len(self.edges)),
                "fem_nodes": self.fem.n_nodes, "fem_elements": int(len(self.fem.elements)),
                "bounds": [b.tolist() for b in self.bounds], "summary": m.get("summary", {}),
                "stage_seconds": {k: v.get("seconds") for k, v in m["stages"].items()}}


def resample_path(points: np.ndarray, steps: int) -> np.ndarray:
    """A 2D polyline (P, 2) -> (steps+1, 2) points evenly spaced by arc length."""
    p = np.atleast_2d(np.asarray(points, dtype=np.float64))
    if p.ndim != 2 or p.shape[1] != 2 or len(p) < 1:
        raise InputError("path", f"need 2D points (P, 2), got shape {p.shape}")
    if steps < 1:
        raise InputError("steps", "must be at least 1")
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= 0:
        return np.repeat(p[:1], steps + 1, axis=0)
    u = np.linspace(0, s[-1], steps + 1)
    return np.column_stack([np.interp(u, s, p[:, 0]), np.interp(u, s, p[:, 1])])


# -- the build ---------------------------------------------------------------------------------


def read_manifest(path: Path) -> dict:
    f = Path(path) / "manifest.json"
    if not f.is_file():
        raise InputError(path, "not a .space directory (no manifest.json)")
    try:
        man = json.loads(f.read_text())
    except (OSError, ValueError) as e:
        raise InputError(f, f"unreadable manifest ({type(e).__name__})") from None
    if not isinstance(man, dict) or man.get("format") != FORMAT:
        raise InputError(f, "not a shapespace .space manifest")
    if int(man.get("version", 0)) > VERSION:
        raise InputError(f, f"made by a newer shapespace (version {man['version']} > {VERSION})")
    return man


def build_space(meshes: list[Mesh], generator, out: str | Path, config: SpaceConfig | None = None,
                generator_id: str | None = None, progress: bool = True, provenance: dict | None = None) -> dict:
    """Run the stages that are missing or out of date; returns the manifest."""
    cfg = config or SpaceConfig()
    out = Path(out)
    if len(meshes) < 4:
        raise InputError("meshes", f"need at least 4 landmark meshes for a 2D space, got {len(meshes)}")
    names = [m.name for m in meshes]
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise InputError("meshes", f"landmark names must be unique (repeated: {', '.join(dup)})")
    if out.exists() and not out.is_dir():
        raise InputError(out, "exists and is not a directory")
    man = read_manifest(out) if (out / "manifest.json").exists() else None
    out.mkdir(parents=True, exist_ok=True)
    g_hash = generator_hash(generator)
    if man is None:
        man = {"format": FORMAT, "version": VERSION, "stages": {}}
    man.update({
        "generator": {"id": generator_id or getattr(generator, "kind", "generator"), "hash": g_hash,
                      "n_points": int(generator.n_points), "latent_shape": list(generator.latent_shape)},
        "config": cfg.to_dict(),
        "landmarks": [{"name": m.name, "source": m.source, "hash": mesh_hash(m), "n_vertices": m.n_vertices,
                       "n_faces": m.n_faces, "normalization": m.normalization.to_dict()} for m in meshes],
        "provenance": {"shapespace": __version__, "python": platform.python_version(), "torch": torch.__version__,
                       "numpy": np.__version__, "platform": platform.platform(), "argv": sys.argv,
                       "updated": datetime.now(timezone.utc).isoformat(timespec="seconds"), **(provenance or {})},
    })
    man.setdefault("summary", {})
    stages = man["stages"]
    write_json(out / "manifest.json", man)
    for p in generator.parameters():
        p.requires_grad_(False)
    dev = generator.device
    c = cfg
    hashes = stage_hashes(man)

    def todo(name: str) -> bool:
        rec = stages.get(name)
        return rec is None or rec.get("hash") != hashes[name] or not (out / f"{name}.npz").exists()

    def done(name: str, t0: float, **summary) -> None:
        stages[name] = {"hash": hashes[name], "seconds": round(time.time() - t0, 2),
                        "finished": datetime.now(timezone.utc).isoformat(timespec="seconds")}
        if summary:
            man["summary"][name] = summary
        # stages after this one are stale if their hash no longer matches; kept until rerun
        write_json(out / "manifest.json", man)
        log.info("stage %s: %.1f s", name, stages[name]["seconds"])

    if todo("meshes"):
        t0 = time.time()
        arrays = {}
        for i, m in enumerate(meshes):
            arrays[f"vertices_{i}"] = m.original_vertices()
            arrays[f"faces_{i}"] = m.faces
        write_npz(out / "meshes.npz", **arrays)
        done("meshes", t0)

    if todo("projection"):
        t0 = time.time()
        part = out / f"projection.partial.{hashes['projection']}.npz"

        def proj_chunk(s: int, e: int) -> dict[str, np.ndarray]:
            r = project(generator, [(m.vertices, m.faces) for m in meshes[s:e]], c.projection, progress=progress)
            return {"latents": r.latents.numpy(), "chamfer": r.chamfer, "fit": r.fit}

        res = resumable_chunks(part, len(meshes), max(1, c.projection_chunk), proj_chunk,
                               f"projection ({len(meshes)} meshes)", progress)
        write_npz(out / "projection.npz", **res)
        _clean_partials(out, "projection")
        done("projection", t0, fit_mean=float(res["fit"].mean()), fit_max=float(res["fit"].max()),
             fit={m.name: float(f) for m, f in zip(meshes, res["fit"])})
    latents = torch.from_numpy(load_npz(out / "projection.npz")["latents"])

    if todo("distances"):
        t0 = time.time()
        write_npz(out / "distances.npz", distances=shape_distances(generator, latents.to(dev)))
        done("distances", t0)
    dist = load_npz(out / "distances.npz")["distances"]

    if todo("embedding"):
        t0 = time.time()
        emb = embed_landmarks(dist, c.embedding, progress=progress)
        write_npz(out / "embedding.npz", positions=emb.positions, triangles=emb.triangles, hull=emb.hull,
                  knn=emb.knn, edges=emb.edges)
        done("embedding", t0, **emb.quality)
    e = load_npz(out / "embedding.npz")
    positions, triangles, edges = e["positions"], e["triangles"], e["edges"]

    if todo("geodesics"):
        t0 = time.time()
        part = out / f"geodesics.partial.{hashes['geodesics']}.npz"
        zd = latents.to(dev)

        def geo_chunk(s: int, e_: int) -> dict[str, np.ndarray]:
            ed = edges[s:e_]
            r = optimize_geodesics(generator, zd[ed[:, 0]], zd[ed[:, 1]], c.geodesics, progress=False)
            return {"nodes": r.nodes.cpu().numpy(), "energy": r.energy, "linear_energy": r.linear_energy}

        g = resumable_chunks(part, len(edges), max(1, c.geodesic_chunk), geo_chunk,
                             f"geodesics ({len(edges)} edges)", progress)
        write_npz(out / "geodesics.npz", edges=edges, **g)
        _clean_partials(out, "geodesics")
        ratio = g["energy"] / np.maximum(g["linear_energy"], 1e-30)
        done("geodesics", t0, edges=int(len(edges)), ratio_mean=float(ratio.mean()), ratio_min=float(ratio.min()),
             ratio_max=float(ratio.max()))
    geo = load_npz(out / "geodesics.npz")

    if todo("switch"):
        t0 = time.time()
        gn = torch.from_numpy(geo["nodes"])
        if c.remap:
            sw = switch_points(meshes, edges, gn, generator, c.switch, progress=progress)
        else:  # switch at the middle of every edge, polylines unchanged
            half = np.full(len(edges), 0.5)
            sw = {"t_star": half, "d_star": np.full(len(edges), np.nan), "d_half": np.full(len(edges), np.nan),
                  "nodes": geo["nodes"]}
        write_npz(out / "switch.npz", **sw)
        done("switch", t0, t_star_mean=float(np.mean(sw["t_star"])),
             at_range_end=int(np.sum((sw["t_star"] <= c.switch.t_min + 1e-9) | (sw["t_star"] >= c.switch.t_max - 1e-9))))
    edge_nodes = torch.from_numpy(load_npz(out / "switch.npz")["nodes"])

    if todo("fem"):
        t0 = time.time()
        fem = triangulate(positions, triangles, c.fem)
        write_npz(out / "fem.npz", **fem.to_arrays())
        done("fem", t0, nodes=fem.n_nodes, elements=int(len(fem.elements)), boundary_nodes=int(fem.boundary.sum()))
    fem = FEMesh.from_arrays(load_npz(out / "fem.npz"))

    if todo("phi"):
        t0 = time.time()
        r = fit_phi(generator, fem, positions, triangles, latents, edge_nodes, c.phi, c.fem, progress=progress)
        hist = np.array([(h[0], h[1]) for h in r.history]).reshape(-1, 2)
        write_npz(out / "phi.npz", latents=r.latents.float().numpy(), history=hist,
                  baseline=barycentric_latents(fem, positions, triangles, latents).float().numpy())
        done("phi", t0, method=c.phi.method)

    if todo("cache"):
        t0 = time.time()
        ph = load_npz(out / "phi.npz")
        with torch.no_grad():
            clouds = decode(generator, torch.from_numpy(ph["latents"]), 64).cpu().float().numpy()
            base = decode(generator, torch.from_numpy(ph["baseline"]), 64).cpu().float().numpy()
        e_phi = float((cloud_energy(fem, clouds) * fem.area).sum())
        e_base = float((cloud_energy(fem, base) * fem.area).sum())
        write_npz(out / "cache.npz", clouds=clouds, baseline_density=cloud_energy(fem, base),
                  density=cloud_energy(fem, clouds))
        done("cache", t0, energy=e_phi, baseline_energy=e_base, energy_ratio=e_phi / max(e_base, 1e-30))
    return man


def stage_hashes(man: dict) -> dict[str, str]:
    """Each stage's hash: its settings and the hashes of the stages it reads, from a manifest.

    Hashes the configuration as the manifest stores it (not re-serialised through today's
    ``SpaceConfig``), so a space stays loadable when a later version adds a setting."""
    c = man["config"]
    g = man["generator"]["hash"]
    h: dict[str, str] = {}
    h["meshes"] = _hash([m["hash"] for m in man["landmarks"]])
    h["projection"] = _hash([h["meshes"], g, c["projection"], c["projection_chunk"]])
    h["distances"] = _hash([h["projection"]])
    h["embedding"] = _hash([h["distances"], c["embedding"]])
    h["geodesics"] = _hash([h["embedding"], h["projection"], c["geodesics"], c["geodesic_chunk"]])
    h["switch"] = _hash([h["geodesics"], h["meshes"], c["switch"], c["remap"]])
    h["fem"] = _hash([h["embedding"], c["fem"]])
    h["phi"] = _hash([h["fem"], h["switch"], c["phi"]])
    h["cache"] = _hash([h["phi"], g])
    return h


def _clean_partials(out: Path, name: str) -> None:
    for p in out.glob(f"{name}.partial.*.npz"):
        p.unlink(missing_ok=True)


__all__ = ["FORMAT", "STAGES", "Space", "SpaceConfig", "build_space", "generator_hash", "read_manifest",
           "resample_path"]
