"""Quality triangle meshes of one convex polygon whose boundary nodes are given (``fem``'s facets).

``mesh_convex_polygon`` meshes a convex polygon, given as its ring of boundary nodes (many of
them collinear along each side), with elements of about a target area and no node added on the
boundary, the ring coming back first and unchanged. It replaces Shewchuk's Triangle (``pq -Y``),
whose licence forbids commercial redistribution. The method:

1. interior nodes on an equilateral lattice whose triangles have the target area, its rows
   parallel to the polygon's first side, lattice points closer to the boundary than about half
   the spacing dropped (they would make slivers against the boundary nodes);
2. the Delaunay triangulation (Qhull) of boundary and interior nodes together with three far
   "ghost" points around them: every boundary node is then inside the convex hull, so the
   nearly collinear nodes of a side cannot form zero-area hull slivers or be dropped as
   coplanar, and every boundary segment is a Delaunay edge (the ghosts are far, every other
   node is on the polygon's side of it); the elements that touch a ghost are dropped and the
   result is checked to be the polygon exactly (its segments are edges, the areas add up);
3. a few sweeps of smoothing of the interior nodes (each moves to the area-weighted mean of
   its elements' circumcentres, optimal Delaunay triangulation, or of their centroids where
   that would leave the polygon), re-triangulated after every sweep, until no element has an
   angle under the target;
4. a few rounds of refinement: the circumcentre of every element still under the target
   becomes a node where it fits (not nearer the boundary or another node than half the
   element's shortest side). Next to a facet corner sharper than the target the ring alone
   bounds the angles (no node may be added on the boundary), so those elements stay.

Deterministic: the same ring and area give bit-identical nodes and elements (no randomness;
Qhull is deterministic for the same input in the same order).

Shapes: R ring nodes, I interior nodes, F elements.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import Delaunay, cKDTree

# lattice points nearer the boundary than this many lattice spacings are dropped: the first row
# parallel to a side sits at 0.87 spacings, and a row at under half a spacing gives flat elements
KEEP_OFF = 0.55
# smoothing never moves an interior node nearer the boundary than this many spacings
MIN_OFF = 0.25


def _inward_lines(ring: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The lines of the ring's segments: unit inward normals (R, 2) and offsets (R,), so that
    the signed distance of x to segment k's line is x @ n[k] - c[k] (> 0 inside)."""
    d = np.roll(ring, -1, axis=0) - ring
    n = np.stack([-d[:, 1], d[:, 0]], axis=1)  # counter-clockwise ring: the left normal is inward
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    return n, (ring * n).sum(axis=1)


def _depth(x: np.ndarray, n: np.ndarray, c: np.ndarray) -> np.ndarray:
    """(P,) distance of points x (P, 2) inside a convex polygon to its boundary (negative outside):
    the smallest signed distance to its sides' lines."""
    return (x @ n.T - c).min(axis=1) if len(x) else np.zeros(0)


def _triangulate(pts: np.ndarray, R: int, ghosts: np.ndarray, poly_area: float) -> np.ndarray:
    """Elements (F, 3), counter-clockwise, of the Delaunay triangulation of pts (P, 2) (the ring
    first, R nodes) restricted to the polygon; see the module docstring for the ghosts."""
    d = Delaunay(np.vstack([pts, ghosts]))
    el = d.simplices[(d.simplices < len(pts)).all(axis=1)].astype(np.int64)
    p = pts[el]
    det = (p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1]) - (p[:, 1, 1] - p[:, 0, 1]) * (p[:, 2, 0] - p[:, 0, 0])
    el[det < 0] = el[det < 0][:, [0, 2, 1]]
    area = 0.5 * np.abs(det)
    # the checks that the elements are the polygon: Qhull gives each input point once, so the
    # elements tile the hull of pts, which is the polygon when every segment is an edge
    if len(d.coplanar):
        raise RuntimeError("mesher: Qhull dropped a node (duplicate nodes in a facet?)")
    ring_next = np.roll(np.arange(R), -1)
    half = {(int(a), int(b)) for t in el for a, b in ((t[0], t[1]), (t[1], t[2]), (t[2], t[0]))}
    if any((k, int(ring_next[k])) not in half for k in range(R)):
        raise RuntimeError("mesher: a boundary segment is not an edge of the triangulation")
    if not np.isclose(area.sum(), poly_area, rtol=1e-9, atol=0) or (area <= 1e-12 * poly_area).any():
        raise RuntimeError("mesher: the elements do not tile the polygon")
    return el


def _circumcentres(p: np.ndarray) -> np.ndarray:
    """Circumcentres (F, 2) of triangles p (F, 3, 2)."""
    a, b = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    d = 2.0 * (a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])
    aa, bb = (a * a).sum(1), (b * b).sum(1)
    return p[:, 0] + np.stack([b[:, 1] * aa - a[:, 1] * bb, a[:, 0] * bb - b[:, 0] * aa], axis=1) / d[:, None]


def min_angles(p: np.ndarray) -> np.ndarray:
    """The smallest angle (F,) in degrees of each triangle p (F, 3, 2)."""
    out = np.full(len(p), 180.0)
    for a, b, c in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
        u, v = p[:, b] - p[:, a], p[:, c] - p[:, a]
        cos = (u * v).sum(-1) / (np.linalg.norm(u, axis=-1) * np.linalg.norm(v, axis=-1))
        out = np.minimum(out, np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))
    return out


