"""The finite-element discretisation of the exploration space (paper 4.2, supplement A.3).

The convex region spanned by the landmark Delaunay triangulation is triangulated densely, facet
by facet: each Delaunay facet is exactly a union of elements, and the nodes on an edge (evenly
spaced, shared by its two facets) carry that edge's geodesic as a boundary value. Elements are
of one size everywhere (a facet gets a number of elements proportional to its area, at least
``min_per_facet``), aiming at no angle below ``min_angle`` (``mesher``: a lattice of the
element size, Delaunay, smoothing and refinement, with no node added on the facet's boundary;
next to a sharp facet corner it cannot always be met). A facet's mesh depends on its corners
and the nominal element area only, so adding or removing landmarks leaves the mesh of every
facet they do not touch unchanged (``space.update``).

Functions on the space are piecewise linear (P1): a value per node, barycentric inside an
element. The discrete Dirichlet energy of nodal values U (V, D) is

    E(U) = sum_f area(f) ||J_f||_F^2 = trace(U^T K U),

J_f the (D, 2) gradient of U on element f and K the (V, V) stiffness (cotangent) matrix.

Shapes: n landmarks, T Delaunay facets, E Delaunay edges, V nodes, F elements.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import torch
from scipy.sparse.linalg import splu
from scipy.spatial import cKDTree

from shapespace.errors import InputError
from shapespace.landmarks.embedding import triangle_edges
from shapespace.mapping.mesher import mesh_convex_polygon, min_angles
from shapespace.store.schema import check_fields, option

log = logging.getLogger(__name__)


#: the most FEM elements: the cache stores a generated cloud per node, and 100 000 elements
#: (about 50 000 nodes) already hold 1.2 GB of 2048-point clouds; the paper uses 13k-18k
MAX_ELEMENTS = 100_000


@dataclass
class FEMConfig:
    # The paper uses 13k-18k elements for 25-100 landmarks (on a GPU); 2400 keeps Phi's
    # optimisation in minutes on a 2-core CPU (see docs/space.md for the measured trade-off).
    elements: int = option(2400, lo=10, hi=MAX_ELEMENTS, flag="--elements", help="FEM elements over the space")
    # degrees: the mesher's quality target (smoothing stops once met, elements below it are
    # refined where a node fits; met by all but ~1-2% of elements, those at sharp facet corners;
    # no triangle has all its angles above 60)
    min_angle: float = option(30.0, lo=0, hi=60, help="the mesher's smallest-angle target, in degrees")
    min_per_facet: int = option(6, lo=1, hi=1000, help="elements of the smallest Delaunay facet at least")
    # a fixed count spreads thinner as landmarks are added (100 landmarks have about 180 facets:
    # 2400 elements left most with one or two free nodes); past elements / facet_elements facets
    # the count grows with them instead (docs/space.md, "FEM size")
    facet_elements: int = option(30, lo=0, hi=100_000,
                                 help="elements per Delaunay facet on average at least (0: elements alone)")

    def __post_init__(self):
        check_fields(self)


@dataclass
class FEMesh:
    """A P1 triangulation of the exploration space.

    nodes (V, 2); elements (F, 3) counter-clockwise; facet (F,) the Delaunay facet of each
    element; landmark (V,) the landmark at a node or -1; edge (V,) the Delaunay edge a node lies
    on or -1 (landmark nodes have -1); edge_t (V,) the node's parameter along its edge, from
    edges[e, 0] (t = 0) to edges[e, 1] (t = 1); edges (E, 2) the Delaunay edges (i < j);
    area (F,); grad (F, 3, 2) the gradients of the three barycentric coordinates of each element.
    """

    nodes: np.ndarray
    elements: np.ndarray
    facet: np.ndarray
    landmark: np.ndarray
    edge: np.ndarray
    edge_t: np.ndarray
    edges: np.ndarray
    area: np.ndarray
    grad: np.ndarray

    @property
    def boundary(self) -> np.ndarray:
        """(V,) bool: nodes whose value is prescribed (landmarks and Delaunay-edge nodes)."""
        return (self.landmark >= 0) | (self.edge >= 0)

    @property
    def n_nodes(self) -> int:
        return int(len(self.nodes))

    def stiffness(self) -> sp.csr_matrix:
        """(V, V) stiffness matrix K with u^T K u = sum_f area(f) |grad u|^2."""
        return stiffness_matrix(self.nodes, self.elements, self.area, self.grad)

    def locate(self, x, clamp: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Elements (P,) containing points x (P, 2) and barycentric coordinates (P, 3).

        A point outside the space is an error, or with ``clamp`` moved to the nearest
        point of the nearest element (barycentrics clipped to the triangle); a point beyond
        the space's reach (``check_reach``) is an error either way."""
        return locate(self, x, clamp)

    def check_reach(self, x, where: str = "point") -> np.ndarray:
        """Points x (P, 2) as float64 if each is finite and within one span of the space's
        bounding box; else an InputError naming ``where`` and the first other point. Farther
        points are no query of this space: clamped, they would all land on the same hull
        point, and at 1e300 their distances overflow."""
        x = np.atleast_2d(np.asarray(x, dtype=np.float64))
        box = getattr(self, "_box", None)
        if box is None:
            lo, hi = self.nodes.min(axis=0), self.nodes.max(axis=0)
            span = float((hi - lo).max())
            box = self._box = (lo - span, hi + span)  # cached: the explorer checks every move
        with np.errstate(invalid="ignore"):
            bad = ~np.isfinite(x).all(axis=-1) | (x < box[0]).any(axis=-1) | (x > box[1]).any(axis=-1)
        if bad.any():
            p = x.reshape(-1, 2)[int(np.flatnonzero(bad.reshape(-1))[0])]
            raise InputError(where, f"({p[0]:.4g}, {p[1]:.4g}) is far outside the exploration space")
        return x

    def interpolate(self, values, x, clamp: bool = False):
        """P1 interpolation of nodal values (V, ...) at points x (P, 2) -> (P, ...)."""
        el, bc = self.locate(x, clamp)
        v = values[self.elements[el]]  # (P, 3, ...)
        w = bc.reshape(bc.shape + (1,) * (v.ndim - 2))
        return (v * w).sum(axis=1) if isinstance(v, np.ndarray) else (v * _like(w, v)).sum(dim=1)

    def to_arrays(self) -> dict[str, np.ndarray]:
        return {"nodes": self.nodes, "elements": self.elements, "facet": self.facet, "landmark": self.landmark,
                "edge": self.edge, "edge_t": self.edge_t, "edges": self.edges}

    @classmethod
    def from_arrays(cls, d: dict) -> "FEMesh":
        area, grad = element_gradients(d["nodes"], d["elements"])
        return cls(d["nodes"], d["elements"], d["facet"], d["landmark"], d["edge"], d["edge_t"], d["edges"],
                   area, grad)


