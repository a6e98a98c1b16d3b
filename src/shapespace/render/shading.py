"""Shading for the rasterizer: the lights, crease-aware smooth normals and screen-space outlines.

Shading is two-sided Lambertian (key light + headlight + weak fill + ambient, a touch of
specular) on crease-aware smooth normals, with silhouette / crease darkening found in screen
space. Directions are in camera space (x right, y up, z towards the viewer).

Shapes: V vertices, F faces, K faces asked for, M covered pixels, H x W buffers.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["FILL_DIR", "HEAD_DIR", "KEY_DIR", "crease_normals", "edge_mask", "lambert", "weld"]

# The key light comes from the upper left in front so that the three visible faces of a box get
# three distinct shades. A weak fill from the right keeps the faces turned away from the key
# from going murky.
KEY_DIR = np.array([-0.35, 0.65, 0.68])
KEY_DIR = KEY_DIR / np.linalg.norm(KEY_DIR)
FILL_DIR = np.array([0.6, 0.2, 0.75])
FILL_DIR = FILL_DIR / np.linalg.norm(FILL_DIR)
HEAD_DIR = np.array([0.0, 0.0, 1.0])


def lambert(normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit camera-space normals (M, 3) float32 facing the viewer -> (diffuse (M,), specular (M,)):
    the surface color is ``albedo * diffuse + specular``."""

    def lit(d: np.ndarray) -> np.ndarray:
        return np.maximum(normals @ d.astype(np.float32), np.float32(0.0))

    half = KEY_DIR + HEAD_DIR
    diffuse = 0.32 + 0.58 * lit(KEY_DIR) + 0.28 * lit(HEAD_DIR) + 0.15 * lit(FILL_DIR)
    spec = 0.10 * lit(half / np.linalg.norm(half)) ** 24
    return diffuse, spec


def weld(vertices: np.ndarray) -> np.ndarray:
    """(V,) ids that are equal for vertices at the same position (to 1e-6 of the extent)."""
    v = vertices.astype(np.float64)
    if len(v) == 0:
        return np.zeros(0, dtype=np.int64)
    lo = v.min(axis=0)
    ext = max(float(np.ptp(v, axis=0).max()), 1e-300)
    # 20 bits per axis pack into one int64 key: a 1-D unique is much faster than rows.
    q = np.clip(np.round((v - lo) * ((1 << 20) - 1) / ext), 0, (1 << 20) - 1).astype(np.int64)
    key = (q[:, 0] << 40) | (q[:, 1] << 20) | q[:, 2]
    _, weld = np.unique(key, return_inverse=True)
    return weld.reshape(-1)


