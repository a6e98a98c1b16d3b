"""A built space baked into files that need no shapespace to explore: the static web page
(``export --web``) and the Blender file (``export --blender``) both read this one bake.

What the space shows at a point x is ``Space.mesh_at(x)``: the mesh of the landmark k whose
Voronoi cell holds x, brought from k's position to x by the flow. Per landmark k the bake
samples that map on a regular grid over k's cell and a band around it (the switch blend shows
k's mesh as a ghost there), and along each Delaunay edge from k (shape to shape: k's mesh on the
straight segment towards a neighbour), then compresses the sampled meshes by PCA of their
displacements from k's own mesh: a few modes, and per grid node and edge sample a coefficient
per mode. A mesh anywhere is then k's mesh plus the modes weighted by the bilinear (on the
grid) or linear (along an edge) interpolation of their coefficients: cheap enough for a page's
drag and for Blender's drivers. The grid step and the number of modes are chosen by an error
budget (``BakeConfig``), checked at points that are not samples.

The bake is written to a folder, and read back, by ``space.bake_folder`` (its format there).

Shapes: n landmarks; for landmark k: V_k working vertices, m_k modes (mode 0 is the mean
displacement), a grid of (ny_k, nx_k) nodes.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field

import numpy as np
import torch
from scipy.spatial import ConvexHull, cKDTree
from tqdm.auto import tqdm

from shapespace.deform.flow import advect
from shapespace.space.space import MESH_AT_STEP, Space
from shapespace.store.schema import check_fields, option

log = logging.getLogger(__name__)

@dataclass
class BakeConfig:
    """How finely a space is baked. Errors are vertex distances as fractions of the mesh's
    bounding-box diagonal, measured against ``Space.mesh_at`` at ``check_points`` random points
    of the space that are not samples; the grid is refined (its step halved, at most
    ``refinements`` times) until the measured errors are within the budget."""

    band: float = option(0.08, lo=0, hi=0.25, help="half-width of the baked blend band (of the diameter)")
    step: float = option(1 / 32, lo=1e-3, hi=0.5, above=True, help="first grid step (of the diameter)")
    refinements: int = option(2, lo=0, hi=4, help="rounds of refining the landmarks over the budget (their step "
                                                  "times 2/3)")
    mode_tol: float = option(0.0015, lo=0, hi=0.1, above=True,
                             help="modes kept: the fewest reproducing every sample within this error")
    max_modes: int = option(32, lo=1, hi=256, help="at most this many modes per landmark")
    median: float = option(0.001, lo=0, hi=1, above=True, help="error budget: median")
    p99: float = option(0.005, lo=0, hi=1, above=True, help="error budget: 99th percentile")
    max: float = option(0.01, lo=0, hi=1, above=True, help="error budget: largest")
    check_points: int = option(200, lo=1, hi=10_000, help="random points the errors are measured at")
    seed: int = option(0, lo=0, hi=2**32 - 1, help="seed of the check points")

    def __post_init__(self):
        check_fields(self)


# -- geometry of the cells ------------------------------------------------------------------------


def space_hull(space: Space) -> np.ndarray:
    """(H, 2) the space's outline (convex hull of the landmarks), counter-clockwise."""
    p = space.positions
    return p[ConvexHull(p).vertices]


def _clip(poly: np.ndarray, a: np.ndarray, b: float) -> np.ndarray:
    """The part of the convex polygon ``poly`` (P, 2) where a . x <= b."""
    out = []
    n = len(poly)
    for i in range(n):
        p, q = poly[i], poly[(i + 1) % n]
        fp, fq = p @ a - b, q @ a - b
        if fp <= 0:
            out.append(p)
        if (fp < 0 < fq) or (fq < 0 < fp):
            out.append(p + (q - p) * (fp / (fp - fq)))
    return np.array(out).reshape(-1, 2)


