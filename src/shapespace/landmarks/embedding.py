"""2D embedding of the landmarks (paper section 4.4, supplement A.2).

Stage 1 places the landmarks so that each is closer to its k nearest neighbours (under a
distance between their generated shapes, e.g. the dense-correspondence distance) than to the
other landmarks: a triplet margin loss over all (anchor, neighbour, non-neighbour) triples
with squared distances, as in the paper. Classical MDS, t-SNE or UMAP can replace it.

Before stage 2, points near the convex hull are snapped onto it (no sliver triangles on the hull;
within a threshold that keeps to the landmarks' spacing, never next to a hull corner or another
snapped point: ``snap_threshold``). Stage 2 makes the Delaunay triangulation of the points well
shaped, with the convex-hull points and the snapped ones pinned (so the embedding cannot shrink): an l2 penalty on the triangle areas (with the hull
fixed and no fold, the areas sum to a constant, so this evens them out) and a penalty on small
minimum interior angles. The triangulation's connectivity is held fixed during stage 2; where a
step would flip a triangle its corners go back, so it never folds. The
Delaunay triangulation of the final points (no flat triangle along the hull: ``delaunay``) is
returned with its Voronoi diagram.

Shapes: n landmarks, X (n, 2), D (n, n), triangles (T, 3) int (counter-clockwise).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
import torch
from scipy.spatial import ConvexHull, Voronoi, cKDTree
from tqdm.auto import tqdm

# the triangulation helpers, re-exported here for the callers that import them from this module
from shapespace.landmarks.triangulation import _angles_torch, delaunay, signed_areas, triangle_edges, triangle_quality  # noqa: F401
from shapespace.store.schema import MAX_ITERATIONS, MAX_SEED, check_fields, option

log = logging.getLogger(__name__)

STAGE1_METHODS = ("triplet", "mds", "tsne", "umap")


@dataclass
class EmbeddingConfig:
    k: int = option(5, lo=1, hi=100, help="neighbours of each landmark in the kNN graph (at most n - 1 are used)")
    method: str = option("triplet", choices=STAGE1_METHODS, help="stage 1 of the 2D embedding")
    margin: float = option(0.1, lo=0, hi=10, help="triplet margin alpha, on unit-scale squared distances")
    stage1_iterations: int = option(600, lo=0, hi=MAX_ITERATIONS, help="stage 1 (triplet) iterations")
    stage1_lr: float = option(0.1, lo=0, hi=10, above=True, help="stage 1 (triplet) step")
    stage2_iterations: int = option(400, lo=0, hi=MAX_ITERATIONS, help="stage 2 (triangle quality) iterations")
    stage2_lr: float = option(0.005, lo=0, hi=10, above=True, help="stage 2 (triangle quality) step")
    area_weight: float = option(1.0, lo=0, hi=1e6, help="stage 2: weight of the facet-area term")
    angle_weight: float = option(1.0, lo=0, hi=1e6, help="stage 2: weight of the facet-angle term")
    target_angle_deg: float = option(45.0, lo=0, hi=60, help="stage 2: facet angles below this are penalised")
    snap_fraction: float = option(0.05, lo=0, hi=1,
                                  help="snap landmarks to the hull within this fraction of its diameter (at most a quarter "
                                       "of their median nearest-neighbour distance)")
    seed: int = option(0, lo=0, hi=MAX_SEED, help="seed of the embedding")

    def __post_init__(self):
        check_fields(self)


@dataclass
class Embedding:
    """positions (n, 2) in a unit-diameter frame; triangles (T, 3) Delaunay, counter-clockwise;
    hull (h,) indices of hull vertices in order; knn (n, k); voronoi: scipy Voronoi;
    quality: numbers describing the triangulation."""

    positions: np.ndarray
    triangles: np.ndarray
    hull: np.ndarray
    knn: np.ndarray
    voronoi: Voronoi | None = None
    quality: dict = field(default_factory=dict)

    @property
    def edges(self) -> np.ndarray:
        """(E, 2) unique undirected Delaunay edges, i < j, sorted."""
        return triangle_edges(self.triangles)


# -- stage 1 -----------------------------------------------------------------------------------


def knn_graph(distances: np.ndarray, k: int) -> np.ndarray:
    """(n, n) symmetric distances -> (n, k) indices of each landmark's k nearest others."""
    d = np.array(distances, dtype=np.float64)
    n = d.shape[0]
    if d.shape != (n, n):
        raise ValueError(f"distances must be square, got {d.shape}")
    if not 1 <= k < n:
        raise ValueError(f"k must be in [1, n-1] = [1, {n - 1}], got {k}")
    np.fill_diagonal(d, np.inf)
    return np.argsort(d, axis=1, kind="stable")[:, :k]