def crease_normals(
    vertices: np.ndarray, faces: np.ndarray, face_normals: np.ndarray, needed: np.ndarray, crease_deg: float = 35.0
) -> np.ndarray:
    """Per-corner normals (K, 3, 3) of the faces ``needed`` (K,), smooth across flat edges.

    face_normals: (F, 3) unnormalized (length = twice the area, used as weights). A corner
    averages the normals of all faces sharing its vertex that lie within ``crease_deg`` of its
    own face, so edges sharper than that stay sharp. Vertices are welded by position first
    (real meshes are often split per face or per part), and neighboring normals are
    sign-aligned before averaging, so inconsistent winding does not cancel them out. Corners
    at vertices of very high valence keep the flat face normal (pairs are quadratic there).
    Each corner normal is oriented like its own face's normal.
    """
    nf = len(faces)
    area2 = np.linalg.norm(face_normals, axis=1)
    fn = (face_normals / np.maximum(area2, 1e-30)[:, None]).astype(np.float32)
    corner_v = weld(vertices)[faces].reshape(-1)  # (3F,)
    order = np.argsort(corner_v, kind="stable")
    sv = corner_v[order]
    starts = np.flatnonzero(np.r_[True, sv[1:] != sv[:-1]])
    counts = np.diff(np.r_[starts, len(sv)])
    group = np.empty(3 * nf, dtype=np.int64)
    group[order] = np.repeat(np.arange(len(starts)), counts)
    ca = (needed[:, None] * 3 + np.arange(3)).reshape(-1)  # the corners asked for (3K,)
    out = np.repeat(fn[needed], 3, axis=0)  # (3K, 3) flat default
    k = counts[group[ca]]
    rows = np.flatnonzero(k <= 64)
    if len(rows):
        # All pairs (a, b) with a an asked-for corner and b any corner at the same vertex.
        kr = k[rows]
        row = np.repeat(rows, kr)
        local = np.arange(int(kr.sum())) - np.repeat(np.cumsum(kr) - kr, kr)
        b = order[starts[group[ca[row]]] + local]
        fa, fb = ca[row] // 3, b // 3
        na, nb = fn[fa], fn[fb]
        d = na[:, 0] * nb[:, 0] + na[:, 1] * nb[:, 1] + na[:, 2] * nb[:, 2]
        use = np.abs(d) >= math.cos(math.radians(crease_deg))  # includes b == a itself
        row, fb = row[use], fb[use]
        sgn = np.where(d[use] < 0, -1.0, 1.0)
        acc = np.empty((len(ca), 3))
        for j in range(3):  # area weighted, sign aligned to corner a's face
            acc[:, j] = np.bincount(row, weights=face_normals[fb, j] * sgn, minlength=len(ca))
        ln = np.linalg.norm(acc, axis=1)
        good = ln > 1e-30
        out[good] = acc[good] / ln[good][:, None]
    return out.reshape(len(needed), 3, 3)



def edge_mask(depth: np.ndarray, normal: np.ndarray, fg: np.ndarray, depth_tol: np.ndarray, crease_cos: float):
    """Screen-space outlines from (H, W) depth / foreground buffers and (H, W, 3) normals.

    Returns (silhouette, crease) bool masks: silhouette where a foreground pixel has a
    background neighbor or one much farther away (the nearer side of a depth jump gets the
    line, so lines sit on the object), crease where neighboring normals differ a lot.
    """
    h, w = fg.shape
    sil = np.zeros((h, w), dtype=bool)
    crease = np.zeros((h, w), dtype=bool)
    d = np.where(fg, depth, np.float32(1e30))  # finite: background pairs must not give nan
    # Each neighbor offset is handled as a pair of overlapping slices (no padded copies).
    for oy, ox in ((0, 1), (1, 0), (1, 1), (1, -1)):
        ys_a, ys_b = slice(0, h - oy), slice(oy, h)
        if ox >= 0:
            xs_a, xs_b = slice(0, w - ox), slice(ox, w)
        else:
            xs_a, xs_b = slice(-ox, w), slice(0, w + ox)
        a, b = (ys_a, xs_a), (ys_b, xs_b)
        da, db = d[a], d[b]
        fa, fb = fg[a], fg[b]
        diff = db - da  # > 0: b is farther (or background)
        sil[a] |= fa & (diff > depth_tol[a])
        sil[b] |= fb & (-diff > depth_tol[b])
        if ox >= 0 and oy + ox == 1:  # creases from the 4-neighborhood only
            na, nb = normal[a], normal[b]
            dots = na[..., 0] * nb[..., 0] + na[..., 1] * nb[..., 1] + na[..., 2] * nb[..., 2]
            c = fa & fb & (dots < crease_cos) & (np.abs(diff) <= np.minimum(depth_tol[a], depth_tol[b]))
            crease[a] |= c
            crease[b] |= c
    # Foreground pixels on the image border have background beyond them.
    sil[0, :] |= fg[0, :]
    sil[-1, :] |= fg[-1, :]
    sil[:, 0] |= fg[:, 0]
    sil[:, -1] |= fg[:, -1]
    return sil, crease & ~sil