def voronoi_cell(space: Space, k: int, hull: np.ndarray) -> np.ndarray:
    """(P, 2) landmark k's Voronoi cell inside the hull: the hull cut by every bisector."""
    pk, cell = space.positions[k], hull
    for j, pj in enumerate(space.positions):
        if j != k and len(cell):
            cell = _clip(cell, pj - pk, (pj @ pj - pk @ pk) / 2)
    return cell


def polygon_distance(poly: np.ndarray, x: np.ndarray) -> np.ndarray:
    """(P,) the distance of each point of ``x`` (P, 2) to the convex counter-clockwise polygon
    ``poly`` (0 inside)."""
    a, b = poly, np.roll(poly, -1, axis=0)
    ab = b - a
    t = np.clip(((x[:, None] - a[None]) * ab[None]).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-30)[None], 0, 1)
    d = np.linalg.norm(x[:, None] - (a[None] + t[..., None] * ab[None]), axis=-1).min(1)
    return np.where(_inside_hull(poly, x), 0.0, d)


def _inside_hull(hull: np.ndarray, x: np.ndarray, tol: float = 0.0) -> np.ndarray:
    """(P,) whether each point of ``x`` (P, 2) is inside the convex counter-clockwise ``hull``."""
    e = np.roll(hull, -1, axis=0) - hull
    rel = x[:, None, :] - hull[None]
    return ((e[None, :, 0] * rel[..., 1] - e[None, :, 1] * rel[..., 0]) >= -tol).all(axis=1)


# -- sampling --------------------------------------------------------------------------------------


def mesh_from(space: Space, k: int, x: np.ndarray) -> np.ndarray:
    """(V_k, 3) landmark k's mesh brought from its position to x (2,) along the straight segment,
    as ``Space.mesh_at`` brings the cell's landmark (steps of at most ``MESH_AT_STEP`` of the
    diameter; points outside the space are clamped into it on the way)."""
    m, p = space.meshes[k], space.positions[k]
    if np.allclose(x, p):
        return m.vertices.astype(np.float64)
    lead = space.segment_clouds(p, np.asarray(x, dtype=np.float64), MESH_AT_STEP * space.diameter)
    v = advect(m.vertices, lead, space.flow, return_frames=False, faces=m.faces, rest=m.vertices)
    return v.detach().cpu().numpy().astype(np.float64)


def _edge_meshes(space: Space, k: int, j: int, samples: int) -> np.ndarray:
    """(S, V_k, 3) landmark k's mesh at ``samples`` evenly spaced points of the segment from k to
    j, from one flow along the whole segment (steps of at most ``MESH_AT_STEP``, a whole number
    of them between samples)."""
    a, b = space.positions[k], space.positions[j]
    per = max(1, math.ceil(np.linalg.norm(b - a) / (samples - 1) / (MESH_AT_STEP * space.diameter)))
    t = np.linspace(0.0, 1.0, (samples - 1) * per + 1)
    clouds = space.clouds_at(a[None] + t[:, None] * (b - a)[None], clamp=True)
    m = space.meshes[k]
    frames = advect(m.vertices, clouds, space.flow, faces=m.faces, rest=m.vertices)
    return frames[::per].detach().cpu().numpy().astype(np.float64)


