"""Where in a built space a mesh sits: the 2D point whose generated cloud is closest to it.

The search needs no generator: the space caches G(Phi(x)) at every FEM node. Every node's
cloud is scored against the mesh's surface samples on a subset of points, then the best few
are refined by a local search over x (Nelder-Mead on the interpolated cloud, every cloud point
against a larger subset of the samples), and the best point is scored on all of them.
The score is the projection's fit measure (``landmarks.projection.chamfer_fit``: the mean of
the two one-way nearest-neighbour distances over the mesh's bounding-box diagonal), so it
reads against the landmarks' own: ``ratio`` is the fit at the point over the median fit of
the landmarks at their own points, and a mesh with ``ratio`` above ``far`` is reported as not
belonging to the space. With the generator, the mesh is also projected (the space's
projection settings) and its own projection's fit is reported beside it: the fit the
generator could reach anywhere, against the one the space reaches.

Shapes: V FEM nodes, N generator points, P surface samples.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch
from scipy.optimize import minimize

from shapespace.generators.base import Generator, decode
from shapespace.geometry import sample_surface
from shapespace.landmarks.projection import chamfer_fit, project
from shapespace.meshes import Mesh

#: a mesh whose fit at its point is more than this many times the landmarks' own is "far"
FAR = 3.0


@dataclass
class Location:
    """point (2,) in the space; landmark, name: the landmark whose Voronoi cell holds it (the
    mesh the space shows there); fit: the fit of the space's cloud at the point to the mesh;
    landmark_fit: the median of the landmarks' fits at their own points; ratio = fit /
    landmark_fit; inside: ratio <= far; projection_fit: the mesh's own projection's fit
    (None without a generator)."""

    point: np.ndarray
    landmark: int
    name: str
    fit: float
    landmark_fit: float
    ratio: float
    inside: bool
    projection_fit: float | None = None

    def to_dict(self) -> dict:
        d = asdict(self)
        d["point"] = [float(v) for v in self.point]
        return d


def _fits(clouds: torch.Tensor, target: torch.Tensor, chunk: int = 64) -> torch.Tensor:
    """(B, N, 3) clouds against one (P, 3) target -> (B,) fits."""
    out = []
    for s in range(0, len(clouds), chunk):
        c = clouds[s:s + chunk].float()
        out.append(chamfer_fit(c, target[None].expand(len(c), -1, -1)))
    return torch.cat(out) if out else torch.zeros(0)


def _landmark_fit(space, samples: int, seed: int) -> float:
    """The median of the landmarks' fits at their own points, measured as a located mesh's is;
    kept on the space (it is the same for every mesh located in it)."""
    cache = space.__dict__.setdefault("_landmark_fit", {})
    if (samples, seed) not in cache:
        own = []
        with torch.no_grad():
            for i, m in enumerate(space.meshes):
                t = torch.from_numpy(sample_surface(m.vertices, m.faces, samples, seed=seed)).float()
                own.append(float(_fits(space.clouds_at(space.positions[i][None]).float(), t)[0]))
        cache[(samples, seed)] = float(np.median(own))
    return cache[(samples, seed)]


def locate_mesh(space, mesh: Mesh, generator: Generator | None = None, samples: int = 2048, coarse_points: int = 512,
                refine_points: int = 1024, candidates: int = 3, far: float = FAR, seed: int = 0) -> Location:
    """Locate ``mesh`` (working frame) in ``space`` (a ``Space``); see the module docstring.

    samples: surface samples of the mesh (the reported fits use all); coarse_points: of them
    and of each cloud, scored at every node; refine_points: of the mesh's, against every cloud
    point, in the local search from the best ``candidates`` nodes."""
    target = torch.from_numpy(sample_surface(mesh.vertices, mesh.faces, samples, seed=seed)).float()
    clouds = space.clouds.float()
    g = torch.Generator().manual_seed(seed)
    N = clouds.shape[1]
    sub = torch.randperm(N, generator=g)[: min(coarse_points, N)]
    tsub = target[torch.randperm(len(target), generator=g)[: min(coarse_points, len(target))]]
    with torch.no_grad():
        coarse = _fits(clouds[:, sub], tsub)
    fem = space.fem
    scale = float(np.sqrt(np.median(fem.area))) * 2  # about an element's side: the refinement's first step

    def snap(x: np.ndarray) -> np.ndarray:
        el, bc = fem.locate(np.asarray(x, dtype=np.float64)[None], clamp=True)
        return bc[0] @ fem.nodes[fem.elements[el[0]]]

    tref = target[torch.randperm(len(target), generator=g)[: min(refine_points, len(target))]]

    def score(x: np.ndarray, t: torch.Tensor = tref) -> float:
        with torch.no_grad():
            c = space.clouds_at(snap(x)[None]).float()
            return float(_fits(c, t)[0])

    best_x, best_f = None, np.inf
    for v in torch.argsort(coarse)[:candidates].tolist():
        x0 = fem.nodes[v]
        simplex = np.stack([x0, x0 + [scale, 0.0], x0 + [0.0, scale]])
        r = minimize(score, x0, method="Nelder-Mead",
                     options={"initial_simplex": simplex, "xatol": 1e-3 * scale, "fatol": 1e-7, "maxiter": 80})
        x = snap(r.x)
        f = score(x, target)
        if f < best_f:
            best_x, best_f = x, f
    ref = _landmark_fit(space, samples, seed)
    proj_fit = None
    if generator is not None:
        cfg = space.config.projection
        r = project(generator, [(mesh.vertices, mesh.faces)], cfg, progress=False)
        with torch.no_grad():
            proj_fit = float(_fits(decode(generator, r.latents.to(generator.device)).cpu(), target)[0])
    k = int(space.nearest_landmark(best_x[None])[0])
    ratio = best_f / max(ref, 1e-12)
    return Location(best_x, k, space.names[k], best_f, ref, ratio, bool(ratio <= far), proj_fit)


__all__ = ["FAR", "Location", "locate_mesh"]
