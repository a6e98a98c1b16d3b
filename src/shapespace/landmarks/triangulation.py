"""Planar triangulations of the landmark embedding: Delaunay without flat triangles, edges,
signed areas, angles and a quality summary.

Shapes: n points X (n, 2), triangles (T, 3) int (counter-clockwise), edges (E, 2).
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.spatial import Delaunay


def triangle_edges(triangles: np.ndarray) -> np.ndarray:
    """(T, 3) triangles -> (E, 2) unique undirected edges with i < j, sorted lexicographically."""
    t = np.asarray(triangles, dtype=np.int64)
    e = np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]])
    e.sort(axis=1)
    return np.unique(e, axis=0)


def signed_areas(x, triangles):
    """(n, 2) points (numpy or torch), (T, 3) -> (T,) signed areas (> 0: counter-clockwise)."""
    a, b, c = x[triangles[:, 0]], x[triangles[:, 1]], x[triangles[:, 2]]
    return 0.5 * ((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]))


def _angles_torch(x: torch.Tensor, tri: torch.Tensor) -> torch.Tensor:
    """(n, 2), (T, 3) -> (T, 3) interior angles in radians."""
    p = x[tri]  # (T, 3, 2)
    out = []
    for i in range(3):
        u = p[:, (i + 1) % 3] - p[:, i]
        v = p[:, (i + 2) % 3] - p[:, i]
        cos = (u * v).sum(-1) / (u.norm(dim=-1) * v.norm(dim=-1)).clamp_min(1e-12)
        out.append(torch.acos(cos.clamp(-1 + 1e-7, 1 - 1e-7)))
    return torch.stack(out, dim=1)


def triangle_quality(x: np.ndarray, triangles: np.ndarray) -> dict:
    """Numbers describing a 2D triangulation: min/mean of the triangles' minimum angles (deg),
    area coefficient of variation (std / mean), count of triangles with an angle < 20 deg."""
    xt = torch.as_tensor(np.asarray(x, dtype=np.float64))
    ang = np.degrees(_angles_torch(xt, torch.as_tensor(triangles)).numpy())
    mins = ang.min(axis=1)
    areas = np.abs(signed_areas(np.asarray(x), np.asarray(triangles)))
    return {
        "triangles": int(len(triangles)),
        "min_angle_deg": float(mins.min()),
        "mean_min_angle_deg": float(mins.mean()),
        "area_cv": float(areas.std() / max(areas.mean(), 1e-30)),
        "slivers_below_20deg": int((mins < 20).sum()),
    }


def delaunay(x: np.ndarray) -> np.ndarray:
    """(n, 2) -> (T, 3) Delaunay triangles, counter-clockwise, none flat.

    Points on a hull edge (``snap_to_hull`` puts them there) are collinear with its ends, and
    qhull's triangulated output may join the three in a flat triangle whose long side is an
    edge of the triangle inside: that pair is replaced by the two triangles from the middle
    point to the inner one's far corner (an edge flip), which leaves no flat facet and no
    point lying on an edge."""
    x = np.asarray(x, dtype=np.float64)
    tri = Delaunay(x).simplices.astype(np.int64)
    flip = signed_areas(x, tri) < 0
    tri[flip] = tri[flip][:, [0, 2, 1]]
    span = float(np.ptp(x, axis=0).max()) if len(x) else 0.0
    eps = 1e-12 * span * span
    for _ in range(len(tri)):
        flat = np.flatnonzero(np.abs(signed_areas(x, tri)) <= eps)
        if len(flat) == 0:
            break
        # the flat triangle with the longest long side first: with several points on one hull
        # edge qhull nests flat triangles, and the one across a shorter one's long side is flat
        # too (a flip there made two more flat ones, round and round, and left them)
        p = x[tri[flat]]
        f = int(flat[np.argmax(np.linalg.norm(p - np.roll(p, 1, axis=1), axis=2).max(axis=1))])
        t = tri[f]
        # the middle point b of the flat triangle and its long side (a, c)
        b = int(np.argmax([np.dot(x[t[(i + 1) % 3]] - x[t[i]], x[t[(i + 2) % 3]] - x[t[i]]) < 0 for i in range(3)]))
        mid, a, c = t[b], t[(b + 1) % 3], t[(b + 2) % 3]
        other = [k for k in range(len(tri)) if k != f and a in tri[k] and c in tri[k]]
        if not other:  # the long side is on the hull: the flat triangle just goes
            tri = np.delete(tri, f, axis=0)
            continue
        o = tri[other[0]]
        far = int(o[(o != a) & (o != c)][0])
        new = np.array([[a, mid, far], [mid, c, far]], dtype=np.int64)
        bad = signed_areas(x, new) < 0
        new[bad] = new[bad][:, [0, 2, 1]]
        tri = np.vstack([np.delete(tri, sorted((f, other[0])), axis=0), new])
    return tri


__all__ = ["delaunay", "signed_areas", "triangle_edges", "triangle_quality"]