@dataclass
class LandmarkBake:
    """One landmark's bake in the working frame: ``mean`` (V, 3) and ``modes`` (m, V, 3)
    displacements (mode 0 is ``mean``: its weight is 1 everywhere), ``grid`` (ny, nx, m)
    weights at the nodes ``origin + (c, r) * step``, ``edges`` {j: (S, m)} weights along the
    segment to landmark j."""

    origin: np.ndarray
    step: float
    grid: np.ndarray
    modes: np.ndarray
    edges: dict[int, np.ndarray] = field(default_factory=dict)
    #: (99th percentile, max) of the estimated interpolation error between the nodes, of the
    #: mesh's bounding-box diagonal (``_interpolation_error``)
    estimate: tuple[float, float] = (0.0, 0.0)

    def weights(self, x: np.ndarray) -> np.ndarray:
        """(P, m) the bilinear interpolation of the grid at points (P, 2) (clamped to the grid)."""
        ny, nx, _ = self.grid.shape
        u = np.clip((np.atleast_2d(x) - self.origin) / self.step, 0, [nx - 1, ny - 1])
        c0 = np.minimum(np.floor(u).astype(int), [max(nx - 2, 0), max(ny - 2, 0)])
        f = u - c0
        c1 = np.minimum(c0 + 1, [nx - 1, ny - 1])
        g = self.grid
        return ((1 - f[:, :1]) * (1 - f[:, 1:]) * g[c0[:, 1], c0[:, 0]] + f[:, :1] * (1 - f[:, 1:]) * g[c0[:, 1], c1[:, 0]]
                + (1 - f[:, :1]) * f[:, 1:] * g[c1[:, 1], c0[:, 0]] + f[:, :1] * f[:, 1:] * g[c1[:, 1], c1[:, 0]])

    def vertices(self, base: np.ndarray, x: np.ndarray) -> np.ndarray:
        """(P, V, 3) the baked meshes at points (P, 2)."""
        return base[None] + np.einsum("pm,mvd->pvd", self.weights(x), self.modes)


def _compress(samples: np.ndarray, base: np.ndarray, tol: float, max_modes: int) -> tuple[np.ndarray, np.ndarray]:
    """(modes (m, V, 3) with mode 0 the mean, weights (S, m)) of the displacements of the sampled
    meshes (S, V, 3) from ``base`` (V, 3): the fewest principal components reproducing every
    sample within ``tol`` (of the base's bounding-box diagonal); weights scaled into [-1, 1]."""
    S, V, _ = samples.shape
    diag = float(np.linalg.norm(np.ptp(base, axis=0))) or 1.0
    d = torch.from_numpy((samples - base[None]).reshape(S, -1))
    mean = d.mean(0)
    r = d - mean
    _, sv, vt = torch.linalg.svd(r, full_matrices=False)
    coef = r @ vt.T  # (S, rank)
    m = 0
    for m in range(0, min(max_modes - 1, vt.shape[0]) + 1):
        err = (r - coef[:, :m] @ vt[:m]).reshape(S, V, 3).norm(dim=2).max() / diag
        if err <= tol:
            break
    modes = torch.cat([mean[None], vt[:m] if m else vt[:0]])  # (1 + m, 3V)
    w = torch.cat([torch.ones(S, 1, dtype=d.dtype), coef[:, :m]], dim=1)
    scale = w.abs().amax(0).clamp_min(1e-12)
    scale[0] = 1.0
    return (modes * scale[:, None]).reshape(-1, V, 3).numpy(), (w / scale).numpy()


def _grid(space: Space, k: int, step: float, band: float, hull: np.ndarray):
    """Landmark k's grid: (origin (2,), (ny, nx), nodes (ny * nx, 2) row by row, used (ny * nx,)):
    the nodes of the cell's bounding box widened by ``band`` and a step. A point of the cell or
    its band interpolates between nodes within a square's diagonal of it: the others (the box's
    corners) are never read (``used`` False), and take their nearest used node's mesh instead
    of a flow of their own."""
    cell = voronoi_cell(space, k, hull)
    lo, hi = cell.min(0) - band - step, cell.max(0) + band + step
    origin = np.floor(lo / step) * step
    nx, ny = (int(v) for v in np.ceil((hi - origin) / step).astype(int) + 1)
    nodes = origin[None] + np.stack(np.meshgrid(np.arange(nx), np.arange(ny)), -1).reshape(-1, 2) * step
    return origin, (ny, nx), nodes, polygon_distance(cell, nodes) <= band + step * 1.5