def _like(w: np.ndarray, v):
    return torch.as_tensor(w, dtype=v.dtype, device=v.device)


def element_gradients(nodes: np.ndarray, elements: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Areas (F,) and barycentric-coordinate gradients (F, 3, 2) of the elements."""
    p = nodes[elements]  # (F, 3, 2)
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]  # 2 * signed area
    # grad of lambda_k is the opposite edge rotated by -90 degrees, over 2 * area
    opp = np.stack([p[:, 2] - p[:, 1], p[:, 0] - p[:, 2], p[:, 1] - p[:, 0]], axis=1)  # (F, 3, 2)
    grad = np.stack([-opp[..., 1], opp[..., 0]], axis=-1) / det[:, None, None]
    return 0.5 * np.abs(det), grad


def stiffness_matrix(nodes, elements, area=None, grad=None) -> sp.csr_matrix:
    """(V, V) P1 stiffness matrix: K_ab = sum_f area(f) grad(lambda_a) . grad(lambda_b)."""
    if area is None or grad is None:
        area, grad = element_gradients(nodes, elements)
    local = np.einsum("fad,fbd->fab", grad, grad) * area[:, None, None]  # (F, 3, 3)
    rows = np.repeat(elements, 3, axis=1).ravel()
    cols = np.tile(elements, (1, 3)).ravel()
    V = len(nodes)
    return sp.coo_matrix((local.ravel(), (rows, cols)), shape=(V, V)).tocsr()


def element_energy(fem: FEMesh, values, chunk_bytes: int = 32 << 20) -> np.ndarray:
    """Per-element energy density ||J_f||_F^2 (F,) of nodal values (V, D) (numpy). Elements go
    in blocks of about ``chunk_bytes`` of gathered values: for nodal clouds D is thousands, and
    all (F, 3, D) at once would be hundreds of MB."""
    vals = np.asarray(values, dtype=np.float64).reshape(fem.n_nodes, -1)
    D = vals.shape[1]
    step = max(1, chunk_bytes // (24 * max(D, 1)))
    out = np.empty(len(fem.elements))
    for s in range(0, len(fem.elements), step):
        u = vals[fem.elements[s:s + step]]  # (f, 3, D)
        J = np.einsum("fkd,fkc->fdc", u, fem.grad[s:s + step])  # (f, D, 2)
        out[s:s + step] = np.einsum("fdc,fdc->f", J, J)
    return out


def dirichlet_energy(fem: FEMesh, values) -> float:
    """sum_f area(f) ||J_f||_F^2 of nodal values (V, D) (numpy)."""
    return float((element_energy(fem, values) * fem.area).sum())


def element_area(positions: np.ndarray, triangles: np.ndarray, config: FEMConfig | None = None) -> float:
    """The nominal element area of a space: its facets' total area over ``element_count``.
    A space keeps it when landmarks are added (``space.update``), so its old facets mesh the same."""
    tri = np.asarray(triangles, np.int64)
    return float(_facet_areas(np.asarray(positions, np.float64), tri).sum() / element_count(len(tri), config))


def element_count(facets: int, config: FEMConfig | None = None) -> int:
    """The nominal element count over ``facets`` Delaunay facets: ``config.elements``, or
    ``config.facet_elements`` per facet where that is more."""
    cfg = config or FEMConfig()
    return max(cfg.elements, cfg.facet_elements * facets, 1)


def _facet_areas(pos: np.ndarray, tri: np.ndarray) -> np.ndarray:
    p = pos[tri]
    return 0.5 * np.abs((p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1])
                        - (p[:, 1, 1] - p[:, 0, 1]) * (p[:, 2, 0] - p[:, 0, 0]))


def _before(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether point a comes before point b (lexicographic): the canonical direction of an edge."""
    return (a[0], a[1]) < (b[0], b[1])


def triangulate(positions: np.ndarray, triangles: np.ndarray, config: FEMConfig | None = None,
                area: float | None = None) -> FEMesh:
    """Triangulate the space spanned by the landmark Delaunay triangulation, facet by facet.

    positions (n, 2) landmark positions; triangles (T, 3) their Delaunay facets; area: the
    nominal element area (default ``element_area`` of these facets). Node i < n is landmark i,
    then the nodes inside each edge (edge order, evenly spaced: the edge's length over the
    side of an equilateral element of ``area``), then each facet's interior nodes.

    Every facet is meshed alone from its corners and its edges' nodes
    (``mesher.mesh_convex_polygon``, no node added on its boundary), its corners taken in an
    order fixed by their positions: the mesh of a facet depends only on its three corner
    positions and ``area``, never on the other facets or on the landmarks' numbering, so a facet
    kept when landmarks are added or removed keeps its elements bit for bit."""
    cfg = config or FEMConfig()
    pos = np.asarray(positions, dtype=np.float64)
    tri = np.asarray(triangles, dtype=np.int64)
    edges = triangle_edges(tri)
    facet_area = _facet_areas(pos, tri)
    # zero up to rounding too (the embedding's flat test): the mesher's lattice for a facet of
    # area 1e-18 asked for tens of GB
    span = float(np.ptp(pos, axis=0).max()) if len(pos) else 0.0
    if np.any(facet_area <= 1e-12 * span * span):
        raise InputError("embedding", "degenerate Delaunay facet (zero area)")
    h_area = element_area(pos, tri, cfg) if area is None else float(area)
    if not (np.isfinite(h_area) and h_area > 0):
        raise InputError("fem", f"element area must be a positive number, got {h_area!r}")
    h_len = np.sqrt(4.0 * h_area / np.sqrt(3.0))
    n = len(pos)
    nodes = [pos]
    edge_of, t_of = [np.full(n, -1, dtype=np.int64)], [np.zeros(n)]
    # the nodes inside each edge, from its canonical end (the lexicographically first)
    edge_nodes: dict[tuple[int, int], np.ndarray] = {}
    start = n
    for e, (i, j) in enumerate(edges):
        a, b = (i, j) if _before(pos[i], pos[j]) else (j, i)
        m = max(1, int(np.ceil(np.linalg.norm(pos[b] - pos[a]) / h_len - 1e-9)))
        k = np.arange(1, m)
        pts = pos[a] + (k / m)[:, None] * (pos[b] - pos[a])
        nodes.append(pts)
        edge_of.append(np.full(len(k), e, dtype=np.int64))
        t_of.append(k / m if a == i else (m - k) / m)  # the parameter from edges[e, 0]
        edge_nodes[(a, b)] = np.arange(start, start + len(k))
        start += len(k)
    bnodes = np.concatenate(nodes)  # landmarks and edge nodes: every facet's boundary
    elements, facet = [], []
    for f, t in enumerate(tri):
        # corners counter-clockwise, from the lexicographically first: an order of positions only
        c = t if signed_area(pos[t]) > 0 else t[[0, 2, 1]]
        r = min(range(3), key=lambda q: (pos[c[q], 0], pos[c[q], 1]))
        c = np.roll(c, -r)
        ring = []
        for q in range(3):
            a, b = int(c[q]), int(c[(q + 1) % 3])
            inner = edge_nodes[(a, b)] if (a, b) in edge_nodes else edge_nodes[(b, a)][::-1]
            ring += [a, *inner.tolist()]
        ring = np.asarray(ring, dtype=np.int64)
        poly = bnodes[ring]
        max_area = min(h_area, facet_area[f] / max(cfg.min_per_facet, 1))
        v, el = mesh_convex_polygon(poly, max_area, min_elements=max(cfg.min_per_facet, 1), min_angle=cfg.min_angle)
        if len(v) < len(ring) or not np.array_equal(v[: len(ring)], poly):
            raise RuntimeError("the mesher moved a facet's boundary nodes")
        extra = v[len(ring):]
        glob = np.concatenate([ring, np.arange(start, start + len(extra))])
        nodes.append(extra)
        edge_of.append(np.full(len(extra), -1, dtype=np.int64))
        t_of.append(np.zeros(len(extra)))
        start += len(extra)
        elements.append(glob[el])
        facet.append(np.full(len(el), f, dtype=np.int64))
    all_nodes = np.concatenate(nodes)
    elements = np.concatenate(elements)
    q = all_nodes[elements]
    det = (q[:, 1, 0] - q[:, 0, 0]) * (q[:, 2, 1] - q[:, 0, 1]) - (q[:, 1, 1] - q[:, 0, 1]) * (q[:, 2, 0] - q[:, 0, 0])
    elements[det < 0] = elements[det < 0][:, [0, 2, 1]]  # counter-clockwise elements
    landmark = np.full(len(all_nodes), -1, dtype=np.int64)
    landmark[:n] = np.arange(n)
    area_, grad = element_gradients(all_nodes, elements)
    ang = min_angles(all_nodes[elements])
    log.info("FEM: %d nodes, %d elements; minimum angle %.1f deg, %.2f%% of elements below %g deg",
             len(all_nodes), len(elements), ang.min(), 100 * (ang < cfg.min_angle).mean(), cfg.min_angle)
    return FEMesh(all_nodes, elements, np.concatenate(facet), landmark, np.concatenate(edge_of),
                  np.concatenate(t_of), edges, area_, grad)


def signed_area(p: np.ndarray) -> float:
    """Signed area of a triangle (3, 2) (> 0: counter-clockwise)."""
    return 0.5 * float((p[1, 0] - p[0, 0]) * (p[2, 1] - p[0, 1]) - (p[1, 1] - p[0, 1]) * (p[2, 0] - p[0, 0]))


def harmonic_extension(fem: FEMesh, values: np.ndarray, known: np.ndarray | None = None) -> np.ndarray:
    """Nodal values (V, D) equal to ``values`` on the ``known`` nodes (default: the boundary)
    and harmonic elsewhere (minimum Dirichlet energy): one sparse solve K_II u_I = -K_IB u_B."""
    known = fem.boundary if known is None else np.asarray(known, dtype=bool)
    u = np.array(values, dtype=np.float64).reshape(fem.n_nodes, -1)
    K = fem.stiffness()
    inner = np.flatnonzero(~known)
    if len(inner):
        bnd = np.flatnonzero(known)
        rhs = -(K[inner][:, bnd] @ u[bnd])
        u[inner] = splu(K[inner][:, inner].tocsc()).solve(rhs)
    return u.reshape(np.shape(values))


def locate(fem: FEMesh, x, clamp: bool = False, candidates: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """See ``FEMesh.locate``."""
    x = np.atleast_2d(np.asarray(x, dtype=np.float64))
    if x.shape[-1] != 2:
        raise ValueError(f"need points (P, 2), got {x.shape}")
    fem.check_reach(x)
    tree = getattr(fem, "_tree", None)
    if tree is None:
        tree = cKDTree(fem.nodes[fem.elements].mean(axis=1))
        fem._tree = tree  # cached: point location is on the explorer's hot path
    k = min(candidates, len(fem.elements))
    _, cand = tree.query(x, k=k)
    cand = cand.reshape(len(x), k)
    bc = _barycentric(fem, cand, x)  # (P, k, 3)
    score = bc.min(axis=-1)  # >= 0 inside
    best = score.argmax(axis=1)
    el = cand[np.arange(len(x)), best]
    b = bc[np.arange(len(x)), best]
    tol = -1e-9
    miss = score.max(axis=1) < tol
    if miss.any():  # not among the nearest elements: search all (rare inside the space)
        for p in np.flatnonzero(miss):
            allb = _barycentric(fem, np.arange(len(fem.elements))[None], x[p:p + 1])[0]
            s = allb.min(axis=-1)
            f = int(s.argmax())
            el[p], b[p] = f, allb[f]
            miss[p] = s[f] < tol
    if miss.any():
        if not clamp:
            p = int(np.flatnonzero(miss)[0])
            raise InputError("point", f"({x[p, 0]:.4g}, {x[p, 1]:.4g}) is outside the exploration space")
        b[miss] = _clip_barycentric(fem, el[miss], x[miss])
    return el, b


def _barycentric(fem: FEMesh, cand: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Barycentric coordinates (P, k, 3) of points x (P, 2) in candidate elements (P, k)."""
    p0 = fem.nodes[fem.elements[cand, 0]]  # (P, k, 2)
    g = fem.grad[cand]  # (P, k, 3, 2)
    rel = x[:, None, :] - p0
    l12 = np.einsum("pkjd,pkd->pkj", g[:, :, 1:], rel)
    return np.concatenate([1 - l12.sum(-1, keepdims=True), l12], axis=-1)


def _clip_barycentric(fem: FEMesh, el: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Barycentrics of the nearest point of element el (P,) to x (P, 2) (on its boundary)."""
    tri = fem.nodes[fem.elements[el]]  # (P, 3, 2)
    best_d = np.full(len(x), np.inf)
    out = np.zeros((len(x), 3))
    for a, b in ((0, 1), (1, 2), (2, 0)):
        d = tri[:, b] - tri[:, a]
        t = np.clip(((x - tri[:, a]) * d).sum(-1) / np.maximum((d * d).sum(-1), 1e-300), 0, 1)
        q = tri[:, a] + t[:, None] * d
        dist = ((x - q) ** 2).sum(-1)
        better = dist < best_d
        best_d[better] = dist[better]
        w = np.zeros((len(x), 3))
        w[:, a], w[:, b] = 1 - t, t
        out[better] = w[better]
    return out


def min_facet_free_nodes(fem: FEMesh, n_facets: int) -> int:
    """The fewest free (interior) FEM nodes of any Delaunay facet: 0 means Phi cannot bend there."""
    free = np.zeros(fem.n_nodes, dtype=bool)
    free[~fem.boundary] = True
    owner = np.full(fem.n_nodes, -1)
    owner[fem.elements.ravel()] = np.repeat(fem.facet, 3)  # a free node's elements all lie in its facet
    counts = np.bincount(owner[free], minlength=n_facets)
    return int(counts.min()) if n_facets else 0


__all__ = ["min_facet_free_nodes", "FEMConfig", "FEMesh", "dirichlet_energy", "element_area", "element_count", "element_energy", "element_gradients",
           "harmonic_extension",
           "locate", "stiffness_matrix", "triangulate"]