def classical_mds(distances: np.ndarray) -> np.ndarray:
    """(n, n) distances -> (n, 2) classical (Torgerson) MDS coordinates."""
    d2 = np.asarray(distances, dtype=np.float64) ** 2
    n = d2.shape[0]
    j = np.eye(n) - 1.0 / n
    b = -0.5 * j @ d2 @ j
    w, v = np.linalg.eigh(b)
    top = np.argsort(w)[::-1][:2]
    return v[:, top] * np.sqrt(np.maximum(w[top], 0.0))


def _normalize(x: np.ndarray) -> np.ndarray:
    """Center and scale so the point set's diameter (max pairwise distance) is 1."""
    x = x - x.mean(axis=0)
    diam = np.sqrt(((x[:, None] - x[None]) ** 2).sum(-1)).max()
    return x / max(diam, 1e-12)


def triplet_embedding(knn: np.ndarray, cfg: EmbeddingConfig, init: np.ndarray | None = None,
                      progress: bool = False, fixed: np.ndarray | None = None) -> np.ndarray:
    """Stage 1: (n, k) kNN graph -> (n, 2) positions minimising the paper's triplet loss
    sum max(|a-p|^2 - |a-n|^2 + margin, 0) over every anchor, neighbour and non-neighbour.
    fixed: (n,) bool, points that keep their ``init`` positions (landmarks added to a space)."""
    n, k = knn.shape
    g = torch.Generator().manual_seed(cfg.seed)
    x0 = torch.as_tensor(init, dtype=torch.float64) if init is not None else torch.randn(n, 2, generator=g, dtype=torch.float64) * 0.3
    keep = torch.zeros(n, dtype=torch.bool) if fixed is None else torch.as_tensor(np.asarray(fixed, dtype=bool))
    var = x0.clone().requires_grad_(True)
    is_nb = np.zeros((n, n), dtype=bool)
    is_nb[np.repeat(np.arange(n), k), knn.ravel()] = True
    is_nb = is_nb | is_nb.T  # a neighbour either way is not a negative
    np.fill_diagonal(is_nb, True)
    anchors = torch.as_tensor(np.repeat(np.arange(n), k))
    pos = torch.as_tensor(knn.ravel())
    neg_mask = torch.as_tensor(~is_nb)[anchors]  # (n*k, n): valid negatives of each pair
    opt = torch.optim.Adam([var], lr=cfg.stage1_lr)
    for _ in tqdm(range(cfg.stage1_iterations), desc="embedding: triplets", disable=not progress, leave=False):
        x = torch.where(keep[:, None], x0, var)
        # the scale is free: measure in units of the current diameter so the margin means something
        xs = x / (x - x.mean(0)).norm(dim=1).max().clamp_min(1e-9)
        d2 = torch.cdist(xs, xs).square()
        ap = d2[anchors, pos][:, None]  # (n*k, 1)
        an = d2[anchors]  # (n*k, n)
        loss = (torch.relu(ap - an + cfg.margin) * neg_mask).sum() / max(int(neg_mask.sum()), 1)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    return torch.where(keep[:, None], x0, var).detach().numpy()


def stage1(distances: np.ndarray, knn: np.ndarray, cfg: EmbeddingConfig, progress: bool = False) -> np.ndarray:
    """Stage 1 by the configured method -> (n, 2) unit-diameter positions."""
    m = cfg.method
    if m == "triplet":
        x = triplet_embedding(knn, cfg, init=_normalize(classical_mds(distances)), progress=progress)
    elif m == "mds":
        x = classical_mds(distances)
    elif m == "tsne":
        from sklearn.manifold import TSNE  # optional dependency

        x = TSNE(2, metric="precomputed", init="random", random_state=cfg.seed,
                 perplexity=min(30.0, (len(distances) - 1) / 3)).fit_transform(np.asarray(distances))
    elif m == "umap":
        import umap  # optional dependency

        x = umap.UMAP(n_neighbors=cfg.k, metric="precomputed", random_state=cfg.seed).fit_transform(distances)
    else:
        raise ValueError(f"method must be one of {STAGE1_METHODS}, not {m!r}")
    return _normalize(np.asarray(x, dtype=np.float64))