def _interpolation_error(g: np.ndarray, used: np.ndarray, base: np.ndarray) -> tuple[float, float]:
    """(99th percentile, max) over the used nodes and the vertices of |d2x + d2y| / 8 (d2: the
    second differences of the meshes ``g`` (ny, nx, V, 3) along the grid; for a smooth map, the
    bilinear interpolation's error at a square's centre), as fractions of the bounding-box
    diagonal of ``base`` (V, 3)."""
    diag = float(np.linalg.norm(np.ptp(base, axis=0))) or 1.0
    lap = np.zeros(g.shape)
    lap[:, 1:-1] += g[:, :-2] - 2 * g[:, 1:-1] + g[:, 2:]
    lap[1:-1] += g[:-2] - 2 * g[1:-1] + g[2:]
    ok = used.copy()
    ok[:, [0, -1]] = False
    ok[[0, -1]] = False
    vals = np.linalg.norm(lap[ok], axis=-1) / 8 / diag if ok.any() else np.zeros((1, 1))
    return float(np.percentile(vals, 99)), float(vals.max())


def bake_landmark(space: Space, k: int, step: float, band: float, hull: np.ndarray, tol: float,
                  max_modes: int, progress=None) -> LandmarkBake:
    """Landmark k's bake: its mesh on a grid of ``step`` (space units) over its cell widened by
    ``band`` (space units), and along each Delaunay edge from it, compressed (``_compress``)."""
    origin, (ny, nx), nodes, used = _grid(space, k, step, band, hull)
    base = space.meshes[k].vertices.astype(np.float64)
    computed = {}
    for i in np.flatnonzero(used):
        computed[i] = mesh_from(space, k, nodes[i])
        if progress is not None:
            progress.update(1)
    near = cKDTree(nodes[used]).query(nodes)[1]
    keys = np.flatnonzero(used)
    meshes = [computed[int(keys[near[i]])] for i in range(len(nodes))]
    estimate = _interpolation_error(np.stack(meshes).reshape(ny, nx, -1, 3), used.reshape(ny, nx), base)
    edge_ids, edge_meshes = [], []
    for a, b in space.edges:
        if k in (a, b):
            j = int(b if a == k else a)
            s = max(2, int(math.ceil(np.linalg.norm(space.positions[j] - space.positions[k]) / step)) + 1)
            edge_ids.append((j, s))
            edge_meshes.append(_edge_meshes(space, k, j, s))
    allm = np.concatenate([np.stack(meshes), *edge_meshes]) if edge_meshes else np.stack(meshes)
    modes, w = _compress(allm, base, tol, max_modes)
    lb = LandmarkBake(origin, float(step), w[:len(nodes)].reshape(ny, nx, -1), modes, estimate=estimate)
    at = len(nodes)
    for j, s in edge_ids:
        lb.edges[j] = w[at:at + s]
        at += s
    return lb


def check_points(space: Space, hull: np.ndarray, n: int, seed: int) -> np.ndarray:
    """(n, 2) random points inside the space (rejection sampling in its bounding box)."""
    rng = np.random.default_rng(seed)
    lo, hi = space.bounds
    out = np.zeros((0, 2))
    while len(out) < n:
        x = rng.uniform(lo, hi, size=(4 * n, 2))
        out = np.concatenate([out, x[_inside_hull(hull, x, tol=-1e-9)]])
    return out[:n]


def bake_errors(space: Space, bakes: list[LandmarkBake], points: np.ndarray,
                refs: list[tuple[int, np.ndarray]] | None = None) -> np.ndarray:
    """Every vertex's error (over all points) of the baked mesh against ``Space.mesh_at``, as a
    fraction of its landmark mesh's bounding-box diagonal (``refs``: ``mesh_at`` at each point,
    if known)."""
    return np.concatenate([e for _, e in _point_errors(space, bakes, points, refs)])


def _point_errors(space, bakes, points, refs=None) -> list[tuple[int, np.ndarray]]:
    out = []
    for i, x in enumerate(points):
        k, v = refs[i] if refs is not None else space.mesh_at(x)
        base = space.meshes[k].vertices.astype(np.float64)
        baked = bakes[k].vertices(base, x[None])[0]
        out.append((k, np.linalg.norm(baked - v, axis=1) / (np.linalg.norm(np.ptp(base, axis=0)) or 1.0)))
    return out