def mesh_convex_polygon(ring: np.ndarray, max_area: float, min_elements: int = 1, min_angle: float = 30.0,
                        sweeps: int = 8, refine: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Mesh the convex polygon of boundary nodes ``ring`` (R, 2), counter-clockwise (nodes may be
    collinear, not repeated), with elements of about ``max_area`` and no node added on the
    boundary. Returns nodes v (R + I, 2), v[:R] == ring bit for bit, then the interior nodes,
    and counter-clockwise elements (F, 3) into v, at least ``min_elements`` of them (interior
    nodes are added at the centroids of the largest elements until there are).

    Smoothing (at most ``sweeps`` sweeps) stops early once no element has an angle below
    ``min_angle`` degrees; then at most ``refine`` rounds of circumcentre insertion in the
    elements still below it. It is a target: next to a small corner angle, or boundary nodes
    spaced unlike the lattice, it cannot always be met (``min_angles`` measures the result)."""
    ring = np.asarray(ring, dtype=np.float64)
    R = len(ring)
    if R < 3 or not (np.isfinite(max_area) and max_area > 0):
        raise ValueError(f"need a ring of at least 3 nodes and a positive area, got {R} nodes, area {max_area!r}")
    n, c = _inward_lines(ring)
    x0, x1 = np.roll(ring, -1, axis=0), ring
    poly_area = 0.5 * float((x1[:, 0] * x0[:, 1] - x0[:, 0] * x1[:, 1]).sum())
    if poly_area <= 0:
        raise ValueError("the ring must be counter-clockwise")
    h = np.sqrt(4.0 * max_area / np.sqrt(3.0))  # the side of an equilateral triangle of max_area
    # 1. the lattice, in the frame of the first segment (ring[0] a corner, the polygon on its left)
    u = (ring[1] - ring[0]) / np.linalg.norm(ring[1] - ring[0])
    w = np.array([-u[1], u[0]])
    loc = (ring - ring[0]) @ np.stack([u, w], axis=1)  # (R, 2) local coordinates
    dy = h * np.sqrt(3.0) / 2.0
    rows = np.arange(1, int(np.ceil(loc[:, 1].max() / dy)) + 1)
    cols = np.arange(int(np.floor(loc[:, 0].min() / h)) - 1, int(np.ceil(loc[:, 0].max() / h)) + 2)
    jj, ii = np.meshgrid(rows, cols, indexing="ij")
    lx = (ii + 0.5 * (jj % 2)) * h  # odd rows sit over the midpoints of the even rows
    ly = jj * dy
    lat = ring[0] + lx.reshape(-1, 1) * u + ly.reshape(-1, 1) * w
    inner = lat[_depth(lat, n, c) >= KEEP_OFF * h]
    # the ghosts: a triangle far around the polygon (50 of its diameters from its centre)
    mid = 0.5 * (ring.min(axis=0) + ring.max(axis=0))
    diam = float(np.linalg.norm(ring.max(axis=0) - ring.min(axis=0)))
    ang = np.pi / 2 + 2 * np.pi / 3 * np.arange(3)
    ghosts = mid + 50.0 * diam * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    pts = np.vstack([ring, inner])
    el = _triangulate(pts, R, ghosts, poly_area)
    # small polygons (few lattice points fit): split the largest elements until there are enough
    while len(el) < min_elements:
        p = pts[el]
        a2 = np.abs((p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1])
                    - (p[:, 1, 1] - p[:, 0, 1]) * (p[:, 2, 0] - p[:, 0, 0]))
        pts = np.vstack([pts, p[int(np.argmax(a2))].mean(axis=0)])
        el = _triangulate(pts, R, ghosts, poly_area)
    # 3. smoothing of the interior nodes (the ring stays fixed)
    for _ in range(sweeps if len(pts) > R else 0):
        p = pts[el]
        if min_angles(p).min() >= min_angle:
            break
        a = 0.5 * np.abs((p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1])
                         - (p[:, 1, 1] - p[:, 0, 1]) * (p[:, 2, 0] - p[:, 0, 0]))
        wsum = np.bincount(el.ravel(), weights=np.repeat(a, 3), minlength=len(pts))

        def mean_of(q):  # the area-weighted mean over each node's elements of points q (F, 2)
            return np.stack([np.bincount(el.ravel(), weights=np.repeat(a * q[:, k], 3), minlength=len(pts))
                             for k in range(2)], axis=1)[R:] / wsum[R:, None]

        new = mean_of(_circumcentres(p))
        # a circumcentre mean outside the polygon (obtuse elements at the boundary): the centroids'
        depth = _depth(new, n, c)
        cen = mean_of(p.mean(axis=1))
        new = np.where((depth < MIN_OFF * h)[:, None], cen, new)
        # and a node that would still come too near the boundary stays where it is
        new = np.where((_depth(new, n, c) < MIN_OFF * h)[:, None], pts[R:], new)
        pts = np.vstack([ring, new])
        el = _triangulate(pts, R, ghosts, poly_area)
    # 4. refinement: the circumcentres of elements below min_angle (all ring nodes next to a
    # sharp corner, mostly) become nodes, where one fits (not too near the boundary or a node)
    for _ in range(refine):
        p = pts[el]
        bad = min_angles(p) < min_angle
        if not bad.any():
            break
        cc = _circumcentres(p[bad])
        short = np.min([np.linalg.norm(p[bad, k] - p[bad, (k + 1) % 3], axis=1) for k in range(3)], axis=0)
        near = cKDTree(pts).query(cc)[0]
        ok = (_depth(cc, n, c) >= 0.5 * short) & (near >= 0.5 * short)
        cc = cc[ok]
        # two circumcentres close together: the first only
        keep = [i for i in range(len(cc)) if all(np.linalg.norm(cc[i] - cc[j]) >= 0.5 * short[ok][i] for j in range(i))]
        if not keep:
            break
        pts = np.vstack([pts, cc[keep]])
        el = _triangulate(pts, R, ghosts, poly_area)
    return pts, el


__all__ = ["mesh_convex_polygon", "min_angles"]