# -- stage 2 -----------------------------------------------------------------------------------


#: stage 2 re-triangulates the points this often (steps)
RETRIANGULATE_EVERY = 50


def regularize(x: np.ndarray, cfg: EmbeddingConfig, progress: bool = False,
               pinned: np.ndarray | None = None) -> tuple[np.ndarray, dict]:
    """Stage 2: even out the Delaunay triangles of (n, 2) points, hull pinned, never folding.
    pinned: (n,) bool, more points that keep their positions (a space's landmarks when new
    ones are added).

    Returns the new positions and {"steps", "backtracks", "loss_start", "loss_end"}.
    """
    tri = delaunay(x)
    hull = ConvexHull(x).vertices
    free = np.ones(len(x), dtype=bool) if pinned is None else ~np.asarray(pinned, dtype=bool)
    free[hull] = False
    tri_t = torch.as_tensor(tri)
    xt = torch.as_tensor(x, dtype=torch.float64)
    var = xt[free].clone().requires_grad_(True)
    free_t = torch.as_tensor(free)
    theta0 = np.radians(cfg.target_angle_deg)
    mean_area = float(np.abs(signed_areas(x, tri)).mean())

    def assemble(v):
        full = xt.clone()
        full[free_t] = v
        return full

    def loss_of(full):
        a = signed_areas(full, tri_t) / mean_area
        mins = _angles_torch(full, tri_t).min(dim=1).values
        return cfg.area_weight * a.square().mean() + cfg.angle_weight * torch.relu(theta0 - mins).square().mean()

    opt = torch.optim.Adam([var], lr=cfg.stage2_lr)
    row = np.cumsum(free) - 1  # a free point's row of var
    info = {"steps": 0, "backtracks": 0}
    with torch.no_grad():
        info["loss_start"] = float(loss_of(assemble(var)))
    if not free.any():
        info["loss_end"] = info["loss_start"]
        return x.copy(), info
    for it in tqdm(range(cfg.stage2_iterations), desc="embedding: triangle quality", disable=not progress,
                   leave=False):
        if it > 0 and it % RETRIANGULATE_EVERY == 0:  # the points moved: the triangles the final
            # Delaunay triangulation will have are the ones to even out (not the start's)
            with torch.no_grad():
                tri = delaunay(assemble(var).numpy())
            tri_t = torch.as_tensor(tri)
        before = var.detach().clone()
        loss = loss_of(assemble(var))
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        with torch.no_grad():
            was_up = (signed_areas(assemble(before), tri_t) > 0).numpy()
            # a triangle the step folded: its free corners take half their step, and half again
            # while it still folds (a global undo let one crowded spot stall every point; a full
            # undo of its corners, stalled them: Adam's step outgrew their spacing); the other
            # points keep their step. Shrinking may fold a neighbour, so repeat; after 30
            # halvings the corners go back (all back is the unfolded start)
            step = var - before
            share = torch.ones(len(var), 1, dtype=var.dtype)
            for r in range(len(x) + 30):
                folded = (signed_areas(assemble(var), tri_t) <= 0).numpy() & was_up
                if not folded.any():
                    break
                corners = np.unique(tri[folded].ravel())
                back = torch.as_tensor(row[corners[free[corners]]])
                share[back] = share[back] * 0.5 if r < 30 else 0.0
                var[back] = before[back] + share[back] * step[back]
                info["backtracks"] += 1
        info["steps"] += 1
    with torch.no_grad():
        out = assemble(var)
        info["loss_end"] = float(loss_of(out))
    return out.numpy(), info


