"""The landmark graph: projection, 2D embedding and edge geodesics, as a resumable stage.

``build_landmarks`` runs, for meshes M_1..M_n and a generator G (paper 4.1, 4.4, A.1-A.4):

1. projection: z_m = argmin CD(G(z_m), P_m), coarse to fine, restarts, batched;
2. distances: the dense-correspondence distance between every G(z_i), G(z_j);
3. embedding: the 2D positions, Delaunay triangles and hull (see ``embedding``);
4. geodesics: a latent geodesic for every Delaunay edge, edges batched, in chunks.

Each step writes its result into the stage directory atomically (``.npz`` without pickle) and
records itself in ``manifest.json``; rerunning with the same inputs skips finished steps and
finished geodesic chunks, so a killed run resumes where it stopped and ends with the same
result. Different inputs or settings in an existing directory are an error, never a silent mix.

Stage directory:
  manifest.json     format, version, generator, settings, meshes (name, source, normalisation),
                    finished steps, per-landmark fit, embedding quality, geodesic summary
  projection.npz    latents (n, *latent_shape), chamfer (n,), fit (n,), restart_chamfer (n, R)
  distances.npz     distances (n, n)
  embedding.npz     positions (n, 2), triangles (T, 3), hull (h,), knn (n, k), edges (E, 2)
  geodesics.npz     edges (E, 2), nodes (E, K+1, *latent_shape), energy (E,), linear_energy (E,)
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from shapespace.atomic import write_json, write_npz
from shapespace.embedding import Embedding, EmbeddingConfig, embed_landmarks, triangle_edges
from shapespace.errors import InputError
from shapespace.geodesics import GeodesicConfig, optimize_geodesics
from shapespace.geometry import pairwise_correspondence_distance
from shapespace.projection import ProjectionConfig, project

log = logging.getLogger(__name__)

FORMAT = "shapespace-landmarks"
VERSION = 1


@dataclass
class LandmarkConfig:
    projection: ProjectionConfig = field(default_factory=ProjectionConfig)
    embedding: EmbeddingConfig = field(default_factory=EmbeddingConfig)
    geodesics: GeodesicConfig = field(default_factory=GeodesicConfig)
    geodesic_chunk: int = 16  # edges optimised together (and checkpointed together)

    @classmethod
    def paper(cls) -> "LandmarkConfig":
        return cls(projection=ProjectionConfig.paper(), geodesics=GeodesicConfig.paper())

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "LandmarkConfig":
        return cls(ProjectionConfig(**d["projection"]), EmbeddingConfig(**d["embedding"]),
                   GeodesicConfig(**d["geodesics"]), int(d.get("geodesic_chunk", 16)))


@dataclass
class LandmarkGraph:
    """Everything the exploration space is built from at its landmarks and edges.

    names (n,); latents (n, *latent_shape); fit (n,); distances (n, n); embedding;
    edges (E, 2); geodesic_nodes (E, K+1, *latent_shape); energy / linear_energy (E,).
    """

    names: list[str]
    latents: torch.Tensor
    fit: np.ndarray
    distances: np.ndarray
    embedding: Embedding
    edges: np.ndarray
    geodesic_nodes: torch.Tensor
    energy: np.ndarray
    linear_energy: np.ndarray
    manifest: dict

    @property
    def ratio(self) -> np.ndarray:
        return self.energy / np.maximum(self.linear_energy, 1e-30)


def _load_npz(path: Path) -> dict[str, np.ndarray]:
    try:
        with np.load(path, allow_pickle=False) as d:
            return {k: d[k] for k in d.files}
    except Exception as e:  # damaged or foreign file: say which, suggest the fix
        raise InputError(path, f"unreadable stage file ({type(e).__name__}); delete it to recompute") from None


def _identity(meshes, generator_id: str, cfg: LandmarkConfig) -> dict:
    return {
        "generator": generator_id,
        "config": cfg.to_dict(),
        "meshes": [{"name": m.name, "source": m.source, "n_vertices": int(len(m.vertices)),
                    "n_faces": int(len(m.faces)), "normalization": m.normalization.to_dict()} for m in meshes],
    }


def _open_manifest(out: Path, ident: dict) -> dict:
    path = out / "manifest.json"
    if not path.exists():
        return {"format": FORMAT, "version": VERSION, **ident, "steps": {}}
    try:
        man = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise InputError(path, f"unreadable manifest ({type(e).__name__})") from None
    if not isinstance(man, dict) or man.get("format") != FORMAT:
        raise InputError(path, "not a shapespace landmark stage directory")
    if int(man.get("version", 0)) > VERSION:
        raise InputError(path, f"made by a newer shapespace (version {man['version']} > {VERSION})")
    for key in ("generator", "config", "meshes"):
        if json.dumps(man.get(key), sort_keys=True) != json.dumps(ident[key], sort_keys=True):
            raise InputError(path, f"this stage directory was made with a different {key}; "
                                   "use another --out or delete it")
    return man


def build_landmarks(meshes, generator, out: str | Path, config: LandmarkConfig | None = None,
                    generator_id: str = "generator", progress: bool = True) -> LandmarkGraph:
    """Run (or resume) the landmark stage for ``meshes`` (``shapespace.meshes.Mesh`` list, in
    the working frame) and ``generator``; results go to the stage directory ``out``."""
    cfg = config or LandmarkConfig()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if len(meshes) < 4:
        raise InputError("meshes", f"need at least 4 landmark meshes for a 2D space, got {len(meshes)}")
    man = _open_manifest(out, _identity(meshes, generator_id, cfg))
    steps = man["steps"]
    save = lambda: write_json(out / "manifest.json", man)  # noqa: E731
    save()
    for p in generator.parameters():  # only latents are optimised from here on
        p.requires_grad_(False)

    # 1. projection
    if "projection" not in steps:
        t0 = time.time()
        res = project(generator, [(m.vertices, m.faces) for m in meshes], cfg.projection, progress=progress)
        write_npz(out / "projection.npz", latents=res.latents.numpy(), chamfer=res.chamfer, fit=res.fit,
                  restart_chamfer=res.restart_chamfer)
        steps["projection"] = {"seconds": time.time() - t0}
        man["fit"] = {m.name: float(f) for m, f in zip(meshes, res.fit)}
        save()
    proj = _load_npz(out / "projection.npz")
    latents = torch.from_numpy(proj["latents"]).to(generator.device)

    # 2. distances between the generated shapes, in dense correspondence
    if "distances" not in steps:
        t0 = time.time()
        with torch.no_grad():
            pts = torch.cat([generator(latents[i:i + 64]) for i in range(0, len(latents), 64)])
        dist = pairwise_correspondence_distance(pts.cpu().double(), reduction="mean").numpy()
        write_npz(out / "distances.npz", distances=dist)
        steps["distances"] = {"seconds": time.time() - t0}
        save()
    dist = _load_npz(out / "distances.npz")["distances"]

    # 3. 2D embedding
    if "embedding" not in steps:
        t0 = time.time()
        emb = embed_landmarks(dist, cfg.embedding, progress=progress)
        write_npz(out / "embedding.npz", positions=emb.positions, triangles=emb.triangles, hull=emb.hull,
                  knn=emb.knn, edges=emb.edges)
        steps["embedding"] = {"seconds": time.time() - t0}
        man["embedding_quality"] = emb.quality
        save()
    e = _load_npz(out / "embedding.npz")
    from scipy.spatial import Voronoi

    emb = Embedding(e["positions"], e["triangles"], e["hull"], e["knn"], Voronoi(e["positions"]),
                    man.get("embedding_quality", {}))
    edges = e["edges"]

    # 4. geodesics for every Delaunay edge, in resumable chunks
    if "geodesics" not in steps:
        t0 = time.time()
        part = out / "geodesics.partial.npz"
        done: dict[str, np.ndarray] = _load_npz(part) if part.exists() else {}
        n_done = int(done["energy"].shape[0]) if done else 0
        chunks = range(n_done, len(edges), cfg.geodesic_chunk)
        for s in tqdm(chunks, desc=f"geodesics ({len(edges)} edges)", disable=not progress, leave=False):
            ed = edges[s:s + cfg.geodesic_chunk]
            r = optimize_geodesics(generator, latents[ed[:, 0]], latents[ed[:, 1]], cfg.geodesics, progress=False)
            new = {"nodes": r.nodes.cpu().numpy(), "energy": r.energy, "linear_energy": r.linear_energy}
            done = new if not done else {k: np.concatenate([done[k], new[k]]) for k in new}
            write_npz(part, **done)
        if not done:  # no edges cannot happen for n >= 4 points in general position
            raise InputError(out, "the embedding has no edges")
        write_npz(out / "geodesics.npz", edges=edges, **done)
        part.unlink(missing_ok=True)
        ratio = done["energy"] / np.maximum(done["linear_energy"], 1e-30)
        steps["geodesics"] = {"seconds": time.time() - t0}
        man["geodesics"] = {"edges": int(len(edges)), "ratio_mean": float(ratio.mean()),
                            "ratio_min": float(ratio.min()), "ratio_max": float(ratio.max())}
        save()
    g = _load_npz(out / "geodesics.npz")
    return LandmarkGraph(
        names=[m.name for m in meshes], latents=latents.cpu(), fit=proj["fit"], distances=dist,
        embedding=emb, edges=g["edges"], geodesic_nodes=torch.from_numpy(g["nodes"]),
        energy=g["energy"], linear_energy=g["linear_energy"], manifest=man,
    )


def load_landmarks(out: str | Path) -> dict[str, np.ndarray | dict]:
    """The arrays and manifest of a finished stage directory (no generator needed)."""
    out = Path(out)
    path = out / "manifest.json"
    if not path.is_file():
        raise InputError(out, "not a landmark stage directory (no manifest.json)")
    man = json.loads(path.read_text())
    if man.get("format") != FORMAT:
        raise InputError(path, "not a shapespace landmark stage directory")
    missing = [s for s in ("projection", "distances", "embedding", "geodesics") if s not in man.get("steps", {})]
    if missing:
        raise InputError(out, f"unfinished stage ({', '.join(missing)} missing); rerun to resume")
    res: dict = {"manifest": man}
    for name in ("projection", "distances", "embedding", "geodesics"):
        res.update(_load_npz(out / f"{name}.npz"))
    return res


__all__ = ["LandmarkConfig", "LandmarkGraph", "build_landmarks", "load_landmarks", "triangle_edges"]
