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

from shapespace.atomic import write_json, write_npz
from shapespace.embedding import Embedding, EmbeddingConfig, embed_landmarks, triangle_edges
from shapespace.errors import InputError
from shapespace.generators.base import decode
from shapespace.geodesics import GeodesicConfig, optimize_geodesics
from shapespace.geometry import pairwise_correspondence_distance
from shapespace.projection import ProjectionConfig, project
from shapespace.stage import load_npz, open_manifest, resumable_chunks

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


def shape_distances(generator, latents: torch.Tensor) -> np.ndarray:
    """(n, *latent_shape) -> (n, n) dense-correspondence distances between the G(z_i)
    (mean over template points of the distance between corresponding points)."""
    with torch.no_grad():
        pts = decode(generator, latents).cpu().double()
    return pairwise_correspondence_distance(pts, reduction="mean").numpy()


def _identity(meshes, generator_id: str, cfg: LandmarkConfig) -> dict:
    return {
        "generator": generator_id,
        "config": cfg.to_dict(),
        "meshes": [{"name": m.name, "source": m.source, "n_vertices": int(len(m.vertices)),
                    "n_faces": int(len(m.faces)), "normalization": m.normalization.to_dict()} for m in meshes],
    }


def build_landmarks(meshes, generator, out: str | Path, config: LandmarkConfig | None = None,
                    generator_id: str = "generator", progress: bool = True) -> LandmarkGraph:
    """Run (or resume) the landmark stage for ``meshes`` (``shapespace.meshes.Mesh`` list, in
    the working frame) and ``generator``; results go to the stage directory ``out``."""
    cfg = config or LandmarkConfig()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if len(meshes) < 4:
        raise InputError("meshes", f"need at least 4 landmark meshes for a 2D space, got {len(meshes)}")
    ident = _identity(meshes, generator_id, cfg)
    man = open_manifest(out / "manifest.json", FORMAT, VERSION, ident, "stage directory") \
        or {"format": FORMAT, "version": VERSION, **ident, "steps": {}}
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
    proj = load_npz(out / "projection.npz")
    latents = torch.from_numpy(proj["latents"]).to(generator.device)

    # 2. distances between the generated shapes, in dense correspondence
    if "distances" not in steps:
        t0 = time.time()
        dist = shape_distances(generator, latents)
        write_npz(out / "distances.npz", distances=dist)
        steps["distances"] = {"seconds": time.time() - t0}
        save()
    dist = load_npz(out / "distances.npz")["distances"]

    # 3. 2D embedding
    if "embedding" not in steps:
        t0 = time.time()
        emb = embed_landmarks(dist, cfg.embedding, progress=progress)
        write_npz(out / "embedding.npz", positions=emb.positions, triangles=emb.triangles, hull=emb.hull,
                  knn=emb.knn, edges=emb.edges)
        steps["embedding"] = {"seconds": time.time() - t0}
        man["embedding_quality"] = emb.quality
        save()
    e = load_npz(out / "embedding.npz")
    from scipy.spatial import Voronoi

    emb = Embedding(e["positions"], e["triangles"], e["hull"], e["knn"], Voronoi(e["positions"]),
                    man.get("embedding_quality", {}))
    edges = e["edges"]

    # 4. geodesics for every Delaunay edge, in resumable chunks
    if "geodesics" not in steps:
        t0 = time.time()
        part = out / "geodesics.partial.npz"

        def chunk_of(s: int, e: int) -> dict[str, np.ndarray]:
            ed = edges[s:e]
            r = optimize_geodesics(generator, latents[ed[:, 0]], latents[ed[:, 1]], cfg.geodesics, progress=False)
            return {"nodes": r.nodes.cpu().numpy(), "energy": r.energy, "linear_energy": r.linear_energy}

        done = resumable_chunks(part, len(edges), cfg.geodesic_chunk, chunk_of,
                                f"geodesics ({len(edges)} edges)", progress)
        if not done:  # no edges cannot happen for n >= 4 points in general position
            raise InputError(out, "the embedding has no edges")
        write_npz(out / "geodesics.npz", edges=edges, **done)
        part.unlink(missing_ok=True)
        ratio = done["energy"] / np.maximum(done["linear_energy"], 1e-30)
        steps["geodesics"] = {"seconds": time.time() - t0}
        man["geodesics"] = {"edges": int(len(edges)), "ratio_mean": float(ratio.mean()),
                            "ratio_min": float(ratio.min()), "ratio_max": float(ratio.max())}
        save()
    g = load_npz(out / "geodesics.npz")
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
        res.update(load_npz(out / f"{name}.npz"))
    return res


__all__ = ["LandmarkConfig", "LandmarkGraph", "build_landmarks", "load_landmarks", "triangle_edges"]