def snap_threshold(x: np.ndarray, fraction: float) -> tuple[float, float]:
    """How near the hull a point is snapped onto it, and the least gap it must keep there from
    the hull's corners and the points snapped before it: ``fraction`` of the points' diameter,
    at most a quarter of their median nearest-neighbour distance (with many landmarks a share
    of the diameter reaches past the spacing and lines up rows of them on the hull), and half
    that distance."""
    x = np.asarray(x, dtype=np.float64)
    diam = np.sqrt(((x[:, None] - x[None]) ** 2).sum(-1)).max()
    spacing = float(np.median(cKDTree(x).query(x, k=2)[0][:, 1]))
    return min(fraction * diam, 0.25 * spacing), 0.5 * spacing


def snap_to_hull(x: np.ndarray, threshold: float, movable: np.ndarray | None = None,
                 min_gap: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Move interior points within ``threshold`` of the convex hull's boundary onto it
    (movable: (n,) bool, the points that may move; default all), unless that lands them within
    ``min_gap`` of a hull corner or of a point snapped before (the triangles between would be
    slivers).

    (n, 2) -> (new positions, (s,) indices of the snapped points)."""
    x = np.array(x, dtype=np.float64)
    snapped = []
    # a hull corner nearly on the line of its two neighbours first goes onto that line: the
    # three would make a sliver that no interior point can mend
    ring = ConvexHull(x).vertices
    for k, v in enumerate(ring):
        a, b = ring[k - 1], ring[(k + 1) % len(ring)]
        if movable is not None and not movable[v]:
            continue
        ab = x[b] - x[a]
        t = np.dot(x[v] - x[a], ab) / max(np.dot(ab, ab), 1e-30)
        q = x[a] + t * ab
        if 0 < t < 1 and np.linalg.norm(x[v] - q) < threshold and min(t, 1 - t) * np.linalg.norm(ab) >= min_gap:
            x[v] = q
            snapped.append(int(v))
    hull = ConvexHull(x)
    on_hull = set(hull.vertices.tolist()) | set(snapped)
    ring = hull.vertices
    taken = [x[v].copy() for v in ring] + [x[v].copy() for v in snapped]
    for i in range(len(x)):
        if i in on_hull or (movable is not None and not movable[i]):
            continue
        best, best_d = None, np.inf
        for a, b in zip(ring, np.roll(ring, -1)):
            pa, pb = x[a], x[b]
            t = np.clip(np.dot(x[i] - pa, pb - pa) / max(np.dot(pb - pa, pb - pa), 1e-30), 0.0, 1.0)
            q = pa + t * (pb - pa)
            d = np.linalg.norm(x[i] - q)
            if d < best_d:
                best, best_d = q, d
        if best_d < threshold and min(np.linalg.norm(best - q) for q in taken) >= min_gap:
            x[i] = best
            snapped.append(i)
            taken.append(best.copy())
    return x, np.asarray(snapped, dtype=np.int64)


# -- the whole stage ---------------------------------------------------------------------------


def embed_landmarks(distances: np.ndarray, config: EmbeddingConfig | None = None,
                    progress: bool = False) -> Embedding:
    """(n, n) distances between landmarks (n >= 4) -> their 2D :class:`Embedding`."""
    cfg = config or EmbeddingConfig()
    d = np.asarray(distances, dtype=np.float64)
    n = d.shape[0]
    if n < 4:
        raise ValueError(f"need at least 4 landmarks for a 2D space, got {n}")
    if d.shape != (n, n) or not np.isfinite(d).all():
        raise ValueError("distances must be a finite (n, n) matrix")
    d = 0.5 * (d + d.T)
    knn = knn_graph(d, min(cfg.k, n - 1))
    x = stage1(d, knn, cfg, progress=progress)
    q_before = triangle_quality(x, delaunay(x))
    # snapped first, then pinned with the hull: the quality step evens out the triangles the
    # snapped points make (snapping after it left slivers beside them)
    threshold, gap = snap_threshold(x, cfg.snap_fraction)
    x, snapped = snap_to_hull(x, threshold, min_gap=gap)
    pinned = np.zeros(n, dtype=bool)
    pinned[snapped] = True
    x, info = regularize(x, cfg, progress=progress, pinned=pinned)
    tri = delaunay(x)
    hull = ConvexHull(x).vertices.astype(np.int64)
    quality = triangle_quality(x, tri)
    quality.update({"before_regularization": q_before, "regularization": info,
                    "snapped_to_hull": snapped.tolist(),
                    "knn_preserved": knn_preservation(x, knn)})
    return Embedding(positions=x, triangles=tri, hull=hull, knn=knn, voronoi=Voronoi(x), quality=quality)


def place_landmarks(distances: np.ndarray, fixed: np.ndarray, config: EmbeddingConfig | None = None,
                    progress: bool = False) -> Embedding:
    """Embed new landmarks beside a space's, whose positions stay.

    distances (n + m, n + m) between the n landmarks of ``fixed`` (n, 2) positions and m new
    ones (last; m = 0: the n alone, re-triangulated) -> the :class:`Embedding` of all n + m. The new points start at the
    inverse-distance mean of their k nearest old landmarks and minimise the same triplet loss
    with the old points fixed; the triangle-quality step moves them with the old points and
    the hull pinned; a new point near the hull is snapped onto it, as ``embed_landmarks`` does.
    The Delaunay triangulation of the result keeps every old facet the new points do not
    fall in the circumcircle of."""
    cfg = config or EmbeddingConfig()
    d = np.asarray(distances, dtype=np.float64)
    old = np.asarray(fixed, dtype=np.float64)
    n, N = len(old), d.shape[0]
    if d.shape != (N, N) or not np.isfinite(d).all() or N < n or old.shape != (n, 2):
        raise ValueError("distances must be a finite (n + m, n + m) matrix over n fixed positions (n, 2), m >= 0")
    d = 0.5 * (d + d.T)
    knn = knn_graph(d, min(cfg.k, N - 1))
    if N == n:  # nothing to place (landmarks removed): the kept ones' triangulation
        tri = delaunay(old)
        quality = {**triangle_quality(old, tri), "knn_preserved": knn_preservation(old, knn)}
        return Embedding(positions=old.copy(), triangles=tri, hull=ConvexHull(old).vertices.astype(np.int64), knn=knn,
                         voronoi=Voronoi(old), quality=quality)
    init = np.vstack([old, np.zeros((N - n, 2))])
    rng = np.random.default_rng(cfg.seed)
    diam = np.sqrt(((old[:, None] - old[None]) ** 2).sum(-1)).max()
    for a in range(n, N):
        near = np.argsort(d[a, :n], kind="stable")[: min(cfg.k, n)]
        w = 1.0 / np.maximum(d[a, near], 1e-12)
        # a little spread, so two new landmarks with the same neighbours do not start as one point
        init[a] = (w[:, None] * old[near]).sum(0) / w.sum() + rng.normal(scale=1e-2 * diam, size=2)
    keep = np.zeros(N, dtype=bool)
    keep[:n] = True
    x = triplet_embedding(knn, cfg, init=init, progress=progress, fixed=keep) if cfg.method == "triplet" else init
    x[:n] = old  # exactly
    q_before = triangle_quality(x, delaunay(x))
    x, info = regularize(x, cfg, progress=progress, pinned=keep)
    x[:n] = old
    threshold, gap = snap_threshold(x, cfg.snap_fraction)
    x, snapped = snap_to_hull(x, threshold, ~keep, min_gap=gap)
    tri = delaunay(x)
    quality = triangle_quality(x, tri)
    quality.update({"before_regularization": q_before, "regularization": info, "snapped_to_hull": snapped.tolist(),
                    "knn_preserved": knn_preservation(x, knn), "placed": list(range(n, N))})
    return Embedding(positions=x, triangles=tri, hull=ConvexHull(x).vertices.astype(np.int64), knn=knn,
                     voronoi=Voronoi(x), quality=quality)


def knn_preservation(x: np.ndarray, knn: np.ndarray) -> float:
    """Share of each landmark's k nearest neighbours (in shape space) that are also among its
    k nearest in the 2D embedding (1.0: the neighbourhoods survive the embedding)."""
    k = knn.shape[1]
    d = np.sqrt(((x[:, None] - x[None]) ** 2).sum(-1))
    mine = knn_graph(d, k)
    return float(np.mean([len(set(a) & set(b)) / k for a, b in zip(mine, knn)]))