#: the check points' errors must be within this fraction of the budget: points that are not
#: checked fare a little worse (on the 22 chairs, 200 other points' 99th percentile was 1.2
#: times the checked one)
MARGIN = 0.8


@dataclass
class Bake:
    """A space's bake: one ``LandmarkBake`` per landmark, the config, the measured errors
    (``errors``: every vertex at every check point), the seconds it took and each landmark's
    grid step (space units)."""

    landmarks: list[LandmarkBake]
    config: BakeConfig
    errors: np.ndarray
    seconds: float
    steps: list[float]

    def error_summary(self) -> dict:
        e = self.errors
        return {"median": float(np.median(e)), "p99": float(np.percentile(e, 99)), "max": float(e.max()),
                "points": int(self.config.check_points)}

    def within_budget(self, margin: float = 1.0) -> bool:
        s, c = self.error_summary(), self.config
        return s["median"] <= margin * c.median and s["p99"] <= margin * c.p99 and s["max"] <= margin * c.max


def _over(errors: np.ndarray, cfg: BakeConfig) -> bool:
    return (np.median(errors) > MARGIN * cfg.median or np.percentile(errors, 99) > MARGIN * cfg.p99
            or errors.max() > MARGIN * cfg.max)


def bake_space(space: Space, config: BakeConfig | None = None, progress: bool = True) -> Bake:
    """Bake ``space`` (see the module docstring): each landmark's grid and edges at the first
    step; then, while the errors at the check points exceed ``MARGIN`` of the budget (at most
    ``config.refinements`` times), the landmarks whose own points do (else the quarter with the
    largest ``LandmarkBake.estimate``) are baked again with two thirds of their step. The last bake is returned either way
    (``within_budget`` says whether it is)."""
    cfg = config or BakeConfig()
    t0 = time.perf_counter()
    hull = space_hull(space)
    D, n = space.diameter, len(space.names)
    points = check_points(space, hull, cfg.check_points, cfg.seed)
    refs = [space.mesh_at(x) for x in points]
    steps = [cfg.step * D] * n
    bakes: list[LandmarkBake | None] = [None] * n
    todo = list(range(n))
    for attempt in range(cfg.refinements + 1):
        total = sum(int(_grid(space, k, steps[k], cfg.band * D, hull)[3].sum()) for k in todo)
        with tqdm(total=total, desc="baking" + (f" (refining {len(todo)})" if attempt else ""), unit="mesh",
                  disable=not progress, leave=False) as bar:
            for k in todo:
                bakes[k] = bake_landmark(space, k, steps[k], cfg.band * D, hull, cfg.mode_tol, cfg.max_modes, bar)
        per = _point_errors(space, bakes, points, refs)
        result = Bake(list(bakes), cfg, np.concatenate([e for _, e in per]), time.perf_counter() - t0, list(steps))
        if result.within_budget(MARGIN) or attempt == cfg.refinements:
            break
        mine = {k: np.concatenate([e for j, e in per if j == k] or [np.zeros(1)]) for k in range(n)}
        # over by its own check points; else the quarter whose grids estimate the largest errors
        # (few check points fall in one cell)
        todo = [k for k in range(n) if _over(mine[k], cfg)]
        if not todo:
            todo = sorted(range(n), key=lambda k: -bakes[k].estimate[1])[:max(1, n // 4)]
        log.info("bake errors %s over %g of the budget: refining %d landmarks", result.error_summary(), MARGIN,
                 len(todo))
        for k in todo:
            steps[k] *= 2 / 3
    return result


__all__ = ["MARGIN", "Bake", "BakeConfig", "LandmarkBake", "bake_errors", "bake_landmark", "bake_space", "check_points",
           "mesh_from", "polygon_distance", "space_hull", "voronoi_cell"]
